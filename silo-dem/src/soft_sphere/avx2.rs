//! The hand-written AVX2 paths of the soft-sphere engine's hot loops (x86-64 only; chosen at
//! run time by [`super::isa`]): the gather of four contacts' inputs at a time into the kernel's
//! arrays, the turn of four contacts' outputs back into rows, and the read-back of a
//! sub-batch's results into the grains' sums, three additions of four values for each sum of
//! twelve. Each makes exactly the operations of its baseline twin (`Batch::gather_here`,
//! `Results::get`, `read_back` in the force pass) in another order of loads and stores, so the
//! results are the same bits.

use nalgebra::Vector3;

use super::forces::{Reaction, Sink};
use super::kernel::{Batch, PairOut, Results, SUB_BATCH};

/// A 4 x 4 transpose of AVX2 vectors: `(a, b, c, d)` -> `[(a0, b0, c0, d0), .., (a3, b3, c3,
/// d3)]` (for use inside `#[target_feature(enable = "avx2")]` functions).
macro_rules! transpose {
    ($a:expr, $b:expr, $c:expr, $d:expr) => {{
        let (a, b, c, d) = ($a, $b, $c, $d);
        let t0 = _mm256_unpacklo_pd(a, b);
        let t1 = _mm256_unpackhi_pd(a, b);
        let t2 = _mm256_unpacklo_pd(c, d);
        let t3 = _mm256_unpackhi_pd(c, d);
        [
            _mm256_permute2f128_pd::<0x20>(t0, t2),
            _mm256_permute2f128_pd::<0x20>(t1, t3),
            _mm256_permute2f128_pd::<0x31>(t0, t2),
            _mm256_permute2f128_pd::<0x31>(t1, t3),
        ]
    }};
}

impl Batch {
    /// [`Self::gather`] with AVX2 (see [`crate::soft_sphere::isa`]), four contacts at a time: each grain's row loaded whole, and four contacts' rows turned
    /// into the quantities' arrays with 4 x 4 transposes instead of a store per value. The
    /// same differences as [`Self::gather_here`]'s, so the same bits.
    #[target_feature(enable = "avx2")]
    #[inline(never)]
    pub(super) fn gather_avx2(
        &mut self,
        part: std::ops::Range<usize>,
        (xr, vw): (&[[f64; 4]], &[[f64; 8]]),
        shear: &[Vector3<f64>],
        k0: usize,
        bottom: f64,
    ) {
        use std::arch::x86_64::*;
        let who = &self.who[part];
        let n = who.len();
        assert!(n <= SUB_BATCH, "{n} contacts in a sub-batch");
        let inp = &mut *self.inp;
        let (bottom4, one) = (_mm256_set1_pd(bottom), _mm256_set1_pd(1.0));
        for c in (0..n).step_by(4) {
            // the last group is filled up with its last contact (the lanes past n are not
            // used)
            let w: [(u32, u32, u32); 4] = std::array::from_fn(|t| who[(c + t).min(n - 1)]);
            let (a, b) = (w.map(|e| &xr[e.0 as usize]), w.map(|e| &xr[e.1 as usize]));
            let (u, v) = (w.map(|e| &vw[e.0 as usize]), w.map(|e| &vw[e.1 as usize]));
            let s = w.map(|e| &shear[e.2 as usize - k0]);
            // SAFETY: every pointer is into a row of the length read (4 of xr's, 4 + 4 of
            // vw's, 2 + 1 of a displacement's), and c + 4 <= SUB_BATCH (a multiple of 4)
            unsafe {
                macro_rules! rows {
                    ($g:expr, $off:expr) => {
                        transpose!(
                            _mm256_loadu_pd($g[0].as_ptr().add($off)),
                            _mm256_loadu_pd($g[1].as_ptr().add($off)),
                            _mm256_loadu_pd($g[2].as_ptr().add($off)),
                            _mm256_loadu_pd($g[3].as_ptr().add($off))
                        )
                    };
                }
                macro_rules! put {
                    ($q:expr, $v:expr) => {
                        _mm256_storeu_pd(inp[$q].as_mut_ptr().add(c), $v)
                    };
                }
                let (xi, xj) = (rows!(a, 0), rows!(b, 0));
                for q in 0..3 {
                    put!(q, _mm256_sub_pd(xi[q], xj[q]));
                }
                put!(12, xi[3]);
                put!(13, xj[3]);
                put!(
                    19,
                    _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(xi[2], bottom4), one)
                );
                let (vi, vj) = (rows!(u, 0), rows!(v, 0));
                for q in 0..3 {
                    put!(3 + q, _mm256_sub_pd(vi[q], vj[q]));
                }
                put!(14, vi[3]);
                put!(15, vj[3]);
                let (wi, wj) = (rows!(u, 4), rows!(v, 4));
                for q in 0..3 {
                    put!(6 + q, wi[q]);
                    put!(9 + q, wj[q]);
                }
                let sh = s.map(|d| {
                    let p = d.as_ptr();
                    let xy = _mm256_castpd128_pd256(_mm_loadu_pd(p));
                    _mm256_insertf128_pd::<1>(xy, _mm_load_sd(p.add(2)))
                });
                let sh = transpose!(sh[0], sh[1], sh[2], sh[3]);
                for q in 0..3 {
                    put!(16 + q, sh[q]);
                }
            }
        }
    }
}

