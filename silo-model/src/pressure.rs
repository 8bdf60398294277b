//! Closures for the mean column pressure P = Tr(sigma)/3 averaged over the granular column, as a
//! function of the column height h = M / (rho_b A_s).

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid, require_non_negative, require_positive};

/// What a pressure closure needs to know about the silo, fixed for one model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PressureContext {
    /// silo radius R_s \[m\]
    pub radius: f64,
    /// bulk density rho_b [kg/m^3]
    pub bulk_density: f64,
    /// gravity g [m/s^2]
    pub gravity: f64,
    /// bottom contact-area factor alpha [-]
    pub alpha: f64,
    /// the paper's radicand gamma = (D_o - k d)^5 / D_o^4 \[m\]
    pub gamma: f64,
}

/// A law for the mean column pressure P(h).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "law", rename_all = "kebab-case", deny_unknown_fields)]
pub enum PressureLaw {
    /// The paper's dynamic law (Madrid, Darias & Pugnaloni 2017, Eq. for P): the pressure for which
    /// the radicand of the flow-rate equation equals gamma at every height, so that the
    /// quasi-static ODE is Beverloo's rule:
    /// `P = rho_b g (h - gamma) / (mu (2 h / R_s + alpha))`, zero for h <= gamma (grains carry no
    /// tension). It saturates at rho_b g R_s / (2 mu), a Janssen-like plateau.
    Paper {
        /// mu(I -> 0) used in the law [-] (the paper: 0.26)
        #[serde(default = "default_paper_mu")]
        mu: f64,
    },
    /// Janssen (1895): `sigma_v(z) = rho_b g lambda + (sigma_0 - rho_b g lambda) exp(-z / lambda)`
    /// at depth z below the free surface, `lambda = D_s / (4 mu_w K)`, horizontal stresses
    /// `K sigma_v`; P = Tr(sigma)/3 = (1 + 2K)/3 sigma_v averaged over the column depth h.
    Janssen {
        /// Janssen's ratio K of horizontal to vertical stress [-] (about 0.4-0.6)
        #[serde(default = "default_janssen_k")]
        k: f64,
        /// wall friction coefficient mu_w [-]
        #[serde(default = "default_wall_friction")]
        wall_friction: f64,
        /// pressure on the free surface sigma_0 \[Pa\]
        #[serde(default)]
        surcharge: f64,
    },
    /// The fluid limit: no wall support, isotropic stress, `P = sigma_0 + rho_b g h / 2`.
    Hydrostatic {
        /// pressure on the free surface sigma_0 \[Pa\]
        #[serde(default)]
        surcharge: f64,
    },
}

fn default_paper_mu() -> f64 {
    0.26
}
fn default_janssen_k() -> f64 {
    0.5
}
fn default_wall_friction() -> f64 {
    0.55
}

impl Default for PressureLaw {
    /// The paper's dynamic law with mu = 0.26.
    fn default() -> Self {
        PressureLaw::Paper {
            mu: default_paper_mu(),
        }
    }
}

impl PressureLaw {
    /// Mean column pressure P \[Pa\] for a column of height `height` \[m\].
    pub fn mean_pressure(&self, ctx: &PressureContext, height: f64) -> f64 {
        let h = height.max(0.0);
        match *self {
            PressureLaw::Paper { mu } => paper_pressure(ctx, mu, h),
            PressureLaw::Janssen {
                k,
                wall_friction,
                surcharge,
            } => janssen_mean_pressure(ctx, k, wall_friction, surcharge, h),
            PressureLaw::Hydrostatic { surcharge } => {
                surcharge + 0.5 * ctx.bulk_density * ctx.gravity * h
            }
        }
    }

    /// Checks the ranges; fields are named under `model.pressure`.
    pub fn validate(&self) -> Result<()> {
        match *self {
            PressureLaw::Paper { mu } => require_positive("model.pressure.mu", mu),
            PressureLaw::Janssen {
                k,
                wall_friction,
                surcharge,
            } => {
                require_positive("model.pressure.k", k)?;
                if k > 1.0 {
                    return Err(invalid(
                        "model.pressure.k",
                        k,
                        "Janssen's ratio must lie in (0, 1]",
                    ));
                }
                require_positive("model.pressure.wall_friction", wall_friction)?;
                require_non_negative("model.pressure.surcharge", surcharge)
            }
            PressureLaw::Hydrostatic { surcharge } => {
                require_non_negative("model.pressure.surcharge", surcharge)
            }
        }
    }
}

