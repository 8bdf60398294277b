//! The checkpoint file: the whole state of a run (scenario, engine state with the Verlet list and
//! every contact history, the driver's state) in one binary file, so that a resumed run
//! continues bitwise identically to an uninterrupted one. The file starts with a magic line and
//! a format version; the body is bincode (serde), chosen over a hand-written format because it
//! round-trips every f64 exactly and follows the state's types as they change. A run with mesh
//! walls appends the grains' histories with the triangles (bincode too) after the body, so that
//! the files of runs without meshes keep their format. A rapier run's file has its own magic
//! line and rapier's whole world after the body (rapier's serde snapshot, bincode too).
//!
//! This module knows the layout only: the driver's state and rapier's world are type parameters,
//! which the run ([`crate::run`]: `Simulation::save_checkpoint`, `Simulation::resume`) fills in.

use std::io::{Read, Write};
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::backend::{State, WALLS};
use crate::error::DemError;
use crate::physics::mesh::MeshShear;

const MAGIC: &[u8; 16] = b"silo-dem ckpt v2";
/// A rapier run's checkpoint: the same body, then rapier's world.
const MAGIC_RAPIER: &[u8; 16] = b"silo-dem rapr v1";

/// Which engine's checkpoint a file is (its magic line).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// the soft-sphere engine's: the body, then the mesh histories if the run has meshes
    SoftSphere,
    /// rapier's: the body, then rapier's world
    Rapier,
}

/// The body of a checkpoint: the scenario (TOML), the engine's state and the driver's state
/// `D`.
#[derive(Serialize, Deserialize)]
pub(crate) struct Body<D> {
    pub(crate) scenario: String,
    pub(crate) state: State,
    pub(crate) driver: D,
}

/// Encodes what an engine appends after the body (the soft-sphere engine's mesh histories,
/// [`State::mesh_shear`], or rapier's world), as the body is encoded.
pub(crate) fn encode_tail<T: Serialize + ?Sized>(tail: &T) -> Result<Vec<u8>, String> {
    bincode::serde::encode_to_vec(tail, config()).map_err(|e| e.to_string())
}

fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// Writes a checkpoint of `kind` with `body` and `tail` (the engine's part after the body,
/// already encoded: [`encode_tail`]) to `path` (through a temporary file
/// renamed into place, so that an interrupted write never destroys the previous checkpoint).
pub(crate) fn write<D: Serialize>(
    path: &Path,
    kind: Kind,
    body: &Body<D>,
    tail: &[u8],
) -> Result<(), DemError> {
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
    let magic = match kind {
        Kind::SoftSphere => MAGIC,
        Kind::Rapier => MAGIC_RAPIER,
    };
    let bytes = encoded(bincode::serde::encode_to_vec(body, config()))?;
    let tmp = path.with_extension("tmp");
    {
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(magic).map_err(io)?;
        f.write_all(&bytes).map_err(io)?;
        f.write_all(tail).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    std::fs::rename(&tmp, path).map_err(io)
}

/// The error of a checkpoint `path` that cannot be resumed, saying why.
pub(crate) fn bad(path: &Path, message: String) -> DemError {
    DemError::Checkpoint {
        path: path.display().to_string(),
        message,
    }
}

/// Reads the checkpoint at `path`: its kind, its body (with the mesh histories of a
/// soft-sphere run put into the state) and a rapier run's world.
pub(crate) fn read<D: DeserializeOwned, W: DeserializeOwned>(
    path: &Path,
) -> Result<(Kind, Body<D>, Option<W>), DemError> {
    let name = path.display().to_string();
    let bad = |message: String| bad(path, message);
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
    let (mut body, used): (Body<D>, usize) =
        bincode::serde::decode_from_slice(&bytes[MAGIC.len()..], config())
            .map_err(|e| bad(format!("corrupt or truncated: {e}")))?;
    let rest = &bytes[MAGIC.len() + used..];
    let mut world = None;
    if rapier {
        let (w, used): (W, usize) = bincode::serde::decode_from_slice(rest, config())
            .map_err(|e| bad(format!("corrupt or truncated rapier world: {e}")))?;
        if used != rest.len() {
            return Err(bad("trailing bytes after the rapier world".into()));
        }
        world = Some(w);
    } else if !rest.is_empty() {
        let (mesh, used): (Vec<Vec<MeshShear>>, usize) =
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
    let kind = if rapier {
        Kind::Rapier
    } else {
        Kind::SoftSphere
    };
    Ok((kind, body, world))
}

/// Checks that the arrays of a checkpoint's `state` agree with each other and with the walls
/// of a run, and (a soft-sphere run's) that its Verlet list fits its grains.
pub(crate) fn check(path: &Path, kind: Kind, state: &State) -> Result<(), DemError> {
    let rapier = kind == Kind::Rapier;
    let n = state.pos.len();
    let consistent = [
        state.vel.len(),
        state.omega.len(),
        state.force.len(),
        state.torque.len(),
        state.radius.len(),
        state.mass.len(),
        state.id.len(),
        state.alive.len(),
    ]
    .iter()
    .all(|&l| l == n)
        && state.wall_on.len() == WALLS
        && state.wall_motion.len() == WALLS
        // the soft-sphere engine's own parts (rapier's state leaves them empty)
        && (rapier
            || (state.wall_shear.len() == WALLS * n && state.list.start.len() == n + 1));
    if !consistent {
        return Err(bad(path, "array lengths disagree".into()));
    }
    if !rapier {
        state
            .list
            .check(n)
            .map_err(|e| bad(path, format!("the Verlet list: {e}")))?;
    }
    Ok(())
}
