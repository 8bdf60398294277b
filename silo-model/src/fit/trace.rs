//! A run as the calibration sees it: [`Trace`], the mass in the silo and the column pressure at
//! each sample of one discharge, with its scenario and its metadata ([`RunMeta`]: what the run is
//! for, its undriven reference, its rest before the opening); reading it from a run folder and
//! writing it there; and the windowed flow rate both the DEM and the model are compared by.
//!
//! A run folder holds `trace.csv` (a [`Table`]: a time series with named columns, units in
//! brackets; the columns read are [`TIME`], [`PHASE`], [`MASS`] and [`PRESSURE`], whatever else
//! it holds), `scenario.toml` (its fill set to what was measured: the settled bulk density and the
//! mass in the silo when the orifice opened), `run.toml` ([`RunMeta`], optional) and optionally
//! `summary.txt` (its `rho_b_kg_m3` line: the packing's bulk density). This crate knows no DEM:
//! the root package turns a DEM run's samples into a [`Table`] and a [`Trace`].
//!
//! The ODE is solved for the run's scenario and compared with it through the **windowed flow
//! rate** `Q(t) = (M(t - w) - M(t)) / w`, computed the same way from both (w = 0.1 s, five
//! periods of a 50 Hz vibration, so both see the cycle-averaged flow). The comparison runs over
//! the discharge proper: from 0.1 s (after the start-up transient the quasi-static ODE does not
//! model) until 20% of the initial mass is left (below it the free surface is a crater down to
//! the orifice and the DEM's flow dies away). "Early" is while 90% to 70% of the mass is left,
//! "late" while 40% to 20% is.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::{FitError, Result};
use crate::{FlowModel, ModelParams, Scenario};

/// Window of the flow rate \[s\] (0.1 s: five periods of a 50 Hz vibration, and about 350 grains
/// of silo-mini, so that the DEM's own fluctuations stay near 2-3%).
pub const FLOW_WINDOW: f64 = 0.1;
/// The comparison starts here \[s\].
pub const COMPARE_FROM: f64 = 0.1;
/// ... and ends when this share of the initial mass is left \[-\] (below it the free surface
/// is a crater reaching the orifice and the flow dies away in the DEM: no column is left for
/// the balance to describe).
pub const COMPARE_DOWN_TO: f64 = 0.2;
/// Mass shares that bound the early window \[-\].
pub const EARLY: (f64, f64) = (0.7, 0.9);
/// Mass shares that bound the late window \[-\] (the column then shorter than the silo's
/// diameter).
pub const LATE: (f64, f64) = (0.2, 0.4);

/// The trace's column of the time since the orifice opened (negative before it) \[s\].
pub const TIME: &str = "t [s]";
/// The trace's column of the run's phase.
pub const PHASE: &str = "phase";
/// The trace's column of the mass in the silo \[kg\].
pub const MASS: &str = "mass_silo [kg]";
/// The trace's column of the column pressure Tr(sigma)/3 \[Pa\].
pub const PRESSURE: &str = "P [Pa]";
/// The values of the [`PHASE`] column of the samples after the orifice opened (the names
/// `silo-dem` gives its phases `Discharging` and `Done`; the root package's tests check that
/// they agree). The samples of the other phases (settling, loading) are not read.
pub const DISCHARGE_PHASES: [&str; 2] = ["discharge", "done"];

/// What a run is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    /// fitted to
    Calibrate,
    /// predicted, never fitted to
    Validate,
}

/// The run's metadata, `run.toml` beside its `trace.csv` and `scenario.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunMeta {
    /// calibrate or validate
    pub role: Role,
    /// name of the undriven run from the same start, for the drive's effect
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<String>,
    /// how long the settled packing rested with the orifice shut before it opened, a piston's
    /// preload included \[s\]: undriven runs are pooled into a drive's reference flow only with
    /// the reference's rest
    #[serde(default, skip_serializing_if = "is_zero")]
    pub rest: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// A time series with named columns, as a run's `trace.csv` holds it: the header (each name
/// with its unit in brackets, [`TIME`] first) and one record per sample, each value as the run
/// wrote it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    /// the columns' names
    pub header: Vec<String>,
    /// one record per sample, a value per column
    pub records: Vec<Vec<String>>,
}

impl Table {
    /// Writes the table to `path` as CSV, the header first.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let csv = |e: csv::Error| FitError::csv("write", path)(e);
        let mut w = csv::Writer::from_path(path).map_err(csv)?;
        w.write_record(&self.header).map_err(csv)?;
        for r in &self.records {
            w.write_record(r).map_err(csv)?;
        }
        w.flush().map_err(FitError::io("write", path))
    }
}

