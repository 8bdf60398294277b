//! What acts on the silo while it discharges: the `[drive]` section of a scenario.
//!
//! Each drive is a [`Schedule`] over the time since the orifice opened, and any combination may
//! act at once:
//! * a **piston** on the free surface, either force-controlled (a surcharge pressure, the
//!   experiment of Madrid, Darias & Pugnaloni, EPL 2018, and Pugnaloni, Madrid & Darias 2025) or
//!   moving down at a prescribed speed;
//! * **vibration** of the whole silo, vertical or horizontal, `s(t) = A(t) sin(2 pi f t)`, with
//!   the dimensionless acceleration `Gamma = A (2 pi f)^2 / g`;
//! * an orifice **gate** (an iris): the orifice diameter as a function of time.
//!
//! The same types drive the ODE (`silo model`), the DEM (`silo dem`) and, later, the controller,
//! whose actuators they are.

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid, require_non_negative, require_positive};

/// A value over time: a constant, or piecewise-linear through `[t, value]` points (times in
/// seconds since the orifice opened, strictly increasing), held at the first value before the
/// first point and at the last after the last. A step is written as a short ramp: the DEM needs
/// every moving wall to move at a finite speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Schedule {
    /// the same value at all times
    Constant(f64),
    /// `[t, value]` points
    Points(Vec<[f64; 2]>),
}

impl Schedule {
    /// The value at time `t` \[s\].
    pub fn value(&self, t: f64) -> f64 {
        match self {
            Schedule::Constant(v) => *v,
            Schedule::Points(p) => {
                let k = p.partition_point(|q| q[0] <= t);
                if k == 0 {
                    p[0][1]
                } else if k == p.len() {
                    p[k - 1][1]
                } else {
                    let (a, b) = (p[k - 1], p[k]);
                    a[1] + (b[1] - a[1]) * (t - a[0]) / (b[0] - a[0])
                }
            }
        }
    }

    /// The rate of change at time `t` [value/s] (the slope of the segment holding `t`; 0 outside
    /// the points; at a point, the slope of the segment that starts there).
    pub fn rate(&self, t: f64) -> f64 {
        match self {
            Schedule::Constant(_) => 0.0,
            Schedule::Points(p) => {
                let k = p.partition_point(|q| q[0] <= t);
                if k == 0 || k == p.len() {
                    0.0
                } else {
                    let (a, b) = (p[k - 1], p[k]);
                    (b[1] - a[1]) / (b[0] - a[0])
                }
            }
        }
    }

    /// The smallest and largest values the schedule takes.
    pub fn range(&self) -> (f64, f64) {
        match self {
            Schedule::Constant(v) => (*v, *v),
            Schedule::Points(p) => p.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |r, q| {
                (r.0.min(q[1]), r.1.max(q[1]))
            }),
        }
    }

    /// The steepest slope of the schedule [value/s].
    pub fn max_rate(&self) -> f64 {
        match self {
            Schedule::Constant(_) => 0.0,
            Schedule::Points(p) => p
                .windows(2)
                .map(|w| ((w[1][1] - w[0][1]) / (w[1][0] - w[0][0])).abs())
                .fold(0.0, f64::max),
        }
    }

    /// True when the value never changes.
    pub fn is_constant(&self) -> bool {
        let (lo, hi) = self.range();
        lo == hi
    }

    /// Checks the points: at least one, finite, times strictly increasing, and every value
    /// accepted by `check`. `field` names the schedule in errors (`drive.gate.diameter`).
    pub fn validate(&self, field: &str, check: impl Fn(&str, f64) -> Result<()>) -> Result<()> {
        match self {
            Schedule::Constant(v) => check(field, *v),
            Schedule::Points(p) => {
                if p.is_empty() {
                    return Err(invalid(
                        field,
                        f64::NAN,
                        "a schedule needs at least one point",
                    ));
                }
                for (k, q) in p.iter().enumerate() {
                    let tf = format!("{field}[{k}] time");
                    if !q[0].is_finite() {
                        return Err(invalid(&tf, q[0], "must be a finite time [s]"));
                    }
                    if k > 0 && q[0] <= p[k - 1][0] {
                        return Err(invalid(
                            &tf,
                            q[0],
                            format!(
                                "goes back in time: times must increase strictly (the point before is at {} s; write a step as a short ramp)",
                                p[k - 1][0]
                            ),
                        ));
                    }
                    check(&format!("{field}[{k}] value"), q[1])?;
                }
                Ok(())
            }
        }
    }
}

