//! Contact laws, exactly as LIGGGHTS 3.8 runs them (`pair_style gran model hertz tangential
//! history`, see `bench/silo-mini/SPEC.md`), and a linear spring-dashpot option.
//!
//! Conventions: `n` is the unit normal pointing from the partner (or wall) to the grain the force
//! acts on; `overlap` delta > 0 in contact; `v_n` is the normal relative velocity, positive when
//! the surfaces approach; `v_t` is the tangential relative velocity of the contact point of the
//! grain relative to the partner. The force returned acts on the grain: `f_n n + f_t`.

use nalgebra::Vector3;
use thiserror::Error;

/// A material parameter out of range.
#[derive(Debug, Error, PartialEq)]
#[error("invalid `{field}` = {value}: {reason}")]
pub struct ContactError {
    /// the parameter
    pub field: &'static str,
    /// its value
    pub value: f64,
    /// what it must satisfy
    pub reason: &'static str,
}

/// Elastic and dissipative constants of one material pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Young's modulus E \[Pa\]
    pub youngs_modulus: f64,
    /// Poisson's ratio nu \[-\]
    pub poisson_ratio: f64,
    /// normal coefficient of restitution e \[-\]
    pub restitution: f64,
    /// Coulomb sliding friction mu \[-\]
    pub friction: f64,
}

impl Material {
    fn validate(&self) -> Result<(), ContactError> {
        let err = |field, value, reason| {
            Err(ContactError {
                field,
                value,
                reason,
            })
        };
        if !(self.youngs_modulus.is_finite() && self.youngs_modulus > 0.0) {
            return err(
                "youngs_modulus",
                self.youngs_modulus,
                "must be a finite number > 0",
            );
        }
        if !(self.poisson_ratio > -1.0 && self.poisson_ratio < 0.5) {
            return err("poisson_ratio", self.poisson_ratio, "must lie in (-1, 0.5)");
        }
        if !(self.restitution > 0.0 && self.restitution <= 1.0) {
            return err("restitution", self.restitution, "must lie in (0, 1]");
        }
        if !(self.friction.is_finite() && self.friction >= 0.0) {
            return err("friction", self.friction, "must be a finite number >= 0");
        }
        Ok(())
    }
}

/// `|beta|` with `beta = ln e / sqrt(ln^2 e + pi^2)`, the damping ratio that gives restitution e.
fn beta(restitution: f64) -> f64 {
    let ln_e = restitution.ln();
    (ln_e / (ln_e * ln_e + std::f64::consts::PI * std::f64::consts::PI).sqrt()).abs()
}

/// LIGGGHTS' Hertz damping factor `2 sqrt(5/6) |beta|`.
fn damping_factor(restitution: f64) -> f64 {
    2.0 * (5.0f64 / 6.0).sqrt() * beta(restitution)
}

/// The tangential force of a spring `k_t` on the stored displacement `shear` with damping
/// `gamma_t`, and the Coulomb rule: past `limit` the displacement is rescaled so that the spring
/// sits at the limit, and damping is dropped. Updates `shear` as LIGGGHTS does: advanced by
/// `v_t dt`, then projected onto the tangent plane of the current normal.
#[inline]
fn tangential_force(
    shear: &mut Vector3<f64>,
    n: &Vector3<f64>,
    v_t: &Vector3<f64>,
    dt: f64,
    k_t: f64,
    gamma_t: f64,
    limit: f64,
) -> Vector3<f64> {
    *shear += v_t * dt;
    rotate_into_tangent_plane(shear, n);
    let spring = -k_t * *shear;
    let spring2 = spring.norm_squared();
    // written without branches (both sides are computed, one is selected) so that a batch of
    // contacts vectorises
    let sliding = spring2 > limit * limit;
    let ratio = if sliding { limit / spring2.sqrt() } else { 1.0 };
    let damping = if sliding { 0.0 } else { gamma_t };
    *shear *= ratio;
    spring * ratio - v_t * damping
}

