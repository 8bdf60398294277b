//! The DEM's side of the calibration (`silo::calibrate`): a DEM run's samples become a trace and
//! its folder, which `silo_model::fit` reads back, and a folder of runs is told from the other
//! jobs' folders. The calibration itself is tested on the library's own (silo-model/tests).

use silo::calibrate::{self, Role, RunMeta, Trace};
use silo::silo_dem::{DemError, DemSample, Observer, Phase, Simulation};
use silo::silo_model::Scenario;
use silo::silo_model::fit::trace;

/// Keeps every sample of a run.
#[derive(Default)]
struct Keep(Vec<DemSample>);

impl Observer for Keep {
    fn sample(&mut self, _sim: &Simulation, s: &DemSample) -> Result<(), DemError> {
        self.0.push(*s);
        Ok(())
    }
}

/// A small DEM discharge (500 grains), its samples and the packing's bulk density.
fn small_run() -> (Scenario, Vec<DemSample>, f64) {
    let mut s = Scenario::silo_mini();
    s.name = "small".into();
    s.silo.radius = 0.008;
    s.silo.orifice_diameter = 0.012;
    s.dem.grains = Some(500);
    s.dem.settle_time = 0.08;
    s.dem.discharge_time = 0.2;
    s.dem.sample_interval = 0.01;
    let mut sim = Simulation::new(s, 1).unwrap();
    let mut keep = Keep::default();
    sim.run(&mut keep, None).unwrap();
    let rho_b = sim.settled_bulk_density().unwrap();
    (sim.scenario.clone(), keep.0, rho_b)
}

/// A DEM run's trace, written with its samples, reads back as the samples made it: the
/// discharge's samples only, the times exactly, the masses and pressures to the digits written,
/// the fill as measured and the metadata. Its folder is a DEM run, and holds no run folder.
#[test]
fn a_dem_run_reads_back_from_its_folder() {
    let (scenario, samples, rho_b) = small_run();
    assert!(samples.iter().any(|s| s.phase.before_discharge()));
    let meta = RunMeta {
        role: Role::Validate,
        reference: Some("base".into()),
        rest: 0.05,
    };
    let tr = calibrate::trace_from_samples("s0-small", meta, &scenario, rho_b, &samples).unwrap();
    let opened = samples.iter().filter(|s| !s.phase.before_discharge());
    assert_eq!(tr.t.len(), opened.count());
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("s0-small");
    calibrate::write_dem_run(&tr, &folder, &samples).unwrap();
    let back = Trace::read(&folder).unwrap();
    assert_eq!((back.name.as_str(), &back.meta), ("s0-small", &tr.meta));
    assert_eq!(back.t, tr.t);
    let pairs = back.mass.iter().zip(&tr.mass);
    for (a, b) in pairs.chain(back.pressure.iter().zip(&tr.pressure)) {
        assert!((a - b).abs() <= 1e-9 * b.abs(), "{a} against {b}");
    }
    assert_eq!(back.scenario.fill.bulk_density, rho_b);
    let h = tr.scenario.fill.height;
    assert!((back.scenario.fill.height - h).abs() <= 1e-9 * h);
    // the folder of runs holds one DEM run, and the run's own folder none
    let scan = calibrate::scan_runs(dir.path()).unwrap();
    assert_eq!(scan.runs.len(), 1);
    assert_eq!(scan.runs[0], folder);
    assert!(scan.skipped.is_empty(), "{:?}", scan.skipped);
    // a folder without traces is an error, not an empty fit
    let e = calibrate::run_dirs(&folder).unwrap_err().to_string();
    assert!(e.contains("no run folder"), "{e}");
}

/// silo-model reads a DEM trace by the names of its columns and of its phases: they are
/// silo-dem's, and its header begins with the two columns a DEM run folder is recognised by.
#[test]
fn the_trace_columns_and_phases_are_the_dem_ones() {
    for c in [trace::TIME, trace::PHASE, trace::MASS, trace::PRESSURE] {
        assert!(DemSample::CSV_HEADER.contains(&c), "{c}");
    }
    assert_eq!(&DemSample::CSV_HEADER[..2], [trace::TIME, trace::PHASE]);
    assert_eq!(
        trace::DISCHARGE_PHASES,
        [Phase::Discharging.name(), Phase::Done.name()]
    );
}
