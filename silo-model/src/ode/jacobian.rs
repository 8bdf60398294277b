//! Analytic Jacobians of the flow-rate ODE with respect to its state and to the controller's
//! three actuators, for linearising `x' = f(x, u)` in a model-predictive controller.
//!
//! **Actuators** `u = (sigma_0, A, D_o)` ([`Input`]): the surcharge on the free surface \[Pa\], the
//! vibration's displacement amplitude \[m\] and the orifice (gate) diameter \[m\]. The vibration's
//! direction and frequency are hardware, not inputs: [`VibrationAxis`] takes them from the
//! scenario's `drive.vibration`, or a vertical vibration at 50 Hz when there is none. At phase
//! theta of the vibration `s = A sin(theta)` the actuators set the instantaneous [`Actuation`]
//! ([`Input::actuation`]): `s'' = -A w^2 sin(theta)` (vertical only) and `(A w)^2`.
//!
//! **Driving energy.** With h = M / (rho_b A_s), `a(h) = A(h) / (rho_b A_s)` (A the contact
//! area), g' = g + s'' and F the fluidisation energy `c_v (A w)^2` or `c_h (A w)^2`,
//!
//! `e(M, Q, u) = g' h + sigma_0 / rho_b + F - mu(I) P(h, u) a(h)`, `I ~ Q P^(-1/2)`.
//!
//! Because I is proportional to Q and to P^(-1/2), with `m1 = I dmu/dI`
//! ([`Rheology::dmu_dln_i`](crate::rheology::Rheology::dmu_dln_i)):
//! `de/dQ = -a P m1 / Q` and `d(mu P)/dP = mu - m1 / 2` at fixed Q. P moves with h, sigma_0,
//! g' and (the paper's law only) D_o through gamma and the surcharge transmission eta:
//! * paper: `P = rho_b g' (h - gamma)+ / (mu_p b) + sigma_0 (1 - eta e^(-h / lambda_s)) / (mu_p b)`,
//!   `b = 2 h / R_s + alpha`, gamma = (D_o - k d)^5 / D_o^4,
//!   eta = min(1, kappa_s (D_o - k d)^6 / (D_o^4 D_s^2)) (deta/dD_o =
//!   kappa_s (D_o - k d)^5 (2 D_o + 4 k d) / (D_o^5 D_s^2) below saturation, 0 where the min
//!   holds at 1);
//! * Janssen: its own law with sigma_0 added to its top load
//!   ([`janssen_mean_pressure_gradient`]);
//! * hydrostatic: `P = sigma_0 + sigma_law + rho_b g' h / 2`.
//!
//! P is clamped at 0 (grains carry no tension); where the clamp acts, P's derivatives are 0.
//!
//! **Quasi-static form.** Q(M, u) is the root of `F(Q) = e(M, Q, u) - c(D_o) Q^2`, with
//! `c = 1 / (2 rho_o^2 A_o^2)` (dc/dD_o = -4 c / D_o), so by the implicit function theorem
//! `dQ/dx = -(dF/dx) / (dF/dQ)`, `dF/dQ = de/dQ - 2 c Q < 0`. The state of the controller is M,
//! `dM/dt = -Q` ([`FlowJacobian::rhs`]); the solver's own state sqrt(M) is an integration
//! device.
//!
//! **Inertial form.** State (M, Q), `f = (-Q, dQ/dt)` with
//! `dQ/dt = (rho_b A_s)^2 / M [e - c Q^2 + Q^2 / (2 rho_b^2 A_s^2)]`
//! ([`FlowModel::inertial_dq_dt_under`]).
//!
//! **Cycle averages.** The controller samples far slower than the vibration: the `mean_*`
//! functions average over `nodes` equally spaced phases (midpoint rule). At A = 0 the
//! first-order effect of the silo-frame gravity, proportional to sin(theta), averages out and
//! the fluidisation is quadratic in A, so the mean sensitivity to the amplitude is 0 (to
//! rounding): a linearisation at rest cannot see the vibration actuator.

use std::f64::consts::{PI, TAU};

