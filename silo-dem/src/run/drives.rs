//! The drives of a run: what moves the walls and the grains between steps. The silo's
//! vibration, the gate's rim, the piston (velocity Verlet on its mass under the grains' force
//! and the servo's, or a prescribed velocity), and the re-insertion of removed grains above the
//! column.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use silo_model::Piston;

use super::{Phase, Simulation};
use crate::backend::{WALL_BOTTOM, WALL_CYLINDER, WALL_PISTON, WALL_SHUTTER, WallId};
use crate::error::DemError;
use crate::physics::walls::Wall;

/// The walls that belong to the silo and vibrate with it.
pub(super) const SILO_WALLS: [WallId; 3] = [WALL_CYLINDER, WALL_BOTTOM, WALL_SHUTTER];

/// The piston's own dynamics (a body moving along z).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PistonBody {
    /// height of its face \[m\] (lab frame)
    pub z: f64,
    /// its velocity \[m/s\]
    pub v: f64,
    /// its acceleration in the last step \[m/s^2\]
    pub a: f64,
    /// height relative to the silo (a velocity-controlled piston moves in the silo's frame) \[m\]
    pub z_rel: f64,
    /// upward force of the grains on the piston in the last step \[N\]
    pub force: f64,
    /// downward force applied to it (the servo's, or its weight) \[N\]
    pub applied: f64,
}

impl Simulation {
    /// Puts the piston on the column (its face at the top of the highest grain, at rest) and
    /// starts the loading phase.
    pub(super) fn place_piston(&mut self) {
        let st = self.engine.state();
        let top = (0..st.pos.len())
            .filter(|&i| st.alive[i])
            .map(|i| st.pos[i].z + st.radius[i])
            .fold(0.0f64, f64::max);
        self.driver.piston = Some(PistonBody {
            z: top,
            z_rel: top,
            ..PistonBody::default()
        });
        self.engine.set_wall(WALL_PISTON, true);
        self.engine.move_wall(
            WALL_PISTON,
            Vector3::new(0.0, 0.0, top),
            Vector3::zeros(),
            0.0,
        );
        self.driver.phase = Phase::Loading;
        self.driver.phase_start = self.engine.state().step;
        self.driver.reference = self.reference_now();
        self.driver.previous = None;
        if self.steps.preload == 0 {
            self.open_shutter();
        }
    }

    /// Sets every moving wall for the step about to be taken (its positions are those at the
    /// end of the step): the silo's vibration, the gate's rim, and the first half of the
    /// piston's velocity-Verlet step.
    pub(super) fn drive_before_step(&mut self) -> Result<(), DemError> {
        let dt = self.engine.dt();
        let discharging = self.driver.phase == Phase::Discharging;
        let t = self.time() + dt;
        let drive = &self.scenario.drive;
        let (s, u) = if discharging && drive.vibration.is_some() {
            let (s, u, _) = drive.silo_motion(t);
            (Vector3::from(s), Vector3::from(u))
        } else {
            (Vector3::zeros(), Vector3::zeros())
        };
        if drive.vibration.is_some() {
            for w in SILO_WALLS {
                self.engine.move_wall(w, s, u, 0.0);
            }
        }
        if discharging && let Some(gate) = &drive.gate {
            let d = gate.diameter.value(t);
            let rate = gate.diameter.rate(t);
            if let Wall::OrificePlate {
                z,
                orifice_radius,
                outer_radius,
            } = self.engine.walls()[WALL_BOTTOM]
            {
                let r = 0.5 * d;
                if r != orifice_radius {
                    self.engine.reshape_wall(
                        WALL_BOTTOM,
                        Wall::OrificePlate {
                            z,
                            orifice_radius: r,
                            outer_radius,
                        },
                        r - orifice_radius,
                    )?;
                }
                self.engine.move_wall(WALL_BOTTOM, s, u, 0.5 * rate);
            }
        }
        let Some(mut p) = self.driver.piston else {
            return Ok(());
        };
        match (drive.piston.as_ref(), discharging) {
            (Some(Piston::Velocity { speed, .. }), true) => {
                let v_rel = -speed.value(t);
                p.z_rel += v_rel * dt;
                p.z = p.z_rel + s.z;
                p.v = v_rel + u.z;
                p.a = 0.0;
            }
            _ => {
                // velocity Verlet: half kick, drift
                p.v += 0.5 * dt * p.a;
                p.z += p.v * dt;
                p.z_rel = p.z - s.z;
            }
        }
        // the velocity at the end of the step, as the grains' powers use theirs
        let v_end = p.v + 0.5 * dt * p.a;
        self.engine.move_wall(
            WALL_PISTON,
            Vector3::new(s.x, s.y, p.z),
            Vector3::new(u.x, u.y, v_end),
            0.0,
        );
        self.driver.piston = Some(p);
        Ok(())
    }

    /// The second half of the piston's step: the grains' force on it, the servo's (or its
    /// weight), its acceleration.
    pub(super) fn drive_after_step(&mut self) {
        let Some(mut p) = self.driver.piston else {
            return;
        };
        let dt = self.engine.dt();
        let drive = &self.scenario.drive;
        let Some(piston) = drive.piston.as_ref() else {
            return;
        };
        p.force = -self.engine.state().contact.walls.force[WALL_PISTON].z;
        let discharging = self.driver.phase == Phase::Discharging;
        let t = if discharging { self.time() } else { 0.0 };
        let m_p = piston.mass();
        match piston {
            Piston::Force { pressure, .. } => {
                p.applied = pressure.value(t) * self.scenario.silo.section_area();
                p.a = (p.force - p.applied) / m_p;
                p.v += 0.5 * dt * p.a;
            }
            Piston::Velocity { .. } if !discharging => {
                p.applied = m_p * self.scenario.gravity;
                p.a = (p.force - p.applied) / m_p;
                p.v += 0.5 * dt * p.a;
            }
            Piston::Velocity { .. } => {
                p.applied = p.force;
            }
        }
        self.driver.piston = Some(p);
    }

    /// Re-inserts removed grains at rest above the column, at seeded random places that do not
    /// overlap any grain.
    pub(super) fn reinsert(&mut self, removed: &[usize]) {
        let r_s = self.scenario.silo.radius;
        let st = self.engine.state();
        let top = (0..st.pos.len())
            .filter(|&i| st.alive[i])
            .map(|i| st.pos[i].z + st.radius[i])
            .fold(0.0f64, f64::max);
        for &i in removed {
            let count = self.engine.state().accounts.reinserted;
            let mut rng = ChaCha8Rng::seed_from_u64(self.scenario.dem.seed);
            rng.set_stream(count + 1);
            let r = self.engine.state().radius[i];
            let reach = r_s - r * 1.01;
            let mut placed = None;
            for attempt in 0..200 {
                let z = top + r * (1.5 + 2.0 * (attempt / 50) as f64);
                let (x, y) = loop {
                    let x = reach * (2.0 * rng.random::<f64>() - 1.0);
                    let y = reach * (2.0 * rng.random::<f64>() - 1.0);
                    if x * x + y * y <= reach * reach {
                        break (x, y);
                    }
                };
                let p = Vector3::new(x, y, z);
                let st = self.engine.state();
                let free = (0..st.pos.len()).all(|j| {
                    !st.alive[j]
                        || st.pos[j].z < z - 3.0 * r
                        || (st.pos[j] - p).norm() > st.radius[j] + r
                });
                if free {
                    placed = Some(p);
                    break;
                }
            }
            if let Some(p) = placed {
                self.engine.revive(i, p);
            }
        }
    }
}
