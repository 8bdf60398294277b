//! A sphere on an incline, the analytic test of the tangential law: with Coulomb friction mu it
//! rolls without slipping (acceleration 5/7 g sin(theta)) while tan(theta) < 3.5 mu, and slips
//! above (acceleration g (sin(theta) - mu cos(theta))).
//!
//! One sphere, one plane wall, velocity Verlet for translation and rotation.

use nalgebra::Vector3;
use silo_dem::contact::{HertzMindlin, Material};
use silo_dem::walls::Wall;

const G: f64 = 9.81;

/// Returns the sphere's mean acceleration along the slope between t = 0.05 s and t = 0.15 s,
/// and its slip velocity at the end.
fn slide(theta: f64, mu: f64) -> (f64, f64) {
    let law = HertzMindlin::new(&Material {
        youngs_modulus: 5e6,
        poisson_ratio: 0.3,
        restitution: 0.5,
        friction: mu,
    })
    .unwrap();
    let r: f64 = 0.001;
    let m = 2000.0 * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
    let inertia = 0.4 * m * r * r;
    let wall = Wall::Plane {
        point: Vector3::zeros(),
        normal: Vector3::z(),
    };
    // gravity tilted instead of the plane: the slope runs along +x
    let g = Vector3::new(G * theta.sin(), 0.0, -G * theta.cos());
    // start at the static overlap
    let delta = (m * G * theta.cos() / (4.0 / 3.0 * law.y_star * r.sqrt())).powf(2.0 / 3.0);
    let mut x = Vector3::new(0.0, 0.0, r - delta);
    let mut v = Vector3::zeros();
    let mut w = Vector3::zeros();
    let mut shear = Vector3::zeros();
    let dt = 1e-5;
    let force = |x: &Vector3<f64>, v: &Vector3<f64>, w: &Vector3<f64>, shear: &mut Vector3<f64>| {
        let mut f = m * g;
        let mut torque = Vector3::zeros();
        if let Some(c) = wall.contact(x, r) {
            let lever = -c.normal * r;
            let v_contact = v + w.cross(&lever);
            let v_n = -v_contact.dot(&c.normal);
            let v_t = v_contact + c.normal * v_n;
            let (f_n, f_t) = law.force(r, m, c.overlap, &c.normal, v_n, &v_t, shear, dt);
            f += c.normal * f_n + f_t;
            torque += lever.cross(&f_t);
        }
        (f, torque)
    };
    let (mut f, mut tq) = force(&x, &v, &w, &mut shear);
    let mut t = 0.0;
    let mut v1 = 0.0;
    while t < 0.15 {
        v += 0.5 * dt * f / m;
        w += 0.5 * dt * tq / inertia;
        x += dt * v;
        (f, tq) = force(&x, &v, &w, &mut shear);
        v += 0.5 * dt * f / m;
        w += 0.5 * dt * tq / inertia;
        t += dt;
        if (t - 0.05).abs() < 0.5 * dt {
            v1 = v.x;
        }
    }
    let slip = v.x - w.y * r; // rolling along +x means w_y = v_x / r
    ((v.x - v1) / 0.1, slip)
}

#[test]
fn rolls_without_slipping_below_the_friction_limit() {
    let mu = 0.5;
    for deg in [10.0f64, 30.0, 45.0, 55.0] {
        let theta = deg.to_radians();
        assert!(theta.tan() < 3.5 * mu);
        let (a, slip) = slide(theta, mu);
        let rolling = 5.0 / 7.0 * G * theta.sin();
        assert!(
            (a / rolling - 1.0).abs() < 0.01,
            "{deg} deg: a = {a}, 5/7 g sin = {rolling}"
        );
        assert!(
            slip.abs() < 1e-3 * a * 0.15,
            "{deg} deg: slip velocity {slip}"
        );
    }
}

#[test]
fn slips_above_the_friction_limit() {
    let mu = 0.2;
    for deg in [40.0f64, 60.0] {
        let theta = deg.to_radians();
        assert!(theta.tan() > 3.5 * mu);
        let (a, slip) = slide(theta, mu);
        let sliding = G * (theta.sin() - mu * theta.cos());
        assert!(
            (a / sliding - 1.0).abs() < 0.01,
            "{deg} deg: a = {a}, sliding {sliding}"
        );
        assert!(slip > 0.01, "{deg} deg: it must slip, slip velocity {slip}");
    }
}
