//! Throughput of the two engines on the same small cases, side by side in one process:
//! particle-steps per second (grains in the simulation x steps / wall seconds), one thread.
//!
//! * `drop`: 250 grains of 2 mm inserted on the seeded lattice into a closed silo of radius
//!   6 mm and let fall and settle for `--drop-time` seconds (the `engines` example's
//!   stable-step case);
//! * `silo-mini`: silo-mini from the reference particle file (6000 grains), the first
//!   `--mini-steps` steps of the fill (the lattice falling and packing).
//!
//! rapier runs at `--rapier-dt` (default 1e-4 s), the soft-sphere engine at SPEC's 1e-5 s, so
//! the rates are also printed as simulated seconds per wall second.
//!
//! `cargo run --release --example rapier_speed -- [--drop-time 0.25] [--mini-steps 200]
//!  [--rapier-dt 1e-4] [--skip-soft]`

use std::time::Instant;

use clap::Parser;
use silo::silo_dem::{Observer, Simulation};
use silo::silo_model::{EngineKind, Scenario};

#[derive(Parser)]
struct Args {
    /// simulated time of the 250-grain drop \[s\]
    #[arg(long, default_value_t = 0.25)]
    drop_time: f64,
    /// rapier steps of silo-mini's fill (the soft-sphere engine runs ten times as many at its
    /// ten times smaller step) [-]
    #[arg(long, default_value_t = 200)]
    mini_steps: u64,
    /// rapier's time step \[s\]
    #[arg(long, default_value_t = 1e-4)]
    rapier_dt: f64,
    /// leave out the soft-sphere engine
    #[arg(long)]
    skip_soft: bool,
}

/// Steps `sim` `steps` times; returns (particle-steps/s, simulated s per wall s).
fn rate(sim: &mut Simulation, steps: u64) -> anyhow::Result<(f64, f64)> {
    let mut obs: () = ();
    let obs: &mut dyn Observer = &mut obs;
    let t0 = Instant::now();
    let mut grain_steps = 0.0;
    for _ in 0..steps {
        grain_steps += sim.grains_in_simulation() as f64;
        sim.step_once(obs)?;
    }
    let wall = t0.elapsed().as_secs_f64();
    Ok((grain_steps / wall, steps as f64 * sim.engine.dt() / wall))
}

fn scenario(kind: EngineKind, dt: f64, drop: bool) -> Scenario {
    let mut s = Scenario::silo_mini();
    s.dem.engine = kind;
    s.dem.time_step = dt;
    if drop {
        s.silo.radius = 0.006;
        s.silo.orifice_diameter = 0.010;
        s.dem.grains = Some(250);
    } else {
        s.dem.particle_file = Some(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("bench/silo-mini/init_particles.csv"),
        );
    }
    s
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let mut engines = vec![(EngineKind::Rapier, args.rapier_dt)];
    if !args.skip_soft {
        engines.push((EngineKind::SoftSphere, 1e-5));
    }
    for (kind, dt) in engines {
        let name = kind.name().replace('-', "_");
        let mut sim = Simulation::new(scenario(kind, dt, true), 1)?;
        let (ps, sim_rate) = rate(&mut sim, (args.drop_time / dt).round() as u64)?;
        println!("drop_particle_steps_per_s_{name} = {ps:.4e}");
        println!("drop_simulated_s_per_wall_s_{name} = {sim_rate:.4e}");
        let mut sim = Simulation::new(scenario(kind, dt, false), 1)?;
        let steps = (args.mini_steps as f64 * args.rapier_dt / dt).round() as u64;
        let (ps, sim_rate) = rate(&mut sim, steps)?;
        println!("mini_particle_steps_per_s_{name} = {ps:.4e}");
        println!("mini_simulated_s_per_wall_s_{name} = {sim_rate:.4e}");
    }
    Ok(())
}
