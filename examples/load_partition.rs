//! Where a surcharge goes: the vertical load on the bottom plate and on the side wall during a
//! discharge under a piston, against an undriven run of the same packing that rested as long
//! (the piston's preload), on several packings. Janssen's picture (LITERATURE.md) is that the
//! side wall takes the top load over a length lambda ~ D_s / (4 mu_w K), so that the bottom
//! receives a share e^(-h / lambda) of it; the DEM measures the share directly, as a load cell
//! under the bottom plate would in an experiment.
//!
//! Each run writes `OUT/{null,load}-s{K}.csv` (5 ms means: t \[s\], mass in the silo \[kg\], vertical
//! force of the grains on the bottom plate, the side wall and the piston \[N\]); the program
//! prints, per window of the mass left, the flow's change under the load and the load's
//! shares on the bottom and on the side wall (mean and standard error over the packings).
//!
//! `cargo run --release --example load_partition -- [--orifice 0.018] [--packings 2] [--jobs 2]`

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Parser;
use common::{PRELOAD, STOP_AT, packing, start_run, surcharge};
use rayon::prelude::*;
use silo::silo_dem::sim::{WALL_BOTTOM, WALL_CYLINDER, WALL_PISTON, WALL_SHUTTER};
use silo::silo_dem::{Phase, Simulation};
use silo::silo_model::{Drives, Scenario};

mod common;

#[derive(Parser)]
struct Args {
    /// orifice diameter \[m\]
    #[arg(long, default_value_t = 0.018)]
    orifice: f64,
    /// surcharge in units of rho_b g D_s [-]
    #[arg(long, default_value_t = 2.0)]
    surcharge: f64,
    /// packings: the silo-mini particle file, then seeded insertions (seed + 1, ...)
    #[arg(long, default_value_t = 2)]
    packings: usize,
    /// packings run at once (each on one thread)
    #[arg(long, default_value_t = 2)]
    jobs: usize,
    /// time step \[s\] (drive_sweep's)
    #[arg(long, default_value_t = 1.5e-5)]
    time_step: f64,
    /// where the settled packings and the time series go
    #[arg(long, default_value = "target/load_partition")]
    out: PathBuf,
}

/// Means over this long \[s\].
const EVERY: f64 = 0.005;
/// Windows of the mass left [-], top to bottom.
const WINDOWS: [(f64, f64); 8] = [
    (0.9, 1.0),
    (0.8, 0.9),
    (0.7, 0.8),
    (0.6, 0.7),
    (0.5, 0.6),
    (0.4, 0.5),
    (0.3, 0.4),
    (0.2, 0.3),
];

/// One 5 ms mean: t \[s\], mass in the silo \[kg\], vertical forces of the grains on the bottom
/// (plate and shutter), the side wall and the piston \[N\] (upward positive on the grains).
type Row = [f64; 5];

fn run(ck: &Path, orifice: f64, drive: Drives, rest: f64, csv: &Path) -> Result<Vec<Row>> {
    let name = csv.file_stem().unwrap_or_default().to_string_lossy();
    let mut sim = start_run(ck, &name, orifice, drive, 2.5, rest)?;
    let every = (EVERY / sim.engine.dt()).round() as u64;
    let mut rows = Vec::new();
    let (mut acc, mut k) = ([0.0f64; 3], 0u64);
    let mut m0 = None;
    while sim.driver.phase != Phase::Done {
        sim.step_once(&mut ())?;
        if sim.driver.phase != Phase::Discharging {
            continue;
        }
        let m = sim.mass_in_silo();
        let m0 = *m0.get_or_insert(m);
        let w = &sim.engine.state().contact.walls.force;
        acc[0] += w[WALL_BOTTOM].z + w[WALL_SHUTTER].z;
        acc[1] += w[WALL_CYLINDER].z;
        acc[2] += w[WALL_PISTON].z;
        k += 1;
        if k % every == 0 {
            let n = every as f64;
            rows.push([sim.time(), m, acc[0] / n, acc[1] / n, acc[2] / n]);
            acc = [0.0; 3];
            if m < STOP_AT * m0 {
                break;
            }
        }
    }
    let mut f = std::fs::File::create(csv).with_context(|| csv.display().to_string())?;
    writeln!(
        f,
        "t [s],mass_silo [kg],bottom_force_z [N],side_wall_force_z [N],piston_force_z [N]"
    )?;
    for r in &rows {
        writeln!(f, "{},{},{},{},{}", r[0], r[1], r[2], r[3], r[4])?;
    }
    Ok(rows)
}

