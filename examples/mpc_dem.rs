//! The MPC holding the flow rate of a DEM discharge on target: silo-mini (the reference particle
//! file, settled once) is the plant, seen only through a silo load cell; the controller's model
//! is the paper's energy balance with its default parameters (rho_o / rho_b = 0.5, k = 1.4:
//! the DEM flows differently, and the estimator's flow-gain disturbance takes that up) and the
//! vibration terms drive_sweep calibrated (c_v = -0.41, tau_v = 2.15 s).
//!
//! ```sh
//! cargo run --release --example mpc_dem -- --actuator gate
//! cargo run --release --example mpc_dem -- --actuator gate,vibration
//! ```
//!
//! The setpoint steps up by 25% and down to 75% of the flow at the 15 mm gate, within what the
//! gate (10 to 20 mm, 20 mm/s) can reach; with `gate,vibration` the vertical vibration's
//! amplitude (0 to Gamma = 4 at 50 Hz) is a second actuator that costs more to use, and the MPC
//! allocates between the two (its gain on the mean flow is second order, so the linearisation
//! sees it only once it is shaking). The run lasts while the silo holds a column (until 15% of
//! its grains are left).
//!
//! The flow rate scored is the DEM's own, from the mass in the silo over a 0.1 s window (a
//! 20 ms sample holds about 70 grains; their count fluctuates by more than 5%). After each
//! setpoint change the settling time is when the flow enters +-5% of the setpoint and stays;
//! the example ends with `name = value` lines: `max_rel_error_after_settling`,
//! `settling_time_s` (the longest), `violations`, and each actuator's authority: the gain
//! dQ/du the MPC's linearisation saw at the start, and the one measured on the plant (the
//! change of the settled flow over the change of the settled gate between two setpoints).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use silo::dem_plant::DemPlant;
use silo::silo_control::{
    Actuator, Actuators, Channel, EstimatorConfig, LoadCell, MpcConfig, MpcController, Plant,
    Sensor, run_loop,
};
use silo::silo_dem::Simulation;
use silo::silo_model::{FlowModel, Scenario, Schedule};

