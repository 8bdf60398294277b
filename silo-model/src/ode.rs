//! The flow-rate ODE, built from the power terms of [`crate::energy`] and solved with
//! ode_solvers' Dopri5.
//!
//! Dividing the balance `W_g = dK_in/dt + W_out + W_D` by the flow rate Q leaves energies per unit
//! mass discharged, because every term but W_out is linear in the column velocity
//! `v = Q / (rho_b A_s)` and `W_out = Q^3 / (2 rho_o^2 A_o^2)`:
//!
//! * the *driving* energy `e(M, Q) = (W_g - W_D) / Q = g h - mu(I) P A / (rho_b A_s)` [J/kg],
//!   with h = M / (rho_b A_s) the column height; e / g is the paper's radicand \[m\];
//! * the outflow coefficient `c = W_out / Q^3 = 1 / (2 rho_o^2 A_o^2)`.
//!
//! **Quasi-static form** (dK_in/dt neglected; the paper's Eq. for dM/dt): `e(M, Q) = c Q^2`, so
//! `dM/dt = -Q = -rho_o A_o sqrt(2 e)`, which is
//! `-(pi sqrt2 / 4) rho_o sqrt(g) D_o^2 [h - mu P / g (2 pi R_s M / (rho_b^2 A_s^2) + alpha / rho_b)]^(1/2)`.
//! With mu(I) the equation is implicit in Q and solved by a bracketed root search (e falls with Q).
//!
//! **Inertial form** (dK_in/dt kept, `K_in = M v^2 / 2`): with dM/dt = -Q,
//! `dK_in/dt = -Q v^2 / 2 + M v dv/dt`, and the balance divided by Q gives
//! `dQ/dt = (rho_b A_s)^2 / M [e(M, Q) - c Q^2 + Q^2 / (2 rho_b^2 A_s^2)]`, started from rest. Its
//! transient lasts about `M rho_o^2 A_o^2 / (rho_b^2 A_s^2 Q)`, which vanishes as the silo widens:
//! the paper's argument for dropping dK_in/dt.
//!
//! **Drives** ([`crate::drive`]) enter `e` as further energies per unit mass discharged, each
//! derived from its power in the balance:
//! * *piston* (force control, surcharge sigma_0): the piston pushes the free surface down at the
//!   column velocity v, `W_p = sigma_0 A_s v`, so `W_p / Q = sigma_0 / rho_b`. The column screens
//!   the load (Janssen): in the pressure closure the surcharge raises P by just enough that the
//!   dissipation takes all but the share `eta e^(-h / lambda_s)` of it
//!   ([`FlowModel::pressure_under`]), so a tall column barely feels a top load while a nearly
//!   empty silo feels `eta sigma_0 / rho_b`. With `eta = kappa_s gamma (D_o - k d) / D_s^2`
//!   ([`FlowModel::surcharge_efficiency`]) the end of a forced discharge follows
//!   `Q ~ sqrt(rho_b sigma_0) (D_o - k d)^3 / D_s` (Pugnaloni, Madrid & Darias 2025: D_o^3 / D_s,
//!   here with Beverloo's empty annulus), and a weak surcharge's effect grows as D_o - k d.
//!   The screening is the flowing column's: in the start-up a share
//!   `phi(t) = epsilon_s / (1 + (t / t_s)^8)` of it is not yet built, and the transmission is
//!   `eta (phi + (1 - phi) e^(-h / lambda_s))` ([`FlowModel::surcharge_startup`]; epsilon_s and
//!   t_s calibrated). The column was loaded at rest, and at the opening
//!   the load is carried down to the orifice before the flow has spread through the column:
//!   drive_sweep's DEM has a surcharge of 2 rho_b g D_s speed the first 0.17 s of the flow by
//!   5-10% through 15 and 18 mm alike, and the next 0.2 s by under 1%. Through 18 mm that
//!   first stretch is a third of the early window, through 15 mm it precedes it. A
//!   velocity-controlled piston sets `Q >= rho_b A_s v_p` and the model returns the
//!   force that needs ([`FlowModel::piston_force`]).
//! * *vertical vibration* `s(t)`: in the silo's frame gravity is `g' = g + s''(t)` exactly; it
//!   replaces g in W_g and in the pressure closure (`W_v = M s'' v` in the balance). The flow
//!   follows it through a first-order lag of response time tau_v (calibrated; 0 is the
//!   instantaneous response): at 50 Hz the grains above the orifice cannot follow each period,
//!   so only `s'' / sqrt(1 + (w tau_v)^2)` reaches the flow. Beyond that, the fluidisation the
//!   shaking causes injects `c_v (A w)^2` per unit mass (calibrated; either sign).
//! * *horizontal vibration* `x(t) = A sin(w t)`, three terms:
//!   - the plate carries the orifice back and forth under the grains. The flow cannot follow a
//!     50 Hz sweep, so it sees the aperture open through the whole cycle: the lens of two
//!     circles 2A apart, of area `pi D_o^2 / 4 - 2 A D_o + O(A^2)`, i.e. an orifice of diameter
//!     `D_o - c_A A` with `c_A = 4 / pi` ([`FlowModel::swept_orifice`]; calibrated when two or
//!     more runs allow). First order in A, it makes weak shaking slow the flow;
//!   - the shaking fluidises the column (shear-driven fluidity, Pacheco-Martinez et al. 2008):
//!     the friction it dissipates with, `W_D = mu P A v`, falls to `mu / (1 + c_mu (A w)^2 /
//!     (g d))`, the walls' peak kinetic energy over a grain's potential energy across its
//!     diameter (calibrated). Second order in A, it wins over the sweep for strong shaking, and
//!     most while the column is tall and dissipates most: Q rises early more than late, as the
//!     DEM shows (weak shear slowing and strong shear speeding the flow: Pongo et al. 2022);
//!   - the shearing walls inject `c_h (A w)^2` per unit mass (calibrated when three or more
//!     runs allow; either sign: drive_sweep's Gamma 1, 2 and 4 on three packings, each run
//!     fitted against its own packing's undriven flow, give c_h = -0.17 +- 0.04 with c_A =
//!     1.07 and c_mu = 0.062, and the model then predicts Gamma 1.5 and 3 within the DEM's
//!     scatter; on five packings c_h = -0.18 +- 0.04 with c_A = 0.77 and c_mu = 0.058, and
//!     the late effect at Gamma 3 falls short by three of its standard errors (within the
//!     pooled scatter), -2.5% against -3.7 +- 0.4%: the DEM's late effects do not fall
//!     monotonically with Gamma, README).
//! * *gate*: D_o(t) sets A_o, hence the outflow coefficient c, and gamma of the paper's law; a
//!   gate narrower than k d stops the flow.