use super::{Actuation, CLOSED_GATE_TIME, FlowModel};
use crate::drive::{Direction, Drives};
use crate::energy;
use crate::pressure::{
    PressureGradient, PressureLaw, janssen_mean_pressure, janssen_mean_pressure_gradient,
    paper_pressure, paper_pressure_gradient,
};
use crate::rheology::inertial_number_gradient;

/// The controller's three actuators.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Input {
    /// surcharge on the free surface sigma_0 \[Pa\]
    pub surcharge: f64,
    /// vibration amplitude A \[m\] (displacement; the direction and frequency are the
    /// [`VibrationAxis`]'s)
    pub amplitude: f64,
    /// orifice (gate) diameter D_o \[m\]
    pub orifice_diameter: f64,
}

impl Input {
    /// Index of the surcharge in `dq_du` and in each row of `df_du`.
    pub const SURCHARGE: usize = 0;
    /// Index of the vibration amplitude in `dq_du` and in each row of `df_du`.
    pub const AMPLITUDE: usize = 1;
    /// Index of the orifice diameter in `dq_du` and in each row of `df_du`.
    pub const ORIFICE_DIAMETER: usize = 2;

    /// The inputs as `[sigma_0 \[Pa\], A \[m\], D_o \[m\]]`, in the order of the Jacobians' columns.
    pub fn to_array(&self) -> [f64; 3] {
        [self.surcharge, self.amplitude, self.orifice_diameter]
    }

    /// The inputs from `[sigma_0 \[Pa\], A \[m\], D_o \[m\]]`.
    pub fn from_array(u: [f64; 3]) -> Self {
        Self {
            surcharge: u[0],
            amplitude: u[1],
            orifice_diameter: u[2],
        }
    }

    /// The instantaneous drives at vibration phase `theta` \[rad\] (the silo's displacement is
    /// `A sin(theta)`): `s'' = -A w^2 sin(theta)` [m/s^2] for a vertical axis (0 for a
    /// horizontal one), `(A w)^2` [m^2/s^2] as the vertical or horizontal vibration, the
    /// surcharge and the orifice diameter as given, and no velocity-controlled piston.
    pub fn actuation(&self, axis: &VibrationAxis, theta: f64) -> Actuation {
        let w = axis.omega();
        let peak2 = (self.amplitude * w).powi(2);
        let (silo_acceleration, vertical_vibration, horizontal_vibration) = match axis.direction {
            Direction::Vertical => (
                -axis.gain * self.amplitude * w * w * theta.sin(),
                peak2,
                0.0,
            ),
            Direction::Horizontal => (0.0, 0.0, peak2),
        };
        let orifice_diameter = match axis.direction {
            Direction::Vertical => self.orifice_diameter,
            Direction::Horizontal => (self.orifice_diameter - axis.sweep * self.amplitude).max(0.0),
        };
        Actuation {
            surcharge: self.surcharge,
            orifice_diameter,
            silo_acceleration,
            vertical_vibration,
            horizontal_vibration,
            piston_speed: 0.0,
            surcharge_startup: 0.0,
        }
    }

    /// How the drives of [`Input::actuation`] move with the amplitude at phase `theta`:
    /// d(s'')/dA [1/s^2], d(vertical (A w)^2)/dA and d(horizontal (A w)^2)/dA [m/s^2], and
    /// the orifice's dD_o/dA [-] (the sweep of a horizontal vibration).
    fn actuation_slopes(&self, axis: &VibrationAxis, theta: f64) -> (f64, f64, f64, f64) {
        let w2 = axis.omega().powi(2);
        match axis.direction {
            Direction::Vertical => (
                -axis.gain * w2 * theta.sin(),
                2.0 * self.amplitude * w2,
                0.0,
                0.0,
            ),
            Direction::Horizontal => {
                let open = self.orifice_diameter - axis.sweep * self.amplitude > 0.0;
                (
                    0.0,
                    0.0,
                    2.0 * self.amplitude * w2,
                    if open { -axis.sweep } else { 0.0 },
                )
            }
        }
    }

