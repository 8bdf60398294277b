//! Time scales of the Hertz contact, for choosing and checking the DEM time step.

/// Rayleigh time of a sphere, `T_R = pi r sqrt(rho / G) / (0.1631 nu + 0.8766)` \[s\], with
/// `G = E / (2 (1 + nu))` (the usual DEM estimate, e.g. LIGGGHTS and Thornton, "Granular
/// Dynamics, Contact Mechanics and Particle System Simulations", 2015).
///
/// * `radius` — sphere radius r \[m\]; `density` — rho \[kg/m^3\]; `youngs_modulus` — E \[Pa\];
///   `poisson_ratio` — nu \[-\]
pub fn rayleigh_time(radius: f64, density: f64, youngs_modulus: f64, poisson_ratio: f64) -> f64 {
    let shear_modulus = youngs_modulus / (2.0 * (1.0 + poisson_ratio));
    std::f64::consts::PI * radius * (density / shear_modulus).sqrt()
        / (0.1631 * poisson_ratio + 0.8766)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn silo_mini_rayleigh_time() {
        // SPEC.md of silo-mini: d = 2 mm, rho = 2000, E = 5e6, nu = 0.3 -> 1.0947e-4 s
        let t = rayleigh_time(0.001, 2000.0, 5e6, 0.3);
        assert!((t / 1.0947e-4 - 1.0).abs() < 1e-3, "{t}");
        // scales as r sqrt(rho / E)
        let t2 = rayleigh_time(0.002, 8000.0, 5e6, 0.3);
        assert!((t2 / t - 4.0).abs() < 1e-12);
    }
}