/// A piston resting on the free surface.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "control", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Piston {
    /// Force control: a servo keeps the total downward force (weight included) at
    /// `pressure * pi R_s^2`; the piston moves under that force and the grains' reaction.
    Force {
        /// surcharge sigma_0 on the free surface \[Pa\]
        pressure: Schedule,
        /// piston mass m_p \[kg\] (its inertia; its weight is part of the servo's force)
        #[serde(default = "default_piston_mass")]
        mass: f64,
        /// settling under the load, with the shutter still closed, before the orifice opens \[s\]
        #[serde(default = "default_preload_time")]
        preload_time: f64,
    },
    /// Velocity control: the piston descends at a prescribed speed (relative to the silo) and
    /// reports the force it needs.
    Velocity {
        /// downward speed of the piston [m/s] (>= 0)
        speed: Schedule,
        /// settling under the piston's weight before the orifice opens \[s\]
        #[serde(default = "default_preload_time")]
        preload_time: f64,
        /// piston mass m_p \[kg\] (its weight loads the column while it settles)
        #[serde(default = "default_piston_mass")]
        mass: f64,
    },
}

fn default_piston_mass() -> f64 {
    0.01
}
fn default_preload_time() -> f64 {
    0.1
}

impl Piston {
    /// The time the column settles under the piston before the orifice opens \[s\].
    pub fn preload_time(&self) -> f64 {
        match self {
            Piston::Force { preload_time, .. } | Piston::Velocity { preload_time, .. } => {
                *preload_time
            }
        }
    }

    /// The piston's mass \[kg\].
    pub fn mass(&self) -> f64 {
        match self {
            Piston::Force { mass, .. } | Piston::Velocity { mass, .. } => *mass,
        }
    }

    /// The surcharge at time `t` \[Pa\] (0 for a velocity-controlled piston, whose force is an
    /// outcome).
    pub fn surcharge(&self, t: f64) -> f64 {
        match self {
            Piston::Force { pressure, .. } => pressure.value(t),
            Piston::Velocity { .. } => 0.0,
        }
    }

    fn validate(&self) -> Result<()> {
        match self {
            Piston::Force {
                pressure,
                mass,
                preload_time,
            } => {
                pressure.validate("drive.piston.pressure", require_non_negative)?;
                require_positive("drive.piston.mass", *mass)?;
                require_non_negative("drive.piston.preload_time", *preload_time)
            }
            Piston::Velocity {
                speed,
                preload_time,
                mass,
            } => {
                speed.validate("drive.piston.speed", require_non_negative)?;
                require_positive("drive.piston.mass", *mass)?;
                require_non_negative("drive.piston.preload_time", *preload_time)
            }
        }
    }
}

/// Direction of the silo's vibration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Direction {
    /// along z, against gravity
    #[default]
    Vertical,
    /// along x, across the silo
    Horizontal,
}

/// Sinusoidal vibration of the whole silo (walls, bottom, gate), `s(t) = A(t) sin(2 pi f t)`
/// along `direction`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vibration {
    /// vertical or horizontal
    #[serde(default)]
    pub direction: Direction,
    /// frequency f \[Hz\]
    pub frequency: f64,
    /// displacement amplitude A \[m\]
    pub amplitude: Schedule,
}

impl Vibration {
    /// angular frequency omega = 2 pi f [rad/s]
    pub fn omega(&self) -> f64 {
        std::f64::consts::TAU * self.frequency
    }

