//! The pair-contact kernel over a batch: the touching pairs of one chunk of grains are copied
//! into structure-of-arrays buffers, the contact law runs over them in one loop without
//! branches (which the compiler vectorises), and the results are read back in pair order. Every
//! contact is computed with exactly the same operations whatever batch it falls in, so batching
//! changes nothing in the results. The AVX2 gather and read-out are in the `avx2` module.

use nalgebra::Vector3;

use crate::physics::contact::ContactLaw;

/// What a pair gives its partner (the kernel computes it), flat: the contact force on the
/// grain f (the partner receives minus it), its damping part f_d, its tangential part f_t, and
/// the partner's lever arm times n x f_t (the partner's torque is minus it), 3 components each.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct PairOut(pub(crate) [f64; 12]);

/// Inputs per contact.
const IN: usize = 20;
/// Outputs per contact.
const OUT: usize = 21;

/// Contacts that go through the kernel at once: their inputs and outputs (41 values each,
/// 10.5 kB in all) stay in the first-level cache between the gather, the law and the
/// read-back, beside the chunk's sums and the grains the read-back touches. Measured on
/// silo-mini (commit 80b5a32, the two builds run side by side): 32 is 7-9% faster than 64 on one
/// and two threads, 64 is 9% faster than 128, and 16 is 7% slower than 32.
pub(crate) const SUB_BATCH: usize = 32;

/// The touching pairs of a chunk (`who`), and structure-of-arrays buffers for up to
/// [`SUB_BATCH`] of them at a time.
#[derive(Debug, Clone)]
pub(crate) struct Batch {
    /// inputs: d = x_i - x_j (3), v_i - v_j (3), w_i (3), w_j (3), r_i, r_j, m_i, m_j,
    /// stored tangential displacement (3), 1 if grain i is above the bottom else 0
    pub(super) inp: Box<Inputs>,
    /// outputs, one array per quantity (so that the kernel stores whole vectors): force on i
    /// f = n f_n + f_t (3), damping force n f_d (3), f_t (3), the partner's lever x (n x f_t)
    /// (3), grain i's torque, minus its lever x (n x f_t) (3), new displacement (3), normal and
    /// tangential elastic energy, f_n times the centre distance
    pub(super) out: Box<Outputs>,
    /// (grain i, grain j, pair index) of each contact
    pub(crate) who: Vec<(u32, u32, u32)>,
    /// contacts in the batch
    pub(crate) len: usize,
}

/// The kernel's inputs for one sub-batch: quantity `q` of contact `c` is `[q][c]` (one block,
/// so that the gather addresses every array from one register).
pub(crate) type Inputs = [[f64; SUB_BATCH]; IN];

/// The kernel's outputs for one sub-batch: quantity `q` of contact `c` is `[q][c]`.
pub(crate) type Outputs = [[f64; SUB_BATCH]; OUT];

/// One contact's results, read back from a batch.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PairResult {
    /// what the pair gives its partner (its reaction is minus this)
    pub out: PairOut,
    /// what grain i receives: f, f_d, f_t and its torque, minus its lever arm times n x f_t
    pub own: [f64; 12],
    pub shear: Vector3<f64>,
}

/// What the contacts of a sub-batch hold together: the elastic energies of their normal and
/// tangential springs \[J\], and the sum of f_n times the centre distance over the contacts of
/// grains above the bottom (their share of Tr(sigma) V) \[J\].
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct BatchSums {
    pub elastic_normal: f64,
    pub elastic_tangential: f64,
    pub virial: f64,
}

impl Default for Batch {
    fn default() -> Self {
        Self {
            inp: Box::new([[0.0; SUB_BATCH]; IN]),
            out: Box::new([[0.0; SUB_BATCH]; OUT]),
            who: Vec::new(),
            len: 0,
        }
    }
}

impl Batch {
    /// Makes room for up to `n` contacts and empties the batch.
    pub(crate) fn reset(&mut self, n: usize) {
        if self.who.len() < n {
            self.who.resize(n, (0, 0, 0));
        }
        self.len = 0;
    }

    /// Copies the data of the touching pairs `part` (at most [`SUB_BATCH`] of them) into the
    /// input arrays: positions and radii `xr`, velocities, masses and angular velocities `vw`,
    /// the stored displacements `shear` (indexed by pair minus `k0`), and whether grain i is
    /// above `bottom` \[m\].
    pub(crate) fn gather(
        &mut self,
        part: std::ops::Range<usize>,
        grains: (&[[f64; 4]], &[[f64; 8]]),
        shear: &[Vector3<f64>],
        k0: usize,
        bottom: f64,
    ) {
        #[cfg(target_arch = "x86_64")]
        if crate::soft_sphere::isa::has_avx2() {
            // SAFETY: the processor supports AVX2, checked just above
            unsafe { self.gather_avx2(part, grains, shear, k0, bottom) };
            return;
        }
        self.gather_here(part, grains, shear, k0, bottom);
    }

