//! What a controller acts on: the [`Plant`] trait (apply an input, advance one sample, read the
//! load cell) and [`OdePlant`], the energy-balance model with its own parameters.
//!
//! A measurement is what a rig gives: the mass on a load cell, either under the silo (its
//! content M) or under the discharge (a scale reading M_0 - M), with Gaussian noise, a
//! resolution (the reading is rounded to it) and a delay of whole samples. Noise is drawn from a
//! seeded ChaCha generator, so a run repeats exactly.
//!
//! A plant clamps nothing: it applies what it is given and counts what breaks the actuator
//! limits ([`ActuatorSet::check`]); keeping the input feasible is the controller's job.

use std::collections::VecDeque;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use silo_model::FlowModel;
use silo_model::ode::jacobian::Input;

use crate::actuators::{ActuatorSet, Violations};
use crate::error::{ControlError, Result, invalid, require_non_negative};
use crate::model::CycleModel;

/// Where the load cell sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoadCell {
    /// under the silo: it reads the mass in the silo M \[kg\] (a loss-in-weight feeder)
    #[default]
    Silo,
    /// under the discharge: it reads the discharged mass M_0 - M \[kg\]
    Scale,
}

/// One reading of the load cell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// when the reading was delivered, since the orifice opened \[s\]
    pub time: f64,
    /// the reading \[kg\]: the silo's mass, or the discharged mass (see [`LoadCell`])
    pub mass: f64,
}

/// The load cell of a simulated rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    /// where the cell sits
    #[serde(default)]
    pub load_cell: LoadCell,
    /// standard deviation of the Gaussian reading noise \[kg\]
    #[serde(default)]
    pub noise_std: f64,
    /// resolution: readings are rounded to a multiple of it \[kg\] (0: exact)
    #[serde(default)]
    pub resolution: f64,
    /// delay between sampling and delivery \[samples\]
    #[serde(default)]
    pub delay: usize,
    /// seed of the noise generator
    #[serde(default)]
    pub seed: u64,
}

impl Default for Sensor {
    /// An exact, immediate silo load cell.
    fn default() -> Self {
        Self {
            load_cell: LoadCell::Silo,
            noise_std: 0.0,
            resolution: 0.0,
            delay: 0,
            seed: 0,
        }
    }
}

impl Sensor {
    /// Checks the ranges; fields are named under `sensor`.
    pub fn validate(&self) -> Result<()> {
        require_non_negative("sensor.noise_std", self.noise_std)?;
        require_non_negative("sensor.resolution", self.resolution)?;
        Ok(())
    }
}

/// A simulated load cell's signal path: the true readings go into a delay line of
/// `sensor.delay` samples; what comes out gets the seeded Gaussian noise and is rounded to the
/// resolution. Shared by every simulated plant.
#[derive(Debug, Clone)]
pub struct LoadCellLine {
    sensor: Sensor,
    rng: ChaCha8Rng,
    noise: Option<Normal<f64>>,
    line: VecDeque<f64>,
}

impl LoadCellLine {
    /// A line for `sensor`, filled with the reading `initial` \[kg\].
    pub fn new(sensor: Sensor, initial: f64) -> Result<Self> {
        sensor.validate()?;
        let noise = if sensor.noise_std > 0.0 {
            Some(
                Normal::new(0.0, sensor.noise_std)
                    .map_err(|e| invalid("sensor.noise_std", sensor.noise_std, e.to_string()))?,
            )
        } else {
            None
        };
        let line = std::iter::repeat_n(initial, sensor.delay + 1).collect();
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(sensor.seed),
            sensor,
            noise,
            line,
        })
    }

    /// The sensor.
    pub fn sensor(&self) -> &Sensor {
        &self.sensor
    }

    /// Refills the line with the reading `reading` \[kg\] (a plant that starts elsewhere).
    pub fn reset(&mut self, reading: f64) {
        self.line.iter_mut().for_each(|r| *r = reading);
    }

    /// A new true reading \[kg\], sampled at the end of a sample.
    pub fn push(&mut self, reading: f64) {
        self.line.push_back(reading);
        while self.line.len() > self.sensor.delay + 1 {
            self.line.pop_front();
        }
    }

    /// The reading delivered now, at time `time` \[s\]: the delayed one, with noise and rounding.
    pub fn deliver(&mut self, time: f64) -> Measurement {
        let mut y = self.line.front().copied().unwrap_or(0.0);
        if let Some(n) = &self.noise {
            y += n.sample(&mut self.rng);
        }
        let r = self.sensor.resolution;
        if r > 0.0 {
            y = (y / r).round() * r;
        }
        Measurement { time, mass: y }
    }
}

