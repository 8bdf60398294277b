//! # silo-model
//!
//! The shared vocabulary of the `silo` workspace ([`Silo`], [`Grains`], [`Scenario`], ...) and the
//! energy-balance model of the outlet flow rate of Madrid, Darias & Pugnaloni, "A differential
//! equation for the flow rate during silo discharge: Beyond the Beverloo rule" (Powders & Grains
//! 2017, arXiv:1611.05277).
//!
//! * [`beverloo`] — Beverloo's rule and its fit of C and k.
//! * [`rheology`] — mu(I) laws and the inertial number.
//! * [`pressure`] — closures for the mean column pressure P(M).
//! * [`energy`] — each power term of the balance.
//! * [`ode`] — the flow-rate ODE (quasi-static and inertial), solved with Dopri5.
//! * [`fit`] — least-squares calibration (alpha of the pressure law, Beverloo's C and k).
//! * [`drive`] — what acts on the silo: piston, vibration, orifice gate, as schedules over time.
//!
//! SI units everywhere.
#![warn(missing_docs)]

pub mod beverloo;
pub mod dem_settings;
pub mod drive;
pub mod energy;
pub mod error;
pub mod fit;
pub mod ode;
pub mod pressure;
pub mod reference;
pub mod rheology;
pub mod scenario;

pub use dem_settings::{ContactModel, DemSettings, EngineKind, MeshWalls, RapierSettings};
pub use drive::{Direction, Drives, Gate, Piston, Schedule, Vibration};
pub use error::{ModelError, Result};
pub use ode::{FlowModel, Sample, Solution, StopReason};
pub use pressure::PressureLaw;
pub use rheology::Rheology;
pub use scenario::{
    DriveCoefficients, Fill, Grains, Hopper, ModelParams, OdeForm, Scenario, Silo, SolverSettings,
};
