//! Walls made of triangles: the triangles (of an STL file, or generated) checked and welded
//! into a mesh with its edge and vertex adjacency, a cell grid over the triangles for the near
//! search, and the contact of a sphere with the mesh.
//!
//! A sphere's contacts with a mesh are the local minima of its distance to the mesh surface, so
//! that a face, an edge or a vertex shared by several triangles is counted once:
//! * each triangle's closest point to the centre is classified as in its face, on one of its
//!   edges or at one of its vertices (the Voronoi regions of the triangle);
//! * a face point is a contact of its own;
//! * an edge or vertex point is counted only by the feature's *owner* (the lowest-index triangle
//!   sharing it), and only if every triangle sharing the feature classifies the centre at that
//!   same feature; otherwise one of them has a closer point and counts that instead.
//!
//! The edge parameter and the classification of each triangle are computed by one function from
//! shared, precomputed data, so that two triangles never disagree about a shared edge by a
//! rounding error. On a flat mesh a sphere crossing an edge feels exactly a plane's force; over a
//! convex edge it gets one edge contact, in a concave corner one contact per face.
//!
//! A faceted curved wall (a cylinder of flat strips) has concave edges between nearly coplanar
//! faces, where a sphere would touch both faces at almost the same depth: its contacts whose
//! normals differ by less than the mesh's coplanar angle are merged into the deepest one.
//!
//! The STL files such meshes are read from and written to are [`crate::io::stl`]'s.

use std::collections::HashMap;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a mesh cannot be used. Every variant names the file (or the mesh's name).
#[derive(Debug, Error)]
pub enum MeshError {
    /// The file cannot be read or written.
    #[error("mesh `{path}`: {message}")]
    Io {
        /// the file
        path: String,
        /// what failed
        message: String,
    },
    /// The file is not a valid STL file (its size, its header, its syntax).
    #[error("mesh `{path}`: {message}")]
    Format {
        /// the file
        path: String,
        /// what is wrong
        message: String,
    },
    /// A triangle of the file cannot be used (counted from 0, in file order).
    #[error("mesh `{path}`: triangle {index} (counting from 0): {message}")]
    Triangle {
        /// the file
        path: String,
        /// index of the triangle in the file
        index: usize,
        /// what is wrong
        message: String,
    },
}

/// A triangle as read from a file: three vertices \[m\].
pub type Facet = [Vector3<f64>; 3];

/// Which part of a triangle is closest to a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feature {
    /// the interior of the face
    Face,
    /// an edge (index into the mesh's edges)
    Edge(u32),
    /// a vertex (index into the mesh's vertices)
    Vertex(u32),
}

/// A sphere touching a mesh at one triangle's face, edge or vertex.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeshContact {
    /// the triangle that counts the contact (the face's, or the feature's owner)
    pub tri: u32,
    /// which part of it
    pub feature: Feature,
    /// overlap r - distance \[m\], > 0
    pub overlap: f64,
    /// unit normal from the mesh to the sphere centre
    pub normal: Vector3<f64>,
    /// the closest point of the mesh \[m\]
    pub point: Vector3<f64>,
}

/// The precomputed geometry of one triangle.
#[derive(Debug, Clone, Copy)]
struct TriGeom {
    /// unit normal (v1 - v0) x (v2 - v0), normalised
    n: Vector3<f64>,
    /// in-plane unit normal of each edge k (v_k to v_k+1), pointing into the triangle
    m: [Vector3<f64>; 3],
    /// area \[m^2\]
    area: f64,
}

/// A unique edge of the mesh, from its lower-index vertex `a` to the other.
#[derive(Debug, Clone, Copy)]
struct Edge {
    a: u32,
    /// unit direction from a to b
    dir: Vector3<f64>,
    /// length \[m\]
    len: f64,
}

