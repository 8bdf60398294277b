//! How long one MPC sample takes: estimation, linearisation along the predicted trajectory and
//! the clarabel QP at N = 40, timed on every sample of a 2000-sample closed loop.
//!
//! The loop is that of `mpc_ode` (silo-mini's model, a plant with rho_b, alpha and
//! rho_o / rho_b 20% higher, a noisy delayed load cell, the gate at 20 mm/s, default MPC
//! settings: 9 move blocks over N = 40) on a column 2 m tall, so that it does not empty in
//! 2000 samples of 20 ms, tracking steps and ramps of +-20% repeated every 2 s.
//!
//! It runs twice. First paced as a controller runs on a rig, one sample every `--pace` seconds
//! (default 5 ms; the sample period is 20 ms) with the thread asleep in between: these are the
//! `sample_*` numbers. Then back to back, as fast as the computer goes (`*_unpaced_*`): on a
//! busy machine that loop is CPU-bound, so the scheduler preempts some of its samples and its
//! tail measures the other processes more than the controller. The first sample builds the
//! solver (its symbolic factorisation) and is counted like every other.
//!
//! ```sh
//! cargo run --release --example mpc_timing [-- --pace 0.005]
//! ```

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use silo::silo_control::metrics::TimingStats;
use silo::silo_control::{
    Actuator, Actuators, EstimatorConfig, LoadCell, LoopTrace, MpcConfig, MpcController, OdePlant,
    Plant, Sensor, run_loop,
};
use silo::silo_model::{FlowModel, Scenario};

const DT: f64 = 0.02;
const HORIZON: usize = 40;
const SAMPLES: usize = 2000;

struct Timed {
    trace: LoopTrace,
    qp: Vec<Duration>,
    linearise: Vec<Duration>,
    iterations: Vec<u32>,
}

fn run(pace: f64) -> Result<Timed> {
    let mut scenario = Scenario::silo_mini();
    scenario.fill.height = 2.0;
    let model = FlowModel::new(&scenario)?;
    let mut plant_scenario = scenario.clone();
    plant_scenario.fill.bulk_density *= 1.2;
    plant_scenario.model.alpha *= 1.2;
    plant_scenario.model.orifice_density_ratio *= 1.2;
    let plant_model = FlowModel::new(&plant_scenario)?;
    let actuators = Actuators {
        gate: Some(Actuator::active(0.008, 0.020, 0.02, 0.015).move_weight(0.5)),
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
        seed: 7,
    };
    let estimator = EstimatorConfig::for_sensor(&sensor);
    let mut plant = OdePlant::new(plant_model, actuators, sensor, initial)?;
    let first = plant.read()?.mass;
    let config = MpcConfig {
        sample_period: DT,
        horizon: HORIZON,
        ..MpcConfig::new(q0)
    };
    let mut controller = MpcController::new(&model, actuators, config, estimator, initial, first)?;
    // steps and ramps of +-20%, every 2 s
    let reference = |t: f64| {
        let phase = t % 2.0;
        if phase < 0.4 {
            q0
        } else if phase < 0.8 {
            1.2 * q0
        } else if phase < 1.2 {
            1.2 * q0 - 0.4 * q0 * (phase - 0.8) / 0.4
        } else if phase < 1.6 {
            0.8 * q0
        } else {
            q0
        }
    };
    let mut qp = Vec::with_capacity(SAMPLES);
    let mut linearise = Vec::with_capacity(SAMPLES);
    let mut iterations = Vec::with_capacity(SAMPLES);
    let start = Instant::now();
    let trace = run_loop(&mut controller, &mut plant, reference, SAMPLES, |k, r| {
        qp.push(r.solve_time);
        linearise.push(r.linearise_time);
        iterations.push(r.iterations);
        if pace > 0.0 {
            let next = start + Duration::from_secs_f64((k + 1) as f64 * pace);
            if let Some(wait) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
    })?;
    Ok(Timed {
        trace,
        qp,
        linearise,
        iterations,
    })
}

fn pace_from_args() -> Result<f64> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.as_slice() {
        [] => Ok(0.005),
        [flag, v] if flag == "--pace" => {
            let p: f64 = v.parse().with_context(|| format!("--pace {v}"))?;
            if !(p.is_finite() && p >= 0.0) {
                bail!("--pace must be a number of seconds >= 0, not {v}");
            }
            Ok(p)
        }
        _ => bail!("usage: mpc_timing [--pace SECONDS]"),
    }
}

fn over(times: &[Duration], limit: f64) -> usize {
    times.iter().filter(|t| t.as_secs_f64() > limit).count()
}

fn main() -> Result<()> {
    let pace = pace_from_args()?;
    let paced = run(pace)?;
    let unpaced = run(0.0)?;
    let sample = TimingStats::of(&paced.trace.step_times);
    let qp = TimingStats::of(&paced.qp);
    let lin = TimingStats::of(&paced.linearise);
    let free = TimingStats::of(&unpaced.trace.step_times);
    let mut iterations = paced.iterations.clone();
    iterations.sort_unstable();
    println!("horizon = {HORIZON}");
    println!("samples = {}", paced.trace.step_times.len());
    println!("pace_s = {pace:.3e}");
    println!("sample_median_s = {:.3e}", sample.median);
    println!("sample_p99_s = {:.3e}", sample.p99);
    println!("sample_max_s = {:.3e}", sample.max);
    println!("samples_over_1ms = {}", over(&paced.trace.step_times, 1e-3));
    println!(
        "first_sample_s = {:.3e}",
        paced.trace.step_times[0].as_secs_f64()
    );
    println!("qp_median_s = {:.3e}", qp.median);
    println!("qp_p99_s = {:.3e}", qp.p99);
    println!("linearise_median_s = {:.3e}", lin.median);
    println!("iterations_median = {}", iterations[iterations.len() / 2]);
    println!("sample_median_unpaced_s = {:.3e}", free.median);
    println!("sample_p99_unpaced_s = {:.3e}", free.p99);
    println!(
        "samples_over_1ms_unpaced = {}",
        over(&unpaced.trace.step_times, 1e-3)
    );
    // a QP that outlives its time limit (one sample period) ends in the safe action: on a
    // busy machine, a preempted sample of the unpaced loop can
    println!("safe_actions = {}", paced.trace.safe_actions);
    for (k, st) in paced.trace.qp_status.iter().enumerate() {
        if !st.is_solved() {
            println!(
                "  sample {k}: {st:?} after {:.3e} s",
                paced.trace.step_times[k].as_secs_f64()
            );
        }
    }
    println!("safe_actions_unpaced = {}", unpaced.trace.safe_actions);
    println!(
        "violations = {}",
        paced.trace.violations.total() + unpaced.trace.violations.total()
    );
    Ok(())
}