/// The paper's law `P = rho_b g (h - gamma) / (mu (2 h / R_s + alpha))` \[Pa\], 0 for h <= gamma.
pub fn paper_pressure(ctx: &PressureContext, mu: f64, h: f64) -> f64 {
    if h <= ctx.gamma {
        return 0.0;
    }
    ctx.bulk_density * ctx.gravity * (h - ctx.gamma) / (mu * (2.0 * h / ctx.radius + ctx.alpha))
}

/// Janssen's vertical stress averaged over a column of depth `h`, times (1 + 2K)/3 \[Pa\].
///
/// `<sigma_v> = rho_b g lambda + (sigma_0 - rho_b g lambda) (lambda / h) (1 - exp(-h / lambda))`,
/// which tends to `sigma_0 + rho_b g h / 2` for h << lambda and to `rho_b g lambda` for h >> lambda.
pub fn janssen_mean_pressure(
    ctx: &PressureContext,
    k: f64,
    wall_friction: f64,
    surcharge: f64,
    h: f64,
) -> f64 {
    let (lambda, saturated) = janssen_scales(ctx, k, wall_friction);
    let x = h / lambda;
    // (1 - e^-x) / x, written with expm1 so that it stays accurate as x -> 0
    let shape = if x > 1e-12 {
        -(-x).exp_m1() / x
    } else {
        1.0 - 0.5 * x
    };
    let mean_sigma_v = saturated + (surcharge - saturated) * shape;
    (1.0 + 2.0 * k) / 3.0 * mean_sigma_v
}

/// The partial derivatives of a mean column pressure P with respect to what it depends on, at
/// fixed everything else (the radius, rho_b and alpha of the [`PressureContext`] are constants of
/// a silo).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PressureGradient {
    /// dP/dh, with respect to the column height [Pa/m]
    pub height: f64,
    /// dP/dg, with respect to the (silo frame's) gravity [Pa s^2/m]
    pub gravity: f64,
    /// dP/dsigma_0, with respect to the surcharge on the free surface [-]
    pub surcharge: f64,
    /// dP/dgamma, with respect to the paper's radicand gamma [Pa/m]
    pub gamma: f64,
}

/// The partial derivatives of [`paper_pressure`] at height `h` \[m\] (the law takes no
/// surcharge: `surcharge` is 0):
/// * `dP/dh = rho_b g (2 gamma / R_s + alpha) / (mu (2 h / R_s + alpha)^2)`,
/// * `dP/dg = rho_b (h - gamma) / (mu (2 h / R_s + alpha))` (= P / g),
/// * `dP/dgamma = -rho_b g / (mu (2 h / R_s + alpha))`,
///
/// for h > gamma, and all 0 for h <= gamma, where P is 0 (at h = gamma, the left derivative: P
/// has a kink there).
pub fn paper_pressure_gradient(ctx: &PressureContext, mu: f64, h: f64) -> PressureGradient {
    if h <= ctx.gamma {
        return PressureGradient::default();
    }
    let denominator = mu * (2.0 * h / ctx.radius + ctx.alpha);
    PressureGradient {
        height: ctx.bulk_density * ctx.gravity * (2.0 * ctx.gamma / ctx.radius + ctx.alpha)
            / (denominator * (2.0 * h / ctx.radius + ctx.alpha)),
        gravity: ctx.bulk_density * (h - ctx.gamma) / denominator,
        surcharge: 0.0,
        gamma: -ctx.bulk_density * ctx.gravity / denominator,
    }
}

/// Janssen's depth-averaging shape `(1 - exp(-x)) / x` at x = h / lambda >= 0 and its slope
/// `d/dx = (exp(-x) (1 + x) - 1) / x^2` [-] (a series below x = 1/2, where the closed form
/// cancels; -1/2 at x = 0).
fn janssen_shape_and_slope(x: f64) -> (f64, f64) {
    let shape = if x > 1e-12 {
        -(-x).exp_m1() / x
    } else {
        1.0 - 0.5 * x
    };
    let slope = if x < 0.5 {
        janssen_slope_series(x)
    } else {
        janssen_slope_closed(x)
    };
    (shape, slope)
}

/// `phi'(x)` as its series, the sum over n >= 1 of `(-1)^n n x^(n-1) / (n+1)!` (for x < 1/2
/// the 20th term is below 1e-24).
fn janssen_slope_series(x: f64) -> f64 {
    let (mut sum, mut power, mut factorial, mut sign) = (0.0, 1.0, 2.0, -1.0);
    for n in 1..=20 {
        sum += sign * n as f64 * power / factorial;
        power *= x;
        factorial *= (n + 2) as f64;
        sign = -sign;
    }
    sum
}