use std::cell::Cell;

use nalgebra::SVector;
use ode_solvers::continuous_output_model::ContinuousOutputModel;
use ode_solvers::{Dopri5, System};

use crate::drive::{Direction, Drives, Piston};
use crate::energy::{self, PowerBalance};
use crate::error::{ModelError, Result};
use crate::pressure::{PressureContext, PressureLaw, janssen_mean_pressure};
use crate::rheology::{Rheology, inertial_number};
use crate::scenario::{DriveCoefficients, OdeForm, Scenario, SolverSettings};

pub mod jacobian;

/// The paper's radicand `gamma = (D_o - k d)^5 / D_o^4` \[m\], for which the quasi-static ODE gives
/// Beverloo's rule (9.2e-3 m for D_o = 15 mm, d = 1 mm, k = 1.4).
pub fn paper_gamma(orifice_diameter: f64, grain_diameter: f64, k: f64) -> f64 {
    (orifice_diameter - k * grain_diameter).powi(5) / orifice_diameter.powi(4)
}

/// The prefactor the energy balance predicts for Beverloo's rule with rho_o = rho_b / 2:
/// `C = pi sqrt2 / 8` (about 0.555).
pub const C_ENERGY: f64 = std::f64::consts::PI * std::f64::consts::SQRT_2 / 8.0;

/// How a solution ended. A physical outcome, not an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// Less than one grain's mass is left in the silo.
    Empty,
    /// The flow stopped with grains left: the radicand reached zero (quasi-static), or Q fell to
    /// zero (inertial).
    Arrested,
    /// The end time of the solver settings was reached first.
    EndTime,
}

impl StopReason {
    /// A lower-case word for summaries.
    pub fn as_str(&self) -> &'static str {
        match self {
            StopReason::Empty => "empty",
            StopReason::Arrested => "arrested",
            StopReason::EndTime => "end-time",
        }
    }
}

/// One point of a solution, with every term of the balance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// time since the orifice opened \[s\]
    pub t: f64,
    /// mass in the silo M \[kg\]
    pub mass: f64,
    /// mass discharged so far M_0 - M \[kg\]
    pub discharged: f64,
    /// outlet mass flow rate Q = -dM/dt [kg/s]
    pub q: f64,
    /// dQ/dt [kg/s^2] (0 in the quasi-static form, where it is neglected)
    pub dq_dt: f64,
    /// column height h \[m\]
    pub height: f64,
    /// mean column pressure P \[Pa\]
    pub pressure: f64,
    /// inertial number I [-]
    pub inertial_number: f64,
    /// effective friction mu(I) [-]
    pub mu: f64,
    /// the paper's radicand e / g \[m\] (gamma for the paper's law)
    pub radicand: f64,
    /// every power term \[W\]
    pub powers: PowerBalance,
    /// the drives at this instant
    pub actuation: Actuation,
    /// force of the piston on the free surface \[N\] (the surcharge's, or the one a
    /// velocity-controlled piston needs; 0 without a piston)
    pub piston_force: f64,
}

/// The drives' values at one instant, as the terms of the balance see them (the actuation
/// inputs of the controller are the surcharge, the vibration amplitude and the gate diameter).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuation {
    /// surcharge on the free surface sigma_0 \[Pa\]
    pub surcharge: f64,
    /// orifice diameter D_o \[m\]
    pub orifice_diameter: f64,
    /// vertical acceleration of the silo s_z'' [m/s^2] (the silo frame's gravity is g + s_z'')
    pub silo_acceleration: f64,
    /// squared peak wall velocity of a vertical vibration (A w)^2 [m^2/s^2]
    pub vertical_vibration: f64,
    /// squared peak wall velocity of a horizontal vibration (A w)^2 [m^2/s^2]
    pub horizontal_vibration: f64,
    /// downward speed of a velocity-controlled piston [m/s] (0: none, the flow is free)
    pub piston_speed: f64,
    /// the share of the surcharge's screening not yet built in the start-up, phi(t) of
    /// [`crate::DriveCoefficients::surcharge_startup`] [-] (0 once the flow is established,
    /// and for the controller's linearisations)
    pub surcharge_startup: f64,
}

/// What every power term needs to know about the column at one state.
struct Column {
    /// mass in the silo, clamped at zero \[kg\]
    mass: f64,
    /// column height \[m\]
    height: f64,
    /// mean pressure \[Pa\]
    pressure: f64,
    /// inertial number [-]
    inertial_number: f64,
    /// mu(I) [-]
    mu: f64,
    /// the silo frame's gravity g + s_z'' [m/s^2]
    gravity: f64,
}

/// Integrator statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SolveStats {
    /// accepted steps
    pub accepted_steps: u32,
    /// rejected steps
    pub rejected_steps: u32,
    /// right-hand-side evaluations
    pub rhs_evaluations: u32,
}

