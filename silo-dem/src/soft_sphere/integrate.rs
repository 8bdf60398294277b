//! Integration of the soft-sphere engine: velocity Verlet as LIGGGHTS' `fix nve/sphere`. The
//! first half kick and the drift of every grain (with the gravity work, the crossings of the
//! orifice plane and the largest displacement since the last rebuild), and the completion of a
//! grain after the force pass: its reactions summed in a fixed order, the second half kick, the
//! powers of its damping and tangential forces, its removal below the outlet; with
//! [`SoftSphere::step_ahead`], the next step's first half kick and drift in the same pass.

use nalgebra::Vector3;

use super::SoftSphere;
use super::forces::{Env, Reaction, env};
use super::neighbours::chunk_len;
use crate::backend::{Accounts, Removed};

/// Completes a grain: the reactions from other chunks (`remote`) plus the sums from its own
/// chunk (`local`), always added in that order; then (if `kick`) the second half kick, the
/// powers of its damping and tangential forces at the full-step velocity, and whether it has
/// fallen below the outlet. The force and torque are stored, except for a grain that stays
/// and, with `ahead`, makes the next step's first half kick and drift with them (see
/// [`SoftSphere::step_ahead`]; its sums are added to the second item).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn finish(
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
/// largest squared displacement since the last rebuild \[m^2\], and the grains drifted \[-\].
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct DriftSums {
    gravity_work: f64,
    orifice_kinetic: f64,
    orifice_mass: f64,
    max_d2: f64,
    grains: usize,
}

impl DriftSums {
    /// Adds a chunk's sums to the accounts, and its largest squared displacement and its
    /// grains to the pass's `(largest, grains)`.
    pub(super) fn book(&self, accounts: &mut Accounts, (max_d2, grains): &mut (f64, usize)) {
        accounts.gravity_work += self.gravity_work;
        accounts.orifice_kinetic += self.orifice_kinetic;
        accounts.orifice_mass += self.orifice_mass;
        *max_d2 = max_d2.max(self.max_d2);
        *grains += self.grains;
    }
}

/// What the drift of one grain needs besides its centre: its centre at the last rebuild \[m\],
/// its packed copies (see [`Grains`]) and its mass \[kg\].
pub(super) struct Drift<'a> {
    pub(super) ref_pos: &'a Vector3<f64>,
    pub(super) xr: &'a mut [f64; 4],
    pub(super) vw: &'a mut [f64; 8],
    pub(super) mass: f64,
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
pub(super) fn ahead(fuse: bool, (max_d2, grains): (f64, usize)) -> Option<f64> {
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

impl SoftSphere {
    /// Pass 1: v += dt/2 a, x += dt v. Returns the largest squared displacement since the last
    /// rebuild.
    pub(super) fn kick_drift(&mut self) -> f64 {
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

    /// Pass 3 on several threads: reactions across chunks gathered in ascending pair order, the
    /// second half kick, the powers, grains below the outlet collected; with `fuse`, also pass
    /// 1 of the next step (a chunk's grains are all this pass changes or reads of them).
    pub(super) fn gather_kick(&mut self, kick: bool, fuse: bool) -> Removed {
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
}