/// Compressed lists: the items of entry k are `items[start[k]..start[k + 1]]`.
#[derive(Debug, Clone, Default)]
struct Csr {
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Csr {
    fn from_lists(lists: Vec<Vec<u32>>) -> Csr {
        let mut start = Vec::with_capacity(lists.len() + 1);
        let mut items = Vec::new();
        start.push(0);
        for l in lists {
            items.extend(l);
            start.push(items.len() as u32);
        }
        Csr { start, items }
    }

    #[inline]
    fn get(&self, k: usize) -> &[u32] {
        &self.items[self.start[k] as usize..self.start[k + 1] as usize]
    }
}

/// A uniform cell grid over the triangles' bounding boxes.
#[derive(Debug, Clone, Default)]
struct Grid {
    lo: Vector3<f64>,
    cell: f64,
    dims: [usize; 3],
    cells: Csr,
}

/// Most cells of a mesh's grid.
const MAX_CELLS: usize = 1 << 21;

impl Grid {
    fn build(vertices: &[Vector3<f64>], triangles: &[[u32; 3]], edges: &[Edge]) -> Grid {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for v in vertices {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
        let extent = hi - lo;
        let largest = extent.max().max(f64::MIN_POSITIVE);
        let mean_edge = edges.iter().map(|e| e.len).sum::<f64>() / edges.len().max(1) as f64;
        let mut cell = mean_edge.max(largest / 256.0);
        let dims = loop {
            let d = [0, 1, 2].map(|k| ((extent[k] / cell).floor() as usize + 1).max(1));
            if d[0] * d[1] * d[2] <= MAX_CELLS {
                break d;
            }
            cell *= 2.0;
        };
        let mut lists = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
        let g = Grid {
            lo,
            cell,
            dims,
            cells: Csr::default(),
        };
        for (t, tri) in triangles.iter().enumerate() {
            let mut a = vertices[tri[0] as usize];
            let mut b = a;
            for &v in &tri[1..] {
                a = a.inf(&vertices[v as usize]);
                b = b.sup(&vertices[v as usize]);
            }
            let (i0, i1) = (g.index(&a), g.index(&b));
            for x in i0[0]..=i1[0] {
                for y in i0[1]..=i1[1] {
                    for z in i0[2]..=i1[2] {
                        lists[(x * dims[1] + y) * dims[2] + z].push(t as u32);
                    }
                }
            }
        }
        Grid {
            cells: Csr::from_lists(lists),
            ..g
        }
    }

    /// The cell of `p`, clamped to the grid.
    fn index(&self, p: &Vector3<f64>) -> [usize; 3] {
        [0, 1, 2].map(|k| {
            let f = ((p[k] - self.lo[k]) / self.cell).floor();
            if f <= 0.0 {
                0
            } else {
                (f as usize).min(self.dims[k] - 1)
            }
        })
    }

    /// Appends to `out` every triangle whose cells meet the box `[lo, hi]` (with repeats).
    fn query(&self, lo: &Vector3<f64>, hi: &Vector3<f64>, out: &mut Vec<u32>) {
        let top = self.lo + Vector3::from([0, 1, 2].map(|k| self.dims[k] as f64 * self.cell));
        if (0..3).any(|k| hi[k] < self.lo[k] || lo[k] > top[k]) {
            return;
        }
        let (i0, i1) = (self.index(lo), self.index(hi));
        for x in i0[0]..=i1[0] {
            for y in i0[1]..=i1[1] {
                for z in i0[2]..=i1[2] {
                    out.extend_from_slice(
                        self.cells.get((x * self.dims[1] + y) * self.dims[2] + z),
                    );
                }
            }
        }
    }
}

/// A welded triangle mesh with its adjacency, ready for contacts.
#[derive(Debug, Clone)]
pub struct TriMesh {
    /// where the mesh came from (a file, or a generator's name)
    pub name: String,
    /// vertices \[m\]
    pub vertices: Vec<Vector3<f64>>,
    /// triangles as vertex indices, counter-clockwise around their normal
    pub triangles: Vec<[u32; 3]>,
    geom: Vec<TriGeom>,
    edges: Vec<Edge>,
    /// edge k of triangle t (from v_k to v_k+1)
    tri_edges: Vec<[u32; 3]>,
    edge_tris: Csr,
    vertex_tris: Csr,
    /// per triangle, the other triangles sharing a vertex with it, ascending
    neighbours: Csr,
    grid: Grid,
}

/// Relative distance within which two vertices of a file are the same vertex (of the mesh's
/// size).
const WELD: f64 = 1e-9;

/// Smallest height of a triangle relative to its longest edge.
const MIN_ASPECT: f64 = 1e-9;

impl TriMesh {
    /// Builds a mesh from triangles (vertices welded within 1e-9 of the mesh's size). Refuses a
    /// non-finite coordinate, a degenerate triangle and a repeated triangle, naming its index.
    pub fn from_facets(name: &str, facets: &[Facet]) -> Result<TriMesh, MeshError> {
        let bad = |index: usize, message: String| MeshError::Triangle {
            path: name.to_string(),
            index,
            message,
        };
        if facets.is_empty() {
            return Err(MeshError::Format {
                path: name.to_string(),
                message: "the mesh has no triangles".into(),
            });
        }
        for (t, f) in facets.iter().enumerate() {
            for (k, v) in f.iter().enumerate() {
                if !v.iter().all(|x| x.is_finite()) {
                    return Err(bad(
                        t,
                        format!("vertex {k} = ({}, {}, {}) is not finite", v.x, v.y, v.z),
                    ));
                }
            }
            let longest = (0..3)
                .map(|k| (f[(k + 1) % 3] - f[k]).norm())
                .fold(0.0, f64::max);
            let twice_area = (f[1] - f[0]).cross(&(f[2] - f[0])).norm();
            if longest == 0.0 || twice_area / longest < MIN_ASPECT * longest {
                return Err(bad(
                    t,
                    format!(
                        "degenerate: area {:.3e} m^2 with longest edge {longest:.3e} m (its vertices are repeated or in a line)",
                        0.5 * twice_area
                    ),
                ));
            }
        }
        // weld: vertices within `tol` of each other are one, found through a hash grid
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for v in facets.iter().flatten() {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
        let tol = WELD * (hi - lo).norm().max(f64::MIN_POSITIVE);
        let key = |v: &Vector3<f64>| {
            let q = (v - lo) / tol;
            (q.x.floor() as i64, q.y.floor() as i64, q.z.floor() as i64)
        };
        let mut cells: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
        let mut vertices: Vec<Vector3<f64>> = Vec::new();
        let mut triangles = Vec::with_capacity(facets.len());
        for f in facets {
            let mut tri = [0u32; 3];
            for (k, v) in f.iter().enumerate() {
                let (x, y, z) = key(v);
                let mut found = None;
                'search: for dx in -1..=1 {
                    for dy in -1..=1 {
                        for dz in -1..=1 {
                            if let Some(list) = cells.get(&(x + dx, y + dy, z + dz)) {
                                for &i in list {
                                    if (vertices[i as usize] - v).norm() <= tol {
                                        found = Some(i);
                                        break 'search;
                                    }
                                }
                            }
                        }
                    }
                }
                tri[k] = found.unwrap_or_else(|| {
                    let i = vertices.len() as u32;
                    vertices.push(*v);
                    cells.entry((x, y, z)).or_default().push(i);
                    i
                });
            }
            triangles.push(tri);
        }
        for (t, tri) in triangles.iter().enumerate() {
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
                return Err(bad(
                    t,
                    "degenerate: two of its vertices are one after welding".into(),
                ));
            }
        }
        let mut seen: HashMap<[u32; 3], usize> = HashMap::new();
        for (t, tri) in triangles.iter().enumerate() {
            let mut s = *tri;
            s.sort_unstable();
            if let Some(&first) = seen.get(&s) {
                return Err(bad(t, format!("repeats triangle {first}")));
            }
            seen.insert(s, t);
        }
        Ok(Self::assemble(name.to_string(), vertices, triangles))
    }

