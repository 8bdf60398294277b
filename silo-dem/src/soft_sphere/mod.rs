//! The soft-sphere engine: grains with translation and rotation, integrated by velocity Verlet
//! (as LIGGGHTS' `fix nve/sphere`), pair and wall contacts with tangential history, a Verlet
//! list rebuilt on displacement, and the running energy accounts of the budget.
//!
//! One step works on chunks of grains of a fixed length for the system's size (about 500:
//! [`chunk_len`]) that the worker threads ([`crate::soft_sphere::team`]) may run in parallel:
//! 1. half kick and drift (gravity work, crossings of the orifice plane, largest displacement);
//! 2. contact forces of each chunk: its touching pairs are batched and computed together
//!    (the `kernel` module); each grain's sums within its chunk are kept in pair order, the
//!    reactions on partners in later chunks are set aside;
//! 3. those reactions added in ascending pair order, then the second half kick, the powers of
//!    the damping and tangential forces, and the removal of grains below the outlet.
//!
//! On one thread, 2 and 3 are one pass (a grain is complete when its chunk is done); on several,
//! 3 gathers what 2 left with the pairs. The same terms are added in the same order either way,
//! and every sum is reduced chunk by chunk in chunk order, so results are bitwise identical
//! whatever the number of threads.
//!
//! The chunks hold neighbours only while the grains are numbered in space. The flow mixes them
//! (in silo-mini's discharge the mean index distance of a pair grows from 106 to 198 in 0.6 s,
//! and the pairs across chunks from 20% to 34%), so every [`SORT_EVERY`]-th list rebuild
//! renumbers a system of [`SORT_MIN`] grains or more layer by layer ([`spatial_order`]), as
//! LIGGGHTS' `atom_modify sort` does. The ids stay with the grains, and the pair histories are
//! carried over to the new numbers.

pub mod isa;
mod kernel;
pub mod neighbours;
pub mod team;

use std::any::Any;
use std::sync::Arc;

use nalgebra::Vector3;

use silo_model::EngineKind;

use crate::backend::{
    Accounts, ContactState, Engine, Law, MAX_WALLS, NeighbourList, Removed, Setup, State, Threads,
    WallMotion, WallSums,
};
use crate::error::DemError;
use crate::physics::contact::ContactLaw;
use crate::physics::mesh::{MAX_MESH_CONTACTS, MeshShear, MeshWall};
use crate::physics::walls::Wall;
use kernel::{Batch, PairOut, Results, SUB_BATCH};
use neighbours::chunk_len;
use team::Workers;

/// Where a removed grain is parked, far from everything, until the next list rebuild drops it.
const PARKING: f64 = 1.0e6;

/// Per-chunk sums of the contact pass, reduced in chunk order.
#[derive(Debug, Clone, Copy, Default)]
struct ContactSums {
    elastic_normal: f64,
    elastic_tangential: f64,
    /// sum over contacts of grains above the bottom of f_n times the branch length \[J\]
    virial_silo: f64,
    contacts: u64,
    walls: WallSums,
}

/// The soft-sphere engine.
pub struct SoftSphere {
    /// fixed parameters
    pub setup: Setup,
    /// the state
    pub state: State,
    /// what each pair leaves for its partner in the force pass
    pair_out: Vec<PairOut>,
    /// per grain (1 / m, 1 / I) [1/kg], [1/(kg m^2)], derived from the state
    inverse: Vec<(f64, f64)>,
    /// contact batch of the single-thread pass, and one per chunk for the parallel one
    batch: Batch,
    batches: Vec<Batch>,
    /// per chunk, the pairs that touched in the last force pass (ascending): the only pairs
    /// whose history can be non-zero
    touched: Vec<Vec<u32>>,
    /// `touched` holds the last pass's pairs of the current list (false until a pass has run
    /// on it)
    touched_valid: bool,
    /// packed copies of the grains for the force pass (see [`Grains`])
    xr: Vec<[f64; 4]>,
    vw: Vec<[f64; 8]>,
    /// per grain, its sums within its own chunk: its own contacts and the reactions of pairs in
    /// the chunk (zero between steps)
    local: Vec<Reaction>,
    /// per grain, the reactions received from pairs in other chunks (single-thread pass; zero
    /// between steps)
    remote: Vec<Reaction>,
    pub(crate) pool: Option<Arc<Workers>>,
    /// per mesh, each grain's candidate triangles (built with the lists)
    mesh_cand: Vec<Candidates>,
    /// the mesh contacts' forces of the last pass, per chunk (one list on one thread)
    mesh_hits: Vec<Vec<MeshHit>>,
    /// the last step ([`SoftSphere::step_ahead`]) has also made the next step's first half
    /// kick and drift; the largest squared displacement since the last rebuild it left [m^2]
    ahead: Option<f64>,
    /// per mesh, the loads on its triangles
    mesh_loads: Vec<MeshLoads>,
}

/// Each grain's candidate triangles of one mesh: those within reach at the last list rebuild,
/// ascending, `tri[start[i]..start[i + 1]]`.
#[derive(Debug, Clone, Default)]
struct Candidates {
    start: Vec<u32>,
    tri: Vec<u32>,
}

impl Candidates {
    #[inline]
    fn of(&self, i: usize) -> &[u32] {
        match self.start.get(i + 1) {
            Some(&end) => &self.tri[self.start[i] as usize..end as usize],
            None => &[],
        }
    }
}

/// The force of one mesh contact on its grain \[N\], for the loads on the triangles.
#[derive(Debug, Clone, Copy)]
struct MeshHit {
    mesh: u32,
    tri: u32,
    f: Vector3<f64>,
}

/// What the grains put on the triangles of one mesh wall. A contact at an edge or a vertex
/// loads the triangle that counted it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshLoads {
    /// force of the grains on each triangle in the last force pass \[N\]
    pub force: Vec<Vector3<f64>>,
    /// sum of `force * dt` over the steps since the last [`SoftSphere::reset_mesh_loads`] [N s]
    pub impulse: Vec<Vector3<f64>>,
    /// time over which `impulse` was summed \[s\]
    pub time: f64,
}

impl MeshLoads {
    /// The time-averaged force on each triangle since the last reset (the last pass's, if no
    /// time has passed) \[N\].
    pub fn mean_force(&self) -> Vec<Vector3<f64>> {
        if self.time > 0.0 {
            self.impulse.iter().map(|j| j / self.time).collect()
        } else {
            self.force.clone()
        }
    }
}

/// The slices of one chunk of rows in the parallel force pass.
struct RowUnit<'a> {
    rows: std::ops::Range<usize>,
    k0: usize,
    shear: &'a mut [Vector3<f64>],
    out: &'a mut [PairOut],
    local: &'a mut [Reaction],
    wall_shear: &'a mut [Vector3<f64>],
    mesh_shear: &'a mut [Vec<MeshShear>],
    hits: &'a mut Vec<MeshHit>,
    batch: &'a mut Batch,
    touched: &'a mut Vec<u32>,
}

/// Fixed parameters every pass needs.
struct Env<'a> {
    dt: f64,
    gravity: Vector3<f64>,
    bottom: f64,
    removal_z: f64,
    walls: &'a [Wall],
    meshes: &'a [Arc<MeshWall>],
    motion: &'a [WallMotion],
}

fn env<'a>(setup: &'a Setup, motion: &'a [WallMotion]) -> Env<'a> {
    Env {
        dt: setup.dt,
        gravity: setup.gravity,
        bottom: setup.bottom_z,
        removal_z: setup.removal_z,
        walls: &setup.walls,
        meshes: &setup.meshes,
        motion,
    }
}

/// The grains, read-only, as the force pass sees them: packed per grain so that a partner costs
/// two cache lines, written by the kick-drift pass.
struct Grains<'a> {
    /// (x, y, z, r)
    xr: &'a [[f64; 4]],
    /// (v_x, v_y, v_z, m, w_x, w_y, w_z, 0) at the half step
    vw: &'a [[f64; 8]],
}

