//! The rapier engine's generated walls: the cylinder and the hopper's cone as surfaces of
//! revolution, the orifice plate as a flat annulus (a closed gate's as the whole disk), their
//! triangles facing the grains, with chords that sag by at most 1% of the smallest radius.

use super::V;

/// Triangles of a generated wall: vertices \[m\] and index triples.
pub(super) type Mesh = (Vec<V>, Vec<[u32; 3]>);

/// Segments around the axis so that a chord sags by at most 1% of the smallest radius.
pub(super) fn segments(radius: f64, r_min: f64) -> usize {
    let sag = 0.01 * r_min;
    let half_angle = (2.0 * sag / radius).sqrt();
    ((std::f64::consts::PI / half_angle).ceil() as usize).clamp(32, 2048)
}

/// A surface of revolution between the rings (r, z) of `profile`, its triangles facing the axis
/// and up (the side of the grains): r may grow with z (the cone) or stay (the cylinder).
pub(super) fn revolution(profile: &[(f64, f64)], n: usize) -> Mesh {
    let mut vertices = Vec::with_capacity(profile.len() * n);
    for &(r, z) in profile {
        for k in 0..n {
            let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            vertices.push(V::new(r * a.cos(), r * a.sin(), z));
        }
    }
    let mut indices = Vec::with_capacity(2 * n * profile.len());
    for ring in 0..profile.len().saturating_sub(1) {
        for k in 0..n {
            let k1 = (k + 1) % n;
            let p0 = (ring * n + k) as u32;
            let p1 = (ring * n + k1) as u32;
            let p2 = ((ring + 1) * n + k1) as u32;
            let p3 = ((ring + 1) * n + k) as u32;
            indices.push([p0, p2, p1]);
            indices.push([p0, p3, p2]);
        }
    }
    (vertices, indices)
}

/// The flat annulus r_in <= r <= r_out at height z, facing up: one ring of `n` quadrilaterals
/// from the inner to the outer polygon (the surface is flat, so rings in between would add
/// triangles, and narrow-phase work, without changing it). A closed gate (r_in = 0) is the
/// whole disk, a fan around the centre.
pub(super) fn annulus(z: f64, r_in: f64, r_out: f64, n: usize) -> Mesh {
    let ring = |r: f64| {
        (0..n).map(move |k| {
            let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            V::new(r * a.cos(), r * a.sin(), z)
        })
    };
    let mut indices = Vec::with_capacity(2 * n);
    if r_in <= 0.0 {
        let mut vertices = vec![V::new(0.0, 0.0, z)];
        vertices.extend(ring(r_out));
        for k in 0..n {
            let (o0, o1) = (1 + k as u32, 1 + ((k + 1) % n) as u32);
            indices.push([0, o0, o1]);
        }
        return (vertices, indices);
    }
    let vertices: Vec<V> = ring(r_in).chain(ring(r_out)).collect();
    for k in 0..n {
        let k1 = (k + 1) % n;
        let (inner0, inner1) = (k as u32, k1 as u32);
        let (outer0, outer1) = ((n + k) as u32, (n + k1) as u32);
        indices.push([inner0, outer0, outer1]);
        indices.push([inner0, outer1, inner1]);
    }
    (vertices, indices)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rapier::V;

    fn normal(v: &[V], t: &[u32; 3]) -> V {
        let (a, b, c) = (v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
        (b - a).cross(c - a)
    }

    #[test]
    fn meshes_face_the_grains() {
        // cylinder: every triangle faces the axis
        let (v, idx) = revolution(&[(0.015, 0.0), (0.015, 0.05)], 64);
        for t in &idx {
            let c = (v[t[0] as usize] + v[t[1] as usize] + v[t[2] as usize]) / 3.0;
            let n = normal(&v, t);
            assert!(
                n.x * c.x + n.y * c.y < 0.0,
                "cylinder triangle faces outwards"
            );
        }
        // cone: inwards and up
        let (v, idx) = revolution(&[(0.0075, 0.0), (0.015, 0.01)], 64);
        for t in &idx {
            let c = (v[t[0] as usize] + v[t[1] as usize] + v[t[2] as usize]) / 3.0;
            let n = normal(&v, t);
            assert!(n.x * c.x + n.y * c.y < 0.0 && n.z > 0.0);
        }
        // plate: up
        let (v, idx) = annulus(0.0, 0.0075, 0.017, 64);
        assert!(idx.iter().all(|t| normal(&v, t).z > 0.0));
    }

    #[test]
    fn chords_sag_by_at_most_a_percent_of_a_radius() {
        let n = segments(0.015, 0.001);
        let sag = 0.015 * (1.0 - (std::f64::consts::PI / n as f64).cos());
        assert!(sag <= 0.01 * 0.001 * 1.0001, "sag {sag}");
    }
}