    /// dD_o(effective)/dD_o(gate) [-]: 1 while the swept orifice is open.
    fn orifice_slope(&self, axis: &VibrationAxis) -> f64 {
        match axis.direction {
            Direction::Vertical => 1.0,
            Direction::Horizontal => {
                if self.orifice_diameter - axis.sweep * self.amplitude > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }
}

/// The direction and frequency of the silo's vibration: fixed by the shaker, not actuated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VibrationAxis {
    /// vertical or horizontal
    pub direction: Direction,
    /// frequency f \[Hz\]
    pub frequency: f64,
    /// how much of the silo frame's acceleration s'' the flow follows [-] (1: all of it; see
    /// [`FlowModel::vibration_gain`])
    pub gain: f64,
    /// c_A of a horizontal axis: the orifice the flow sees is `D_o - c_A A` [-] (see
    /// [`crate::DriveCoefficients::horizontal_orifice_sweep`]; unused for a vertical axis)
    pub sweep: f64,
}

impl VibrationAxis {
    /// The frequency assumed when a scenario has no vibration \[Hz\].
    pub const DEFAULT_FREQUENCY: f64 = 50.0;

    /// The scenario's axis: `drive.vibration`'s direction and frequency, or a vertical
    /// vibration at [`VibrationAxis::DEFAULT_FREQUENCY`] when there is none.
    pub fn from_drives(drives: &Drives) -> Self {
        drives
            .vibration
            .as_ref()
            .map_or_else(Self::default, |v| Self {
                direction: v.direction,
                frequency: v.frequency,
                gain: 1.0,
                sweep: 0.0,
            })
    }

    /// angular frequency w = 2 pi f [rad/s]
    pub fn omega(&self) -> f64 {
        TAU * self.frequency
    }

    /// The vibration phase at time `t` \[s\], `w t` reduced to [0, 2 pi) \[rad\].
    pub fn phase(&self, t: f64) -> f64 {
        (self.omega() * t).rem_euclid(TAU)
    }
}

impl Default for VibrationAxis {
    /// Vertical, at 50 Hz.
    fn default() -> Self {
        Self {
            direction: Direction::Vertical,
            frequency: Self::DEFAULT_FREQUENCY,
            gain: 1.0,
            sweep: 0.0,
        }
    }
}

/// The quasi-static flow rate and its sensitivities at one state and input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlowJacobian {
    /// flow rate Q [kg/s]
    pub q: f64,
    /// dQ/dM [1/s]
    pub dq_dm: f64,
    /// `[dQ/dsigma_0 [kg/(s Pa)], dQ/dA [kg/(s m)], dQ/dD_o [kg/(s m)]]`
    pub dq_du: [f64; 3],
}

impl FlowJacobian {
    /// The linearisation of the quasi-static state equation `dM/dt = -Q(M, u)`:
    /// `f = [-Q]` [kg/s], `df/dM = [[-dQ/dM]]` [1/s], `df/du = [[-dQ/du]]` (units of `dq_du`).
    pub fn rhs(&self) -> Linearisation<1> {
        Linearisation {
            f: [-self.q],
            df_dx: [[-self.dq_dm]],
            df_du: [self.dq_du.map(|d| -d)],
        }
    }
}

/// A right-hand side `f(x, u)` and its Jacobians at one point: `x' ~ f + df_dx dx + df_du du`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearisation<const N: usize> {
    /// f(x, u), in units of the state per second (kg/s, kg/s^2)
    pub f: [f64; N],
    /// `df_dx[i][j] = df_i / dx_j` (state (M) or (M \[kg\], Q [kg/s]))
    pub df_dx: [[f64; N]; N],
    /// `df_du[i][j] = df_i / du_j`, u = (sigma_0 \[Pa\], A \[m\], D_o \[m\]) (see [`Input`])
    pub df_du: [[f64; 3]; N],
}

impl<const N: usize> Linearisation<N> {
    /// The two Jacobians `(df/dx, df/du)`.
    pub fn jacobians(&self) -> ([[f64; N]; N], [[f64; 3]; N]) {
        (self.df_dx, self.df_du)
    }
}