#[inline(always)]
fn v3(a: &[f64]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// Contact sums of a grain, flat: force, its damping part, its tangential part, and torque,
/// 3 components each. Flat, so that every sum into it is the same element-wise loop: a sum
/// that read back in other pieces than the last one wrote would stall on a failed store
/// forward.
#[derive(Debug, Clone, Copy, Default)]
struct Reaction([f64; 12]);

impl Reaction {
    /// Adds the reaction of one pair on its partner.
    #[inline(always)]
    fn add(&mut self, t: &PairOut) {
        for (s, o) in self.0.iter_mut().zip(&t.0) {
            *s -= o;
        }
    }

    /// Adds what a pair gives its first grain (force, damping and tangential parts, torque).
    #[inline(always)]
    fn add_own(&mut self, own: &[f64; 12]) {
        for (s, o) in self.0.iter_mut().zip(own) {
            *s += o;
        }
    }

    /// Adds `plus` to the force, damping and tangential sums and subtracts `minus` from the
    /// torque.
    #[inline(always)]
    fn add_parts(&mut self, plus: &[f64], minus: &Vector3<f64>) {
        for (s, o) in self.0[..9].iter_mut().zip(plus) {
            *s += o;
        }
        for (s, o) in self.0[9..].iter_mut().zip(minus.iter()) {
            *s -= o;
        }
    }

    /// Adds a wall contact's force `f`, its damping part `fd`, its tangential part `ft`, and
    /// the torque `-tq`.
    #[inline(always)]
    fn add_wall(
        &mut self,
        f: &Vector3<f64>,
        fd: &Vector3<f64>,
        ft: &Vector3<f64>,
        tq: &Vector3<f64>,
    ) {
        let plus = [f.x, f.y, f.z, fd.x, fd.y, fd.z, ft.x, ft.y, ft.z];
        self.add_parts(&plus, tq);
    }

    /// Component `q` (0 force, 1 damping, 2 tangential, 3 torque) as a vector.
    #[inline(always)]
    fn part(&self, q: usize) -> Vector3<f64> {
        Vector3::new(self.0[3 * q], self.0[3 * q + 1], self.0[3 * q + 2])
    }
}

impl ContactState {
    fn add(&mut self, s: &ContactSums) {
        self.elastic_normal += s.elastic_normal;
        self.elastic_tangential += s.elastic_tangential;
        self.virial_silo += s.virial_silo;
        self.contacts += s.contacts;
        self.walls.add(&s.walls);
    }
}

/// Everything the force pass reads.
struct Ctx<'a> {
    grains: Grains<'a>,
    start: &'a [u32],
    partner: &'a [u32],
    alive: &'a [bool],
    wall_on: &'a [bool],
    wall_near: &'a [u8],
    mesh_cand: &'a [Candidates],
}

/// Where the force pass puts the reaction of a pair on its partner.
trait Sink {
    /// pair `k` (global index) touches; `j` is the partner, in a later chunk
    fn touch(&mut self, k: usize, j: usize, out: &PairOut);
    /// pair `k` has stopped touching (or touches nothing since the list was built)
    fn apart(&mut self, k: usize);
}

/// One thread: reactions on partners in later chunks summed straight into them.
struct SerialSink<'a> {
    remote: &'a mut [Reaction],
}

impl Sink for SerialSink<'_> {
    #[inline(always)]
    fn touch(&mut self, _k: usize, j: usize, out: &PairOut) {
        self.remote[j].add(out);
    }
    #[inline(always)]
    fn apart(&mut self, _k: usize) {}
}

/// Several threads: reactions on partners in later chunks left with the pair.
struct ParallelSink<'a> {
    out: &'a mut [PairOut],
    k0: usize,
}

impl Sink for ParallelSink<'_> {
    #[inline(always)]
    fn touch(&mut self, k: usize, _j: usize, out: &PairOut) {
        self.out[k - self.k0] = *out;
    }
    /// Clears the pair's slot (only the slots of pairs with partners in later chunks are
    /// read; clearing the others costs nothing).
    #[inline(always)]
    fn apart(&mut self, k: usize) {
        self.out[k - self.k0] = PairOut::default();
    }
}

/// The contact forces of one chunk of rows (grains `rows` with their partners j > i, and their
/// walls): touching pairs are batched and computed together, then read back in pair order into
/// the chunk's sums (`local`, one per row: each grain's own contacts and the reactions of pairs
/// within the chunk, in pair order) and the `sink` (partners in later chunks). `shear` holds
/// the chunk's pairs (from pair `k0`), `wall_shear` its rows' wall histories.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn chunk_forces<L: ContactLaw, S: Sink>(
    law: &L,
    env: &Env,
    ctx: &Ctx,
    rows: std::ops::Range<usize>,
    k0: usize,
    shear: &mut [Vector3<f64>],
    wall_shear: &mut [Vector3<f64>],
    mesh_shear: &mut [Vec<MeshShear>],
    hits: &mut Vec<MeshHit>,
    local: &mut [Reaction],
    batch: &mut Batch,
    (prev, valid): (&mut Vec<u32>, bool),
    sink: &mut S,
) -> ContactSums {
    let g = &ctx.grains;
    let (row0, rows_end) = (rows.start, rows.end);
    let nw = env.walls.len();
    let nm = env.meshes.len();
    batch.reset(ctx.start[rows.end] as usize - k0);
    {
        let who = &mut batch.who[..];
        let mut m = 0usize;
        for i in rows.clone() {
            let xri = &g.xr[i];
            for k in ctx.start[i] as usize..ctx.start[i + 1] as usize {
                let j = ctx.partner[k] as usize;
                let xrj = &g.xr[j];
                let d = [xri[0] - xrj[0], xri[1] - xrj[1], xri[2] - xrj[2]];
                let rsum = xri[3] + xrj[3];
                let t = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < rsum * rsum;
                // written always, kept only if touching: no branch (whether a pair touches
                // is as good as random, and a branch on it would be mispredicted half the time)
                who[m] = (i as u32, j as u32, k as u32);
                m += t as usize;
            }
        }
        batch.len = m;
        // a pair that has just parted loses its history, and leaves nothing for its partner:
        // the pairs that touched in the last pass (`prev`, ascending) but not in this one. Only
        // those can hold anything; after a rebuild (`!valid`) every pair not touching is
        // cleared once.
        let now = &batch.who[..m];
        let mut q = 0usize;
        let mut part = |k: usize| {
            shear[k - k0] = Vector3::zeros();
            sink.apart(k);
        };
        if valid {
            for &kp in prev.iter() {
                let kp = kp as usize;
                while q < m && (now[q].2 as usize) < kp {
                    q += 1;
                }
                if q == m || now[q].2 as usize != kp {
                    part(kp);
                }
            }
        } else {
            for k in k0..ctx.start[rows.end] as usize {
                if q < m && now[q].2 as usize == k {
                    q += 1;
                } else {
                    part(k);
                }
            }
        }
        prev.clear();
        prev.extend(now.iter().map(|w| w.2));
    }
    let mut sums = ContactSums::default();
    // grain i's own contacts are consecutive and come after every reaction it receives from
    // the chunk (those come from rows < i): its sums are loaded once, summed in registers and
    // stored once, in the same order as one by one
    let (mut row, mut own) = (usize::MAX, Reaction::default());
    // the touching pairs go through the kernel in sub-batches small enough that their inputs
    // and outputs stay in the first-level cache between the gather, the law and the read-back
    for part in (0..batch.len).step_by(SUB_BATCH) {
        let part = part..(part + SUB_BATCH).min(batch.len);
        batch.gather(part.clone(), (g.xr, g.vw), shear, k0, env.bottom);
        batch.compute(part.len(), law, env.dt);
        let b = batch.sums(part.len());
        sums.elastic_normal += b.elastic_normal;
        sums.elastic_tangential += b.elastic_tangential;
        sums.virial_silo += b.virial;
        sums.contacts += part.len() as u64;
        let results = batch.results(part);
        let at = (k0, rows_end, row0);
        read_back(&results, at, shear, local, sink, (&mut row, &mut own));
    }
    if row != usize::MAX {
        local[row - row0] = own;
    }
    for i in rows {
        let l = i - row0;
        let hist = &mut wall_shear[l * nw..(l + 1) * nw];
        let near = ctx.wall_near[i];
        if !ctx.alive[i] || near == 0 {
            // a grain with no wall within reach since the last rebuild holds no wall history
            // once the first pass after the rebuild has cleared it (and a removed grain's was
            // cleared when it was removed)
            if valid {
                continue;
            }
            for h in hist.iter_mut() {
                *h = Vector3::zeros();
            }
            for h in &mut mesh_shear[l * nm..(l + 1) * nm] {
                h.clear();
            }
            continue;
        }
        let (xri, vwi) = (&g.xr[i], &g.vw[i]);
        let (xi, ri) = (v3(xri), xri[3]);
        let (vi, mi, wi) = (v3(vwi), vwi[3], v3(&vwi[4..]));
        let o = &mut local[l];
        for (w, wall) in env.walls.iter().enumerate() {
            if let Wall::Mesh { index: m } = *wall {
                let h = &mut mesh_shear[l * nm + m];
                if ctx.wall_on[w] && near & (1 << w) != 0 {
                    let grain = (xi, ri, vi, mi, wi);
                    let cand = ctx.mesh_cand[m].of(i);
                    mesh_forces(law, env, (m, w), cand, grain, h, o, &mut sums, hits);
                } else {
                    h.clear();
                }
                continue;
            }
            let mv = &env.motion[w];
            // a moving wall is its rest shape, displaced: seen from the wall, the grain is at
            // x - offset and moves at v - u
            let contact = if ctx.wall_on[w] && near & (1 << w) != 0 {
                wall.contact(&(xi - mv.offset), ri)
            } else {
                None
            };
            let Some(wc) = contact else {
                hist[w] = Vector3::zeros();
                continue;
            };
            let grain = (xi, ri, vi, mi, wi);
            let at = (wc.point, wc.normal, wc.overlap);
            wall_contact(law, env, w, grain, at, &mut hist[w], o, &mut sums);
        }
    }
    sums
}