/// A solved discharge.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// which form was solved
    pub form: OdeForm,
    /// samples every output interval, and one at the stop
    pub samples: Vec<Sample>,
    /// why the solution ended
    pub stop: StopReason,
    /// when it ended \[s\]
    pub stop_time: f64,
    /// integrator statistics
    pub stats: SolveStats,
}

/// The energy-balance model of one silo, with its parameters checked and derived once.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowModel {
    /// silo radius R_s \[m\]
    pub radius: f64,
    /// orifice diameter D_o without a gate \[m\]
    pub orifice_diameter: f64,
    /// grain diameter d \[m\]
    pub grain_diameter: f64,
    /// grain material density rho [kg/m^3]
    pub grain_density: f64,
    /// bulk density in the column rho_b [kg/m^3]
    pub bulk_density: f64,
    /// bulk density at the orifice rho_o [kg/m^3]
    pub orifice_density: f64,
    /// gravity g [m/s^2]
    pub gravity: f64,
    /// bottom contact-area factor alpha [-]
    pub alpha: f64,
    /// Beverloo's k [-]
    pub beverloo_k: f64,
    /// mu(I)
    pub rheology: Rheology,
    /// P(h)
    pub pressure: PressureLaw,
    /// coefficients of the drive terms
    pub coefficients: DriveCoefficients,
    /// what acts on the silo
    pub drives: Drives,
    /// initial mass M_0 \[kg\]
    pub initial_mass: f64,
    /// below this mass the silo counts as empty: one grain \[kg\]
    pub empty_mass: f64,
    ctx: PressureContext,
    section_area: f64,
}

impl FlowModel {
    /// Builds the model of a scenario, validating it first.
    pub fn new(scenario: &Scenario) -> Result<Self> {
        scenario.validate()?;
        let s = &scenario.silo;
        let m = &scenario.model;
        let section_area = s.section_area();
        let gamma = paper_gamma(s.orifice_diameter, scenario.grains.diameter, m.beverloo_k);
        let bulk = scenario.fill.bulk_density;
        Ok(Self {
            radius: s.radius,
            orifice_diameter: s.orifice_diameter,
            grain_diameter: scenario.grains.diameter,
            grain_density: scenario.grains.density,
            bulk_density: bulk,
            orifice_density: m.orifice_density.unwrap_or(m.orifice_density_ratio * bulk),
            gravity: scenario.gravity,
            alpha: m.alpha,
            beverloo_k: m.beverloo_k,
            rheology: m.rheology,
            pressure: m.pressure,
            coefficients: m.drive.clone(),
            drives: scenario.drive.clone(),
            initial_mass: bulk * section_area * scenario.fill.height,
            empty_mass: scenario.grains.grain_mass(),
            ctx: PressureContext {
                radius: s.radius,
                bulk_density: bulk,
                gravity: scenario.gravity,
                alpha: m.alpha,
                gamma,
            },
            section_area,
        })
    }

    /// The paper's radicand gamma \[m\] for the silo's own orifice.
    pub fn gamma(&self) -> f64 {
        self.ctx.gamma
    }

    /// The pressure closure's fixed context (for the silo's own orifice, at rest).
    pub fn pressure_context(&self) -> &PressureContext {
        &self.ctx
    }

    /// cross-section A_s [m^2]
    pub fn section_area(&self) -> f64 {
        self.section_area
    }

    /// orifice area A_o = pi D_o^2 / 4 of the silo's own orifice [m^2]
    pub fn orifice_area(&self) -> f64 {
        std::f64::consts::FRAC_PI_4 * self.orifice_diameter * self.orifice_diameter
    }

    /// The drives at rest: the silo's own orifice, no load, no vibration.
    pub fn at_rest(&self) -> Actuation {
        Actuation {
            surcharge: 0.0,
            orifice_diameter: self.orifice_diameter,
            silo_acceleration: 0.0,
            vertical_vibration: 0.0,
            horizontal_vibration: 0.0,
            piston_speed: 0.0,
            surcharge_startup: 0.0,
        }
    }

    /// The scenario's drives at time `t` since the orifice opened.
    pub fn actuation(&self, t: f64) -> Actuation {
        let d = &self.drives;
        let mut a = self.at_rest();
        a.orifice_diameter = d.orifice_diameter(t, self.orifice_diameter);
        if let Some(p) = &d.piston {
            match p {
                Piston::Force { pressure, .. } => {
                    a.surcharge = pressure.value(t);
                    a.surcharge_startup = self.surcharge_startup(t);
                }
                Piston::Velocity { speed, .. } => a.piston_speed = speed.value(t),
            }
        }
        if let Some(v) = &d.vibration {
            let w2 = v.peak_velocity(t).powi(2);
            match v.direction {
                Direction::Vertical => {
                    a.silo_acceleration = self.vibration_gain(v.frequency) * v.motion(t).2;
                    a.vertical_vibration = w2;
                }
                Direction::Horizontal => {
                    a.horizontal_vibration = w2;
                    a.orifice_diameter =
                        self.swept_orifice(a.orifice_diameter, v.amplitude.value(t));
                }
            }
        }
        a
    }

    /// The orifice a horizontal vibration of amplitude `amplitude` \[m\] leaves the flow,
    /// `D_o - c_A A` (at least 0) \[m\] ([`DriveCoefficients::horizontal_orifice_sweep`]).
    pub fn swept_orifice(&self, orifice_diameter: f64, amplitude: f64) -> f64 {
        (orifice_diameter - self.coefficients.horizontal_orifice_sweep * amplitude).max(0.0)
    }

    /// The factor horizontal shaking puts on the friction the column dissipates with,
    /// `1 / (1 + c_mu (A w)^2 / (g d))` [-] ([`DriveCoefficients::horizontal_friction`]).
    pub(crate) fn friction_factor(&self, act: &Actuation) -> f64 {
        1.0 / (1.0 + self.shaking_fluidity(act))
    }

