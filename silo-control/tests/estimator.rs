//! The extended Kalman filter against an ODE plant whose model differs from the filter's: it
//! must converge to the plant's true mass and flow rate under load-cell noise, with errors
//! that its own covariance accounts for, and a flow accuracy between the bounds the noise
//! sets (no better than a straight-line fit through every reading, no worse than the
//! difference of two readings).

use silo_control::{
    Actuators, Disturbance, Ekf, EstimatorConfig, Input, LoadCell, OdePlant, Plant, Sensor,
};
use silo_model::{FlowModel, Scenario};

const DT: f64 = 0.02;
const NOISE: f64 = 2e-5;
const RESOLUTION: f64 = 1e-5;

struct Case {
    load_cell: LoadCell,
    delay: usize,
    disturbance: Disturbance,
}

struct Outcome {
    /// (M error / sigma_M)^2 + (Q error / sigma_Q)^2 summed, and the count
    nees: f64,
    count: usize,
    final_flow_error: f64,
    final_flow_std: f64,
    final_mass_error: f64,
    final_mass_std: f64,
    true_flow: f64,
}

/// The controller's model is silo-mini's; the plant's has rho_b, alpha and rho_o / rho_b 20%
/// higher (it flows 1.44 times faster). The gate is held at 13 mm.
fn run(case: &Case, seed: u64, samples: usize) -> Outcome {
    let scenario = Scenario::silo_mini();
    let model = FlowModel::new(&scenario).unwrap();
    let mut plant_scenario = scenario.clone();
    plant_scenario.fill.bulk_density *= 1.2;
    plant_scenario.model.alpha *= 1.2;
    plant_scenario.model.orifice_density_ratio *= 1.2;
    let plant_model = FlowModel::new(&plant_scenario).unwrap();
    let actuators = Actuators::default().resolve(&model).unwrap();
    let u = Input {
        surcharge: 0.0,
        amplitude: 0.0,
        orifice_diameter: 0.013,
    };
    let sensor = Sensor {
        load_cell: case.load_cell,
        noise_std: NOISE,
        resolution: RESOLUTION,
        delay: case.delay,
        seed,
    };
    let mut plant = OdePlant::new(plant_model, actuators, sensor, u).unwrap();
    let config = EstimatorConfig {
        load_cell: case.load_cell,
        measurement_std: NOISE,
        resolution: RESOLUTION,
        delay: case.delay,
        disturbance: case.disturbance,
        disturbance_walk: match case.disturbance {
            Disturbance::FlowGain => 0.05,
            Disturbance::FlowBias => 0.05 * 0.03,
        },
        mass_walk: 0.0,
        initial_mass_std: 2e-2,
        initial_disturbance_std: match case.disturbance {
            Disturbance::FlowGain => 1.0,
            Disturbance::FlowBias => 0.03,
        },
        input_lag: 0.0,
    };
    // the filter knows the initial mass only as the scale's zero or a first reading
    let first = plant.read().unwrap().mass;
    let initial_mass = match case.load_cell {
        LoadCell::Silo => first,
        LoadCell::Scale => plant.mass(),
    };
    let mut ekf = Ekf::new(&model, config, DT, initial_mass, 8).unwrap();
    let mut measurement = first;
    let mut out = Outcome {
        nees: 0.0,
        count: 0,
        final_flow_error: 0.0,
        final_flow_std: 0.0,
        final_mass_error: 0.0,
        final_mass_std: 0.0,
        true_flow: 0.0,
    };
    for k in 0..samples {
        let e = ekf
            .update(&silo_control::Measurement {
                time: k as f64 * DT,
                mass: measurement,
            })
            .unwrap();
        // the truth now: mass, and the flow the plant would have under the applied input
        let true_mass = plant.mass();
        let true_flow = plant.flow_at(true_mass, &u);
        if k >= 15 {
            let em = (e.mass - true_mass) / e.mass_std;
            let eq = (e.flow - true_flow) / e.flow_std;
            out.nees += em * em + eq * eq;
            out.count += 1;
        }
        if k + 1 == samples {
            out.final_flow_error = e.flow - true_flow;
            out.final_flow_std = e.flow_std;
            out.final_mass_error = e.mass - true_mass;
            out.final_mass_std = e.mass_std;
            out.true_flow = true_flow;
        }
        ekf.applied(u);
        plant.apply(u);
        measurement = plant.advance(DT).unwrap().mass;
    }
    out
}

