//! Errors of the DEM crate: [`DemError`], and the particle file's [`ParticleFileError`] that it
//! wraps (defined here, beside the crate's error, so that the errors depend on no room but the
//! physics whose errors they wrap; [`crate::io::particles`] re-exports it).

use thiserror::Error;

use crate::physics::contact::ContactError;
use crate::physics::mesh::MeshError;

/// Everything that can stop a DEM run from starting or going on.
#[derive(Debug, Error)]
pub enum DemError {
    /// The scenario is invalid (names the field and the value).
    #[error(transparent)]
    Scenario(#[from] silo_model::ModelError),
    /// A material parameter is out of range.
    #[error("invalid grains: {0}")]
    Contact(#[from] ContactError),
    /// The time step cannot give a stable, accurate integration.
    #[error(
        "invalid `dem.time_step` = {step} s: must not exceed {limit:.4e} s ({reason}); choose a smaller step"
    )]
    TimeStep {
        /// the step asked for \[s\]
        step: f64,
        /// the largest step allowed \[s\]
        limit: f64,
        /// where the limit comes from
        reason: String,
    },
    /// The particle file cannot be read.
    #[error(transparent)]
    ParticleFile(#[from] ParticleFileError),
    /// A grain of the initial state does not fit the silo.
    #[error("grain {id} of the initial state: {message}")]
    Grain {
        /// its identifier
        id: u64,
        /// what is wrong
        message: String,
    },
    /// The integration blew up (a non-finite position or velocity).
    #[error("the simulation became unstable at t = {time} s (step {step}): {message}")]
    Unstable {
        /// simulated time \[s\]
        time: f64,
        /// step index
        step: u64,
        /// what was found
        message: String,
    },
    /// A worker pool could not be made.
    #[error("cannot start {threads} worker threads: {message}")]
    Threads {
        /// threads asked for
        threads: usize,
        /// why not
        message: String,
    },
    /// A file could not be written or read.
    #[error("{path}: {message}")]
    Io {
        /// the file
        path: String,
        /// what failed
        message: String,
    },
    /// A wall mesh cannot be read or used (names the file, and the triangle).
    #[error(transparent)]
    Mesh(#[from] MeshError),
    /// A checkpoint file is not one this version can resume.
    #[error("checkpoint `{path}`: {message}")]
    Checkpoint {
        /// the file
        path: String,
        /// what is wrong
        message: String,
    },
    /// An engine cannot do what was asked (names the engine).
    #[error("the {engine} engine: {message}")]
    Engine {
        /// the engine's name
        engine: &'static str,
        /// what it cannot do
        message: String,
    },
}

/// A particle file that cannot be used.
#[derive(Debug, Error)]
pub enum ParticleFileError {
    /// The file could not be opened or read.
    #[error("cannot read particle file `{path}`: {message}")]
    Io {
        /// the file
        path: String,
        /// what failed
        message: String,
    },
    /// A line is malformed.
    #[error("particle file `{path}`, line {line}: {message}")]
    Line {
        /// the file
        path: String,
        /// 1-based line number (the header is line 1)
        line: u64,
        /// what is wrong
        message: String,
    },
}
