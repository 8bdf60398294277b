//! Calibration of the model's drive terms against DEM traces, and validation of the calibrated
//! model on runs it was not fitted to (`silo fit`, and the `drive_sweep` example).
//!
//! A [`Trace`] is one discharge as the calibration sees it; the type, its run folder and the
//! windowed flow rate it is compared by live in [`silo_model::fit::trace`] (re-exported here).
//! This module turns a DEM run's samples into one ([`trace_from_samples`], [`write_dem_run`]).
//!
//! A drive's **effect** is Q early or late over the undriven flow of the same start
//! ([`reference_flow`]): the mean of its reference run and of the other undriven runs from that
//! packing that rested as long before the opening. One undriven run is one sample of the DEM's
//! flow: two from the same packing differ by 2.8-3.5% RMS early and late (drive_sweep's null
//! runs, on five packings), as much as a weak drive's effect, and every drive of a start shares
//! its reference's error. So a weak effect is calibrated and judged on several packings' runs
//! (drive_sweep `--seeds 2 --effects`). A rest is compared with a rest: a piston run, which
//! rests under its load before the opening, is measured and calibrated against a null run that
//! rested as long without it. (A packing that rests 50 ms longer with the shutter shut flowed
//! 2.1 +- 0.6% faster early through 15 mm and 3.8 +- 0.9% slower late through 12 mm on five
//! packings; on ten, +1.2 +- 1.0% and -1.6 +- 0.9%, within twice the error.)
//!
//! Calibration fits, in order, each on the calibration runs that carry the term, by
//! Levenberg-Marquardt on the relative errors of Q(t) (standard errors from the Jacobian). A
//! drive step (3-5) fits each driven run's error less the undriven model's error on that run's
//! own reference (`reference_offsets`): the drive's effect on its packing, not the packing's
//! own departure from the undriven fit (1-2% between drive_sweep's packings, as large as a
//! weak drive's effect).
//! 1. alpha, to the DEM's column pressure of the undriven runs (the paper's procedure: with the
//!    paper's pressure law alpha cancels from Q, so only P can fix it);
//! 2. rho_o / rho_b, to the undriven runs' Q(t), and Beverloo's k with it when the undriven
//!    runs span two or more orifices;
//! 3. kappa_s, the screening length lambda_s / D_s, the start-up share epsilon_s and its
//!    duration t_s, to the surcharged runs (the last three only with runs at two or more
//!    pressures, else they stay as the start has them). Against each loaded run's reference
//!    point by point in time (`Offsets::Points`): the start-up is a feature of the first
//!    0.1-0.2 s, where the quasi-static model runs 10-30% above every DEM run, loaded or not;
//!    against a straight line through the reference's error (as fitted before commit 67b58c9) that deficit
//!    stays in the loaded runs' residuals and the fit drives epsilon_s or t_s to 0. The DEM's
//!    top load reaches the orifice over a depth of the order of Janssen's wall-friction length
//!    or shorter (drive_sweep on ten packings: 0.34 +- 0.05 silo diameters with the start-up
//!    share, 2.6 +- 0.8 against the line without it; Janssen's is 0.91), so it is felt late
//!    and not early, except in the start-up. kappa_s and lambda_s trade off (a strong
//!    transmission over a short depth gives about the late effect of a weak one over a longer
//!    depth), so the search also starts from two such pairs and keeps the best fit;
//! 4. c_v and tau_v, to the vertically vibrated runs (tau_v only with two or more of them);
//! 5. the horizontal vibration's fluidised friction c_mu, to the horizontally vibrated runs, the
//!    orifice's sweep c_A with it when there are two or more (else c_A stays geometric, 4 / pi),
//!    and the injected energy c_h with three or more (else it stays as the scenario has it):
//!    with the sweep narrowing the orifice, c_mu lowering the friction and c_h feeding the
//!    flow, weak shaking slows the flow and strong shaking speeds it, and more while the
//!    column is tall, as the DEM shows. Two terms alone, fitted at Gamma 2 and 4, gave a third
//!    of the DEM's early slowing at Gamma 1.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use silo_dem::DemSample;
use silo_model::fit::FitError;
use silo_model::fit::{fit_paper_alpha, levenberg_marquardt_with_step};
use silo_model::{Direction, FlowModel, ModelParams, Piston, PressureLaw, Scenario};

pub use silo_model::fit::trace::{
    COMPARE_DOWN_TO, COMPARE_FROM, EARLY, FLOW_WINDOW, LATE, Role, RunMeta, Table, Trace,
    fill_from_dem, windowed_flow,
};

/// A DEM run's samples as its `trace.csv` holds them: the columns of [`DemSample::CSV_HEADER`],
/// one record per sample.
pub fn dem_table(samples: &[DemSample]) -> Table {
    Table {
        header: DemSample::CSV_HEADER
            .iter()
            .map(|h| h.to_string())
            .collect(),
        records: samples.iter().map(DemSample::csv_record).collect(),
    }
}

/// A trace from the samples of a DEM run (the discharge's only: the samples after the shutter
/// opened, from t = 0), with the packing's bulk density `rho_b` \[kg/m^3\].
pub fn trace_from_samples(
    name: &str,
    meta: RunMeta,
    scenario: &Scenario,
    rho_b: f64,
    samples: &[DemSample],
) -> Result<Trace, FitError> {
    let dis: Vec<&DemSample> = samples
        .iter()
        .filter(|s| !s.phase.before_discharge() && s.t >= -1e-12)
        .collect();
    let (t, mass, pressure) = (
        dis.iter().map(|s| s.t.max(0.0)).collect(),
        dis.iter().map(|s| s.mass_silo).collect(),
        dis.iter().map(|s| s.pressure).collect(),
    );
    Trace::from_series(name, meta, scenario, rho_b, t, mass, pressure)
}

/// Writes a DEM run's folder: its samples as `trace.csv` ([`dem_table`]), and the trace's
/// `scenario.toml` and `run.toml` ([`Trace::write`]).
pub fn write_dem_run(trace: &Trace, dir: &Path, samples: &[DemSample]) -> Result<(), FitError> {
    trace.write(dir, &dem_table(samples))
}

/// How many different values `values` holds.
fn distinct(values: impl Iterator<Item = f64>) -> usize {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v.len()
}

/// The largest surcharge a run's force-controlled piston exerts \[Pa\] (0 without one).
fn surcharge_of(s: &Scenario) -> f64 {
    match &s.drive.piston {
        Some(Piston::Force { pressure, .. }) => pressure.range().1,
        _ => 0.0,
    }
}

