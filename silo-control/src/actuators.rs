//! The actuators a controller may move: the surcharge on the free surface \[Pa\], the vibration
//! amplitude \[m\] and the gate (orifice) diameter \[m\], each with bounds, a rate limit, a
//! move-penalty weight and a use cost; and the check every plant runs on what it is asked to
//! apply.
//!
//! A configuration ([`Actuators`], serde, unknown fields refused) is resolved once against the
//! controller's model into an [`ActuatorSet`], which is what the controllers and plants use.
//! An actuator that is absent, or present with `active = false`, is held at its `rest` value
//! (absent: no surcharge, no vibration, the silo's own orifice).
//!
//! ```toml
//! [gate]
//! active = true
//! min = 0.008        # D_o [m], > 0
//! max = 0.020        # [m], < 2 R_s
//! rate = 0.02        # |dD_o/dt| [m/s]
//! rest = 0.015       # the safe action's target; the use cost is measured from it [m]
//! move_weight = 1.0  # weight of (Delta D_o / (max - min))^2 per sample
//! use_weight = 0.0   # weight of ((D_o - rest) / (max - min))^2 per sample
//! ```

use serde::{Deserialize, Serialize};
use silo_model::FlowModel;
use silo_model::ode::jacobian::Input;

use crate::error::{Result, invalid, require_finite, require_non_negative, require_positive};

/// One of the three actuator channels, in the order of [`Input::to_array`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Channel {
    /// surcharge sigma_0 on the free surface \[Pa\] (a force-controlled piston)
    Surcharge,
    /// vibration displacement amplitude A \[m\] (direction and frequency are the model's
    /// vibration axis)
    Amplitude,
    /// gate (orifice) diameter D_o \[m\]
    Gate,
}

impl Channel {
    /// The three channels in the order of [`Input::to_array`].
    pub const ALL: [Channel; 3] = [Channel::Surcharge, Channel::Amplitude, Channel::Gate];

    /// Index into [`Input::to_array`] and the Jacobians' `dq_du`.
    pub fn index(self) -> usize {
        match self {
            Channel::Surcharge => Input::SURCHARGE,
            Channel::Amplitude => Input::AMPLITUDE,
            Channel::Gate => Input::ORIFICE_DIAMETER,
        }
    }

    /// The configuration key: `surcharge`, `amplitude` or `gate`.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Surcharge => "surcharge",
            Channel::Amplitude => "amplitude",
            Channel::Gate => "gate",
        }
    }

    /// The SI unit of the channel's value.
    pub fn unit(self) -> &'static str {
        match self {
            Channel::Surcharge => "Pa",
            Channel::Amplitude | Channel::Gate => "m",
        }
    }
}

fn yes() -> bool {
    true
}

fn unset() -> f64 {
    f64::NAN
}

fn default_move_weight() -> f64 {
    1.0
}

/// The configuration of one actuator. Bounds and rate may be left out of an inactive one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Actuator {
    /// whether the controller moves it (default true); an inactive actuator is held at `rest`
    #[serde(default = "yes")]
    pub active: bool,
    /// lower bound [unit of the channel: Pa or m]
    #[serde(default = "unset")]
    pub min: f64,
    /// upper bound [Pa or m]
    #[serde(default = "unset")]
    pub max: f64,
    /// rate limit: the largest |du/dt| [Pa/s or m/s]
    #[serde(default = "unset")]
    pub rate: f64,
    /// the value held while inactive, the safe action's target and the origin of the use cost
    /// [Pa or m]
    pub rest: f64,
    /// weight of the normalised move `(Delta u / (max - min))^2` per sample in the MPC's cost
    /// [-] (the tracking term is `tracking_weight (Delta Q / flow_scale)^2`)
    #[serde(default = "default_move_weight")]
    pub move_weight: f64,
    /// weight of the normalised use `((u - rest) / (max - min))^2` per sample [-]: what running
    /// the actuator away from rest costs (so that "vibration costs more" can be said)
    #[serde(default)]
    pub use_weight: f64,
}

impl Actuator {
    /// An active actuator with bounds `[min, max]`, rate limit `rate`, rest value `rest`, move
    /// weight 1 and no use cost.
    #[must_use]
    pub fn active(min: f64, max: f64, rate: f64, rest: f64) -> Self {
        Self {
            active: true,
            min,
            max,
            rate,
            rest,
            move_weight: default_move_weight(),
            use_weight: 0.0,
        }
    }

