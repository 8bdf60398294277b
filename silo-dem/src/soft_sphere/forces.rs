//! The force pass of the soft-sphere engine: the contact forces of each chunk of grains (its
//! touching pairs batched through the kernel and read back in pair order, then its walls), on
//! one thread with the second half kick in the same pass, or on several with the reactions on
//! partners in later chunks left with the pairs for the gather pass
//! ([`SoftSphere::gather_kick`]).

use std::sync::Arc;

use nalgebra::Vector3;

use super::SoftSphere;
#[cfg(target_arch = "x86_64")]
use super::avx2::read_back_avx2;
use super::integrate::{Drift, DriftSums, ahead, finish};
use super::kernel::{Batch, PairOut, Results, SUB_BATCH};
use super::mesh_contacts::{Candidates, MeshHit, mesh_forces};
use super::neighbours::chunk_len;
use crate::backend::{ContactState, Law, MAX_WALLS, Removed, Setup, WallMotion, WallSums};
use crate::physics::contact::ContactLaw;
use crate::physics::mesh::{MeshShear, MeshWall};
use crate::physics::walls::Wall;

/// Per-chunk sums of the contact pass, reduced in chunk order.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct ContactSums {
    elastic_normal: f64,
    elastic_tangential: f64,
    /// sum over contacts of grains above the bottom of f_n times the branch length \[J\]
    virial_silo: f64,
    contacts: u64,
    walls: WallSums,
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
pub(super) struct Env<'a> {
    pub(super) dt: f64,
    pub(super) gravity: Vector3<f64>,
    pub(super) bottom: f64,
    pub(super) removal_z: f64,
    pub(super) walls: &'a [Wall],
    pub(super) meshes: &'a [Arc<MeshWall>],
    pub(super) motion: &'a [WallMotion],
}

pub(super) fn env<'a>(setup: &'a Setup, motion: &'a [WallMotion]) -> Env<'a> {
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
pub(super) struct Reaction(pub(super) [f64; 12]);

impl Reaction {
    /// Adds the reaction of one pair on its partner.
    #[inline(always)]
    pub(super) fn add(&mut self, t: &PairOut) {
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
    pub(super) fn part(&self, q: usize) -> Vector3<f64> {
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
pub(super) trait Sink {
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
pub(super) fn wall_contact<L: ContactLaw>(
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
pub(super) type GrainView = (Vector3<f64>, f64, Vector3<f64>, f64, Vector3<f64>);

/// Sizes the per-chunk touching lists (`SoftSphere::touched`) for a pass over `chunks` chunks,
/// and returns whether they hold the last pass on the current list (`valid`; after this pass
/// they will).
fn start_touched(touched: &mut Vec<Vec<u32>>, valid: &mut bool, chunks: usize) -> bool {
    touched.resize_with(chunks, Vec::new);
    std::mem::replace(valid, true)
}

impl SoftSphere {
    /// Passes 2 and 3. On one thread they are one pass: a grain's row of the half list only
    /// reads partners j > i, and every contribution to grain i comes from rows <= i, so grain i
    /// is complete (and can be kicked) when its row is done. On several threads the rows run in
    /// parallel chunks and each pair leaves its reaction for a gather pass. Both add the same
    /// terms in the same order (own row first, then the reactions in ascending pair order), so
    /// the results are bitwise identical.
    ///
    /// With `fuse` the grains that stay also make the next step's first half kick and drift,
    /// and the engine is left [`Self::is_ahead`].
    pub(super) fn force_kick(&mut self, kick: bool, fuse: bool) -> Removed {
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
}
