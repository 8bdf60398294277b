//! The calibration recovers known parameters: traces made by the model itself with chosen
//! coefficients (standing in for the DEM) are fitted from the default parameters, and the
//! fitted model then predicts a run it was not fitted to. Also: a trace's folder read back, the
//! ensembles, the reference flows, the null runs' scatter and the effect checks.

use silo_model::drive::{Direction, Drives, Piston, Schedule, Vibration};
use silo_model::fit::calibrate;
use silo_model::fit::trace::{self, Role, RunMeta, Table, Trace};
use silo_model::fit::validate::{self, EffectCheck, EffectSummary};
use silo_model::{FlowModel, ModelParams, OdeForm, Scenario};

fn truth() -> ModelParams {
    let mut m = ModelParams {
        alpha: 3.0,
        orifice_density_ratio: 0.46,
        ..ModelParams::default()
    };
    m.drive.surcharge_efficiency = 2.0;
    // shorter than Janssen's 0.91 (the default the fit starts from), as drive_sweep finds
    m.drive.screening_length = 0.4;
    // the load reaches the orifice a quarter unscreened through the start-up, as drive_sweep
    // finds
    m.drive.surcharge_startup = 0.25;
    m.drive.surcharge_startup_time = 0.2;
    m.drive.vertical_vibration = 0.8;
    m.drive.horizontal_friction = 0.3;
    m.drive.horizontal_orifice_sweep = 1.8;
    m.drive.horizontal_vibration = 0.5;
    m
}

fn trace(name: &str, role: Role, drive: Drives) -> Trace {
    trace_made_by(&truth(), name, role, drive)
}

fn trace_made_by(model: &ModelParams, name: &str, role: Role, drive: Drives) -> Trace {
    let mut s = Scenario::silo_mini();
    s.drive = drive;
    s.model = model.clone();
    s.solver.output_interval = 0.01;
    s.solver.t_end = 1.2;
    let model = FlowModel::new(&s).unwrap();
    let sol = model.solve(OdeForm::QuasiStatic, &s.solver).unwrap();
    let t: Vec<f64> = sol.samples.iter().map(|x| x.t).take(120).collect();
    let mass: Vec<f64> = sol.samples.iter().map(|x| x.mass).take(120).collect();
    let pressure: Vec<f64> = sol.samples.iter().map(|x| x.pressure).take(120).collect();
    let meta = RunMeta {
        role,
        reference: Some("base".into()),
        rest: 0.0,
    };
    Trace::from_series(name, meta, &s, s.fill.bulk_density, t, mass, pressure).unwrap()
}

/// `trace_made_by` with the start-up the quasi-static model lacks, as every DEM run has it: the
/// flow of the first 0.15 s held back, by 30% at the opening and less and less until then.
fn trace_with_start_up(model: &ModelParams, name: &str, drive: Drives) -> Trace {
    let tr = trace_made_by(model, name, Role::Calibrate, drive);
    let mut mass = vec![tr.mass[0]];
    for k in 1..tr.t.len() {
        let mid = 0.5 * (tr.t[k - 1] + tr.t[k]);
        let held = 0.3 * (1.0 - mid / 0.15).max(0.0);
        let out = (tr.mass[k - 1] - tr.mass[k]) * (1.0 - held);
        mass.push(mass[k - 1] - out);
    }
    Trace::from_series(
        name,
        tr.meta.clone(),
        &tr.scenario,
        tr.scenario.fill.bulk_density,
        tr.t.clone(),
        mass,
        tr.pressure.clone(),
    )
    .unwrap()
}

fn vib(direction: Direction, gamma: f64) -> Drives {
    let w = std::f64::consts::TAU * 50.0;
    Drives {
        vibration: Some(Vibration {
            direction,
            frequency: 50.0,
            amplitude: Schedule::Constant(gamma * 9.81 / (w * w)),
        }),
        ..Drives::default()
    }
}