    /// The silo's displacement, velocity and acceleration along the direction at time `t`
    /// (\[m\], [m/s], [m/s^2]): `s = A sin(w t)`, `s' = A' sin + A w cos`,
    /// `s'' = 2 A' w cos - A w^2 sin` (A piecewise linear, so A'' = 0 between its points).
    pub fn motion(&self, t: f64) -> (f64, f64, f64) {
        let w = self.omega();
        let (a, da) = (self.amplitude.value(t), self.amplitude.rate(t));
        let (s, c) = (w * t).sin_cos();
        (a * s, da * s + a * w * c, 2.0 * da * w * c - a * w * w * s)
    }

    /// Gamma = A (2 pi f)^2 / g at time `t` [-].
    pub fn gamma(&self, t: f64, gravity: f64) -> f64 {
        self.amplitude.value(t) * self.omega().powi(2) / gravity
    }

    /// peak velocity of the walls A w at time `t` [m/s]
    pub fn peak_velocity(&self, t: f64) -> f64 {
        self.amplitude.value(t) * self.omega()
    }

    fn validate(&self) -> Result<()> {
        require_positive("drive.vibration.frequency", self.frequency)?;
        self.amplitude
            .validate("drive.vibration.amplitude", require_non_negative)
    }
}

/// An iris in the orifice: the orifice diameter over time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gate {
    /// orifice diameter D_o(t) \[m\]; it replaces `silo.orifice_diameter`
    pub diameter: Schedule,
}

/// Everything that acts on the silo during the discharge. All absent: the paper's free
/// discharge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Drives {
    /// a piston on the free surface
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub piston: Option<Piston>,
    /// vibration of the whole silo
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vibration: Option<Vibration>,
    /// the orifice gate
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gate: Option<Gate>,
}

impl Drives {
    /// True when nothing acts on the silo.
    pub fn is_none(&self) -> bool {
        self.piston.is_none() && self.vibration.is_none() && self.gate.is_none()
    }

    /// True when some drive changes with time (the ODE then never stops on an arrest that a
    /// later change could undo).
    pub fn is_time_dependent(&self) -> bool {
        let piston = match &self.piston {
            Some(Piston::Force { pressure, .. }) => !pressure.is_constant(),
            Some(Piston::Velocity { speed, .. }) => !speed.is_constant(),
            None => false,
        };
        let vib = self
            .vibration
            .as_ref()
            .is_some_and(|v| v.amplitude.range().1 > 0.0);
        let gate = self
            .gate
            .as_ref()
            .is_some_and(|g| !g.diameter.is_constant());
        piston || vib || gate
    }

    /// The orifice diameter at time `t` \[m\]: the gate's, or the silo's fixed one.
    pub fn orifice_diameter(&self, t: f64, fixed: f64) -> f64 {
        self.gate.as_ref().map_or(fixed, |g| g.diameter.value(t))
    }

    /// The surcharge on the free surface at time `t` \[Pa\].
    pub fn surcharge(&self, t: f64) -> f64 {
        self.piston.as_ref().map_or(0.0, |p| p.surcharge(t))
    }

    /// The silo's vibration displacement, velocity and acceleration at `t` as vectors
    /// (x, y, z) \[m\], [m/s], [m/s^2]; zero without vibration.
    pub fn silo_motion(&self, t: f64) -> ([f64; 3], [f64; 3], [f64; 3]) {
        match &self.vibration {
            None => ([0.0; 3], [0.0; 3], [0.0; 3]),
            Some(v) => {
                let (s, ds, dds) = v.motion(t);
                let k = match v.direction {
                    Direction::Vertical => 2,
                    Direction::Horizontal => 0,
                };
                let (mut a, mut b, mut c) = ([0.0; 3], [0.0; 3], [0.0; 3]);
                a[k] = s;
                b[k] = ds;
                c[k] = dds;
                (a, b, c)
            }
        }
    }