/// The slope of [`paper_gamma`](super::paper_gamma) with respect to the orifice diameter,
/// `dgamma/dD_o = (D_o - k d)^4 (D_o + 4 k d) / D_o^5` [-].
pub fn paper_gamma_slope(orifice_diameter: f64, grain_diameter: f64, k: f64) -> f64 {
    let free = orifice_diameter - k * grain_diameter;
    free.powi(4) * (orifice_diameter + 4.0 * k * grain_diameter) / orifice_diameter.powi(5)
}

/// The mean pressure and its derivatives under one actuation, including the surcharge terms
/// the model adds to the closure.
struct PressureSlopes {
    /// dP/dh [Pa/m]
    height: f64,
    /// dP/dsigma_0 [-]
    surcharge: f64,
    /// dP/dg' [Pa s^2/m]
    gravity: f64,
    /// dP/dD_o [Pa/m]
    orifice_diameter: f64,
}

/// The driving energy e, the outflow coefficient c and their partial derivatives at one state,
/// with respect to the state and to the fields of [`Actuation`].
struct EnergySlopes {
    /// e [J/kg]
    e: f64,
    /// de/dM [J/kg^2]
    mass: f64,
    /// de/dQ [J s/kg^2]
    flow: f64,
    /// de/dsigma_0 [m^3/kg]
    surcharge: f64,
    /// de/ds'' \[m\]
    silo_acceleration: f64,
    /// de/d(vertical (A w)^2) [-]
    vertical_vibration: f64,
    /// de/d(horizontal (A w)^2) [-]
    horizontal_vibration: f64,
    /// de/dD_o [J/(kg m)]
    orifice_diameter: f64,
    /// c [J s^2/kg^3]
    c: f64,
    /// dc/dD_o [J s^2/(kg^3 m)]
    dc_ddo: f64,
}

impl EnergySlopes {
    /// d/du of a quantity `y` with partials `dy/dsigma_0`, `dy/ds''`, `dy/d(vert)`,
    /// `dy/d(hor)`, `dy/dD_o`, through the actuation at `input`, `theta`.
    fn chain(
        input: &Input,
        axis: &VibrationAxis,
        theta: f64,
        [ds0, dacc, dvv, dhv, ddo]: [f64; 5],
    ) -> [f64; 3] {
        let (acc_a, vv_a, hv_a, do_a) = input.actuation_slopes(axis, theta);
        [
            ds0,
            dacc * acc_a + dvv * vv_a + dhv * hv_a + ddo * do_a,
            ddo * input.orifice_slope(axis),
        ]
    }

    /// dF/du of `F = e - c Q^2` at flow rate `q`.
    fn residual_du(&self, q: f64, input: &Input, axis: &VibrationAxis, theta: f64) -> [f64; 3] {
        Self::chain(
            input,
            axis,
            theta,
            [
                self.surcharge,
                self.silo_acceleration,
                self.vertical_vibration,
                self.horizontal_vibration,
                self.orifice_diameter - q * q * self.dc_ddo,
            ],
        )
    }
}

impl FlowModel {
    /// The vibration axis of the scenario (see [`VibrationAxis::from_drives`]); the Jacobians
    /// read the amplitude as a vibration along it.
    pub fn vibration_axis(&self) -> VibrationAxis {
        let mut axis = VibrationAxis::from_drives(&self.drives);
        axis.gain = self.vibration_gain(axis.frequency);
        if axis.direction == Direction::Horizontal {
            axis.sweep = self.coefficients.horizontal_orifice_sweep;
        }
        axis
    }

    /// The scenario's actuators at time `t` \[s\]: the force-controlled piston's surcharge (0
    /// without one, or for a velocity-controlled one), the vibration's amplitude (0 without
    /// one) and the gate's diameter (the silo's own without one). With
    /// `self.vibration_axis().phase(t)`, [`Input::actuation`] gives back
    /// [`FlowModel::actuation`] wherever the amplitude is constant.
    pub fn input(&self, t: f64) -> Input {
        let d = &self.drives;
        Input {
            surcharge: d.surcharge(t),
            amplitude: d.vibration.as_ref().map_or(0.0, |v| v.amplitude.value(t)),
            orifice_diameter: d.orifice_diameter(t, self.orifice_diameter),
        }
    }

