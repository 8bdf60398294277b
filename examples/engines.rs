//! The two engines side by side: silo-mini (`bench/silo-mini/SPEC.md`) and a conical
//! hopper on the soft-sphere engine and on rapier, with Q, Q over Beverloo, particle-steps per
//! second, the largest time step that stays stable, and the difference in Q against the
//! run-to-run spread. Ends with `name = value` lines.
//!
//! * silo-mini: the reference particle file, settle 0.5 s, discharge 0.6 s, Q the slope over
//!   [0.1, 0.5] s, as SPEC says; soft-sphere at SPEC's dt = 1e-5 s, rapier at `--rapier-dt`.
//! * run-to-run spread: rapier is run `--rapier-realisations` times, the later ones from the
//!   particle file with every grain moved by up to 1 um at random (a different realisation of
//!   the same start); the soft-sphere engine runs LIGGGHTS' contact law exactly, so its spread
//!   is SPEC's over six LIGGGHTS realisations (1.4%) unless `--soft-realisations` > 1 runs its
//!   own.
//! * hopper: silo-mini's cylinder over a cone of half-angle 30 degrees down to the same
//!   orifice, 4000 grains inserted on the seeded lattice, settle 0.4 s, discharge 0.5 s, Q over
//!   [0.1, 0.4] s (Q over Beverloo is against the flat-bottom Beverloo law).
//! * stable time step: 250 grains dropped into a closed 12 mm silo and let settle for 0.25 s at
//!   dt; stable when every grain stays finite, inside the walls, overlaps no other by more than
//!   10% of d and the packing comes to rest. Bisected geometrically between a stable and an
//!   unstable step (the engines are built directly, past the scenario's own step checks).
//!
//! * mesh walls: the soft-sphere engine on silo-mini with the cylinder generated as an STL mesh
//!   and the reference `bottom_annulus.stl` (`--mesh-realisations`), against the analytic walls.
//!
//! * ensembles: Q of each realisation, the spread of each engine over its own realisations, and
//!   the difference of the means over its standard error (`Q_mesh_difference_over_standard_error`,
//!   `Q_rapier_difference_over_standard_error`, NaN with fewer than two runs of either);
//!   `--first-realisation k` starts at realisation k, to add realisations in a later call.
//!
//! Runtime: measured on the 2-core machine (shared) with `--rapier-realisations 1
//! --soft-realisations 3 --mesh-realisations 3`: 40 minutes, of which rapier's silo-mini 13
//! (6.2e4 particle-steps/s while discharging) and its hopper 8.5, each soft-sphere silo-mini 2
//! to 3 with the analytic walls and 3 to 3.6 with the mesh walls, the soft-sphere hopper 1.2,
//! the step bisections under a minute. The defaults (3 rapier runs) take about 26 minutes more.
//! `--rapier-discharge 0.4 --rapier-window-end 0.3` shortens rapier's run (labelled in the
//! output); `--skip-soft` looks at rapier alone.

use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use silo::silo_dem::contact::{HertzMindlin, Material};
use silo::silo_dem::engine::{Law, Setup, SoftSphere};
use silo::silo_dem::rapier_engine::RapierEngine;
use silo::silo_dem::sim::{WALL_PISTON, WALLS};
use silo::silo_dem::walls::Wall;
use silo::silo_dem::{self, Engine, Observer, Phase, Simulation};
use silo::silo_model::{EngineKind, Hopper, MeshWalls, Scenario, beverloo};