fn check(case: Case) {
    let samples = 60;
    let seeds = 24;
    let mut nees = 0.0;
    let mut count = 0;
    let mut flow_sq = 0.0;
    let mut mass_sq = 0.0;
    let mut last = None;
    for seed in 0..seeds {
        let o = run(&case, seed, samples);
        nees += o.nees;
        count += o.count;
        flow_sq += o.final_flow_error.powi(2);
        mass_sq += o.final_mass_error.powi(2);
        // every run converges: the final errors lie within 4 sigma of the filter's own
        assert!(
            o.final_flow_error.abs() < 4.0 * o.final_flow_std,
            "seed {seed}: flow error {} vs sigma {}",
            o.final_flow_error,
            o.final_flow_std
        );
        assert!(
            o.final_mass_error.abs() < 4.0 * o.final_mass_std,
            "seed {seed}: mass error {} vs sigma {}",
            o.final_mass_error,
            o.final_mass_std
        );
        last = Some(o);
    }
    let o = last.unwrap();
    let sigma_y = (NOISE * NOISE + RESOLUTION * RESOLUTION / 12.0).sqrt();
    // the bounds the noise sets on a flow estimate after n readings: a least-squares line
    // through all of them (no filter can beat it), and the difference of two readings
    let n = samples as f64;
    let best = sigma_y * (12.0 / (n * (n * n - 1.0))).sqrt() / DT;
    let naive = sigma_y * 2f64.sqrt() / DT;
    let rms_flow = (flow_sq / seeds as f64).sqrt();
    assert!(
        o.final_flow_std > best && o.final_flow_std < naive,
        "flow sigma {} outside ({best}, {naive})",
        o.final_flow_std
    );
    assert!(
        rms_flow < naive / 3.0,
        "rms flow error {rms_flow} kg/s, naive {naive}"
    );
    // 2% of the flow: what the MPC's steady state relies on
    assert!(
        rms_flow < 0.02 * o.true_flow,
        "rms flow error {rms_flow} of Q = {}",
        o.true_flow
    );
    // the mass to the reading noise
    let rms_mass = (mass_sq / seeds as f64).sqrt();
    assert!(
        rms_mass < 2.0 * sigma_y,
        "rms mass error {rms_mass} kg, reading sigma {sigma_y}"
    );
    // the filter's covariance is consistent with its errors: the mean normalised error
    // squared of a 2-state estimate is 2 (a generous band for correlated samples)
    let mean = nees / count as f64;
    assert!(mean > 0.5 && mean < 6.0, "mean NEES {mean}");
}

#[test]
fn converges_on_a_silo_load_cell() {
    check(Case {
        load_cell: LoadCell::Silo,
        delay: 0,
        disturbance: Disturbance::FlowGain,
    });
}

#[test]
fn converges_through_a_delay_of_two_samples() {
    check(Case {
        load_cell: LoadCell::Silo,
        delay: 2,
        disturbance: Disturbance::FlowGain,
    });
}

#[test]
fn converges_on_a_scale_with_a_flow_bias() {
    check(Case {
        load_cell: LoadCell::Scale,
        delay: 1,
        disturbance: Disturbance::FlowBias,
    });
}

#[test]
fn an_input_lag_lets_the_model_flow_follow_a_gate_step_at_its_time_constant() {
    // the gate steps from 15 to 12 mm: without a lag the filter's flow jumps to the 12 mm
    // flow; with tau = 40 ms the gate its model sees closes by 1 - exp(-dt / tau) of the
    // remaining way per sample
    let model = FlowModel::new(&Scenario::silo_mini()).unwrap();
    let sensor = Sensor {
        noise_std: NOISE,
        ..Sensor::default()
    };
    let tau = 0.04;
    let at = |d: f64| Input {
        surcharge: 0.0,
        amplitude: 0.0,
        orifice_diameter: d,
    };
    let filter = |input_lag: f64| {
        let config = EstimatorConfig {
            input_lag,
            ..EstimatorConfig::for_sensor(&sensor)
        };
        let mut ekf = Ekf::new(&model, config, DT, model.initial_mass, 8).unwrap();
        ekf.applied(at(0.015));
        ekf
    };
    let flow_at = |d: f64| {
        silo_control::model::CycleModel::new(model.clone(), 8).flow(model.initial_mass, &at(d))
    };
    let (mut at_once, mut lagged) = (filter(0.0), filter(tau));
    let a = 1.0 - (-DT / tau).exp();
    let mut gate = 0.015;
    for _ in 0..5 {
        at_once.applied(at(0.012));
        lagged.applied(at(0.012));
        gate += a * (0.012 - gate);
        let q = flow_at(gate);
        assert!((at_once.estimate().flow / flow_at(0.012) - 1.0).abs() < 1e-9);
        assert!(
            (lagged.estimate().flow / q - 1.0).abs() < 1e-9,
            "{} vs {q}",
            lagged.estimate().flow
        );
        assert!(q > flow_at(0.012));
    }
    // a negative lag is refused, naming it
    let bad = EstimatorConfig {
        input_lag: -0.01,
        ..EstimatorConfig::for_sensor(&sensor)
    };
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("estimator.input_lag"), "{err}");
}