    /// An inactive actuator held at `value`.
    #[must_use]
    pub fn held(value: f64) -> Self {
        Self {
            active: false,
            min: value,
            max: value,
            rate: 0.0,
            rest: value,
            move_weight: 0.0,
            use_weight: 0.0,
        }
    }

    /// The same actuator with move weight `w` [-].
    #[must_use]
    pub fn move_weight(mut self, w: f64) -> Self {
        self.move_weight = w;
        self
    }

    /// The same actuator with use weight `w` [-].
    #[must_use]
    pub fn use_weight(mut self, w: f64) -> Self {
        self.use_weight = w;
        self
    }
}

/// Which actuators the controller moves, and how. Absent ones are held at rest (no
/// surcharge, no vibration, the silo's own orifice).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Actuators {
    /// the surcharge sigma_0 on the free surface \[Pa\]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surcharge: Option<Actuator>,
    /// the vibration amplitude A \[m\]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub amplitude: Option<Actuator>,
    /// the gate diameter D_o \[m\]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gate: Option<Actuator>,
}

impl Actuators {
    /// The configuration of a channel.
    pub fn get(&self, channel: Channel) -> Option<&Actuator> {
        match channel {
            Channel::Surcharge => self.surcharge.as_ref(),
            Channel::Amplitude => self.amplitude.as_ref(),
            Channel::Gate => self.gate.as_ref(),
        }
    }

    /// Checks every value against the model's silo and resolves the configuration. Errors name
    /// the field as `actuators.<channel>.<key>` and the value.
    pub fn resolve(&self, model: &FlowModel) -> Result<ActuatorSet> {
        let mut limits = [Limits::held(0.0); 3];
        for channel in Channel::ALL {
            let natural = match channel {
                Channel::Gate => model.orifice_diameter,
                _ => 0.0,
            };
            limits[channel.index()] = match self.get(channel) {
                None => Limits::held(natural),
                Some(a) => resolve_one(channel, a, model)?,
            };
        }
        Ok(ActuatorSet { limits })
    }
}

fn resolve_one(channel: Channel, a: &Actuator, model: &FlowModel) -> Result<Limits> {
    let name = channel.name();
    let field = |key: &str| format!("actuators.{name}.{key}");
    let physical = |key: &str, v: f64| -> Result<()> {
        match channel {
            Channel::Surcharge if v < 0.0 => Err(invalid(
                &field(key),
                v,
                "a surcharge cannot be negative (a piston cannot pull the grains)",
            )),
            Channel::Amplitude if v < 0.0 => Err(invalid(
                &field(key),
                v,
                "a vibration amplitude cannot be negative",
            )),
            Channel::Gate if v <= 0.0 => {
                Err(invalid(&field(key), v, "a gate diameter must be positive"))
            }
            Channel::Gate if v >= 2.0 * model.radius => Err(invalid(
                &field(key),
                v,
                format!(
                    "the gate must be narrower than the silo (2 * radius = {} m)",
                    2.0 * model.radius
                ),
            )),
            _ => Ok(()),
        }
    };
    require_finite(&field("rest"), a.rest)?;
    physical("rest", a.rest)?;
    if !a.active {
        return Ok(Limits::held(a.rest));
    }
    require_finite(&field("min"), a.min)?;
    require_finite(&field("max"), a.max)?;
    physical("min", a.min)?;
    physical("max", a.max)?;
    if a.min > a.max {
        return Err(invalid(
            &field("min"),
            a.min,
            format!("must not exceed {} = {}", field("max"), a.max),
        ));
    }
    if a.min == a.max {
        return Err(invalid(
            &field("max"),
            a.max,
            format!(
                "an active actuator needs max > min = {} (or set active = false)",
                a.min
            ),
        ));
    }
    if a.rate < 0.0 {
        return Err(invalid(
            &field("rate"),
            a.rate,
            "a rate limit cannot be negative",
        ));
    }
    require_positive(&field("rate"), a.rate)?;
    if a.rest < a.min || a.rest > a.max {
        return Err(invalid(
            &field("rest"),
            a.rest,
            format!("must lie within [min, max] = [{}, {}]", a.min, a.max),
        ));
    }
    require_non_negative(&field("move_weight"), a.move_weight)?;
    require_non_negative(&field("use_weight"), a.use_weight)?;
    Ok(Limits {
        active: true,
        min: a.min,
        max: a.max,
        rate: a.rate,
        rest: a.rest,
        move_weight: a.move_weight,
        use_weight: a.use_weight,
    })
}

