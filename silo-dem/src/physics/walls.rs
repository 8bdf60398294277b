//! Exact analytic wall shapes and their contact with a sphere: a plane (the shutter and the fill
//! plug), the inner face of a vertical cylinder, and a flat bottom plate with a centred circular
//! orifice, whose rim is a contact feature of its own. Each wall returns at most one contact per
//! sphere, at the closest point of the wall, so that face and edge are never counted twice.

use nalgebra::Vector3;

/// A sphere touching a wall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallContact {
    /// overlap delta = r - distance to the closest point of the wall \[m\], > 0
    pub overlap: f64,
    /// unit normal from the wall to the sphere centre
    pub normal: Vector3<f64>,
    /// the closest point of the wall \[m\]
    pub point: Vector3<f64>,
}

/// The analytic walls of a cylindrical silo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Wall {
    /// A one-sided infinite plane through `point` with unit `normal` pointing into the domain.
    Plane {
        /// a point of the plane \[m\]
        point: Vector3<f64>,
        /// unit normal into the domain
        normal: Vector3<f64>,
    },
    /// The inner face of an infinite vertical cylinder on the z axis.
    Cylinder {
        /// inner radius R_s \[m\]
        radius: f64,
    },
    /// A horizontal plate at height `z` spanning `orifice_radius <= rho <= outer_radius`,
    /// two-sided, with the orifice's circular rim as an edge.
    OrificePlate {
        /// height of the plate \[m\]
        z: f64,
        /// orifice radius D_o / 2 \[m\]
        orifice_radius: f64,
        /// outer radius of the plate \[m\] (at least the silo radius)
        outer_radius: f64,
    },
    /// The inner face of a cone on the z axis, radius `r_bottom` at z = 0 (the orifice) growing
    /// linearly to `r_top` at z = `height` (the cylinder); its two rims are edges.
    Cone {
        /// radius at the bottom (the orifice's) \[m\]
        r_bottom: f64,
        /// radius at the top (the silo's) \[m\]
        r_top: f64,
        /// height of the cone \[m\]
        height: f64,
    },
    /// A wall of triangles, `Setup::meshes[index]` of the engine (its contacts are the mesh's,
    /// several per grain: [`crate::physics::mesh`]); [`Wall::contact`] and [`Wall::near`] see nothing.
    Mesh {
        /// index of the mesh in the engine's setup
        index: usize,
    },
}

/// The closest point to `(rho, z)` on the segment from `a` to `b` in the meridian half-plane.
fn closest_on_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    let (ex, ez) = (b.0 - a.0, b.1 - a.1);
    let t = (((p.0 - a.0) * ex + (p.1 - a.1) * ez) / (ex * ex + ez * ez)).clamp(0.0, 1.0);
    (a.0 + t * ex, a.1 + t * ez)
}

/// The contact of a sphere (centre `c`, radius `r`) with a wall whose closest point is `point`.
fn point_contact(c: &Vector3<f64>, point: Vector3<f64>, r: f64) -> Option<WallContact> {
    let d = c - point;
    let dist = d.norm();
    (dist < r && dist > 0.0).then(|| WallContact {
        overlap: r - dist,
        normal: d / dist,
        point,
    })
}

impl Wall {
    /// Whether a sphere centre `c` lies within `reach` of the wall's surface (either side of a
    /// plane), so that the wall may touch the grain before the next list rebuild.
    pub fn near(&self, c: &Vector3<f64>, reach: f64) -> bool {
        match *self {
            Wall::Plane { point, normal } => (c - point).dot(&normal).abs() < reach,
            Wall::Mesh { .. } => false,
            _ => self.contact(c, reach).is_some(),
        }
    }

