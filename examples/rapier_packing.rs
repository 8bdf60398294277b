//! How dense a settled packing each engine makes: the quick probe behind the rapier engine's
//! contact settings (`[dem.rapier]`). A column as tall as silo-mini's (50 layers of 2 mm
//! grains) in a narrower silo (`--radius`, default 7.5 mm; `--grains` default 1500, silo-mini's
//! 6000 scaled by the section) is inserted on the seeded lattice and settled for `--settle`
//! seconds (SPEC's fill: the orifice closed at z = 0), on the soft-sphere engine at SPEC's
//! dt = 1e-5 s and on rapier at `--rapier-dt` with the `[dem.rapier]` settings given on the
//! command line. Prints, per engine, rho_b = N m_p / (pi R^2 H_fill) with H_fill = 2 \<z\> (SPEC's
//! definition), the solid fraction, the largest and the mean grain-grain overlap in diameters,
//! and the wall time. The narrow silo packs looser than silo-mini (more wall), so only the two
//! engines on the same probe compare; silo-mini itself is the `engines` example's.
//!
//! `cargo run --release --example rapier_packing -- [--skip-soft] [--solver-iterations 8]
//!  [--contact-frequency 1000] [--max-corrective-speed 0.006] [--pgs-iterations 1]`
//! `--full` runs silo-mini itself (the reference particle file, 6000 grains, R = 15 mm).

use std::time::Instant;

use clap::Parser;
use silo::silo_dem::Simulation;
use silo::silo_model::{EngineKind, Scenario};

#[derive(Parser)]
struct Args {
    /// silo radius \[m\]
    #[arg(long, default_value_t = 0.0075)]
    radius: f64,
    /// grains [-]
    #[arg(long, default_value_t = 1500)]
    grains: usize,
    /// settling time \[s\]
    #[arg(long, default_value_t = 0.5)]
    settle: f64,
    /// rapier's time step \[s\]
    #[arg(long, default_value_t = 1e-4)]
    rapier_dt: f64,
    /// dem.rapier.solver_iterations (substeps) [-]
    #[arg(long)]
    solver_iterations: Option<usize>,
    /// dem.rapier.pgs_iterations [-]
    #[arg(long)]
    pgs_iterations: Option<usize>,
    /// dem.rapier.contact_frequency \[Hz\]
    #[arg(long)]
    contact_frequency: Option<f64>,
    /// dem.rapier.contact_damping_ratio [-]
    #[arg(long)]
    contact_damping_ratio: Option<f64>,
    /// dem.rapier.max_corrective_speed [m/s]
    #[arg(long)]
    max_corrective_speed: Option<f64>,
    /// leave out the soft-sphere engine
    #[arg(long)]
    skip_soft: bool,
    /// leave out rapier
    #[arg(long)]
    skip_rapier: bool,
    /// silo-mini itself (its particle file) instead of the narrow column
    #[arg(long)]
    full: bool,
}

fn probe(args: &Args, engine: EngineKind) -> anyhow::Result<()> {
    let mut s = Scenario::silo_mini();
    if args.full {
        s.dem.particle_file = Some(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("bench/silo-mini/init_particles.csv"),
        );
    } else {
        s.silo.radius = args.radius;
        s.silo.orifice_diameter = args.radius;
        s.dem.particle_file = None;
        s.dem.grains = Some(args.grains);
    }
    s.dem.settle_time = args.settle;
    s.dem.engine = engine;
    if engine == EngineKind::Rapier {
        s.dem.time_step = args.rapier_dt;
        let r = &mut s.dem.rapier;
        if let Some(v) = args.solver_iterations {
            r.solver_iterations = v;
        }
        if let Some(v) = args.pgs_iterations {
            r.pgs_iterations = v;
        }
        if let Some(v) = args.contact_frequency {
            r.contact_frequency = v;
        }
        if let Some(v) = args.contact_damping_ratio {
            r.contact_damping_ratio = v;
        }
        if let Some(v) = args.max_corrective_speed {
            r.max_corrective_speed = v;
        }
    } else {
        s.dem.time_step = 1e-5;
    }
    let rapier = s.dem.rapier;
    let d = s.grains.diameter;
    let mut sim = Simulation::new(s, 1)?;
    let t0 = Instant::now();
    sim.settle(&mut ())?;
    let wall = t0.elapsed().as_secs_f64();
    let rho_b = sim.settled_bulk_density().unwrap_or(f64::NAN);
    let st = sim.engine.state();
    // overlaps of the grains in the silo, through a cell grid of side d
    let alive: Vec<usize> = (0..st.pos.len()).filter(|&i| st.alive[i]).collect();
    let mut cells: std::collections::HashMap<(i64, i64, i64), Vec<usize>> = Default::default();
    let cell = |p: &nalgebra::Vector3<f64>| {
        (
            (p.x / d).floor() as i64,
            (p.y / d).floor() as i64,
            (p.z / d).floor() as i64,
        )
    };
    for &i in &alive {
        cells.entry(cell(&st.pos[i])).or_default().push(i);
    }
    let (mut max_overlap, mut sum_overlap, mut contacts) = (0.0f64, 0.0, 0usize);
    for &i in &alive {
        let (cx, cy, cz) = cell(&st.pos[i]);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(list) = cells.get(&(cx + dx, cy + dy, cz + dz)) else {
                        continue;
                    };
                    for &j in list {
                        if j <= i {
                            continue;
                        }
                        let o = st.radius[i] + st.radius[j] - (st.pos[i] - st.pos[j]).norm();
                        if o > 0.0 {
                            max_overlap = max_overlap.max(o);
                            sum_overlap += o;
                            contacts += 1;
                        }
                    }
                }
            }
        }
    }
    let solid = rho_b / sim.scenario.grains.density;
    print!("engine = {}", engine.name());
    if engine == EngineKind::Rapier {
        print!(
            ", dt = {:e} s, solver_iterations = {}, pgs_iterations = {}, contact_frequency = {} Hz, damping_ratio = {}, max_corrective_speed = {} m/s",
            sim.engine.dt(),
            rapier.solver_iterations,
            rapier.pgs_iterations,
            rapier.contact_frequency,
            rapier.contact_damping_ratio,
            rapier.max_corrective_speed
        );
    }
    println!();
    println!(
        "  rho_b = {rho_b:.1} kg/m^3, solid fraction {solid:.4}, overlap max {:.4} d, mean {:.5} d over {contacts} contacts, settle {wall:.1} s wall",
        max_overlap / d,
        sum_overlap / contacts.max(1) as f64 / d
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if !args.skip_soft {
        probe(&args, EngineKind::SoftSphere)?;
    }
    if !args.skip_rapier {
        probe(&args, EngineKind::Rapier)?;
    }
    Ok(())
}
