//! MPC against the best PID on the ODE plant, with a model that is wrong.
//!
//! The plant is silo-mini's energy-balance model with its bulk density rho_b, its contact-area
//! factor alpha and its orifice density ratio rho_o / rho_b all 20% above the controller's
//! model. With the paper's pressure law alpha cancels from the flow rate (Q is Beverloo's,
//! `rho_o A_o sqrt(2 g gamma)`, whatever alpha), so the mismatch that matters is that of
//! rho_o = (rho_o / rho_b) rho_b: the plant flows 1.44 times what the model predicts, and
//! holds 1.2 times its mass. Both controllers see the plant only through a silo load cell
//! (noise 0.02 g, resolution 0.01 g, one sample of delay) and the same Kalman filter.
//!
//! The reference holds, steps and ramps by +-20% of the model's flow at the nominal gate; the
//! actuator is the gate (8-20 mm, 20 mm/s). The PID (on the gate, anti-windup by clamping) is
//! tuned first by a grid and Nelder-Mead search minimising its IAE on this very plant. Then
//! both run, and the example prints a table and `name = value` lines:
//! * `iae_mpc`, `iae_pid` \[kg\]: the integral of |Q_ref - Q| of the plant's true flow;
//! * `steady_error_rel` [-]: the largest relative error of the mean flow over the last 0.1 s
//!   of every hold of the reference (ending two samples before the next change, where the
//!   MPC's preview starts to move); with this load cell its floor is the noise's, so
//!   `steady_error_rel_exact_cell` repeats the MPC run with an exact cell;
//! * `violations`: bound and rate violations the plant counted, both runs;
//! * `authority_<actuator>_model`: the steady-state gain dQ/du the MPC's linearisation sees at
//!   the first sample [kg/s per Pa or m]; `authority_<actuator>_plant`: the plant's, measured
//!   by a small step from the initial fill (the discharged mass over 0.1 s with and without
//!   it); `authority_surcharge_model_end`: the MPC's at the last sample, once the column has
//!   drained and screens the surcharge less. A vibration at zero amplitude has no first-order
//!   effect on the mean flow (the model's gain is 0 to rounding, and the MPC freezes it), while
//!   the plant's step measures the secant, which is second order in the amplitude.
//!
//! ```sh
//! cargo run --release --example mpc_ode
//! ```

use anyhow::Result;
use silo::silo_control::metrics::{self, TimingStats};
use silo::silo_control::pid::{Split, TuningSpace, tune};
use silo::silo_control::{
    Actuator, ActuatorSet, Actuators, Channel, Controller, EstimatorConfig, Input, LoadCell,
    LoopTrace, MpcConfig, MpcController, OdePlant, PidConfig, PidController, PidGains, Plant,
    Sensor, run_loop,
};
use silo::silo_model::{FlowModel, Scenario, Schedule};

/// Sample period \[s\]: 1/80 of a silo-mini discharge.
const DT: f64 = 0.02;
/// MPC horizon \[samples\]: 0.8 s.
const HORIZON: usize = 40;
/// Length of the run \[s\]: the plant keeps a column taller than its gamma to the end.
const RUN: f64 = 1.5;

struct Setup {
    model: FlowModel,
    plant_model: FlowModel,
    actuators: ActuatorSet,
    sensor: Sensor,
    estimator: EstimatorConfig,
    initial: Input,
    q0: f64,
    reference: Schedule,
}

fn setup() -> Result<Setup> {
    let scenario = Scenario::silo_mini();
    let model = FlowModel::new(&scenario)?;
    let mut plant_scenario = scenario.clone();
    plant_scenario.fill.bulk_density *= 1.2;
    plant_scenario.model.alpha *= 1.2;
    plant_scenario.model.orifice_density_ratio *= 1.2;
    // the same fill height: the plant holds 1.2 times the mass
    let plant_model = FlowModel::new(&plant_scenario)?;
    let gate = Actuator::active(0.008, 0.020, 0.02, 0.015).move_weight(0.5);
    let actuators = Actuators {
        gate: Some(gate),
        ..Actuators::default()
    }
    .resolve(&model)?;
    let initial = actuators.rest_input();
    let q0 = model.free_flow_under(model.initial_mass, &model.at_rest());
    let sensor = Sensor {
        load_cell: LoadCell::Silo,
        noise_std: 2e-5,
        resolution: 1e-5,
        delay: 1,
        seed: 20261212,
    };
    let estimator = EstimatorConfig::for_sensor(&sensor);
    let step = 1e-3;
    let reference = Schedule::Points(vec![
        [0.0, q0],
        [0.3, q0],
        [0.3 + step, 1.2 * q0],
        [0.6, 1.2 * q0],
        [0.9, 0.8 * q0],
        [1.1, 0.8 * q0],
        [1.1 + step, q0],
        [RUN, q0],
    ]);
    Ok(Setup {
        model,
        plant_model,
        actuators,
        sensor,
        estimator,
        initial,
        q0,
        reference,
    })
}

