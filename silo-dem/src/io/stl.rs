//! STL files, ASCII and binary: read and checked into facets ([`parse_stl`], then
//! [`TriMesh::read_stl`] welds them into a mesh) and written from a mesh
//! ([`TriMesh::write_stl`]). Every refusal names the file and, where there is one, the triangle.
//!
//! The STL reader is written here rather than taken from a crate: the checks this crate needs
//! (the triangle index and what is wrong with it, the binary header's count against the file's
//! size) are most of the reader, and the format is a few lines.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Vector3;

use crate::physics::mesh::{Facet, MeshError, TriMesh};

/// The STL side of a mesh.
impl TriMesh {
    /// Reads an STL file, ASCII or binary (a file whose size is exactly 84 + 50 n bytes for the
    /// count n in its header is binary, else one starting with `solid` is ASCII).
    pub fn read_stl(path: impl AsRef<Path>) -> Result<TriMesh, MeshError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| MeshError::Io {
            path: name.clone(),
            message: e.to_string(),
        })?;
        let facets = parse_stl(&name, &bytes)?;
        Self::from_facets(&name, &facets)
    }

    /// ASCII STL text of the mesh (full f64 precision: it reads back to the same vertices).
    pub fn to_ascii_stl(&self, solid: &str) -> String {
        let mut s = String::with_capacity(80 + 260 * self.len());
        let _ = writeln!(s, "solid {solid}");
        for t in 0..self.len() {
            let n = self.normal(t);
            let _ = writeln!(
                s,
                "  facet normal {:e} {:e} {:e}\n    outer loop",
                n.x, n.y, n.z
            );
            for v in self.facet(t) {
                let _ = writeln!(s, "      vertex {:e} {:e} {:e}", v.x, v.y, v.z);
            }
            s.push_str("    endloop\n  endfacet\n");
        }
        let _ = writeln!(s, "endsolid {solid}");
        s
    }

    /// Binary STL bytes of the mesh (coordinates rounded to f32, as the format stores them).
    pub fn to_binary_stl(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(84 + 50 * self.len());
        let mut header = [b' '; 80];
        let tag = b"binary STL written by silo-dem";
        header[..tag.len()].copy_from_slice(tag);
        b.extend_from_slice(&header);
        b.extend_from_slice(&(self.len() as u32).to_le_bytes());
        for t in 0..self.len() {
            let n = self.normal(t);
            for v in std::iter::once(n).chain(self.facet(t)) {
                for x in v.iter() {
                    b.extend_from_slice(&(*x as f32).to_le_bytes());
                }
            }
            b.extend_from_slice(&[0, 0]);
        }
        b
    }

    /// Writes the mesh as ASCII STL to `path`.
    pub fn write_stl(&self, path: impl AsRef<Path>) -> Result<(), MeshError> {
        let path = path.as_ref();
        let solid = path
            .file_stem()
            .map_or("mesh".into(), |s| s.to_string_lossy().replace(' ', "_"));
        std::fs::write(path, self.to_ascii_stl(&solid)).map_err(|e| MeshError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }
}

/// Parses STL bytes (ASCII or binary) into facets; `name` names the file in errors.
pub fn parse_stl(name: &str, bytes: &[u8]) -> Result<Vec<Facet>, MeshError> {
    let format = |message: String| MeshError::Format {
        path: name.to_string(),
        message,
    };
    let binary_count = (bytes.len() >= 84)
        .then(|| u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize);
    if let Some(n) = binary_count
        && 84 + 50 * n as u64 == bytes.len() as u64
    {
        return Ok(parse_binary(bytes, n));
    }
    let text_start = bytes
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(bytes.len());
    if bytes[text_start..].starts_with(b"solid") {
        let text = std::str::from_utf8(bytes)
            .map_err(|e| format(format!("an ASCII STL file that is not text: {e}")))?;
        return parse_ascii(name, text);
    }
    match binary_count {
        None => Err(format(format!(
            "{} bytes: too short for a binary STL header (84 bytes) and not ASCII STL (no `solid`)",
            bytes.len()
        ))),
        Some(n) => {
            let expected = 84 + 50 * n as u64;
            let have = (bytes.len() as u64 - 84) / 50;
            let message = if (bytes.len() as u64) < expected {
                format!(
                    "binary STL header counts {n} triangles ({expected} bytes) but the file has {} bytes: it ends inside triangle {have} (counting from 0)",
                    bytes.len()
                )
            } else {
                format!(
                    "binary STL header counts {n} triangles ({expected} bytes) but the file has {} bytes (room for {have} triangles)",
                    bytes.len()
                )
            };
            Err(format(message))
        }
    }
}

