//! # silo
//!
//! The composition root of the workspace: the `silo` command line, and the adapters where
//! [`silo_model`], [`silo_dem`] and [`silo_control`] meet. Also the edges every job shares: output
//! folders, CSV traces with units in the header, summaries and PNG plots.

pub mod calibrate;
pub mod control_job;
pub mod dem_job;
pub mod dem_plant;
pub mod model_job;
pub mod output;
pub mod plot;
pub mod serve_job;

pub use silo_control;
pub use silo_dem;
pub use silo_model;