    /// Checks every drive against the silo: names the field and the value.
    pub fn validate(&self, silo_radius: f64) -> Result<()> {
        if let Some(p) = &self.piston {
            p.validate()?;
        }
        if let Some(v) = &self.vibration {
            v.validate()?;
        }
        if let Some(g) = &self.gate {
            let width = 2.0 * silo_radius;
            g.diameter.validate("drive.gate.diameter", |f, d| {
                require_non_negative(f, d)?;
                if d >= width {
                    return Err(invalid(
                        f,
                        d,
                        format!("the gate must be narrower than the silo diameter {width} m"),
                    ));
                }
                Ok(())
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_interpolates_and_holds() {
        let s = Schedule::Points(vec![[0.0, 1.0], [1.0, 3.0], [2.0, 3.0]]);
        assert_eq!(s.value(-1.0), 1.0);
        assert_eq!(s.value(0.5), 2.0);
        assert_eq!(s.rate(0.5), 2.0);
        assert_eq!(s.value(1.5), 3.0);
        assert_eq!(s.rate(1.5), 0.0);
        assert_eq!(s.value(9.0), 3.0);
        assert_eq!(s.rate(9.0), 0.0);
        assert_eq!(s.range(), (1.0, 3.0));
        assert_eq!(s.max_rate(), 2.0);
    }

    #[test]
    fn vibration_velocity_and_acceleration_are_derivatives() {
        let v = Vibration {
            direction: Direction::Vertical,
            frequency: 50.0,
            amplitude: Schedule::Points(vec![[0.0, 0.0], [0.1, 2e-4]]),
        };
        let h = 1e-7;
        for &t in &[0.013, 0.05, 0.0777] {
            let (_, ds, dds) = v.motion(t);
            let fd = (v.motion(t + h).0 - v.motion(t - h).0) / (2.0 * h);
            let fdd = (v.motion(t + h).1 - v.motion(t - h).1) / (2.0 * h);
            assert!((fd - ds).abs() < 1e-6 * ds.abs().max(1e-3), "{fd} vs {ds}");
            assert!(
                (fdd - dds).abs() < 1e-5 * dds.abs().max(1.0),
                "{fdd} vs {dds}"
            );
        }
        // Gamma = A w^2 / g
        let g = v.gamma(0.1, 9.81);
        assert!((g - 2e-4 * (std::f64::consts::TAU * 50.0).powi(2) / 9.81).abs() < 1e-12);
    }

    #[test]
    fn invalid_drives_name_the_field() {
        let bad_freq = Drives {
            vibration: Some(Vibration {
                direction: Direction::Vertical,
                frequency: -5.0,
                amplitude: Schedule::Constant(1e-4),
            }),
            ..Drives::default()
        };
        let e = bad_freq.validate(0.015).unwrap_err().to_string();
        assert!(
            e.contains("drive.vibration.frequency") && e.contains("-5"),
            "{e}"
        );
        let wide = Drives {
            gate: Some(Gate {
                diameter: Schedule::Points(vec![[0.0, 0.01], [0.1, 0.04]]),
            }),
            ..Drives::default()
        };
        let e = wide.validate(0.015).unwrap_err().to_string();
        assert!(
            e.contains("drive.gate.diameter[1] value") && e.contains("0.04"),
            "{e}"
        );
        let back = Drives {
            gate: Some(Gate {
                diameter: Schedule::Points(vec![[0.0, 0.01], [0.2, 0.012], [0.1, 0.01]]),
            }),
            ..Drives::default()
        };
        let e = back.validate(0.015).unwrap_err().to_string();
        assert!(
            e.contains("drive.gate.diameter[2] time") && e.contains("back in time"),
            "{e}"
        );
        let neg = Drives {
            piston: Some(Piston::Force {
                pressure: Schedule::Constant(f64::NAN),
                mass: 0.01,
                preload_time: 0.1,
            }),
            ..Drives::default()
        };
        let e = neg.validate(0.015).unwrap_err().to_string();
        assert!(
            e.contains("drive.piston.pressure") && e.contains("NaN"),
            "{e}"
        );
    }
}
