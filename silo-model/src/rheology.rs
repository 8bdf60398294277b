//! Effective friction of the flowing grains, mu(I), and the inertial number I.

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid, require_non_negative, require_positive};

/// A mu(I) law: the ratio of shear to normal stress in the flowing column.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "law", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Rheology {
    /// mu independent of I. The paper uses mu(I -> 0) = 0.26, the quasi-static limit found by
    /// da Cruz et al., PRE 72, 021309 (2005) for grain friction above 0.4; the paper's I lies in
    /// [9.8e-3, 1.6e-2], where mu(I) is nearly flat.
    Constant {
        /// effective friction coefficient [-]
        mu: f64,
    },
    /// Jop, Forterre & Pouliquen, Nature 441, 727 (2006):
    /// `mu(I) = mu_s + (mu_2 - mu_s) / (1 + I_0 / I)`.
    /// Glass beads: mu_s = 0.383, mu_2 = 0.643, I_0 = 0.279 ([`Rheology::glass_beads`]).
    Jop {
        /// friction at vanishing I [-]
        mu_s: f64,
        /// friction at large I [-]
        mu_2: f64,
        /// inertial number where mu is half-way between mu_s and mu_2 [-]
        i0: f64,
    },
}

impl Default for Rheology {
    /// The paper's constant mu(I -> 0) = 0.26.
    fn default() -> Self {
        Rheology::Constant { mu: 0.26 }
    }
}

impl Rheology {
    /// Jop-Forterre-Pouliquen's glass beads (Nature 2006): 0.383, 0.643, 0.279.
    pub fn glass_beads() -> Self {
        Rheology::Jop {
            mu_s: 0.383,
            mu_2: 0.643,
            i0: 0.279,
        }
    }

    /// mu at inertial number `i` [-]. `i` <= 0 gives the quasi-static limit.
    pub fn mu(&self, i: f64) -> f64 {
        match *self {
            Rheology::Constant { mu } => mu,
            Rheology::Jop { mu_s, mu_2, i0 } => {
                if i == f64::INFINITY {
                    mu_2
                } else if i > 0.0 {
                    // (mu_2 - mu_s) / (1 + I0/I) written as I/(I + I0) to stay finite as I -> 0
                    mu_s + (mu_2 - mu_s) * i / (i + i0)
                } else {
                    mu_s
                }
            }
        }
    }

    /// The slope dmu/dI at inertial number `i` [-]: 0 for a constant mu;
    /// `(mu_2 - mu_s) I_0 / (I + I_0)^2` for Jop's law, with `i` <= 0 read as the quasi-static
    /// limit I -> 0+ (the right derivative, `(mu_2 - mu_s) / I_0`) and 0 at I = +infinity.
    pub fn dmu_di(&self, i: f64) -> f64 {
        match *self {
            Rheology::Constant { .. } => 0.0,
            Rheology::Jop { mu_s, mu_2, i0 } => {
                if i == f64::INFINITY {
                    0.0
                } else {
                    let i = i.max(0.0);
                    (mu_2 - mu_s) * i0 / ((i + i0) * (i + i0))
                }
            }
        }
    }

    /// The logarithmic slope `I dmu/dI = dmu / d(ln I)` at inertial number `i` [-]:
    /// 0 for a constant mu; `(mu_2 - mu_s) I I_0 / (I + I_0)^2` for Jop's law, which vanishes
    /// at both ends (`i` <= 0 and I = +infinity). Since I is proportional to Q and to
    /// P^(-1/2), `dmu/dQ = dmu_dln_i / Q` and `dmu/dP = -dmu_dln_i / (2 P)`, finite products
    /// even where P -> 0 and I -> infinity.
    pub fn dmu_dln_i(&self, i: f64) -> f64 {
        match *self {
            Rheology::Constant { .. } => 0.0,
            Rheology::Jop { mu_s, mu_2, i0 } => {
                if i == f64::INFINITY || i <= 0.0 {
                    0.0
                } else {
                    // I I0 / (I + I0)^2 written as (I0 / (I + I0)) (I / (I + I0)) to stay
                    // finite for huge I
                    let s = i + i0;
                    (mu_2 - mu_s) * (i0 / s) * (i / s)
                }
            }
        }
    }

    /// True when mu does not depend on I (the balance is then exactly homogeneous in Q).
    pub fn is_constant(&self) -> bool {
        matches!(self, Rheology::Constant { .. })
    }

    /// Checks the ranges; fields are named under `model.rheology`.
    pub fn validate(&self) -> Result<()> {
        match *self {
            Rheology::Constant { mu } => require_non_negative("model.rheology.mu", mu),
            Rheology::Jop { mu_s, mu_2, i0 } => {
                require_non_negative("model.rheology.mu_s", mu_s)?;
                require_non_negative("model.rheology.mu_2", mu_2)?;
                if mu_2 < mu_s {
                    return Err(invalid(
                        "model.rheology.mu_2",
                        mu_2,
                        format!("must be >= model.rheology.mu_s = {mu_s}"),
                    ));
                }
                require_positive("model.rheology.i0", i0)
            }
        }
    }
}

/// The inertial number as the paper defines it: `I = (v / R_s) d / sqrt(P / rho)`, with the shear
/// rate estimated as the column velocity over the silo radius [-].
///
/// * `v` — mean downward velocity of the grains in the column [m/s]
/// * `radius` — silo radius R_s \[m\]
/// * `diameter` — grain diameter d \[m\]
/// * `pressure` — mean column pressure P \[Pa\]
/// * `density` — grain material density rho [kg/m^3]
///
/// Returns +infinity when P = 0 and v > 0 (a pressure-free flow is fully inertial), 0 when v = 0.
pub fn inertial_number(v: f64, radius: f64, diameter: f64, pressure: f64, density: f64) -> f64 {
    let shear = v.abs() / radius;
    if shear == 0.0 {
        return 0.0;
    }
    if pressure <= 0.0 {
        return f64::INFINITY;
    }
    shear * diameter / (pressure / density).sqrt()
}

