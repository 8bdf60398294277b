//! Errors of the calibration against traces ([`crate::fit`]'s `trace`, `calibrate`, `validate`
//! and the pipeline): each names the file, the run or the field concerned.

use std::path::PathBuf;

use thiserror::Error;

use crate::ModelError;

/// Everything that can go wrong when reading or writing a run, calibrating the model on runs or
/// validating it on them.
#[derive(Debug, Error)]
pub enum FitError {
    /// A file or folder could not be read, written or created.
    #[error("cannot {action} {}", path.display())]
    Io {
        /// "read", "write" or "create"
        action: &'static str,
        /// the file or folder
        path: PathBuf,
        /// the underlying I/O error
        #[source]
        source: std::io::Error,
    },
    /// A CSV file could not be opened, read or written.
    #[error("cannot {action} {}", path.display())]
    Csv {
        /// "read" or "write"
        action: &'static str,
        /// the file
        path: PathBuf,
        /// what the CSV reader or writer reported
        #[source]
        source: csv::Error,
    },
    /// A record of a CSV file is malformed.
    #[error("{}: record {line}", path.display())]
    Record {
        /// the file
        path: PathBuf,
        /// its line, counting the header as line 1
        line: usize,
        /// what the CSV reader reported
        #[source]
        source: csv::Error,
    },
    /// A trace lacks a column the calibration reads.
    #[error("{}: no column `{column}`", path.display())]
    NoColumn {
        /// the trace
        path: PathBuf,
        /// the column's header, unit included
        column: String,
    },
    /// A trace's cell that should hold a number does not.
    #[error("{}: line {line}: `{value}` is not a number", path.display())]
    NotANumber {
        /// the trace
        path: PathBuf,
        /// its line, counting the header as line 1
        line: usize,
        /// the cell as written
        value: String,
        /// what the parser reported
        #[source]
        source: std::num::ParseFloatError,
    },
    /// A run's scenario cannot be read, or is invalid.
    #[error("run `{run}`")]
    Scenario {
        /// the run
        run: String,
        /// what is wrong with the scenario
        #[source]
        source: ModelError,
    },
    /// A run's metadata (`run.toml`) is not valid TOML for a [`crate::fit::trace::RunMeta`].
    #[error("{}", path.display())]
    Meta {
        /// the file
        path: PathBuf,
        /// the field and line at fault
        #[source]
        source: toml::de::Error,
    },
    /// A value cannot be written as TOML.
    #[error("cannot write {} as TOML", path.display())]
    Toml {
        /// the file it was for
        path: PathBuf,
        /// what the serialiser reported
        #[source]
        source: toml::ser::Error,
    },
    /// A run's rest before the opening is negative or not finite.
    #[error("{}: invalid `rest` = {value}: must be a finite time >= 0 [s]", path.display())]
    InvalidRest {
        /// the run's `run.toml`
        path: PathBuf,
        /// the value found \[s\]
        value: f64,
    },
    /// A run has too few discharge samples to compare a flow rate.
    #[error("run `{run}`: {samples} discharge samples are too few")]
    TooFewSamples {
        /// the run
        run: String,
        /// the samples after the opening \[-\]
        samples: usize,
    },
    /// The model cannot be solved for a run's scenario.
    #[error("run `{run}`: the model cannot be solved")]
    Predict {
        /// the run
        run: String,
        /// what the model reported
        #[source]
        source: ModelError,
    },
    /// A calibration step's least-squares fit could not be made.
    #[error("fitting {what}")]
    Fit {
        /// the parameters fitted, and to which runs
        what: String,
        /// what the fit reported
        #[source]
        source: ModelError,
    },
    /// No undriven run calibrates: the undriven flow (alpha, rho_o / rho_b) cannot be fitted.
    #[error("calibration needs at least one undriven calibration run")]
    NoUndrivenRun,
    /// The realisations of an ensemble have no compared sample in common.
    #[error("the realisations of {ensemble} share no compared sample")]
    NoCommonSample {
        /// the ensemble's name (its runs' without the realisation tag)
        ensemble: String,
    },
}

impl FitError {
    /// [`FitError::Io`] for `path`.
    pub(crate) fn io(
        action: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| FitError::Io {
            action,
            path,
            source,
        }
    }

    /// [`FitError::Csv`] for `path`.
    pub(crate) fn csv(
        action: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(csv::Error) -> Self {
        let path = path.into();
        move |source| FitError::Csv {
            action,
            path,
            source,
        }
    }
}

/// Shorthand result type of the calibration.
pub type Result<T, E = FitError> = std::result::Result<T, E>;
