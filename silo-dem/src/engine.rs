//! The soft-sphere engine: grains with translation and rotation, integrated by velocity Verlet
//! (as LIGGGHTS' `fix nve/sphere`), pair and wall contacts with tangential history, a Verlet
//! list rebuilt on displacement, and the running energy accounts of the budget.
//!
//! One step is three passes over the grains, each split into fixed chunks of
//! [`CHUNK`] grains that rayon may run in parallel:
//! 1. half kick and drift (gravity work, crossings of the orifice plane, largest displacement);
//! 2. contact forces, row by row of the half list: the force on the row's grain is summed in
//!    place, the reaction on each partner is stored with its pair;
//! 3. the reactions gathered by each partner in ascending pair order, then the second half kick
//!    and the removal of grains below the outlet.
//!
//! Every sum is reduced chunk by chunk in chunk order, so results are bitwise identical whatever
//! the number of threads.

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::contact::{ContactLaw, HertzMindlin, LinearSpringDashpot};
use crate::neighbours::{CHUNK, NeighbourList};
use crate::walls::Wall;

/// Where a removed grain is parked, far from everything, until the next list rebuild drops it.
const PARKING: f64 = 1.0e6;

/// The contact law of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Law {
    /// Hertz-Mindlin with tangential history
    Hertz(HertzMindlin),
    /// linear spring-dashpot
    Linear(LinearSpringDashpot),
}

/// Running totals since the engine started [J], [kg], [-].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Accounts {
    /// work done by gravity on the grains in the simulation [J]
    pub gravity_work: f64,
    /// energy dissipated by normal damping: minus the power of the damping forces, evaluated
    /// with the full-step velocities (the velocity-Verlet work of a force F_n over step n is
    /// exactly F_n . v_n dt), summed [J]
    pub normal_damping: f64,
    /// minus the work of the tangential forces and their torques, F_t . v_n + T . omega_n,
    /// summed [J]; less the change of the tangential springs' energy it is the friction
    /// dissipation
    pub tangential_work: f64,
    /// kinetic energy (translation and rotation) the removed grains carried away [J]
    pub removed_kinetic: f64,
    /// mass of the removed grains [kg]
    pub removed_mass: f64,
    /// grains removed [-]
    pub removed: u64,
    /// kinetic energy carried down through the orifice plane z = 0 (net of any grain that comes
    /// back up) [J]
    pub orifice_kinetic: f64,
    /// mass carried down through the orifice plane (net) [kg]
    pub orifice_mass: f64,
    /// grains re-inserted at the top [-]
    pub reinserted: u64,
}

/// Per-chunk sums of the contact pass, reduced in chunk order.
#[derive(Debug, Clone, Copy, Default)]
struct ContactSums {
    elastic_normal: f64,
    elastic_tangential: f64,
    /// sum over contacts of grains above the bottom of f_n times the branch length [J]
    virial_silo: f64,
    contacts: u64,
}

/// Snapshot of what the contact pass measured in the last step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactState {
    /// elastic energy in the normal springs [J]
    pub elastic_normal: f64,
    /// elastic energy in the tangential springs [J]
    pub elastic_tangential: f64,
    /// sum of f_n |branch| over the contacts of grains above the bottom (pair: centre to
    /// centre; wall: centre to contact point) [J]; Tr(sigma) V of the contact stress
    pub virial_silo: f64,
    /// number of contacts [-]
    pub contacts: u64,
}

