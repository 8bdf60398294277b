//! The power terms of the paper's energy balance (Madrid, Darias & Pugnaloni 2017, the balance
//! `W_g = dK_in/dt + W_out + dE/dt + W_D`), each its own small function so that a DEM energy budget
//! can be set beside the model term by term. All powers are in watts.
//!
//! The column moves as a plug: every grain in the silo descends at `v = Q / (rho_b A_s)`, and the
//! grains leave the orifice at `v_o = Q / (rho_o A_o)`.

/// Mean downward velocity of the column for a mass flow rate `q` [m/s]: `v = Q / (rho_b A_s)`.
pub fn column_velocity(q: f64, bulk_density: f64, section_area: f64) -> f64 {
    q / (bulk_density * section_area)
}

/// Exit velocity at the orifice [m/s]: `v_o = Q / (rho_o A_o)`.
pub fn orifice_velocity(q: f64, orifice_density: f64, orifice_area: f64) -> f64 {
    q / (orifice_density * orifice_area)
}

/// Gravity power on the grains in the silo, `W_g = M g v` (the paper's W_g) \[W\].
///
/// * `mass` — mass in the silo M \[kg\]; `gravity` — g [m/s^2]; `v` — column velocity [m/s]
pub fn gravity_power(mass: f64, gravity: f64, v: f64) -> f64 {
    mass * gravity * v
}

/// Kinetic energy carried out of the orifice per unit time, `W_out = Q v_o^2 / 2` (the paper's
/// W_out) \[W\].
///
/// * `q` — mass flow rate [kg/s]; `v_o` — exit velocity [m/s]
pub fn outflow_power(q: f64, v_o: f64) -> f64 {
    0.5 * q * v_o * v_o
}

/// Contact area between the flowing column and the rest of the system, `A = 2 pi R_s z + alpha pi
/// R_s^2` (the paper's A(t)): the cylinder wall wetted by a column of height z, plus an effective
/// bottom area alpha times the cross-section [m^2].
pub fn contact_area(radius: f64, height: f64, alpha: f64) -> f64 {
    std::f64::consts::PI * radius * (2.0 * height + alpha * radius)
}

/// Frictional dissipation, `W_D = mu(I) P A v` (the paper's W_D) \[W\].
///
/// * `mu` — effective friction [-]; `pressure` — mean column pressure P \[Pa\];
///   `area` — contact area A [m^2]; `v` — column velocity [m/s]
pub fn dissipation_power(mu: f64, pressure: f64, area: f64, v: f64) -> f64 {
    mu * pressure * area * v
}

/// Power a piston injects through the free surface, `W_p = F v_s` with `v_s` the free surface's
/// downward velocity, equal to the column velocity (Madrid, Darias & Pugnaloni, EPL 2018:
/// forced flow; per unit mass discharged, `sigma_0 / rho_b`) \[W\].
///
/// * `force` — downward force on the free surface \[N\]; `v_s` — its velocity [m/s]
pub fn piston_power(force: f64, v_s: f64) -> f64 {
    force * v_s
}

/// Power that vibration's fluidisation injects, `W_f = e_f Q`, with `e_f` the energy per unit
/// mass discharged, `c (A w)^2` (calibrated against the DEM: Janda et al. EPL 2009 find gentle
/// vibration barely changes Q; Pascot et al. 2020 find either sign at stronger shaking) \[W\].
///
/// * `energy_per_mass` — e_f [J/kg]; `q` — mass flow rate [kg/s]
pub fn fluidisation_power(energy_per_mass: f64, q: f64) -> f64 {
    energy_per_mass * q
}

/// Kinetic energy of the grains inside the silo, `K_in = M v^2 / 2` \[J\].
pub fn internal_kinetic_energy(mass: f64, v: f64) -> f64 {
    0.5 * mass * v * v
}

/// Rate of change of the internal kinetic energy (the paper's dK_in/dt) \[W\]:
/// `d(M v^2 / 2)/dt = (dM/dt) v^2 / 2 + M v dv/dt`.
///
/// * `mass` — M \[kg\]; `dmass_dt` — dM/dt [kg/s]; `v` — column velocity [m/s];
///   `dv_dt` — its rate of change [m/s^2]
pub fn internal_kinetic_rate(mass: f64, dmass_dt: f64, v: f64, dv_dt: f64) -> f64 {
    0.5 * dmass_dt * v * v + mass * v * dv_dt
}

/// One evaluation of every term of the balance at a state, \[W\] each.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PowerBalance {
    /// gravity power W_g (in the lab's gravity g)
    pub gravity: f64,
    /// power of the piston on the free surface W_p = F v_s
    pub forcing: f64,
    /// power of vibration: the silo frame's pseudo-force M s_z'' v plus fluidisation
    pub vibration: f64,
    /// rate of change of the internal kinetic energy dK_in/dt (0 in the quasi-static form)
    pub kinetic_rate: f64,
    /// kinetic energy carried out W_out
    pub outflow: f64,
    /// rate of change of the elastic energy dE/dt (neglected by the model: 0)
    pub elastic_rate: f64,
    /// frictional dissipation W_D
    pub dissipation: f64,
}

impl PowerBalance {
    /// What the balance fails to close by,
    /// `W_g + W_p + W_v - dK_in/dt - W_out - dE/dt - W_D` \[W\]; zero on an exact solution.
    pub fn residual(&self) -> f64 {
        self.gravity + self.forcing + self.vibration
            - self.kinetic_rate
            - self.outflow
            - self.elastic_rate
            - self.dissipation
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinetic_rate_is_the_derivative_of_kinetic_energy() {
        // M(t) = 1 - 0.3 t, v(t) = 0.2 + 0.5 t^2; compare with a central difference
        let m = |t: f64| 1.0 - 0.3 * t;
        let v = |t: f64| 0.2 + 0.5 * t * t;
        let t = 0.7;
        let h = 1e-5;
        let fd = (internal_kinetic_energy(m(t + h), v(t + h))
            - internal_kinetic_energy(m(t - h), v(t - h)))
            / (2.0 * h);
        let exact = internal_kinetic_rate(m(t), -0.3, v(t), t);
        assert!((fd - exact).abs() < 1e-9);
    }

    #[test]
    fn contact_area_is_wall_plus_alpha_bottoms() {
        let r: f64 = 0.015;
        let a = contact_area(r, 0.1, 3.6);
        let wall = 2.0 * std::f64::consts::PI * r * 0.1;
        let bottom = std::f64::consts::PI * r * r;
        assert!((a - wall - 3.6 * bottom).abs() < 1e-15);
    }
}