    /// `c_mu (A w)^2 / (g d)` of a horizontal vibration [-].
    pub(crate) fn shaking_fluidity(&self, act: &Actuation) -> f64 {
        self.coefficients.horizontal_friction * act.horizontal_vibration
            / (self.gravity * self.grain_diameter)
    }

    /// How much of the silo frame's acceleration s'' a vibration at `frequency` \[Hz\] passes to
    /// the flow: `1 / sqrt(1 + (w tau_v)^2)`, the gain of a first-order lag with the response
    /// time tau_v of [`DriveCoefficients::vibration_response_time`] (1 for tau_v = 0: the exact
    /// silo-frame gravity g + s''(t)) [-].
    pub fn vibration_gain(&self, frequency: f64) -> f64 {
        let wt = std::f64::consts::TAU * frequency * self.coefficients.vibration_response_time;
        1.0 / (1.0 + wt * wt).sqrt()
    }

    /// Column height for a mass in the silo, h = M / (rho_b A_s) \[m\] (0 for M <= 0).
    pub fn height(&self, mass: f64) -> f64 {
        mass.max(0.0) / (self.bulk_density * self.section_area)
    }

    /// The pressure context under actuation `act`: the silo frame's gravity g + s_z'' and the
    /// radicand gamma of the gate's diameter.
    fn context(&self, act: &Actuation) -> PressureContext {
        let mut c = self.ctx;
        c.gravity = self.gravity + act.silo_acceleration;
        if act.orifice_diameter != self.orifice_diameter {
            c.gamma = paper_gamma(act.orifice_diameter, self.grain_diameter, self.beverloo_k);
        }
        c
    }

    /// The surcharge's share of the driving energy at the orifice once the column of height
    /// `h` has screened it: `eta exp(-h / lambda_s)` with eta of
    /// [`FlowModel::surcharge_efficiency`] (see [`DriveCoefficients`]) [-]; in the start-up,
    /// with the share `phi` of the screening not yet built ([`FlowModel::surcharge_startup`]),
    /// `eta (phi + (1 - phi) exp(-h / lambda_s))`.
    pub fn surcharge_transmission(&self, height: f64, orifice_diameter: f64, phi: f64) -> f64 {
        let lambda = self.coefficients.screening_length * 2.0 * self.radius;
        let screened = (-height.max(0.0) / lambda).exp();
        self.surcharge_efficiency(orifice_diameter).0 * (phi + (1.0 - phi) * screened)
    }

    /// The share of a surcharge's screening that the column has not built `t` seconds after
    /// the orifice opened: `phi(t) = epsilon_s / (1 + (t / t_s)^8)` [-]
    /// ([`DriveCoefficients::surcharge_startup`]).
    pub fn surcharge_startup(&self, t: f64) -> f64 {
        let c = &self.coefficients;
        if c.surcharge_startup == 0.0 {
            return 0.0;
        }
        c.surcharge_startup / (1.0 + (t.max(0.0) / c.surcharge_startup_time).powi(8))
    }

    /// The share eta of the piston's work that reaches an orifice of diameter `orifice_diameter`
    /// \[m\] under an empty column, `eta = min(1, kappa_s gamma (D_o - k d) / D_s^2)` =
    /// `min(1, kappa_s (D_o - k d)^6 / (D_o^4 D_s^2))`, and its slope deta/dD_o [1/m] (0 where
    /// the min holds at 1). Beverloo's empty annulus k d enters as it does in gamma, so that the
    /// forced flow scales as sqrt(rho_b P) (D_o - k d)^3 / D_s (Pugnaloni, Madrid & Darias,
    /// arXiv:2509.04368: D_o^3 / D_s) and a surcharge's effect on Q grows as D_o - k d
    /// ([`DriveCoefficients::surcharge_efficiency`]).
    pub fn surcharge_efficiency(&self, orifice_diameter: f64) -> (f64, f64) {
        let free = orifice_diameter - self.beverloo_k * self.grain_diameter;
        if free <= 0.0 {
            // a gate shut to within k d of closed (or closed): nothing flows, nothing is
            // transmitted
            return (0.0, 0.0);
        }
        let silo = 2.0 * self.radius;
        let per = self.coefficients.surcharge_efficiency / (silo * silo);
        let raw = per * free.powi(6) / orifice_diameter.powi(4);
        if raw >= 1.0 {
            return (1.0, 0.0);
        }
        let slope = per
            * free.powi(5)
            * (2.0 * orifice_diameter + 4.0 * self.beverloo_k * self.grain_diameter)
            / orifice_diameter.powi(5);
        (raw, slope)
    }

    /// Mean column pressure P \[Pa\] at mass `mass` under actuation `act`.
    ///
    /// The closure's own P(h) in the silo frame's gravity, plus the surcharge sigma_0:
    /// * the paper's law gains `sigma_0 (1 - eta e^(-h / lambda_s)) / (mu (2 h / R_s + alpha))`,
    ///   the pressure whose dissipation leaves exactly the screened share
    ///   `eta e^(-h / lambda_s) sigma_0 / rho_b` of the piston's work per unit mass (as the
    ///   paper's law itself leaves exactly g gamma of gravity's);
    /// * Janssen's and the hydrostatic law take sigma_0 as (more) top load.
    ///
    /// Grains carry no tension: P >= 0.
    pub fn pressure_under(&self, mass: f64, act: &Actuation) -> f64 {
        let ctx = self.context(act);
        let h = self.height(mass);
        let s0 = act.surcharge;
        let p = match self.pressure {
            PressureLaw::Paper { mu } => {
                let extra = if s0 > 0.0 {
                    let share =
                        self.surcharge_transmission(h, act.orifice_diameter, act.surcharge_startup);
                    s0 * (1.0 - share) / (mu * (2.0 * h / ctx.radius + ctx.alpha))
                } else {
                    0.0
                };
                self.pressure.mean_pressure(&ctx, h) + extra
            }
            PressureLaw::Janssen {
                k,
                wall_friction,
                surcharge,
            } => janssen_mean_pressure(&ctx, k, wall_friction, surcharge + s0, h),
            PressureLaw::Hydrostatic { surcharge } => {
                surcharge + s0 + 0.5 * ctx.bulk_density * ctx.gravity * h
            }
        };
        p.max(0.0)
    }