#[derive(Parser)]
struct Args {
    /// rapier's time step for the discharges \[s\]
    #[arg(long, default_value_t = 1e-4)]
    rapier_dt: f64,
    /// rapier runs of silo-mini (the first from the particle file as it is) [-]
    #[arg(long, default_value_t = 3)]
    rapier_realisations: usize,
    /// soft-sphere runs of silo-mini; 1 takes the spread from SPEC's LIGGGHTS runs [-]
    #[arg(long, default_value_t = 1)]
    soft_realisations: usize,
    /// leave out the hopper
    #[arg(long)]
    skip_hopper: bool,
    /// leave out the soft-sphere discharges (for quick looks at rapier; Q_soft is then NaN)
    #[arg(long)]
    skip_soft: bool,
    /// leave out the time-step bisection
    #[arg(long)]
    skip_stability: bool,
    /// soft-sphere runs of silo-mini with the cylinder and the bottom as STL meshes (0: none) [-]
    #[arg(long, default_value_t = 1)]
    mesh_realisations: usize,
    /// rapier's silo-mini discharge time \[s\] (SPEC: 0.6 s); shorter runs are labelled in the
    /// output
    #[arg(long, default_value_t = 0.6)]
    rapier_discharge: f64,
    /// end of the window over which rapier's silo-mini Q is fitted \[s\] (SPEC: 0.5 s; the start
    /// is 0.1 s)
    #[arg(long, default_value_t = 0.5)]
    rapier_window_end: f64,
    /// the first realisation's number k (0: the particle file as it is; k > 0: every grain
    /// moved by up to 1 um, seeded with k), so that later calls add realisations to an
    /// ensemble [-]
    #[arg(long, default_value_t = 0)]
    first_realisation: usize,
    /// rapier's substeps per step, `dem.rapier.solver_iterations` (default: the scenario's) [-]
    #[arg(long)]
    rapier_solver_iterations: Option<usize>,
    /// also run the drives on both engines: silo-mini settled once on each, then discharged
    /// undriven, with the gate stepped and under a surcharge (0.35 s each)
    #[arg(long)]
    drives: bool,
    /// run the drive comparison only (implies --drives)
    #[arg(long)]
    drives_only: bool,
}

/// SPEC's run-to-run spread of Q over six LIGGGHTS realisations [kg/s].
const SPEC_Q_SPREAD: f64 = 0.00043;

/// Grains in the simulation at each discharge sample.
#[derive(Default)]
struct Counter {
    alive: Vec<usize>,
}

impl Observer for Counter {
    fn sample(
        &mut self,
        sim: &Simulation,
        s: &silo_dem::DemSample,
    ) -> Result<(), silo_dem::DemError> {
        if s.phase == Phase::Discharging {
            self.alive.push(sim.grains_in_simulation());
        }
        Ok(())
    }
}

/// What one discharge measured.
struct Run {
    /// Q over the first window [kg/s]
    q: f64,
    /// Q over each window [kg/s]
    q_windows: Vec<f64>,
    q_over_beverloo: f64,
    particle_steps_per_s: f64,
    wall_s: f64,
    /// simulated discharge time \[s\]
    simulated_s: f64,
    /// settled bulk density (SPEC's: N m_p / (pi R_s^2 2 \<z\>)) [kg/m^3]
    rho_b: f64,
}

/// Settles and discharges `scenario`, Q fitted over `window` \[s\].
fn discharge(scenario: Scenario, window: (f64, f64)) -> anyhow::Result<Run> {
    discharge_windows(scenario, &[window])
}

/// Settles and discharges `scenario`, Q fitted over each of `windows` \[s\] (the first is `q`).
fn discharge_windows(scenario: Scenario, windows: &[(f64, f64)]) -> anyhow::Result<Run> {
    let name = format!("{} on {}", scenario.name, scenario.dem.engine.name());
    let mut sim = Simulation::new(scenario, 1).with_context(|| name.clone())?;
    let t0 = Instant::now();
    sim.settle(&mut ())?;
    discharge_settled(sim, windows, t0)
}

