//! VTK particle snapshots for ParaView: one XML PolyData file (`.vtp`) per snapshot, with the
//! grains as points carrying diameter, velocity, angular velocity and id, and a `.pvd` collection
//! that indexes them by time. Written by hand: the XML is a few lines and no VTK crate adds
//! anything we need.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::engine::State;
use crate::error::DemError;

fn io(path: &Path, e: std::io::Error) -> DemError {
    DemError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// The `.vtp` text of the grains still in the simulation.
pub fn polydata(state: &State) -> String {
    let alive: Vec<usize> = (0..state.pos.len()).filter(|&i| state.alive[i]).collect();
    let n = alive.len();
    let mut s = String::with_capacity(200 + n * 160);
    s.push_str("<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"0.1\" byte_order=\"LittleEndian\">\n<PolyData>\n");
    let _ = writeln!(
        s,
        "<Piece NumberOfPoints=\"{n}\" NumberOfVerts=\"{n}\" NumberOfLines=\"0\" NumberOfStrips=\"0\" NumberOfPolys=\"0\">"
    );
    s.push_str(
        "<Points>\n<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\">\n",
    );
    for &i in &alive {
        let p = state.pos[i];
        let _ = writeln!(s, "{:e} {:e} {:e}", p.x, p.y, p.z);
    }
    s.push_str("</DataArray>\n</Points>\n<Verts>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n");
    for k in 0..n {
        let _ = write!(s, "{k} ");
    }
    s.push_str("\n</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n");
    for k in 1..=n {
        let _ = write!(s, "{k} ");
    }
    s.push_str("\n</DataArray>\n</Verts>\n<PointData Scalars=\"diameter\" Vectors=\"velocity\">\n");
    s.push_str("<DataArray type=\"Float64\" Name=\"diameter\" format=\"ascii\">\n");
    for &i in &alive {
        let _ = write!(s, "{:e} ", 2.0 * state.radius[i]);
    }
    s.push_str("\n</DataArray>\n<DataArray type=\"Int64\" Name=\"id\" format=\"ascii\">\n");
    for &i in &alive {
        let _ = write!(s, "{} ", state.id[i]);
    }
    for (name, v) in [("velocity", &state.vel), ("angular_velocity", &state.omega)] {
        let _ = write!(
            s,
            "\n</DataArray>\n<DataArray type=\"Float64\" Name=\"{name}\" NumberOfComponents=\"3\" format=\"ascii\">\n"
        );
        for &i in &alive {
            let _ = writeln!(s, "{:e} {:e} {:e}", v[i].x, v[i].y, v[i].z);
        }
    }
    s.push_str("</DataArray>\n</PointData>\n</Piece>\n</PolyData>\n</VTKFile>\n");
    s
}

/// A series of snapshots in a folder: `<stem>_NNNNN.vtp` and `<stem>.pvd`, rewritten after each
/// snapshot so that the collection is valid even if the run stops.
#[derive(Debug, Clone)]
pub struct SnapshotSeries {
    dir: PathBuf,
    stem: String,
    entries: Vec<(f64, String)>,
}

impl SnapshotSeries {
    /// A new, empty series.
    pub fn new(dir: impl Into<PathBuf>, stem: &str) -> Self {
        Self {
            dir: dir.into(),
            stem: stem.to_string(),
            entries: Vec::new(),
        }
    }

    /// Writes a snapshot of `state` at time `t` [s] and updates the collection.
    pub fn write(&mut self, t: f64, state: &State) -> Result<PathBuf, DemError> {
        let file = format!("{}_{:05}.vtp", self.stem, self.entries.len());
        let path = self.dir.join(&file);
        std::fs::write(&path, polydata(state)).map_err(|e| io(&path, e))?;
        self.entries.push((t, file));
        let mut pvd = String::from(
            "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\">\n<Collection>\n",
        );
        for (t, f) in &self.entries {
            let _ = writeln!(
                pvd,
                "<DataSet timestep=\"{t}\" group=\"\" part=\"0\" file=\"{f}\"/>"
            );
        }
        pvd.push_str("</Collection>\n</VTKFile>\n");
        let pvd_path = self.dir.join(format!("{}.pvd", self.stem));
        std::fs::write(&pvd_path, pvd).map_err(|e| io(&pvd_path, e))?;
        Ok(path)
    }
}
