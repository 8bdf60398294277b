//! The cycle-averaged quasi-static flow the controllers predict with and the ODE plant
//! integrates.

use std::f64::consts::TAU;

use silo_model::FlowModel;
use silo_model::ode::jacobian::{FlowJacobian, Input};

/// A [`FlowModel`] read as the controller reads it: the quasi-static flow rate averaged over a
/// vibration cycle (`nodes` phases, midpoint rule), which is the exact flow when no vibration
/// acts (then one phase is used).
#[derive(Debug, Clone)]
pub struct CycleModel {
    /// the energy-balance model
    pub model: FlowModel,
    /// phases per vibration cycle when the amplitude is not zero
    pub nodes: usize,
    /// below this amplitude the gain on the amplitude is the secant to it \[m\] (0: the
    /// tangent always; see [`CycleModel::with_amplitude_probe`])
    pub amplitude_probe: f64,
}

impl CycleModel {
    /// `model` averaged over `nodes` phases of a cycle (at least one), with no amplitude probe.
    pub fn new(model: FlowModel, nodes: usize) -> Self {
        Self {
            model,
            nodes: nodes.max(1),
            amplitude_probe: 0.0,
        }
    }

    /// The same model whose gain on the vibration amplitude, below `probe` \[m\], is the secant
    /// from the amplitude in force to `probe`. A vibration acts on the mean flow through even
    /// powers of its amplitude (the cycle average of g + s'' and of (A w)^2), so the tangent at
    /// rest is zero and a linearisation there could never start the shaking; the secant is what
    /// a move to `probe` would do.
    pub fn with_amplitude_probe(mut self, probe: f64) -> Self {
        self.amplitude_probe = probe.max(0.0);
        self
    }

    fn nodes_for(&self, u: &Input) -> usize {
        if u.amplitude != 0.0 { self.nodes } else { 1 }
    }

    /// The cycle-averaged flow rate and its derivatives at mass `mass` \[kg\] under `u`.
    pub fn jacobian(&self, mass: f64, u: &Input) -> FlowJacobian {
        let mut j = self
            .model
            .mean_flow_jacobian(mass.max(0.0), u, self.nodes_for(u));
        let probe = self.amplitude_probe;
        if probe > 0.0 && u.amplitude < probe {
            let far = Input {
                amplitude: probe,
                ..*u
            };
            j.dq_du[Input::AMPLITUDE] =
                (self.flow(mass, &far) - self.flow(mass, u)) / (probe - u.amplitude);
        }
        j
    }

    /// The cycle-averaged quasi-static flow rate [kg/s] at mass `mass` \[kg\] under `u`.
    pub fn flow(&self, mass: f64, u: &Input) -> f64 {
        let n = self.nodes_for(u);
        let axis = self.model.vibration_axis();
        let mass = mass.max(0.0);
        let step = TAU / n as f64;
        (0..n)
            .map(|k| {
                let act = u.actuation(&axis, (k as f64 + 0.5) * step);
                self.model.free_flow_under(mass, &act).max(0.0)
            })
            .sum::<f64>()
            / n as f64
    }
}