/// Over the rows with a mass share in `(lo, hi]` of the first row's: the flow rate (mass lost
/// over time) [kg/s] and the mean bottom, side-wall and piston forces \[N\].
fn window(rows: &[Row], (lo, hi): (f64, f64)) -> Option<[f64; 4]> {
    let m0 = rows.first()?[1];
    let w: Vec<&Row> = rows
        .iter()
        .filter(|r| r[1] > lo * m0 && r[1] <= hi * m0)
        .collect();
    let (a, b) = (w.first()?, w.last()?);
    if w.len() < 3 {
        return None;
    }
    let mean = |q: usize| w.iter().map(|r| r[q]).sum::<f64>() / w.len() as f64;
    Some([(a[1] - b[1]) / (b[0] - a[0]), mean(2), mean(3), mean(4)])
}

fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, (var / n).sqrt())
}

fn main() -> Result<()> {
    let args = Args::parse();
    if args.packings == 0 {
        bail!("--packings must be at least 1, not 0");
    }
    let mut base = Scenario::silo_mini();
    base.dem.time_step = args.time_step;
    base.dem.particle_file =
        Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/silo-mini/init_particles.csv"));
    let mut probe = base.clone();
    probe.silo.orifice_diameter = args.orifice;
    // the scenario's errors (an orifice wider than the silo, an unstable step) before any run
    Simulation::new(probe, 1).context("setting up silo-mini")?;
    std::fs::create_dir_all(&args.out)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.jobs.max(1))
        .build()?;
    let runs: Vec<(Vec<Row>, Vec<Row>, f64)> = pool.install(|| {
        (0..args.packings)
            .into_par_iter()
            .map(|k| -> Result<_> {
                let ck = args.out.join(format!("settled-s{k}.ckpt"));
                let rho_b = packing(&base, k, &ck, true)?;
                let pressure = args.surcharge * rho_b * base.gravity * 2.0 * base.silo.radius;
                let load = surcharge(pressure);
                let out = |name: &str| args.out.join(format!("{name}-s{k}.csv"));
                let null = run(&ck, args.orifice, Drives::default(), PRELOAD, &out("null"))?;
                let loaded = run(&ck, args.orifice, load, 0.0, &out("load"))?;
                let area = std::f64::consts::PI * base.silo.radius.powi(2);
                Ok((null, loaded, pressure * area))
            })
            .collect::<Result<Vec<_>>>()
    })?;
    println!(
        "orifice {} mm, surcharge {} rho_b g D_s, {} packings (mean +- standard error)",
        args.orifice * 1e3,
        args.surcharge,
        runs.len()
    );
    println!("mass left | flow change | load on the bottom | load on the side wall | piston");
    for win in WINDOWS {
        let mut dq = Vec::new();
        let (mut bottom, mut wall, mut piston) = (Vec::new(), Vec::new(), Vec::new());
        for (null, loaded, force) in &runs {
            let (Some(n), Some(l)) = (window(null, win), window(loaded, win)) else {
                continue;
            };
            dq.push(l[0] / n[0] - 1.0);
            bottom.push((l[1] - n[1]) / force);
            wall.push((l[2] - n[2]) / force);
            piston.push(-l[3] / force);
        }
        if dq.is_empty() {
            continue;
        }
        let f = |v: &[f64]| {
            let (m, e) = mean_se(v);
            format!("{:+5.1} +- {:3.1}%", 100.0 * m, 100.0 * e)
        };
        println!(
            "{:.0}-{:.0}%   | {} | {} | {} | {:.3}",
            100.0 * win.0,
            100.0 * win.1,
            f(&dq),
            f(&bottom),
            f(&wall),
            mean_se(&piston).0
        );
    }
    Ok(())
}