#[derive(Parser, Debug)]
#[command(about = "MPC on the DEM plant (silo-mini)")]
struct Args {
    /// the actuators: `gate` or `gate,vibration`
    #[arg(long, default_value = "gate")]
    actuator: String,
    /// a settled checkpoint to start from (written by an earlier run into --out)
    #[arg(long)]
    settled: Option<PathBuf>,
    /// where the settled checkpoint and the trace go
    #[arg(long, default_value = "target/mpc_dem")]
    out: PathBuf,
    /// DEM worker threads (results do not depend on it)
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

/// Sample period [s].
const DT: f64 = 0.02;
/// Horizon [samples].
const HORIZON: usize = 40;
/// Setpoint changes [s].
const STEPS: [f64; 2] = [0.4, 0.8];
/// Longest run [s].
const RUN: f64 = 1.6;
/// Flow window of the score [s].
const WINDOW: f64 = 0.1;

fn main() -> Result<()> {
    let args = Args::parse();
    let vibration = match args.actuator.as_str() {
        "gate" => false,
        "gate,vibration" | "vibration,gate" => true,
        other => bail!("--actuator `{other}`: use `gate` or `gate,vibration`"),
    };
    std::fs::create_dir_all(&args.out)?;
    let mut base = Scenario::silo_mini();
    base.dem.particle_file = Some(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/bench/silo-mini/init_particles.csv"),
    );
    if !base.dem.particle_file.as_ref().is_some_and(|p| p.is_file()) {
        base.dem.particle_file = None; // seeded lattice
    }
    let settled = match &args.settled {
        Some(p) => p.clone(),
        None => {
            let path = args.out.join("settled.ckpt");
            eprintln!("settling silo-mini ...");
            let mut sim = Simulation::new(base.clone(), args.threads)?;
            sim.settle(&mut ())?;
            sim.save_checkpoint(&path)?;
            path
        }
    };

    // the actuators: the gate, and the vibration at a higher cost of use
    let g = base.gravity;
    let w = std::f64::consts::TAU * 50.0;
    let a_max = 4.0 * g / (w * w);
    let model_probe = FlowModel::new(&base)?;
    let actuators = Actuators {
        gate: Some(Actuator::active(0.010, 0.020, 0.02, 0.015).move_weight(0.5)),
        amplitude: vibration.then(|| {
            Actuator::active(0.0, a_max, a_max / 0.1, 0.0)
                .move_weight(0.5)
                .use_weight(5.0)
        }),
        ..Actuators::default()
    }
    .resolve(&model_probe)?;
    let initial = actuators.rest_input();
    let sensor = Sensor {
        load_cell: LoadCell::Silo,
        noise_std: 2e-5,
        resolution: 1e-5,
        delay: 1,
        seed: 20261212,
    };
    let mut plant = DemPlant::from_settled(
        &settled,
        args.threads,
        actuators,
        sensor.clone(),
        initial,
        RUN,
    )?;
    // the controller's model: the DEM's packing, the paper's parameters
    let rho_b = plant
        .simulation()
        .settled_bulk_density()
        .context("no settled packing")?;
    let mut scenario = base.clone();
    silo::calibrate::fill_from_dem(&mut scenario, rho_b, plant.initial_mass());
    // the vibration terms as drive_sweep calibrated them on silo-mini (README): without them
    // the model's instantaneous silo-frame gravity predicts a vibration ten times stronger
    // than the DEM's, and the MPC would lean on it
    scenario.model.drive.vertical_vibration = -0.41;
    scenario.model.drive.vibration_response_time = 2.15;
    let model = FlowModel::new(&scenario)?;
    let q0 = model.free_flow_under(model.initial_mass, &model.at_rest());
    let reference = Schedule::Points(vec![
        [0.0, q0],
        [STEPS[0], q0],
        [STEPS[0] + 1e-3, 1.25 * q0],
        [STEPS[1], 1.25 * q0],
        [STEPS[1] + 1e-3, 0.75 * q0],
    ]);
    let estimator = EstimatorConfig::for_sensor(&sensor);
    let config = MpcConfig {
        sample_period: DT,
        horizon: HORIZON,
        ..MpcConfig::new(q0)
    };
    let first = plant.read()?.mass;
    let mut controller = MpcController::new(&model, actuators, config, estimator, initial, first)?;
    let mut first_authority = None;
    let samples = (RUN / DT).round() as usize;
    let m0 = plant.initial_mass();
    let trace = run_loop(
        &mut controller,
        &mut plant,
        |t| reference.value(t),
        samples,
        |k, r| {
            if k == 0 {
                first_authority = Some(r.authority);
            }
        },
    )?;

    // score on the DEM's flow over 0.1 s windows, while a column is left (15% of the mass)
    let lag = (WINDOW / DT).round() as usize;
    let n = trace
        .mass
        .iter()
        .position(|m| *m < 0.15 * m0)
        .unwrap_or(trace.mass.len());
    let mass_at = |k: usize| if k == 0 { m0 } else { trace.mass[k - 1] };
    // smoothed[k]: mean flow over the window ending at the end of sample k
    let smoothed: Vec<f64> = (0..n)
        .map(|k| {
            if k + 1 < lag {
                f64::NAN
            } else {
                (mass_at(k + 1 - lag) - trace.mass[k]) / WINDOW
            }
        })
        .collect();
    let mut csv = String::from(
        "t [s],Q_ref [kg/s],Q_dem [kg/s],Q_dem_0.1s [kg/s],M [kg],Q_estimated [kg/s],gate [m],amplitude [m]\n",
    );
    for (k, q_smooth) in smoothed.iter().enumerate() {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            trace.time[k],
            trace.reference[k],
            trace.flow[k],
            q_smooth,
            trace.mass[k],
            trace.estimated_flow[k],
            trace.inputs[k].orifice_diameter,
            trace.inputs[k].amplitude
        ));
    }
    std::fs::write(args.out.join("trace.csv"), csv)?;

    // settling after each setpoint change, and the worst error after it
    let starts = [0.0, STEPS[0], STEPS[1]];
    let mut worst = 0.0f64;
    let mut settle_max = 0.0f64;
    let mut plateaus = Vec::new();
    for (i, &t0) in starts.iter().enumerate() {
        let t1 = starts.get(i + 1).copied().unwrap_or(f64::INFINITY);
        // the window must lie wholly after the change
        let idx: Vec<usize> = (0..n)
            .filter(|&k| {
                let t_end = trace.time[k] + DT;
                t_end - WINDOW >= t0 - 1e-9 && t_end <= t1 + 1e-9 && smoothed[k].is_finite()
            })
            .collect();
        if idx.is_empty() {
            continue;
        }
        let inside = |k: usize| (smoothed[k] / trace.reference[k] - 1.0).abs() <= 0.05;
        let settled_from = (0..idx.len()).find(|&j| idx[j..].iter().all(|&k| inside(k)));
        let Some(j) = settled_from else {
            println!(
                "setpoint from {t0:.2} s: never settles within +-5% (last window {:+.1}%)",
                100.0
                    * (smoothed[*idx.last().unwrap()] / trace.reference[*idx.last().unwrap()]
                        - 1.0)
            );
            worst = worst.max(
                idx.iter()
                    .map(|&k| (smoothed[k] / trace.reference[k] - 1.0).abs())
                    .fold(0.0, f64::max),
            );
            settle_max = f64::INFINITY;
            continue;
        };
        let after = &idx[j..];
        let err = after
            .iter()
            .map(|&k| (smoothed[k] / trace.reference[k] - 1.0).abs())
            .fold(0.0, f64::max);
        let settle = trace.time[idx[j]] + DT - t0;
        worst = worst.max(err);
        settle_max = settle_max.max(settle);
        let mean = |f: &dyn Fn(usize) -> f64| {
            after.iter().map(|&k| f(k)).sum::<f64>() / after.len() as f64
        };
        plateaus.push((
            mean(&|k| smoothed[k]),
            mean(&|k| trace.inputs[k].orifice_diameter),
            mean(&|k| trace.inputs[k].amplitude),
        ));
        println!(
            "setpoint {:.5} kg/s from {t0:.2} s: settled after {settle:.2} s, then within {:.1}% ({} windows), gate {:.2} mm, amplitude {:.3} mm",
            trace.reference[idx[j]],
            100.0 * err,
            after.len(),
            1e3 * mean(&|k| trace.inputs[k].orifice_diameter),
            1e3 * mean(&|k| trace.inputs[k].amplitude),
        );
    }
    let auth = first_authority.unwrap_or_default();
    println!(
        "plant: DEM silo-mini, {} grains, rho_b = {rho_b:.1} kg/m^3; samples run {n} of {samples}; safe actions {}",
        plant.simulation().total_grains(),
        trace.safe_actions
    );
    println!("max_rel_error_after_settling = {worst:.4}");
    println!("settling_time_s = {settle_max:.3}");
    println!("violations = {}", trace.violations.total());
    println!("authority_gate_model = {:.6e}", auth.get(Channel::Gate));
    // the plant's: settled flow against settled gate over the plateaus
    let plant_gain = if plateaus.len() >= 2 {
        let (a, b) = (plateaus[0], plateaus[plateaus.len() - 1]);
        if (b.1 - a.1).abs() > 1e-5 {
            (b.0 - a.0) / (b.1 - a.1)
        } else {
            f64::NAN
        }
    } else {
        f64::NAN
    };
    println!("authority_gate_plant = {plant_gain:.6e}");
    if vibration {
        println!(
            "authority_amplitude_model = {:.6e}",
            auth.get(Channel::Amplitude)
        );
        let used = plateaus.iter().map(|p| p.2).fold(0.0, f64::max);
        println!("amplitude_used_max_m = {used:.6e}");
    }
    Ok(())
}