fn samples() -> usize {
    (RUN / DT).round() as usize
}

fn plant(s: &Setup) -> Result<OdePlant> {
    Ok(OdePlant::new(
        s.plant_model.clone(),
        s.actuators,
        s.sensor.clone(),
        s.initial,
    )?)
}

fn run(s: &Setup, controller: &mut dyn Controller) -> Result<LoopTrace> {
    let mut p = plant(s)?;
    Ok(run_loop(
        controller,
        &mut p,
        |t| s.reference.value(t),
        samples(),
        |_, _| {},
    )?)
}

fn first_reading(s: &Setup) -> Result<f64> {
    Ok(plant(s)?.read()?.mass)
}

fn pid(s: &Setup, gains: PidGains) -> Result<PidController> {
    let config = PidConfig {
        gains,
        sample_period: DT,
        flow_scale: s.q0,
        split: Split::GATE,
        derivative_filter: 10.0,
    };
    Ok(PidController::new(
        &s.model,
        s.actuators,
        config,
        s.estimator.clone(),
        s.initial,
        first_reading(s)?,
    )?)
}

fn mpc(s: &Setup) -> Result<MpcController> {
    let config = MpcConfig {
        sample_period: DT,
        horizon: HORIZON,
        // simulated as fast as possible: the host's load must not cut a QP short
        time_limit: silo::silo_control::SIMULATION_QP_TIME_LIMIT,
        ..MpcConfig::new(s.q0)
    };
    Ok(MpcController::new(
        &s.model,
        s.actuators,
        config,
        s.estimator.clone(),
        s.initial,
        first_reading(s)?,
    )?)
}

fn iae(t: &LoopTrace) -> f64 {
    metrics::iae(&t.reference, &t.flow, t.sample_period)
}

/// The largest relative error of the mean flow over each stretch where the reference holds
/// still for at least 0.2 s: over the 0.1 s that end two samples before the reference moves
/// again (the MPC's preview starts moving about one sample ahead of a step, which is not a
/// steady state).
fn steady_error(t: &LoopTrace) -> f64 {
    let n = t.reference.len();
    let tail = (0.1 / DT).round() as usize;
    let lead = 2;
    let mut worst: f64 = 0.0;
    let mut k = 0;
    while k < n {
        let mut end = k + 1;
        while end < n && t.reference[end] == t.reference[k] {
            end += 1;
        }
        if end - k >= 2 * tail {
            let stop = if end < n { end - lead } else { end };
            let r = t.reference[k];
            let mean = t.flow[stop - tail..stop].iter().sum::<f64>() / tail as f64;
            worst = worst.max((mean - r).abs() / r);
        }
        k = end;
    }
    worst
}

/// The steady-state dQ/du of the plant measured by a small step: the discharged mass over
/// 0.1 s from the initial fill, with and without the step `delta` on `channel`.
fn plant_authority(s: &Setup, channel: Channel, delta: f64) -> Result<f64> {
    let window = 5;
    let flow = |u: Input| -> Result<f64> {
        let mut p = plant(s)?;
        let m0 = p.mass();
        for _ in 0..window {
            p.apply(u);
            p.advance(DT)?;
        }
        Ok((m0 - p.mass()) / (window as f64 * DT))
    };
    let mut stepped = s.initial.to_array();
    stepped[channel.index()] += delta;
    Ok((flow(Input::from_array(stepped))? - flow(s.initial)?) / delta)
}

fn row(name: &str, t: &LoopTrace, q0: f64) {
    let min_step = 0.05 * q0;
    let settle = metrics::settling_time(&t.reference, &t.flow, DT, min_step, 0.05);
    let timing = TimingStats::of(&t.step_times);
    println!(
        "{name:<5} {:>11.3e} {:>11.3e} {:>9.3} {:>10} {:>10} {:>5} {:>10.1}",
        iae(t),
        metrics::rms_error(&t.reference, &t.flow),
        metrics::overshoot(&t.reference, &t.flow, min_step),
        settle.map_or("never".to_string(), |v| format!("{v:.3}")),
        t.violations.total(),
        t.safe_actions,
        timing.p99 * 1e6,
    );
}