fn load(p: f64) -> Drives {
    Drives {
        piston: Some(Piston::Force {
            pressure: Schedule::Constant(p),
            mass: 0.005,
            preload_time: 0.05,
        }),
        ..Drives::default()
    }
}

#[test]
fn calibration_recovers_the_parameters_that_made_the_traces() {
    let traces = vec![
        trace("base", Role::Calibrate, Drives::default()),
        trace("load-1", Role::Calibrate, load(330.0)),
        trace("load-2", Role::Calibrate, load(1300.0)),
        trace("vert", Role::Calibrate, vib(Direction::Vertical, 2.0)),
        trace("horiz", Role::Calibrate, vib(Direction::Horizontal, 3.0)),
        trace(
            "horiz-weak",
            Role::Calibrate,
            vib(Direction::Horizontal, 1.0),
        ),
        trace(
            "horiz-strong",
            Role::Calibrate,
            vib(Direction::Horizontal, 5.0),
        ),
        trace("load-val", Role::Validate, load(700.0)),
    ];
    let cal = calibrate::calibrate(&traces, &ModelParams::default()).unwrap();
    let t = truth();
    let got = |name: &str| cal.fitted.iter().find(|f| f.name == name).unwrap().value;
    for (name, want) in [
        ("model.alpha", t.alpha),
        ("model.orifice_density_ratio", t.orifice_density_ratio),
        (
            "model.drive.surcharge_efficiency",
            t.drive.surcharge_efficiency,
        ),
        ("model.drive.screening_length", t.drive.screening_length),
        ("model.drive.surcharge_startup", t.drive.surcharge_startup),
        (
            "model.drive.surcharge_startup_time",
            t.drive.surcharge_startup_time,
        ),
        ("model.drive.vertical_vibration", t.drive.vertical_vibration),
        (
            "model.drive.horizontal_friction",
            t.drive.horizontal_friction,
        ),
        (
            "model.drive.horizontal_orifice_sweep",
            t.drive.horizontal_orifice_sweep,
        ),
        (
            "model.drive.horizontal_vibration",
            t.drive.horizontal_vibration,
        ),
    ] {
        let v = got(name);
        assert!(
            (v / want - 1.0).abs() < 1e-3,
            "{name}: fitted {v}, made with {want}"
        );
    }
    // the run kept out of the fit is predicted
    let rows = validate::validate(&traces, &cal.model).unwrap();
    let val = rows.iter().find(|r| r.name == "load-val").unwrap();
    assert!(val.rms_error < 1e-4, "{val:?}");
    // and the table shows each drive's effect against the base run
    let table = validate::table(&rows, &traces);
    assert!(
        table.contains("load-val") && table.contains("ref"),
        "{table}"
    );
}

/// A weak transmission screened over a short depth (kappa_s 0.25, lambda_s 0.2 D_s, as
/// drive_sweep fitted to absolute Q(t) on three packings), far from Janssen's depth and the
/// full transmission the search starts from, is recovered from two loads with finite errors.
#[test]
fn calibration_finds_a_weak_surcharge_screened_over_a_short_depth() {
    let mut made = truth();
    made.drive.surcharge_efficiency = 0.25;
    made.drive.screening_length = 0.2;
    let traces = vec![
        trace_made_by(&made, "base", Role::Calibrate, Drives::default()),
        trace_made_by(&made, "load-1", Role::Calibrate, load(330.0)),
        trace_made_by(&made, "load-2", Role::Calibrate, load(660.0)),
    ];
    let cal = calibrate::calibrate(&traces, &ModelParams::default()).unwrap();
    let got = |name: &str| cal.fitted.iter().find(|f| f.name == name).unwrap();
    for (name, want) in [
        ("model.drive.surcharge_efficiency", 0.25),
        ("model.drive.screening_length", 0.2),
        (
            "model.drive.surcharge_startup",
            made.drive.surcharge_startup,
        ),
    ] {
        let f = got(name);
        assert!(
            (f.value / want - 1.0).abs() < 1e-3 && f.stderr.is_finite(),
            "{name}: fitted {} +- {}, made with {want}",
            f.value,
            f.stderr
        );
    }
}

