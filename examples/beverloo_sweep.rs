//! Beverloo's rule from the DEM: the silo-mini packing (6000 grains of 2 mm, R_s = 15 mm) is
//! settled once, then discharged through orifices of D_o / d = 5, 6, 7.5 and 10; the flow rate
//! of each (slope of the discharged mass over t in [0.1, 0.35] s, while the column is still
//! taller than the silo diameter) is fitted with Q = C rho_b sqrt(g) (D_o - k d)^(5/2).
//! Prints a table, then one `name = value` per line.
//!
//! `cargo run --release --example beverloo_sweep -- [--threads N]`

use anyhow::{Context, bail};
use clap::Parser;
use silo::silo_dem::Simulation;
use silo::silo_model::{Scenario, beverloo};

#[derive(Parser)]
struct Args {
    /// worker threads (results do not depend on it)
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// settling time \[s\]
    #[arg(long, default_value_t = 0.5)]
    settle_time: f64,
}

/// D_o / d of the sweep.
const RATIOS: [f64; 4] = [5.0, 6.0, 7.5, 10.0];
/// length of each discharge \[s\]
const DISCHARGE: f64 = 0.4;
/// the window of the Q fit \[s\]
const WINDOW: (f64, f64) = (0.1, 0.35);

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let mut scenario = Scenario::silo_mini();
    scenario.name = "beverloo-sweep".into();
    scenario.dem.particle_file = Some(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/silo-mini/init_particles.csv"),
    );
    scenario.dem.settle_time = args.settle_time;
    scenario.dem.discharge_time = DISCHARGE;
    let d = scenario.grains.diameter;
    let mut sim = Simulation::new(scenario, args.threads).context("setting up the packing")?;
    sim.settle(&mut ())?;
    let rho_b = sim
        .settled_bulk_density()
        .context("the shutter never opened")?;
    let settled = std::env::temp_dir().join(format!("beverloo-sweep-{}.ckpt", std::process::id()));
    sim.save_checkpoint(&settled)?;
    drop(sim);

    println!("D_o/d    D_o [m]    Q [kg/s]     grains out");
    let mut points = Vec::new();
    for ratio in RATIOS {
        let mut run = Simulation::resume(&settled, args.threads)?;
        run.set_orifice_diameter(ratio * d)?;
        run.run(&mut (), None)?;
        let q = run
            .flow_rate_between(WINDOW.0, WINDOW.1)
            .context("too few samples in the fit window")?;
        let out = run.engine.state().accounts.removed;
        println!("{ratio:5.1}    {:.4}     {q:.6}     {out}", ratio * d);
        if out < 50 {
            eprintln!("note: D_o/d = {ratio} clogged ({out} grains out); left out of the fit");
            continue;
        }
        points.push((ratio * d, q));
    }
    let _ = std::fs::remove_file(&settled);
    if points.len() < 3 {
        bail!("fewer than 3 orifices flowed; no fit");
    }
    let g = 9.81;
    let fit = beverloo::fit(&points, rho_b, g, d)?;
    println!("rho_b_kg_m3 = {rho_b:.2}");
    println!("C = {:.4}", fit.c);
    println!("C_stderr = {:.4}", fit.c_stderr);
    println!("k = {:.3}", fit.k);
    println!("k_stderr = {:.3}", fit.k_stderr);
    println!("rms_relative_residual = {:.4}", fit.rms_relative);
    println!("orifices_fitted = {}", points.len());
    Ok(())
}