    /// The adjacency, the per-triangle geometry and the grid of welded triangles.
    fn assemble(name: String, vertices: Vec<Vector3<f64>>, triangles: Vec<[u32; 3]>) -> TriMesh {
        let nv = vertices.len();
        let mut edge_of: HashMap<(u32, u32), u32> = HashMap::new();
        let mut edges: Vec<Edge> = Vec::new();
        let mut edge_lists: Vec<Vec<u32>> = Vec::new();
        let mut tri_edges = Vec::with_capacity(triangles.len());
        let mut vertex_lists: Vec<Vec<u32>> = vec![Vec::new(); nv];
        let mut geom = Vec::with_capacity(triangles.len());
        for (t, tri) in triangles.iter().enumerate() {
            let p = tri.map(|i| vertices[i as usize]);
            let c = (p[1] - p[0]).cross(&(p[2] - p[0]));
            let n = c.normalize();
            let mut m = [Vector3::zeros(); 3];
            let mut te = [0u32; 3];
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                m[k] = n.cross(&(p[(k + 1) % 3] - p[k])).normalize();
                let (a, b) = (a.min(b), a.max(b));
                let id = *edge_of.entry((a, b)).or_insert_with(|| {
                    let d = vertices[b as usize] - vertices[a as usize];
                    let len = d.norm();
                    edges.push(Edge {
                        a,
                        dir: d / len,
                        len,
                    });
                    edge_lists.push(Vec::new());
                    (edges.len() - 1) as u32
                });
                edge_lists[id as usize].push(t as u32);
                te[k] = id;
                vertex_lists[tri[k] as usize].push(t as u32);
            }
            tri_edges.push(te);
            geom.push(TriGeom {
                n,
                m,
                area: 0.5 * c.norm(),
            });
        }
        let neighbours = (0..triangles.len())
            .map(|t| {
                let mut l: Vec<u32> = triangles[t]
                    .iter()
                    .flat_map(|&v| vertex_lists[v as usize].iter().copied())
                    .filter(|&s| s != t as u32)
                    .collect();
                l.sort_unstable();
                l.dedup();
                l
            })
            .collect();
        let grid = Grid::build(&vertices, &triangles, &edges);
        TriMesh {
            name,
            vertices,
            triangles,
            geom,
            edges,
            tri_edges,
            edge_tris: Csr::from_lists(edge_lists),
            vertex_tris: Csr::from_lists(vertex_lists),
            neighbours: Csr::from_lists(neighbours),
            grid,
        }
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Whether the mesh has no triangles (never, for a mesh that was built).
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// The three vertices of triangle `t` \[m\].
    pub fn facet(&self, t: usize) -> Facet {
        self.triangles[t].map(|i| self.vertices[i as usize])
    }