    /// Mean column pressure P(M) \[Pa\] at rest.
    pub fn mean_pressure(&self, mass: f64) -> f64 {
        self.pressure_under(mass, &self.at_rest())
    }

    fn velocity(&self, q: f64) -> f64 {
        energy::column_velocity(q, self.bulk_density, self.section_area)
    }

    /// Inertial number and mu at a state.
    fn friction(&self, q: f64, pressure: f64) -> (f64, f64) {
        let i = inertial_number(
            self.velocity(q),
            self.radius,
            self.grain_diameter,
            pressure,
            self.grain_density,
        );
        (i, self.rheology.mu(i))
    }

    /// Height, pressure, inertial number and mu at (M, Q): everything the terms share.
    fn column(&self, mass: f64, q: f64, act: &Actuation) -> Column {
        let height = self.height(mass);
        let pressure = self.pressure_under(mass, act);
        let (inertial_number, mu) = self.friction(q, pressure);
        Column {
            mass: mass.max(0.0),
            height,
            pressure,
            inertial_number,
            mu: mu * self.friction_factor(act),
            gravity: self.gravity + act.silo_acceleration,
        }
    }

    /// The fluidisation energy per unit mass discharged that vibration injects,
    /// `c_v (A w)^2 + c_h (A w)^2` [J/kg] (calibrated coefficients, [`DriveCoefficients`]).
    fn fluidisation_energy(&self, act: &Actuation) -> f64 {
        self.coefficients.vertical_vibration * act.vertical_vibration
            + self.coefficients.horizontal_vibration * act.horizontal_vibration
    }

    /// `(W_g + W_v + W_p - W_D) / Q` for a column state, from the energy terms at unit flow
    /// rate: gravity in the silo frame, the piston's work sigma_0 / rho_b, vibration's
    /// fluidisation, less the dissipation.
    fn driving_energy_of(&self, col: &Column, act: &Actuation) -> f64 {
        let v1 = self.velocity(1.0);
        let area = energy::contact_area(self.radius, col.height, self.alpha);
        energy::gravity_power(col.mass, col.gravity, v1)
            + energy::piston_power(act.surcharge * self.section_area, v1)
            + energy::fluidisation_power(self.fluidisation_energy(act), 1.0)
            - energy::dissipation_power(col.mu, col.pressure, area, v1)
    }

    /// The driving energy per unit mass discharged, `e = (W_g - W_D) / Q` [J/kg], at mass `mass`
    /// and flow rate `q` (q enters only through mu(I)), at rest. Built from
    /// [`energy::gravity_power`] and [`energy::dissipation_power`] evaluated at unit flow rate.
    pub fn driving_energy(&self, mass: f64, q: f64) -> f64 {
        self.driving_energy_under(mass, q, &self.at_rest())
    }

    /// The driving energy per unit mass discharged under actuation `act` [J/kg]:
    /// `e = g' h + sigma_0 / rho_b + c (A w)^2 - mu(I) P A / (rho_b A_s)`, g' = g + s_z''.
    pub fn driving_energy_under(&self, mass: f64, q: f64, act: &Actuation) -> f64 {
        self.driving_energy_of(&self.column(mass, q, act), act)
    }

    /// The outflow coefficient `c = W_out / Q^3 = 1 / (2 rho_o^2 A_o^2)` of the silo's own
    /// orifice [J s^2/kg^3].
    pub fn outflow_coefficient(&self) -> f64 {
        self.outflow_coefficient_for(self.orifice_diameter)
    }

    /// The outflow coefficient for an orifice of diameter `d_o` [J s^2/kg^3].
    pub fn outflow_coefficient_for(&self, d_o: f64) -> f64 {
        let area = std::f64::consts::FRAC_PI_4 * d_o * d_o;
        let vo1 = energy::orifice_velocity(1.0, self.orifice_density, area);
        energy::outflow_power(1.0, vo1)
    }

    /// True when the gate leaves no room for a grain: D_o <= k d.
    pub fn gate_closed(&self, act: &Actuation) -> bool {
        act.orifice_diameter <= self.beverloo_k * self.grain_diameter
    }

    /// The quasi-static flow rate Q(M) [kg/s] at rest.
    pub fn quasi_static_flow(&self, mass: f64) -> f64 {
        self.quasi_static_flow_under(mass, &self.at_rest())
    }

    /// The free quasi-static flow rate under `act` [kg/s]: the positive root of
    /// `e(M, Q) = c Q^2`, or 0 when the radicand at rest is not positive (the flow is arrested)
    /// or the gate is closed. A velocity-controlled piston is not applied here.
    pub fn free_flow_under(&self, mass: f64, act: &Actuation) -> f64 {
        if self.gate_closed(act) {
            return 0.0;
        }
        let c = self.outflow_coefficient_for(act.orifice_diameter);
        let e0 = self.driving_energy_under(mass, 0.0, act);
        if e0.is_nan() || e0 <= 0.0 {
            return 0.0;
        }
        let q_hi = (e0 / c).sqrt();
        if self.rheology.is_constant() {
            return q_hi;
        }
        // f(q) = e(q) - c q^2 falls strictly with q (mu(I) rises with q): f(0) > 0 >= f(q_hi).
        let f = |q: f64| self.driving_energy_under(mass, q, act) - c * q * q;
        falling_root(f, e0, q_hi)
    }