/// The resolved limits of one channel (an inactive one has `min = max = rest` and rate 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Limits {
    /// whether the controller moves it
    pub active: bool,
    /// lower bound [Pa or m]
    pub min: f64,
    /// upper bound [Pa or m]
    pub max: f64,
    /// largest |du/dt| [Pa/s or m/s]
    pub rate: f64,
    /// rest value [Pa or m]
    pub rest: f64,
    /// move-penalty weight [-]
    pub move_weight: f64,
    /// use-cost weight [-]
    pub use_weight: f64,
}

impl Limits {
    fn held(value: f64) -> Self {
        Self {
            active: false,
            min: value,
            max: value,
            rate: 0.0,
            rest: value,
            move_weight: 0.0,
            use_weight: 0.0,
        }
    }

    /// `max - min` [Pa or m] (0 for an inactive channel).
    pub fn range(&self) -> f64 {
        self.max - self.min
    }

    /// The tolerance of the bound checks: 1e-9 of the range, or of the value's size for an
    /// inactive channel [Pa or m].
    fn tolerance(&self) -> f64 {
        1e-9 * self.range().max(self.max.abs()).max(self.min.abs())
    }
}

/// Counts of constraint violations seen on applied inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Violations {
    /// samples x channels outside `[min, max]` (for an inactive channel: away from its rest)
    pub bounds: usize,
    /// samples x channels that moved faster than the rate limit
    pub rate: usize,
}

impl Violations {
    /// bounds + rate
    pub fn total(&self) -> usize {
        self.bounds + self.rate
    }
}

impl std::ops::AddAssign for Violations {
    fn add_assign(&mut self, other: Self) {
        self.bounds += other.bounds;
        self.rate += other.rate;
    }
}

/// The resolved actuators: limits per channel, indexed as [`Input::to_array`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ActuatorSet {
    limits: [Limits; 3],
}

impl ActuatorSet {
    /// The limits of a channel.
    pub fn limits(&self, channel: Channel) -> &Limits {
        &self.limits[channel.index()]
    }

    /// The active channels, in the order of [`Channel::ALL`].
    pub fn active(&self) -> Vec<Channel> {
        Channel::ALL
            .into_iter()
            .filter(|c| self.limits(*c).active)
            .collect()
    }

    /// Every channel at its rest value.
    pub fn rest_input(&self) -> Input {
        Input::from_array(self.limits.map(|l| l.rest))
    }

    /// `input` with every channel clamped into its bounds (inactive ones at rest).
    pub fn clamp(&self, input: &Input) -> Input {
        let u = input.to_array();
        Input::from_array(std::array::from_fn(|i| {
            u[i].clamp(self.limits[i].min, self.limits[i].max)
        }))
    }

    /// The input closest to `target` that one sample of `dt` \[s\] can reach from `last` within
    /// every rate limit, clamped into the bounds wherever the rate allows (a channel that
    /// starts out of bounds moves toward them at its full rate). Inactive channels go to rest.
    pub fn reachable(&self, last: &Input, target: &Input, dt: f64) -> Input {
        let (u0, ut) = (last.to_array(), target.to_array());
        Input::from_array(std::array::from_fn(|i| {
            let l = &self.limits[i];
            if !l.active {
                return l.rest;
            }
            let step = l.rate * dt;
            let goal = ut[i].clamp(l.min, l.max);
            goal.clamp(u0[i] - step, u0[i] + step)
        }))
    }

    /// The violations of applying `next` for a sample of `dt` \[s\] after `previous`: per channel,
    /// a bound violation when `next` lies outside `[min, max]` by more than 1e-9 of the range,
    /// a rate violation when `|next - previous| > rate dt` by more than that.
    pub fn check(&self, previous: &Input, next: &Input, dt: f64) -> Violations {
        let (p, n) = (previous.to_array(), next.to_array());
        let mut v = Violations::default();
        for i in 0..3 {
            let l = &self.limits[i];
            let tol = l.tolerance();
            // written so that a NaN counts as a violation
            let within = n[i] >= l.min - tol && n[i] <= l.max + tol;
            if !within {
                v.bounds += 1;
            }
            let moved = (n[i] - p[i]).abs();
            let slow = moved <= l.rate * dt + tol;
            if !slow {
                v.rate += 1;
            }
        }
        v
    }
}