    /// The quasi-static flow rate Q [kg/s] and its analytic derivatives with respect to the mass
    /// M \[kg\] and the inputs, at vibration phase `theta` \[rad\] (along
    /// [`FlowModel::vibration_axis`]), by the implicit function theorem on
    /// `e(M, Q, u) = c(D_o) Q^2`.
    ///
    /// Where Q = 0 (the flow is arrested, or the gate is closed, D_o <= k d) every derivative is
    /// returned as 0: the derivative inside the arrested region. (At its boundary the true
    /// derivative is infinite, Q growing as the square root of the radicand.) Where P has a
    /// kink the derivative is one-sided: at h = gamma (paper's law) the one from below, where
    /// P = 0; where eta reaches 1 the saturated one; at sigma_0 = 0 the right
    /// derivative (a surcharge cannot pull).
    ///
    /// With mu(I) and no pressure (the paper's law below gamma without surcharge), I is
    /// infinite and the surcharge gain is the exact right derivative at mu = mu_2; but a
    /// surcharge s brings I down as s^(-1/2), so that gain holds only over a few mPa (mu P
    /// = mu_2 P - O(P^(3/2))): a controller stepping the load from 0 sees the secant instead.
    pub fn flow_jacobian(&self, mass: f64, input: &Input, theta: f64) -> FlowJacobian {
        let axis = self.vibration_axis();
        let act = input.actuation(&axis, theta);
        let q = self.free_flow_under(mass, &act);
        if q.is_nan() || q <= 0.0 {
            return FlowJacobian {
                q,
                dq_dm: 0.0,
                dq_du: [0.0; 3],
            };
        }
        let s = self.energy_slopes(mass, q, &act);
        let df_dq = s.flow - 2.0 * s.c * q;
        FlowJacobian {
            q,
            dq_dm: -s.mass / df_dq,
            dq_du: s.residual_du(q, input, &axis, theta).map(|d| -d / df_dq),
        }
    }

    /// [`FlowModel::flow_jacobian`] averaged over a vibration cycle: the midpoint rule on
    /// `nodes` equally spaced phases `2 pi (k + 1/2) / nodes` (at least 1). Use
    /// [`FlowJacobian::rhs`] for the cycle-averaged `dM/dt = -<Q>`. The mean is taken as the
    /// first node's value plus the mean deviation from it, so that phase-independent entries
    /// (all but dQ/dA at A = 0) come back bit for bit.
    pub fn mean_flow_jacobian(&self, mass: f64, input: &Input, nodes: usize) -> FlowJacobian {
        let pack = |j: FlowJacobian| [j.q, j.dq_dm, j.dq_du[0], j.dq_du[1], j.dq_du[2]];
        let m = cycle_mean(nodes, |theta| pack(self.flow_jacobian(mass, input, theta)));
        FlowJacobian {
            q: m[0],
            dq_dm: m[1],
            dq_du: [m[2], m[3], m[4]],
        }
    }

