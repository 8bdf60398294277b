//! The whole calibration in one call ([`pipeline`]): the model calibrated on the calibration
//! runs, checked on every run, the realisations of a run compared as means, and each validation
//! effect judged against the DEM's scatter of it, all in one [`Report`]. `silo fit` and the
//! drive_sweep example both print and write theirs from it.

use std::path::Path;

use super::calibrate::{Calibration, calibrate};
use super::error::{FitError, Result};
use super::trace::{Role, Trace};
use super::validate::{
    EffectCheck, EffectSummary, Ensemble, NullScatter, Validation, checks_against_null_runs,
    ensembles, table, validate, validation_errors,
};
use crate::ModelParams;

/// What the calibration on a set of runs comes to.
#[derive(Debug, Clone)]
pub struct Report {
    /// the calibrated model, and each fitted parameter with its standard error
    pub calibration: Calibration,
    /// how well the calibrated model predicts each run, in the traces' order
    pub rows: Vec<Validation>,
    /// the runs with two or more realisations, compared as means, sorted by name
    pub ensembles: Vec<Ensemble>,
    /// the validation runs' RMS errors, an ensemble counted once by its mean
    /// ([`validation_errors`]) \[-\]
    pub validation_errors: Vec<(String, f64)>,
    /// the DEM's scatter of one realisation's effect, from the null runs (None without them)
    pub null: Option<NullScatter>,
    /// each validation effect against that scatter (none without null runs)
    pub checks: Vec<EffectCheck>,
    /// what the checks come to
    pub effects: EffectSummary,
}

/// Calibrates `start` on the traces whose role is [`Role::Calibrate`] ([`calibrate`]), compares
/// the calibrated model with every trace ([`validate`]), compares the realisations of each run
/// as means ([`ensembles`]), and judges each validation effect against the null runs' scatter
/// ([`checks_against_null_runs`]).
pub fn pipeline(traces: &[Trace], start: &ModelParams) -> Result<Report> {
    let calibration = calibrate(traces, start)?;
    let rows = validate(traces, &calibration.model)?;
    let ensembles = ensembles(traces, &rows, &calibration.model)?;
    let validation_errors = validation_errors(&rows, &ensembles);
    let (null, checks) = checks_against_null_runs(&rows, traces, &ensembles);
    let effects = EffectSummary::of(&checks);
    Ok(Report {
        calibration,
        rows,
        ensembles,
        validation_errors,
        null,
        checks,
        effects,
    })
}

impl Report {
    /// The runs calibrated on [-].
    pub fn calibration_runs(&self) -> usize {
        self.rows
            .iter()
            .filter(|r| r.role == Role::Calibrate)
            .count()
    }

    /// The largest validation RMS error, an ensemble by its mean (0 without validation runs)
    /// \[-\].
    pub fn max_validation_rms_error(&self) -> f64 {
        self.validation_errors
            .iter()
            .map(|v| v.1)
            .fold(0.0, f64::max)
    }

    /// The largest RMS error of a single driven validation run (undriven runs left out; 0
    /// without driven validation runs) \[-\].
    pub fn max_validation_rms_error_single_runs(&self) -> f64 {
        self.rows
            .iter()
            .filter(|r| r.role == Role::Validate && !r.drive.starts_with("none"))
            .map(|r| r.rms_error)
            .fold(0.0, f64::max)
    }

    /// The validation table ([`table`]) of the `traces` the report was made from.
    pub fn table(&self, traces: &[Trace]) -> String {
        table(&self.rows, traces)
    }

    /// Writes the calibrated model to `path` as TOML (`calibrated_model.toml`: the `[model]`
    /// section of a scenario).
    pub fn write_model(&self, path: &Path) -> Result<()> {
        let text =
            toml::to_string_pretty(&self.calibration.model).map_err(|source| FitError::Toml {
                path: path.to_path_buf(),
                source,
            })?;
        std::fs::write(path, text).map_err(FitError::io("write", path))
    }
}