/// One discharge, as the calibration sees it.
#[derive(Debug, Clone)]
pub struct Trace {
    /// the run's name (its folder's)
    pub name: String,
    /// its metadata
    pub meta: RunMeta,
    /// the scenario, its fill set to the run's packing
    pub scenario: Scenario,
    /// sample times since the orifice opened \[s\]
    pub t: Vec<f64>,
    /// mass in the silo \[kg\]
    pub mass: Vec<f64>,
    /// column pressure Tr(sigma)/3 \[Pa\]
    pub pressure: Vec<f64>,
}

/// Sets the scenario's fill to a measured packing: bulk density `rho_b` \[kg/m^3\], initial
/// mass `m0` \[kg\].
pub fn fill_from_dem(scenario: &mut Scenario, rho_b: f64, m0: f64) {
    scenario.fill.bulk_density = rho_b;
    scenario.fill.height = m0 / (rho_b * scenario.silo.section_area());
}

impl Trace {
    /// A trace from series sampled at equal intervals from t = 0 (the orifice's opening): times
    /// \[s\], mass in the silo \[kg\], column pressure \[Pa\]; the scenario's fill is set to the
    /// packing's bulk density `rho_b` \[kg/m^3\] and the first sample's mass.
    pub fn from_series(
        name: &str,
        meta: RunMeta,
        scenario: &Scenario,
        rho_b: f64,
        t: Vec<f64>,
        mass: Vec<f64>,
        pressure: Vec<f64>,
    ) -> Result<Trace> {
        if t.len() < 10 {
            return Err(FitError::TooFewSamples {
                run: name.to_string(),
                samples: t.len(),
            });
        }
        let mut scenario = scenario.clone();
        fill_from_dem(&mut scenario, rho_b, mass[0]);
        scenario.validate().map_err(|source| FitError::Scenario {
            run: name.to_string(),
            source,
        })?;
        Ok(Trace {
            name: name.to_string(),
            meta,
            scenario,
            t,
            mass,
            pressure,
        })
    }