    /// The inertial form's right-hand side `f = (dM/dt, dQ/dt)` and its analytic Jacobians with
    /// respect to the state (M \[kg\], Q [kg/s]) and the inputs, at vibration phase `theta`
    /// \[rad\].
    ///
    /// `f` is the one the solver integrates: `dM/dt = -max(Q, 0)` (derivative -1 for Q >= 0,
    /// the right derivative at Q = 0) and `dQ/dt =`
    /// [`FlowModel::inertial_dq_dt_under`], except behind a closed gate (D_o <= k d), where
    /// `dQ/dt = -Q / 1 ms` stops the flow (its only derivative is d/dQ = -1000 /s), and at
    /// Q <= 0 with a negative balance, where dQ/dt is held at 0 (no backflow: the flow stays
    /// arrested, and every derivative of dQ/dt is 0). The
    /// dependence of mu(I) on Q has a kink at Q = 0 (I ~ |Q|): there the right derivative is
    /// returned. Below a millionth of a grain's mass the mass is clamped and d/dM is 0.
    pub fn inertial_linearisation(
        &self,
        mass: f64,
        q: f64,
        input: &Input,
        theta: f64,
    ) -> Linearisation<2> {
        let axis = self.vibration_axis();
        let act = input.actuation(&axis, theta);
        let dm_dq = if q >= 0.0 { -1.0 } else { 0.0 };
        let dm_dt = -q.max(0.0);
        if self.gate_closed(&act) {
            return Linearisation {
                f: [dm_dt, -q / CLOSED_GATE_TIME],
                df_dx: [[0.0, dm_dq], [0.0, -1.0 / CLOSED_GATE_TIME]],
                df_du: [[0.0; 3]; 2],
            };
        }
        let floor = 1e-6 * self.empty_mass;
        let m = mass.max(floor);
        let rho_a = self.bulk_density * self.section_area;
        let prefactor = rho_a * rho_a / m;
        let s = self.energy_slopes(m, q, &act);
        let bracket = s.e - s.c * q * q + 0.5 * q * q / (rho_a * rho_a);
        let d_mass = if mass >= floor {
            prefactor * (s.mass - bracket / m)
        } else {
            0.0
        };
        let d_flow = prefactor * (s.flow - 2.0 * s.c * q + q / (rho_a * rho_a));
        let d_input = s.residual_du(q, input, &axis, theta).map(|d| prefactor * d);
        if q <= 0.0 && prefactor * bracket < 0.0 {
            // an arrested flow does not run backwards: dQ/dt is held at 0
            return Linearisation {
                f: [dm_dt, 0.0],
                df_dx: [[0.0, dm_dq], [0.0, 0.0]],
                df_du: [[0.0; 3], [0.0; 3]],
            };
        }
        Linearisation {
            f: [dm_dt, self.inertial_dq_dt_under(mass, q, &act)],
            df_dx: [[0.0, dm_dq], [d_mass, d_flow]],
            df_du: [[0.0; 3], d_input],
        }
    }

    /// The Jacobians of [`FlowModel::inertial_linearisation`]: `(df/d(M, Q), df/du)`, rows
    /// (dM/dt [kg/s], dQ/dt [kg/s^2]), columns (M \[kg\], Q [kg/s]) and
    /// (sigma_0 \[Pa\], A \[m\], D_o \[m\]).
    pub fn inertial_jacobian(
        &self,
        mass: f64,
        q: f64,
        input: &Input,
        theta: f64,
    ) -> ([[f64; 2]; 2], [[f64; 3]; 2]) {
        self.inertial_linearisation(mass, q, input, theta)
            .jacobians()
    }

    /// [`FlowModel::inertial_linearisation`] averaged over a vibration cycle (the midpoint rule
    /// on `nodes` phases, as [`FlowModel::mean_flow_jacobian`]).
    pub fn mean_inertial_linearisation(
        &self,
        mass: f64,
        q: f64,
        input: &Input,
        nodes: usize,
    ) -> Linearisation<2> {
        let pack = |l: Linearisation<2>| {
            let mut v = [0.0; 12];
            v[..2].copy_from_slice(&l.f);
            v[2..4].copy_from_slice(&l.df_dx[0]);
            v[4..6].copy_from_slice(&l.df_dx[1]);
            v[6..9].copy_from_slice(&l.df_du[0]);
            v[9..].copy_from_slice(&l.df_du[1]);
            v
        };
        let v = cycle_mean(nodes, |theta| {
            pack(self.inertial_linearisation(mass, q, input, theta))
        });
        Linearisation {
            f: [v[0], v[1]],
            df_dx: [[v[2], v[3]], [v[4], v[5]]],
            df_du: [[v[6], v[7], v[8]], [v[9], v[10], v[11]]],
        }
    }