    /// Unit normal of triangle `t` (counter-clockwise vertices) \[-\].
    pub fn normal(&self, t: usize) -> Vector3<f64> {
        self.geom[t].n
    }

    /// Area of triangle `t` \[m^2\].
    pub fn area(&self, t: usize) -> f64 {
        self.geom[t].area
    }

    /// Number of unique edges.
    pub fn edge_count(&self) -> usize {
        self.edges.len()
    }

    /// Edges used by one triangle only (the mesh's open boundary).
    pub fn boundary_edges(&self) -> usize {
        (0..self.edges.len())
            .filter(|&e| self.edge_tris.get(e).len() == 1)
            .count()
    }

    /// Whether triangles `a` and `b` share a vertex (or are one).
    pub fn adjacent(&self, a: u32, b: u32) -> bool {
        a == b || self.neighbours.get(a as usize).binary_search(&b).is_ok()
    }

    /// The closest point of triangle `t` to `c` and the part of the triangle it lies in.
    pub fn closest(&self, t: usize, c: &Vector3<f64>) -> (Feature, Vector3<f64>) {
        let tri = &self.triangles[t];
        let g = &self.geom[t];
        let te = &self.tri_edges[t];
        let mut s = [0.0f64; 3];
        let mut u = [0.0f64; 3];
        for k in 0..3 {
            let e = &self.edges[te[k] as usize];
            let d = c - self.vertices[e.a as usize];
            s[k] = d.dot(&g.m[k]);
            u[k] = d.dot(&e.dir);
        }
        if s[0] > 0.0 && s[1] > 0.0 && s[2] > 0.0 {
            let h = (c - self.vertices[tri[0] as usize]).dot(&g.n);
            return (Feature::Face, c - g.n * h);
        }
        for k in 0..3 {
            let e = &self.edges[te[k] as usize];
            if s[k] <= 0.0 && u[k] > 0.0 && u[k] < e.len {
                return (
                    Feature::Edge(te[k]),
                    self.vertices[e.a as usize] + e.dir * u[k],
                );
            }
        }
        // a vertex: on both of its edges the centre projects beyond it
        let beyond = |k: usize, v: u32| {
            let e = &self.edges[te[k] as usize];
            if e.a == v { u[k] <= 0.0 } else { u[k] >= e.len }
        };
        let mut best = (f64::INFINITY, tri[0]);
        for (j, &v) in tri.iter().enumerate() {
            if beyond(j, v) && beyond((j + 2) % 3, v) {
                return (Feature::Vertex(v), self.vertices[v as usize]);
            }
            let d2 = (c - self.vertices[v as usize]).norm_squared();
            if d2 < best.0 {
                best = (d2, v);
            }
        }
        // only reached through rounding at a region's border
        (Feature::Vertex(best.1), self.vertices[best.1 as usize])
    }

