//! The MPC's mass tracking on the ODE plant: a step of the flow that no model has (+15% from
//! 0.3 s on) leaves the plain MPC (flow tracking) with the mass that left while its estimator's
//! disturbance learned the step, for good; with mass tracking that mass is paid back, and the
//! discharged mass comes back to the reference's integral.

mod common;

use silo_control::{
    EstimatorConfig, LoopTrace, MassTracking, MpcConfig, MpcController, OdePlant, Plant, Sensor,
    run_loop,
};
use silo_model::{FlowModel, Scenario, Schedule};

const DT: f64 = 0.02;
/// The step of the plant's flow: +15% from 0.3 s on.
const STEP: (f64, f64) = (0.3, 0.15);
const SAMPLES: usize = 60;

/// The run on the exact model with the surge; returns the trace, the plant's initial mass
/// \[kg\] and the setpoint [kg/s].
fn run(mass_tracking: Option<MassTracking>) -> (LoopTrace, f64, f64) {
    let model = FlowModel::new(&Scenario::silo_mini()).unwrap();
    let actuators = common::gate_actuators(&model);
    let sensor = common::silo_cell(11);
    let (t0, surge) = STEP;
    let gain = Schedule::Points(vec![[t0, 1.0], [t0 + 1e-6, 1.0 + surge]]);
    let initial = actuators.rest_input();
    let mut plant = OdePlant::new(model.clone(), actuators, sensor.clone(), initial)
        .unwrap()
        .with_flow_gain(gain)
        .unwrap();
    let q0 = model.free_flow_under(model.initial_mass, &model.at_rest());
    let config = MpcConfig {
        sample_period: DT,
        // an unoptimised test build on a busy machine must not reach the time limit
        time_limit: 10.0,
        mass_tracking,
        ..MpcConfig::new(q0)
    };
    let first = plant.read().unwrap().mass;
    let mut mpc = MpcController::new(
        &model,
        actuators,
        config,
        EstimatorConfig::for_sensor(&sensor),
        initial,
        first,
    )
    .unwrap();
    let trace = run_loop(&mut mpc, &mut plant, |_| q0, SAMPLES, |_, _| {}).unwrap();
    assert_eq!(trace.violations.total(), 0);
    assert_eq!(trace.safe_actions, 0, "{:?}", trace.qp_status);
    (trace, model.initial_mass, q0)
}

/// The mass discharged beyond the reference's integral at the end of sample k \[kg\].
fn excess(trace: &LoopTrace, m0: f64, q0: f64, k: usize) -> f64 {
    (m0 - trace.mass[k]) - q0 * DT * (k + 1) as f64
}

#[test]
fn mass_tracking_pays_back_the_mass_of_a_flow_step_that_flow_tracking_keeps() {
    let (plain, m0, q0) = run(None);
    let (tracked, _, _) = run(Some(MassTracking::new(4.0)));
    let before = (STEP.0 / DT).round() as usize - 1;
    let last = SAMPLES - 1;
    // the load cell's noise (0.02 g) and the start leave the loops a few of them before the step
    for trace in [&plain, &tracked] {
        let e = excess(trace, m0, q0, before);
        assert!(e.abs() < 1e-4, "before the step: {e} kg");
    }
    // the mass of the step stays with flow tracking alone ...
    let e_plain = excess(&plain, m0, q0, last) - excess(&plain, m0, q0, before);
    assert!(e_plain > 1e-4, "flow tracking: {e_plain} kg left");
    // ... and is paid back with mass tracking
    let e_tracked = excess(&tracked, m0, q0, last) - excess(&tracked, m0, q0, before);
    assert!(
        e_tracked.abs() < 0.2 * e_plain,
        "mass tracking: {e_tracked} kg left, flow tracking {e_plain} kg"
    );
    // by closing the gate below the plain loop's, which only cancels the step
    let gate_plain = plain.inputs[last].orifice_diameter;
    let gate_min = tracked.inputs[before..]
        .iter()
        .map(|u| u.orifice_diameter)
        .fold(f64::INFINITY, f64::min);
    assert!(gate_min < gate_plain - 1e-5, "{gate_min} vs {gate_plain}");
}

#[test]
fn a_flow_gain_is_checked_and_scales_the_plants_flow() {
    let model = FlowModel::new(&Scenario::silo_mini()).unwrap();
    // (the plant applies bounds and rates; a move weight is the controller's)
    let actuators = common::gate_actuators(&model);
    let u = actuators.rest_input();
    let plant = || OdePlant::new(model.clone(), actuators, Sensor::default(), u).unwrap();
    let err = plant()
        .with_flow_gain(Schedule::Points(vec![[0.0, 1.0], [0.1, -0.5]]))
        .unwrap_err();
    assert!(err.to_string().contains("plant.flow_gain"), "{err}");
    let mut plain = plant();
    let mut scaled = plant().with_flow_gain(Schedule::Constant(1.25)).unwrap();
    for p in [&mut plain, &mut scaled] {
        p.apply(u);
        p.advance(DT).unwrap();
    }
    let (a, b) = (
        plain.truth().unwrap().interval_flow,
        scaled.truth().unwrap().interval_flow,
    );
    assert!((b / a - 1.25).abs() < 1e-3, "{b} / {a}");
}