/// What one contact gives the engine: the force on the grain, and the parts of it the energy
/// budget needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactForce {
    /// normal force f_n \[N\] (positive: repulsive), acting along `n`
    pub normal: f64,
    /// tangential force f_t \[N\], in the tangent plane
    pub tangential: Vector3<f64>,
    /// the damping part of `normal`, gamma_n v_n \[N\]; `damping * v_n` is the power it dissipates
    pub damping: f64,
    /// elastic energy of the normal spring after this update \[J\]
    pub elastic_normal: f64,
    /// elastic energy of the tangential spring on the stored displacement after this update \[J\]
    pub elastic_tangential: f64,
}

/// A pairwise contact law with tangential history. Same conventions as [`HertzMindlin::force`]
/// (`r_eff` is not used by laws that do not need it).
pub trait ContactLaw: Sync {
    /// The force on the grain for one time step; updates the stored tangential displacement.
    #[allow(clippy::too_many_arguments)]
    fn contact(
        &self,
        r_eff: f64,
        m_eff: f64,
        overlap: f64,
        n: &Vector3<f64>,
        v_n: f64,
        v_t: &Vector3<f64>,
        shear: &mut Vector3<f64>,
        dt: f64,
    ) -> ContactForce;
}

/// Hertz-Mindlin with tangential history (LIGGGHTS `hertz tangential history`).
///
/// * normal: `F_n = 4/3 Y* sqrt(R*) delta^(3/2) + gamma_n v_n`, `S_n = 2 Y* sqrt(R* delta)`,
///   `gamma_n = 2 sqrt(5/6) |beta| sqrt(S_n m*)`, not clamped at zero (a small pull at the end of
///   a contact is allowed, as LIGGGHTS does; this is what makes the restitution equal e);
/// * tangential: spring `k_t = 8 G* sqrt(R* delta)` on the accumulated tangential displacement,
///   damping `gamma_t = 2 sqrt(5/6) |beta| sqrt(S_t m*)` with `S_t = k_t`; Coulomb limit
///   `|F_t| <= mu |F_n|`, where the displacement is rescaled to the limit and damping dropped;
/// * `Y* = E / (2 (1 - nu^2))`, `G* = G / (2 (2 - nu))` with `G = E / (2 (1 + nu))` (one material).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HertzMindlin {
    /// effective Young's modulus Y* \[Pa\]
    pub y_star: f64,
    /// effective shear modulus G* \[Pa\]
    pub g_star: f64,
    /// 2 sqrt(5/6) |beta| \[-\]
    pub damping: f64,
    /// Coulomb friction mu \[-\]
    pub friction: f64,
    /// gamma_t / gamma_n = sqrt(S_t / S_n) = sqrt(4 G* / Y*), the same for every contact \[-\]
    pub tangential_damping_ratio: f64,
}

impl HertzMindlin {
    /// The law for one material (grain-grain and grain-wall alike).
    pub fn new(m: &Material) -> Result<Self, ContactError> {
        m.validate()?;
        let nu = m.poisson_ratio;
        let g = m.youngs_modulus / (2.0 * (1.0 + nu));
        let y_star = m.youngs_modulus / (2.0 * (1.0 - nu * nu));
        let g_star = g / (2.0 * (2.0 - nu));
        Ok(Self {
            y_star,
            g_star,
            damping: damping_factor(m.restitution),
            friction: m.friction,
            tangential_damping_ratio: (4.0 * g_star / y_star).sqrt(),
        })
    }

    /// The contact force on the grain, `(f_n, f_t)` with the total force `f_n n + f_t`; updates
    /// the tangential displacement `shear` \[m\] (kept in the tangent plane).
    ///
    /// * `r_eff` — R* \[m\]; `m_eff` — m* \[kg\]; `overlap` — delta > 0 \[m\];
    ///   `n` — unit normal; `v_n` — approach speed \[m/s\]; `v_t` — tangential velocity \[m/s\];
    ///   `dt` — time step \[s\]
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub fn force(
        &self,
        r_eff: f64,
        m_eff: f64,
        overlap: f64,
        n: &Vector3<f64>,
        v_n: f64,
        v_t: &Vector3<f64>,
        shear: &mut Vector3<f64>,
        dt: f64,
    ) -> (f64, Vector3<f64>) {
        let c = self.contact(r_eff, m_eff, overlap, n, v_n, v_t, shear, dt);
        (c.normal, c.tangential)
    }