    /// Whether triangle `t`'s closest point to `c`, on its edge or vertex `f`, is the mesh's
    /// contact there: `t` is the lowest-index triangle sharing `f` and every other triangle
    /// sharing it has its closest point there too.
    fn counts(&self, t: usize, f: Feature, c: &Vector3<f64>) -> bool {
        let sharing = match f {
            Feature::Face => return true,
            Feature::Edge(e) => self.edge_tris.get(e as usize),
            Feature::Vertex(v) => self.vertex_tris.get(v as usize),
        };
        sharing[0] as usize == t
            && sharing[1..]
                .iter()
                .all(|&x| self.closest(x as usize, c).0 == f)
    }

    /// The contacts of a sphere (centre `c`, radius `r`, in the mesh's frame) with the candidate
    /// triangles `candidates` (ascending; every triangle within `r` of `c` must be among them),
    /// before merging: appended to `out` in ascending triangle order.
    pub fn contacts(
        &self,
        c: &Vector3<f64>,
        r: f64,
        candidates: &[u32],
        out: &mut impl Extend<MeshContact>,
    ) {
        for &t in candidates {
            if let Some(k) = self.contact_with(t as usize, c, r) {
                out.extend(std::iter::once(k));
            }
        }
    }

    /// The contact that triangle `t` counts, if any.
    #[inline]
    fn contact_with(&self, t: usize, c: &Vector3<f64>, r: f64) -> Option<MeshContact> {
        let (feature, point) = self.closest(t, c);
        if feature == Feature::Face {
            // as an analytic plane: the signed distance along the face normal
            let n = self.geom[t].n;
            let h = (c - self.vertices[self.triangles[t][0] as usize]).dot(&n);
            let dist = h.abs();
            return (dist < r && dist > 0.0).then(|| MeshContact {
                tri: t as u32,
                feature,
                overlap: r - dist,
                normal: if h > 0.0 { n } else { -n },
                point,
            });
        }
        let d = c - point;
        let d2 = d.norm_squared();
        if d2 >= r * r || d2 == 0.0 || !self.counts(t, feature, c) {
            return None;
        }
        let dist = d2.sqrt();
        Some(MeshContact {
            tri: t as u32,
            feature,
            overlap: r - dist,
            normal: d / dist,
            point,
        })
    }

    /// Appends to `out` (cleared first) the triangles within `reach` of `c`, ascending.
    pub fn near(&self, c: &Vector3<f64>, reach: f64, out: &mut Vec<u32>) {
        out.clear();
        let h = Vector3::repeat(reach);
        self.grid.query(&(c - h), &(c + h), out);
        out.sort_unstable();
        out.dedup();
        out.retain(|&t| (self.closest(t as usize, c).1 - c).norm_squared() < reach * reach);
    }

    /// The mesh moved by `shift` \[m\].
    pub fn translated(&self, shift: &Vector3<f64>) -> TriMesh {
        let vertices = self.vertices.iter().map(|v| v + shift).collect();
        Self::assemble(self.name.clone(), vertices, self.triangles.clone())
    }