/// What kind of drive a run carries (for the calibration step that uses it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveKind {
    /// no drive
    Free,
    /// force-controlled piston
    Surcharge,
    /// vertical vibration
    Vertical,
    /// horizontal vibration
    Horizontal,
    /// a gate or anything else (not fitted to)
    Other,
}

/// The single drive a run carries.
pub fn drive_kind(s: &Scenario) -> DriveKind {
    let d = &s.drive;
    match (&d.piston, &d.vibration, &d.gate) {
        (None, None, None) => DriveKind::Free,
        (Some(Piston::Force { .. }), None, None) => DriveKind::Surcharge,
        (None, Some(v), None) => match v.direction {
            Direction::Vertical => DriveKind::Vertical,
            Direction::Horizontal => DriveKind::Horizontal,
        },
        _ => DriveKind::Other,
    }
}

/// One fitted parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Fitted {
    /// dotted scenario name of the parameter
    pub name: &'static str,
    /// best fit
    pub value: f64,
    /// standard error
    pub stderr: f64,
    /// runs it was fitted to
    pub runs: usize,
    /// RMS residual of that fit (relative error of Q; Pa for alpha)
    pub rms: f64,
}

/// The calibrated parameters and how each was fitted.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// the model parameters with the fitted values in place
    pub model: ModelParams,
    /// one entry per fitted parameter
    pub fitted: Vec<Fitted>,
}

/// Relative errors of Q(t) over the compared samples of `runs`, under `model`
/// ([`Trace::relative_errors`]), less `offsets` (one per compared sample, or none).
fn residuals(runs: &[&Trace], offsets: &[f64], model: &ModelParams, out: &mut [f64]) {
    let mut k = 0;
    for tr in runs {
        let errors = match tr.predict_flow(model) {
            Ok(q_ode) => tr.relative_errors(&tr.flow(), &q_ode),
            Err(_) => vec![1e3; tr.compared().len()],
        };
        for e in errors {
            out[k] = e - offsets.get(k).copied().unwrap_or(0.0);
            k += 1;
        }
    }
}

/// How a drive step reads the undriven model's error on a run's reference ([`reference_offsets`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Offsets {
    /// as a straight line in the mass share left (a fit, so that the reference's own
    /// window-to-window noise stays out): for the steady terms of the vibrations
    Line,
    /// point by point, interpolated at the run's time since the opening: for the surcharge,
    /// whose start-up is a feature of the first 0.2 s that a line through the whole discharge
    /// cannot follow (and a feature in time: read at the mass share, the loaded run's faster
    /// start would meet its reference's at a later, smaller deficit). A loaded run's
    /// reference starts from the same packing, so the two runs' noise is partly shared and
    /// subtracting it point by point costs little.
    Points,
}

/// The undriven model's relative error on one reference run, as [`Offsets`] reads it.
enum ReferenceError {
    /// slope and intercept in the mass share left
    Line(f64, f64),
    /// (time since the opening \[s\], error), ascending in time
    Points(Vec<(f64, f64)>),
}

impl ReferenceError {
    /// The error at mass share `share` and time `t` \[s\] (beyond the reference's samples, the
    /// nearest end's).
    fn at(&self, share: f64, t: f64) -> f64 {
        match self {
            ReferenceError::Line(slope, intercept) => intercept + slope * share,
            ReferenceError::Points(p) => {
                let k = p.partition_point(|&(x, _)| x < t);
                if k == 0 || k == p.len() {
                    return p[k.min(p.len() - 1)].1;
                }
                let ((xa, ya), (xb, yb)) = (p[k - 1], p[k]);
                ya + (t - xa) / (xb - xa) * (yb - ya)
            }
        }
    }
}

/// The undriven model's error on each driven run's own packing, at each compared sample of
/// `runs`: the relative error of Q(t) on its reference run (`RunMeta::reference`, found in
/// `traces`), read at the run's mass share as `how` says. Subtracted from a drive step's
/// residuals, it leaves the drive's effect to be fitted: a packing that flows 2% above the
/// undriven model would otherwise be read as a drive that speeds the flow by 2%, and the
/// start-up the quasi-static model lacks (the flow of the first 0.1-0.2 s is 10-30% below it,
/// in the driven runs and their references alike) as a drive that slows it. Zero for a run
/// without an undriven reference among `traces`.
fn reference_offsets(
    runs: &[&Trace],
    traces: &[Trace],
    model: &ModelParams,
    how: Offsets,
) -> Vec<f64> {
    // each reference's error once (most of a step's runs share one reference per packing)
    let mut known: Vec<(&str, Option<ReferenceError>)> = Vec::new();
    let mut out = Vec::new();
    for tr in runs {
        let idx = tr.compared();
        let reference = tr.meta.reference.as_deref().filter(|r| *r != tr.name);
        let error = reference.and_then(|r| {
            let k = match known.iter().position(|(n, _)| *n == r) {
                Some(k) => k,
                None => {
                    known.push((r, reference_error(r, traces, model, how)));
                    known.len() - 1
                }
            };
            known[k].1.as_ref()
        });
        out.extend(
            idx.iter()
                .map(|&k| error.map_or(0.0, |e| e.at(tr.mass[k] / tr.mass[0], tr.t[k]))),
        );
    }
    out
}

/// The undriven model's relative error of Q(t) on the undriven run `reference` of `traces`, as
/// `how` reads it; `None` without such a run.
fn reference_error(
    reference: &str,
    traces: &[Trace],
    model: &ModelParams,
    how: Offsets,
) -> Option<ReferenceError> {
    let r = traces
        .iter()
        .find(|t| t.name == reference)
        .filter(|r| drive_kind(&r.scenario) == DriveKind::Free)?;
    let q_ode = r.predict_flow(model).ok()?;
    let errors = r.relative_errors(&r.flow(), &q_ode);
    let points = r
        .compared()
        .into_iter()
        .zip(errors)
        .filter(|(_, e)| e.is_finite());
    match how {
        Offsets::Points => {
            let p: Vec<(f64, f64)> = points.map(|(k, e)| (r.t[k], e)).collect();
            (!p.is_empty()).then_some(ReferenceError::Points(p))
        }
        Offsets::Line => {
            let (xs, ys): (Vec<f64>, Vec<f64>) =
                points.map(|(k, e)| (r.mass[k] / r.mass[0], e)).unzip();
            silo_model::fit::linear_regression(&xs, &ys)
                .map(|(slope, intercept)| ReferenceError::Line(slope, intercept))
        }
    }
}