    /// The cycle-averaged Jacobians `(df/d(M, Q), df/du)` of
    /// [`FlowModel::mean_inertial_linearisation`].
    pub fn mean_inertial_jacobian(
        &self,
        mass: f64,
        q: f64,
        input: &Input,
        nodes: usize,
    ) -> ([[f64; 2]; 2], [[f64; 3]; 2]) {
        self.mean_inertial_linearisation(mass, q, input, nodes)
            .jacobians()
    }

    /// P's derivatives at mass `mass` under `act`, mirroring [`FlowModel::pressure_under`].
    fn pressure_slopes(&self, mass: f64, act: &Actuation) -> PressureSlopes {
        let ctx = self.context(act);
        let h = self.height(mass);
        let s0 = act.surcharge;
        let (raw, own, surcharge_height, surcharge, eta_slope) = match self.pressure {
            PressureLaw::Paper { mu } => {
                let b = 2.0 * h / ctx.radius + ctx.alpha;
                let c = &self.coefficients;
                let (eta, deta_ddo) = self.surcharge_efficiency(act.orifice_diameter);
                let lambda = c.screening_length * 2.0 * self.radius;
                let phi = act.surcharge_startup;
                let screen = (-h / lambda).exp();
                let unscreened = phi + (1.0 - phi) * screen;
                let share = eta * unscreened;
                // -d(share)/dh
                let fall = eta * (1.0 - phi) * screen / lambda;
                // the surcharge term sigma_0 (1 - share) / (mu b), present for sigma_0 > 0
                // (the right derivative in sigma_0 at 0)
                let (extra, extra_h, extra_s0, extra_do) = if s0 >= 0.0 {
                    let per = (1.0 - share) / (mu * b);
                    let per_h = (fall * b - (1.0 - share) * 2.0 / ctx.radius) / (mu * b * b);
                    let per_do = -unscreened * deta_ddo / (mu * b);
                    (s0 * per, s0 * per_h, per, s0 * per_do)
                } else {
                    (0.0, 0.0, 0.0, 0.0)
                };
                let g = paper_pressure_gradient(&ctx, mu, h);
                let dgamma =
                    paper_gamma_slope(act.orifice_diameter, self.grain_diameter, self.beverloo_k);
                (
                    paper_pressure(&ctx, mu, h) + extra,
                    g,
                    extra_h,
                    extra_s0,
                    g.gamma * dgamma + extra_do,
                )
            }
            PressureLaw::Janssen {
                k,
                wall_friction,
                surcharge,
            } => {
                let top = surcharge + s0;
                let g = janssen_mean_pressure_gradient(&ctx, k, wall_friction, top, h);
                (
                    janssen_mean_pressure(&ctx, k, wall_friction, top, h),
                    g,
                    0.0,
                    g.surcharge,
                    0.0,
                )
            }
            PressureLaw::Hydrostatic { surcharge } => {
                let g = PressureGradient {
                    height: 0.5 * ctx.bulk_density * ctx.gravity,
                    gravity: 0.5 * ctx.bulk_density * h,
                    surcharge: 1.0,
                    gamma: 0.0,
                };
                (
                    surcharge + s0 + 0.5 * ctx.bulk_density * ctx.gravity * h,
                    g,
                    0.0,
                    1.0,
                    0.0,
                )
            }
        };
        if raw < 0.0 {
            // the clamp P = max(P, 0) holds: nothing near moves P
            return PressureSlopes {
                height: 0.0,
                surcharge: 0.0,
                gravity: 0.0,
                orifice_diameter: 0.0,
            };
        }
        PressureSlopes {
            height: own.height + surcharge_height,
            surcharge,
            gravity: own.gravity,
            orifice_diameter: eta_slope,
        }
    }