fn parse_binary(bytes: &[u8], n: usize) -> Vec<Facet> {
    let f = |o: usize| f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
    (0..n)
        .map(|t| {
            let base = 84 + 50 * t + 12; // after the stored normal
            [0, 1, 2].map(|k| {
                let o = base + 12 * k;
                Vector3::new(f(o) as f64, f(o + 4) as f64, f(o + 8) as f64)
            })
        })
        .collect()
}

/// The tokens of an ASCII STL file with their line numbers.
struct Ascii<'a> {
    name: &'a str,
    tokens: Vec<(usize, &'a str)>,
    pos: usize,
    last_line: usize,
}

impl<'a> Ascii<'a> {
    fn error(&self, line: usize, message: String) -> MeshError {
        MeshError::Format {
            path: self.name.to_string(),
            message: format!("line {line}: {message}"),
        }
    }

    /// Consumes the keyword `want` of triangle `t`.
    fn expect(&mut self, t: usize, want: &str) -> Result<(), MeshError> {
        match self.tokens.get(self.pos) {
            Some(&(_, w)) if w == want => {
                self.pos += 1;
                Ok(())
            }
            Some(&(l, w)) => Err(self.error(
                l,
                format!("triangle {t} (counting from 0): expected `{want}`, found `{w}`"),
            )),
            None => Err(self.error(
                self.last_line,
                format!("triangle {t} (counting from 0): the file ends before `{want}`"),
            )),
        }
    }

    /// Consumes three numbers of triangle `t`'s `what`.
    fn vector(&mut self, t: usize, what: &str) -> Result<Vector3<f64>, MeshError> {
        let mut v = [0.0; 3];
        for x in v.iter_mut() {
            let Some(&(l, w)) = self.tokens.get(self.pos) else {
                return Err(self.error(
                    self.last_line,
                    format!("triangle {t} (counting from 0): the file ends inside its {what}"),
                ));
            };
            *x = w.parse::<f64>().map_err(|_| {
                self.error(
                    l,
                    format!("triangle {t} (counting from 0): `{w}` in its {what} is not a number"),
                )
            })?;
            self.pos += 1;
        }
        Ok(Vector3::from(v))
    }

    fn peek(&self) -> Option<(usize, &'a str)> {
        self.tokens.get(self.pos).copied()
    }
}

fn parse_ascii(name: &str, text: &str) -> Result<Vec<Facet>, MeshError> {
    let tokens: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .flat_map(|(l, line)| line.split_whitespace().map(move |w| (l + 1, w)))
        .collect();
    let mut p = Ascii {
        name,
        last_line: text.lines().count().max(1),
        pos: 0,
        tokens,
    };
    // `solid [name]`: the name runs to the end of its line
    let first_line = p.tokens[0].0;
    while p.peek().is_some_and(|(l, _)| l == first_line) {
        p.pos += 1;
    }
    let mut facets = Vec::new();
    loop {
        let t = facets.len();
        match p.peek() {
            None => {
                return Err(p.error(
                    p.last_line,
                    format!("the file ends after {t} triangles without `endsolid`"),
                ));
            }
            Some((_, "endsolid")) => break,
            Some((_, "facet")) => {}
            Some((line, other)) => {
                return Err(p.error(
                    line,
                    format!("expected `facet` or `endsolid` for triangle {t}, found `{other}`"),
                ));
            }
        }
        p.expect(t, "facet")?;
        p.expect(t, "normal")?;
        p.vector(t, "normal")?;
        p.expect(t, "outer")?;
        p.expect(t, "loop")?;
        let mut vertices = Vec::with_capacity(3);
        while let Some((_, "vertex")) = p.peek() {
            p.pos += 1;
            vertices.push(p.vector(t, "vertex")?);
        }
        if vertices.len() != 3 {
            return Err(MeshError::Triangle {
                path: name.to_string(),
                index: t,
                message: format!("{} vertices, a triangle has 3", vertices.len()),
            });
        }
        p.expect(t, "endloop")?;
        p.expect(t, "endfacet")?;
        facets.push([vertices[0], vertices[1], vertices[2]]);
    }
    Ok(facets)
}
