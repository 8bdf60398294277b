//! Allocation between a cheap and a costly actuator: the gate, and the vertical vibration,
//! whose use costs (full shaking as much as a 3% flow error) where the gate's is free. With the vibration terms drive_sweep calibrated on
//! silo-mini (fluidisation c_v = -0.41: shaking at Gamma = 4 lowers Q by about 8%), a setpoint
//! within the gate's reach is met with the gate alone, the vibration left at rest; a setpoint
//! below the narrowest gate's flow is met by shaking, with the gate held at its lower bound.

use silo_control::{
    Actuator, Actuators, EstimatorConfig, LoadCell, MpcConfig, MpcController, OdePlant, Sensor,
    run_loop,
};
use silo_model::{FlowModel, Scenario};

const DT: f64 = 0.02;
const GATE_MIN: f64 = 0.013;

struct Outcome {
    /// mean flow over the last 10 samples over the setpoint [-]
    ratio: f64,
    /// the last sample's gate \[m\] and amplitude \[m\]
    gate: f64,
    amplitude: f64,
    a_max: f64,
}

/// The loop on an exact plant (the model itself, a perfect cell) with setpoint `fraction` of
/// the narrowest gate's flow at rest.
fn hold(fraction: f64) -> Outcome {
    let mut scenario = Scenario::silo_mini();
    scenario.fill.height = 0.3;
    scenario.model.drive.vertical_vibration = -0.41;
    scenario.model.drive.vibration_response_time = 2.15;
    let model = FlowModel::new(&scenario).unwrap();
    let w = std::f64::consts::TAU * 50.0;
    let a_max = 4.0 * scenario.gravity / (w * w);
    let actuators = Actuators {
        gate: Some(Actuator::active(GATE_MIN, 0.020, 0.02, 0.015).move_weight(0.5)),
        amplitude: Some(
            Actuator::active(0.0, a_max, a_max / 0.1, 0.0)
                .move_weight(0.01)
                .use_weight(1e-3),
        ),
        ..Actuators::default()
    }
    .resolve(&model)
    .unwrap();
    let sensor = Sensor {
        load_cell: LoadCell::Silo,
        noise_std: 0.0,
        resolution: 0.0,
        delay: 0,
        seed: 1,
    };
    let narrowest = silo_model::ode::Actuation {
        orifice_diameter: GATE_MIN,
        ..model.at_rest()
    };
    let target = fraction * model.free_flow_under(model.initial_mass, &narrowest);
    let config = MpcConfig {
        sample_period: DT,
        horizon: 20,
        // a debug build is slow: no time limit in the way
        time_limit: 10.0,
        ..MpcConfig::new(target)
    };
    let mut mpc = MpcController::new(
        &model,
        actuators,
        config,
        EstimatorConfig::for_sensor(&sensor),
        actuators.rest_input(),
        model.initial_mass,
    )
    .unwrap();
    let mut plant =
        OdePlant::new(model.clone(), actuators, sensor, actuators.rest_input()).unwrap();
    let samples = 40;
    let trace = run_loop(&mut mpc, &mut plant, |_| target, samples, |_, _| {}).unwrap();
    assert_eq!(trace.violations.total(), 0);
    assert_eq!(trace.safe_actions, 0, "{:?}", trace.qp_status);
    let tail = &trace.flow[samples - 10..];
    let last = trace.inputs[samples - 1];
    Outcome {
        ratio: tail.iter().sum::<f64>() / tail.len() as f64 / target,
        gate: last.orifice_diameter,
        amplitude: last.amplitude,
        a_max,
    }
}

#[test]
fn a_setpoint_within_the_gates_reach_leaves_the_costly_vibration_at_rest() {
    let o = hold(1.3);
    assert!((o.ratio - 1.0).abs() < 0.01, "Q / Q_ref = {}", o.ratio);
    assert!(o.gate > GATE_MIN + 1e-4, "gate {}", o.gate);
    // the fluidisation goes as A^2: 5% of the largest amplitude moves Q by 8% x 0.05^2 = 2e-4
    // (the linearisation's secant gain leaves a trace of shaking in the flat valley of the cost)
    assert!(
        o.amplitude < 0.05 * o.a_max,
        "amplitude {} of {}",
        o.amplitude,
        o.a_max
    );
}

#[test]
fn a_setpoint_below_the_narrowest_gate_is_met_by_shaking() {
    // 4% below the narrowest gate's flow: only the vibration can take it off
    let o = hold(0.96);
    assert!((o.ratio - 1.0).abs() < 0.01, "Q / Q_ref = {}", o.ratio);
    assert!(
        (o.gate - GATE_MIN).abs() < 1e-5,
        "gate {} not at its bound",
        o.gate
    );
    assert!(
        o.amplitude > 0.2 * o.a_max,
        "amplitude {} of {}",
        o.amplitude,
        o.a_max
    );
}