    /// e, c and their partial derivatives at (M, Q) under `act` (see the module's notes).
    fn energy_slopes(&self, mass: f64, q: f64, act: &Actuation) -> EnergySlopes {
        let col = self.column(mass, q, act);
        let e = self.driving_energy_of(&col, act);
        let v1 = self.velocity(1.0);
        // h and the gravity term's M are clamped at M = 0 (the right derivative there)
        let dh_dm = if mass >= 0.0 { v1 } else { 0.0 };
        let a = energy::contact_area(self.radius, col.height, self.alpha) * v1;
        let da_dh = 2.0 * PI * self.radius * v1;
        let p = self.pressure_slopes(mass, act);
        // horizontal shaking scales mu(I) by a factor (col.mu carries it already)
        let factor = self.friction_factor(act);
        let m1 = factor * self.rheology.dmu_dln_i(col.inertial_number);
        // d(mu P)/dP at fixed Q: mu + P dmu/dI dI/dP = mu - m1 / 2
        let dmup_dp = col.mu - 0.5 * m1;
        let flow = if q != 0.0 {
            // dmu/dQ = m1 / Q (I ~ |Q|)
            -a * col.pressure * m1 / q
        } else if col.pressure > 0.0 {
            // at rest the right derivative: dmu/dI (0+) dI/dv (0+) dv/dQ
            let (di_dv, _) = inertial_number_gradient(
                0.0,
                self.radius,
                self.grain_diameter,
                col.pressure,
                self.grain_density,
            );
            -a * col.pressure * factor * self.rheology.dmu_di(0.0) * di_dv * v1
        } else {
            0.0
        };
        let c = self.outflow_coefficient_for(act.orifice_diameter);
        EnergySlopes {
            e,
            mass: (col.gravity - a * dmup_dp * p.height - col.mu * col.pressure * da_dh) * dh_dm,
            flow,
            surcharge: self.section_area * v1 - a * dmup_dp * p.surcharge,
            silo_acceleration: col.mass * v1 - a * dmup_dp * p.gravity,
            vertical_vibration: self.coefficients.vertical_vibration,
            // d/d(A w)^2 of c_h (A w)^2 - mu_0 P a / (1 + c_mu (A w)^2 / (g d))
            horizontal_vibration: self.coefficients.horizontal_vibration
                + col.mu * col.pressure * a * factor * self.coefficients.horizontal_friction
                    / (self.gravity * self.grain_diameter),
            orifice_diameter: -a * dmup_dp * p.orifice_diameter,
            c,
            dc_ddo: -4.0 * c / act.orifice_diameter,
        }
    }
}

/// The mean of `f` over `nodes` (at least 1) phases `2 pi (k + 1/2) / nodes`, taken as the
/// first value plus the mean deviation from it (exact where `f` does not depend on the phase).
fn cycle_mean<const K: usize>(nodes: usize, f: impl Fn(f64) -> [f64; K]) -> [f64; K] {
    let n = nodes.max(1);
    let step = TAU / n as f64;
    let first = f(0.5 * step);
    let mut deviation = [0.0; K];
    for k in 1..n {
        let v = f((k as f64 + 0.5) * step);
        for (d, (x, x0)) in deviation.iter_mut().zip(v.iter().zip(&first)) {
            *d += x - x0;
        }
    }
    let mut mean = first;
    for (m, d) in mean.iter_mut().zip(&deviation) {
        *m += d / n as f64;
    }
    mean
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ode::paper_gamma;

    #[test]
    fn gamma_slope_matches_differences() {
        for &d_o in &[0.0016, 0.005, 0.010, 0.015] {
            let h = 1e-6 * d_o;
            let fd =
                (paper_gamma(d_o + h, 1e-3, 1.4) - paper_gamma(d_o - h, 1e-3, 1.4)) / (2.0 * h);
            let exact = paper_gamma_slope(d_o, 1e-3, 1.4);
            assert!(
                (fd / exact - 1.0).abs() < 1e-7,
                "D_o = {d_o}: {fd} vs {exact}"
            );
        }
    }

    #[test]
    fn cycle_mean_integrates_a_cycle_and_keeps_constants() {
        // midpoint rule: exact for sin^2 with 3+ nodes, and 0.1 kept bit for bit
        let m = cycle_mean(7, |t| [t.sin().powi(2), 0.1, t.sin()]);
        assert!((m[0] - 0.5).abs() < 1e-15);
        assert_eq!(m[1], 0.1);
        assert!(m[2].abs() < 1e-15);
        assert_eq!(cycle_mean(0, |t| [t]), [PI]);
    }
}