    /// Writes `trace.csv` (`samples`: the run's whole time series, of which this trace holds
    /// the discharge), `scenario.toml` (the fill as measured) and `run.toml` into `dir`.
    pub fn write(&self, dir: &Path, samples: &Table) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(FitError::io("create", dir))?;
        samples.write_csv(&dir.join("trace.csv"))?;
        let path = dir.join("scenario.toml");
        std::fs::write(&path, self.scenario.to_toml_string())
            .map_err(FitError::io("write", &path))?;
        self.write_meta(dir)
    }

    /// Writes `run.toml` (role and reference) into `dir`, leaving the trace as it is.
    pub fn write_meta(&self, dir: &Path) -> Result<()> {
        let path = dir.join("run.toml");
        let text = toml::to_string(&self.meta).map_err(|source| FitError::Toml {
            path: path.clone(),
            source,
        })?;
        std::fs::write(&path, text).map_err(FitError::io("write", &path))
    }

    /// Reads a run folder: `trace.csv` (its samples of the [`DISCHARGE_PHASES`] from t = 0),
    /// `scenario.toml`, and `run.toml` (optional: without it the run calibrates). The bulk
    /// density is the one in `summary.txt` (`rho_b_kg_m3`) when present, else the scenario's.
    pub fn read(dir: &Path) -> Result<Trace> {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        let scenario = Scenario::from_file(dir.join("scenario.toml")).map_err(|source| {
            FitError::Scenario {
                run: name.clone(),
                source,
            }
        })?;
        let meta_path = dir.join("run.toml");
        let meta = match std::fs::read_to_string(&meta_path) {
            Ok(text) => toml::from_str(&text).map_err(|source| FitError::Meta {
                path: meta_path.clone(),
                source,
            })?,
            Err(_) => RunMeta {
                role: Role::Calibrate,
                reference: None,
                rest: 0.0,
            },
        };
        if !(meta.rest.is_finite() && meta.rest >= 0.0) {
            return Err(FitError::InvalidRest {
                path: meta_path,
                value: meta.rest,
            });
        }
        let rho_b = std::fs::read_to_string(dir.join("summary.txt"))
            .ok()
            .and_then(|s| {
                s.lines().find_map(|l| {
                    let (k, v) = l.split_once('=')?;
                    (k.trim() == "rho_b_kg_m3").then(|| v.trim().parse::<f64>().ok())?
                })
            })
            .unwrap_or(scenario.fill.bulk_density);
        let path = dir.join("trace.csv");
        let mut r = csv::Reader::from_path(&path).map_err(FitError::csv("read", &path))?;
        let header = r.headers().map_err(FitError::csv("read", &path))?.clone();
        let col = |n: &str| {
            header
                .iter()
                .position(|h| h == n)
                .ok_or_else(|| FitError::NoColumn {
                    path: path.clone(),
                    column: n.to_string(),
                })
        };
        let (ct, cp, cm, cpr) = (col(TIME)?, col(PHASE)?, col(MASS)?, col(PRESSURE)?);
        let (mut t, mut mass, mut pressure) = (Vec::new(), Vec::new(), Vec::new());
        for (line, rec) in r.records().enumerate() {
            let rec = rec.map_err(|source| FitError::Record {
                path: path.clone(),
                line: line + 2,
                source,
            })?;
            let num = |c: usize| -> Result<f64> {
                let v = rec.get(c).unwrap_or("");
                v.trim()
                    .parse::<f64>()
                    .map_err(|source| FitError::NotANumber {
                        path: path.clone(),
                        line: line + 2,
                        value: v.to_string(),
                        source,
                    })
            };
            let phase = rec.get(cp).unwrap_or("");
            let time = num(ct)?;
            if DISCHARGE_PHASES.contains(&phase) && time >= -1e-12 {
                t.push(time.max(0.0));
                mass.push(num(cm)?);
                pressure.push(num(cpr)?);
            }
        }
        Self::from_series(&name, meta, &scenario, rho_b, t, mass, pressure)
    }

    /// Indices of the samples compared: t >= 0.1 s and at least 20% of the mass left.
    pub fn compared(&self) -> Vec<usize> {
        let m0 = self.mass[0];
        let lag = flow_lag(&self.t);
        (lag..self.t.len())
            .filter(|&k| self.t[k] >= COMPARE_FROM - 1e-9 && self.mass[k] >= COMPARE_DOWN_TO * m0)
            .collect()
    }

    /// Mean of `q` over the compared samples \[kg/s\].
    pub fn mean_flow(&self, q: &[f64]) -> f64 {
        let idx = self.compared();
        idx.iter().map(|&k| q[k]).sum::<f64>() / idx.len().max(1) as f64
    }

    /// The model's relative error of Q(t) at each compared sample ([`Trace::compared`]):
    /// `(q_ode - q_dem) / <q_dem>`, over the run's mean DEM flow (a window in which a narrow
    /// orifice clogged for a moment does not divide by zero) \[-\].
    pub fn relative_errors(&self, q_dem: &[f64], q_ode: &[f64]) -> Vec<f64> {
        let scale = self.mean_flow(q_dem);
        self.compared()
            .iter()
            .map(|&k| (q_ode[k] - q_dem[k]) / scale)
            .collect()
    }

    /// The run's windowed flow rate at each sample (NaN before one window has passed) \[kg/s\].
    pub fn flow(&self) -> Vec<f64> {
        windowed_flow(&self.t, &self.mass)
    }

    /// The ODE's mass in the silo at this trace's sample times, for model parameters `model`
    /// (in its form: the inertial form starts from rest, as the DEM does, and filters a
    /// vibration faster than the column's response time) \[kg\].
    pub fn predict_mass(&self, model: &ModelParams) -> Result<Vec<f64>> {
        let mut s = self.scenario.clone();
        s.model = model.clone();
        let dt = self.t[1] - self.t[0];
        s.solver.output_interval = dt;
        s.solver.t_end = self.t[self.t.len() - 1] + dt;
        let sol = FlowModel::new(&s)
            .and_then(|m| m.solve(s.model.form, &s.solver))
            .map_err(|source| FitError::Predict {
                run: self.name.clone(),
                source,
            })?;
        let last = sol.samples.last().map_or(0.0, |x| x.mass);
        Ok(self
            .t
            .iter()
            .map(|&t| {
                let k = (t / dt).round() as usize;
                sol.samples.get(k).map_or(last, |x| x.mass)
            })
            .collect())
    }

    /// The ODE's windowed flow rate at the sample times \[kg/s\].
    pub fn predict_flow(&self, model: &ModelParams) -> Result<Vec<f64>> {
        Ok(windowed_flow(&self.t, &self.predict_mass(model)?))
    }

    /// Mean of `q` over the samples whose mass share lies in `window`.
    pub fn window_mean(&self, q: &[f64], window: (f64, f64)) -> f64 {
        let m0 = self.mass[0];
        let v: Vec<f64> = (0..self.t.len())
            .filter(|&k| {
                let share = self.mass[k] / m0;
                share >= window.0 && share <= window.1 && q[k].is_finite()
            })
            .map(|k| q[k])
            .collect();
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    }
}

/// The flow window in samples.
fn flow_lag(t: &[f64]) -> usize {
    if t.len() < 2 {
        return 1;
    }
    ((FLOW_WINDOW / (t[1] - t[0])).round() as usize).max(1)
}

/// `(M(t - w) - M(t)) / w` at each sample, NaN before a window has passed \[kg/s\].
pub fn windowed_flow(t: &[f64], mass: &[f64]) -> Vec<f64> {
    if t.len() < 2 {
        return vec![f64::NAN; t.len()];
    }
    let lag = flow_lag(t);
    (0..t.len())
        .map(|k| {
            if k < lag {
                f64::NAN
            } else {
                (mass[k - lag] - mass[k]) / (t[k] - t[k - lag])
            }
        })
        .collect()
}