    /// Elastic energy stored in a contact \[J\]: normal `8/15 Y* sqrt(R*) delta^(5/2)` plus the
    /// tangential spring `k_t |xi|^2 / 2` (with k_t at the current overlap).
    pub fn elastic_energy(&self, r_eff: f64, overlap: f64, shear: &Vector3<f64>) -> f64 {
        if overlap <= 0.0 {
            return 0.0;
        }
        let sqrt_rd = (r_eff * overlap).sqrt();
        8.0 / 15.0 * self.y_star * sqrt_rd * overlap * overlap
            + 4.0 * self.g_star * sqrt_rd * shear.norm_squared()
    }
}

impl ContactLaw for HertzMindlin {
    #[inline(always)]
    fn contact(
        &self,
        r_eff: f64,
        m_eff: f64,
        overlap: f64,
        n: &Vector3<f64>,
        v_n: f64,
        v_t: &Vector3<f64>,
        shear: &mut Vector3<f64>,
        dt: f64,
    ) -> ContactForce {
        let sqrt_rd = (r_eff * overlap).sqrt();
        let s_n = 2.0 * self.y_star * sqrt_rd;
        let k_n = 2.0 / 3.0 * s_n; // 4/3 Y* sqrt(R* delta): F_el = k_n delta
        let gamma_n = self.damping * (s_n * m_eff).sqrt();
        let damping = gamma_n * v_n;
        let f_n = k_n * overlap + damping;

        let k_t = 8.0 * self.g_star * sqrt_rd;
        // 2 sqrt(5/6) |beta| sqrt(S_t m*), with S_t / S_n the same for every contact
        let gamma_t = gamma_n * self.tangential_damping_ratio;
        let f_t = tangential_force(shear, n, v_t, dt, k_t, gamma_t, self.friction * f_n.abs());
        ContactForce {
            normal: f_n,
            tangential: f_t,
            damping,
            // 8/15 Y* sqrt(R*) delta^(5/2) = 2/5 k_n delta^2, and k_t |xi|^2 / 2
            elastic_normal: 0.4 * k_n * overlap * overlap,
            elastic_tangential: 0.5 * k_t * shear.norm_squared(),
        }
    }
}

/// Linear spring-dashpot: `F_n = k_n delta + gamma_n v_n` with
/// `gamma_n = 2 |beta| sqrt(k_n m*)` (restitution exactly e), tangential spring `k_t` with the
/// same Coulomb rule and damping `gamma_t = 2 |beta| sqrt(k_t m*)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearSpringDashpot {
    /// normal stiffness \[N/m\]
    pub k_n: f64,
    /// tangential stiffness \[N/m\]
    pub k_t: f64,
    /// |beta| \[-\]
    pub beta: f64,
    /// Coulomb friction \[-\]
    pub friction: f64,
}

impl LinearSpringDashpot {
    /// From stiffnesses and the material's restitution and friction.
    pub fn new(k_n: f64, k_t: f64, m: &Material) -> Result<Self, ContactError> {
        m.validate()?;
        for (field, v) in [("k_n", k_n), ("k_t", k_t)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ContactError {
                    field,
                    value: v,
                    reason: "must be a finite number > 0",
                });
            }
        }
        Ok(Self {
            k_n,
            k_t,
            beta: beta(m.restitution),
            friction: m.friction,
        })
    }

    /// Same contract as [`HertzMindlin::force`] (R* is not used).
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub fn force(
        &self,
        m_eff: f64,
        overlap: f64,
        n: &Vector3<f64>,
        v_n: f64,
        v_t: &Vector3<f64>,
        shear: &mut Vector3<f64>,
        dt: f64,
    ) -> (f64, Vector3<f64>) {
        let c = self.contact(0.0, m_eff, overlap, n, v_n, v_t, shear, dt);
        (c.normal, c.tangential)
    }
}

