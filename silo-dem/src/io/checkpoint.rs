//! Checkpoints: the whole state of a run (scenario, engine state with the Verlet list and every
//! contact history, the driver) in one binary file, so that a resumed run continues bitwise
//! identically to an uninterrupted one. The file starts with a magic line and a format version;
//! the body is bincode (serde), chosen over a hand-written format because it round-trips every
//! f64 exactly and follows the state's types as they change. A run with mesh walls appends the
//! grains' histories with the triangles (bincode too) after the body, so that the files of runs
//! without meshes keep their format. A rapier run's file has its own magic line and rapier's
//! whole world after the body (rapier's serde snapshot, bincode too).

use std::io::{Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};
use silo_model::Scenario;

use crate::error::DemError;
use crate::run::{Driver, Simulation};
use crate::soft_sphere::State;

const MAGIC: &[u8; 16] = b"silo-dem ckpt v2";
/// A rapier run's checkpoint: the same body, then rapier's world
/// ([`crate::rapier::Snapshot`]).
const MAGIC_RAPIER: &[u8; 16] = b"silo-dem rapr v1";

#[derive(Serialize, Deserialize)]
struct Body {
    scenario: String,
    state: State,
    driver: Driver,
}

fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

impl Simulation {
    /// Writes a checkpoint to `path` (through a temporary file renamed into place, so that an
    /// interrupted write never destroys the previous checkpoint).
    pub fn save_checkpoint(&self, path: impl AsRef<Path>) -> Result<(), DemError> {
        let path = path.as_ref();
        let io = |e: std::io::Error| DemError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let encoded = |bytes: Result<Vec<u8>, bincode::error::EncodeError>| {
            bytes.map_err(|e| DemError::Checkpoint {
                path: path.display().to_string(),
                message: e.to_string(),
            })
        };
        // what follows the body: a soft-sphere run's mesh histories (if it has meshes), a
        // rapier run's world
        let (magic, tail) = if let Some(soft) = self.engine.as_soft_sphere() {
            if soft.is_ahead() {
                return Err(DemError::Checkpoint {
                    path: path.display().to_string(),
                    message: "the engine is half way through a step (step_ahead): take the \
                              checkpoint after a plain step"
                        .into(),
                });
            }
            let mesh = if soft.setup.meshes.is_empty() {
                Vec::new()
            } else {
                encoded(bincode::serde::encode_to_vec(
                    &soft.state.mesh_shear,
                    config(),
                ))?
            };
            (MAGIC, mesh)
        } else if let Some(rapier) = self.engine.as_rapier() {
            let world = bincode::serde::encode_to_vec(rapier.snapshot(), config());
            (MAGIC_RAPIER, encoded(world)?)
        } else {
            return Err(DemError::Checkpoint {
                path: path.display().to_string(),
                message: format!(
                    "the {} engine cannot save checkpoints",
                    self.engine.kind().name()
                ),
            });
        };
        let body = Body {
            scenario: self.scenario.to_toml_string(),
            state: self.engine.state().clone(),
            driver: self.driver.clone(),
        };
        let bytes = encoded(bincode::serde::encode_to_vec(&body, config()))?;
        let tmp = path.with_extension("tmp");
        {
            let mut f = std::fs::File::create(&tmp).map_err(io)?;
            f.write_all(magic).map_err(io)?;
            f.write_all(&bytes).map_err(io)?;
            f.write_all(&tail).map_err(io)?;
            f.sync_all().map_err(io)?;
        }
        std::fs::rename(&tmp, path).map_err(io)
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
        let name = path.display().to_string();
        let bad = |message: String| DemError::Checkpoint {
            path: name.clone(),
            message,
        };
        let mut f = std::fs::File::open(path).map_err(|e| DemError::Io {
            path: name.clone(),
            message: e.to_string(),
        })?;
        let mut bytes = Vec::new();
        f.read_to_end(&mut bytes).map_err(|e| DemError::Io {
            path: name.clone(),
            message: e.to_string(),
        })?;
        let magic = bytes.get(..MAGIC.len());
        let rapier = magic == Some(&MAGIC_RAPIER[..]);
        if !rapier && magic != Some(&MAGIC[..]) {
            return Err(bad("not a silo-dem checkpoint (wrong magic line)".into()));
        }
        let (mut body, used): (Body, usize) =
            bincode::serde::decode_from_slice(&bytes[MAGIC.len()..], config())
                .map_err(|e| bad(format!("corrupt or truncated: {e}")))?;
        let rest = &bytes[MAGIC.len() + used..];
        let mut snapshot = None;
        if rapier {
            let (world, used): (crate::rapier::Snapshot, usize) =
                bincode::serde::decode_from_slice(rest, config())
                    .map_err(|e| bad(format!("corrupt or truncated rapier world: {e}")))?;
            if used != rest.len() {
                return Err(bad("trailing bytes after the rapier world".into()));
            }
            snapshot = Some(world);
        } else if !rest.is_empty() {
            let (mesh, used): (Vec<Vec<crate::physics::mesh::MeshShear>>, usize) =
                bincode::serde::decode_from_slice(rest, config()).map_err(|e| {
                    bad(format!(
                        "trailing bytes after the state that are not mesh histories: {e}"
                    ))
                })?;
            if used != rest.len() {
                return Err(bad("trailing bytes after the mesh histories".into()));
            }
            body.state.mesh_shear = mesh;
        }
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
        let n = body.state.pos.len();
        let consistent = [
            body.state.vel.len(),
            body.state.omega.len(),
            body.state.force.len(),
            body.state.torque.len(),
            body.state.radius.len(),
            body.state.mass.len(),
            body.state.id.len(),
            body.state.alive.len(),
        ]
        .iter()
        .all(|&l| l == n)
            && body.state.wall_on.len() == crate::run::WALLS
            && body.state.wall_motion.len() == crate::run::WALLS
            // the soft-sphere engine's own parts (rapier's state leaves them empty)
            && (rapier
                || (body.state.wall_shear.len() == crate::run::WALLS * n
                    && body.state.list.start.len() == n + 1));
        if !consistent {
            return Err(bad("array lengths disagree".into()));
        }
        if !rapier {
            body.state
                .list
                .check(n)
                .map_err(|e| bad(format!("the Verlet list: {e}")))?;
        }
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
