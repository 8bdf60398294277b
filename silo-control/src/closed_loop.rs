//! A closed loop run sample by sample, as fast as the computer goes (the simulation loop; the
//! asynchronous loop with a sample clock, [`crate::async_loop`], builds on the same
//! [`Controller`] and [`Plant`] and records the same [`LoopTrace`]).
//!
//! At sample k (t_k = k dt) the controller gets the reading delivered at t_k and the reference
//! over its horizon, `r_i = reference(t_k + (i + 1/2) dt)` (the midpoint of each sample, which
//! is the mean of a linear ramp over it), and its input is held over [t_k, t_(k+1)].

use std::time::Duration;

use serde::Serialize;
use silo_model::ode::jacobian::Input;

use crate::actuators::Violations;
use crate::error::Result;
use crate::mpc::QpStatus;
use crate::plant::{Plant, PlantTruth};
use crate::{Controller, StepResult};

/// The record of a closed-loop run, one entry per sample.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LoopTrace {
    /// start of each sample \[s\]
    pub time: Vec<f64>,
    /// the reference for the sample [kg/s]
    pub reference: Vec<f64>,
    /// the plant's true mean flow over the sample [kg/s] (NaN where the plant does not know)
    pub flow: Vec<f64>,
    /// the plant's true mass at the end of the sample \[kg\] (NaN where unknown)
    pub mass: Vec<f64>,
    /// the estimator's flow when the decision was made [kg/s]
    pub estimated_flow: Vec<f64>,
    /// the estimator's disturbance [- or kg/s]
    pub disturbance: Vec<f64>,
    /// the input applied over the sample
    #[serde(serialize_with = "crate::wire::inputs")]
    pub inputs: Vec<Input>,
    /// how each sample's QP ended
    pub qp_status: Vec<QpStatus>,
    /// whether the safe action replaced the QP's solution, per sample
    pub safe: Vec<bool>,
    /// samples on which the safe action was taken [-]
    pub safe_actions: usize,
    /// time of each controller step \[s\]
    pub step_times: Vec<Duration>,
    /// time of each sample's QP (building, updating and solving it; zero for a PID) \[s\]
    pub solve_times: Vec<Duration>,
    /// the violations the plant counted over the run
    pub violations: Violations,
    /// sample period \[s\]
    pub sample_period: f64,
}

/// Runs `samples` samples of `controller` on `plant`, tracking `reference(t)` [kg/s], and
/// calls `observe` with each step's result (for logging or timing; pass `|_, _| {}`).
pub fn run_loop<C, P>(
    controller: &mut C,
    plant: &mut P,
    reference: impl Fn(f64) -> f64,
    samples: usize,
    mut observe: impl FnMut(usize, &StepResult),
) -> Result<LoopTrace>
where
    C: Controller + ?Sized,
    P: Plant + ?Sized,
{
    let dt = controller.sample_period();
    let horizon = controller.horizon().max(1);
    let mut trace = LoopTrace {
        sample_period: dt,
        ..LoopTrace::default()
    };
    let mut window = vec![0.0; horizon];
    let mut measurement = plant.read()?;
    for k in 0..samples {
        let t = k as f64 * dt;
        for (i, r) in window.iter_mut().enumerate() {
            *r = reference(t + (i as f64 + 0.5) * dt);
        }
        let result = controller.step(&measurement, &window)?;
        observe(k, &result);
        plant.apply(result.input);
        measurement = plant.advance(dt)?;
        trace.record(t, window[0], &result, plant.truth());
    }
    trace.violations = plant.violations();
    Ok(trace)
}

impl LoopTrace {
    /// Records sample `t` \[s\]: the reference `reference` [kg/s] it tracked, the controller's
    /// `result` (whose input the plant held over the sample) and the plant's truth at its end.
    pub(crate) fn record(
        &mut self,
        t: f64,
        reference: f64,
        result: &StepResult,
        truth: Option<PlantTruth>,
    ) {
        self.time.push(t);
        self.reference.push(reference);
        self.flow.push(truth.map_or(f64::NAN, |s| s.interval_flow));
        self.mass.push(truth.map_or(f64::NAN, |s| s.mass));
        self.estimated_flow.push(result.estimate.flow);
        self.disturbance.push(result.estimate.disturbance);
        self.inputs.push(result.input);
        self.qp_status.push(result.qp_status);
        self.safe.push(result.safe);
        self.safe_actions += usize::from(result.safe);
        self.step_times.push(result.step_time);
        self.solve_times.push(result.solve_time);
    }

    /// The number of samples recorded.
    pub fn len(&self) -> usize {
        self.time.len()
    }

    /// True when no sample was recorded.
    pub fn is_empty(&self) -> bool {
        self.time.is_empty()
    }
}