    /// The quasi-static flow rate under `act` [kg/s]: the free flow, or the flow a
    /// velocity-controlled piston forces, `rho_b A_s v_p`, when that is faster (a piston slower
    /// than the free surface loses contact and the flow is free).
    pub fn quasi_static_flow_under(&self, mass: f64, act: &Actuation) -> f64 {
        let free = self.free_flow_under(mass, act);
        if act.piston_speed > 0.0 && !self.gate_closed(act) {
            free.max(self.bulk_density * self.section_area * act.piston_speed)
        } else {
            free
        }
    }

    /// The force on the free surface \[N\]: sigma_0 A_s for a force-controlled piston; for a
    /// velocity-controlled one the force that makes the quasi-static flow rate equal
    /// rho_b A_s v_p (0 when the free flow is faster, infinite against a closed gate).
    pub fn piston_force(&self, mass: f64, act: &Actuation) -> f64 {
        if act.piston_speed <= 0.0 {
            return act.surcharge * self.section_area;
        }
        if self.gate_closed(act) {
            return f64::INFINITY;
        }
        let q = self.bulk_density * self.section_area * act.piston_speed;
        if self.free_flow_under(mass, act) >= q {
            return 0.0;
        }
        let c = self.outflow_coefficient_for(act.orifice_diameter);
        let g = |s0: f64| {
            let a = Actuation {
                surcharge: s0,
                piston_speed: 0.0,
                ..*act
            };
            self.driving_energy_under(mass, q, &a) - c * q * q
        };
        // e is affine in sigma_0 for a constant mu; a few secant steps otherwise
        let (mut x0, mut g0) = (0.0, g(0.0));
        let mut x1 = self.bulk_density * self.gravity * (self.height(mass) + 2.0 * self.radius);
        let mut g1 = g(x1);
        for _ in 0..30 {
            if g1 == g0 {
                break;
            }
            let x2 = x1 - g1 * (x1 - x0) / (g1 - g0);
            (x0, g0) = (x1, g1);
            x1 = x2;
            g1 = g(x1);
            if g1.abs() <= 1e-12 * c * q * q {
                break;
            }
        }
        x1.max(0.0) * self.section_area
    }

    /// dQ/dt of the inertial form at (M, Q), at rest [kg/s^2].
    pub fn inertial_dq_dt(&self, mass: f64, q: f64) -> f64 {
        self.inertial_dq_dt_under(mass, q, &self.at_rest())
    }

    /// dQ/dt of the inertial form at (M, Q) under `act` [kg/s^2]. A closed gate stops the flow
    /// within [`CLOSED_GATE_TIME`]; an arrested flow does not run backwards (grains do not climb
    /// back into the silo): at Q <= 0, dQ/dt >= 0.
    pub fn inertial_dq_dt_under(&self, mass: f64, q: f64, act: &Actuation) -> f64 {
        if self.gate_closed(act) {
            return -q / CLOSED_GATE_TIME;
        }
        let rate = self.inertial_rate(mass, q, act);
        if q <= 0.0 { rate.max(0.0) } else { rate }
    }

    /// The inertial balance's dQ/dt without the guards of [`Self::inertial_dq_dt_under`].
    fn inertial_rate(&self, mass: f64, q: f64, act: &Actuation) -> f64 {
        let m = mass.max(1e-6 * self.empty_mass);
        let rho_a = self.bulk_density * self.section_area;
        let c = self.outflow_coefficient_for(act.orifice_diameter);
        rho_a * rho_a / m
            * (self.driving_energy_under(m, q, act) - c * q * q + 0.5 * q * q / (rho_a * rho_a))
    }

    /// Every term of the balance at (M, Q) at rest; `dq_dt` = None drops dK_in/dt (the
    /// quasi-static form's balance).
    pub fn balance(&self, mass: f64, q: f64, dq_dt: Option<f64>) -> PowerBalance {
        let act = self.at_rest();
        self.balance_of(&self.column(mass, q, &act), q, dq_dt, &act, 0.0)
    }

    fn balance_of(
        &self,
        col: &Column,
        q: f64,
        dq_dt: Option<f64>,
        act: &Actuation,
        piston_force: f64,
    ) -> PowerBalance {
        let v = self.velocity(q);
        let area = std::f64::consts::FRAC_PI_4 * act.orifice_diameter * act.orifice_diameter;
        let vo = energy::orifice_velocity(q, self.orifice_density, area);
        let forcing = if piston_force.is_finite() {
            energy::piston_power(piston_force, v)
        } else {
            0.0
        };
        PowerBalance {
            gravity: energy::gravity_power(col.mass, self.gravity, v),
            forcing,
            vibration: energy::gravity_power(col.mass, act.silo_acceleration, v)
                + energy::fluidisation_power(self.fluidisation_energy(act), q),
            kinetic_rate: dq_dt.map_or(0.0, |a| {
                energy::internal_kinetic_rate(col.mass, -q, v, self.velocity(a))
            }),
            outflow: if q > 0.0 {
                energy::outflow_power(q, vo)
            } else {
                0.0
            },
            elastic_rate: 0.0,
            dissipation: energy::dissipation_power(
                col.mu,
                col.pressure,
                energy::contact_area(self.radius, col.height, self.alpha),
                v,
            ),
        }
    }