    /// The mesh's triangles with their orientation reversed (normals flipped).
    pub fn flipped(&self) -> TriMesh {
        let triangles = self.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect();
        Self::assemble(self.name.clone(), self.vertices.clone(), triangles)
    }

    /// The triangles as facets.
    pub fn facets(&self) -> Vec<Facet> {
        (0..self.len()).map(|t| self.facet(t)).collect()
    }
}

/// The inner face of a vertical cylinder on the z axis, from z = 0 to `height`, as `segments`
/// flat strips around (each split into `layers` rows of two triangles): the strips' faces lie at
/// exactly `radius` (the vertices at radius / cos(pi / segments)), their normals point to the
/// axis. As the silo-mini reference's `cylinder.stl` (96 segments, 32 layers).
pub fn cylinder(radius: f64, height: f64, segments: usize, layers: usize) -> TriMesh {
    let segments = segments.max(3);
    let layers = layers.max(1);
    let rv = radius / (std::f64::consts::PI / segments as f64).cos();
    let mut vertices = Vec::with_capacity(segments * (layers + 1));
    for k in 0..=layers {
        let z = height * k as f64 / layers as f64;
        for i in 0..segments {
            let a = std::f64::consts::TAU * i as f64 / segments as f64;
            vertices.push(Vector3::new(rv * a.cos(), rv * a.sin(), z));
        }
    }
    let id = |k: usize, i: usize| (k * segments + i % segments) as u32;
    let mut triangles = Vec::with_capacity(2 * segments * layers);
    for k in 0..layers {
        for i in 0..segments {
            let (a, b, c, e) = (id(k, i), id(k, i + 1), id(k + 1, i + 1), id(k + 1, i));
            triangles.push([a, c, b]);
            triangles.push([a, e, c]);
        }
    }
    TriMesh::assemble(
        format!("cylinder(r = {radius} m, h = {height} m, {segments} x {layers})"),
        vertices,
        triangles,
    )
}

/// A flat annulus at height `z` between the radii `rings` (ascending: the first is the hole's,
/// the last the outer one), `segments` around, normals +z. As the silo-mini reference's
/// `bottom_annulus.stl` (rings 7.5, 9.5, ..., 15.5 mm, 96 segments).
pub fn annulus(z: f64, rings: &[f64], segments: usize) -> TriMesh {
    let segments = segments.max(3);
    let mut vertices = Vec::with_capacity(segments * rings.len());
    for &r in rings {
        for i in 0..segments {
            let a = std::f64::consts::TAU * i as f64 / segments as f64;
            vertices.push(Vector3::new(r * a.cos(), r * a.sin(), z));
        }
    }
    let id = |k: usize, i: usize| (k * segments + i % segments) as u32;
    let mut triangles = Vec::new();
    for k in 0..rings.len().saturating_sub(1) {
        for i in 0..segments {
            let (p00, p01, p10, p11) = (id(k, i), id(k, i + 1), id(k + 1, i), id(k + 1, i + 1));
            triangles.push([p00, p10, p11]);
            triangles.push([p00, p11, p01]);
        }
    }
    TriMesh::assemble(
        format!(
            "annulus(z = {z} m, {} rings, {segments} segments)",
            rings.len()
        ),
        vertices,
        triangles,
    )
}

/// A rectangle `[x0, x1] x [y0, y1]` at height `z`, `nx` by `ny` cells of two triangles each,
/// normals +z (test meshes).
pub fn rectangle(x: (f64, f64), y: (f64, f64), z: f64, nx: usize, ny: usize) -> TriMesh {
    let (nx, ny) = (nx.max(1), ny.max(1));
    let mut vertices = Vec::new();
    for j in 0..=ny {
        for i in 0..=nx {
            vertices.push(Vector3::new(
                x.0 + (x.1 - x.0) * i as f64 / nx as f64,
                y.0 + (y.1 - y.0) * j as f64 / ny as f64,
                z,
            ));
        }
    }
    let id = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    let mut triangles = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    TriMesh::assemble(format!("rectangle({nx} x {ny})"), vertices, triangles)
}

/// A mesh as a wall of the engine: the triangles and the angle below which a grain's contacts
/// are one.
#[derive(Debug, Clone)]
pub struct MeshWall {
    /// the triangles
    pub mesh: TriMesh,
    /// cosine of the coplanar angle: contacts of one grain whose normals' dot product exceeds it
    /// are merged into the deepest \[-\]
    pub coplanar_cos: f64,
}

/// Most contacts one grain keeps with one mesh in a step (more are dropped, shallowest first).
pub const MAX_MESH_CONTACTS: usize = 16;

/// A grain's contacts with one mesh in a step (fixed capacity, no allocation).
#[derive(Debug, Clone, Copy)]
pub struct ContactSet {
    items: [Option<MeshContact>; MAX_MESH_CONTACTS],
    len: usize,
}

impl Default for ContactSet {
    fn default() -> Self {
        Self {
            items: [None; MAX_MESH_CONTACTS],
            len: 0,
        }
    }
}

impl Extend<MeshContact> for ContactSet {
    fn extend<I: IntoIterator<Item = MeshContact>>(&mut self, iter: I) {
        for c in iter {
            if self.len < MAX_MESH_CONTACTS {
                self.items[self.len] = Some(c);
                self.len += 1;
            } else {
                // full: replace the shallowest if this one is deeper
                let (k, shallow) =
                    self.iter()
                        .enumerate()
                        .fold((0, f64::INFINITY), |(bk, bo), (k, x)| {
                            if x.overlap < bo {
                                (k, x.overlap)
                            } else {
                                (bk, bo)
                            }
                        });
                if c.overlap > shallow {
                    self.items[k] = Some(c);
                }
            }
        }
    }
}

impl ContactSet {
    /// The contacts.
    pub fn iter(&self) -> impl Iterator<Item = &MeshContact> {
        self.items[..self.len].iter().flatten()
    }

