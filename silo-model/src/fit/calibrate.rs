//! The calibration of the model on runs: the steps that fit the model's parameters (alpha,
//! rho_o / rho_b and Beverloo's k, and each drive's coefficients) to the traces whose role is
//! [`Role::Calibrate`], each with its standard error ([`calibrate`], giving a [`Calibration`]).
//!
//! Calibration fits, in order, each on the calibration runs that carry the term, by
//! Levenberg-Marquardt ([`crate::fit::levenberg_marquardt_with_step`]) on the relative errors
//! of Q(t) ([`Trace::relative_errors`]; standard errors from the Jacobian). A drive step (3-5)
//! fits each driven run's error less the undriven model's error on that run's own reference
//! (`reference_offsets`): the drive's effect on its packing, not the packing's own departure
//! from the undriven fit (1-2% between drive_sweep's packings, as large as a weak drive's
//! effect).
//! 1. alpha, to the column pressure of the undriven runs (the paper's procedure, Madrid, Darias
//!    & Pugnaloni 2017: with the paper's pressure law alpha cancels from Q, so only P can fix
//!    it; [`crate::fit::fit_paper_alpha`]);
//! 2. rho_o / rho_b, to the undriven runs' Q(t), and Beverloo's k (Beverloo, Leniger & van de
//!    Velde 1961) with it when the undriven runs span two or more orifices;
//! 3. kappa_s (the surcharge's transmission, after the end-of-discharge scaling of Pugnaloni,
//!    Madrid & Darias 2025, arXiv:2509.04368), the screening length lambda_s / D_s, the
//!    start-up share epsilon_s and its duration t_s, to the surcharged runs (the last three
//!    only with runs at two or more pressures, else they stay as the start has them). Against
//!    each loaded run's reference point by point in time (`Offsets::Points`): the start-up is a
//!    feature of the first 0.1-0.2 s, where the quasi-static model runs 10-30% above every DEM
//!    run, loaded or not; against a straight line through the reference's error (as fitted
//!    before commit 67b58c9) that deficit stays in the loaded runs' residuals and the fit drives
//!    epsilon_s or t_s to 0. The DEM's top load reaches the orifice over a depth of the order of
//!    Janssen's (1895) wall-friction length or shorter (drive_sweep on ten packings: 0.34 +-
//!    0.05 silo diameters with the start-up share, 2.6 +- 0.8 against the line without it;
//!    Janssen's is 0.91), so it is felt late and not early, except in the start-up. kappa_s and
//!    lambda_s trade off (a strong transmission over a short depth gives about the late effect
//!    of a weak one over a longer depth), so the search also starts from two such pairs and
//!    keeps the best fit;
//! 4. c_v and tau_v, to the vertically vibrated runs (tau_v only with two or more of them);
//! 5. the horizontal vibration's fluidised friction c_mu (shear-driven fluidisation:
//!    Pacheco-Martinez et al., PRE 77, 021303, 2008), to the horizontally vibrated runs, the
//!    orifice's sweep c_A with it when there are two or more (else c_A stays geometric, 4 / pi),
//!    and the injected energy c_h with three or more (else it stays as the scenario has it):
//!    with the sweep narrowing the orifice, c_mu lowering the friction and c_h feeding the
//!    flow, weak shaking slows the flow and strong shaking speeds it (Pongo et al.,
//!    arXiv:2210.14115), and more while the column is tall, as the DEM shows. Two terms alone,
//!    fitted at Gamma 2 and 4, gave a third of the DEM's early slowing at Gamma 1.

use super::error::{FitError, Result};
use super::trace::{Role, Trace};
use super::{LeastSquares, fit_paper_alpha, levenberg_marquardt_with_step, linear_regression};
use crate::{Direction, FlowModel, ModelParams, Piston, PressureLaw, Scenario};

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
            linear_regression(&xs, &ys)
                .map(|(slope, intercept)| ReferenceError::Line(slope, intercept))
        }
    }
}

/// The runs named, for an error: "run `a`" or "runs `a`, `b`".
fn run_names(runs: &[&Trace]) -> String {
    let names: Vec<String> = runs.iter().map(|t| format!("`{}`", t.name)).collect();
    format!(
        "run{} {}",
        if names.len() == 1 { "" } else { "s" },
        names.join(", ")
    )
}

/// Fits the parameters `set` writes (from `p0`) to the relative errors of Q(t) of `runs`,
/// less `offsets`.
fn fit_params(
    runs: &[&Trace],
    offsets: &[f64],
    model: &ModelParams,
    p0: &[f64],
    set: &dyn Fn(&mut ModelParams, &[f64]),
) -> crate::Result<LeastSquares> {
    let n: usize = runs.iter().map(|t| t.compared().len()).sum();
    levenberg_marquardt_with_step(n, p0, 1e-3, 1.0, |p, r| {
        let mut m = model.clone();
        set(&mut m, p);
        residuals(runs, offsets, &m, r);
    })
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
    let mut best: Option<LeastSquares> = None;
    for start in std::iter::once(&first[..]).chain(also.iter().map(|a| &a[..params.len()])) {
        let lsq = fit_params(runs, offsets, model, &searched(start), &|m, p| {
            set(m, &values(p))
        })
        .map_err(|source| FitError::Fit {
            what: format!(
                "{} to {}",
                params.iter().map(|q| q.name).collect::<Vec<_>>().join(", "),
                run_names(runs)
            ),
            source,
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
        return Err(FitError::NoUndrivenRun);
    }
    // 1. alpha from the column pressure (paper's law)
    if let PressureLaw::Paper { mu } = model.pressure {
        let mut alphas = Vec::new();
        for tr in &free {
            let pts: Vec<(f64, f64)> = tr
                .compared()
                .iter()
                .map(|&k| (tr.mass[k], tr.pressure[k]))
                .collect();
            let f = FlowModel::new(&tr.scenario)
                .and_then(|fm| fit_paper_alpha(&pts, fm.pressure_context(), mu, model.alpha))
                .map_err(|source| FitError::Fit {
                    what: format!("model.alpha to {}", run_names(&[*tr])),
                    source,
                })?;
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
