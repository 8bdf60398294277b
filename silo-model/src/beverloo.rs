//! Beverloo's rule, `Q = C rho_b sqrt(g) (D_o - k d)^(5/2)` (Beverloo, Leniger & van de Velde,
//! Chem. Eng. Sci. 15, 260 (1961); C about 0.58, k about 1.4), and its least-squares fit of C and k.

use crate::error::{ModelError, Result, require_positive};
use crate::fit::{levenberg_marquardt, linear_regression};

/// Beverloo's mass flow rate [kg/s]; 0 when the effective orifice D_o - k d is not positive.
///
/// * `c` — prefactor C [-]; `bulk_density` — rho_b [kg/m^3]; `gravity` — g [m/s^2];
///   `orifice_diameter` — D_o \[m\]; `k` — empty-annulus factor [-]; `grain_diameter` — d \[m\]
pub fn flow_rate(
    c: f64,
    bulk_density: f64,
    gravity: f64,
    orifice_diameter: f64,
    k: f64,
    grain_diameter: f64,
) -> f64 {
    let free = orifice_diameter - k * grain_diameter;
    if free <= 0.0 {
        return 0.0;
    }
    c * bulk_density * gravity.sqrt() * free.powf(2.5)
}

/// Beverloo's C and k fitted to measured (D_o, Q) pairs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeverlooFit {
    /// prefactor C [-]
    pub c: f64,
    /// standard error of C
    pub c_stderr: f64,
    /// empty-annulus factor k [-]
    pub k: f64,
    /// standard error of k
    pub k_stderr: f64,
    /// RMS of the relative residuals Q_fit / Q - 1
    pub rms_relative: f64,
}

/// Fits C and k to (D_o \[m\], Q [kg/s]) pairs by least squares on the relative residuals, starting
/// from the straight line `Q^(2/5) = (C rho_b sqrt g)^(2/5) (D_o - k d)`.
pub fn fit(
    points: &[(f64, f64)],
    bulk_density: f64,
    gravity: f64,
    grain_diameter: f64,
) -> Result<BeverlooFit> {
    require_positive("bulk_density", bulk_density)?;
    require_positive("gravity", gravity)?;
    require_positive("grain_diameter", grain_diameter)?;
    if points.len() < 3 {
        return Err(ModelError::Fit(format!(
            "Beverloo's C and k need at least 3 (D_o, Q) points, got {}",
            points.len()
        )));
    }
    for &(d, q) in points {
        require_positive("orifice_diameter", d)?;
        require_positive("flow_rate", q)?;
    }
    // linearised start: y = Q^(2/5) = a D_o + b
    let xs: Vec<f64> = points.iter().map(|p| p.0).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.1.powf(0.4)).collect();
    let (a, b) = linear_regression(&xs, &ys).ok_or_else(|| {
        ModelError::Fit("all points have the same orifice diameter: k cannot be fitted".into())
    })?;
    if a <= 0.0 {
        return Err(ModelError::Fit(
            "the flow rate does not grow with the orifice diameter".into(),
        ));
    }
    let c0 = a.powf(2.5) / (bulk_density * gravity.sqrt());
    let k0 = -b / (a * grain_diameter);
    let lsq = levenberg_marquardt(points.len(), &[c0, k0], |p, r| {
        for (k, &(d, q)) in points.iter().enumerate() {
            r[k] = flow_rate(p[0], bulk_density, gravity, d, p[1], grain_diameter) / q - 1.0;
        }
    })?;
    Ok(BeverlooFit {
        c: lsq.params[0],
        c_stderr: lsq.stderr[0],
        k: lsq.params[1],
        k_stderr: lsq.stderr[1],
        rms_relative: lsq.rms_residual,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn five_halves_scaling() {
        let q1 = flow_rate(0.58, 1160.0, 9.81, 0.0114, 1.4, 0.001);
        let q2 = flow_rate(0.58, 1160.0, 9.81, 0.0014 + 2.0 * 0.01, 1.4, 0.001);
        assert!((q2 / q1 - 2f64.powf(2.5)).abs() < 1e-12);
        assert_eq!(flow_rate(0.58, 1160.0, 9.81, 0.001, 1.4, 0.001), 0.0);
    }

    #[test]
    fn fit_recovers_exact_parameters() {
        let pts: Vec<(f64, f64)> = [0.005, 0.006, 0.0075, 0.01, 0.015]
            .iter()
            .map(|&d| (d, flow_rate(0.61, 1120.0, 9.81, d, 1.55, 0.001)))
            .collect();
        let f = fit(&pts, 1120.0, 9.81, 0.001).unwrap();
        assert!((f.c - 0.61).abs() < 1e-7, "{f:?}");
        assert!((f.k - 1.55).abs() < 1e-6, "{f:?}");
        assert!(f.rms_relative < 1e-9);
    }
}
