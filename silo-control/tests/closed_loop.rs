//! Closed loops that saturate: a reference far above and then far below what the actuators
//! can give, so that the bounds and the rate limits are reached; on every sample the applied
//! input must stay within its bounds and rate limits, and the plant must count no violation.

use silo_control::pid::Split;
use silo_control::{
    Actuator, Actuators, Channel, Controller, LoopTrace, MpcConfig, MpcController, PidConfig,
    PidController, PidGains, run_loop,
};
use silo_model::Scenario;

mod common;
use common::{DT, Rig};

/// silo-mini with a 0.3 m column, the gate (and the surcharge, 0 to 500 Pa), noise seed 3.
fn rig(with_surcharge: bool) -> Rig {
    let mut scenario = Scenario::silo_mini();
    scenario.fill.height = 0.3;
    let actuators = Actuators {
        gate: Some(Actuator::active(0.008, 0.020, 0.02, 0.015).move_weight(0.5)),
        surcharge: with_surcharge.then(|| {
            Actuator::active(0.0, 500.0, 1000.0, 0.0)
                .move_weight(0.2)
                .use_weight(0.05)
        }),
        ..Actuators::default()
    };
    Rig::build(&scenario, actuators, 3)
}

/// Far above the widest gate's flow for 0.6 s, then far below the narrowest's.
fn reference(q0: f64) -> impl Fn(f64) -> f64 {
    move |t| if t < 0.6 { 4.0 * q0 } else { 0.05 * q0 }
}

fn run(rig: &Rig, controller: &mut dyn Controller) -> LoopTrace {
    let mut plant = rig.plant();
    run_loop(controller, &mut plant, reference(rig.q0), 100, |_, _| {}).unwrap()
}

/// Every sample within bounds and rate limits; and the run did saturate: each bound reached
/// and some move made at the full rate.
fn check_limits(rig: &Rig, trace: &LoopTrace, channels: &[Channel]) {
    assert_eq!(trace.violations.total(), 0, "{:?}", trace.violations);
    let mut previous = rig.actuators.rest_input();
    let mut at_max = vec![false; channels.len()];
    let mut at_min = vec![false; channels.len()];
    let mut full_rate = vec![false; channels.len()];
    for (k, u) in trace.inputs.iter().enumerate() {
        let (p, x) = (previous.to_array(), u.to_array());
        for (c, ch) in channels.iter().enumerate() {
            let l = rig.actuators.limits(*ch);
            let i = ch.index();
            let tol = 1e-12 * l.range();
            assert!(
                x[i] >= l.min - tol && x[i] <= l.max + tol,
                "sample {k}: {} = {} outside [{}, {}]",
                ch.name(),
                x[i],
                l.min,
                l.max
            );
            let moved = (x[i] - p[i]).abs();
            let step = l.rate * DT;
            assert!(
                moved <= step * (1.0 + 1e-12),
                "sample {k}: {} moved {moved} > {step}",
                ch.name()
            );
            // reached, to the QP's tolerance
            at_max[c] |= x[i] >= l.max - 1e-6 * l.range();
            at_min[c] |= x[i] <= l.min + 1e-6 * l.range();
            full_rate[c] |= moved >= step * (1.0 - 1e-6);
        }
        previous = *u;
    }
    // the gate saturates both ways, at its full rate on the way
    let g = channels.iter().position(|c| *c == Channel::Gate).unwrap();
    assert!(
        at_max[g] && at_min[g] && full_rate[g],
        "gate: max {} min {} full rate {}",
        at_max[g],
        at_min[g],
        full_rate[g]
    );
    // the other inactive channels never moved
    for ch in Channel::ALL {
        if !channels.contains(&ch) {
            let rest = rig.actuators.limits(ch).rest;
            assert!(
                trace
                    .inputs
                    .iter()
                    .all(|u| u.to_array()[ch.index()] == rest)
            );
        }
    }
}

#[test]
fn mpc_keeps_bounds_and_rates_on_every_sample_of_a_saturating_run() {
    let rig = rig(true);
    let config = MpcConfig {
        sample_period: DT,
        // a debug build is slow: no time limit in the way
        time_limit: 10.0,
        ..MpcConfig::new(rig.q0)
    };
    let mut mpc = MpcController::new(
        &rig.model,
        rig.actuators,
        config,
        rig.estimator.clone(),
        rig.actuators.rest_input(),
        rig.plant_model.initial_mass,
    )
    .unwrap();
    let trace = run(&rig, &mut mpc);
    assert_eq!(trace.safe_actions, 0, "{:?}", trace.qp_status);
    // the surcharge is checked too (on this 0.3 m column it is screened, and frozen)
    check_limits(&rig, &trace, &[Channel::Gate, Channel::Surcharge]);
}

#[test]
fn pid_keeps_bounds_and_rates_on_every_sample_of_a_saturating_run() {
    let rig = rig(false);
    let config = PidConfig {
        gains: PidGains {
            kp: 0.5,
            ti: 0.05,
            td: 0.0,
        },
        sample_period: DT,
        flow_scale: rig.q0,
        split: Split::GATE,
        derivative_filter: 10.0,
    };
    let mut pid = PidController::new(
        &rig.model,
        rig.actuators,
        config,
        rig.estimator.clone(),
        rig.actuators.rest_input(),
        rig.plant_model.initial_mass,
    )
    .unwrap();
    let trace = run(&rig, &mut pid);
    check_limits(&rig, &trace, &[Channel::Gate]);
}

#[test]
fn pid_anti_windup_leaves_saturation_at_once() {
    // after 0.6 s against the upper bound, the integral must not hold the gate open: the
    // gate starts closing on the first sample the estimated flow exceeds the new reference
    let rig = rig(false);
    let config = PidConfig {
        gains: PidGains {
            kp: 0.2,
            ti: 0.02,
            td: 0.0,
        },
        sample_period: DT,
        flow_scale: rig.q0,
        split: Split::GATE,
        derivative_filter: 10.0,
    };
    let mut pid = PidController::new(
        &rig.model,
        rig.actuators,
        config,
        rig.estimator.clone(),
        rig.actuators.rest_input(),
        rig.plant_model.initial_mass,
    )
    .unwrap();
    let trace = run(&rig, &mut pid);
    let switch = (0.6 / DT).round() as usize;
    let max = rig.actuators.limits(Channel::Gate).max;
    assert!(trace.inputs[switch - 1].orifice_diameter >= max - 1e-12);
    // the estimator delays the flow by a sample or two; windup would hold the gate for
    // (integral / error) samples more
    let first_close = (switch..trace.inputs.len())
        .find(|&k| trace.inputs[k].orifice_diameter < max - 1e-9)
        .unwrap();
    assert!(
        first_close <= switch + 1,
        "the gate stayed open {} samples after the reference fell",
        first_close - switch
    );
}
