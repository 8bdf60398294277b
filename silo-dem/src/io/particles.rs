//! Particle files: CSV `id,x,y,z,d` (metres), one grain per line after the header, as
//! `bench/silo-mini/init_particles.csv`. Every malformed line is refused with its line
//! number and what is wrong with it.

use std::path::Path;

use nalgebra::Vector3;

pub use crate::error::ParticleFileError;

/// A grain as a particle file gives it: at rest, at a position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialGrain {
    /// identifier from the file
    pub id: u64,
    /// centre \[m\]
    pub position: Vector3<f64>,
    /// diameter \[m\]
    pub diameter: f64,
}

/// Reads a particle file. The header must be `id,x,y,z,d`; ids must be unique; diameters finite
/// and positive; coordinates finite.
pub fn read_particle_file(path: impl AsRef<Path>) -> Result<Vec<InitialGrain>, ParticleFileError> {
    let path = path.as_ref();
    let name = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| ParticleFileError::Io {
        path: name.clone(),
        message: e.to_string(),
    })?;
    read_particles(file, &name)
}

/// Reads particles from any reader (`name` labels the errors).
pub fn read_particles(
    reader: impl std::io::Read,
    name: &str,
) -> Result<Vec<InitialGrain>, ParticleFileError> {
    let line_err = |line: u64, message: String| ParticleFileError::Line {
        path: name.to_string(),
        line,
        message,
    };
    let mut r = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(reader);
    let header = r.headers().map_err(|e| line_err(1, e.to_string()))?.clone();
    let expected = ["id", "x", "y", "z", "d"];
    if header.iter().collect::<Vec<_>>() != expected {
        return Err(line_err(
            1,
            format!(
                "header must be `id,x,y,z,d`, found `{}`",
                header.iter().collect::<Vec<_>>().join(",")
            ),
        ));
    }
    let mut grains = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for (k, rec) in r.records().enumerate() {
        let line = k as u64 + 2;
        let rec = rec.map_err(|e| line_err(line, e.to_string()))?;
        if rec.len() != 5 {
            return Err(line_err(line, format!("{} fields, expected 5", rec.len())));
        }
        let id: u64 = rec[0].parse().map_err(|_| {
            line_err(
                line,
                format!("id `{}` is not a non-negative integer", &rec[0]),
            )
        })?;
        let mut v = [0.0; 4];
        for (j, field) in ["x", "y", "z", "d"].iter().enumerate() {
            let text = &rec[j + 1];
            v[j] = text
                .parse()
                .ok()
                .filter(|x: &f64| x.is_finite())
                .ok_or_else(|| {
                    line_err(line, format!("{field} `{text}` is not a finite number"))
                })?;
        }
        if v[3] <= 0.0 {
            return Err(line_err(line, format!("d = {} must be > 0", v[3])));
        }
        if !seen.insert(id) {
            return Err(line_err(line, format!("id {id} appears twice")));
        }
        grains.push(InitialGrain {
            id,
            position: Vector3::new(v[0], v[1], v[2]),
            diameter: v[3],
        });
    }
    if grains.is_empty() {
        return Err(line_err(1, "no grains in the file".to_string()));
    }
    Ok(grains)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<Vec<InitialGrain>, ParticleFileError> {
        read_particles(text.as_bytes(), "test.csv")
    }

    #[test]
    fn reads_grains() {
        let g = read("id,x,y,z,d\n1,0.0,0.001,0.002,0.002\n2, -1e-3 ,0,0.005,2e-3\n").unwrap();
        assert_eq!(g.len(), 2);
        assert_eq!(g[1].position, Vector3::new(-1e-3, 0.0, 0.005));
        assert_eq!(g[1].diameter, 0.002);
    }

    #[test]
    fn malformed_lines_are_named() {
        let cases = [
            ("id,x,y,z\n1,0,0,0\n", "line 1"),
            (
                "id,x,y,z,d\n1,0,0,0,0.002\n1,0,0,1,0.002\n",
                "line 3: id 1 appears twice",
            ),
            ("id,x,y,z,d\n1,0,nan,0,0.002\n", "line 2: y `nan`"),
            ("id,x,y,z,d\n1,0,0,0,-0.002\n", "line 2: d = -0.002"),
            ("id,x,y,z,d\n1,0,0,0\n", "line 2"),
            ("id,x,y,z,d\nx1,0,0,0,0.002\n", "id `x1`"),
            ("id,x,y,z,d\n", "no grains"),
        ];
        for (text, expect) in cases {
            let e = read(text).unwrap_err().to_string();
            assert!(e.contains(expect), "{e} should contain {expect}");
        }
    }
}