    /// Number of contacts.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Contact `k`.
    pub fn get(&self, k: usize) -> &MeshContact {
        self.items[k].as_ref().expect("within len")
    }
}

impl MeshWall {
    /// A wall of `mesh` whose contacts within `coplanar_angle` \[rad\] of each other are one.
    pub fn new(mesh: TriMesh, coplanar_angle: f64) -> MeshWall {
        MeshWall {
            mesh,
            coplanar_cos: coplanar_angle.cos(),
        }
    }

    /// A grain's contacts with the wall (centre `c` and radius `r` in the mesh's frame): the
    /// mesh's contacts among `candidates`, the nearly coplanar ones merged into the deepest,
    /// in ascending triangle order.
    pub fn contacts(&self, c: &Vector3<f64>, r: f64, candidates: &[u32]) -> ContactSet {
        let mut all = ContactSet::default();
        self.mesh.contacts(c, r, candidates, &mut all);
        if all.len() <= 1 {
            return all;
        }
        // deepest first (ties: lower triangle), each kept unless a kept one is nearly parallel
        let mut order: [usize; MAX_MESH_CONTACTS] = std::array::from_fn(|k| k);
        let order = &mut order[..all.len()];
        order.sort_by(|&a, &b| {
            let (x, y) = (all.get(a), all.get(b));
            y.overlap.total_cmp(&x.overlap).then(x.tri.cmp(&y.tri))
        });
        let mut keep = [false; MAX_MESH_CONTACTS];
        for (k, &a) in order.iter().enumerate() {
            let na = all.get(a).normal;
            keep[a] = order[..k]
                .iter()
                .all(|&b| !keep[b] || na.dot(&all.get(b).normal) <= self.coplanar_cos);
        }
        let mut out = ContactSet::default();
        out.extend((0..all.len()).filter(|&k| keep[k]).map(|k| *all.get(k)));
        out
    }
}

/// A grain's tangential history with one triangle of a mesh wall.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeshShear {
    /// the triangle that counted the contact
    pub tri: u32,
    /// accumulated tangential displacement \[m\]
    pub shear: Vector3<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> TriMesh {
        // two triangles sharing the diagonal (0,0)-(1,1)
        rectangle((0.0, 1.0), (0.0, 1.0), 0.0, 1, 1)
    }