/// Discharges the settled `sim`, Q fitted over each of `windows` \[s\] (the first is `q`);
/// `t0` is when its run began.
fn discharge_settled(
    mut sim: Simulation,
    windows: &[(f64, f64)],
    t0: Instant,
) -> anyhow::Result<Run> {
    let name = format!(
        "{} on {}",
        sim.scenario.name,
        sim.scenario.dem.engine.name()
    );
    let mut obs = Counter::default();
    let steps0 = sim.engine.state().step;
    let t1 = Instant::now();
    while sim.driver.phase != Phase::Done {
        sim.step_once(&mut obs)?;
    }
    let wall = t1.elapsed().as_secs_f64();
    let steps = sim.engine.state().step - steps0;
    let simulated = steps as f64 * sim.engine.dt();
    let mean_alive = obs.alive.iter().sum::<usize>() as f64 / obs.alive.len().max(1) as f64;
    let q_windows = windows
        .iter()
        .map(|w| {
            sim.flow_rate_between(w.0, w.1)
                .with_context(|| format!("too few samples for Q over {w:?} s"))
        })
        .collect::<anyhow::Result<Vec<f64>>>()?;
    let q = q_windows[0];
    let rho_b = sim.settled_bulk_density().context("never settled")?;
    let s = &sim.scenario;
    let q_b = beverloo::flow_rate(
        0.58,
        rho_b,
        s.gravity,
        s.silo.orifice_diameter,
        1.4,
        s.grains.diameter,
    );
    eprintln!(
        "{name}: Q = {q:.5} kg/s (over {windows:?} s: {q_windows:.5?}), Q/Q_B = {:.3}, rho_b = {rho_b:.1} kg/m^3, {:.3e} particle-steps/s, discharge {wall:.1} s, all {:.1} s",
        q / q_b,
        mean_alive * steps as f64 / wall,
        t0.elapsed().as_secs_f64()
    );
    Ok(Run {
        q,
        q_windows,
        q_over_beverloo: q / q_b,
        particle_steps_per_s: mean_alive * steps as f64 / wall,
        wall_s: wall,
        simulated_s: simulated,
        rho_b,
    })
}

/// silo-mini on `engine` at `dt` from the reference particle file, moved by up to `jitter` \[m\]
/// (seeded) when `jitter` > 0.
fn silo_mini(engine: EngineKind, dt: f64, jitter: f64, seed: u64) -> anyhow::Result<Scenario> {
    let mut s = Scenario::silo_mini();
    s.dem.engine = engine;
    s.dem.time_step = dt;
    let file =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/silo-mini/init_particles.csv");
    if jitter > 0.0 {
        let grains = silo_dem::particles::read_particle_file(&file)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut text = String::from("id,x,y,z,d\n");
        for g in &grains {
            let mut p = g.position;
            p.x += jitter * (2.0 * rng.random::<f64>() - 1.0);
            p.y += jitter * (2.0 * rng.random::<f64>() - 1.0);
            // pulled in by the jitter so that no grain leaves the silo or the floor
            let rho = (p.x * p.x + p.y * p.y).sqrt();
            let reach = s.silo.radius - 0.5 * g.diameter;
            if rho > reach {
                p.x *= reach / rho;
                p.y *= reach / rho;
            }
            p.z = (p.z + jitter * rng.random::<f64>()).max(0.5 * g.diameter);
            text.push_str(&format!(
                "{},{},{},{},{}\n",
                g.id, p.x, p.y, p.z, g.diameter
            ));
        }
        let path = std::env::temp_dir().join(format!("engines_silo_mini_{seed}.csv"));
        std::fs::write(&path, text)?;
        s.dem.particle_file = Some(path);
    } else {
        s.dem.particle_file = Some(file);
    }
    Ok(s)
}

/// silo-mini's cylinder and bottom as STL meshes in `dir`, as `silo-dem`'s `mesh_walls` example
/// builds them: the cylinder generated (96 strips x 32 rows up to 0.16 m, faces at R_s, as
/// the reference case's cylinder) and the reference `bench/silo-mini/bottom_annulus.stl`.
fn with_mesh_walls(mut s: Scenario, dir: &std::path::Path) -> anyhow::Result<Scenario> {
    use silo::silo_dem::mesh;
    std::fs::create_dir_all(dir)?;
    let cylinder = dir.join("cylinder.stl");
    mesh::cylinder(s.silo.radius, 0.16, 96, 32).write_stl(&cylinder)?;
    let bottom =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/silo-mini/bottom_annulus.stl");
    s.dem.mesh = Some(MeshWalls {
        cylinder: Some(cylinder),
        bottom: Some(bottom),
        ..MeshWalls::default()
    });
    s.name = "silo-mini-mesh".into();
    Ok(s)
}

/// The hopper case on `engine` at `dt`.
fn hopper(engine: EngineKind, dt: f64) -> Scenario {
    let mut s = Scenario::silo_mini();
    s.name = "hopper".into();
    s.silo.hopper = Some(Hopper {
        half_angle_deg: 30.0,
    });
    s.dem.grains = Some(4000);
    s.dem.settle_time = 0.4;
    s.dem.discharge_time = 0.5;
    s.dem.engine = engine;
    s.dem.time_step = dt;
    s
}