/// Fits the parameters `set` writes (from `p0`) to the relative errors of Q(t) of `runs`,
/// less `offsets`.
fn fit_params(
    runs: &[&Trace],
    offsets: &[f64],
    model: &ModelParams,
    p0: &[f64],
    set: &dyn Fn(&mut ModelParams, &[f64]),
) -> Result<silo_model::fit::LeastSquares> {
    let n: usize = runs.iter().map(|t| t.compared().len()).sum();
    levenberg_marquardt_with_step(n, p0, 1e-3, 1.0, |p, r| {
        let mut m = model.clone();
        set(&mut m, p);
        residuals(runs, offsets, &m, r);
    })
    .map_err(Into::into)
}

/// How a parameter of a calibration step is searched.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scale {
    /// as it is
    Linear,
    /// as its logarithm (a parameter that must stay positive)
    Log,
    /// as the logit ln(x / (1 - x)) (a share, between 0 and 1)
    Share,
}

impl Scale {
    /// The value at searched coordinate `p`.
    fn value(self, p: f64) -> f64 {
        match self {
            Scale::Linear => p,
            Scale::Log => p.exp(),
            Scale::Share => 1.0 / (1.0 + (-p).exp()),
        }
    }
    /// The searched coordinate of value `x`.
    fn searched(self, x: f64) -> f64 {
        match self {
            Scale::Linear => x,
            Scale::Log => x.ln(),
            Scale::Share => (x / (1.0 - x)).ln(),
        }
    }
    /// dx/dp at value `x` (a searched coordinate's error times it is the value's, to first
    /// order).
    fn slope(self, x: f64) -> f64 {
        match self {
            Scale::Linear => 1.0,
            Scale::Log => x,
            Scale::Share => x * (1.0 - x),
        }
    }
}

/// One parameter of a calibration step: its name, its starting value, and how it is searched.
struct Param {
    name: &'static str,
    start: f64,
    scale: Scale,
}

impl Param {
    fn linear(name: &'static str, start: f64) -> Self {
        Self::on(Scale::Linear, name, start)
    }
    fn log(name: &'static str, start: f64) -> Self {
        Self::on(Scale::Log, name, start)
    }
    fn share(name: &'static str, start: f64) -> Self {
        Self::on(Scale::Share, name, start)
    }
    fn on(scale: Scale, name: &'static str, start: f64) -> Self {
        Self { name, start, scale }
    }
}

/// One calibration step: fits `params` to the Q(t) of `runs` (`set` writes their values into
/// a model), puts the best values into `model` and records each with its standard error.
/// The search starts from the parameters' `start` values and then from each row of `also`
/// (values for every parameter); the fit with the smallest RMS residual is kept (the first
/// among equals), so that a step whose parameters trade off against each other does not stop
/// in the valley it happened to start in.
fn fit_step(
    runs: &[&Trace],
    offsets: &[f64],
    model: &mut ModelParams,
    params: &[Param],
    also: &[&[f64]],
    set: &dyn Fn(&mut ModelParams, &[f64]),
    fitted: &mut Vec<Fitted>,
) -> Result<()> {
    // the searched coordinates (a log-parameter's logarithm, a share's logit) from the values,
    // and back
    let through = |v: &[f64], f: fn(Scale, f64) -> f64| -> Vec<f64> {
        params.iter().zip(v).map(|(q, &x)| f(q.scale, x)).collect()
    };
    let values = |p: &[f64]| through(p, Scale::value);
    let searched = |v: &[f64]| through(v, Scale::searched);
    let first: Vec<f64> = params.iter().map(|q| q.start).collect();
    let mut best: Option<silo_model::fit::LeastSquares> = None;
    for start in std::iter::once(&first[..]).chain(also.iter().map(|a| &a[..params.len()])) {
        let lsq = fit_params(runs, offsets, model, &searched(start), &|m, p| {
            set(m, &values(p))
        })?;
        if best
            .as_ref()
            .is_none_or(|b| lsq.rms_residual < b.rms_residual)
        {
            best = Some(lsq);
        }
    }
    let lsq = best.expect("at least the first start");
    let best = values(&lsq.params);
    set(model, &best);
    for (k, q) in params.iter().enumerate() {
        fitted.push(Fitted {
            name: q.name,
            value: best[k],
            stderr: q.scale.slope(best[k]) * lsq.stderr[k],
            runs: runs.len(),
            rms: lsq.rms_residual,
        });
    }
    Ok(())
}

