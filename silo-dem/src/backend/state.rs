//! The state every engine keeps and the driver reads: the grains, the walls' switches and
//! motions, the running energy accounts and what the last contact pass measured ([`State`],
//! what a checkpoint holds), and an engine's fixed parameters ([`Setup`]).

use std::sync::Arc;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::backend::NeighbourList;
use crate::physics::contact::{HertzMindlin, LinearSpringDashpot};
use crate::physics::mesh::{MeshShear, MeshWall};
use crate::physics::walls::Wall;

/// Most walls an engine can hold (the per-grain near mask is a `u8`).
pub const MAX_WALLS: usize = 8;

/// How a wall moves: a rigid translation of its rest shape, plus (for an orifice plate whose
/// rim is a gate) a radial velocity of its material. Its velocity enters the contact forces
/// (the grains feel the relative velocity) and the work it does on the grains is accounted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct WallMotion {
    /// displacement of the wall from its rest shape \[m\]
    pub offset: Vector3<f64>,
    /// velocity of the wall \[m/s\]
    pub velocity: Vector3<f64>,
    /// radial velocity of the wall's material away from the axis through `offset` \[m/s\] (an
    /// iris closing has a negative one)
    pub radial_rate: f64,
    /// how far the wall has moved since the last list rebuild \[m\]
    pub travel: f64,
}

impl WallMotion {
    /// The wall's velocity at its point `p` \[m/s\].
    #[inline]
    pub fn surface_velocity(&self, p: &Vector3<f64>) -> Vector3<f64> {
        if self.radial_rate == 0.0 {
            return self.velocity;
        }
        let (x, y) = (p.x - self.offset.x, p.y - self.offset.y);
        let rho = (x * x + y * y).sqrt();
        if rho == 0.0 {
            self.velocity
        } else {
            self.velocity + Vector3::new(x / rho, y / rho, 0.0) * self.radial_rate
        }
    }
}

/// The contact law of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Law {
    /// Hertz-Mindlin with tangential history
    Hertz(HertzMindlin),
    /// linear spring-dashpot
    Linear(LinearSpringDashpot),
}

/// Running totals since the engine started \[J\], \[kg\], \[-\].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Accounts {
    /// work done by gravity on the grains in the simulation \[J\]
    pub gravity_work: f64,
    /// energy dissipated by normal damping: minus the power of the damping forces, evaluated
    /// with the full-step velocities (the velocity-Verlet work of a force F_n over step n is
    /// exactly F_n . v_n dt), summed \[J\]
    pub normal_damping: f64,
    /// minus the work of the tangential forces and their torques, F_t . v_n + T . omega_n,
    /// summed \[J\]; less the change of the tangential springs' energy it is the friction
    /// dissipation
    pub tangential_work: f64,
    /// kinetic energy (translation and rotation) the removed grains carried away \[J\]
    pub removed_kinetic: f64,
    /// mass of the removed grains \[kg\]
    pub removed_mass: f64,
    /// grains removed \[-\]
    pub removed: u64,
    /// kinetic energy carried down through the orifice plane z = 0 (net of any grain that comes
    /// back up) \[J\]
    pub orifice_kinetic: f64,
    /// mass carried down through the orifice plane (net) \[kg\]
    pub orifice_mass: f64,
    /// grains re-inserted at the top \[-\]
    pub reinserted: u64,
    /// work done on the grains by each wall, `sum F . u dt` with u the wall's velocity at the
    /// contact point \[J\] (zero for a wall at rest)
    pub wall_work: [f64; MAX_WALLS],
}

/// What the moving walls did in one force pass: per wall the force on the grains and its power
/// at the wall's velocity; over all walls the power of the damping and tangential parts at the
/// wall's velocity (the corrections that turn the grains' powers into relative ones).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct WallSums {
    /// force of each wall on the grains \[N\]
    pub force: [Vector3<f64>; MAX_WALLS],
    /// power of each wall on the grains, F . u \[W\]
    pub power: [f64; MAX_WALLS],
    /// sum over wall contacts of F_damping . u \[W\]
    pub damping_power: f64,
    /// sum over wall contacts of F_t . u \[W\]
    pub tangential_power: f64,
}

impl WallSums {
    pub(crate) fn add(&mut self, o: &WallSums) {
        for w in 0..MAX_WALLS {
            self.force[w] += o.force[w];
            self.power[w] += o.power[w];
        }
        self.damping_power += o.damping_power;
        self.tangential_power += o.tangential_power;
    }
}