/// Refuses a sample period that is not a finite time > 0 (every plant's `advance` checks it).
pub fn check_sample_period(dt: f64) -> Result<()> {
    if dt.is_finite() && dt > 0.0 {
        Ok(())
    } else {
        Err(ControlError::Plant(format!(
            "a sample must last a finite time > 0, not dt = {dt} s"
        )))
    }
}

/// What a simulated plant knows about itself and a rig does not: for scoring a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlantTruth {
    /// time since the orifice opened \[s\]
    pub time: f64,
    /// mass in the silo \[kg\]
    pub mass: f64,
    /// mean outlet flow rate over the last sample, (M_before - M_after) / dt [kg/s]
    pub interval_flow: f64,
}

/// Something a controller drives: a simulation or a rig.
pub trait Plant {
    /// Sets the input held over the next sample (zero-order hold). Nothing is clamped: inputs
    /// that break the actuator limits are applied and counted ([`Plant::violations`]).
    fn apply(&mut self, input: Input);

    /// Advances one sample of `dt` \[s\] with the applied input held and returns the reading
    /// delivered at its end.
    fn advance(&mut self, dt: f64) -> Result<Measurement>;

    /// The reading the load cell delivers now, without advancing (the first one of a run).
    fn read(&mut self) -> Result<Measurement>;

    /// The constraint violations seen on applied inputs so far.
    fn violations(&self) -> Violations;

    /// The true state, where the plant knows it (a simulation does, a rig does not).
    fn truth(&self) -> Option<PlantTruth> {
        None
    }
}

/// The energy-balance model as a plant: the quasi-static flow rate, averaged over a vibration
/// cycle, integrated over each sample with the input held (classical RK4 on s = sqrt(M), which
/// stays smooth to the end of the discharge, over `substeps` steps per sample). Its
/// [`FlowModel`] is its own: give it parameters that differ from the controller's to test
/// robustness to model error.
#[derive(Debug, Clone)]
pub struct OdePlant {
    model: CycleModel,
    actuators: ActuatorSet,
    cell: LoadCellLine,
    time: f64,
    mass: f64,
    initial_mass: f64,
    input: Input,
    in_force: Input,
    interval_flow: f64,
    violations: Violations,
    substeps: usize,
    /// a factor on the flow over time, which the controller's model does not have
    flow_gain: Option<silo_model::Schedule>,
}

impl OdePlant {
    /// Integration steps per sample (RK4): the flow changes little within a sample except near
    /// the end, where Q ~ sqrt(M) is smooth in s = sqrt(M).
    pub const DEFAULT_SUBSTEPS: usize = 8;
    /// Vibration phases averaged over a cycle.
    pub const DEFAULT_CYCLE_NODES: usize = 16;

    /// The plant of `model` at its initial fill, with `initial` applied before the orifice
    /// opens, read by `sensor`, checking inputs against `actuators`.
    pub fn new(
        model: FlowModel,
        actuators: ActuatorSet,
        sensor: Sensor,
        initial: Input,
    ) -> Result<Self> {
        let mass = model.initial_mass;
        let first = match sensor.load_cell {
            LoadCell::Silo => mass,
            LoadCell::Scale => 0.0,
        };
        Ok(Self {
            model: CycleModel::new(model, Self::DEFAULT_CYCLE_NODES),
            actuators,
            cell: LoadCellLine::new(sensor, first)?,
            time: 0.0,
            mass,
            initial_mass: mass,
            input: initial,
            in_force: initial,
            interval_flow: 0.0,
            violations: Violations::default(),
            substeps: Self::DEFAULT_SUBSTEPS,
            flow_gain: None,
        })
    }