/// The partial derivatives of [`inertial_number`] with respect to the column velocity and to
/// the pressure, `(dI/dv [s/m], dI/dP [1/Pa])`, arguments as there.
///
/// * `dI/dv = sign(v) d / (R_s sqrt(P / rho))`; at v = 0 the right derivative (v -> 0+);
/// * `dI/dP = -I / (2 P)`.
///
/// Where P <= 0, I is +infinity for every v != 0: both are 0 for v != 0, and dI/dv is
/// +infinity at v = 0 (I jumps from 0 to infinity).
pub fn inertial_number_gradient(
    v: f64,
    radius: f64,
    diameter: f64,
    pressure: f64,
    density: f64,
) -> (f64, f64) {
    if pressure <= 0.0 {
        return if v == 0.0 {
            (f64::INFINITY, 0.0)
        } else {
            (0.0, 0.0)
        };
    }
    let di_dv = diameter / (radius * (pressure / density).sqrt());
    let sign = if v < 0.0 { -1.0 } else { 1.0 };
    let i = inertial_number(v, radius, diameter, pressure, density);
    (sign * di_dv, -0.5 * i / pressure)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jop_limits() {
        let r = Rheology::glass_beads();
        assert_eq!(r.mu(0.0), 0.383);
        assert!((r.mu(0.279) - 0.5 * (0.383 + 0.643)).abs() < 1e-15);
        assert!((r.mu(1e12) - 0.643).abs() < 1e-9);
        assert_eq!(r.mu(f64::INFINITY), 0.643);
        // monotone in I
        let mut last = 0.0;
        for k in 0..100 {
            let mu = r.mu(1e-4 * 1.2f64.powi(k));
            assert!(mu > last);
            last = mu;
        }
    }

    #[test]
    fn inertial_number_scaling() {
        // I is linear in v and d, and scales as P^-1/2
        let i = inertial_number(0.01, 0.015, 0.001, 100.0, 2000.0);
        assert!((inertial_number(0.02, 0.015, 0.001, 100.0, 2000.0) / i - 2.0).abs() < 1e-14);
        assert!((inertial_number(0.01, 0.015, 0.001, 400.0, 2000.0) / i - 0.5).abs() < 1e-14);
        assert_eq!(inertial_number(0.0, 0.015, 0.001, 100.0, 2000.0), 0.0);
    }
    #[test]
    fn jop_slopes_match_central_differences() {
        let r = Rheology::glass_beads();
        for &i in &[1e-4f64, 1e-2, 0.279, 3.0, 400.0] {
            // Richardson-extrapolated central difference, step well inside (0, I) and I_0
            let h = 0.5 * i.min(1e-3 * (i + 0.279));
            let d = |h: f64| (r.mu(i + h) - r.mu(i - h)) / (2.0 * h);
            let fd = (4.0 * d(0.5 * h) - d(h)) / 3.0;
            let exact = r.dmu_di(i);
            assert!((fd / exact - 1.0).abs() < 1e-8, "I = {i}: {fd} vs {exact}");
            assert!((r.dmu_dln_i(i) / (i * exact) - 1.0).abs() < 1e-14);
        }
        // the ends: right derivative at 0, flat at infinity, and no NaN anywhere
        assert!((r.dmu_di(0.0) - (0.643 - 0.383) / 0.279).abs() < 1e-14);
        assert_eq!(r.dmu_di(f64::INFINITY), 0.0);
        assert_eq!(r.dmu_dln_i(0.0), 0.0);
        assert_eq!(r.dmu_dln_i(f64::INFINITY), 0.0);
        assert!(r.dmu_dln_i(1e300).is_finite());
        let c = Rheology::Constant { mu: 0.26 };
        assert_eq!(c.dmu_di(0.1), 0.0);
        assert_eq!(c.dmu_dln_i(0.1), 0.0);
    }

    #[test]
    fn inertial_number_gradient_matches_central_differences() {
        let (r, d, rho) = (0.015, 0.001, 2000.0);
        for &(v, p) in &[(0.01, 100.0), (-0.02, 40.0), (0.003, 900.0)] {
            let (dv, dp) = inertial_number_gradient(v, r, d, p, rho);
            let hv = 1e-6 * v.abs();
            let fdv = (inertial_number(v + hv, r, d, p, rho)
                - inertial_number(v - hv, r, d, p, rho))
                / (2.0 * hv);
            let hp = 1e-6 * p;
            let fdp = (inertial_number(v, r, d, p + hp, rho)
                - inertial_number(v, r, d, p - hp, rho))
                / (2.0 * hp);
            assert!((fdv / dv - 1.0).abs() < 1e-8, "{fdv} vs {dv}");
            assert!((fdp / dp - 1.0).abs() < 1e-8, "{fdp} vs {dp}");
        }
        // right derivative at rest: I(v) / v for small v > 0
        let (dv0, dp0) = inertial_number_gradient(0.0, r, d, 100.0, rho);
        let slope = inertial_number(1e-9, r, d, 100.0, rho) / 1e-9;
        assert!((dv0 / slope - 1.0).abs() < 1e-12);
        assert_eq!(dp0, 0.0);
        assert_eq!(inertial_number_gradient(0.01, r, d, 0.0, rho), (0.0, 0.0));
    }
}