/// Reads a sub-batch's `results` back in pair order: each pair's new displacement into `shear`
/// (from pair `k0`), what it gives its grain i into the sums held (`row` and its sums `own`,
/// stored into `local` when the row changes), and what it gives its partner into `local`
/// (rows `row0..rows_end`) or the `sink` (later chunks).
#[inline(always)]
fn read_back<S: Sink>(
    results: &Results,
    (k0, rows_end, row0): (usize, usize, usize),
    shear: &mut [Vector3<f64>],
    local: &mut [Reaction],
    sink: &mut S,
    (row, own): (&mut usize, &mut Reaction),
) {
    #[cfg(target_arch = "x86_64")]
    if crate::soft_sphere::isa::has_avx2() {
        // SAFETY: the processor supports AVX2, checked just above
        unsafe {
            read_back_avx2(
                results,
                (k0, rows_end, row0),
                shear,
                local,
                sink,
                (row, own),
            )
        };
        return;
    }
    for (c, &(i, j, k)) in results.who.iter().enumerate() {
        let (i, j, k) = (i as usize, j as usize, k as usize);
        if i != *row {
            if *row != usize::MAX {
                local[*row - row0] = *own;
            }
            (*row, *own) = (i, local[i - row0]);
        }
        let r = results.get(c);
        shear[k - k0] = r.shear;
        own.add_own(&r.own);
        if j < rows_end {
            local[j - row0].add(&r.out);
        } else {
            sink.touch(k, j, &r.out);
        }
    }
}

/// [`read_back`] with AVX2: four contacts' results turned into rows at a time, and every sum
/// of 12 values made as three additions of four (the same additions as one by one, so the
/// same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn read_back_avx2<S: Sink>(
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

/// The contact forces of one chunk in the parallel pass: [`chunk_forces`] with the reactions
/// on partners in later chunks left with the pairs.
#[inline(always)]
fn row_unit<L: ContactLaw>(law: &L, env: &Env, ctx: &Ctx, u: RowUnit, valid: bool) -> ContactSums {
    let mut sink = ParallelSink {
        out: u.out,
        k0: u.k0,
    };
    u.hits.clear();
    chunk_forces(
        law,
        env,
        ctx,
        u.rows,
        u.k0,
        u.shear,
        u.wall_shear,
        u.mesh_shear,
        u.hits,
        u.local,
        u.batch,
        (u.touched, valid),
        &mut sink,
    )
}

/// [`row_unit`] compiled for AVX2 (see [`crate::soft_sphere::isa`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn row_unit_avx2<L: ContactLaw>(
    law: &L,
    env: &Env,
    ctx: &Ctx,
    u: RowUnit,
    valid: bool,
) -> ContactSums {
    row_unit(law, env, ctx, u, valid)
}

/// One contact of a grain with wall `w` at `(point, normal, overlap)` (in the wall's rest
/// frame), with the tangential history `shear`: the law's forces on the grain (added to `o`)
/// and the accounts (the wall's force and power, the damping and tangential powers relative to
/// the wall, elastic energy, the virial, the count). Returns the force on the grain \[N\].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn wall_contact<L: ContactLaw>(
    law: &L,
    env: &Env,
    w: usize,
    (xi, ri, vi, mi, wi): GrainView,
    (point, nrm, overlap): (Vector3<f64>, Vector3<f64>, f64),
    shear: &mut Vector3<f64>,
    o: &mut Reaction,
    sums: &mut ContactSums,
) -> Vector3<f64> {
    let mv = &env.motion[w];
    let u = mv.surface_velocity(&(point + mv.offset));
    let ci = ri - 0.5 * overlap;
    let vrel = vi - u;
    let vn_sep = vrel.dot(&nrm);
    let vt = vrel - nrm * vn_sep - (wi * ci).cross(&nrm);
    let c = law.contact(ri, mi, overlap, &nrm, -vn_sep, &vt, shear, env.dt);
    let f = nrm * c.normal + c.tangential;
    let fd = nrm * c.damping;
    o.add_wall(&f, &fd, &c.tangential, &(nrm.cross(&c.tangential) * ci));
    let ws = &mut sums.walls;
    ws.force[w] += f;
    ws.power[w] += f.dot(&u);
    ws.damping_power += fd.dot(&u);
    ws.tangential_power += c.tangential.dot(&u);
    sums.elastic_normal += c.elastic_normal;
    sums.elastic_tangential += c.elastic_tangential;
    if xi.z > env.bottom {
        sums.virial_silo += c.normal * (ri - overlap);
    }
    sums.contacts += 1;
    f
}

/// A grain (centre, radius, velocity, mass, angular velocity) as a wall contact sees it.
type GrainView = (Vector3<f64>, f64, Vector3<f64>, f64, Vector3<f64>);

/// The contacts of one grain with mesh `m` (wall `w`) among its candidate triangles, with the
/// same law and accounts as an analytic wall's. The history of each contact is the one kept for
/// its triangle, else (the contact has moved on to a neighbouring triangle, across an edge)
/// that of an adjacent triangle no other contact claims, so that a grain sliding over a mesh
/// keeps its tangential spring.
#[allow(clippy::too_many_arguments)]
fn mesh_forces<L: ContactLaw>(
    law: &L,
    env: &Env,
    (m, w): (usize, usize),
    cand: &[u32],
    (xi, ri, vi, mi, wi): GrainView,
    hist: &mut Vec<MeshShear>,
    o: &mut Reaction,
    sums: &mut ContactSums,
    hits: &mut Vec<MeshHit>,
) {
    let mw = &env.meshes[m];
    let mv = &env.motion[w];
    let set = mw.contacts(&(xi - mv.offset), ri, cand);
    if set.is_empty() && hist.is_empty() {
        return;
    }
    let none = MeshShear {
        tri: u32::MAX,
        shear: Vector3::zeros(),
    };
    let mut old = [none; MAX_MESH_CONTACTS];
    let n_old = hist.len().min(MAX_MESH_CONTACTS);
    old[..n_old].copy_from_slice(&hist[..n_old]);
    hist.clear();
    let mut claimed = [false; MAX_MESH_CONTACTS];
    let mut shear: [Option<Vector3<f64>>; MAX_MESH_CONTACTS] = [None; MAX_MESH_CONTACTS];
    for (k, c) in set.iter().enumerate() {
        if let Some(j) = old[..n_old].iter().position(|h| h.tri == c.tri) {
            claimed[j] = true;
            shear[k] = Some(old[j].shear);
        }
    }
    for (k, c) in set.iter().enumerate() {
        if shear[k].is_none()
            && let Some(j) =
                (0..n_old).find(|&j| !claimed[j] && mw.mesh.adjacent(old[j].tri, c.tri))
        {
            claimed[j] = true;
            shear[k] = Some(old[j].shear);
        }
    }
    for (k, wc) in set.iter().enumerate() {
        let mut s = shear[k].unwrap_or_else(Vector3::zeros);
        let grain = (xi, ri, vi, mi, wi);
        let at = (wc.point, wc.normal, wc.overlap);
        let f = wall_contact(law, env, w, grain, at, &mut s, o, sums);
        hist.push(MeshShear {
            tri: wc.tri,
            shear: s,
        });
        hits.push(MeshHit {
            mesh: m as u32,
            tri: wc.tri,
            f,
        });
    }
}

/// Sizes the per-chunk touching lists (`SoftSphere::touched`) for a pass over `chunks` chunks,
/// and returns whether they hold the last pass on the current list (`valid`; after this pass
/// they will).
fn start_touched(touched: &mut Vec<Vec<u32>>, valid: &mut bool, chunks: usize) -> bool {
    touched.resize_with(chunks, Vec::new);
    std::mem::replace(valid, true)
}

