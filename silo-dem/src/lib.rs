//! # silo-dem
//!
//! The soft-sphere DEM of the discharging silo, the ground truth every model term is checked
//! against: Hertz-Mindlin contacts with tangential history exactly as LIGGGHTS runs them, exact
//! analytic walls, a Verlet list over a cell grid, deterministic parallel forces (rayon), and
//! measurements of every term of the paper's energy balance.
//!
//! * [`contact`] — the contact laws; [`walls`] — the wall shapes; [`mesh`] — walls of
//!   triangles from STL files; [`timescale`] — Rayleigh time.
//! * [`neighbours`] — cell list and Verlet list with pair history.
//! * [`engine`] — the soft-sphere integrator and the force passes; [`team`] — its worker
//!   threads.
//! * [`backend`] — the [`Engine`] trait the driver runs; [`rapier_engine`] — the same silo on
//!   rapier3d (rigid balls, mesh walls).
//! * [`sim`] — a discharge run: fill, settle, discharge, measure.
//! * [`pack`] — the silo-mini lattice start; [`particles`] — particle files.
//! * [`checkpoint`], [`vtk`] — output; [`isa`] — the hot loops' instruction set.
#![warn(missing_docs)]

pub mod backend;
pub mod checkpoint;
pub mod contact;
pub mod engine;
pub mod error;
pub mod fill;
pub mod isa;
mod kernel;
pub mod mesh;
pub mod neighbours;
pub mod pack;
pub mod particles;
pub mod rapier_engine;
pub mod sim;
pub mod team;
pub mod timescale;
pub mod vtk;
pub mod walls;

pub use backend::{Caveat, Engine, Quality};
pub use error::DemError;
pub use sim::{DemSample, Observer, Phase, Simulation};