impl Results<'_> {
    /// Contacts `c..c + 4` (`c` a multiple of 4; those past the sub-batch's contacts hold
    /// nothing of use) as rows, with AVX2: what each gives its partner (f, f_d, f_t, the
    /// partner's lever x (n x f_t): three vectors of four), what it gives grain i (the same
    /// with grain i's torque in the third vector) and its new displacement (three of four
    /// lanes). Five 4 x 4 transposes of (quantity, contact) blocks instead of a load per value.
    ///
    /// # Safety
    /// The processor must support AVX2.
    #[target_feature(enable = "avx2")]
    #[inline]
    pub(crate) fn rows4_avx2(&self, c: usize) -> Rows4 {
        use std::arch::x86_64::*;
        assert!(
            c % 4 == 0 && c + 4 <= SUB_BATCH,
            "contacts {c}..{} of a sub-batch",
            c + 4
        );
        let rows = self.rows;
        // quantity q of contacts c..c + 4
        macro_rules! ld {
            ($q:expr) => {
                // SAFETY: c + 4 <= SUB_BATCH, checked above
                unsafe { _mm256_loadu_pd(rows[$q].as_ptr().add(c)) }
            };
        }
        let ft_z = ld!(8);
        let sh_z = ld!(17);
        Rows4 {
            g1: transpose!(ld!(0), ld!(1), ld!(2), ld!(3)),
            g2: transpose!(ld!(4), ld!(5), ld!(6), ld!(7)),
            partner: transpose!(ft_z, ld!(9), ld!(10), ld!(11)),
            own: transpose!(ft_z, ld!(12), ld!(13), ld!(14)),
            shear: transpose!(ld!(15), ld!(16), sh_z, sh_z),
        }
    }
}

/// Four contacts' results as rows of four (see [`Results::rows4_avx2`]): `[t]` is contact t's.
pub(crate) struct Rows4 {
    /// f and f_d's first component
    pub g1: [std::arch::x86_64::__m256d; 4],
    /// f_d's last two components and f_t's first two
    pub g2: [std::arch::x86_64::__m256d; 4],
    /// f_t's last component and the partner's lever x (n x f_t)
    pub partner: [std::arch::x86_64::__m256d; 4],
    /// f_t's last component and grain i's torque
    pub own: [std::arch::x86_64::__m256d; 4],
    /// the new displacement (and a fourth value of no use)
    pub shear: [std::arch::x86_64::__m256d; 4],
}

const _: () = assert!(
    SUB_BATCH % 4 == 0,
    "Results::rows4_avx2 reads four contacts at a time"
);

/// The force pass's `read_back` with AVX2: four contacts' results turned into rows at a time, and every sum
/// of 12 values made as three additions of four (the same additions as one by one, so the
/// same bits).
#[target_feature(enable = "avx2")]
#[inline]
pub(super) fn read_back_avx2<S: Sink>(
    results: &Results,
    (k0, rows_end, row0): (usize, usize, usize),
    shear: &mut [Vector3<f64>],
    local: &mut [Reaction],
    sink: &mut S,
    (row, own): (&mut usize, &mut Reaction),
) {
    use std::arch::x86_64::*;
    macro_rules! load3 {
        ($r:expr) => {{
            let p = $r.0.as_ptr();
            // SAFETY: a reaction holds 12 values
            unsafe {
                [
                    _mm256_loadu_pd(p),
                    _mm256_loadu_pd(p.add(4)),
                    _mm256_loadu_pd(p.add(8)),
                ]
            }
        }};
    }
    macro_rules! store3 {
        ($r:expr, $v:expr) => {{
            let (p, v) = ($r.0.as_mut_ptr(), $v);
            // SAFETY: a reaction holds 12 values
            unsafe {
                _mm256_storeu_pd(p, v[0]);
                _mm256_storeu_pd(p.add(4), v[1]);
                _mm256_storeu_pd(p.add(8), v[2]);
            }
        }};
    }
    let mut o = load3!(own);
    for (c4, who) in results.who.chunks(4).enumerate() {
        let r = results.rows4_avx2(4 * c4);
        for (t, &(i, j, k)) in who.iter().enumerate() {
            let (i, j, k) = (i as usize, j as usize, k as usize);
            if i != *row {
                if *row != usize::MAX {
                    store3!(&mut local[*row - row0], o);
                }
                *row = i;
                o = load3!(&local[i - row0]);
            }
            let s = &mut shear[k - k0];
            let sh = r.shear[t];
            let p = s.as_mut_ptr();
            // SAFETY: a displacement holds 3 values: two, then one
            unsafe {
                _mm_storeu_pd(p, _mm256_castpd256_pd128(sh));
                _mm_store_sd(p.add(2), _mm256_extractf128_pd::<1>(sh));
            }
            o = [
                _mm256_add_pd(o[0], r.g1[t]),
                _mm256_add_pd(o[1], r.g2[t]),
                _mm256_add_pd(o[2], r.own[t]),
            ];
            let give = [r.g1[t], r.g2[t], r.partner[t]];
            if j < rows_end {
                let l = &mut local[j - row0];
                let v = load3!(l);
                let v = [
                    _mm256_sub_pd(v[0], give[0]),
                    _mm256_sub_pd(v[1], give[1]),
                    _mm256_sub_pd(v[2], give[2]),
                ];
                store3!(l, v);
            } else {
                let mut out = PairOut::default();
                store3!(&mut out, give);
                sink.touch(k, j, &out);
            }
        }
    }
    store3!(own, o);
}