/// Calibrates `start` on the traces whose role is [`Role::Calibrate`].
pub fn calibrate(traces: &[Trace], start: &ModelParams) -> Result<Calibration> {
    let cal: Vec<&Trace> = traces
        .iter()
        .filter(|t| t.meta.role == Role::Calibrate)
        .collect();
    let of = |k: DriveKind| -> Vec<&Trace> {
        cal.iter()
            .copied()
            .filter(|t| drive_kind(&t.scenario) == k)
            .collect()
    };
    let mut model = start.clone();
    let mut fitted = Vec::new();
    let free = of(DriveKind::Free);
    if free.is_empty() {
        bail!("calibration needs at least one undriven calibration run");
    }
    // 1. alpha from the column pressure (paper's law)
    if let PressureLaw::Paper { mu } = model.pressure {
        let mut alphas = Vec::new();
        for tr in &free {
            let fm = FlowModel::new(&tr.scenario)?;
            let pts: Vec<(f64, f64)> = tr
                .compared()
                .iter()
                .map(|&k| (tr.mass[k], tr.pressure[k]))
                .collect();
            let f = fit_paper_alpha(&pts, fm.pressure_context(), mu, model.alpha)?;
            alphas.push(f);
        }
        let n = alphas.len() as f64;
        let value = alphas.iter().map(|f| f.value).sum::<f64>() / n;
        let stderr = (alphas.iter().map(|f| f.stderr.powi(2)).sum::<f64>()).sqrt() / n;
        model.alpha = value;
        fitted.push(Fitted {
            name: "model.alpha",
            value,
            stderr,
            runs: free.len(),
            rms: alphas.iter().map(|f| f.rms_residual).sum::<f64>() / n,
        });
    }
    // 2. rho_o / rho_b from the undriven flow, and k when two orifices can separate them
    let orifices = distinct(free.iter().map(|t| t.scenario.silo.orifice_diameter));
    // the ratio is fitted on the free runs' packing, then held as the flow's own density
    model.orifice_density = None;
    let params = [
        Param::linear("model.orifice_density_ratio", model.orifice_density_ratio),
        Param::linear("model.beverloo_k", model.beverloo_k),
    ];
    fit_step(
        &free,
        &[],
        &mut model,
        &params[..if orifices >= 2 { 2 } else { 1 }],
        &[],
        &|m, v| {
            m.orifice_density_ratio = v[0];
            if let Some(&k) = v.get(1) {
                m.beverloo_k = k;
            }
        },
        &mut fitted,
    )?;
    // the density at the orifice is the flow's, not the packing's: a packing settled denser
    // discharges at the same Q in the DEM (drive_sweep's realisations)
    let rho_b = free
        .iter()
        .map(|t| t.scenario.fill.bulk_density)
        .sum::<f64>()
        / free.len() as f64;
    if let Some(r) = fitted
        .iter()
        .find(|f| f.name == "model.orifice_density_ratio")
        .cloned()
    {
        model.orifice_density = Some(model.orifice_density_ratio * rho_b);
        fitted.push(Fitted {
            name: "model.orifice_density",
            value: model.orifice_density_ratio * rho_b,
            stderr: r.stderr * rho_b,
            ..r
        });
    }
    // 3. the surcharge's transmission kappa_s and its screening length lambda_s, when runs at
    //    two or more pressures can separate them (else lambda_s stays Janssen's); both
    //    log-parameters (> 0)
    let sur = of(DriveKind::Surcharge);
    let pressures = distinct(sur.iter().map(|t| surcharge_of(&t.scenario)));
    if !sur.is_empty() {
        let params = [
            Param::log(
                "model.drive.surcharge_efficiency",
                model.drive.surcharge_efficiency.max(1e-3),
            ),
            Param::log(
                "model.drive.screening_length",
                model.drive.screening_length.max(0.05),
            ),
            Param::share(
                "model.drive.surcharge_startup",
                if model.drive.surcharge_startup > 0.0 && model.drive.surcharge_startup < 1.0 {
                    model.drive.surcharge_startup
                } else {
                    0.3
                },
            ),
            Param::log(
                "model.drive.surcharge_startup_time",
                model.drive.surcharge_startup_time,
            ),
        ];
        let fitting = if pressures >= 2 { 4 } else { 1 };
        fit_step(
            &sur,
            &reference_offsets(&sur, traces, &model, Offsets::Points),
            &mut model,
            &params[..fitting],
            // the late effect the two give together is what the data fix: a strong
            // transmission screened over a short depth and a weak one over a long depth give
            // about the same, and from Janssen's depth the search can stall where the
            // transmission saturates (eta = 1)
            &[&[0.2, 0.25, 0.3, 0.16], &[0.05, 0.5, 0.3, 0.16]],
            &|m, v| {
                m.drive.surcharge_efficiency = v[0];
                if let Some(&lambda) = v.get(1) {
                    m.drive.screening_length = lambda;
                }
                if let Some(&eps) = v.get(2) {
                    m.drive.surcharge_startup = eps;
                }
                if let Some(&t_s) = v.get(3) {
                    m.drive.surcharge_startup_time = t_s;
                }
            },
            &mut fitted,
        )?;
    }
    // 4. vibration: vertical (c_v, and tau_v when two or more runs can separate them)
    let vert = of(DriveKind::Vertical);
    if !vert.is_empty() {
        let params = [
            Param::linear("model.drive.vertical_vibration", 0.0),
            Param::log(
                "model.drive.vibration_response_time",
                model.drive.vibration_response_time.max(0.02),
            ),
        ];
        fit_step(
            &vert,
            &reference_offsets(&vert, traces, &model, Offsets::Line),
            &mut model,
            &params[..vert.len().min(2)],
            &[],
            &|m, v| {
                m.drive.vertical_vibration = v[0];
                if let Some(&tau) = v.get(1) {
                    m.drive.vibration_response_time = tau;
                }
            },
            &mut fitted,
        )?;
    }
    // 5. horizontal vibration: the fluidised friction c_mu; the orifice's sweep c_A with it
    //    when two or more runs can separate them (else c_A stays geometric, 4 / pi); and the
    //    injected energy c_h with three or more (else it stays as the scenario has it)
    let horiz = of(DriveKind::Horizontal);
    if !horiz.is_empty() {
        let params = [
            Param::log(
                "model.drive.horizontal_friction",
                model.drive.horizontal_friction.max(0.05),
            ),
            Param::linear(
                "model.drive.horizontal_orifice_sweep",
                model.drive.horizontal_orifice_sweep,
            ),
            Param::linear(
                "model.drive.horizontal_vibration",
                model.drive.horizontal_vibration,
            ),
        ];
        fit_step(
            &horiz,
            &reference_offsets(&horiz, traces, &model, Offsets::Line),
            &mut model,
            &params[..horiz.len().min(3)],
            &[],
            &|m, v| {
                m.drive.horizontal_friction = v[0];
                if let Some(&c_a) = v.get(1) {
                    m.drive.horizontal_orifice_sweep = c_a.max(0.0);
                }
                if let Some(&c_h) = v.get(2) {
                    m.drive.horizontal_vibration = c_h;
                }
            },
            &mut fitted,
        )?;
    }
    Ok(Calibration { model, fitted })
}

/// How well the model predicts one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Validation {
    /// the run
    pub name: String,
    /// its role
    pub role: Role,
    /// a short description of its drive
    pub drive: String,
    /// mean Q over the compared samples, DEM and ODE [kg/s]
    pub q_dem: f64,
    /// see `q_dem`
    pub q_ode: f64,
    /// RMS error of Q(t) over the compared samples, relative to the run's mean DEM flow [-]
    pub rms_error: f64,
    /// mean Q early and late, DEM and ODE [kg/s]
    pub early_dem: f64,
    /// see `early_dem`
    pub early_ode: f64,
    /// see `early_dem`
    pub late_dem: f64,
    /// see `early_dem`
    pub late_ode: f64,
}

