//! A run's checkpoints: [`Simulation::save_checkpoint`] and [`Simulation::resume`], in the file
//! format of [`crate::io::checkpoint`] with the driver's state and, for a rapier run, rapier's
//! world.

use std::path::Path;

use silo_model::Scenario;

use crate::backend::CheckpointPart;
use crate::error::DemError;
use crate::io::checkpoint::{self, Body, Kind, bad};
use crate::rapier::Snapshot;
use crate::run::{Driver, Simulation};

impl Simulation {
    /// Writes a checkpoint to `path` (through a temporary file renamed into place, so that an
    /// interrupted write never destroys the previous checkpoint).
    pub fn save_checkpoint(&self, path: impl AsRef<Path>) -> Result<(), DemError> {
        let path = path.as_ref();
        // what follows the body: a soft-sphere run's mesh histories (if it has meshes), a
        // rapier run's world
        let (kind, tail) = match self.engine.checkpoint_part().map_err(|e| bad(path, e))? {
            CheckpointPart::SoftSphere(tail) => (Kind::SoftSphere, tail),
            CheckpointPart::Rapier(tail) => (Kind::Rapier, tail),
        };
        let body = Body {
            scenario: self.scenario.to_toml_string(),
            state: self.engine.state().clone(),
            driver: self.driver.clone(),
        };
        checkpoint::write(path, kind, &body, &tail)
    }

    /// Resumes a run from a checkpoint, with `threads` workers (0: every core; results do not
    /// depend on it).
    pub fn resume(path: impl AsRef<Path>, threads: usize) -> Result<Simulation, DemError> {
        Self::resume_with(path, threads, |_| {})
    }

    /// Resumes a run from a checkpoint with its scenario changed by `change` first (other
    /// drives, another orifice, a longer discharge: repeated discharges from one settled
    /// packing). The changed scenario is validated as a DEM scenario; the grains, their
    /// material and the time step are the checkpoint's.
    pub fn resume_with(
        path: impl AsRef<Path>,
        threads: usize,
        change: impl FnOnce(&mut Scenario),
    ) -> Result<Simulation, DemError> {
        let path = path.as_ref();
        let bad = |message: String| bad(path, message);
        let (kind, body, snapshot): (Kind, Body<Driver>, Option<Snapshot>) =
            checkpoint::read(path)?;
        let rapier = kind == Kind::Rapier;
        let mut scenario = Scenario::from_toml_str(&body.scenario)?;
        let (grains, step) = (scenario.grains.clone(), scenario.dem.time_step);
        change(&mut scenario);
        if scenario.grains != grains || scenario.dem.time_step != step {
            return Err(bad(
                "the grains and the time step of a resumed run are the checkpoint's".into(),
            ));
        }
        scenario.validate_dem()?;
        if rapier != (scenario.dem.engine == silo_model::EngineKind::Rapier) {
            return Err(bad(format!(
                "the checkpoint is a {} run's; the scenario's dem.engine is \"{}\"",
                if rapier { "rapier" } else { "soft-sphere" },
                scenario.dem.engine.name()
            )));
        }
        checkpoint::check(path, kind, &body.state)?;
        let n = body.state.pos.len();
        let meshes = scenario.dem.mesh.as_ref().map_or(0, |m| {
            usize::from(m.cylinder.is_some()) + usize::from(m.bottom.is_some())
        });
        // a checkpoint without meshes may go on with them (their histories start empty)
        if !body.state.mesh_shear.is_empty() && body.state.mesh_shear.len() != meshes * n {
            return Err(bad(format!(
                "the checkpoint holds mesh histories for {} meshes, the scenario has {meshes}",
                body.state.mesh_shear.len().checked_div(n).unwrap_or(0)
            )));
        }
        Simulation::assemble(scenario, body.state, Some((body.driver, snapshot)), threads)
    }
}
