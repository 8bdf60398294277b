//! The silo-mini benchmark (`bench/silo-mini/SPEC.md`): starts from the reference particle
//! file, settles 0.5 s with the orifice closed, discharges 0.6 s, and prints one `name = value`
//! per line: Q, Q over Beverloo, rho_b, particle-steps per second of the discharge phase and its
//! wall time, in the form `bench/silo-mini/run_liggghts.sh` prints LIGGGHTS's figures.
//!
//! `cargo run --release --example silo_mini -- --threads N [--trace FILE.csv] [--no-avx2]`

use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use silo::silo_dem::{self, Observer, Phase, Simulation};
use silo::silo_model::{Scenario, beverloo};

#[derive(Parser)]
struct Args {
    /// worker threads (results do not depend on it)
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// the particle file (default: bench/silo-mini/init_particles.csv)
    #[arg(long)]
    particles: Option<std::path::PathBuf>,
    /// settling time \[s\]
    #[arg(long, default_value_t = 0.5)]
    settle_time: f64,
    /// discharge time \[s\]
    #[arg(long, default_value_t = 0.6)]
    discharge_time: f64,
    /// write the measured time series here (CSV)
    #[arg(long)]
    trace: Option<std::path::PathBuf>,
    /// write a checkpoint of the settled packing here (to repeat discharges without settling)
    #[arg(long)]
    save_settled: Option<std::path::PathBuf>,
    /// Verlet-list skin \[m\] (default: the scenario's, 0.5 mm as in LIGGGHTS)
    #[arg(long)]
    skin: Option<f64>,
    /// start from a settled checkpoint written by --save-settled
    #[arg(long, conflicts_with = "save_settled")]
    from_settled: Option<std::path::PathBuf>,
    /// time step \[s\] (default: SPEC's 1e-5 s, 0.091 of the Rayleigh time); for a convergence
    /// check. A settled checkpoint keeps the step it was settled with
    #[arg(long, conflicts_with = "from_settled")]
    time_step: Option<f64>,
    /// run the hot loops without AVX2 even where the processor has it (the results are the
    /// same bits; for a check, or a comparison of speed)
    #[arg(long)]
    no_avx2: bool,
}

/// Counts the grains in the simulation at each discharge sample, and keeps the samples.
#[derive(Default)]
struct Counter {
    alive: Vec<usize>,
    samples: Vec<silo_dem::DemSample>,
}

impl Observer for Counter {
    fn sample(
        &mut self,
        sim: &Simulation,
        s: &silo_dem::DemSample,
    ) -> Result<(), silo_dem::DemError> {
        if s.phase == Phase::Discharging {
            self.alive.push(sim.engine.alive_count());
        }
        self.samples.push(*s);
        Ok(())
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    silo_dem::isa::allow_avx2(!args.no_avx2);
    let mut scenario = Scenario::silo_mini();
    let particles = args.particles.unwrap_or_else(|| {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/silo-mini/init_particles.csv")
    });
    scenario.dem.particle_file = Some(particles);
    scenario.dem.settle_time = args.settle_time;
    scenario.dem.discharge_time = args.discharge_time;
    if let Some(skin) = args.skin {
        scenario.dem.skin = skin;
    }
    if let Some(dt) = args.time_step {
        scenario.dem.time_step = dt;
    }
    let mut sim = match &args.from_settled {
        Some(path) => {
            let mut sim = Simulation::resume(path, args.threads)?;
            sim.set_discharge_time(args.discharge_time)?;
            if let Some(skin) = args.skin {
                sim.set_skin(skin)?;
            }
            sim
        }
        None => Simulation::new(scenario, args.threads).context("setting up silo-mini")?,
    };
    let mut obs = Counter::default();
    let t_settle = Instant::now();
    sim.settle(&mut obs)?;
    let settle_wall = t_settle.elapsed().as_secs_f64();
    if let Some(path) = &args.save_settled {
        sim.save_checkpoint(path)?;
    }
    let steps0 = sim.engine.state().step;
    let rebuilds0 = sim.engine.state().rebuilds;
    let t_dis = Instant::now();
    sim.run(&mut obs, None)?;
    let wall = t_dis.elapsed().as_secs_f64();
    let steps = sim.engine.state().step - steps0;
    let mean_alive = obs.alive.iter().sum::<usize>() as f64 / obs.alive.len().max(1) as f64;
    let q = match sim.flow_rate_between(0.1, 0.5) {
        Some(q) => q,
        None => {
            eprintln!(
                "note: the discharge is shorter than SPEC's window [0.1, 0.5] s; Q is fitted over all of it"
            );
            sim.flow_rate_between(0.0, f64::INFINITY)
                .context("too few discharge samples to fit Q")?
        }
    };
    let rho_b = sim
        .settled_bulk_density()
        .context("the shutter never opened")?;
    let s = &sim.scenario;
    let q_b = beverloo::flow_rate(
        0.58,
        rho_b,
        s.gravity,
        s.silo.orifice_diameter,
        1.4,
        s.grains.diameter,
    );
    if let Some(path) = &args.trace {
        let mut w = csv::Writer::from_path(path)?;
        w.write_record(silo_dem::DemSample::CSV_HEADER)?;
        for smp in &obs.samples {
            w.write_record(smp.csv_record())?;
        }
        w.flush()?;
    }
    let last = obs.samples.last().context("no samples")?;
    println!("Q_kg_s = {q:.6}");
    println!("Q_over_beverloo = {:.4}", q / q_b);
    println!("rho_b_kg_m3 = {rho_b:.2}");
    println!(
        "particle_steps_per_s = {:.4e}",
        mean_alive * steps as f64 / wall
    );
    println!("wall_s = {wall:.2}");
    println!("settle_wall_s = {settle_wall:.2}");
    println!("threads = {}", args.threads);
    println!("instruction_set = {}", silo_dem::isa::instruction_set());
    println!("grains_removed = {}", last.removed);
    println!(
        "energy_residual_over_gravity_work = {:.3e}",
        last.budget.residual() / last.budget.gravity
    );
    // the discharge's own, and all since the settling began (a settled checkpoint carries its
    // settling's count)
    let rebuilds = sim.engine.state().rebuilds;
    println!("list_rebuilds_discharge = {}", rebuilds - rebuilds0);
    println!("list_rebuilds = {rebuilds}");
    println!(
        "pairs_per_grain = {:.2}",
        sim.engine.state().list.len() as f64 / sim.engine.state().pos.len() as f64
    );
    println!(
        "contacts_per_grain = {:.2}",
        last.contacts as f64 / sim.engine.alive_count().max(1) as f64
    );
    Ok(())
}
