//! What the silo-mini examples that drive a discharge share (`drive_sweep`, `load_partition`):
//! the piston's surcharge and preload, when a run stops, the time to empty through another
//! orifice, and the settled packings (realisation 0 from the shared particle file, the others
//! by seeded insertion), saved once and read back.

use std::path::Path;

use anyhow::{Context, Result};
use silo::silo_dem::Simulation;
use silo::silo_model::Scenario;
use silo::silo_model::drive::{Drives, Piston, Schedule};

/// The piston's preload (the column loaded with the shutter shut before the opening) \[s\], and
/// the null runs' rest.
pub const PRELOAD: f64 = 0.05;

/// The mass share left at which a run stops [-]: the comparison ends at 20%
/// ([`silo::calibrate::COMPARE_DOWN_TO`]), and a windowed flow only looks back.
pub const STOP_AT: f64 = 0.95 * silo::calibrate::COMPARE_DOWN_TO;

/// A surcharge `pressure` \[Pa\] on the free surface through a force-controlled piston of 5 g,
/// loading the column for [`PRELOAD`] before the opening.
pub fn surcharge(pressure: f64) -> Drives {
    Drives {
        piston: Some(Piston::Force {
            pressure: Schedule::Constant(pressure),
            mass: 0.005,
            preload_time: PRELOAD,
        }),
        ..Drives::default()
    }
}

/// Beverloo's time to empty through `orifice` \[m\] relative to the 15 mm orifice's,
/// (0.015 / D_o)^(5/2) [-]: how a run's longest discharge scales.
pub fn time_to_empty_scale(orifice: f64) -> f64 {
    (0.015 / orifice).powf(2.5)
}

/// A run from the settled packing at `settled`, called `name`: `drive` through `orifice` \[m\],
/// discharging for at most `t_max` \[s\] (the 15 mm orifice's, scaled to this one by
/// [`time_to_empty_scale`]) with samples every 0.01 s, after resting `rest` \[s\] with the
/// shutter shut.
pub fn start_run(
    settled: &Path,
    name: &str,
    orifice: f64,
    drive: Drives,
    t_max: f64,
    rest: f64,
) -> Result<Simulation> {
    let mut sim = Simulation::resume_with(settled, 1, |s| {
        s.name = name.to_string();
        s.drive = drive;
        s.silo.orifice_diameter = orifice;
        s.dem.discharge_time = t_max * time_to_empty_scale(orifice);
        s.dem.sample_interval = 0.01;
    })
    .with_context(|| format!("run {name}"))?;
    sim.rest(rest)?;
    Ok(sim)
}

/// Settles realisation `r` of `base` (0: as given; r > 0: seeded insertion with seed + r),
/// saves it to `path`, and returns its bulk density [kg/m^3].
pub fn settle(base: &Scenario, r: usize, path: &Path) -> Result<f64> {
    let mut s = base.clone();
    if r > 0 {
        s.dem.particle_file = None;
        s.dem.seed = base.dem.seed + r as u64;
    }
    let mut sim = Simulation::new(s, 1).context("setting up silo-mini")?;
    sim.settle(&mut ())?;
    sim.save_checkpoint(path)?;
    // the packing's bulk density, as `open_shutter` records it
    sim.step_once(&mut ())?;
    sim.settled_bulk_density().context("no settled packing")
}

/// The bulk density of a settled packing saved by [`settle`], as `open_shutter` records it;
/// `None` if it was settled with another time step than `time_step` \[s\].
pub fn settled_density(path: &Path, time_step: f64) -> Result<Option<f64>> {
    let mut sim = Simulation::resume_with(path, 1, |_| {})
        .with_context(|| format!("reading {}", path.display()))?;
    if sim.scenario.dem.time_step != time_step {
        return Ok(None);
    }
    sim.step_once(&mut ())?;
    sim.settled_bulk_density()
        .context("no settled packing")
        .map(Some)
}

/// Realisation `r`'s settled packing at `path`: read back if `reuse` and it is there with
/// `base`'s time step, settled (and saved) otherwise. Returns its bulk density [kg/m^3].
pub fn packing(base: &Scenario, r: usize, path: &Path, reuse: bool) -> Result<f64> {
    let reused = if reuse && path.is_file() {
        settled_density(path, base.dem.time_step)?
    } else {
        None
    };
    match reused {
        Some(rho_b) => Ok(rho_b),
        None => settle(base, r, path),
    }
}
