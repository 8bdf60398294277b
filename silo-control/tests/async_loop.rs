//! The closed loop on tokio (controller and plant as two tasks, channels, a sample clock) must
//! be the synchronous `run_loop` in another form: on a deterministic plant (seeded noise), the
//! same trace sample by sample, as fast as possible and paced by the wall clock; and the paced
//! loop must take the wall-clock time its samples last.

mod common;

use std::time::Duration;

use common::{DT, rig};
use silo_control::pid::Split;
use silo_control::{
    LoopTrace, Pacing, PidConfig, PidController, PidGains, Plant, run_async, run_loop,
};

fn assert_same(sync: &LoopTrace, fast: &LoopTrace) {
    assert_eq!(sync.len(), fast.len());
    assert_eq!(sync.qp_status, fast.qp_status);
    assert_eq!(sync.time, fast.time);
    assert_eq!(sync.reference, fast.reference);
    assert_eq!(sync.flow, fast.flow);
    assert_eq!(sync.mass, fast.mass);
    assert_eq!(sync.estimated_flow, fast.estimated_flow);
    assert_eq!(sync.disturbance, fast.disturbance);
    assert_eq!(sync.inputs, fast.inputs);
    assert_eq!(sync.qp_status, fast.qp_status);
    assert_eq!(sync.safe, fast.safe);
    assert_eq!(sync.violations, fast.violations);
    assert_eq!(sync.sample_period, fast.sample_period);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fast_async_loop_gives_the_synchronous_trace_of_an_mpc() {
    let rig = rig();
    let samples = 40;
    let sync = run_loop(
        &mut rig.mpc(20),
        &mut rig.plant(),
        rig.reference(),
        samples,
        |_, _| {},
    )
    .unwrap();
    let run = run_async(
        rig.mpc(20),
        rig.plant(),
        rig.reference(),
        samples,
        Pacing::AsFastAsPossible,
        |_, _| {},
    )
    .await
    .unwrap();
    assert_same(&sync, &run.trace);
    assert_eq!(run.overruns, 0);
    // the loop did something: the gate moved and the plant drained
    assert!(sync.inputs.iter().any(|u| u.orifice_diameter != 0.015));
    assert!(run.plant.mass() < rig.plant_model.initial_mass);
    assert!(sync.safe.iter().all(|s| !s));
}

#[tokio::test(flavor = "current_thread")]
async fn the_async_loop_runs_a_pid_on_a_current_thread_runtime() {
    let rig = rig();
    let first = rig.plant().read().unwrap().mass;
    let pid = || {
        PidController::new(
            &rig.model,
            rig.actuators,
            PidConfig {
                gains: PidGains {
                    kp: 0.5,
                    ti: 0.1,
                    td: 0.0,
                },
                sample_period: DT,
                flow_scale: rig.q0,
                split: Split::GATE,
                derivative_filter: 10.0,
            },
            rig.estimator.clone(),
            rig.actuators.rest_input(),
            first,
        )
        .unwrap()
    };
    let sync = run_loop(&mut pid(), &mut rig.plant(), rig.reference(), 30, |_, _| {}).unwrap();
    let run = run_async(
        pid(),
        rig.plant(),
        rig.reference(),
        30,
        Pacing::AsFastAsPossible,
        |_, _| {},
    )
    .await
    .unwrap();
    assert_same(&sync, &run.trace);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_wall_clock_loop_is_paced_and_gives_the_same_trace() {
    let rig = rig();
    let samples = 10;
    let sync = run_loop(
        &mut rig.mpc(10),
        &mut rig.plant(),
        rig.reference(),
        samples,
        |_, _| {},
    )
    .unwrap();
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let run = run_async(
        rig.mpc(10),
        rig.plant(),
        rig.reference(),
        samples,
        Pacing::WallClock,
        move |k, r| {
            let _ = tx.send((k, r.input));
        },
    )
    .await
    .unwrap();
    assert_same(&sync, &run.trace);
    // ten samples of 20 ms: the plant advanced at the clock's ticks
    let paced = Duration::from_secs_f64(samples as f64 * DT);
    assert!(
        run.wall_time >= paced.mul_f64(0.95),
        "{:?} < {paced:?}",
        run.wall_time
    );
    // the observer saw every step, in order
    let mut seen = Vec::new();
    while let Ok(x) = rx.try_recv() {
        seen.push(x);
    }
    assert_eq!(seen.len(), samples);
    for (i, (k, u)) in seen.iter().enumerate() {
        assert_eq!(*k, i);
        assert_eq!(*u, sync.inputs[i]);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_reference_ends_the_async_run_with_the_controllers_error() {
    let rig = rig();
    let err = run_async(
        rig.mpc(10),
        rig.plant(),
        |t: f64| if t < 0.1 { 0.03 } else { f64::NAN },
        20,
        Pacing::AsFastAsPossible,
        |_, _| {},
    )
    .await
    .unwrap_err();
    assert!(err.to_string().contains("reference"), "{err}");
}