impl ContactLaw for LinearSpringDashpot {
    #[inline(always)]
    fn contact(
        &self,
        _r_eff: f64,
        m_eff: f64,
        overlap: f64,
        n: &Vector3<f64>,
        v_n: f64,
        v_t: &Vector3<f64>,
        shear: &mut Vector3<f64>,
        dt: f64,
    ) -> ContactForce {
        let damping = 2.0 * self.beta * (self.k_n * m_eff).sqrt() * v_n;
        let f_n = self.k_n * overlap + damping;
        let gamma_t = 2.0 * self.beta * (self.k_t * m_eff).sqrt();
        let f_t = tangential_force(
            shear,
            n,
            v_t,
            dt,
            self.k_t,
            gamma_t,
            self.friction * f_n.abs(),
        );
        ContactForce {
            normal: f_n,
            tangential: f_t,
            damping,
            elastic_normal: 0.5 * self.k_n * overlap * overlap,
            elastic_tangential: 0.5 * self.k_t * shear.norm_squared(),
        }
    }
}

/// Projects a stored tangential displacement onto the plane normal to `n` (the contact frame
/// has turned since the displacement was stored). Like LIGGGHTS, the length is not restored:
/// the part along the new normal is dropped.
#[inline]
pub fn rotate_into_tangent_plane(shear: &mut Vector3<f64>, n: &Vector3<f64>) {
    *shear -= n * shear.dot(n);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn material(e: f64, mu: f64) -> Material {
        Material {
            youngs_modulus: 5e6,
            poisson_ratio: 0.3,
            restitution: e,
            friction: mu,
        }
    }

    /// Two equal spheres meet head-on at `v0` each (approach speed 2 v0); returns the
    /// restitution, the contact time and the largest relative energy error while in contact
    /// (elastic energy counted).
    fn head_on(e: f64, v0: f64) -> (f64, f64) {
        let law = HertzMindlin::new(&material(e, 0.5)).unwrap();
        let (r, rho): (f64, f64) = (0.001, 2000.0);
        let m = rho * 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        let (r_eff, m_eff) = (0.5 * r, 0.5 * m);
        let tc_hertz = hertz_contact_time(law.y_star, r_eff, m_eff, 2.0 * v0);
        let dt = tc_hertz / 20_000.0;
        let (u, t) = impact(2.0 * v0, m_eff, dt, |d, u, shear| {
            law.force(
                r_eff,
                m_eff,
                d,
                &Vector3::z(),
                u,
                &Vector3::zeros(),
                shear,
                dt,
            )
            .0
        });
        (-u / (2.0 * v0), t)
    }

    /// A head-on impact in the relative coordinate: the overlap d grows at the closing speed u,
    /// `m* u' = -F_n(d, u)`, integrated by velocity Verlet from first touch until the surfaces
    /// part. Returns the closing speed then (negative: separating) and the contact time.
    fn impact(
        u0: f64,
        m_eff: f64,
        dt: f64,
        force: impl Fn(f64, f64, &mut Vector3<f64>) -> f64,
    ) -> (f64, f64) {
        let (mut d, mut u, mut t, mut a) = (0.0f64, u0, 0.0, 0.0);
        let mut shear = Vector3::zeros();
        loop {
            d += u * dt + 0.5 * a * dt * dt;
            let u_half = u + 0.5 * a * dt;
            let a_new = if d > 0.0 {
                -force(d, u_half, &mut shear) / m_eff
            } else {
                0.0
            };
            u = u_half + 0.5 * a_new * dt;
            a = a_new;
            t += dt;
            if d <= 0.0 && t > dt {
                return (u, t);
            }
        }
    }

    /// Hertz's elastic contact time `2.8683 (m*^2 / (R* Y*^2 v))^(1/5)` for the force
    /// `4/3 Y* sqrt(R*) delta^(3/2)` and impact speed v.
    fn hertz_contact_time(y_star: f64, r_eff: f64, m_eff: f64, v: f64) -> f64 {
        2.8683 * (m_eff * m_eff / (r_eff * y_star * y_star * v)).powf(0.2)
    }

    #[test]
    fn head_on_restitution_equals_e() {
        for e in [0.3, 0.5, 0.9] {
            for v0 in [0.05, 0.5] {
                let (got, _) = head_on(e, v0);
                assert!((got / e - 1.0).abs() < 0.01, "e = {e}, v0 = {v0}: {got}");
            }
        }
    }

    #[test]
    fn elastic_contact_time_is_hertz() {
        let law = HertzMindlin::new(&material(1.0, 0.5)).unwrap();
        let m = 2000.0 * 4.0 / 3.0 * std::f64::consts::PI * 1e-9;
        for v0 in [0.01, 0.1, 1.0] {
            let (e, t) = head_on(1.0, v0);
            let tc = hertz_contact_time(law.y_star, 0.0005, 0.5 * m, 2.0 * v0);
            assert!((t / tc - 1.0).abs() < 0.02, "v0 = {v0}: {t} vs {tc}");
            assert!((e - 1.0).abs() < 1e-6, "elastic: e = {e}");
        }
    }

    #[test]
    fn coulomb_limit_holds_and_sticking_is_a_spring() {
        let law = HertzMindlin::new(&material(0.5, 0.4)).unwrap();
        let n = Vector3::z();
        let mut shear = Vector3::zeros();
        // slow tangential motion: sticks, force opposes displacement
        let v_t = Vector3::new(1e-4, 0.0, 0.0);
        let (f_n, f_t) = law.force(5e-4, 4e-6, 1e-5, &n, 0.0, &v_t, &mut shear, 1e-5);
        assert!(f_t.x < 0.0 && f_t.norm() < 0.4 * f_n);
        // fast sliding: |F_t| = mu F_n exactly, opposing the motion
        let v_t = Vector3::new(10.0, 0.0, 0.0);
        for _ in 0..10 {
            let (f_n, f_t) = law.force(5e-4, 4e-6, 1e-5, &n, 0.0, &v_t, &mut shear, 1e-5);
            assert!((f_t.norm() / (0.4 * f_n) - 1.0).abs() < 1e-12);
            assert!(f_t.x < 0.0);
        }
        // the stored displacement is projected into the tangent plane when the normal turns
        let mut s = Vector3::new(1e-6, 0.0, 0.0);
        let n2 = Vector3::new(0.6, 0.0, 0.8);
        rotate_into_tangent_plane(&mut s, &n2);
        assert!(s.dot(&n2).abs() < 1e-20 && (s.norm() - 0.8e-6).abs() < 1e-18);
    }

    #[test]
    fn linear_head_on_is_a_damped_oscillator() {
        let e = 0.5;
        let law = LinearSpringDashpot::new(1000.0, 800.0, &material(e, 0.5)).unwrap();
        let m_eff = 4e-6;
        let omega = (law.k_n / m_eff).sqrt();
        // half a period of the damped oscillator, zeta = |beta|
        let t_expected = std::f64::consts::PI / (omega * (1.0 - law.beta * law.beta).sqrt());
        let dt = t_expected / 20_000.0;
        let (u, t) = impact(0.1, m_eff, dt, |d, u, shear| {
            law.force(m_eff, d, &Vector3::z(), u, &Vector3::zeros(), shear, dt)
                .0
        });
        assert!((-u / 0.1 / e - 1.0).abs() < 0.01, "e = {}", -u / 0.1);
        assert!((t / t_expected - 1.0).abs() < 0.01, "{t} vs {t_expected}");
    }

    #[test]
    fn bad_materials_are_refused_by_name() {
        let mut m = material(0.5, 0.5);
        m.restitution = 0.0;
        assert_eq!(HertzMindlin::new(&m).unwrap_err().field, "restitution");
        m = material(0.5, 0.5);
        m.youngs_modulus = f64::NAN;
        assert_eq!(HertzMindlin::new(&m).unwrap_err().field, "youngs_modulus");
        m = material(0.5, -0.1);
        assert_eq!(HertzMindlin::new(&m).unwrap_err().field, "friction");
    }
}