/// The windows of the drive comparison \[s\]: the gate at 15, 11 and again 15 mm (each 40 ms
/// after its 25 ms ramp), the same windows for the surcharge and the undriven run.
const DRIVE_WINDOWS: [(f64, f64); 3] = [(0.03, 0.10), (0.165, 0.225), (0.29, 0.35)];

/// The drive runs on `engine` at `dt`: silo-mini from the particle file, settled once (a
/// checkpoint), then discharged for 0.35 s undriven, with the gate stepped 15 -> 11 -> 15 mm
/// (25 ms ramps: the rim at 0.08 m/s, within the DEM's 1% of a radius per step at rapier's
/// 1e-4 s), and under a force piston holding 2 rho_b g D_s (as drive_sweep's `surcharge-2`,
/// rho_b = SPEC's 1124 kg/m^3); Q over each of [`DRIVE_WINDOWS`].
fn drive_runs(engine: EngineKind, dt: f64) -> anyhow::Result<[Run; 3]> {
    use silo::silo_model::{Drives, Gate, Piston, Schedule};
    let t0 = Instant::now();
    let mut s = silo_mini(engine, dt, 0.0, 0)?;
    s.name = "silo-mini-free".into();
    s.dem.discharge_time = 0.35;
    let mut sim = Simulation::new(s, 1)?;
    sim.settle(&mut ())?;
    let path = std::env::temp_dir().join(format!("engines_drives_{}.ckpt", engine.name()));
    sim.save_checkpoint(&path)?;
    eprintln!(
        "silo-mini on {} settled in {:.1} s",
        engine.name(),
        t0.elapsed().as_secs_f64()
    );
    let gate = Drives {
        gate: Some(Gate {
            diameter: Schedule::Points(vec![
                [0.100, 0.015],
                [0.125, 0.011],
                [0.225, 0.011],
                [0.250, 0.015],
            ]),
        }),
        ..Drives::default()
    };
    let base = Scenario::silo_mini();
    let unit = base.fill.bulk_density * base.gravity * 2.0 * base.silo.radius;
    let piston = Drives {
        piston: Some(Piston::Force {
            pressure: Schedule::Constant(2.0 * unit),
            mass: 0.005,
            preload_time: 0.05,
        }),
        ..Drives::default()
    };
    let mut runs = Vec::new();
    for (name, drive) in [
        ("free", Drives::default()),
        ("gate", gate),
        ("surcharge", piston),
    ] {
        let t = Instant::now();
        let sim = Simulation::resume_with(&path, 1, |s| {
            s.name = format!("silo-mini-{name}");
            s.drive = drive.clone();
        })?;
        runs.push(discharge_settled(sim, &DRIVE_WINDOWS, t)?);
    }
    let _ = std::fs::remove_file(&path);
    runs.try_into()
        .map_err(|_| anyhow::anyhow!("three drive runs"))
}

/// Prints the drive comparison: Q per window on either engine and each drive's effect (Q over
/// the undriven run's Q in the same window, from the same start).
fn print_drives(soft: &Option<[Run; 3]>, rapier: &[Run; 3]) {
    println!(
        "# drives on silo-mini (gate 15 -> 11 -> 15 mm; surcharge 2 rho_b g D_s), Q over {DRIVE_WINDOWS:?} s"
    );
    let names = ["free", "gate", "surcharge"];
    for (k, name) in names.iter().enumerate() {
        let soft_q = soft.as_ref().map(|r| r[k].q_windows.clone());
        for (w, &(a, b)) in DRIVE_WINDOWS.iter().enumerate() {
            let qs = soft_q.as_ref().map_or(f64::NAN, |q| q[w]);
            let qr = rapier[k].q_windows[w];
            println!(
                "drive_{name}_window_{a}_{b}: Q_soft_kg_s = {qs:.6}, Q_rapier_kg_s = {qr:.6}, rapier_over_soft = {:.3}",
                qr / qs
            );
        }
    }
    for (k, name) in names.iter().enumerate().skip(1) {
        for (w, &(a, b)) in DRIVE_WINDOWS.iter().enumerate() {
            let effect = |r: &[Run; 3]| r[k].q_windows[w] / r[0].q_windows[w];
            println!(
                "drive_{name}_effect_window_{a}_{b}: soft = {:.3}, rapier = {:.3}",
                soft.as_ref().map_or(f64::NAN, effect),
                effect(rapier)
            );
        }
    }
}