    /// The full sample at a state, at time `t` (which sets the drives).
    pub fn sample(&self, form: OdeForm, t: f64, mass: f64, q: f64) -> Sample {
        let act = self.actuation(t);
        let piston_force = self.piston_force(mass, &act);
        // the balance sees the piston as the surcharge it exerts
        let loaded = Actuation {
            surcharge: if act.piston_speed > 0.0 && piston_force.is_finite() {
                piston_force / self.section_area
            } else {
                act.surcharge
            },
            ..act
        };
        let col = self.column(mass, q, &loaded);
        let dq_dt = match form {
            OdeForm::QuasiStatic => None,
            OdeForm::Inertial => Some(self.inertial_dq_dt_under(mass, q, &loaded)),
        };
        Sample {
            t,
            mass,
            discharged: self.initial_mass - mass,
            q,
            dq_dt: dq_dt.unwrap_or(0.0),
            height: col.height,
            pressure: col.pressure,
            inertial_number: col.inertial_number,
            mu: col.mu,
            radicand: self.driving_energy_of(&col, &loaded) / self.gravity,
            powers: self.balance_of(&col, q, dq_dt, &loaded, piston_force),
            actuation: act,
            piston_force,
        }
    }

    /// The mass M held in a state vector: the quasi-static state is s = sqrt(M), which takes the
    /// square-root singularity out of the end of the discharge (near empty Q ~ sqrt(M), so
    /// ds/dt = -Q / (2 s) stays smooth and Dopri5 keeps long steps).
    fn mass_of(&self, form: OdeForm, y: &[f64]) -> f64 {
        match form {
            OdeForm::QuasiStatic => y[0].max(0.0).powi(2),
            OdeForm::Inertial => y[0],
        }
    }

    /// The flow rate Q held in a state vector at time `t`.
    fn flow_of(&self, form: OdeForm, t: f64, y: &[f64]) -> f64 {
        match form {
            OdeForm::QuasiStatic => {
                self.quasi_static_flow_under(self.mass_of(form, y), &self.actuation(t))
            }
            OdeForm::Inertial => y[1],
        }
    }

    /// Right-hand side at time `t`: y = [sqrt(M)] (quasi-static) or [M, Q] (inertial).
    fn rates(&self, form: OdeForm, t: f64, y: &[f64], dy: &mut [f64]) {
        let act = self.actuation(t);
        match form {
            OdeForm::QuasiStatic => {
                let root = y[0].max(1e-3 * self.empty_mass.sqrt());
                dy[0] = -0.5 * self.quasi_static_flow_under(root * root, &act) / root;
            }
            OdeForm::Inertial => {
                dy[0] = -y[1].max(0.0);
                dy[1] = self.inertial_dq_dt_under(y[0], y[1], &act);
            }
        }
    }

    /// The stop condition that holds in state y at time `t`, if any. With drives that change
    /// in time an arrest is never final (a gate may reopen, a load may grow): only emptying
    /// stops the solution before the end time.
    fn event(&self, form: OdeForm, t: f64, y: &[f64]) -> Option<StopReason> {
        let mass = self.mass_of(form, y);
        if mass <= self.empty_mass {
            return Some(StopReason::Empty);
        }
        if self.drives.is_time_dependent() {
            return None;
        }
        let act = self.actuation(t);
        let arrested = match form {
            OdeForm::QuasiStatic => self.quasi_static_flow_under(mass, &act) <= 0.0,
            OdeForm::Inertial => {
                y[1] <= 0.0
                    && (self.gate_closed(&act)
                        || self.inertial_dq_dt_under(mass, y[1], &act) <= 0.0)
            }
        };
        arrested.then_some(StopReason::Arrested)
    }

    /// A function of the state that is positive before the stop `reason` and crosses zero at it.
    fn event_function(&self, form: OdeForm, reason: StopReason, t: f64, y: &[f64]) -> f64 {
        match (reason, form) {
            (StopReason::Empty, _) => self.mass_of(form, y) - self.empty_mass,
            (StopReason::Arrested, OdeForm::QuasiStatic) => {
                let act = self.actuation(t);
                if self.gate_closed(&act) {
                    -1.0
                } else {
                    self.driving_energy_under(self.mass_of(form, y), 0.0, &act)
                }
            }
            (StopReason::Arrested, OdeForm::Inertial) => y[1],
            (StopReason::EndTime, _) => 1.0,
        }
    }

    /// Solves the discharge from the initial fill (quasi-static: M_0; inertial: M_0 at rest) until
    /// the silo is empty, the flow arrests, or `settings.t_end`.
    pub fn solve(&self, form: OdeForm, settings: &SolverSettings) -> Result<Solution> {
        settings.validate()?;
        if form == OdeForm::Inertial && matches!(self.drives.piston, Some(Piston::Velocity { .. }))
        {
            return Err(crate::error::invalid(
                "drive.piston.speed",
                self.drives.piston.as_ref().map_or(0.0, |p| match p {
                    Piston::Velocity { speed, .. } => speed.value(0.0),
                    Piston::Force { .. } => 0.0,
                }),
                "a velocity-controlled piston needs model.form = \"quasi-static\" (it sets Q, not dQ/dt)",
            ));
        }
        match form {
            OdeForm::QuasiStatic => self.integrate(
                form,
                settings,
                SVector::<f64, 1>::new(self.initial_mass.sqrt()),
            ),
            OdeForm::Inertial => self.integrate(
                form,
                settings,
                SVector::<f64, 2>::new(self.initial_mass, 0.0),
            ),
        }
    }