/// Every DEM run starts up slower than the quasi-static model flows, loaded or not. With such a
/// start-up in every trace, the loaded runs' start-up share is still found: within 20% of the
/// share that made them (0.21 for 0.25; the deficit multiplies a surge that falls within each
/// 0.1 s flow window, which weighs the window towards its slow start). Against a straight line
/// through the reference's error instead (as the vibration steps read it) the same traces give
/// 0.19.
#[test]
fn the_start_up_of_the_flow_is_not_read_as_the_load() {
    let made = truth();
    let traces = vec![
        trace_with_start_up(&made, "base", Drives::default()),
        trace_with_start_up(&made, "load-1", load(330.0)),
        trace_with_start_up(&made, "load-2", load(1300.0)),
    ];
    let cal = calibrate::calibrate(&traces, &ModelParams::default()).unwrap();
    let got = |name: &str| cal.fitted.iter().find(|f| f.name == name).unwrap();
    let eps = got("model.drive.surcharge_startup");
    let want = made.drive.surcharge_startup;
    assert!(
        (eps.value - want).abs() < 0.2 * want,
        "epsilon_s fitted {} +- {}, made with {want}",
        eps.value,
        eps.stderr
    );
}

/// Two packings whose undriven flows differ by 4% (as drive_sweep's do by 1-2%): the undriven
/// fit lands between them, and a drive run on the faster packing must not read that packing's
/// own excess as the drive's effect. Its effect is fitted against its own reference run.
#[test]
fn a_drive_is_calibrated_against_its_own_packing() {
    let made = truth();
    let mut fast = made.clone();
    fast.orifice_density_ratio *= 1.04;
    let named = |model: &ModelParams, name: &str, reference: &str, drive: Drives| {
        let mut tr = trace_made_by(model, name, Role::Calibrate, drive);
        tr.meta.reference = Some(reference.into());
        tr
    };
    let traces = vec![
        named(&made, "s0-base", "s0-base", Drives::default()),
        named(&fast, "s1-base", "s1-base", Drives::default()),
        named(&fast, "s1-vert", "s1-base", vib(Direction::Vertical, 2.0)),
    ];
    let cal = calibrate::calibrate(&traces, &ModelParams::default()).unwrap();
    let got = |name: &str| cal.fitted.iter().find(|f| f.name == name).unwrap().value;
    // the undriven fit is between the packings
    let ratio = got("model.orifice_density_ratio");
    assert!(
        ratio > made.orifice_density_ratio * 1.01 && ratio < fast.orifice_density_ratio * 0.99,
        "{ratio}"
    );
    // the vibration's coefficient is the one that made the traces: against the undriven model
    // alone, the packing's 2% reads as c_v = 1.6
    let c_v = got("model.drive.vertical_vibration");
    assert!(
        (c_v - made.drive.vertical_vibration).abs() < 0.02,
        "c_v fitted {c_v}, made with {}",
        made.drive.vertical_vibration
    );
}