/// `phi'(x)` in closed form, `(exp(-x) (1 + x) - 1) / x^2` (cancels as x -> 0).
fn janssen_slope_closed(x: f64) -> f64 {
    ((-x).exp() * (1.0 + x) - 1.0) / (x * x)
}

/// The partial derivatives of [`janssen_mean_pressure`] at depth `h` >= 0 \[m\], arguments as
/// there; with `k3 = (1 + 2K) / 3`, `S = rho_b g lambda`, `x = h / lambda` and
/// `phi(x) = (1 - e^-x) / x`:
/// * `dP/dh = k3 (sigma_0 - S) phi'(x) / lambda`,
/// * `dP/dg = k3 rho_b lambda (1 - phi(x))`,
/// * `dP/dsigma_0 = k3 phi(x)`,
/// * `dP/dgamma = 0` (Janssen's law does not know the orifice).
pub fn janssen_mean_pressure_gradient(
    ctx: &PressureContext,
    k: f64,
    wall_friction: f64,
    surcharge: f64,
    h: f64,
) -> PressureGradient {
    let (lambda, saturated) = janssen_scales(ctx, k, wall_friction);
    let (shape, slope) = janssen_shape_and_slope(h / lambda);
    let k3 = (1.0 + 2.0 * k) / 3.0;
    PressureGradient {
        height: k3 * (surcharge - saturated) * slope / lambda,
        gravity: k3 * ctx.bulk_density * lambda * (1.0 - shape),
        surcharge: k3 * shape,
        gamma: 0.0,
    }
}

/// Janssen's vertical stress at depth `z` below the free surface \[Pa\].
pub fn janssen_vertical_stress(
    ctx: &PressureContext,
    k: f64,
    wall_friction: f64,
    surcharge: f64,
    z: f64,
) -> f64 {
    let (lambda, saturated) = janssen_scales(ctx, k, wall_friction);
    saturated + (surcharge - saturated) * (-z / lambda).exp()
}