/// A short description of a scenario's drives.
pub fn describe(s: &Scenario) -> String {
    let d = &s.drive;
    let mut parts = Vec::new();
    match &d.piston {
        Some(Piston::Force { pressure, .. }) => {
            parts.push(format!("surcharge {:.0} Pa", pressure.range().1))
        }
        Some(Piston::Velocity { speed, .. }) => {
            parts.push(format!("piston {:.3} m/s", speed.range().1))
        }
        None => {}
    }
    if let Some(v) = &d.vibration {
        let g = v.amplitude.range().1 * v.omega().powi(2) / s.gravity;
        parts.push(format!(
            "{} {} Hz Gamma {:.2}",
            match v.direction {
                Direction::Vertical => "vert",
                Direction::Horizontal => "horiz",
            },
            v.frequency,
            g
        ));
    }
    if let Some(g) = &d.gate {
        let (lo, hi) = g.diameter.range();
        parts.push(format!("gate {:.0}-{:.0} mm", lo * 1e3, hi * 1e3));
    }
    if parts.is_empty() {
        format!("none, D_o {:.0} mm", s.silo.orifice_diameter * 1e3)
    } else {
        if d.gate.is_none() && s.silo.orifice_diameter != 0.015 {
            parts.push(format!("D_o {:.0} mm", s.silo.orifice_diameter * 1e3));
        }
        parts.join(", ")
    }
}

/// Compares the model `model` with every trace.
pub fn validate(traces: &[Trace], model: &ModelParams) -> Result<Vec<Validation>> {
    traces
        .iter()
        .map(|tr| {
            let q_dem = tr.flow();
            let q_ode = tr.predict_flow(model)?;
            let idx = tr.compared();
            let n = idx.len().max(1) as f64;
            let mean = |q: &[f64]| idx.iter().map(|&k| q[k]).sum::<f64>() / n;
            let rms = (tr
                .relative_errors(&q_dem, &q_ode)
                .iter()
                .map(|e| e.powi(2))
                .sum::<f64>()
                / n)
                .sqrt();
            Ok(Validation {
                name: tr.name.clone(),
                role: tr.meta.role,
                drive: describe(&tr.scenario),
                q_dem: mean(&q_dem),
                q_ode: mean(&q_ode),
                rms_error: rms,
                early_dem: tr.window_mean(&q_dem, EARLY),
                early_ode: tr.window_mean(&q_ode, EARLY),
                late_dem: tr.window_mean(&q_dem, LATE),
                late_ode: tr.window_mean(&q_ode, LATE),
            })
        })
        .collect()
}

/// The DEM run folders under `dir` (each holding a DEM `trace.csv`), sorted by name; an error
/// if there is none. The other folders ([`scan_runs`]'s `skipped`) are left out.
pub fn run_dirs(dir: &Path) -> Result<Vec<PathBuf>> {
    let scan = scan_runs(dir)?;
    if scan.runs.is_empty() {
        bail!("no run folder with a DEM trace.csv under {}", dir.display());
    }
    Ok(scan.runs)
}

/// The folders under a folder of runs, sorted by name: the DEM runs, and the others with why
/// each is not one.
#[derive(Debug, Clone, Default)]
pub struct RunScan {
    /// the DEM run folders
    pub runs: Vec<PathBuf>,
    /// the folders that are not DEM runs, each with the reason
    pub skipped: Vec<(PathBuf, String)>,
}

/// Sorts the folders under `dir` into DEM runs and others (an error only if `dir` cannot be
/// read).
///
/// A folder is a DEM run when it holds a `trace.csv` and no `control.toml`, and its trace begins
/// with a DEM trace's columns (`t \[s\]`, `phase`, as `silo dem` and the drive_sweep example write
/// it) or a `scenario.toml` is beside it (a damaged DEM run: reading it is then an error, not a
/// skip). The others are skipped: a control run (`silo control`: `control.toml` and the closed
/// loop's trace), a model run (`silo run`, `silo model`: `trace_<form>.csv`), a fit's output,
/// any folder without a DEM trace.
pub fn scan_runs(dir: &Path) -> Result<RunScan> {
    let mut folders: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    folders.sort();
    let mut scan = RunScan::default();
    for folder in folders {
        match not_a_dem_run(&folder) {
            None => scan.runs.push(folder),
            Some(why) => scan.skipped.push((folder, why)),
        }
    }
    Ok(scan)
}

/// Why `folder` is not a DEM run, or None if it is one (see [`scan_runs`]).
fn not_a_dem_run(folder: &Path) -> Option<String> {
    let trace = folder.join("trace.csv");
    let control = folder.join("control.toml").is_file();
    if !trace.is_file() {
        return Some(if control {
            "a control run (control.toml), not a DEM discharge".into()
        } else if folder.join("trace_quasi_static.csv").is_file()
            || folder.join("trace_inertial.csv").is_file()
        {
            "a model run (trace_<form>.csv), not a DEM discharge".into()
        } else if folder.join("calibrated_model.toml").is_file() {
            "a fit's output (calibrated_model.toml), not a DEM discharge".into()
        } else {
            "no trace.csv".into()
        });
    }
    let first = csv::Reader::from_path(&trace)
        .ok()
        .and_then(|mut r| r.headers().ok().cloned())
        .filter(|h| !h.iter().all(str::is_empty))
        .map(|h| h.iter().take(2).collect::<Vec<_>>().join(", "));
    let begins = |first: &Option<String>| match first {
        Some(f) => format!("its trace.csv begins `{f}`"),
        None => "its trace.csv has no header line".into(),
    };
    if control {
        return Some(format!(
            "a control run (control.toml; {}), not a DEM discharge",
            begins(&first)
        ));
    }
    let dem = DemSample::CSV_HEADER;
    if first.as_deref() == Some(&format!("{}, {}", dem[0], dem[1])) {
        return None;
    }
    // a trace that does not begin as a DEM trace's next to its scenario: a damaged DEM run,
    // whose reading says what is wrong
    if folder.join("scenario.toml").is_file() {
        return None;
    }
    Some(format!(
        "{} and no scenario.toml is there, not a DEM trace (`{}, {}`, ...)",
        begins(&first),
        dem[0],
        dem[1]
    ))
}

/// The undriven flow a run's drive is measured against: early and late, DEM and ODE [kg/s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceFlow {
    /// mean Q early, DEM and ODE [kg/s]
    pub early: (f64, f64),
    /// mean Q late, DEM and ODE [kg/s]
    pub late: (f64, f64),
    /// the undriven runs averaged
    pub runs: usize,
}

