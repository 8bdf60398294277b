//! The actuators' inputs set from outside the run, step by step (a controller's): the gate's
//! diameter, the piston's load and the vibration's amplitude ([`Input`]), checked against
//! bounds set once ([`InputBounds`]) and written into the drives' schedules of the run's
//! scenario, which the drives read at each step. The scenario therefore always says what the
//! run was driven with (a checkpoint keeps it).

use silo_model::drive::{Piston, Schedule};
use silo_model::ode::jacobian::Input;

use super::Simulation;
use crate::error::DemError;

/// The range `[min, max]` each input of [`Simulation::set_inputs`] may take, or `None` for an
/// input the run does not take (its drive then keeps the scenario's schedule).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct InputBounds {
    /// the piston's load (the scenario's `drive.piston`, force controlled) \[Pa\]
    pub surcharge: Option<[f64; 2]>,
    /// the vibration's amplitude (the scenario's `drive.vibration`) \[m\]
    pub amplitude: Option<[f64; 2]>,
    /// the gate's diameter (the scenario's `drive.gate`) \[m\]
    pub orifice_diameter: Option<[f64; 2]>,
}

/// The error for `field` = `value`.
fn invalid(field: &str, value: f64, reason: impl Into<String>) -> DemError {
    DemError::Scenario(silo_model::validate::Invalid::new(field, value, reason).into())
}

const SURCHARGE: &str = "input.surcharge";
const AMPLITUDE: &str = "input.amplitude";
const ORIFICE: &str = "input.orifice_diameter";

impl Simulation {
    /// Sets the bounds the inputs of [`Self::set_inputs`] are checked against, once for the
    /// run. Each bounded input needs its drive in the scenario (`drive.piston` under force
    /// control, `drive.vibration`, `drive.gate`); the bounds must be finite, ordered and
    /// within the drive's physical range (a load and an amplitude >= 0, a gate diameter >= 0
    /// and narrower than the silo). How fast the inputs may change is checked with each change
    /// ([`Self::set_inputs_over`]).
    pub fn set_input_bounds(&mut self, bounds: InputBounds) -> Result<(), DemError> {
        let drive = &self.scenario.drive;
        let width = 2.0 * self.scenario.silo.radius;
        let check = |field: &str, b: Option<[f64; 2]>, has: bool, what: &str, max: f64| {
            let Some([lo, hi]) = b else {
                return Ok(());
            };
            if !has {
                return Err(invalid(
                    field,
                    lo,
                    format!("the scenario has no {what} for this input to drive"),
                ));
            }
            for v in [lo, hi] {
                if !v.is_finite() || v < 0.0 || v >= max {
                    return Err(invalid(
                        field,
                        v,
                        format!("a bound must be finite, >= 0 and < {max}"),
                    ));
                }
            }
            if lo > hi {
                return Err(invalid(field, lo, format!("the lower bound exceeds {hi}")));
            }
            Ok(())
        };
        check(
            SURCHARGE,
            bounds.surcharge,
            matches!(drive.piston, Some(Piston::Force { .. })),
            "force-controlled piston (drive.piston)",
            f64::INFINITY,
        )?;
        check(
            AMPLITUDE,
            bounds.amplitude,
            drive.vibration.is_some(),
            "vibration (drive.vibration)",
            f64::INFINITY,
        )?;
        check(
            ORIFICE,
            bounds.orifice_diameter,
            drive.gate.is_some(),
            "gate (drive.gate)",
            width,
        )?;
        self.input_bounds = Some(bounds);
        self.commanded = None;
        Ok(())
    }

    /// The bounds set by [`Self::set_input_bounds`], if any.
    pub fn input_bounds(&self) -> Option<InputBounds> {
        self.input_bounds
    }

    /// The inputs in force: for a bounded input, the last value set ([`Self::set_inputs`],
    /// the end of its ramp), else the drive's schedule now (0 for a load or an amplitude the
    /// scenario does not drive, the orifice's diameter for a gate it has not).
    pub fn inputs(&self) -> Input {
        let t = self.time().max(0.0);
        let d = &self.scenario.drive;
        let mut u = Input {
            surcharge: match &d.piston {
                Some(Piston::Force { pressure, .. }) => pressure.value(t),
                _ => 0.0,
            },
            amplitude: d.vibration.as_ref().map_or(0.0, |v| v.amplitude.value(t)),
            orifice_diameter: d
                .gate
                .as_ref()
                .map_or(self.orifice_diameter(), |g| g.diameter.value(t)),
        };
        // the inputs set hold exactly (a ramp's end, not its interpolation)
        if let (Some(b), Some(c)) = (self.input_bounds, self.commanded) {
            if b.surcharge.is_some() {
                u.surcharge = c.surcharge;
            }
            if b.amplitude.is_some() {
                u.amplitude = c.amplitude;
            }
            if b.orifice_diameter.is_some() {
                u.orifice_diameter = c.orifice_diameter;
            }
        }
        u
    }