/// Completes a grain: the reactions from other chunks (`remote`) plus the sums from its own
/// chunk (`local`), always added in that order; then (if `kick`) the second half kick, the
/// powers of its damping and tangential forces at the full-step velocity, and whether it has
/// fallen below the outlet. The force and torque are stored, except for a grain that stays
/// and, with `ahead`, makes the next step's first half kick and drift with them (see
/// [`SoftSphere::step_ahead`]; its sums are added to the second item).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn finish(
    env: &Env,
    kick: bool,
    remote: &Reaction,
    local: &Reaction,
    alive: bool,
    (inv_m, inv_i): (f64, f64),
    pos: &mut Vector3<f64>,
    vel: &mut Vector3<f64>,
    omega: &mut Vector3<f64>,
    force: &mut Vector3<f64>,
    torque: &mut Vector3<f64>,
    powers: &mut (f64, f64),
    ahead: Option<(Drift, &mut DriftSums)>,
) -> bool {
    let mut sum = [0.0; 12];
    for (s, (r, l)) in sum.iter_mut().zip(remote.0.iter().zip(&local.0)) {
        *s = r + l;
    }
    let sum = Reaction(sum);
    let (f, fd, ft, tq) = (sum.part(0), sum.part(1), sum.part(2), sum.part(3));
    if !kick || !alive {
        (*force, *torque) = (f, tq);
        return false;
    }
    let dt = env.dt;
    // the new velocities are computed in registers and stored once: reading them back from
    // memory right after a partial store stalls the pipeline (a failed store forward)
    let v = *vel + (f * inv_m + env.gravity) * (0.5 * dt);
    let w = *omega + tq * (0.5 * dt * inv_i);
    powers.0 += fd.dot(&v);
    powers.1 += ft.dot(&v) + tq.dot(&w);
    let gone = pos.z < env.removal_z;
    (*vel, *omega) = match ahead {
        // the next step's first half kick uses the force and torque here, and its force pass
        // replaces them before anything reads them: they are not stored
        Some((grain, sums)) if !gone => {
            let consts = (dt, &env.gravity, env.bottom);
            kick_drift_grain(consts, (inv_m, inv_i), (&f, &tq), (v, w), pos, grain, sums)
        }
        _ => {
            (*force, *torque) = (f, tq);
            (v, w)
        }
    };
    gone
}

/// What the first half kick and the drift of a chunk's grains add up: the gravity work \[J\],
/// the kinetic energy \[J\] and the mass \[kg\] that crossed the bottom downwards (net), the
/// largest squared displacement since the last rebuild [m^2], and the grains drifted [-].
#[derive(Debug, Clone, Copy, Default)]
struct DriftSums {
    gravity_work: f64,
    orifice_kinetic: f64,
    orifice_mass: f64,
    max_d2: f64,
    grains: usize,
}

impl DriftSums {
    /// Adds a chunk's sums to the accounts, and its largest squared displacement and its
    /// grains to the pass's `(largest, grains)`.
    fn book(&self, accounts: &mut Accounts, (max_d2, grains): &mut (f64, usize)) {
        accounts.gravity_work += self.gravity_work;
        accounts.orifice_kinetic += self.orifice_kinetic;
        accounts.orifice_mass += self.orifice_mass;
        *max_d2 = max_d2.max(self.max_d2);
        *grains += self.grains;
    }
}

/// What the drift of one grain needs besides its centre: its centre at the last rebuild \[m\],
/// its packed copies (see [`Grains`]) and its mass \[kg\].
struct Drift<'a> {
    ref_pos: &'a Vector3<f64>,
    xr: &'a mut [f64; 4],
    vw: &'a mut [f64; 8],
    mass: f64,
}

/// The first half kick of one grain from its force and torque (`f`, `tq`) and its drift:
/// v += dt/2 (f/m + g), w += dt/2 tq/I, x += dt v. With `(dt, gravity, bottom height)`,
/// `(1/m, 1/I)` and the velocities `(v, w)` before the kick; returns them after it. The sums
/// go to `sums`. The same operations whether the drift is a pass of its own or made with the
/// last step's second half kick.
#[inline(always)]
fn kick_drift_grain(
    (dt, g, bottom): (f64, &Vector3<f64>, f64),
    (inv_m, inv_i): (f64, f64),
    (f, tq): (&Vector3<f64>, &Vector3<f64>),
    (v, w): (Vector3<f64>, Vector3<f64>),
    pos: &mut Vector3<f64>,
    grain: Drift,
    sums: &mut DriftSums,
) -> (Vector3<f64>, Vector3<f64>) {
    let m = grain.mass;
    let v = v + (f * inv_m + g) * (0.5 * dt);
    let w = w + tq * (0.5 * dt * inv_i);
    let step = v * dt;
    let z_old = pos.z;
    let p = *pos + step;
    sums.gravity_work += m * g.dot(&step);
    if (z_old >= bottom) != (p.z >= bottom) {
        let ke = 0.5 * m * v.norm_squared() + 0.5 * w.norm_squared() / inv_i;
        let sign = if p.z < bottom { 1.0 } else { -1.0 };
        sums.orifice_kinetic += sign * ke;
        sums.orifice_mass += sign * m;
    }
    sums.max_d2 = sums.max_d2.max((p - grain.ref_pos).norm_squared());
    sums.grains += 1;
    *pos = p;
    // the radius and the mass in the packed copies stay as the last rebuild wrote them
    grain.xr[..3].copy_from_slice(&[p.x, p.y, p.z]);
    grain.vw[..3].copy_from_slice(&[v.x, v.y, v.z]);
    grain.vw[4..7].copy_from_slice(&[w.x, w.y, w.z]);
    (v, w)
}

/// What a fused force pass leaves in [`SoftSphere::ahead`]: the largest squared displacement,
/// if it drifted any grain (`(largest, grains)` as [`DriftSums::book`] sums them). A pass that
/// drifted none (the last grains left the silo in it) leaves the state as a plain step does,
/// and the engine is not ahead.
fn ahead(fuse: bool, (max_d2, grains): (f64, usize)) -> Option<f64> {
    (fuse && grains > 0).then_some(max_d2)
}