    /// The contact of a sphere (centre `c`, radius `r`) with the wall, if they overlap.
    #[inline(always)]
    pub fn contact(&self, c: &Vector3<f64>, r: f64) -> Option<WallContact> {
        match *self {
            Wall::Mesh { .. } => None,
            Wall::Plane { point, normal } => {
                let dist = (c - point).dot(&normal);
                // one-sided: a sphere whose centre is behind the plane has passed it
                (dist < r && dist > 0.0).then(|| WallContact {
                    overlap: r - dist,
                    normal,
                    point: c - normal * dist,
                })
            }
            Wall::Cylinder { radius } => {
                let rho = (c.x * c.x + c.y * c.y).sqrt();
                let gap = radius - rho;
                if gap >= r || rho == 0.0 {
                    return None;
                }
                let outward = Vector3::new(c.x / rho, c.y / rho, 0.0);
                Some(WallContact {
                    overlap: r - gap,
                    normal: -outward,
                    point: Vector3::new(outward.x * radius, outward.y * radius, c.z),
                })
            }
            Wall::OrificePlate {
                z,
                orifice_radius,
                outer_radius,
            } => {
                let dz = c.z - z;
                if dz.abs() >= r {
                    return None;
                }
                let rho = (c.x * c.x + c.y * c.y).sqrt();
                if rho >= orifice_radius && rho <= outer_radius {
                    // face contact
                    let normal = Vector3::new(0.0, 0.0, dz.signum());
                    if dz == 0.0 {
                        return None; // centre inside the plate: no defined side
                    }
                    return Some(WallContact {
                        overlap: r - dz.abs(),
                        normal,
                        point: Vector3::new(c.x, c.y, z),
                    });
                }
                // edge contact with the orifice rim (or the outer edge)
                let edge = if rho < orifice_radius {
                    orifice_radius
                } else {
                    outer_radius
                };
                if rho == 0.0 {
                    // on the axis every rim point is sqrt(a^2 + dz^2) > r away: a grain is
                    // smaller than the orifice (the scenario checks it)
                    return None;
                }
                point_contact(c, Vector3::new(c.x * edge / rho, c.y * edge / rho, z), r)
            }
            Wall::Cone {
                r_bottom,
                r_top,
                height,
            } => {
                let rho = (c.x * c.x + c.y * c.y).sqrt();
                if rho == 0.0 || c.z < -r || c.z > height + r {
                    return None;
                }
                // the closest point of the cone's generator in the grain's meridian plane
                let (pr, pz) = closest_on_segment((rho, c.z), (r_bottom, 0.0), (r_top, height));
                let (u, w) = (c.x / rho, c.y / rho);
                point_contact(c, Vector3::new(u * pr, w * pr, pz), r)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: f64 = 0.001;

    fn plate() -> Wall {
        Wall::OrificePlate {
            z: 0.0,
            orifice_radius: 0.0075,
            outer_radius: 0.015,
        }
    }

    #[test]
    fn plane_contact_is_one_sided() {
        let w = Wall::Plane {
            point: Vector3::zeros(),
            normal: Vector3::z(),
        };
        let c = w.contact(&Vector3::new(0.3, -0.2, 0.0009), R).unwrap();
        assert!((c.overlap - 1e-4).abs() < 1e-15 && c.normal == Vector3::z());
        assert!(w.contact(&Vector3::new(0.0, 0.0, 0.0011), R).is_none());
        assert!(w.contact(&Vector3::new(0.0, 0.0, -0.0005), R).is_none());
    }

    #[test]
    fn cylinder_pushes_towards_the_axis() {
        let w = Wall::Cylinder { radius: 0.015 };
        let c = w.contact(&Vector3::new(0.0, 0.0141, 0.05), R).unwrap();
        assert!((c.overlap - 1e-4).abs() < 1e-12);
        assert!((c.normal - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!(w.contact(&Vector3::new(0.0139, 0.0, 0.0), R).is_none());
    }

    #[test]
    fn plate_face_and_rim_join_continuously() {
        let w = plate();
        // just outside and just inside the rim radius, same height: overlaps agree
        let eps = 1e-9;
        let out = w
            .contact(&Vector3::new(0.0075 + eps, 0.0, 0.0008), R)
            .unwrap();
        let inn = w
            .contact(&Vector3::new(0.0075 - eps, 0.0, 0.0008), R)
            .unwrap();
        assert!((out.overlap - inn.overlap).abs() < 1e-8);
        assert!((out.normal - inn.normal).norm() < 1e-5);
        // over the orifice, a sphere touches the rim along the line to its centre
        let c = Vector3::new(0.0070, 0.0, 0.0005);
        let k = w.contact(&c, R).unwrap();
        let expected = (0.0005f64.powi(2) + 0.0005f64.powi(2)).sqrt();
        assert!((k.overlap - (R - expected)).abs() < 1e-15);
        assert!((k.normal - Vector3::new(-1.0, 0.0, 1.0).normalize()).norm() < 1e-12);
        // a grain well inside the orifice falls through untouched
        assert!(w.contact(&Vector3::new(0.002, 0.001, 0.0), R).is_none());
        assert!(w.contact(&Vector3::new(0.0, 0.0, 0.0), R).is_none());
    }

    #[test]
    fn cone_pushes_along_its_normal_and_its_rim_is_an_edge() {
        // 45 degrees: radius 5 mm at z = 0 to 15 mm at z = 10 mm
        let w = Wall::Cone {
            r_bottom: 0.005,
            r_top: 0.015,
            height: 0.010,
        };
        // a grain inside, 0.9 mm from the face: the normal is the inward face normal
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let foot = Vector3::new(0.010, 0.0, 0.005);
        let c = foot + Vector3::new(-s, 0.0, s) * 0.0009;
        let k = w.contact(&c, R).unwrap();
        assert!((k.overlap - 1e-4).abs() < 1e-12, "{}", k.overlap);
        assert!((k.normal - Vector3::new(-s, 0.0, s)).norm() < 1e-9);
        assert!((k.point - foot).norm() < 1e-12);
        // below the orifice rim, the rim itself is the closest point
        let c = Vector3::new(0.0, 0.0045, -0.0005);
        let k = w.contact(&c, R).unwrap();
        assert!((k.point - Vector3::new(0.0, 0.005, 0.0)).norm() < 1e-12);
        // far from the face, and on the axis: nothing
        assert!(w.contact(&Vector3::new(0.006, 0.0, 0.008), R).is_none());
        assert!(w.contact(&Vector3::new(0.0, 0.0, 0.003), R).is_none());
        // rotating about z changes nothing
        let a = w.contact(&Vector3::new(0.0095, 0.0, 0.0052), R).unwrap();
        let b = w.contact(&Vector3::new(0.0, -0.0095, 0.0052), R).unwrap();
        assert!((a.overlap - b.overlap).abs() < 1e-15);
    }

    #[test]
    fn plate_is_symmetric_about_its_plane_and_axis() {
        let w = plate();
        for &(x, y, z) in &[(0.01, 0.002, 0.0007), (0.0072, 0.0005, 0.0004)] {
            let a = w.contact(&Vector3::new(x, y, z), R).unwrap();
            let b = w.contact(&Vector3::new(x, y, -z), R).unwrap();
            assert!((a.overlap - b.overlap).abs() < 1e-18);
            assert!((a.normal.z + b.normal.z).abs() < 1e-15);
            // rotate by 90 degrees about z
            let c = w.contact(&Vector3::new(-y, x, z), R).unwrap();
            assert!((a.overlap - c.overlap).abs() < 1e-15);
        }
    }
}