    /// Sets the inputs from the next step on (a step change; see [`Self::set_inputs_over`]).
    pub fn set_inputs(&mut self, input: Input) -> Result<(), DemError> {
        self.set_inputs_over(input, 0.0)
    }

    /// Moves the inputs from those in force ([`Self::inputs`]) to `input` along a ramp over
    /// the next `duration` \[s\] (0: a step, from the next step on), then holds them. Each
    /// bounded input ([`Self::set_input_bounds`], which must come first) must lie in its
    /// bounds; an input without bounds is not the run's and must keep its value in force. The
    /// walls must be able to follow, as the scenario's own schedules must: the gate's rim and
    /// the vibrating silo move by at most 1% of the smallest grain's radius per step (a step
    /// counts as a ramp over one time step). Nothing is clamped: an input refused is an error
    /// naming it and its value, and leaves the inputs as they were. Only during the discharge
    /// do the gate and the vibration move (the load acts from the piston's placing on).
    pub fn set_inputs_over(&mut self, input: Input, duration: f64) -> Result<(), DemError> {
        let Some(bounds) = self.input_bounds else {
            return Err(invalid(
                ORIFICE,
                input.orifice_diameter,
                "no input bounds are set (Simulation::set_input_bounds)",
            ));
        };
        if !(duration.is_finite() && duration >= 0.0) {
            return Err(invalid(
                "input ramp duration",
                duration,
                "must be a finite number of seconds >= 0",
            ));
        }
        let from = self.inputs();
        let fields = [
            (SURCHARGE, bounds.surcharge, from.surcharge, input.surcharge),
            (AMPLITUDE, bounds.amplitude, from.amplitude, input.amplitude),
            (
                ORIFICE,
                bounds.orifice_diameter,
                from.orifice_diameter,
                input.orifice_diameter,
            ),
        ];
        for (field, b, now, v) in fields {
            match b {
                // written so that NaN is outside
                Some([lo, hi]) if !(v >= lo && v <= hi) => {
                    return Err(invalid(
                        field,
                        v,
                        format!("outside the input bounds [{lo}, {hi}]"),
                    ));
                }
                Some(_) => {}
                None if v.to_bits() != now.to_bits() => {
                    return Err(invalid(
                        field,
                        v,
                        format!(
                            "not an input of this run (no bounds set for it): it must keep \
                             its value in force, {now}"
                        ),
                    ));
                }
                None => {}
            }
        }
        let span = duration.max(self.engine.dt());
        let limit = self.wall_speed_limit();
        if bounds.orifice_diameter.is_some() {
            let rim = 0.5 * (input.orifice_diameter - from.orifice_diameter).abs() / span;
            if rim > limit {
                return Err(self.too_fast(ORIFICE, input.orifice_diameter, rim));
            }
        }
        if let (Some(_), Some(v)) = (bounds.amplitude, &self.scenario.drive.vibration) {
            let speed = from.amplitude.max(input.amplitude) * v.omega()
                + (input.amplitude - from.amplitude).abs() / span;
            if speed > limit {
                return Err(self.too_fast(AMPLITUDE, input.amplitude, speed));
            }
        }
        let t0 = self.time();
        let schedule = |a: f64, b: f64| {
            if duration == 0.0 {
                Schedule::Constant(b)
            } else {
                Schedule::Points(vec![[t0, a], [t0 + duration, b]])
            }
        };
        let d = &mut self.scenario.drive;
        if bounds.surcharge.is_some()
            && let Some(Piston::Force { pressure, .. }) = &mut d.piston
        {
            *pressure = schedule(from.surcharge, input.surcharge);
        }
        if bounds.amplitude.is_some()
            && let Some(v) = &mut d.vibration
        {
            v.amplitude = schedule(from.amplitude, input.amplitude);
        }
        if bounds.orifice_diameter.is_some()
            && let Some(g) = &mut d.gate
        {
            g.diameter = schedule(from.orifice_diameter, input.orifice_diameter);
        }
        self.commanded = Some(input);
        Ok(())
    }

    /// The fastest a wall may move: 1% of the smallest grain's radius per time step \[m/s\].
    fn wall_speed_limit(&self) -> f64 {
        self.scenario.wall_speed_limit(self.engine.dt())
    }

    /// The error of an input that would move a wall at `speed` \[m/s\].
    fn too_fast(&self, field: &str, value: f64, speed: f64) -> DemError {
        invalid(
            field,
            value,
            format!(
                "the DEM cannot follow: a wall would move at {speed:.4} m/s, faster than 1% of \
                 the smallest grain radius per step, {:.4} m/s",
                self.wall_speed_limit()
            ),
        )
    }
}