    #[inline(always)]
    fn gather_here(
        &mut self,
        part: std::ops::Range<usize>,
        (xr, vw): (&[[f64; 4]], &[[f64; 8]]),
        shear: &[Vector3<f64>],
        k0: usize,
        bottom: f64,
    ) {
        let who = &self.who[part];
        assert!(
            who.len() <= SUB_BATCH,
            "{} contacts in a sub-batch",
            who.len()
        );
        let inp = &mut *self.inp;
        for (c, &(i, j, k)) in who.iter().enumerate() {
            let (a, b) = (&xr[i as usize], &xr[j as usize]);
            let (u, w) = (&vw[i as usize], &vw[j as usize]);
            let s = &shear[k as usize - k0];
            // in the order of [`Batch::inp`]
            let row = [
                a[0] - b[0],
                a[1] - b[1],
                a[2] - b[2],
                u[0] - w[0],
                u[1] - w[1],
                u[2] - w[2],
                u[4],
                u[5],
                u[6],
                w[4],
                w[5],
                w[6],
                a[3],
                b[3],
                u[3],
                w[3],
                s.x,
                s.y,
                s.z,
                if a[2] > bottom { 1.0 } else { 0.0 },
            ];
            for (q, v) in row.into_iter().enumerate() {
                inp[q][c] = v;
            }
        }
    }

    /// Runs the contact law over the first `m` gathered contacts, with the widest vectors the processor has: AVX2
    /// (four contacts at once) where it is detected at run time, SSE2 otherwise. No fused
    /// multiply-add is enabled, so both give the same bits.
    pub(crate) fn compute<L: ContactLaw>(&mut self, m: usize, law: &L, dt: f64) {
        #[cfg(target_arch = "x86_64")]
        if crate::soft_sphere::isa::has_avx2() {
            // SAFETY: the processor supports AVX2, checked just above
            unsafe { compute_avx2(self, m, law, dt) };
            return;
        }
        compute_slices(self, m, law, dt);
    }

    /// The elastic energies and the virial of the first `m` contacts computed last, summed
    /// in four interleaved partial sums (contact c into sum c mod 4, combined as
    /// (s0 + s1) + (s2 + s3)): a fixed order, whatever the processor's vectors.
    pub(crate) fn sums(&self, m: usize) -> BatchSums {
        let sum = |q: usize| {
            let x = &self.out[q][..m];
            let mut acc = [0.0f64; 4];
            let mut quads = x.chunks_exact(4);
            for quad in quads.by_ref() {
                for (a, v) in acc.iter_mut().zip(quad) {
                    *a += v;
                }
            }
            for (a, v) in acc.iter_mut().zip(quads.remainder()) {
                *a += v;
            }
            (acc[0] + acc[1]) + (acc[2] + acc[3])
        };
        BatchSums {
            elastic_normal: sum(18),
            elastic_tangential: sum(19),
            virial: sum(20),
        }
    }

    /// The results of the touching pairs `part`, gathered and computed last.
    pub(crate) fn results(&self, part: std::ops::Range<usize>) -> Results<'_> {
        Results {
            who: &self.who[part],
            rows: &self.out,
        }
    }
}

/// The results of a sub-batch: `who`, and the outputs, one array per quantity (contact `c` of
/// `who` at index `c`).
pub(crate) struct Results<'a> {
    pub(crate) who: &'a [(u32, u32, u32)],
    pub(super) rows: &'a Outputs,
}

impl Results<'_> {
    /// The results of contact `c`.
    #[inline(always)]
    pub(crate) fn get(&self, c: usize) -> PairResult {
        let o = |q: usize| self.rows[q][c];
        PairResult {
            out: PairOut(std::array::from_fn(o)),
            own: std::array::from_fn(|k| if k < 9 { o(k) } else { o(k + 3) }),
            shear: Vector3::new(o(15), o(16), o(17)),
        }
    }
}