/// The undriven flow the drive of run `name` is measured against: the mean over its reference
/// run and every other undriven run from the same start that rested as long as the reference
/// (whose reference is the same run), the run itself left out. Each undriven run is one sample
/// of the DEM's undriven flow, whose run-to-run spread (2.0% early and 2.5% late, from
/// drive_sweep's null runs on five packings) is as large as a weak drive's effect, and every
/// drive of a start shares its reference's: averaging the undriven runs lowers that shared
/// error. A rest is not pooled with no rest: a piston run is measured against a null run that
/// rested as long (drive_sweep's null runs rest 50 ms with the shutter shut, as long as a
/// piston's preload), and the other drives against the runs that did not rest, so that
/// whatever the rest does stays out of a drive's effect (on ten packings it is within twice its
/// error: +1.2 +- 1.0% early through 15 mm, -1.6 +- 0.9% late through 12 mm). None for a
/// reference run itself, or when no undriven run is there.
pub fn reference_flow(rows: &[Validation], traces: &[Trace], name: &str) -> Option<ReferenceFlow> {
    let reference = traces
        .iter()
        .find(|t| t.name == name)?
        .meta
        .reference
        .as_deref()?;
    if reference == name {
        return None;
    }
    let rest = traces
        .iter()
        .find(|t| t.name == reference)
        .map_or(0.0, |t| t.meta.rest);
    let pool: Vec<&Validation> = traces
        .iter()
        .filter(|t| {
            t.name != name
                && drive_kind(&t.scenario) == DriveKind::Free
                && (t.name == reference
                    || (t.meta.reference.as_deref() == Some(reference) && t.meta.rest == rest))
        })
        .filter_map(|t| rows.iter().find(|r| r.name == t.name))
        .collect();
    if pool.is_empty() {
        return None;
    }
    let n = pool.len() as f64;
    let mean = |f: fn(&Validation) -> f64| pool.iter().map(|r| f(r)).sum::<f64>() / n;
    Some(ReferenceFlow {
        early: (mean(|r| r.early_dem), mean(|r| r.early_ode)),
        late: (mean(|r| r.late_dem), mean(|r| r.late_ode)),
        runs: pool.len(),
    })
}

/// The table of [`validate`]'s results, with each drive's effect against its reference flow
/// ([`reference_flow`]).
pub fn table(rows: &[Validation], traces: &[Trace]) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<22} {:<9} {:<34} {:>9} {:>9} {:>7} {:>15} {:>15}",
        "run", "role", "drive", "Q_dem", "Q_ode", "rms", "early dem/ode", "late dem/ode"
    );
    for r in rows {
        let base = reference_flow(rows, traces, &r.name);
        let effect = |dem: f64, ode: f64, pick: fn(&ReferenceFlow) -> (f64, f64)| match &base {
            Some(b) => {
                let (bd, bo) = pick(b);
                format!(
                    "{:+.1}%/{:+.1}%",
                    100.0 * (dem / bd - 1.0),
                    100.0 * (ode / bo - 1.0)
                )
            }
            None => "ref".to_string(),
        };
        let _ = writeln!(
            s,
            "{:<22} {:<9} {:<34} {:>9.5} {:>9.5} {:>6.1}% {:>15} {:>15}",
            r.name,
            match r.role {
                Role::Calibrate => "calibr.",
                Role::Validate => "valid.",
            },
            r.drive,
            r.q_dem,
            r.q_ode,
            100.0 * r.rms_error,
            effect(r.early_dem, r.early_ode, |b| b.early),
            effect(r.late_dem, r.late_ode, |b| b.late),
        );
    }
    s
}

/// The run a trace is a realisation of: its name without a leading `s<N>-` (the realisation's
/// tag in drive_sweep's names), or the whole name.
pub fn ensemble_name(name: &str) -> &str {
    match name.split_once('-') {
        Some((tag, rest))
            if tag.len() > 1
                && tag.starts_with('s')
                && tag[1..].bytes().all(|b| b.is_ascii_digit()) =>
        {
            rest
        }
        _ => name,
    }
}

/// An ensemble: the realisations of one run (other packings, the same drive), compared as
/// means, which is what the model predicts.
#[derive(Debug, Clone, PartialEq)]
pub struct Ensemble {
    /// the run, without its realisation tag
    pub name: String,
    /// its role (the first realisation's)
    pub role: Role,
    /// the realisations' names
    pub members: Vec<String>,
    /// RMS over the samples compared in every realisation of the ensemble-mean ODE flow's
    /// error against the ensemble-mean DEM flow, relative to the latter's mean [-]
    pub rms_error: f64,
    /// mean over the realisations of the drive's effect, Q over the reference flow of the same
    /// realisation ([`reference_flow`]), early and late, DEM and ODE [-] (NaN for a reference
    /// run)
    pub early_effect: (f64, f64),
    /// see `early_effect`
    pub late_effect: (f64, f64),
    /// standard error of the mean DEM effect over the realisations, early and late [-] (NaN
    /// for a reference run): the DEM's own uncertainty on the effect the model is judged by
    pub effect_stderr: (f64, f64),
}

/// The validation runs' RMS errors, an ensemble counted once by its ensemble-mean error and a
/// single run by its own: (run, error) in the order of `rows`. An ensemble whose first
/// realisation calibrates is no validation run (its other realisations validate only the
/// reference runs).
pub fn validation_errors(rows: &[Validation], ensembles: &[Ensemble]) -> Vec<(String, f64)> {
    let mut val: Vec<(String, f64)> = Vec::new();
    for r in rows.iter().filter(|r| r.role == Role::Validate) {
        let name = ensemble_name(&r.name);
        if val.iter().any(|(n, _)| n == name) {
            continue;
        }
        let e = ensembles.iter().find(|e| e.name == name);
        if e.is_some_and(|e| e.role == Role::Calibrate) {
            continue;
        }
        val.push((name.to_string(), e.map_or(r.rms_error, |e| e.rms_error)));
    }
    val
}