#[test]
fn traces_round_trip_through_their_folder() {
    let dir = tempfile::tempdir().unwrap();
    let tr = trace("base", Role::Validate, Drives::default());
    // write the series as a run's trace would hold them
    let samples = Table {
        header: [trace::TIME, trace::PHASE, trace::MASS, trace::PRESSURE]
            .map(String::from)
            .to_vec(),
        records: Vec::new(),
    };
    tr.write(&dir.path().join("base"), &samples).unwrap();
    // an empty trace is refused with its name
    let e = Trace::read(&dir.path().join("base"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("base") && e.contains("too few"), "{e}");
    // a rest that cannot be is refused, naming the field and the value
    let mut bad = tr.clone();
    bad.meta.rest = -0.05;
    bad.write_meta(&dir.path().join("base")).unwrap();
    let e = Trace::read(&dir.path().join("base"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`rest` = -0.05") && e.contains("run.toml"),
        "{e}"
    );
}

/// A trace written with its samples reads back as it was: the samples of the discharge's
/// phases from the opening on (the others left out), the times exactly and the masses and
/// pressures to the digits written; the scenario with its fill and the metadata.
#[test]
fn a_trace_reads_back_from_its_folder() {
    let dir = tempfile::tempdir().unwrap();
    let tr = trace("s0-base", Role::Validate, Drives::default());
    // a column the calibration does not read, and samples before the opening
    let header = ["t [s]", "phase", "in_silo [-]", "mass_silo [kg]", "P [Pa]"];
    let row = |t: &str, phase: &str, m: f64, p: f64| {
        vec![
            t.to_string(),
            phase.to_string(),
            "7".to_string(),
            format!("{m:.9e}"),
            format!("{p:.9e}"),
        ]
    };
    let mut records = vec![
        row("-0.01", "settle", 1.0, 9.0),
        row("-0.005", "load", 1.0, 9.0),
    ];
    for k in 0..tr.t.len() {
        let phase = if k + 1 == tr.t.len() {
            "done"
        } else {
            "discharge"
        };
        records.push(row(
            &format!("{}", tr.t[k]),
            phase,
            tr.mass[k],
            tr.pressure[k],
        ));
    }
    let samples = Table {
        header: header.map(String::from).to_vec(),
        records,
    };
    let folder = dir.path().join("s0-base");
    tr.write(&folder, &samples).unwrap();
    let back = Trace::read(&folder).unwrap();
    assert_eq!(back.name, "s0-base");
    assert_eq!(back.meta, tr.meta);
    assert_eq!(back.t, tr.t);
    assert_eq!(
        (back.mass.len(), back.pressure.len()),
        (tr.mass.len(), tr.pressure.len())
    );
    let pairs = back.mass.iter().zip(&tr.mass);
    for (a, b) in pairs.chain(back.pressure.iter().zip(&tr.pressure)) {
        assert!((a - b).abs() <= 1e-9 * b.abs(), "{a} against {b}");
    }
    assert!((back.scenario.fill.height / tr.scenario.fill.height - 1.0).abs() < 1e-9);
    // a trace without one of the columns read is refused, naming the file and the column
    let mut bare = samples.clone();
    bare.header[3] = "mass [kg]".into();
    bare.write_csv(&folder.join("trace.csv")).unwrap();
    let e = Trace::read(&folder).unwrap_err().to_string();
    assert!(
        e.contains("trace.csv") && e.contains("no column `mass_silo [kg]`"),
        "{e}"
    );
}

#[test]
fn realisations_are_compared_as_ensemble_means() {
    assert_eq!(
        validate::ensemble_name("s12-surcharge-0.5"),
        "surcharge-0.5"
    );
    assert_eq!(validate::ensemble_name("s0-base"), "base");
    assert_eq!(validate::ensemble_name("surcharge-0.5"), "surcharge-0.5");
    assert_eq!(validate::ensemble_name("sx-base"), "sx-base");
    let named = |name: &str, reference: &str, drive: Drives| {
        let mut t = trace(name, Role::Validate, drive);
        t.meta.reference = Some(reference.into());
        t
    };
    let traces = vec![
        named("s0-base", "s0-base", Drives::default()),
        named("s0-load", "s0-base", load(700.0)),
        named("s1-base", "s1-base", Drives::default()),
        named("s1-load", "s1-base", load(700.0)),
        named("s0-alone", "s0-base", load(300.0)),
    ];
    let rows = validate::validate(&traces, &truth()).unwrap();
    let ens = validate::ensembles(&traces, &rows, &truth()).unwrap();
    // a run with one realisation is no ensemble
    let names: Vec<&str> = ens.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(names, ["base", "load"]);
    for e in &ens {
        assert_eq!(e.members.len(), 2);
        // the model made the traces: its ensemble mean is theirs
        assert!(e.rms_error < 1e-4, "{e:?}");
    }
    let load = &ens[1];
    assert!(
        ens[0].early_effect.0.is_nan(),
        "the reference has no effect"
    );
    // the load's effect, the same from the traces and the model
    assert!(
        (load.late_effect.0 - load.late_effect.1).abs() < 1e-3,
        "{load:?}"
    );
    assert!(
        load.late_effect.0 > 0.0,
        "a top load speeds the end: {load:?}"
    );
    // two identical realisations: the DEM effect's standard error is zero (NaN for the
    // reference, which has no effect)
    assert!(load.effect_stderr.0.abs() < 1e-12 && load.effect_stderr.1.abs() < 1e-12);
    assert!(ens[0].effect_stderr.0.is_nan());
    // the validation runs: the ensemble once, by its mean error, and the single run by its own
    let val = validate::validation_errors(&rows, &ens);
    let names: Vec<&str> = val.iter().map(|v| v.0.as_str()).collect();
    assert_eq!(names, ["base", "load", "alone"]);
    assert_eq!(val[1].1, load.rms_error);
    let table = validate::ensemble_table(&ens);
    assert!(table.contains("load") && table.contains("+-"), "{table}");
}

/// A drive's effect is measured against the mean of the undriven runs of its start that rested
/// as long as its reference: here the reference run and a second undriven run (its DEM flow 2%
/// higher, standing in for the DEM's run-to-run spread), the run itself left out. A null run
/// that rested 50 ms with the shutter shut is not pooled with them, and is the reference of a
/// piston run that rested as long under its load.
#[test]
fn a_drive_is_measured_against_every_undriven_run_of_its_start() {
    let named = |name: &str, drive: Drives| {
        let mut t = trace(name, Role::Validate, drive);
        t.meta.reference = Some("s0-base".into());
        t
    };
    let mut base = named("s0-base", Drives::default());
    let mut rest = base.clone();
    rest.name = "s0-base-rest".into();
    rest.mass.iter_mut().for_each(|m| *m *= 1.02);
    base.meta.reference = Some("s0-base".into());
    let traces = vec![base, rest, named("s0-load", load(700.0))];
    let rows = validate::validate(&traces, &truth()).unwrap();
    let row = |n: &str| rows.iter().find(|r| r.name == n).unwrap();
    // the reference run has no reference
    assert!(validate::reference_flow(&rows, &traces, "s0-base").is_none());
    // the null run against the reference alone: its 2% is all its "effect"
    let null = validate::reference_flow(&rows, &traces, "s0-base-rest").unwrap();
    assert_eq!(null.runs, 1);
    let e = row("s0-base-rest").early_dem / null.early.0 - 1.0;
    assert!((e - 0.02).abs() < 1e-9, "{e}");
    // the drive against both undriven runs: their mean, DEM and ODE
    let r = validate::reference_flow(&rows, &traces, "s0-load").unwrap();
    assert_eq!(r.runs, 2);
    let (b, n) = (row("s0-base"), row("s0-base-rest"));
    assert!((r.early.0 - 0.5 * (b.early_dem + n.early_dem)).abs() < 1e-12);
    assert!((r.late.0 - 0.5 * (b.late_dem + n.late_dem)).abs() < 1e-12);
    assert!((r.early.1 - b.early_ode).abs() < 1e-9 * b.early_ode);
    let table = validate::table(&rows, &traces);
    assert!(
        table.contains("s0-base-rest") && table.contains("+2.0%/"),
        "{table}"
    );

    // a null run that rested (its flow 3% lower) is left out of the unrested runs' pool, and
    // is alone the reference of a piston run that rested as long
    let mut traces = traces;
    let mut null = traces[0].clone();
    null.name = "s0-null".into();
    null.meta.rest = 0.05;
    null.mass.iter_mut().for_each(|m| *m *= 0.97);
    let mut rested = named("s0-rested-load", load(700.0));
    rested.meta.reference = Some("s0-null".into());
    rested.meta.rest = 0.05;
    traces.extend([null, rested]);
    let rows = validate::validate(&traces, &truth()).unwrap();
    let row = |n: &str| rows.iter().find(|r| r.name == n).unwrap();
    let r = validate::reference_flow(&rows, &traces, "s0-load").unwrap();
    assert_eq!(r.runs, 2, "the rested null run is not pooled");
    let (b, n) = (row("s0-base"), row("s0-base-rest"));
    assert!((r.early.0 - 0.5 * (b.early_dem + n.early_dem)).abs() < 1e-12);
    let r = validate::reference_flow(&rows, &traces, "s0-rested-load").unwrap();
    assert_eq!(r.runs, 1);
    assert_eq!(r.early.0, row("s0-null").early_dem);
    assert_eq!(r.late.0, row("s0-null").late_dem);
    // and the null run's own effect is the rest's, against the unrested undriven runs
    let null = validate::reference_flow(&rows, &traces, "s0-null").unwrap();
    assert_eq!(null.runs, 2);
    let e = row("s0-null").early_dem / null.early.0 - 1.0;
    assert!((e - (0.97 / 1.01 - 1.0)).abs() < 1e-9, "{e}");
    // the rest goes to run.toml and back
    let text = toml::to_string(&traces[3].meta).unwrap();
    assert!(text.contains("rest = 0.05"), "{text}");
    let back: RunMeta = toml::from_str(&text).unwrap();
    assert_eq!(back, traces[3].meta);
    assert!(!toml::to_string(&traces[0].meta).unwrap().contains("rest"));
}

/// Each validation effect is judged against the DEM's scatter of it: a single run's is one
/// realisation's, an ensemble's that over the square root of its realisations. Undriven and
/// calibrating runs are not judged.
#[test]
fn validation_effects_are_judged_against_the_dem_scatter() {
    let named = |mut t: Trace, reference: &str| {
        t.meta.reference = Some(reference.into());
        t
    };
    // "DEM" traces whose surcharge reaches the orifice four times as much as the model has it
    let mut stronger = truth();
    stronger.drive.surcharge_efficiency *= 4.0;
    let traces = vec![
        named(
            trace("s0-base", Role::Calibrate, Drives::default()),
            "s0-base",
        ),
        named(
            trace("s1-base", Role::Calibrate, Drives::default()),
            "s1-base",
        ),
        named(trace("s0-load", Role::Validate, load(700.0)), "s0-base"),
        named(trace("s1-load", Role::Validate, load(700.0)), "s1-base"),
        named(
            trace_made_by(&stronger, "s0-strong", Role::Validate, load(700.0)),
            "s0-base",
        ),
        named(
            trace("s0-null", Role::Validate, Drives::default()),
            "s0-base",
        ),
        named(trace("s0-fitted", Role::Calibrate, load(300.0)), "s0-base"),
    ];
    let rows = validate::validate(&traces, &truth()).unwrap();
    let ens = validate::ensembles(&traces, &rows, &truth()).unwrap();
    let one = (0.02, 0.03);
    let checks = validate::effect_checks(&rows, &traces, &ens, one);
    let judged: Vec<(&str, &str, usize)> = checks
        .iter()
        .map(|c| (c.name.as_str(), c.window, c.runs))
        .collect();
    assert_eq!(
        judged,
        [
            ("load", "early", 2),
            ("load", "late", 2),
            ("strong", "early", 1),
            ("strong", "late", 1)
        ]
    );
    // the ensemble's scatter is one realisation's over sqrt 2, a single run's its own
    assert_eq!(checks[0].scatter, 0.02 / 2f64.sqrt());
    assert_eq!(checks[1].scatter, 0.03 / 2f64.sqrt());
    assert_eq!((checks[2].scatter, checks[3].scatter), one);
    // the model made the load's traces: it gets their effect
    for c in &checks[..2] {
        assert!(c.miss() < 0.05 && !c.wrong_direction(), "{c:?}");
    }
    // a load that reaches the orifice four times as much speeds the end more than the model
    // says, and the miss is that difference in scatters
    let late = &checks[3];
    assert!(late.dem > late.ode && late.ode > 0.0, "{late:?}");
    assert_eq!(late.miss(), (late.dem - late.ode) / 0.03);

    // the direction: wrong only where the DEM's effect stands out of its scatter and the
    // model's sign differs (or it has none)
    let check = |dem: f64, ode: f64| EffectCheck {
        name: "x".into(),
        window: "early",
        runs: 1,
        dem,
        ode,
        scatter: 0.01,
    };
    assert!(check(0.05, -0.01).wrong_direction());
    assert!(check(-0.05, 0.0).wrong_direction());
    assert!(!check(0.05, 0.01).wrong_direction());
    assert!(!check(0.015, -0.01).wrong_direction());
    let table = validate::effect_table(&[check(0.05, 0.01), check(0.05, 0.04)]);
    let lines: Vec<&str> = table.lines().collect();
    assert!(lines[1].ends_with("4.00 !"), "{table}");
    assert!(lines[2].ends_with("1.00"), "{table}");
    let e = EffectSummary::of(&[check(0.05, 0.01), check(0.05, 0.04), check(0.05, -0.01)]);
    assert_eq!((e.checked, e.beyond_twice, e.wrong_direction), (3, 2, 1));
    assert!((e.max_miss - 6.0).abs() < 1e-12, "{e:?}");
    // and as CSV, with units in the header
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("effects.csv");
    validate::write_effects(&checks, &path).unwrap();
    let mut r = csv::Reader::from_path(&path).unwrap();
    assert_eq!(r.headers().unwrap().get(6), Some("miss [scatters]"));
    let recs: Vec<csv::StringRecord> = r.records().map(|x| x.unwrap()).collect();
    assert_eq!(recs.len(), checks.len());
    assert_eq!((&recs[3][0], &recs[3][1]), ("strong", "late"));
    let miss: f64 = recs[3][6].parse().unwrap();
    assert!((miss / late.miss() - 1.0).abs() < 1e-9);
}

/// The scatter of one realisation's effect comes from the null runs: undriven runs against
/// another undriven run of their start. The references themselves and driven runs are not
/// null runs.
#[test]
fn the_null_runs_give_the_scatter_of_an_effect() {
    let named = |name: &str, drive: Drives, scale: f64| {
        let mut t = trace(name, Role::Validate, drive);
        t.meta.reference = Some(format!("{}-base", &name[..2]));
        t.mass.iter_mut().for_each(|m| *m *= scale);
        t
    };
    let without = vec![
        named("s0-base", Drives::default(), 1.0),
        named("s0-load", load(700.0), 1.0),
    ];
    let rows = validate::validate(&without, &truth()).unwrap();
    assert!(validate::null_scatter(&rows, &without).is_none());
    // two null runs whose flows are 3% below and 1% above their references'
    let traces = vec![
        named("s0-base", Drives::default(), 1.0),
        named("s0-base-rest", Drives::default(), 0.97),
        named("s0-load", load(700.0), 1.0),
        named("s1-base", Drives::default(), 1.0),
        named("s1-base-rest", Drives::default(), 1.01),
    ];
    let rows = validate::validate(&traces, &truth()).unwrap();
    let n = validate::null_scatter(&rows, &traces).unwrap();
    assert_eq!(n.runs, 2);
    let rms = (0.5f64 * (0.03 * 0.03 + 0.01 * 0.01)).sqrt();
    for s in [n.early, n.late] {
        assert!((s / rms - 1.0).abs() < 1e-9, "{n:?} against {rms}");
    }
}