/// Whether a drop of 250 grains into a closed 12 mm silo stays stable at `dt` on `engine`.
fn stable(kind: EngineKind, dt: f64) -> anyhow::Result<bool> {
    let mut s = Scenario::silo_mini();
    s.silo.radius = 0.006;
    s.silo.orifice_diameter = 0.010;
    s.dem.engine = kind;
    let g = &s.grains;
    let n = 250;
    let (pos, radius) = silo_dem::fill::lattice(n, s.silo.radius, g.diameter, 0.0, 7, None);
    let id = (0..n as u32).collect();
    let mut state = SoftSphere::initial_state(pos, radius, id, g.density, WALLS);
    state.wall_on[WALL_PISTON] = false;
    let material = Material {
        youngs_modulus: g.youngs_modulus,
        poisson_ratio: g.poisson_ratio,
        restitution: g.restitution,
        friction: g.friction,
    };
    let r = 0.5 * g.diameter;
    let setup = Setup {
        dt,
        gravity: nalgebra::Vector3::new(0.0, 0.0, -s.gravity),
        law: Law::Hertz(HertzMindlin::new(&material)?),
        walls: vec![
            Wall::Cylinder {
                radius: s.silo.radius,
            },
            Wall::OrificePlate {
                z: 0.0,
                orifice_radius: 0.5 * s.silo.orifice_diameter,
                outer_radius: s.silo.radius + 2.0 * r,
            },
            Wall::Plane {
                point: nalgebra::Vector3::zeros(),
                normal: nalgebra::Vector3::z(),
            },
            Wall::Plane {
                point: nalgebra::Vector3::zeros(),
                normal: -nalgebra::Vector3::z(),
            },
        ],
        meshes: Vec::new(),
        skin: s.dem.skin,
        bottom_z: 0.0,
        removal_z: -s.dem.removal_depth,
        threads: 1,
    };
    let mut engine: Box<dyn Engine> = match kind {
        EngineKind::SoftSphere => Box::new(SoftSphere::new(setup, state)?),
        EngineKind::Rapier => Box::new(RapierEngine::new(&s, setup, state)?),
    };
    engine.prime();
    let t0 = Instant::now();
    let steps = (0.25 / dt).round() as u64;
    for k in 0..steps {
        engine.step();
        // a grain that leaves the silo (or a blown-up state) ends the test at once: an
        // exploding soft-sphere packing would spread its grains over a huge cell grid
        if k % 16 == 0 {
            let st = engine.state();
            let out = (0..st.pos.len()).any(|i| {
                let p = st.pos[i];
                !(p.iter().all(|x| x.is_finite())
                    && p.x.abs() < 2.0 * s.silo.radius
                    && p.y.abs() < 2.0 * s.silo.radius
                    && p.z > -0.01
                    && p.z < 1.0)
            });
            if out {
                eprintln!("  {} at {dt:.3e} s: a grain escaped", kind.name());
                return Ok(false);
            }
        }
    }
    if !engine.is_finite() || engine.alive_count() != n {
        eprintln!("  {} at {dt:.3e} s: grains lost", kind.name());
        return Ok(false);
    }
    let st = engine.state();
    let d = g.diameter;
    for i in 0..st.pos.len() {
        let p = st.pos[i];
        let rho = (p.x * p.x + p.y * p.y).sqrt();
        if rho + st.radius[i] > s.silo.radius + 0.05 * d || p.z - st.radius[i] < -0.05 * d {
            eprintln!(
                "  {} at {dt:.3e} s: a grain crosses a wall (rho + r = {:.4e} m, z - r = {:.3e} m)",
                kind.name(),
                rho + st.radius[i],
                p.z - st.radius[i]
            );
            return Ok(false);
        }
        for j in i + 1..st.pos.len() {
            let overlap = st.radius[i] + st.radius[j] - (p - st.pos[j]).norm();
            if overlap > 0.1 * d {
                eprintln!(
                    "  {} at {dt:.3e} s: an overlap of {:.3} d",
                    kind.name(),
                    overlap / d
                );
                return Ok(false);
            }
        }
    }
    // at rest: the mean kinetic energy per grain below that of a fall through 1% of d
    let (kt, kr) = engine.kinetic_energy();
    let m = g.grain_mass();
    let calm = (kt + kr) / (n as f64) < 0.01 * m * s.gravity * d;
    eprintln!(
        "  {} at {dt:.3e} s: {} ({:.1} s)",
        kind.name(),
        if calm { "stable" } else { "not at rest" },
        t0.elapsed().as_secs_f64()
    );
    Ok(calm)
}

