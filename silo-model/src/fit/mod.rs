//! Calibration: least squares, and the model calibrated and validated on traces of runs.
//!
//! This module holds the least-squares tools: a small Levenberg-Marquardt solver for models
//! with a handful of parameters ([`levenberg_marquardt`]), a straight line
//! ([`linear_regression`]), the fit of alpha in the paper's pressure law ([`fit_paper_alpha`];
//! Madrid, Darias & Pugnaloni 2017) and (through [`crate::beverloo`]) the fit of Beverloo's C
//! and k. Written here rather than taken from a crate: the problems have one to a few
//! parameters, the solver is forty lines on nalgebra, and the standard errors must come out
//! with it.
//!
//! Its submodules calibrate the model against runs (the DEM's, or any measured discharge):
//!
//! * [`trace`] — one run as the calibration sees it ([`trace::Trace`]: mass and column
//!   pressure against time, the scenario, what the run is for), read from and written to a run
//!   folder (`trace.csv`, `scenario.toml`, `run.toml`), and the windowed flow rate it is
//!   compared by.
//! * [`calibrate`] — the fit steps: alpha, rho_o / rho_b and Beverloo's k on the undriven runs,
//!   then each drive's coefficients on the runs that carry it, against each run's own undriven
//!   reference ([`calibrate::calibrate`], giving a [`calibrate::Calibration`]).
//! * [`validate`] — the calibrated model against every run: validation rows, ensembles of
//!   realisations, each drive's effect against its reference flow, the DEM's scatter of an
//!   effect from its null runs and each validation effect checked against it; their tables and
//!   CSV files.
//!
//! [`pipeline`] runs them all on a set of traces and gives a [`Report`]: the calibrated model,
//! the fitted parameters with their standard errors, the validation rows, the ensembles, the
//! null runs' scatter and the effect checks with their summary. `silo fit` and the drive_sweep
//! example both call it.
//!
//! Their errors are [`FitError`]s, each naming the file, the run or the field.

use nalgebra::{DMatrix, DVector};

use crate::error::{ModelError, Result};
use crate::pressure::{PressureContext, paper_pressure};

pub mod calibrate;
mod error;
mod report;
pub mod trace;
pub mod validate;

pub use error::FitError;
pub use report::{Report, pipeline};

/// The result of a least-squares fit.
#[derive(Debug, Clone, PartialEq)]
pub struct LeastSquares {
    /// best-fit parameters
    pub params: Vec<f64>,
    /// standard errors `sqrt(diag(s^2 (J^T J)^-1))`, with `s^2 = SSR / (n - p)`
    pub stderr: Vec<f64>,
    /// residuals at the best fit, in the units the residual function returns
    pub residuals: Vec<f64>,
    /// root-mean-square residual
    pub rms_residual: f64,
    /// iterations used
    pub iterations: usize,
}

/// Minimises `sum r_i(p)^2` from `p0` by Levenberg-Marquardt with a central-difference Jacobian.
///
/// `residuals(p, r)` fills `r` (length `n`). Needs more data than parameters (the standard errors
/// are undefined otherwise).
pub fn levenberg_marquardt<F>(n: usize, p0: &[f64], residuals: F) -> Result<LeastSquares>
where
    F: Fn(&[f64], &mut [f64]),
{
    levenberg_marquardt_with_step(n, p0, 1e-6, 1e-8, residuals)
}