    #[test]
    fn adjacency_of_a_square() {
        let m = square();
        assert_eq!(m.len(), 2);
        assert_eq!(m.vertices.len(), 4);
        assert_eq!(m.edge_count(), 5);
        assert_eq!(m.boundary_edges(), 4);
        assert!(m.adjacent(0, 1));
        assert!((m.area(0) - 0.5).abs() < 1e-15 && (m.area(1) - 0.5).abs() < 1e-15);
        assert_eq!(m.normal(0), Vector3::z());
    }

    #[test]
    fn closest_point_regions() {
        let m = square();
        // over triangle 0 (below the diagonal)
        let (f, p) = m.closest(0, &Vector3::new(0.7, 0.2, 0.3));
        assert_eq!(f, Feature::Face);
        assert!((p - Vector3::new(0.7, 0.2, 0.0)).norm() < 1e-15);
        // over triangle 1: for triangle 0 its diagonal is the closest
        let (f, p) = m.closest(0, &Vector3::new(0.2, 0.7, 0.3));
        assert!(matches!(f, Feature::Edge(_)));
        assert!((p - Vector3::new(0.45, 0.45, 0.0)).norm() < 1e-15);
        // beyond a corner
        let (f, p) = m.closest(0, &Vector3::new(1.5, -0.5, 0.1));
        assert!(matches!(f, Feature::Vertex(_)));
        assert!((p - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn a_shared_edge_or_vertex_counts_once() {
        let m = square();
        let r = 0.4;
        // exactly over the diagonal: both triangles see the edge, one counts it
        let c = Vector3::new(0.5, 0.5, 0.3);
        let mut v: Vec<MeshContact> = Vec::new();
        m.contacts(&c, r, &[0, 1], &mut v);
        assert_eq!(v.len(), 1);
        assert!((v[0].overlap - 0.1).abs() < 1e-12);
        // just off it: the face of triangle 1 only
        let c = Vector3::new(0.5 - 1e-9, 0.5 + 1e-9, 0.3);
        let mut v: Vec<MeshContact> = Vec::new();
        m.contacts(&c, r, &[0, 1], &mut v);
        assert_eq!(v.len(), 1);
        assert_eq!((v[0].tri, v[0].feature), (1, Feature::Face));
        // a 4 x 4 grid: over an inner vertex, one contact
        let g = rectangle((0.0, 4.0), (0.0, 4.0), 0.0, 4, 4);
        let all: Vec<u32> = (0..g.len() as u32).collect();
        let mut v: Vec<MeshContact> = Vec::new();
        g.contacts(&Vector3::new(2.0, 2.0, 0.3), r, &all, &mut v);
        assert_eq!(v.len(), 1);
        assert!((v[0].normal - Vector3::z()).norm() < 1e-12);
        // the near search finds what touches
        let mut near = Vec::new();
        g.near(&Vector3::new(2.0, 2.0, 0.3), 0.5, &mut near);
        assert!(!near.is_empty());
        let mut w: Vec<MeshContact> = Vec::new();
        g.contacts(&Vector3::new(2.0, 2.0, 0.3), r, &near, &mut w);
        assert_eq!(v, w);
    }

    #[test]
    fn generated_walls_have_their_faces_where_asked() {
        let c = cylinder(0.015, 0.16, 96, 32);
        assert_eq!(c.len(), 2 * 96 * 32);
        for t in (0..c.len()).step_by(97) {
            let f = c.facet(t);
            let mid = (f[0] + f[1] + f[2]) / 3.0;
            let n = c.normal(t);
            // horizontal, inward, and the face's plane is at distance R_s from the axis
            assert!(n.z.abs() < 1e-15 && n.dot(&mid) < 0.0);
            for v in f {
                assert!((v.dot(&-n) - 0.015).abs() < 1e-15);
            }
        }
        let a = annulus(0.0, &[0.0075, 0.0095, 0.0115, 0.0135, 0.0155], 96);
        assert_eq!(a.len(), 768);
        assert!((0..a.len()).all(|t| a.normal(t) == Vector3::z()));
    }
}