fn main() -> Result<()> {
    let s = setup()?;
    let space = TuningSpace {
        kp: [0.02, 20.0],
        ti: [0.005, 2.0],
        td: [1e-4, 0.2],
        grid: 5,
        evaluations: 80,
    };
    let tuning = tune(&space, |g| {
        let Ok(mut c) = pid(&s, *g) else {
            return f64::INFINITY;
        };
        match run(&s, &mut c) {
            Ok(t) if t.violations.total() == 0 && t.flow.iter().all(|q| q.is_finite()) => iae(&t),
            _ => f64::INFINITY,
        }
    });
    let mut best_pid = pid(&s, tuning.gains)?;
    let pid_trace = run(&s, &mut best_pid)?;
    let mut controller = mpc(&s)?;
    let (mut first, mut last) = (None, None);
    let mut plant_mpc = plant(&s)?;
    let mpc_trace = run_loop(
        &mut controller,
        &mut plant_mpc,
        |t| s.reference.value(t),
        samples(),
        |k, r| {
            if k == 0 {
                first = Some(r.authority);
            }
            last = Some((r.authority, r.frozen.clone(), r.estimate.disturbance));
        },
    )?;
    let first = first.unwrap_or_default();
    let (end_authority, end_frozen, end_disturbance) = last.unwrap_or_default();
    // the same MPC with an exact load cell: what is left of the steady error is the noise's
    let exact = Setup {
        sensor: Sensor {
            noise_std: 0.0,
            resolution: 0.0,
            ..s.sensor.clone()
        },
        estimator: EstimatorConfig {
            measurement_std: 1e-7,
            resolution: 0.0,
            ..s.estimator.clone()
        },
        ..setup()?
    };
    let exact_trace = run(&exact, &mut mpc(&exact)?)?;

    println!(
        "plant: rho_b, alpha, rho_o/rho_b x1.2 (Q x1.44); gate 8-20 mm at 20 mm/s; dt = {DT} s, N = {HORIZON}"
    );
    println!(
        "PID tuning: {} runs, grid IAE {:.3e}, best Kp = {:.4}, Ti = {:.4} s, Td = {:.4} s",
        tuning.evaluations, tuning.grid_cost, tuning.gains.kp, tuning.gains.ti, tuning.gains.td
    );
    println!("ctrl  IAE [kg]    RMS [kg/s]  overshoot settle [s] violations  safe  step p99 [us]");
    row("pid", &pid_trace, s.q0);
    row("mpc", &mpc_trace, s.q0);
    println!(
        "at the end: the filter's flow gain 1 + d = {:.3} (the plant's 1.44), frozen {:?}",
        1.0 + end_disturbance,
        end_frozen
    );

    let violations = pid_trace.violations.total() + mpc_trace.violations.total();
    println!("iae_mpc = {:.6e}", iae(&mpc_trace));
    println!("iae_pid = {:.6e}", iae(&pid_trace));
    println!("steady_error_rel = {:.3e}", steady_error(&mpc_trace));
    println!("steady_error_rel_pid = {:.3e}", steady_error(&pid_trace));
    println!(
        "steady_error_rel_exact_cell = {:.3e}",
        steady_error(&exact_trace)
    );
    println!("violations = {violations}");
    println!("safe_actions = {}", mpc_trace.safe_actions);
    println!("pid_kp = {:.6}", tuning.gains.kp);
    println!("pid_ti_s = {:.6}", tuning.gains.ti);
    println!("pid_td_s = {:.6}", tuning.gains.td);
    for (channel, delta) in [
        (Channel::Gate, 1e-4),
        (Channel::Surcharge, 10.0),
        (Channel::Amplitude, 1e-5),
    ] {
        let name = channel.name();
        println!("authority_{name}_model = {:.6e}", first.get(channel));
        println!(
            "authority_{name}_plant = {:.6e}",
            plant_authority(&s, channel, delta)?
        );
    }
    println!(
        "authority_surcharge_model_end = {:.6e}",
        end_authority.get(Channel::Surcharge)
    );
    Ok(())
}