/// [`levenberg_marquardt`] with the difference quotients' step `rel_step * max(|p|, floor)`:
/// residuals computed by an adaptive integrator need a step well above its tolerance (1e-3
/// for an ODE solved to 1e-10).
pub fn levenberg_marquardt_with_step<F>(
    n: usize,
    p0: &[f64],
    rel_step: f64,
    floor: f64,
    residuals: F,
) -> Result<LeastSquares>
where
    F: Fn(&[f64], &mut [f64]),
{
    let np = p0.len();
    if n <= np {
        return Err(ModelError::Fit(format!(
            "{n} data points cannot fit {np} parameters with standard errors (need more points than parameters)"
        )));
    }
    let eval = |p: &[f64]| {
        let mut r = vec![0.0; n];
        residuals(p, &mut r);
        DVector::from_vec(r)
    };
    let jacobian = |p: &[f64]| {
        let mut j = DMatrix::zeros(n, np);
        let mut pp = p.to_vec();
        for k in 0..np {
            let h = rel_step * p[k].abs().max(floor);
            pp[k] = p[k] + h;
            let rp = eval(&pp);
            pp[k] = p[k] - h;
            let rm = eval(&pp);
            pp[k] = p[k];
            j.set_column(k, &((rp - rm) / (2.0 * h)));
        }
        j
    };
    let mut p = p0.to_vec();
    let mut r = eval(&p);
    if r.iter().any(|x| !x.is_finite()) {
        return Err(ModelError::Fit(
            "residuals are not finite at the initial guess".into(),
        ));
    }
    let mut ssr = r.norm_squared();
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for it in 0..200 {
        iterations = it + 1;
        let j = jacobian(&p);
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        let mut improved = false;
        for _ in 0..30 {
            let mut a = jtj.clone();
            for k in 0..np {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-300);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                lambda *= 10.0;
                continue;
            };
            let trial: Vec<f64> = p.iter().zip(step.iter()).map(|(x, d)| x + d).collect();
            let rt = eval(&trial);
            let st = rt.norm_squared();
            if st.is_finite() && st <= ssr {
                let rel = (ssr - st) / ssr.max(1e-300);
                let small_step = step
                    .iter()
                    .zip(p.iter())
                    .all(|(d, x)| d.abs() <= 1e-12 * x.abs().max(1e-12));
                p = trial;
                r = rt;
                ssr = st;
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                if rel < 1e-15 || small_step {
                    return finish(n, p, r, ssr, iterations, &jacobian);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    finish(n, p, r, ssr, iterations, &jacobian)
}

fn finish(
    n: usize,
    p: Vec<f64>,
    r: DVector<f64>,
    ssr: f64,
    iterations: usize,
    jacobian: &dyn Fn(&[f64]) -> DMatrix<f64>,
) -> Result<LeastSquares> {
    let np = p.len();
    let j = jacobian(&p);
    // a parameter the data cannot fix (singular normal equations) gets an infinite error
    let s2 = ssr / (n - np) as f64;
    let stderr = match (j.transpose() * &j).try_inverse() {
        Some(cov) => (0..np)
            .map(|k| (s2 * cov[(k, k)]).max(0.0).sqrt())
            .collect(),
        None => vec![f64::INFINITY; np],
    };
    Ok(LeastSquares {
        params: p,
        stderr,
        rms_residual: (ssr / n as f64).sqrt(),
        residuals: r.iter().copied().collect(),
        iterations,
    })
}

/// Ordinary least-squares line `y = a x + b` through the points; None when all x are equal.
pub fn linear_regression(xs: &[f64], ys: &[f64]) -> Option<(f64, f64)> {
    let n = xs.len().min(ys.len()) as f64;
    let mx = xs.iter().sum::<f64>() / n;
    let my = ys.iter().sum::<f64>() / n;
    let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
    if sxx.is_nan() || sxx <= 0.0 {
        return None;
    }
    let sxy: f64 = xs.iter().zip(ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let a = sxy / sxx;
    Some((a, my - a * mx))
}

/// A one-parameter fit: value, standard error, RMS residual.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamFit {
    /// best-fit value
    pub value: f64,
    /// its standard error
    pub stderr: f64,
    /// RMS residual, in the units of the data
    pub rms_residual: f64,
}

/// Fits alpha of the paper's pressure law `P = rho_b g (h - gamma) / (mu (2 h / R_s + alpha))` to
/// measured (M \[kg\], P \[Pa\]) pairs, mu and gamma fixed (ordinary least squares on P).
///
/// `ctx` gives R_s, rho_b, g and gamma (its own alpha is ignored); `alpha0` is the starting guess.
pub fn fit_paper_alpha(
    points: &[(f64, f64)],
    ctx: &PressureContext,
    mu: f64,
    alpha0: f64,
) -> Result<ParamFit> {
    if let Some((m, p)) = points
        .iter()
        .find(|(m, p)| !(m.is_finite() && p.is_finite()))
    {
        return Err(ModelError::Fit(format!(
            "non-finite data point (M = {m}, P = {p})"
        )));
    }
    let area = std::f64::consts::PI * ctx.radius * ctx.radius;
    let heights: Vec<f64> = points
        .iter()
        .map(|(m, _)| m / (ctx.bulk_density * area))
        .collect();
    let lsq = levenberg_marquardt(points.len(), &[alpha0], |p, r| {
        let mut c = *ctx;
        c.alpha = p[0];
        for (k, (h, (_, pd))) in heights.iter().zip(points).enumerate() {
            r[k] = paper_pressure(&c, mu, *h) - pd;
        }
    })?;
    Ok(ParamFit {
        value: lsq.params[0],
        stderr: lsq.stderr[0],
        rms_residual: lsq.rms_residual,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_line_and_its_standard_errors() {
        // y = 2 + 3 x with alternating +-0.1 noise: the LM result is the linear regression
        let xs: Vec<f64> = (0..20).map(|i| i as f64 * 0.5).collect();
        let ys: Vec<f64> = xs
            .iter()
            .enumerate()
            .map(|(i, x)| 2.0 + 3.0 * x + if i % 2 == 0 { 0.1 } else { -0.1 })
            .collect();
        let fit = levenberg_marquardt(xs.len(), &[0.0, 1.0], |p, r| {
            for k in 0..xs.len() {
                r[k] = p[0] + p[1] * xs[k] - ys[k];
            }
        })
        .unwrap();
        // closed-form regression
        let n = xs.len() as f64;
        let mx = xs.iter().sum::<f64>() / n;
        let my = ys.iter().sum::<f64>() / n;
        let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
        let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
        let b = sxy / sxx;
        let a = my - b * mx;
        assert!((fit.params[0] - a).abs() < 1e-8 && (fit.params[1] - b).abs() < 1e-9);
        let ssr: f64 = xs
            .iter()
            .zip(&ys)
            .map(|(x, y)| (y - a - b * x).powi(2))
            .sum();
        let se_b = (ssr / (n - 2.0) / sxx).sqrt();
        assert!((fit.stderr[1] / se_b - 1.0).abs() < 1e-5);
    }

    #[test]
    fn too_few_points_is_an_error() {
        assert!(levenberg_marquardt(1, &[1.0], |p, r| r[0] = p[0]).is_err());
    }
}