/// The largest stable step between `lo` (stable) and `hi` \[s\], bisected geometrically.
fn largest_stable(kind: EngineKind, mut lo: f64, mut hi: f64) -> anyhow::Result<f64> {
    if !stable(kind, lo)? {
        anyhow::bail!("{} is not stable at {lo:e} s", kind.name());
    }
    if stable(kind, hi)? {
        eprintln!("{}: still stable at {hi:e} s", kind.name());
        return Ok(hi);
    }
    for _ in 0..6 {
        let mid = (lo * hi).sqrt();
        if stable(kind, mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
        eprintln!("{}: stable in [{lo:.3e}, {hi:.3e}) s", kind.name());
    }
    Ok(lo)
}

fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let sd = if x.len() > 1 {
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        f64::NAN
    };
    (m, sd)
}

/// The difference of the means of `b` and `a` over its standard error,
/// sqrt(sd_a^2 / n_a + sd_b^2 / n_b), each sd from its own realisations (NaN with fewer than
/// two of either).
fn over_standard_error(a: &[f64], b: &[f64]) -> f64 {
    if a.len() < 2 || b.len() < 2 {
        return f64::NAN;
    }
    let ((ma, sa), (mb, sb)) = (mean_sd(a), mean_sd(b));
    (mb - ma) / (sa * sa / a.len() as f64 + sb * sb / b.len() as f64).sqrt()
}

