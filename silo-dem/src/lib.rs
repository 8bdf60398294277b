//! # silo-dem
//!
//! The soft-sphere DEM of the discharging silo, the ground truth every model term is checked
//! against: Hertz-Mindlin contacts with tangential history exactly as LIGGGHTS runs them, exact
//! analytic walls, a Verlet list over a cell grid, deterministic parallel forces (rayon), and
//! measurements of every term of the paper's energy balance.
//!
//! The crate is built in rooms, each using only the rooms before it in this list (checked by
//! `tests/layout.rs`):
//! * [`physics`] — what grains and walls are: the contact laws, the analytic wall shapes, walls
//!   of triangles, the Rayleigh time.
//! * [`error`] — [`DemError`], and the particle file's error it wraps.
//! * [`backend`] — the interface between the driver and the engines: the [`Engine`] trait, the
//!   state every engine keeps ([`backend::State`]) and its parameters, the walls' order
//!   ([`backend::WallId`]), what an engine cannot measure ([`Caveat`], [`Quality`]).
//! * [`io`] — files: checkpoints, VTK output, particle files, the silo-mini lattice, STL.
//! * [`soft_sphere`] — the soft-sphere engine: its force pass, pair kernel and AVX2 paths,
//!   integration, mesh contacts, list rebuild, cell and Verlet lists, worker threads.
//! * [`rapier`] — the same silo on rapier3d (rigid balls, mesh walls).
//! * [`run`] — a discharge run ([`Simulation`]): set-up, fill, settle, discharge, drives,
//!   measurements and the energy budget, checkpoints.
//!
//! The paths from before the rooms stay, as re-exports: [`sim`] (the driver, with the wall
//! indices), [`engine`] (the soft-sphere engine and the state types), [`mesh`] (meshes with
//! the STL reader), [`rapier_engine`], [`contact`], [`walls`], [`timescale`], [`neighbours`],
//! [`team`], [`isa`], [`fill`], [`pack`], [`particles`], [`checkpoint`], [`vtk`].
//!
//! A small discharge: 150 grains of 2 mm on the seeded lattice in a silo of radius 6 mm with a
//! 10 mm orifice, settled for 0.05 s and discharged for 0.05 s. Every grain is accounted for,
//! and the measured energy budget closes.
//!
//! ```
//! use silo_dem::{DemError, DemSample, Observer, Phase, Simulation};
//! use silo_model::Scenario;
//!
//! let mut s = Scenario::silo_mini();
//! s.silo.radius = 0.006; // [m]
//! s.silo.orifice_diameter = 0.010; // [m]
//! s.dem.grains = Some(150);
//! s.dem.settle_time = 0.05; // [s]
//! s.dem.discharge_time = 0.05; // [s]
//! s.dem.sample_interval = 0.01; // [s]
//!
//! /// keeps every sample
//! struct Keep(Vec<DemSample>);
//! impl Observer for Keep {
//!     fn sample(&mut self, _: &Simulation, x: &DemSample) -> Result<(), DemError> {
//!         self.0.push(x.clone());
//!         Ok(())
//!     }
//! }
//! let mut sim = Simulation::new(s, 1)?;
//! let mut keep = Keep(Vec::new());
//! sim.run(&mut keep, None)?;
//! let last = keep.0.last().unwrap();
//! assert_eq!(last.phase, Phase::Discharging);
//! assert!(sim.time() >= 0.05 - 1e-9, "ran to the end of the discharge");
//! assert_eq!(last.in_silo + last.falling + last.removed as usize, 150);
//! assert!(last.removed > 0, "grains left through the orifice");
//! let b = last.budget;
//! assert!(b.residual().abs() < 1e-2 * b.gravity, "{b:?}");
//! # Ok::<(), DemError>(())
//! ```
#![warn(missing_docs)]

pub mod backend;
pub mod error;
pub mod io;
pub mod physics;
pub mod rapier;
pub mod run;
pub mod soft_sphere;

// The paths from before the rooms, which the workspace's callers use (see the crate's docs).
pub use io::{checkpoint, pack, particles, vtk};
pub use physics::{contact, timescale, walls};
pub use rapier as rapier_engine;
pub use run::fill;
pub use soft_sphere::{isa, neighbours, team};

/// The soft-sphere engine and the state types at their former path (`silo_dem::engine`):
/// re-exported from [`crate::soft_sphere`] and [`crate::backend`].
pub mod engine {
    pub use crate::backend::{
        Accounts, ContactState, Law, MAX_WALLS, Removed, Setup, State, WallMotion, WallSums,
    };
    pub use crate::soft_sphere::{MeshLoads, SORT_EVERY, SORT_MIN, SoftSphere, spatial_order};
}

/// Walls of triangles at their former path (`silo_dem::mesh`): [`crate::physics::mesh`], with
/// the STL reader of [`crate::io::stl`].
pub mod mesh {
    pub use crate::io::stl::parse_stl;
    pub use crate::physics::mesh::*;
}

/// The driver at its former path (`silo_dem::sim`): [`crate::run`], with the wall indices of
/// [`crate::backend`].
pub mod sim {
    pub use crate::backend::{WALL_BOTTOM, WALL_CYLINDER, WALL_PISTON, WALL_SHUTTER, WALLS};
    pub use crate::run::*;
}

pub use backend::{Caveat, Engine, Quality};
pub use error::DemError;
pub use run::{DemSample, InputBounds, Observer, Phase, RunStatus, Simulation};