/// The whole mutable state of the engine (what a checkpoint holds).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct State {
    /// centres [m]
    pub pos: Vec<Vector3<f64>>,
    /// velocities [m/s]
    pub vel: Vec<Vector3<f64>>,
    /// angular velocities [rad/s]
    pub omega: Vec<Vector3<f64>>,
    /// contact force of the last step [N]
    pub force: Vec<Vector3<f64>>,
    /// contact torque of the last step [N m]
    pub torque: Vec<Vector3<f64>>,
    /// radii [m]
    pub radius: Vec<f64>,
    /// masses [kg]
    pub mass: Vec<f64>,
    /// identifiers (stable through renumbering)
    pub id: Vec<u32>,
    /// grains still in the simulation
    pub alive: Vec<bool>,
    /// tangential history of each grain with each wall, `wall_shear[i * walls + w]` [m]
    pub wall_shear: Vec<Vector3<f64>>,
    /// which walls are present (the shutter is removed to start the discharge)
    pub wall_on: Vec<bool>,
    /// the Verlet list and the pair history
    pub list: NeighbourList,
    /// the list must be rebuilt before the next force pass
    pub dirty: bool,
    /// steps taken [-]
    pub step: u64,
    /// simulated time [s]
    pub time: f64,
    /// running totals
    pub accounts: Accounts,
    /// what the last contact pass measured
    pub contact: ContactState,
    /// list rebuilds so far [-]
    pub rebuilds: u64,
}

/// Fixed parameters of an engine.
#[derive(Debug, Clone)]
pub struct Setup {
    /// time step [s]
    pub dt: f64,
    /// gravity vector [m/s^2]
    pub gravity: Vector3<f64>,
    /// the contact law (grain-grain and grain-wall)
    pub law: Law,
    /// the walls, in a fixed order
    pub walls: Vec<Wall>,
    /// Verlet skin [m]
    pub skin: f64,
    /// height of the bottom (the orifice plane) [m]
    pub bottom_z: f64,
    /// grains below this height are removed [m]
    pub removal_z: f64,
    /// worker threads (1: everything on the calling thread)
    pub threads: usize,
}

/// The soft-sphere engine.
pub struct Engine {
    /// fixed parameters
    pub setup: Setup,
    /// the state
    pub state: State,
    /// what each pair leaves for its partner in the force pass
    pair_out: Vec<PairOut>,
    /// per grain, the damping part and the tangential part of the contact force [N] (summed
    /// over the row in the force pass, completed by the gather)
    damp: Vec<Vector3<f64>>,
    tang: Vec<Vector3<f64>>,
    pool: Option<rayon::ThreadPool>,
}

/// What the force pass leaves with each pair for its partner: the contact normal, the normal
/// force and its damping part, and the tangential force (64 bytes, one cache line).
#[derive(Debug, Clone, Copy, Default)]
struct PairOut {
    n: Vector3<f64>,
    f_n: f64,
    f_d: f64,
    f_t: Vector3<f64>,
}

/// The slices of one chunk of rows in the force pass.
struct RowUnit<'a> {
    rows: std::ops::Range<usize>,
    k0: usize,
    shear: &'a mut [Vector3<f64>],
    out: &'a mut [PairOut],
    force: &'a mut [Vector3<f64>],
    torque: &'a mut [Vector3<f64>],
    damp: &'a mut [Vector3<f64>],
    tang: &'a mut [Vector3<f64>],
    wall_shear: &'a mut [Vector3<f64>],
}

/// Grains removed in the last step, in index order.
pub type Removed = Vec<usize>;