    fn integrate<const N: usize>(
        &self,
        form: OdeForm,
        settings: &SolverSettings,
        y0: SVector<f64, N>,
    ) -> Result<Solution> {
        let mut samples = Vec::new();
        let stats = SolveStats::default();
        if let Some(reason) = self.event(form, 0.0, y0.as_slice()) {
            samples.push(self.checked_sample(form, 0.0, y0.as_slice())?);
            return Ok(Solution {
                form,
                samples,
                stop: reason,
                stop_time: 0.0,
                stats,
            });
        }
        let stop_cell = Cell::new(None);
        let system = Integrand {
            model: self,
            form,
            stop: &stop_cell,
        };
        // Dopri5 with its default controller (safety 0.9, beta 0.04, step factors 0.2..10), but
        // without its stiffness abort: the inertial form turns stiff as M -> 0 (its relaxation
        // time is proportional to M); the steps then shrink to the stability limit, bounded by
        // `settings.max_steps`.
        let mut solver = Dopri5::from_param(
            system,
            0.0,
            settings.t_end,
            settings.output_interval,
            y0,
            settings.rtol,
            settings.atol,
            0.9,
            0.04,
            0.2,
            10.0,
            settings.t_end,
            0.0,
            settings.max_steps,
            u32::MAX,
            ode_solvers::OutputType::Continuous,
        );
        let mut dense: ContinuousOutputModel<f64, SVector<f64, N>> = ContinuousOutputModel::new();
        let st = solver
            .integrate_with_continuous_output_model(&mut dense)
            .map_err(|e| ModelError::Solver {
                t: solver.x_out().last().copied().unwrap_or(0.0),
                message: e.to_string(),
            })?;
        let stats = SolveStats {
            accepted_steps: st.accepted_steps,
            rejected_steps: st.rejected_steps,
            rhs_evaluations: st.num_eval,
        };
        let times = solver.x_out();
        let states = solver.y_out();
        let t_last = *times.last().unwrap_or(&0.0);
        let y_last = states.last().copied().unwrap_or(y0);
        let (stop, stop_time, y_stop) = match stop_cell.get() {
            Some(reason) => {
                // the event lies in the last step [t_prev, t_last]: bisect on the dense output
                let t_prev = if times.len() >= 2 {
                    times[times.len() - 2]
                } else {
                    0.0
                };
                let g = |t: f64| {
                    dense
                        .evaluate(t)
                        .map(|y| self.event_function(form, reason, t, y.as_slice()))
                        .unwrap_or(-1.0)
                };
                let (mut a, mut b) = (t_prev, t_last);
                if g(a) <= 0.0 {
                    b = a;
                }
                for _ in 0..200 {
                    if b - a <= 4.0 * f64::EPSILON * b.max(1.0) {
                        break;
                    }
                    let mid = 0.5 * (a + b);
                    if g(mid) > 0.0 {
                        a = mid;
                    } else {
                        b = mid;
                    }
                }
                let y = dense.evaluate(b).unwrap_or(y_last);
                (reason, b, y)
            }
            None => (StopReason::EndTime, t_last, y_last),
        };
        let dt = settings.output_interval;
        let mut k = 0u64;
        loop {
            let t = k as f64 * dt;
            if t >= stop_time * (1.0 - 1e-12) {
                break;
            }
            let y = if k == 0 {
                y0
            } else {
                dense.evaluate(t).ok_or_else(|| ModelError::Solver {
                    t,
                    message: "dense output missing".to_string(),
                })?
            };
            samples.push(self.checked_sample(form, t, y.as_slice())?);
            k += 1;
        }
        let mut y_end = y_stop;
        if stop == StopReason::Arrested && form == OdeForm::Inertial {
            y_end[1] = 0.0;
        }
        samples.push(self.checked_sample(form, stop_time, y_end.as_slice())?);
        Ok(Solution {
            form,
            samples,
            stop,
            stop_time,
            stats,
        })
    }

    fn checked_sample(&self, form: OdeForm, t: f64, y: &[f64]) -> Result<Sample> {
        let q = self.flow_of(form, t, y).max(0.0);
        let s = self.sample(form, t, self.mass_of(form, y), q);
        let finite = [
            s.mass,
            s.q,
            s.dq_dt,
            s.pressure,
            s.mu,
            s.radicand,
            s.powers.residual(),
        ]
        .iter()
        .all(|x| x.is_finite());
        if finite {
            Ok(s)
        } else {
            Err(ModelError::Solver {
                t,
                message: format!("non-finite state M = {} kg, Q = {} kg/s", s.mass, s.q),
            })
        }
    }
}

/// How fast a closed gate stops the flow in the inertial form \[s\].
pub const CLOSED_GATE_TIME: f64 = 1e-3;

/// The root of a strictly falling `f` on `[0, q_hi]` with `f(0) = f0 > 0`: Illinois-modified
/// regula falsi, bracket kept at every step.
fn falling_root(f: impl Fn(f64) -> f64, f0: f64, q_hi: f64) -> f64 {
    let (mut a, mut fa) = (0.0, f0);
    let (mut b, mut fb) = (q_hi, f(q_hi));
    if fb >= 0.0 {
        return q_hi;
    }
    let mut side = 0i8;
    for _ in 0..200 {
        let x = (a * fb - b * fa) / (fb - fa);
        let fx = f(x);
        if fx == 0.0 || (b - a).abs() <= 4.0 * f64::EPSILON * q_hi {
            return x;
        }
        if (fx > 0.0) == (fa > 0.0) {
            a = x;
            fa = fx;
            if side == -1 {
                fb *= 0.5;
            }
            side = -1;
        } else {
            b = x;
            fb = fx;
            if side == 1 {
                fa *= 0.5;
            }
            side = 1;
        }
    }
    0.5 * (a + b)
}

/// The glue between [`FlowModel`] and ode_solvers.
struct Integrand<'a> {
    model: &'a FlowModel,
    form: OdeForm,
    /// set by `solout` when a stop condition holds (the solver owns the integrand, so the
    /// outcome is reported through a cell the caller keeps)
    stop: &'a Cell<Option<StopReason>>,
}

impl<const N: usize> System<f64, SVector<f64, N>> for Integrand<'_> {
    fn system(&self, t: f64, y: &SVector<f64, N>, dy: &mut SVector<f64, N>) {
        self.model
            .rates(self.form, t, y.as_slice(), dy.as_mut_slice());
    }

    fn solout(&mut self, t: f64, y: &SVector<f64, N>, _dy: &SVector<f64, N>) -> bool {
        let event = self.model.event(self.form, t, y.as_slice());
        self.stop.set(event);
        event.is_some()
    }
}