/// A chunk of one per-grain vector array.
type V3s<'a> = &'a mut [Vector3<f64>];
/// The chunk of the kick-drift pass: index, (positions, velocities), angular velocities, and
/// the packed copies.
type DriftChunk<'a> = (
    usize,
    (
        ((V3s<'a>, V3s<'a>), V3s<'a>),
        (&'a mut [[f64; 4]], &'a mut [[f64; 8]]),
    ),
);
/// The chunk of the gather pass: index, forces, torques, velocities, angular velocities, the
/// reactions from inside the chunk, and the positions and packed copies.
type GatherChunk<'a> = (
    usize,
    (
        ((((V3s<'a>, V3s<'a>), V3s<'a>), V3s<'a>), &'a mut [Reaction]),
        (V3s<'a>, (&'a mut [[f64; 4]], &'a mut [[f64; 8]])),
    ),
);

/// Grains fewer than this keep their numbering at a rebuild: their arrays fit in a core's
/// cache, where the order of the grains costs nothing.
pub const SORT_MIN: usize = 1024;

/// Every this many list rebuilds (counting from the first), a system of [`SORT_MIN`] grains or
/// more is renumbered in space ([`spatial_order`]). The flow mixes the grains over hundreds of
/// milliseconds and a rebuild comes every few: renumbering at every rebuild would only cost.
pub const SORT_EVERY: u64 = 16;

/// The runs of grains a rebuild moves down in place, as (first old index, first new index,
/// grains), or `None` where it renumbers them (see [`SoftSphere::rebuild`]).
type Runs = Option<Vec<(usize, usize, usize)>>;

/// `f(i, &mut v[i])` for every element of a per-grain array, chunk by chunk ([`chunk_len`]), on
/// the workers if any.
fn per_chunk<T: Send>(pool: Option<&Workers>, v: &mut [T], f: impl Fn(usize, &mut T) + Sync) {
    let ch = chunk_len(v.len());
    let chunk = |(c, part): (usize, &mut [T])| {
        for (l, x) in part.iter_mut().enumerate() {
            f(c * ch + l, x);
        }
    };
    let parts = v.chunks_mut(ch).enumerate();
    match pool {
        Some(p) => {
            p.map(parts.collect(), chunk);
        }
        None => parts.for_each(chunk),
    }
}

/// The grains still in the simulation in the order a rebuild gives them. With `sort` and
/// [`SORT_MIN`] grains or more: by cells of two largest radii, layer by layer from the bottom
/// (z, then y, then x; ties by index), so that a grain's partners lie close to it in the arrays
/// and mostly in its own chunk, whatever mixing the flow has done since the grains were
/// numbered. Otherwise in index order. It depends on the positions alone (not on the threads),
/// so runs stay bitwise identical on any number of threads and through a resume.
pub fn spatial_order(
    pos: &[Vector3<f64>],
    radius: &[f64],
    alive: &[bool],
    sort: bool,
) -> Vec<usize> {
    let mut order: Vec<usize> = (0..pos.len()).filter(|&i| alive[i]).collect();
    if !sort || order.len() < SORT_MIN {
        return order;
    }
    let h = 2.0 * order.iter().map(|&i| radius[i]).fold(0.0, f64::max);
    let mut low = Vector3::repeat(f64::INFINITY);
    for &i in &order {
        low = low.inf(&pos[i]);
    }
    let cell = |x: f64, l: f64| ((x - l) / h).floor().clamp(0.0, 2.0e6) as u64;
    let mut keyed: Vec<(u64, usize)> = order
        .iter()
        .map(|&i| {
            let p = pos[i];
            let key = (cell(p.z, low.z) << 42) | (cell(p.y, low.y) << 21) | cell(p.x, low.x);
            (key, i)
        })
        .collect();
    keyed.sort_unstable();
    order.clear();
    order.extend(keyed.into_iter().map(|(_, i)| i));
    order
}

impl SoftSphere {
    /// An engine over `state`. A state without a matching Verlet list (a fresh one) gets its
    /// list built before the first step; [`Self::prime`] computes its first forces.
    pub fn new(setup: Setup, state: State) -> Result<SoftSphere, rayon::ThreadPoolBuildError> {
        let pool = if setup.threads > 1 {
            Some(Arc::new(Workers::new(setup.threads)?))
        } else {
            None
        };
        let mut engine = SoftSphere {
            setup,
            state,
            pair_out: Vec::new(),
            inverse: Vec::new(),
            batch: Batch::default(),
            batches: Vec::new(),
            touched: Vec::new(),
            touched_valid: false,
            xr: Vec::new(),
            vw: Vec::new(),
            local: Vec::new(),
            remote: Vec::new(),
            pool,
            mesh_cand: Vec::new(),
            mesh_hits: Vec::new(),
            mesh_loads: Vec::new(),
            ahead: None,
        };
        if engine.state.list.start.len() != engine.state.pos.len() + 1 {
            engine.state.dirty = true;
        } else {
            // the rows across chunks depend on the chunk size this build was made with, not
            // on the build that wrote a checkpoint
            engine.state.list.transpose_rows();
        }
        let (n, nm) = (engine.state.pos.len(), engine.setup.meshes.len());
        if engine.state.mesh_shear.len() != n * nm {
            engine.state.mesh_shear = vec![Vec::new(); n * nm];
        }
        engine.mesh_loads = engine
            .setup
            .meshes
            .iter()
            .map(|m| MeshLoads {
                force: vec![Vector3::zeros(); m.mesh.len()],
                impulse: vec![Vector3::zeros(); m.mesh.len()],
                time: 0.0,
            })
            .collect();
        if nm > 0 && !engine.state.dirty {
            // a resumed state keeps its lists: the candidates are found afresh, within a
            // reach that covers what its grains and walls may still move before the next
            // rebuild (a superset changes no force: contacts are summed by triangle)
            engine.build_mesh_candidates(2.0 * engine.setup.skin);
        }
        engine.refresh_inverse();
        Ok(engine)
    }

    /// A fresh state: grains at rest at `pos` with radii `radius` and density `density`.
    pub fn initial_state(
        pos: Vec<Vector3<f64>>,
        radius: Vec<f64>,
        id: Vec<u32>,
        density: f64,
        walls: usize,
    ) -> State {
        let n = pos.len();
        let mass = radius
            .iter()
            .map(|r| density * 4.0 / 3.0 * std::f64::consts::PI * r * r * r)
            .collect();
        State {
            vel: vec![Vector3::zeros(); n],
            omega: vec![Vector3::zeros(); n],
            force: vec![Vector3::zeros(); n],
            torque: vec![Vector3::zeros(); n],
            pos,
            radius,
            mass,
            id,
            alive: vec![true; n],
            wall_shear: vec![Vector3::zeros(); n * walls],
            mesh_shear: Vec::new(),
            wall_on: vec![true; walls],
            wall_near: Vec::new(),
            wall_motion: vec![WallMotion::default(); walls],
            list: NeighbourList::default(),
            dirty: true,
            step: 0,
            time: 0.0,
            accounts: Accounts::default(),
            contact: ContactState::default(),
            rebuilds: 0,
        }
    }

    /// The walls' motions, copied for a pass.
    fn motion(&self) -> [WallMotion; MAX_WALLS] {
        let mut m = [WallMotion::default(); MAX_WALLS];
        m[..self.state.wall_motion.len()].copy_from_slice(&self.state.wall_motion);
        m
    }

    /// Moves wall `w` to `offset` with velocity `velocity` and radial rate `radial_rate` (for
    /// the next force pass). A wall that has travelled half the skin since the last rebuild
    /// marks the lists for a rebuild (with the grains' half skin, nothing comes within reach
    /// unseen).
    pub fn move_wall(
        &mut self,
        w: usize,
        offset: Vector3<f64>,
        velocity: Vector3<f64>,
        radial_rate: f64,
    ) {
        let m = &mut self.state.wall_motion[w];
        m.travel += (offset - m.offset).norm();
        m.offset = offset;
        m.velocity = velocity;
        m.radial_rate = radial_rate;
        if m.travel > 0.5 * self.setup.skin {
            self.state.dirty = true;
        }
    }

    /// Replaces wall `w`'s rest shape by one that differs from it by at most `travel` at any
    /// point \[m\] (a gate's rim moving), keeping the contact history.
    pub fn reshape_wall(&mut self, w: usize, wall: Wall, travel: f64) {
        self.setup.walls[w] = wall;
        let m = &mut self.state.wall_motion[w];
        m.travel += travel.abs();
        if m.travel > 0.5 * self.setup.skin {
            self.state.dirty = true;
        }
    }

    /// Grains still in the simulation.
    pub fn alive_count(&self) -> usize {
        self.state.alive.iter().filter(|a| **a).count()
    }

    /// Switches a wall on or off (its contact history is cleared).
    pub fn set_wall(&mut self, w: usize, on: bool) {
        self.state.wall_on[w] = on;
        let nw = self.setup.walls.len();
        for i in 0..self.state.pos.len() {
            self.state.wall_shear[i * nw + w] = Vector3::zeros();
        }
        if let Wall::Mesh { index } = self.setup.walls[w] {
            let nm = self.setup.meshes.len();
            for i in 0..self.state.pos.len() {
                self.state.mesh_shear[i * nm + index].clear();
            }
        }
    }

    /// The loads on the triangles of mesh `m` (`Setup::meshes\[m\]`).
    pub fn mesh_loads(&self, m: usize) -> Option<&MeshLoads> {
        self.mesh_loads.get(m)
    }

    /// Starts the time averages of the loads on the meshes' triangles afresh.
    pub fn reset_mesh_loads(&mut self) {
        for l in &mut self.mesh_loads {
            l.impulse.iter_mut().for_each(|j| *j = Vector3::zeros());
            l.time = 0.0;
        }
    }

    /// The mesh contacts' forces of the last pass onto the triangles (in chunk order, then
    /// grain order: the same sums on any number of threads); a step (`kick`) adds them to the
    /// time averages.
    fn collect_mesh_loads(&mut self, kick: bool) {
        for l in &mut self.mesh_loads {
            l.force.iter_mut().for_each(|f| *f = Vector3::zeros());
        }
        for hits in &self.mesh_hits {
            for h in hits {
                self.mesh_loads[h.mesh as usize].force[h.tri as usize] -= h.f;
            }
        }
        if kick {
            let dt = self.setup.dt;
            for l in &mut self.mesh_loads {
                for (j, f) in l.impulse.iter_mut().zip(&l.force) {
                    *j += f * dt;
                }
                l.time += dt;
            }
        }
    }

    /// Finds each grain's candidate triangles of every mesh: those within its radius plus
    /// `extra` of its centre, seen from the mesh's wall where it stands now.
    fn build_mesh_candidates(&mut self, extra: f64) {
        let st = &self.state;
        let n = st.pos.len();
        let ch = chunk_len(n);
        let mut out = Vec::with_capacity(self.setup.meshes.len());
        for (m, mw) in self.setup.meshes.iter().enumerate() {
            let offset = self
                .setup
                .walls
                .iter()
                .position(|w| *w == Wall::Mesh { index: m })
                .map_or(Vector3::zeros(), |w| st.wall_motion[w].offset);
            let (pos, radius, alive) = (&st.pos, &st.radius, &st.alive);
            let chunk = |c: usize| {
                let mut counts = Vec::with_capacity(ch);
                let mut tri = Vec::new();
                let mut buf = Vec::new();
                for i in c * ch..((c + 1) * ch).min(n) {
                    if alive[i] {
                        mw.mesh
                            .near(&(pos[i] - offset), radius[i] + extra, &mut buf);
                        tri.extend_from_slice(&buf);
                        counts.push(buf.len() as u32);
                    } else {
                        counts.push(0);
                    }
                }
                (counts, tri)
            };
            let parts: Vec<(Vec<u32>, Vec<u32>)> = match &self.pool {
                Some(p) => p.map((0..n.div_ceil(ch)).collect(), chunk),
                None => (0..n.div_ceil(ch)).map(chunk).collect(),
            };
            let mut cand = Candidates {
                start: Vec::with_capacity(n + 1),
                tri: Vec::new(),
            };
            cand.start.push(0);
            for (counts, tri) in parts {
                for c in counts {
                    let last = *cand.start.last().expect("starts with 0");
                    cand.start.push(last + c);
                }
                cand.tri.extend(tri);
            }
            out.push(cand);
        }
        self.mesh_cand = out;
    }

    /// Rebuilds the Verlet list, dropping removed grains from the arrays: the rest keep their
    /// order, or at every [`SORT_EVERY`]-th rebuild of a large system take the space order of
    /// [`spatial_order`] (the indices change, the ids do not).
    pub fn rebuild(&mut self) {
        let st = &mut self.state;
        let n = st.pos.len();
        let order = spatial_order(
            &st.pos,
            &st.radius,
            &st.alive,
            st.rebuilds % SORT_EVERY == 0,
        );
        let mut map: Vec<Option<u32>> = vec![None; n];
        for (new, &old) in order.iter().enumerate() {
            map[old] = Some(new as u32);
        }
        if order.len() != n || order.iter().enumerate().any(|(k, &i)| k != i) {
            // grains that only drop out keep their order: the runs of grains between those
            // gone move down into place, each after the runs before it (order[k] >= k)
            let runs = order.windows(2).all(|w| w[0] < w[1]).then(|| {
                let mut runs: Vec<(usize, usize, usize)> = Vec::new();
                for (k, &i) in order.iter().enumerate() {
                    match runs.last_mut() {
                        Some((from, to, len)) if *from + *len == i && *to + *len == k => *len += 1,
                        _ => runs.push((i, k, 1)),
                    }
                }
                runs
            });
            // v[k * per..(k + 1) * per] = old v[order[k] * per..], for `per` values a grain
            fn gather<T: Copy>(v: &mut Vec<T>, order: &[usize], per: usize, runs: &Runs) {
                match runs {
                    Some(runs) => {
                        for &(from, to, len) in runs {
                            v.copy_within(from * per..(from + len) * per, to * per);
                        }
                        v.truncate(order.len() * per);
                    }
                    None => {
                        *v = order
                            .iter()
                            .flat_map(|&i| &v[i * per..(i + 1) * per])
                            .copied()
                            .collect()
                    }
                }
            }
            gather(&mut st.pos, &order, 1, &runs);
            gather(&mut st.vel, &order, 1, &runs);
            gather(&mut st.omega, &order, 1, &runs);
            gather(&mut st.force, &order, 1, &runs);
            gather(&mut st.torque, &order, 1, &runs);
            gather(&mut st.radius, &order, 1, &runs);
            gather(&mut st.mass, &order, 1, &runs);
            gather(&mut st.id, &order, 1, &runs);
            let nw = self.setup.walls.len();
            gather(&mut st.wall_shear, &order, nw, &runs);
            let nm = self.setup.meshes.len();
            if nm > 0 {
                let mut old = std::mem::take(&mut st.mesh_shear);
                st.mesh_shear = order
                    .iter()
                    .flat_map(|&i| (0..nm).map(move |m| i * nm + m))
                    .map(|k| std::mem::take(&mut old[k]))
                    .collect();
            }
            st.alive.clear();
            st.alive.resize(order.len(), true);
        }
        let old = std::mem::take(&mut st.list);
        let (pos, radius, alive, skin) = (&st.pos, &st.radius, &st.alive, self.setup.skin);
        st.list = NeighbourList::build(
            pos,
            radius,
            alive,
            skin,
            (!old.start.is_empty()).then_some((&old, map.as_slice())),
            self.pool.as_deref(),
        );
        let reach = self.setup.skin;
        for m in st.wall_motion.iter_mut() {
            m.travel = 0.0;
        }
        if !self.setup.meshes.is_empty() {
            self.build_mesh_candidates(reach);
        }
        let st = &mut self.state;
        let motion = &st.wall_motion;
        let cand = &self.mesh_cand;
        let (pos, radius, alive) = (&st.pos, &st.radius, &st.alive);
        let walls = &self.setup.walls;
        st.wall_near.resize(pos.len(), 0);
        per_chunk(self.pool.as_deref(), &mut st.wall_near, |i, bits| {
            *bits = 0;
            if alive[i] {
                for (w, wall) in walls.iter().enumerate() {
                    let near = match *wall {
                        Wall::Mesh { index } => !cand[index].of(i).is_empty(),
                        _ => wall.near(&(pos[i] - motion[w].offset), radius[i] + reach),
                    };
                    if near {
                        *bits |= 1 << w;
                    }
                }
            }
        });
        st.dirty = false;
        st.rebuilds += 1;
        self.touched_valid = false;
        self.refresh_inverse();
    }

    /// Recomputes 1/m and 1/I = 5 / (2 m r^2) of every grain, and the packed copies.
    fn refresh_inverse(&mut self) {
        let st = &self.state;
        let n = st.pos.len();
        let pool = self.pool.as_deref();
        self.xr.resize(n, [0.0; 4]);
        per_chunk(pool, &mut self.xr, |i, xr| {
            let p = st.pos[i];
            *xr = [p.x, p.y, p.z, st.radius[i]];
        });
        self.vw.resize(n, [0.0; 8]);
        per_chunk(pool, &mut self.vw, |i, vw| {
            let (v, w) = (st.vel[i], st.omega[i]);
            *vw = [v.x, v.y, v.z, st.mass[i], w.x, w.y, w.z, 0.0];
        });
        self.inverse.resize(n, (0.0, 0.0));
        per_chunk(pool, &mut self.inverse, |i, inverse| {
            let inv_m = 1.0 / st.mass[i];
            *inverse = (inv_m, 2.5 * inv_m / (st.radius[i] * st.radius[i]));
        });
    }

    /// Removes grain `i` from the simulation now (parks it far away until the next rebuild).
    pub fn remove(&mut self, i: usize) {
        let st = &mut self.state;
        if !st.alive[i] {
            return;
        }
        let m = st.mass[i];
        let r = st.radius[i];
        let inertia = 0.4 * m * r * r;
        st.accounts.removed_kinetic +=
            0.5 * m * st.vel[i].norm_squared() + 0.5 * inertia * st.omega[i].norm_squared();
        st.accounts.removed_mass += m;
        st.accounts.removed += 1;
        st.alive[i] = false;
        st.pos[i] = Vector3::new(PARKING + 10.0 * st.id[i] as f64, PARKING, PARKING);
        if let Some(xr) = self.xr.get_mut(i) {
            xr[0] = st.pos[i].x;
            xr[1] = PARKING;
            xr[2] = PARKING;
        }
        st.vel[i] = Vector3::zeros();
        st.omega[i] = Vector3::zeros();
        st.force[i] = Vector3::zeros();
        st.torque[i] = Vector3::zeros();
        let nw = self.setup.walls.len();
        for w in 0..nw {
            st.wall_shear[i * nw + w] = Vector3::zeros();
        }
        let nm = self.setup.meshes.len();
        for m in 0..nm {
            st.mesh_shear[i * nm + m].clear();
        }
    }

    /// Puts a removed grain back at `x` at rest (the list is rebuilt before the next step).
    pub fn revive(&mut self, i: usize, x: Vector3<f64>) {
        let st = &mut self.state;
        debug_assert!(!st.alive[i]);
        st.alive[i] = true;
        st.pos[i] = x;
        st.accounts.reinserted += 1;
        st.dirty = true;
    }

    /// Computes the contact forces for the current positions without moving anything (the
    /// first force evaluation of a run).
    pub fn prime(&mut self) {
        if self.state.dirty {
            self.rebuild();
        }
        self.force_kick(false, false);
    }

    /// One velocity-Verlet step. Returns the grains removed in it (already removed).
    pub fn step(&mut self) -> Removed {
        self.step_with(false)
    }

    /// One velocity-Verlet step, and the first half kick and the drift of the next one, made
    /// in the same pass as this step's second half kick (the grains are then read and written
    /// once a step instead of twice). The results are bitwise the same as [`Self::step`]'s.
    ///
    /// Between this and the next step the state is half way through that step: positions
    /// and the packed copies are the next step's, velocities at its half step, the accounts
    /// hold its gravity work, and the stored forces and torques are not this step's (the
    /// next step's force pass replaces them). The caller must neither read nor change the
    /// engine before the next [`Self::step`] or [`Self::step_ahead`] (the driver calls it only for
    /// steps after which it takes no sample, reports no progress, moves no wall and
    /// re-inserts no grain). Returns the grains removed in this step (already removed).
    pub fn step_ahead(&mut self) -> Removed {
        self.step_with(true)
    }

    /// Whether the last step was [`Self::step_ahead`]: the state is half way through the
    /// next step.
    pub fn is_ahead(&self) -> bool {
        self.ahead.is_some()
    }

    fn step_with(&mut self, fuse: bool) -> Removed {
        // the whole step runs on the pool: its parallel passes then start from a worker, and
        // the caller waits once per step instead of once per pass
        match self.pool.clone() {
            Some(p) => p.install(|| self.step_here(fuse)),
            None => self.step_here(fuse),
        }
    }

    fn step_here(&mut self, fuse: bool) -> Removed {
        let ahead = self.ahead.take();
        // nothing may have changed since a step that made this one's drift
        debug_assert!(
            ahead.is_none() || !self.state.dirty,
            "the engine was changed while ahead"
        );
        if self.state.dirty {
            self.rebuild();
        }
        let max_disp2 = match ahead {
            Some(d2) => d2,
            None => self.kick_drift(),
        };
        if self.state.list.needs_rebuild(max_disp2) {
            self.rebuild();
        }
        let removed = self.force_kick(true, fuse);
        for &i in &removed {
            self.remove(i);
        }
        self.state.step += 1;
        self.state.time = self.state.step as f64 * self.setup.dt;
        removed
    }

    /// Pass 1: v += dt/2 a, x += dt v. Returns the largest squared displacement since the last
    /// rebuild.
    fn kick_drift(&mut self) -> f64 {
        let dt = self.setup.dt;
        let g = self.setup.gravity;
        let bottom = self.setup.bottom_z;
        let st = &mut self.state;
        let ch = chunk_len(st.pos.len());
        let ref_pos = &st.list.ref_pos;
        let (mass, alive) = (&st.mass, &st.alive);
        let (force, torque) = (&st.force, &st.torque);
        let inverse = &self.inverse;
        let work = |(c, (((pos, vel), omega), (xr, vw))): DriftChunk| {
            crate::soft_sphere::isa::fast(|| {
                let mut sums = DriftSums::default();
                for l in 0..pos.len() {
                    let i = c * ch + l;
                    if !alive[i] {
                        continue;
                    }
                    let grain = Drift {
                        ref_pos: &ref_pos[i],
                        xr: &mut xr[l],
                        vw: &mut vw[l],
                        mass: mass[i],
                    };
                    let (v, w) = (vel[l], omega[l]);
                    (vel[l], omega[l]) = kick_drift_grain(
                        (dt, &g, bottom),
                        inverse[i],
                        (&force[i], &torque[i]),
                        (v, w),
                        &mut pos[l],
                        grain,
                        &mut sums,
                    );
                }
                sums
            })
        };
        let chunks = st
            .pos
            .chunks_mut(ch)
            .zip(st.vel.chunks_mut(ch))
            .zip(st.omega.chunks_mut(ch))
            .zip(self.xr.chunks_mut(ch).zip(self.vw.chunks_mut(ch)))
            .enumerate();
        let sums: Vec<DriftSums> = match &self.pool {
            Some(p) => p.map(chunks.collect(), work),
            None => chunks.map(work).collect(),
        };
        let mut total = (0.0f64, 0usize);
        for s in &sums {
            s.book(&mut st.accounts, &mut total);
        }
        total.0
    }

    /// Passes 2 and 3. On one thread they are one pass: a grain's row of the half list only
    /// reads partners j > i, and every contribution to grain i comes from rows <= i, so grain i
    /// is complete (and can be kicked) when its row is done. On several threads the rows run in
    /// parallel chunks and each pair leaves its reaction for a gather pass. Both add the same
    /// terms in the same order (own row first, then the reactions in ascending pair order), so
    /// the results are bitwise identical.
    ///
    /// With `fuse` the grains that stay also make the next step's first half kick and drift,
    /// and the engine is left [`Self::is_ahead`].
    fn force_kick(&mut self, kick: bool, fuse: bool) -> Removed {
        let law = self.setup.law;
        match law {
            Law::Hertz(l) => self.force_kick_with(&l, kick, fuse),
            Law::Linear(l) => self.force_kick_with(&l, kick, fuse),
        }
    }

    fn force_kick_with<L: ContactLaw>(&mut self, law: &L, kick: bool, fuse: bool) -> Removed {
        let fuse = fuse && kick;
        let removed = if self.pool.is_none() {
            self.serial_pass(law, kick, fuse)
        } else {
            self.parallel_forces(law);
            self.gather_kick(kick, fuse)
        };
        if !self.setup.meshes.is_empty() {
            self.collect_mesh_loads(kick);
        }
        if kick {
            // the moving walls' work, and the damping and friction powers made relative to
            // the walls (the passes used the grains' own velocities)
            let (dt, st) = (self.setup.dt, &mut self.state);
            let ws = st.contact.walls;
            for w in 0..MAX_WALLS {
                st.accounts.wall_work[w] += ws.power[w] * dt;
            }
            st.accounts.normal_damping += ws.damping_power * dt;
            st.accounts.tangential_work += ws.tangential_power * dt;
        }
        removed
    }

    fn serial_pass<L: ContactLaw>(&mut self, law: &L, kick: bool, fuse: bool) -> Removed {
        #[cfg(target_arch = "x86_64")]
        if crate::soft_sphere::isa::has_avx2() {
            // SAFETY: the processor supports AVX2, checked just above
            return unsafe { self.serial_pass_avx2(law, kick, fuse) };
        }
        self.serial_pass_here(law, kick, fuse)
    }

    /// [`Self::serial_pass`] compiled for AVX2 (see [`crate::soft_sphere::isa`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn serial_pass_avx2<L: ContactLaw>(&mut self, law: &L, kick: bool, fuse: bool) -> Removed {
        self.serial_pass_here(law, kick, fuse)
    }

    /// Passes 2 and 3 on one thread (and with `fuse` pass 1 of the next step): a chunk's
    /// grains are complete once the chunk is done (every contribution to a grain comes from
    /// rows <= its own), and no later chunk reads them.
    #[inline(always)]
    fn serial_pass_here<L: ContactLaw>(&mut self, law: &L, kick: bool, fuse: bool) -> Removed {
        let motion = self.motion();
        let env = env(&self.setup, &motion);
        let st = &mut self.state;
        let n = st.pos.len();
        let ch = chunk_len(n);
        let nw = env.walls.len();
        let nm = env.meshes.len();
        self.mesh_hits.resize_with(1, Vec::new);
        let hits = &mut self.mesh_hits[0];
        hits.clear();
        self.remote.resize(n, Reaction::default());
        self.local.resize(n, Reaction::default());
        let (remote, local) = (&mut self.remote, &mut self.local);
        let inverse = &self.inverse;
        let batch = &mut self.batch;
        let valid = start_touched(&mut self.touched, &mut self.touched_valid, n.div_ceil(ch));
        let touched = &mut self.touched;
        let list = &mut st.list;
        let (xr, vw) = (&mut self.xr, &mut self.vw);
        let mut removed = Vec::new();
        let mut cs = ContactState::default();
        let mut drifted = (0.0f64, 0usize);
        for (c, prev) in touched.iter_mut().enumerate() {
            let rows = c * ch..((c + 1) * ch).min(n);
            let (k0, k1) = (
                list.start[rows.start] as usize,
                list.start[rows.end] as usize,
            );
            let ctx = Ctx {
                grains: Grains {
                    xr: &xr[..],
                    vw: &vw[..],
                },
                start: &list.start,
                partner: &list.partner,
                alive: &st.alive,
                wall_on: &st.wall_on,
                wall_near: &st.wall_near,
                mesh_cand: &self.mesh_cand,
            };
            let mut sink = SerialSink { remote };
            let sums = chunk_forces(
                law,
                &env,
                &ctx,
                rows.clone(),
                k0,
                &mut list.shear[k0..k1],
                &mut st.wall_shear[rows.start * nw..rows.end * nw],
                &mut st.mesh_shear[rows.start * nm..rows.end * nm],
                hits,
                &mut local[rows.clone()],
                batch,
                (prev, valid),
                &mut sink,
            );
            let mut powers = (0.0f64, 0.0f64);
            let mut drift = DriftSums::default();
            for i in rows.clone() {
                // only grains with partners in earlier chunks hold anything in `remote`
                let rem = if list.in_start[i + 1] > list.in_start[i] {
                    std::mem::take(&mut remote[i])
                } else {
                    Reaction::default()
                };
                let loc = std::mem::take(&mut local[i]);
                let ahead = fuse.then(|| {
                    let grain = Drift {
                        ref_pos: &list.ref_pos[i],
                        xr: &mut xr[i],
                        vw: &mut vw[i],
                        mass: st.mass[i],
                    };
                    (grain, &mut drift)
                });
                if finish(
                    &env,
                    kick,
                    &rem,
                    &loc,
                    st.alive[i],
                    inverse[i],
                    &mut st.pos[i],
                    &mut st.vel[i],
                    &mut st.omega[i],
                    &mut st.force[i],
                    &mut st.torque[i],
                    &mut powers,
                    ahead,
                ) {
                    removed.push(i);
                }
            }
            cs.add(&sums);
            st.accounts.normal_damping -= powers.0 * env.dt;
            st.accounts.tangential_work -= powers.1 * env.dt;
            drift.book(&mut st.accounts, &mut drifted);
        }
        st.contact = cs;
        self.ahead = ahead(fuse, drifted);
        removed
    }

    /// Pass 2 on several threads: chunks in parallel; each grain's sums within its chunk are
    /// left in `local`, the reactions on partners in later chunks with the pairs.
    fn parallel_forces<L: ContactLaw>(&mut self, law: &L) {
        let motion = self.motion();
        let env = env(&self.setup, &motion);
        let nw = env.walls.len();
        let nm = env.meshes.len();
        let st = &mut self.state;
        let n = st.pos.len();
        let ch = chunk_len(n);
        let list = &mut st.list;
        self.pair_out.resize(list.partner.len(), PairOut::default());
        self.local.resize(n, Reaction::default());
        let chunks = n.div_ceil(ch);
        self.batches.resize_with(chunks, Batch::default);
        let valid = start_touched(&mut self.touched, &mut self.touched_valid, chunks);
        self.mesh_hits.resize_with(chunks, Vec::new);
        // split the per-pair and per-grain arrays at the chunk boundaries
        let mut units = Vec::with_capacity(chunks);
        {
            let mut shear_rest: &mut [Vector3<f64>] = &mut list.shear;
            let mut out_rest: &mut [PairOut] = &mut self.pair_out;
            let mut local_rest: &mut [Reaction] = &mut self.local;
            let mut wall_rest: &mut [Vector3<f64>] = &mut st.wall_shear;
            let mut mesh_rest: &mut [Vec<MeshShear>] = &mut st.mesh_shear;
            let mut hits = self.mesh_hits.iter_mut();
            let mut batches = self.batches.iter_mut();
            let mut touched = self.touched.iter_mut();
            let mut taken = 0usize;
            for c in 0..chunks {
                let rows = c * ch..((c + 1) * ch).min(n);
                let end = list.start[rows.end] as usize;
                let (s, sr) = std::mem::take(&mut shear_rest).split_at_mut(end - taken);
                let (o, or) = std::mem::take(&mut out_rest).split_at_mut(end - taken);
                let (lo, lr) = std::mem::take(&mut local_rest).split_at_mut(rows.len());
                let (w, wr) = std::mem::take(&mut wall_rest).split_at_mut(rows.len() * nw);
                let (mh, mr) = std::mem::take(&mut mesh_rest).split_at_mut(rows.len() * nm);
                mesh_rest = mr;
                shear_rest = sr;
                out_rest = or;
                local_rest = lr;
                wall_rest = wr;
                units.push(RowUnit {
                    rows,
                    k0: taken,
                    shear: s,
                    out: o,
                    local: lo,
                    wall_shear: w,
                    mesh_shear: mh,
                    hits: hits.next().expect("one list per chunk"),
                    batch: batches.next().expect("one batch per chunk"),
                    touched: touched.next().expect("one list per chunk"),
                });
                taken = end;
            }
        }
        let ctx = Ctx {
            grains: Grains {
                xr: &self.xr,
                vw: &self.vw,
            },
            start: &list.start,
            partner: &list.partner,
            alive: &st.alive,
            wall_on: &st.wall_on,
            wall_near: &st.wall_near,
            mesh_cand: &self.mesh_cand,
        };
        let work = |u: RowUnit| {
            #[cfg(target_arch = "x86_64")]
            if crate::soft_sphere::isa::has_avx2() {
                // SAFETY: the processor supports AVX2, checked just above
                return unsafe { row_unit_avx2(law, &env, &ctx, u, valid) };
            }
            row_unit(law, &env, &ctx, u, valid)
        };
        let sums: Vec<ContactSums> = match &self.pool {
            Some(p) => p.map(units, work),
            None => units.into_iter().map(work).collect(),
        };
        let mut cs = ContactState::default();
        for s in &sums {
            cs.add(s);
        }
        st.contact = cs;
    }

    /// Pass 3 on several threads: reactions across chunks gathered in ascending pair order, the
    /// second half kick, the powers, grains below the outlet collected; with `fuse`, also pass
    /// 1 of the next step (a chunk's grains are all this pass changes or reads of them).
    fn gather_kick(&mut self, kick: bool, fuse: bool) -> Removed {
        let motion = self.motion();
        let env = env(&self.setup, &motion);
        let st = &mut self.state;
        let ch = chunk_len(st.pos.len());
        let list = &st.list;
        let (in_start, in_pair, ref_pos) = (&list.in_start, &list.in_pair, &list.ref_pos);
        let (alive, mass) = (&st.alive, &st.mass);
        let (pair_out, inverse) = (&self.pair_out, &self.inverse);
        let work =
            |(c, (((((force, torque), vel), omega), local), (pos, (xr, vw)))): GatherChunk| {
                crate::soft_sphere::isa::fast(|| {
                    let mut gone = Vec::new();
                    let mut powers = (0.0f64, 0.0f64);
                    let mut drift = DriftSums::default();
                    for l in 0..force.len() {
                        let j = c * ch + l;
                        let mut remote = Reaction::default();
                        for &k in &in_pair[in_start[j] as usize..in_start[j + 1] as usize] {
                            remote.add(&pair_out[k as usize]);
                        }
                        let loc = std::mem::take(&mut local[l]);
                        let ahead = fuse.then(|| {
                            let grain = Drift {
                                ref_pos: &ref_pos[j],
                                xr: &mut xr[l],
                                vw: &mut vw[l],
                                mass: mass[j],
                            };
                            (grain, &mut drift)
                        });
                        if finish(
                            &env,
                            kick,
                            &remote,
                            &loc,
                            alive[j],
                            inverse[j],
                            &mut pos[l],
                            &mut vel[l],
                            &mut omega[l],
                            &mut force[l],
                            &mut torque[l],
                            &mut powers,
                            ahead,
                        ) {
                            gone.push(j);
                        }
                    }
                    (gone, powers, drift)
                })
            };
        let chunks = st
            .force
            .chunks_mut(ch)
            .zip(st.torque.chunks_mut(ch))
            .zip(st.vel.chunks_mut(ch))
            .zip(st.omega.chunks_mut(ch))
            .zip(self.local.chunks_mut(ch))
            .zip(
                st.pos
                    .chunks_mut(ch)
                    .zip(self.xr.chunks_mut(ch).zip(self.vw.chunks_mut(ch))),
            )
            .enumerate();
        let parts: Vec<(Vec<usize>, (f64, f64), DriftSums)> = match &self.pool {
            Some(p) => p.map(chunks.collect(), work),
            None => chunks.map(work).collect(),
        };
        let mut removed = Vec::new();
        let mut drifted = (0.0f64, 0usize);
        for (gone, powers, drift) in parts {
            st.accounts.normal_damping -= powers.0 * env.dt;
            st.accounts.tangential_work -= powers.1 * env.dt;
            drift.book(&mut st.accounts, &mut drifted);
            removed.extend(gone);
        }
        self.ahead = ahead(fuse, drifted);
        removed
    }

    /// Translational and rotational kinetic energy of the grains in the simulation \[J\].
    pub fn kinetic_energy(&self) -> (f64, f64) {
        self.state.kinetic_energy()
    }

    /// Whether every grain's state is finite (a blown-up integration is caught here).
    pub fn is_finite(&self) -> bool {
        self.state.is_finite()
    }
}

impl Engine for SoftSphere {
    fn kind(&self) -> EngineKind {
        EngineKind::SoftSphere
    }
    fn state(&self) -> &State {
        &self.state
    }
    fn dt(&self) -> f64 {
        self.setup.dt
    }
    fn walls(&self) -> &[Wall] {
        &self.setup.walls
    }
    fn bottom_z(&self) -> f64 {
        self.setup.bottom_z
    }
    fn prime(&mut self) {
        SoftSphere::prime(self)
    }
    fn step(&mut self) -> Removed {
        SoftSphere::step(self)
    }
    fn step_ahead(&mut self) -> Removed {
        SoftSphere::step_ahead(self)
    }
    fn workers(&self) -> Option<Arc<dyn Threads>> {
        self.pool.clone().map(|p| p as Arc<dyn Threads>)
    }
    fn remove(&mut self, i: usize) {
        SoftSphere::remove(self, i)
    }
    fn revive(&mut self, i: usize, x: Vector3<f64>) {
        SoftSphere::revive(self, i, x)
    }
    fn set_wall(&mut self, w: usize, on: bool) {
        SoftSphere::set_wall(self, w, on)
    }
    fn move_wall(
        &mut self,
        w: usize,
        offset: Vector3<f64>,
        velocity: Vector3<f64>,
        radial_rate: f64,
    ) {
        SoftSphere::move_wall(self, w, offset, velocity, radial_rate)
    }
    fn reshape_wall(&mut self, w: usize, wall: Wall, travel: f64) -> Result<(), DemError> {
        SoftSphere::reshape_wall(self, w, wall, travel);
        Ok(())
    }
    fn alive_count(&self) -> usize {
        SoftSphere::alive_count(self)
    }
    fn kinetic_energy(&self) -> (f64, f64) {
        SoftSphere::kinetic_energy(self)
    }
    fn is_finite(&self) -> bool {
        SoftSphere::is_finite(self)
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}

/// The soft-sphere engine behind a [`dyn Engine`](Engine), for what only it has (checkpoints
/// of its mesh histories, the Verlet skin, the loads on the mesh walls).
impl dyn Engine {
    /// The soft-sphere engine, if this is one.
    pub fn as_soft_sphere(&self) -> Option<&SoftSphere> {
        self.as_any().downcast_ref()
    }

    /// The soft-sphere engine, mutably, if this is one.
    pub fn as_soft_sphere_mut(&mut self) -> Option<&mut SoftSphere> {
        self.as_any_mut().downcast_mut()
    }
}