/// The ensembles as a table: run, role, realisations, the ensemble-mean RMS error, and each
/// drive's mean effect early and late, DEM (with its standard error over the realisations)
/// against the ODE.
pub fn ensemble_table(ensembles: &[Ensemble]) -> String {
    use std::fmt::Write;
    let mut t = String::new();
    if ensembles.is_empty() {
        return t;
    }
    let _ = writeln!(
        t,
        "ensembles (realisations on other packings, compared as means; DEM effect +- its standard error):"
    );
    let _ = writeln!(
        t,
        "{:<22} {:<9} {:>3} {:>7} {:>24} {:>24}",
        "run", "role", "n", "rms", "early dem/ode", "late dem/ode"
    );
    let pct = |e: (f64, f64), se: f64| {
        if e.0.is_nan() {
            "ref".to_string()
        } else {
            format!(
                "{:+.1}+-{:.1}%/{:+.1}%",
                100.0 * e.0,
                100.0 * se,
                100.0 * e.1
            )
        }
    };
    for e in ensembles {
        let _ = writeln!(
            t,
            "{:<22} {:<9} {:>3} {:>6.1}% {:>24} {:>24}",
            e.name,
            match e.role {
                Role::Calibrate => "calibr.",
                Role::Validate => "valid.",
            },
            e.members.len(),
            100.0 * e.rms_error,
            pct(e.early_effect, e.effect_stderr.0),
            pct(e.late_effect, e.effect_stderr.1)
        );
    }
    t
}

/// The DEM's run-to-run scatter of an effect, from its null runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NullScatter {
    /// null runs [-]
    pub runs: usize,
    /// RMS over the null runs of their "effect" early and late [-]: each is the difference of
    /// two undriven runs, so this is the scatter of one realisation's effect (an effect is a
    /// run against one undriven run), and sqrt 2 times one run's own scatter. Whatever the rest
    /// itself does is in it too, so it overstates the scatter a little.
    pub early: f64,
    /// see `early`
    pub late: f64,
}

/// The scatter of one realisation's effect from the null runs among `traces`: the undriven
/// runs whose reference is another run (drive_sweep's runs that only rest before the opening,
/// against the undriven run of their packing that did not). None without null runs.
pub fn null_scatter(rows: &[Validation], traces: &[Trace]) -> Option<NullScatter> {
    let row = |n: &str| rows.iter().find(|r| r.name == n);
    let null: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| r.drive.starts_with("none"))
        .filter_map(|r| {
            let reference = traces
                .iter()
                .find(|t| t.name == r.name)?
                .meta
                .reference
                .as_deref()?;
            let b = row(reference).filter(|b| b.name != r.name)?;
            Some((
                r.early_dem / b.early_dem - 1.0,
                r.late_dem / b.late_dem - 1.0,
            ))
        })
        .collect();
    if null.is_empty() {
        return None;
    }
    let rms = |pick: fn(&(f64, f64)) -> f64| {
        (null.iter().map(|e| pick(e).powi(2)).sum::<f64>() / null.len() as f64).sqrt()
    };
    Some(NullScatter {
        runs: null.len(),
        early: rms(|e| e.0),
        late: rms(|e| e.1),
    })
}

/// One validation effect (a drive's effect early or late) as the model predicts it, against
/// the DEM's scatter of that effect: the issue's test of "the direction and size of each
/// effect", which the RMS error of Q(t) cannot make for a drive that moves Q by a few percent.
#[derive(Debug, Clone, PartialEq)]
pub struct EffectCheck {
    /// the run (an ensemble's name, without its realisation tag)
    pub name: String,
    /// "early" (90-70% of the mass left) or "late" (40-20%)
    pub window: &'static str,
    /// realisations averaged [-]
    pub runs: usize,
    /// the drive's effect, Q over the reference flow less 1, DEM and ODE [-]
    pub dem: f64,
    /// see `dem`
    pub ode: f64,
    /// the DEM's scatter of the effect: one realisation's (the null runs' spread) over
    /// sqrt(`runs`) [-]
    pub scatter: f64,
}

impl EffectCheck {
    /// How far the model is off, in units of the DEM's scatter [-].
    pub fn miss(&self) -> f64 {
        (self.ode - self.dem).abs() / self.scatter
    }

    /// The model is off by more than twice the DEM's scatter.
    pub fn beyond_twice(&self) -> bool {
        self.miss() > 2.0
    }

    /// The DEM's effect stands out of its scatter (beyond twice it) and the model's has the
    /// other sign, or none.
    pub fn wrong_direction(&self) -> bool {
        self.dem.abs() > 2.0 * self.scatter && self.dem * self.ode <= 0.0
    }
}

/// What a set of effect checks comes to: how many, how many beyond twice the scatter, how many
/// with the wrong sign, and the largest miss in scatters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EffectSummary {
    /// effects checked [-]
    pub checked: usize,
    /// of them beyond twice the DEM's scatter [-]
    pub beyond_twice: usize,
    /// of them with the wrong sign [-]
    pub wrong_direction: usize,
    /// the largest miss \[scatters\]
    pub max_miss: f64,
}

impl EffectSummary {
    /// The summary of `checks`.
    pub fn of(checks: &[EffectCheck]) -> EffectSummary {
        EffectSummary {
            checked: checks.len(),
            beyond_twice: checks.iter().filter(|c| c.beyond_twice()).count(),
            wrong_direction: checks.iter().filter(|c| c.wrong_direction()).count(),
            max_miss: checks.iter().map(|c| c.miss()).fold(0.0, f64::max),
        }
    }
}

/// The validation runs' effects, early and late, each against the DEM's scatter: an ensemble
/// by its mean effect over its `runs` realisations (scatter `one / sqrt(runs)`), a single run by
/// its own effect ([`reference_flow`]; scatter `one`). `one` is the scatter of one
/// realisation's effect, early and late [-], as drive_sweep measures it from its null runs.
/// Undriven runs (whose drive reads "none") and runs without a reference are left out: the
/// model gives them no effect, and their DEM "effect" is that scatter itself.
pub fn effect_checks(
    rows: &[Validation],
    traces: &[Trace],
    ensembles: &[Ensemble],
    one: (f64, f64),
) -> Vec<EffectCheck> {
    let mut out: Vec<EffectCheck> = Vec::new();
    for r in rows.iter().filter(|r| r.role == Role::Validate) {
        let name = ensemble_name(&r.name);
        if r.drive.starts_with("none") || out.iter().any(|c| c.name == name) {
            continue;
        }
        let effects = match ensembles.iter().find(|e| e.name == name) {
            Some(e) if e.role == Role::Calibrate => continue,
            Some(e) => (e.members.len(), e.early_effect, e.late_effect),
            None => {
                let Some(b) = reference_flow(rows, traces, &r.name) else {
                    continue;
                };
                let early = (r.early_dem / b.early.0 - 1.0, r.early_ode / b.early.1 - 1.0);
                let late = (r.late_dem / b.late.0 - 1.0, r.late_ode / b.late.1 - 1.0);
                (1, early, late)
            }
        };
        let (runs, early, late) = effects;
        for (window, (dem, ode), spread) in [("early", early, one.0), ("late", late, one.1)] {
            if dem.is_nan() || ode.is_nan() {
                continue;
            }
            out.push(EffectCheck {
                name: name.to_string(),
                window,
                runs,
                dem,
                ode,
                scatter: spread / (runs as f64).sqrt(),
            });
        }
    }
    out
}