/// The contact law over the batch's slices, each a separate argument of
/// [`contact_loop`], so that the compiler knows they do not overlap and vectorises.
#[inline(always)]
fn compute_slices<L: ContactLaw>(batch: &mut Batch, m: usize, law: &L, dt: f64) {
    let [
        dx,
        dy,
        dz,
        vx,
        vy,
        vz,
        wix,
        wiy,
        wiz,
        wjx,
        wjy,
        wjz,
        ri,
        rj,
        mi,
        mj,
        sx,
        sy,
        sz,
        up,
    ] = &*batch.inp;
    let [
        fx,
        fy,
        fz,
        fdx,
        fdy,
        fdz,
        ftx,
        fty,
        ftz,
        tjx,
        tjy,
        tjz,
        tix,
        tiy,
        tiz,
        shx,
        shy,
        shz,
        en,
        et,
        vir,
    ] = &mut *batch.out;
    contact_loop(
        law,
        dt,
        &mut fx[..m],
        &mut fy[..m],
        &mut fz[..m],
        &mut fdx[..m],
        &mut fdy[..m],
        &mut fdz[..m],
        &mut ftx[..m],
        &mut fty[..m],
        &mut ftz[..m],
        &mut tjx[..m],
        &mut tjy[..m],
        &mut tjz[..m],
        &mut tix[..m],
        &mut tiy[..m],
        &mut tiz[..m],
        &mut shx[..m],
        &mut shy[..m],
        &mut shz[..m],
        &mut en[..m],
        &mut et[..m],
        &mut vir[..m],
        &dx[..m],
        &dy[..m],
        &dz[..m],
        &vx[..m],
        &vy[..m],
        &vz[..m],
        &wix[..m],
        &wiy[..m],
        &wiz[..m],
        &wjx[..m],
        &wjy[..m],
        &wjz[..m],
        &ri[..m],
        &rj[..m],
        &mi[..m],
        &mj[..m],
        &sx[..m],
        &sy[..m],
        &sz[..m],
        &up[..m],
    );
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn compute_avx2<L: ContactLaw>(batch: &mut Batch, m: usize, law: &L, dt: f64) {
    compute_slices(batch, m, law, dt);
}

/// The contact law over slices of equal length (see [`Batch`] for their meaning); inlined into
/// the SSE2 and the AVX2 variant.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn contact_loop<L: ContactLaw>(
    law: &L,
    dt: f64,
    fx: &mut [f64],
    fy: &mut [f64],
    fz: &mut [f64],
    fdx: &mut [f64],
    fdy: &mut [f64],
    fdz: &mut [f64],
    ftx: &mut [f64],
    fty: &mut [f64],
    ftz: &mut [f64],
    tjx: &mut [f64],
    tjy: &mut [f64],
    tjz: &mut [f64],
    tix: &mut [f64],
    tiy: &mut [f64],
    tiz: &mut [f64],
    shx: &mut [f64],
    shy: &mut [f64],
    shz: &mut [f64],
    en: &mut [f64],
    et: &mut [f64],
    vir: &mut [f64],
    dx: &[f64],
    dy: &[f64],
    dz: &[f64],
    vx: &[f64],
    vy: &[f64],
    vz: &[f64],
    wix: &[f64],
    wiy: &[f64],
    wiz: &[f64],
    wjx: &[f64],
    wjy: &[f64],
    wjz: &[f64],
    ri: &[f64],
    rj: &[f64],
    mi: &[f64],
    mj: &[f64],
    sx: &[f64],
    sy: &[f64],
    sz: &[f64],
    up: &[f64],
) {
    let m = dx.len();
    for c in 0..m {
        let d = Vector3::new(dx[c], dy[c], dz[c]);
        let (r_i, r_j, m_i, m_j) = (ri[c], rj[c], mi[c], mj[c]);
        let rsum = r_i + r_j;
        let dist = d.norm();
        let n = d * (1.0 / dist);
        let overlap = rsum - dist;
        // lever arms to the contact point, as LIGGGHTS: r - delta / 2
        let (ci, cj) = (r_i - 0.5 * overlap, r_j - 0.5 * overlap);
        let vrel = Vector3::new(vx[c], vy[c], vz[c]);
        let wi = Vector3::new(wix[c], wiy[c], wiz[c]);
        let wj = Vector3::new(wjx[c], wjy[c], wjz[c]);
        let vn_sep = vrel.dot(&n);
        let vt = vrel - n * vn_sep - (wi * ci + wj * cj).cross(&n);
        // R* = r_i r_j / (r_i + r_j) and m* = m_i m_j / (m_i + m_j) with one division
        let msum = m_i + m_j;
        let inv = 1.0 / (rsum * msum);
        let mut shear = Vector3::new(sx[c], sy[c], sz[c]);
        let k = law.contact(
            r_i * r_j * msum * inv,
            m_i * m_j * rsum * inv,
            overlap,
            &n,
            -vn_sep,
            &vt,
            &mut shear,
            dt,
        );
        let f = n * k.normal + k.tangential;
        let fd = n * k.damping;
        let cr = n.cross(&k.tangential);
        // grain i's torque is minus its lever arm times n x f_t
        let (tj, ti) = (cr * cj, -(cr * ci));
        fx[c] = f.x;
        fy[c] = f.y;
        fz[c] = f.z;
        fdx[c] = fd.x;
        fdy[c] = fd.y;
        fdz[c] = fd.z;
        ftx[c] = k.tangential.x;
        fty[c] = k.tangential.y;
        ftz[c] = k.tangential.z;
        tjx[c] = tj.x;
        tjy[c] = tj.y;
        tjz[c] = tj.z;
        tix[c] = ti.x;
        tiy[c] = ti.y;
        tiz[c] = ti.z;
        shx[c] = shear.x;
        shy[c] = shear.y;
        shz[c] = shear.z;
        en[c] = k.elastic_normal;
        et[c] = k.elastic_tangential;
        vir[c] = k.normal * dist * up[c];
    }
}