/// Janssen's screening length `lambda = D_s / (4 mu_w K)` \[m\] and saturated vertical stress
/// `rho_b g lambda` \[Pa\].
pub fn janssen_scales(ctx: &PressureContext, k: f64, wall_friction: f64) -> (f64, f64) {
    let lambda = ctx.radius / (2.0 * wall_friction * k);
    (lambda, ctx.bulk_density * ctx.gravity * lambda)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx() -> PressureContext {
        PressureContext {
            radius: 0.015,
            bulk_density: 1160.0,
            gravity: 9.81,
            alpha: 3.6,
            gamma: 9.2e-3,
        }
    }

    #[test]
    fn janssen_average_matches_quadrature_of_the_profile() {
        let c = ctx();
        for &(k, mw, s0) in &[(0.5, 0.55, 0.0), (0.4, 0.3, 500.0), (0.6, 0.8, 2000.0)] {
            for &h in &[1e-4, 0.01, 0.05, 0.3] {
                // composite Simpson over the depth
                let n = 4000;
                let dz = h / n as f64;
                let mut sum = 0.0;
                for i in 0..=n {
                    let w = if i == 0 || i == n {
                        1.0
                    } else if i % 2 == 1 {
                        4.0
                    } else {
                        2.0
                    };
                    sum += w * janssen_vertical_stress(&c, k, mw, s0, i as f64 * dz);
                }
                let quad = (1.0 + 2.0 * k) / 3.0 * sum * dz / 3.0 / h;
                let closed = janssen_mean_pressure(&c, k, mw, s0, h);
                assert!((quad / closed - 1.0).abs() < 1e-10, "{quad} vs {closed}");
            }
        }
    }

    #[test]
    fn janssen_limits() {
        let c = ctx();
        let (k, mw) = (0.5, 0.55);
        let lambda = c.radius / (2.0 * mw * k);
        // shallow: hydrostatic average; deep: saturation rho_b g lambda
        let h = 1e-6;
        let shallow = janssen_mean_pressure(&c, k, mw, 0.0, h) * 3.0 / (1.0 + 2.0 * k);
        assert!((shallow / (0.5 * c.bulk_density * c.gravity * h) - 1.0).abs() < 1e-4);
        let deep = janssen_vertical_stress(&c, k, mw, 0.0, 50.0 * lambda);
        assert!((deep / (c.bulk_density * c.gravity * lambda) - 1.0).abs() < 1e-12);
        // a surcharge is screened with depth: its effect decays as exp(-z / lambda)
        let d0 = janssen_vertical_stress(&c, k, mw, 1000.0, 0.0)
            - janssen_vertical_stress(&c, k, mw, 0.0, 0.0);
        let d1 = janssen_vertical_stress(&c, k, mw, 1000.0, lambda)
            - janssen_vertical_stress(&c, k, mw, 0.0, lambda);
        assert!((d1 / d0 - (-1.0f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn paper_law_plateau_and_zero() {
        let c = ctx();
        let law = PressureLaw::default();
        assert_eq!(law.mean_pressure(&c, c.gamma), 0.0);
        assert_eq!(law.mean_pressure(&c, 0.0), 0.0);
        let plateau = c.bulk_density * c.gravity * c.radius / (2.0 * 0.26);
        assert!((law.mean_pressure(&c, 1e6) / plateau - 1.0).abs() < 1e-6);
    }
    /// Richardson-extrapolated central difference of `f` at `x` with step `h`.
    fn slope(f: impl Fn(f64) -> f64, x: f64, h: f64) -> f64 {
        let d = |h: f64| (f(x + h) - f(x - h)) / (2.0 * h);
        (4.0 * d(0.5 * h) - d(h)) / 3.0
    }

    fn close(a: f64, b: f64, scale: f64) -> bool {
        (a - b).abs() <= 1e-8 * a.abs().max(b.abs()).max(scale)
    }

    #[test]
    fn paper_pressure_gradient_matches_differences() {
        let c = ctx();
        let mu = 0.26;
        for &h in &[0.0095, 0.02, 0.1, 0.5] {
            let g = paper_pressure_gradient(&c, mu, h);
            let dh = slope(|x| paper_pressure(&c, mu, x), h, 1e-4 * h);
            let dg = slope(
                |x| paper_pressure(&PressureContext { gravity: x, ..c }, mu, h),
                c.gravity,
                1e-3,
            );
            let dgamma = slope(
                |x| paper_pressure(&PressureContext { gamma: x, ..c }, mu, h),
                c.gamma,
                1e-7,
            );
            assert!(close(g.height, dh, 1.0), "h = {h}: {} vs {dh}", g.height);
            assert!(close(g.gravity, dg, 1.0), "h = {h}: {} vs {dg}", g.gravity);
            assert!(
                close(g.gamma, dgamma, 1.0),
                "h = {h}: {} vs {dgamma}",
                g.gamma
            );
            assert_eq!(g.surcharge, 0.0);
        }
        // below gamma nothing moves P
        assert_eq!(
            paper_pressure_gradient(&c, mu, 0.5 * c.gamma),
            PressureGradient::default()
        );
    }

    #[test]
    fn janssen_gradient_matches_differences() {
        let c = ctx();
        for &(k, mw, s0) in &[(0.5, 0.55, 0.0), (0.4, 0.3, 500.0), (0.6, 0.8, 2000.0)] {
            let lambda = janssen_scales(&c, k, mw).0;
            // both sides of the series' switch at x = 1/2, and far down the column
            for &h in &[1e-5, 0.01, 0.49 * lambda, 0.51 * lambda, 0.05, 0.3] {
                let g = janssen_mean_pressure_gradient(&c, k, mw, s0, h);
                let dh = slope(|x| janssen_mean_pressure(&c, k, mw, s0, x), h, 1e-3 * h);
                let dg = slope(
                    |x| {
                        let cx = PressureContext { gravity: x, ..c };
                        janssen_mean_pressure(&cx, k, mw, s0, h)
                    },
                    c.gravity,
                    1e-3,
                );
                let ds = slope(|x| janssen_mean_pressure(&c, k, mw, x, h), s0, 1.0);
                // P changes by about rho_b g (or sigma_0) over lambda
                let scale_h = (c.bulk_density * c.gravity * lambda).max(s0) / lambda;
                assert!(
                    close(g.height, dh, scale_h),
                    "h = {h}: {} vs {dh}",
                    g.height
                );
                assert!(close(g.gravity, dg, 1.0), "h = {h}: {} vs {dg}", g.gravity);
                assert!(
                    close(g.surcharge, ds, 1.0),
                    "h = {h}: {} vs {ds}",
                    g.surcharge
                );
                assert_eq!(g.gamma, 0.0);
            }
        }
    }

    #[test]
    fn janssen_slope_series_and_closed_form_agree_where_they_meet() {
        for &x in &[0.3, 0.5, 0.7] {
            let (a, b) = (janssen_slope_series(x), janssen_slope_closed(x));
            assert!((a - b).abs() < 1e-14, "x = {x}: {a} vs {b}");
        }
        assert_eq!(janssen_shape_and_slope(0.0), (1.0, -0.5));
    }
}