/// Snapshot of what the contact pass measured in the last step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ContactState {
    /// elastic energy in the normal springs \[J\]
    pub elastic_normal: f64,
    /// elastic energy in the tangential springs \[J\]
    pub elastic_tangential: f64,
    /// sum of f_n |branch| over the contacts of grains above the bottom (pair: centre to
    /// centre; wall: centre to contact point) \[J\]; Tr(sigma) V of the contact stress
    pub virial_silo: f64,
    /// number of contacts \[-\]
    pub contacts: u64,
    /// forces and powers of the walls
    pub walls: WallSums,
}

/// The whole mutable state of the engine (what a checkpoint holds).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct State {
    /// centres \[m\]
    pub pos: Vec<Vector3<f64>>,
    /// velocities \[m/s\]
    pub vel: Vec<Vector3<f64>>,
    /// angular velocities \[rad/s\]
    pub omega: Vec<Vector3<f64>>,
    /// contact force of the last step \[N\]
    pub force: Vec<Vector3<f64>>,
    /// contact torque of the last step \[N m\]
    pub torque: Vec<Vector3<f64>>,
    /// radii \[m\]
    pub radius: Vec<f64>,
    /// masses \[kg\]
    pub mass: Vec<f64>,
    /// identifiers (stable through renumbering)
    pub id: Vec<u32>,
    /// grains still in the simulation
    pub alive: Vec<bool>,
    /// tangential history of each grain with each wall, `wall_shear[i * walls + w]` \[m\]
    /// (zero for the mesh walls, whose history is `mesh_shear`)
    pub wall_shear: Vec<Vector3<f64>>,
    /// tangential history of each grain with the triangles of each mesh wall it touches,
    /// `mesh_shear[i * meshes + m]`, ascending by triangle. Not part of the serialised state
    /// (a checkpoint appends it after the state, so that files without meshes keep their format);
    /// an engine sizes it when it starts.
    #[serde(skip)]
    pub mesh_shear: Vec<Vec<MeshShear>>,
    /// which walls are present (the shutter is removed to start the discharge)
    pub wall_on: Vec<bool>,
    /// per grain, bit w set if wall w is within reach until the next list rebuild
    pub wall_near: Vec<u8>,
    /// how each wall moves
    pub wall_motion: Vec<WallMotion>,
    /// the Verlet list and the pair history
    pub list: NeighbourList,
    /// the list must be rebuilt before the next force pass
    pub dirty: bool,
    /// steps taken \[-\]
    pub step: u64,
    /// simulated time \[s\]
    pub time: f64,
    /// running totals
    pub accounts: Accounts,
    /// what the last contact pass measured
    pub contact: ContactState,
    /// list rebuilds so far \[-\]
    pub rebuilds: u64,
}

/// Fixed parameters of an engine.
#[derive(Debug, Clone)]
pub struct Setup {
    /// time step \[s\]
    pub dt: f64,
    /// gravity vector \[m/s^2\]
    pub gravity: Vector3<f64>,
    /// the contact law (grain-grain and grain-wall)
    pub law: Law,
    /// the walls, in a fixed order
    pub walls: Vec<Wall>,
    /// the meshes that the [`Wall::Mesh`] walls name
    pub meshes: Vec<Arc<MeshWall>>,
    /// Verlet skin \[m\]
    pub skin: f64,
    /// height of the bottom (the orifice plane) \[m\]
    pub bottom_z: f64,
    /// grains below this height are removed \[m\]
    pub removal_z: f64,
    /// worker threads (1: everything on the calling thread)
    pub threads: usize,
}

/// Grains removed in the last step, in index order.
pub type Removed = Vec<usize>;

impl State {
    /// Translational and rotational kinetic energy of the grains in the simulation \[J\] (solid
    /// spheres, I = 2 m r^2 / 5), whichever engine moves them.
    pub fn kinetic_energy(&self) -> (f64, f64) {
        let mut trans = 0.0;
        let mut rot = 0.0;
        for i in 0..self.pos.len() {
            if self.alive[i] {
                let m = self.mass[i];
                trans += 0.5 * m * self.vel[i].norm_squared();
                rot += 0.2 * m * self.radius[i] * self.radius[i] * self.omega[i].norm_squared();
            }
        }
        (trans, rot)
    }

    /// Whether every grain in the simulation has a finite position, velocity and spin.
    pub fn is_finite(&self) -> bool {
        (0..self.pos.len()).all(|i| {
            !self.alive[i]
                || (self.pos[i].iter().all(|x| x.is_finite())
                    && self.vel[i].iter().all(|x| x.is_finite())
                    && self.omega[i].iter().all(|x| x.is_finite()))
        })
    }
}