impl Engine {
    /// An engine over `state` (its forces are recomputed if `fresh`).
    pub fn new(setup: Setup, state: State) -> Result<Engine, rayon::ThreadPoolBuildError> {
        let pool = if setup.threads > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(setup.threads)
                    .build()?,
            )
        } else {
            None
        };
        let mut engine = Engine {
            setup,
            state,
            pair_out: Vec::new(),
            damp: Vec::new(),
            tang: Vec::new(),
            pool,
        };
        if engine.state.list.start.len() != engine.state.pos.len() + 1 {
            engine.state.dirty = true;
        }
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
            wall_on: vec![true; walls],
            list: NeighbourList::default(),
            dirty: true,
            step: 0,
            time: 0.0,
            accounts: Accounts::default(),
            contact: ContactState::default(),
            rebuilds: 0,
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
    }

    /// Rebuilds the Verlet list, dropping removed grains from the arrays (renumbering the rest
    /// in order) unless `keep_removed`.
    pub fn rebuild(&mut self, keep_removed: bool) {
        let st = &mut self.state;
        let n = st.pos.len();
        let mut map: Vec<Option<u32>> = (0..n as u32).map(Some).collect();
        if !keep_removed && st.alive.iter().any(|a| !a) {
            let nw = self.setup.walls.len();
            let mut next = 0u32;
            for (i, m) in map.iter_mut().enumerate() {
                if st.alive[i] {
                    *m = Some(next);
                    next += 1;
                } else {
                    *m = None;
                }
            }
            let keep = |v: &mut Vec<Vector3<f64>>, alive: &[bool]| {
                let mut k = 0;
                v.retain(|_| {
                    k += 1;
                    alive[k - 1]
                });
            };
            let alive = st.alive.clone();
            keep(&mut st.pos, &alive);
            keep(&mut st.vel, &alive);
            keep(&mut st.omega, &alive);
            keep(&mut st.force, &alive);
            keep(&mut st.torque, &alive);
            let mut k = 0;
            st.radius.retain(|_| {
                k += 1;
                alive[k - 1]
            });
            k = 0;
            st.mass.retain(|_| {
                k += 1;
                alive[k - 1]
            });
            k = 0;
            st.id.retain(|_| {
                k += 1;
                alive[k - 1]
            });
            k = 0;
            st.wall_shear.retain(|_| {
                k += 1;
                alive[(k - 1) / nw]
            });
            st.alive.retain(|a| *a);
        }
        let parallel = self.pool.is_some();
        let old = std::mem::take(&mut st.list);
        let (pos, radius, alive, skin) = (&st.pos, &st.radius, &st.alive, self.setup.skin);
        let build = || {
            NeighbourList::build(
                pos,
                radius,
                alive,
                skin,
                (!old.start.is_empty()).then_some((&old, map.as_slice())),
                parallel,
            )
        };
        let list = match &self.pool {
            Some(p) => p.install(build),
            None => build(),
        };
        st.list = list;
        st.dirty = false;
        st.rebuilds += 1;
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
        st.vel[i] = Vector3::zeros();
        st.omega[i] = Vector3::zeros();
        st.force[i] = Vector3::zeros();
        st.torque[i] = Vector3::zeros();
        let nw = self.setup.walls.len();
        for w in 0..nw {
            st.wall_shear[i * nw + w] = Vector3::zeros();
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
            self.rebuild(false);
        }
        self.forces();
        self.gather_kick(false);
    }

    /// One velocity-Verlet step. Returns the grains removed in it (already removed).
    pub fn step(&mut self) -> Removed {
        if self.state.dirty {
            self.rebuild(false);
        }
        let max_disp2 = self.kick_drift();
        if self.state.list.needs_rebuild(max_disp2) {
            self.rebuild(false);
        }
        self.forces();
        let removed = self.gather_kick(true);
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
        let ref_pos = &st.list.ref_pos;
        let (radius, mass, alive) = (&st.radius, &st.mass, &st.alive);
        let (force, torque) = (&st.force, &st.torque);
        let work = |(c, ((pos, vel), omega)): (
            usize,
            ((&mut [Vector3<f64>], &mut [Vector3<f64>]), &mut [Vector3<f64>]),
        )| {
            let mut sums = (0.0f64, 0.0f64, 0.0f64, 0.0f64); // gravity work, KE down, mass down, max d2
            for l in 0..pos.len() {
                let i = c * CHUNK + l;
                if !alive[i] {
                    continue;
                }
                let m = mass[i];
                let inv_m = 1.0 / m;
                let inv_i = 2.5 * inv_m / (radius[i] * radius[i]);
                vel[l] += (force[i] * inv_m + g) * (0.5 * dt);
                omega[l] += torque[i] * (0.5 * dt * inv_i);
                let step = vel[l] * dt;
                let z_old = pos[l].z;
                pos[l] += step;
                sums.0 += m * g.dot(&step);
                let z_new = pos[l].z;
                if (z_old >= bottom) != (z_new >= bottom) {
                    let ke = 0.5 * m * vel[l].norm_squared()
                        + 0.5 * omega[l].norm_squared() / inv_i;
                    let sign = if z_new < bottom { 1.0 } else { -1.0 };
                    sums.1 += sign * ke;
                    sums.2 += sign * m;
                }
                sums.3 = sums.3.max((pos[l] - ref_pos[i]).norm_squared());
            }
            sums
        };
        let parallel = self.pool.is_some();
        let chunks = st
            .pos
            .chunks_mut(CHUNK)
            .zip(st.vel.chunks_mut(CHUNK))
            .zip(st.omega.chunks_mut(CHUNK))
            .enumerate();
        let sums: Vec<(f64, f64, f64, f64)> = if parallel {
            let v: Vec<_> = chunks.collect();
            self.pool
                .as_ref()
                .unwrap()
                .install(|| v.into_par_iter().map(work).collect())
        } else {
            chunks.map(work).collect()
        };
        let mut max_d2: f64 = 0.0;
        for s in sums {
            st.accounts.gravity_work += s.0;
            st.accounts.orifice_kinetic += s.1;
            st.accounts.orifice_mass += s.2;
            max_d2 = max_d2.max(s.3);
        }
        max_d2
    }

    /// Pass 2: contact forces.
    fn forces(&mut self) {
        let law = self.setup.law;
        match law {
            Law::Hertz(l) => self.forces_with(&l),
            Law::Linear(l) => self.forces_with(&l),
        }
    }

    fn forces_with<L: ContactLaw>(&mut self, law: &L) {
        let dt = self.setup.dt;
        let bottom = self.setup.bottom_z;
        let walls = &self.setup.walls;
        let nw = walls.len();
        let st = &mut self.state;
        let n = st.pos.len();
        let list = &mut st.list;
        self.pair_out.resize(list.partner.len(), PairOut::default());
        self.damp.resize(n, Vector3::zeros());
        self.tang.resize(n, Vector3::zeros());
        // split the per-pair and per-grain arrays at the chunk boundaries of the rows
        let mut units = Vec::with_capacity(n.div_ceil(CHUNK));
        {
            let mut shear_rest: &mut [Vector3<f64>] = &mut list.shear;
            let mut out_rest: &mut [PairOut] = &mut self.pair_out;
            let mut force_rest: &mut [Vector3<f64>] = &mut st.force;
            let mut torque_rest: &mut [Vector3<f64>] = &mut st.torque;
            let mut damp_rest: &mut [Vector3<f64>] = &mut self.damp;
            let mut tang_rest: &mut [Vector3<f64>] = &mut self.tang;
            let mut wall_rest: &mut [Vector3<f64>] = &mut st.wall_shear;
            let mut taken = 0usize;
            for c in 0..n.div_ceil(CHUNK) {
                let rows = c * CHUNK..((c + 1) * CHUNK).min(n);
                let end = list.start[rows.end] as usize;
                let (s, sr) = std::mem::take(&mut shear_rest).split_at_mut(end - taken);
                let (o, or) = std::mem::take(&mut out_rest).split_at_mut(end - taken);
                let (f, fr) = std::mem::take(&mut force_rest).split_at_mut(rows.len());
                let (t, tr) = std::mem::take(&mut torque_rest).split_at_mut(rows.len());
                let (d, dr) = std::mem::take(&mut damp_rest).split_at_mut(rows.len());
                let (g, gr) = std::mem::take(&mut tang_rest).split_at_mut(rows.len());
                let (w, wr) = std::mem::take(&mut wall_rest).split_at_mut(rows.len() * nw);
                shear_rest = sr;
                out_rest = or;
                force_rest = fr;
                torque_rest = tr;
                damp_rest = dr;
                tang_rest = gr;
                wall_rest = wr;
                units.push(RowUnit {
                    rows,
                    k0: taken,
                    shear: s,
                    out: o,
                    force: f,
                    torque: t,
                    damp: d,
                    tang: g,
                    wall_shear: w,
                });
                taken = end;
            }
        }
        let (pos, vel, omega, radius, mass) = (&st.pos, &st.vel, &st.omega, &st.radius, &st.mass);
        let (alive, wall_on) = (&st.alive, &st.wall_on);
        let (start, partner) = (&list.start, &list.partner);
        let work = |u: RowUnit| {
            let mut sums = ContactSums::default();
            let row0 = u.rows.start;
            for i in u.rows {
                let l = i - row0;
                let (xi, vi, wi, ri, mi) = (pos[i], vel[i], omega[i], radius[i], mass[i]);
                let mut f = Vector3::zeros();
                let mut fd = Vector3::zeros();
                let mut ft = Vector3::zeros();
                let mut tq = Vector3::zeros();
                let in_silo = xi.z > bottom;
                for k in start[i] as usize..start[i + 1] as usize {
                    let kl = k - u.k0;
                    let j = partner[k] as usize;
                    let d = xi - pos[j];
                    let rj = radius[j];
                    let rsum = ri + rj;
                    let dist2 = d.norm_squared();
                    if dist2 >= rsum * rsum {
                        u.shear[kl] = Vector3::zeros();
                        u.out[kl] = PairOut::default();
                        continue;
                    }
                    let dist = dist2.sqrt();
                    let nrm = d / dist;
                    let overlap = rsum - dist;
                    let mj = mass[j];
                    let vrel = vi - vel[j];
                    let vn_sep = vrel.dot(&nrm);
                    let vt = vrel - nrm * vn_sep - (wi * ri + omega[j] * rj).cross(&nrm);
                    let c = law.contact(
                        ri * rj / rsum,
                        mi * mj / (mi + mj),
                        overlap,
                        &nrm,
                        -vn_sep,
                        &vt,
                        &mut u.shear[kl],
                        dt,
                    );
                    f += nrm * c.normal + c.tangential;
                    fd += nrm * c.damping;
                    ft += c.tangential;
                    tq -= nrm.cross(&c.tangential) * ri;
                    u.out[kl] = PairOut {
                        n: nrm,
                        f_n: c.normal,
                        f_d: c.damping,
                        f_t: c.tangential,
                    };
                    sums.elastic_normal += c.elastic_normal;
                    sums.elastic_tangential += c.elastic_tangential;
                    if in_silo {
                        sums.virial_silo += c.normal * dist;
                    }
                    sums.contacts += 1;
                }
                if alive[i] {
                    for (w, wall) in walls.iter().enumerate() {
                        let hist = &mut u.wall_shear[l * nw + w];
                        let contact = if wall_on[w] {
                            wall.contact(&xi, ri)
                        } else {
                            None
                        };
                        let Some(wc) = contact else {
                            *hist = Vector3::zeros();
                            continue;
                        };
                        let nrm = wc.normal;
                        let vn_sep = vi.dot(&nrm);
                        let vt = vi - nrm * vn_sep - (wi * ri).cross(&nrm);
                        let c = law.contact(ri, mi, wc.overlap, &nrm, -vn_sep, &vt, hist, dt);
                        f += nrm * c.normal + c.tangential;
                        fd += nrm * c.damping;
                        ft += c.tangential;
                        tq -= nrm.cross(&c.tangential) * ri;
                        sums.elastic_normal += c.elastic_normal;
                        sums.elastic_tangential += c.elastic_tangential;
                        if in_silo {
                            sums.virial_silo += c.normal * (ri - wc.overlap);
                        }
                        sums.contacts += 1;
                    }
                }
                u.force[l] = f;
                u.torque[l] = tq;
                u.damp[l] = fd;
                u.tang[l] = ft;
            }
            sums
        };
        let sums: Vec<ContactSums> = match &self.pool {
            Some(p) => p.install(|| units.into_par_iter().map(work).collect()),
            None => units.into_iter().map(work).collect(),
        };
        let mut cs = ContactState::default();
        for s in sums {
            cs.elastic_normal += s.elastic_normal;
            cs.elastic_tangential += s.elastic_tangential;
            cs.virial_silo += s.virial_silo;
            cs.contacts += s.contacts;
        }
        st.contact = cs;
    }

    /// Pass 3: reactions gathered, second half kick, the powers of the damping and tangential
    /// forces at the full-step velocities, grains below the outlet collected.
    fn gather_kick(&mut self, kick: bool) -> Removed {
        let dt = self.setup.dt;
        let g = self.setup.gravity;
        let removal_z = self.setup.removal_z;
        let st = &mut self.state;
        let (in_start, in_pair) = (&st.list.in_start, &st.list.in_pair);
        let (radius, mass, alive, pos) = (&st.radius, &st.mass, &st.alive, &st.pos);
        let (pair_out, damp, tang) = (&self.pair_out, &self.damp, &self.tang);
        let work = |(c, (((force, torque), vel), omega)): (
            usize,
            (
                ((&mut [Vector3<f64>], &mut [Vector3<f64>]), &mut [Vector3<f64>]),
                &mut [Vector3<f64>],
            ),
        )| {
            let mut gone = Vec::new();
            let (mut p_damp, mut p_tang) = (0.0f64, 0.0f64);
            for l in 0..force.len() {
                let j = c * CHUNK + l;
                if !alive[j] {
                    continue;
                }
                let rj = radius[j];
                let mut f = force[l];
                let mut fd = damp[j];
                let mut ft = tang[j];
                let mut cr = Vector3::zeros();
                for &k in &in_pair[in_start[j] as usize..in_start[j + 1] as usize] {
                    let o = &pair_out[k as usize];
                    f -= o.n * o.f_n + o.f_t;
                    fd -= o.n * o.f_d;
                    ft -= o.f_t;
                    cr += o.n.cross(&o.f_t);
                }
                force[l] = f;
                torque[l] -= cr * rj;
                if !kick {
                    continue;
                }
                let inv_m = 1.0 / mass[j];
                let inv_i = 2.5 * inv_m / (rj * rj);
                vel[l] += (f * inv_m + g) * (0.5 * dt);
                omega[l] += torque[l] * (0.5 * dt * inv_i);
                p_damp += fd.dot(&vel[l]);
                p_tang += ft.dot(&vel[l]) + torque[l].dot(&omega[l]);
                if pos[j].z < removal_z {
                    gone.push(j);
                }
            }
            (gone, p_damp, p_tang)
        };
        let chunks = st
            .force
            .chunks_mut(CHUNK)
            .zip(st.torque.chunks_mut(CHUNK))
            .zip(st.vel.chunks_mut(CHUNK))
            .zip(st.omega.chunks_mut(CHUNK))
            .enumerate();
        let parts: Vec<(Vec<usize>, f64, f64)> = match &self.pool {
            Some(p) => {
                let v: Vec<_> = chunks.collect();
                p.install(|| v.into_par_iter().map(work).collect())
            }
            None => chunks.map(work).collect(),
        };
        let mut removed = Vec::new();
        for (gone, p_damp, p_tang) in parts {
            st.accounts.normal_damping -= p_damp * dt;
            st.accounts.tangential_work -= p_tang * dt;
            removed.extend(gone);
        }
        removed
    }

    /// Translational and rotational kinetic energy of the grains in the simulation [J].
    pub fn kinetic_energy(&self) -> (f64, f64) {
        let st = &self.state;
        let mut trans = 0.0;
        let mut rot = 0.0;
        for i in 0..st.pos.len() {
            if st.alive[i] {
                let m = st.mass[i];
                trans += 0.5 * m * st.vel[i].norm_squared();
                rot += 0.2 * m * st.radius[i] * st.radius[i] * st.omega[i].norm_squared();
            }
        }
        (trans, rot)
    }

    /// Whether every grain's state is finite (a blown-up integration is caught here).
    pub fn is_finite(&self) -> bool {
        let st = &self.state;
        (0..st.pos.len()).all(|i| {
            !st.alive[i]
                || (st.pos[i].iter().all(|x| x.is_finite())
                    && st.vel[i].iter().all(|x| x.is_finite())
                    && st.omega[i].iter().all(|x| x.is_finite()))
        })
    }
}