/// Joins the values of `runs` picked by `f` with commas.
fn list(runs: &[Run], f: fn(&Run) -> f64, digits: usize) -> String {
    runs.iter()
        .map(|r| format!("{:.*}", digits, f(r)))
        .collect::<Vec<_>>()
        .join(", ")
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let started = Instant::now();
    let window = (0.1, 0.5);
    if args.drives || args.drives_only {
        let soft = if args.skip_soft {
            None
        } else {
            Some(drive_runs(EngineKind::SoftSphere, 1e-5)?)
        };
        let rapier = drive_runs(EngineKind::Rapier, args.rapier_dt)?;
        print_drives(&soft, &rapier);
        if args.drives_only {
            println!("wall_s = {:.1}", started.elapsed().as_secs_f64());
            return Ok(());
        }
    }

    let (dt_soft, dt_rapier) = if args.skip_stability {
        (f64::NAN, f64::NAN)
    } else {
        (
            largest_stable(EngineKind::SoftSphere, 1e-5, 1e-3)?,
            largest_stable(EngineKind::Rapier, 1e-4, 1e-2)?,
        )
    };

    let mut soft = Vec::new();
    let soft_runs = if args.skip_soft {
        0
    } else {
        args.soft_realisations.max(1)
    };
    let k0 = args.first_realisation;
    for k in k0..k0 + soft_runs {
        let jitter = if k == 0 { 0.0 } else { 1e-6 };
        soft.push(discharge(
            silo_mini(EngineKind::SoftSphere, 1e-5, jitter, k as u64)?,
            window,
        )?);
    }
    let mut mesh = Vec::new();
    let mesh_dir = std::env::temp_dir().join("engines_mesh_walls");
    for k in k0..k0 + args.mesh_realisations {
        let jitter = if k == 0 { 0.0 } else { 1e-6 };
        mesh.push(discharge(
            with_mesh_walls(
                silo_mini(EngineKind::SoftSphere, 1e-5, jitter, k as u64)?,
                &mesh_dir,
            )?,
            window,
        )?);
    }
    let rapier_window = (window.0, args.rapier_window_end);
    let rapier_full = args.rapier_discharge >= 0.6 && args.rapier_window_end >= 0.5;
    let mut rapier = Vec::new();
    for k in k0..k0 + args.rapier_realisations.max(1) {
        let jitter = if k == 0 { 0.0 } else { 1e-6 };
        let mut s = silo_mini(EngineKind::Rapier, args.rapier_dt, jitter, k as u64)?;
        s.dem.discharge_time = args.rapier_discharge;
        if let Some(n) = args.rapier_solver_iterations {
            s.dem.rapier.solver_iterations = n;
        }
        rapier.push(discharge(s, rapier_window)?);
    }
    let hoppers = if args.skip_hopper {
        None
    } else {
        let soft = if args.skip_soft {
            None
        } else {
            Some(discharge(hopper(EngineKind::SoftSphere, 1e-5), (0.1, 0.4))?)
        };
        Some((
            soft,
            discharge(hopper(EngineKind::Rapier, args.rapier_dt), (0.1, 0.4))?,
        ))
    };

    let q_soft: Vec<f64> = soft.iter().map(|r| r.q).collect();
    let q_rapier: Vec<f64> = rapier.iter().map(|r| r.q).collect();
    let (qs, sd_soft) = mean_sd(&q_soft);
    let sd_soft = if soft.len() == 1 {
        SPEC_Q_SPREAD
    } else {
        sd_soft
    };
    let (qr, sd_rapier) = mean_sd(&q_rapier);
    // one rapier run measures no spread: SPEC's stands in for it, as for the soft-sphere engine
    let sd_rapier = if rapier.len() == 1 {
        SPEC_Q_SPREAD
    } else {
        sd_rapier
    };
    let speed =
        |runs: &[Run]| runs.iter().map(|r| r.particle_steps_per_s).sum::<f64>() / runs.len() as f64;
    let first = |runs: &[Run], f: fn(&Run) -> f64| runs.first().map_or(f64::NAN, f);
    let (ps_soft, ps_rapier) = (speed(&soft), speed(&rapier));
    // simulated discharge time per wall second
    let sim_rate = |runs: &[Run]| {
        runs.iter().map(|r| r.simulated_s / r.wall_s).sum::<f64>() / runs.len() as f64
    };
    let spread = (sd_soft.powi(2) + sd_rapier.powi(2)).sqrt();

    println!("# silo-mini, Q over [0.1, 0.5] s");
    println!("soft_realisations = {}", soft.len());
    println!("rapier_realisations = {}", rapier.len());
    println!("rapier_dt_s = {:e}", args.rapier_dt);
    if let Some(n) = args.rapier_solver_iterations {
        println!("rapier_solver_iterations = {n} (silo-mini only)");
    }
    println!(
        "rapier_protocol = discharge {} s, Q over [{}, {}] s{}",
        args.rapier_discharge,
        rapier_window.0,
        rapier_window.1,
        if rapier_full {
            " (SPEC's)"
        } else {
            " (shortened: not SPEC's window)"
        }
    );
    println!(
        "Q_over_beverloo_soft = {:.4}",
        first(&soft, |r| r.q_over_beverloo)
    );
    println!(
        "Q_over_beverloo_rapier = {:.4}",
        first(&rapier, |r| r.q_over_beverloo)
    );
    println!(
        "Q_spread_soft_kg_s = {sd_soft:.6}{}",
        if soft.len() == 1 {
            " (SPEC's, 6 LIGGGHTS runs)"
        } else {
            ""
        }
    );
    println!(
        "Q_spread_rapier_kg_s = {sd_rapier:.6}{}",
        if rapier.len() == 1 {
            " (SPEC's, 6 LIGGGHTS runs)"
        } else {
            ""
        }
    );
    println!(
        "Q_difference_over_spread = {:.2}{}",
        (qr - qs) / spread,
        if rapier_full {
            ""
        } else {
            " (rapier's Q over its shortened window)"
        }
    );
    println!("Q_each_soft_kg_s = {}", list(&soft, |r| r.q, 6));
    println!("Q_each_rapier_kg_s = {}", list(&rapier, |r| r.q, 6));
    println!("rho_b_each_soft_kg_m3 = {}", list(&soft, |r| r.rho_b, 1));
    println!(
        "rho_b_each_rapier_kg_m3 = {}",
        list(&rapier, |r| r.rho_b, 1)
    );
    println!(
        "Q_rapier_difference_over_standard_error = {:.2}",
        over_standard_error(&q_soft, &q_rapier)
    );
    println!("particle_steps_per_s_soft = {ps_soft:.4e}");
    println!("particle_steps_per_s_rapier = {ps_rapier:.4e}");
    println!("simulated_s_per_wall_s_soft = {:.4e}", sim_rate(&soft));
    println!("simulated_s_per_wall_s_rapier = {:.4e}", sim_rate(&rapier));
    println!("largest_stable_dt_soft_s = {dt_soft:.3e}");
    println!("largest_stable_dt_rapier_s = {dt_rapier:.3e}");
    if let Some((hs, hr)) = &hoppers {
        println!("# hopper (30 degrees, 4000 grains), Q over [0.1, 0.4] s");
        let hs = |f: fn(&Run) -> f64| hs.as_ref().map_or(f64::NAN, f);
        println!("Q_hopper_soft_kg_s = {:.6}", hs(|r| r.q));
        println!("Q_hopper_rapier_kg_s = {:.6}", hr.q);
        println!("rho_b_hopper_soft_kg_m3 = {:.1}", hs(|r| r.rho_b));
        println!("rho_b_hopper_rapier_kg_m3 = {:.1}", hr.rho_b);
        println!(
            "Q_over_beverloo_hopper_soft = {:.4}",
            hs(|r| r.q_over_beverloo)
        );
        println!("Q_over_beverloo_hopper_rapier = {:.4}", hr.q_over_beverloo);
        println!(
            "particle_steps_per_s_hopper_soft = {:.4e}",
            hs(|r| r.particle_steps_per_s)
        );
        println!(
            "particle_steps_per_s_hopper_rapier = {:.4e}",
            hr.particle_steps_per_s
        );
    }
    println!("wall_s = {:.1}", started.elapsed().as_secs_f64());
    println!("Q_soft_kg_s = {qs:.6}");
    println!("Q_rapier_kg_s = {qr:.6}");
    let q_mesh: Vec<f64> = mesh.iter().map(|r| r.q).collect();
    let (qm, sd_mesh) = if mesh.is_empty() {
        (f64::NAN, f64::NAN)
    } else {
        mean_sd(&q_mesh)
    };
    // with one run each, the spread of either is SPEC's (LIGGGHTS' six realisations)
    let sd_mesh = if mesh.len() == 1 {
        SPEC_Q_SPREAD
    } else {
        sd_mesh
    };
    println!("mesh_realisations = {}", mesh.len());
    println!("Q_mesh_walls_kg_s = {qm:.6}");
    println!("Q_mesh_minus_soft_kg_s = {:.6}", qm - qs);
    println!("Q_mesh_minus_soft_rel = {:.4}", (qm - qs) / qs);
    println!(
        "Q_mesh_difference_over_spread = {:.2}",
        (qm - qs) / (sd_soft.powi(2) + sd_mesh.powi(2)).sqrt()
    );
    println!("Q_each_mesh_walls_kg_s = {}", list(&mesh, |r| r.q, 6));
    println!(
        "rho_b_each_mesh_walls_kg_m3 = {}",
        list(&mesh, |r| r.rho_b, 1)
    );
    println!("Q_spread_mesh_walls_kg_s = {sd_mesh:.6}");
    // the ensembles compared: the difference of the means over its standard error (each
    // engine's own spread over its own realisations)
    println!(
        "Q_mesh_difference_over_standard_error = {:.2}",
        over_standard_error(&q_soft, &q_mesh)
    );
    // realisation k of either started from the same perturbed particle file: the mean of the
    // paired differences over its standard error
    let paired: Vec<f64> = mesh.iter().zip(&soft).map(|(m, s)| m.q - s.q).collect();
    let (pm, psd) = mean_sd(&paired);
    println!(
        "Q_mesh_paired_difference_kg_s = {pm:.6} (over {} pairs, over its standard error {:.2})",
        paired.len(),
        pm / (psd / (paired.len() as f64).sqrt())
    );
    println!(
        "particle_steps_per_s_mesh = {:.4e}",
        if mesh.is_empty() {
            f64::NAN
        } else {
            speed(&mesh)
        }
    );
    // simulated discharge time per wall second, rapier's over soft-sphere's (the discharges
    // may differ in length, the rates do not depend on it)
    println!(
        "speed_rapier_over_soft = {:.3}",
        sim_rate(&rapier) / sim_rate(&soft)
    );
    Ok(())
}