/// The null runs' scatter ([`null_scatter`]) and, with it, the validation effects' checks
/// ([`effect_checks`]); no checks without null runs.
pub fn checks_against_null_runs(
    rows: &[Validation],
    traces: &[Trace],
    ensembles: &[Ensemble],
) -> (Option<NullScatter>, Vec<EffectCheck>) {
    let null = null_scatter(rows, traces);
    let checks = null.map_or_else(Vec::new, |n| {
        effect_checks(rows, traces, ensembles, (n.early, n.late))
    });
    (null, checks)
}

/// Writes the effect checks to `path` as CSV: run, window, realisations, DEM and ODE effect,
/// the scatter, the miss in scatters, and whether the model's sign is wrong (1) or not (0).
pub fn write_effects(checks: &[EffectCheck], path: &Path) -> Result<()> {
    let mut w =
        csv::Writer::from_path(path).with_context(|| format!("cannot write {}", path.display()))?;
    w.write_record([
        "run",
        "window",
        "realisations [-]",
        "effect_dem [-]",
        "effect_ode [-]",
        "scatter [-]",
        "miss [scatters]",
        "wrong_direction [-]",
    ])?;
    for c in checks {
        w.write_record([
            c.name.clone(),
            c.window.to_string(),
            c.runs.to_string(),
            format!("{:.9e}", c.dem),
            format!("{:.9e}", c.ode),
            format!("{:.9e}", c.scatter),
            format!("{:.9e}", c.miss()),
            u8::from(c.wrong_direction()).to_string(),
        ])?;
    }
    w.flush()?;
    Ok(())
}

/// The effect checks as a table: run, window, realisations, DEM and ODE effect, the scatter,
/// and the miss in scatters (`!` beyond twice it, `dir` where the model's sign is wrong).
pub fn effect_table(checks: &[EffectCheck]) -> String {
    use std::fmt::Write;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{:<22} {:<6} {:>3} {:>8} {:>8} {:>8} {:>6}",
        "run", "window", "n", "dem", "ode", "scatter", "miss"
    );
    for c in checks {
        let flag = match (c.beyond_twice(), c.wrong_direction()) {
            (_, true) => " ! dir",
            (true, false) => " !",
            _ => "",
        };
        let _ = writeln!(
            t,
            "{:<22} {:<6} {:>3} {:>+7.1}% {:>+7.1}% {:>7.1}% {:>6.2}{flag}",
            c.name,
            c.window,
            c.runs,
            100.0 * c.dem,
            100.0 * c.ode,
            100.0 * c.scatter,
            c.miss()
        );
    }
    t
}

/// The ensembles of runs with two or more realisations among `traces` (whose
/// [`validate`] rows are `rows`), by [`ensemble_name`], sorted by name.
pub fn ensembles(
    traces: &[Trace],
    rows: &[Validation],
    model: &ModelParams,
) -> Result<Vec<Ensemble>> {
    let mut names: Vec<&str> = traces.iter().map(|t| ensemble_name(&t.name)).collect();
    names.sort();
    names.dedup();
    let row = |n: &str| rows.iter().find(|r| r.name == n);
    let mut out = Vec::new();
    for name in names {
        let members: Vec<&Trace> = traces
            .iter()
            .filter(|t| ensemble_name(&t.name) == name)
            .collect();
        if members.len() < 2 {
            continue;
        }
        // the samples every realisation compares
        let compared: Vec<Vec<usize>> = members.iter().map(|m| m.compared()).collect();
        let common: Vec<usize> = compared[0]
            .iter()
            .copied()
            .filter(|k| compared.iter().all(|c| c.binary_search(k).is_ok()))
            .collect();
        if common.is_empty() {
            bail!("the realisations of {name} share no compared sample");
        }
        let mut dem = vec![0.0; common.len()];
        let mut ode = vec![0.0; common.len()];
        for m in &members {
            let (qd, qo) = (m.flow(), m.predict_flow(model)?);
            for (j, &k) in common.iter().enumerate() {
                dem[j] += qd[k] / members.len() as f64;
                ode[j] += qo[k] / members.len() as f64;
            }
        }
        let scale = dem.iter().sum::<f64>() / dem.len() as f64;
        let rms = (dem
            .iter()
            .zip(&ode)
            .map(|(d, o)| ((o - d) / scale).powi(2))
            .sum::<f64>()
            / dem.len() as f64)
            .sqrt();
        // effects: each realisation against its own reference flow (its undriven runs)
        // the mean effects (DEM, ODE) and the DEM effect's standard error
        let effect = |pick: fn(&Validation) -> (f64, f64),
                      base: fn(&ReferenceFlow) -> (f64, f64)|
         -> ((f64, f64), f64) {
            let nan = ((f64::NAN, f64::NAN), f64::NAN);
            let mut each = Vec::new();
            for m in &members {
                let Some(r) = row(&m.name) else {
                    continue;
                };
                let Some(b) = reference_flow(rows, traces, &m.name) else {
                    return nan;
                };
                let ((d, o), (bd, bo)) = (pick(r), base(&b));
                each.push((d / bd - 1.0, o / bo - 1.0));
            }
            if each.is_empty() {
                return nan;
            }
            let n = each.len() as f64;
            let mean = (
                each.iter().map(|e| e.0).sum::<f64>() / n,
                each.iter().map(|e| e.1).sum::<f64>() / n,
            );
            let se = if each.len() < 2 {
                f64::NAN
            } else {
                let var = each.iter().map(|e| (e.0 - mean.0).powi(2)).sum::<f64>() / (n - 1.0);
                (var / n).sqrt()
            };
            (mean, se)
        };
        let (early, early_se) = effect(|r| (r.early_dem, r.early_ode), |b| b.early);
        let (late, late_se) = effect(|r| (r.late_dem, r.late_ode), |b| b.late);
        out.push(Ensemble {
            name: name.to_string(),
            role: members[0].meta.role,
            members: members.iter().map(|m| m.name.clone()).collect(),
            rms_error: rms,
            early_effect: early,
            late_effect: late,
            effect_stderr: (early_se, late_se),
        });
    }
    Ok(out)
}
