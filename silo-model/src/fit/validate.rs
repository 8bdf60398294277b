//! The validation of a calibrated model on runs: how well it predicts each run
//! ([`validate`]: a [`Validation`] row each, the runs it was not fitted to among them), the
//! realisations of one run on other packings compared as means ([`ensembles`]), each drive's
//! effect against its undriven reference flow ([`reference_flow`]), the DEM's own scatter of an
//! effect from its null runs ([`null_scatter`]), and each validation effect judged against that
//! scatter ([`effect_checks`], summed up by [`EffectSummary`]); with the tables and CSV files
//! they are shown and written as.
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

use std::path::Path;

use super::calibrate::{DriveKind, drive_kind};
use super::error::{FitError, Result};
use super::trace::{EARLY, LATE, Role, Table, Trace};
use crate::{Direction, ModelParams, Piston, Scenario};

/// How well the model predicts one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Validation {
    /// the run
    pub name: String,
    /// its role
    pub role: Role,
    /// a short description of its drive
    pub drive: String,
    /// mean Q over the compared samples, DEM and ODE \[kg/s\]
    pub q_dem: f64,
    /// see `q_dem`
    pub q_ode: f64,
    /// RMS error of Q(t) over the compared samples, relative to the run's mean DEM flow \[-\]
    pub rms_error: f64,
    /// mean Q early and late, DEM and ODE \[kg/s\]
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

/// The undriven flow a run's drive is measured against: early and late, DEM and ODE \[kg/s\].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceFlow {
    /// mean Q early, DEM and ODE \[kg/s\]
    pub early: (f64, f64),
    /// mean Q late, DEM and ODE \[kg/s\]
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
    /// error against the ensemble-mean DEM flow, relative to the latter's mean \[-\]
    pub rms_error: f64,
    /// mean over the realisations of the drive's effect, Q over the reference flow of the same
    /// realisation ([`reference_flow`]), early and late, DEM and ODE \[-\] (NaN for a reference
    /// run)
    pub early_effect: (f64, f64),
    /// see `early_effect`
    pub late_effect: (f64, f64),
    /// standard error of the mean DEM effect over the realisations, early and late \[-\] (NaN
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
    /// null runs \[-\]
    pub runs: usize,
    /// RMS over the null runs of their "effect" early and late \[-\]: each is the difference of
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
    /// realisations averaged \[-\]
    pub runs: usize,
    /// the drive's effect, Q over the reference flow less 1, DEM and ODE \[-\]
    pub dem: f64,
    /// see `dem`
    pub ode: f64,
    /// the DEM's scatter of the effect: one realisation's (the null runs' spread) over
    /// sqrt(`runs`) \[-\]
    pub scatter: f64,
}

impl EffectCheck {
    /// How far the model is off, in units of the DEM's scatter \[-\].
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
    /// effects checked \[-\]
    pub checked: usize,
    /// of them beyond twice the DEM's scatter \[-\]
    pub beyond_twice: usize,
    /// of them with the wrong sign \[-\]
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
/// realisation's effect, early and late \[-\], as drive_sweep measures it from its null runs.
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
    let header = [
        "run",
        "window",
        "realisations [-]",
        "effect_dem [-]",
        "effect_ode [-]",
        "scatter [-]",
        "miss [scatters]",
        "wrong_direction [-]",
    ];
    Table {
        header: header.iter().map(|h| h.to_string()).collect(),
        records: checks
            .iter()
            .map(|c| {
                vec![
                    c.name.clone(),
                    c.window.to_string(),
                    c.runs.to_string(),
                    format!("{:.9e}", c.dem),
                    format!("{:.9e}", c.ode),
                    format!("{:.9e}", c.scatter),
                    format!("{:.9e}", c.miss()),
                    u8::from(c.wrong_direction()).to_string(),
                ]
            })
            .collect(),
    }
    .write_csv(path)
}

/// Writes the validation rows to `path` as CSV (`validation.csv`): run, whether it validates
/// (1) or calibrates (0), mean Q of the DEM and the ODE, the RMS relative error of Q(t), and
/// mean Q early and late of both.
pub fn write_validation(rows: &[Validation], path: &Path) -> Result<()> {
    let header = [
        "run",
        "validation [-]",
        "Q_dem [kg/s]",
        "Q_ode [kg/s]",
        "rms_rel_error [-]",
        "Q_early_dem [kg/s]",
        "Q_early_ode [kg/s]",
        "Q_late_dem [kg/s]",
        "Q_late_ode [kg/s]",
    ];
    Table {
        header: header.iter().map(|h| h.to_string()).collect(),
        records: rows
            .iter()
            .map(|r| {
                let values = [
                    if r.role == Role::Validate { 1.0 } else { 0.0 },
                    r.q_dem,
                    r.q_ode,
                    r.rms_error,
                    r.early_dem,
                    r.early_ode,
                    r.late_dem,
                    r.late_ode,
                ];
                std::iter::once(r.name.clone())
                    .chain(values.iter().map(|x| format!("{x:.9e}")))
                    .collect()
            })
            .collect(),
    }
    .write_csv(path)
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
            return Err(FitError::NoCommonSample {
                ensemble: name.to_string(),
            });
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