    /// The same plant with its flow multiplied by `gain(t)` [-] (t since the orifice opened
    /// \[s\]): a disturbance no model has, e.g. a surge of the flow over an interval, for tests of
    /// its rejection. The gain must be finite and >= 0 at every point; an invalid one is
    /// refused, naming `plant.flow_gain`.
    pub fn with_flow_gain(mut self, gain: silo_model::Schedule) -> Result<Self> {
        gain.validate("plant.flow_gain", silo_model::error::require_non_negative)?;
        self.flow_gain = Some(gain);
        Ok(self)
    }

    /// The same plant with `n` (at least 1) RK4 steps per sample.
    #[must_use]
    pub fn with_substeps(mut self, n: usize) -> Self {
        self.substeps = n.max(1);
        self
    }

    /// The same plant starting with mass `mass` \[kg\] in the silo instead of its fill.
    #[must_use]
    pub fn with_mass(mut self, mass: f64) -> Self {
        self.mass = mass.max(0.0);
        let reading = self.true_reading();
        self.cell.reset(reading);
        self
    }

    /// The plant's own model.
    pub fn model(&self) -> &FlowModel {
        &self.model.model
    }

    /// Mass in the silo \[kg\].
    pub fn mass(&self) -> f64 {
        self.mass
    }

    /// Time since the orifice opened \[s\].
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The input that acted over the last sample.
    pub fn input_in_force(&self) -> Input {
        self.in_force
    }

    /// The cycle-averaged quasi-static flow rate now, under the applied input [kg/s].
    pub fn flow(&self) -> f64 {
        self.model.flow(self.mass, &self.input)
    }

    /// The cycle-averaged quasi-static flow rate at mass `mass` \[kg\] under `input` [kg/s].
    pub fn flow_at(&self, mass: f64, input: &Input) -> f64 {
        self.model.flow(mass, input)
    }

    fn true_reading(&self) -> f64 {
        match self.cell.sensor().load_cell {
            LoadCell::Silo => self.mass,
            LoadCell::Scale => self.initial_mass - self.mass,
        }
    }

    fn deliver(&mut self) -> Measurement {
        self.cell.deliver(self.time)
    }

    /// ds/dt for s = sqrt(M) under the applied input, at time `t` \[s\].
    fn rate(&self, s: f64, t: f64) -> f64 {
        let floor = 1e-3 * self.model.model.empty_mass.sqrt();
        let s = s.max(floor);
        let gain = self.flow_gain.as_ref().map_or(1.0, |g| g.value(t));
        -0.5 * gain * self.model.flow(s * s, &self.input) / s
    }
}

impl Plant for OdePlant {
    fn apply(&mut self, input: Input) {
        self.input = input;
    }

    fn advance(&mut self, dt: f64) -> Result<Measurement> {
        check_sample_period(dt)?;
        self.violations += self.actuators.check(&self.in_force, &self.input, dt);
        self.in_force = self.input;
        let before = self.mass;
        let empty = self.model.model.empty_mass;
        let h = dt / self.substeps as f64;
        let mut s = self.mass.max(0.0).sqrt();
        for i in 0..self.substeps {
            if s * s <= empty {
                s = 0.0;
                break;
            }
            let t = self.time + i as f64 * h;
            let k1 = self.rate(s, t);
            let k2 = self.rate(s + 0.5 * h * k1, t + 0.5 * h);
            let k3 = self.rate(s + 0.5 * h * k2, t + 0.5 * h);
            let k4 = self.rate(s + h * k3, t + h);
            s = (s + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)).max(0.0);
        }
        // less than a grain left: the silo is empty
        self.mass = if s * s <= empty { 0.0 } else { s * s };
        self.interval_flow = (before - self.mass) / dt;
        self.time += dt;
        let reading = self.true_reading();
        self.cell.push(reading);
        Ok(self.deliver())
    }

    fn read(&mut self) -> Result<Measurement> {
        Ok(self.deliver())
    }

    fn violations(&self) -> Violations {
        self.violations
    }

    fn truth(&self) -> Option<PlantTruth> {
        Some(PlantTruth {
            time: self.time,
            mass: self.mass,
            interval_flow: self.interval_flow,
        })
    }
}
