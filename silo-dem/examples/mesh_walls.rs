//! silo-mini (`bench/silo-mini/SPEC.md`, from its particle file) with the analytic walls
//! or with STL meshes in their place: the cylinder generated here (96 strips x 32 rows, faces at
//! R_s, 0.16 m tall) and the reference `bottom_annulus.stl`. Prints
//! `name = value` lines: Q over [0.1, 0.5] s, rho_b, the wall time, and the mean pressure on the
//! bottom mesh; writes the meshes with their loads (`wall_*.vtp`) to `--out`.
//!
//! `cargo run --release -p silo-dem --example mesh_walls -- [--walls mesh|analytic|cylinder|bottom]
//!  [--threads N] [--out DIR] [--settle S] [--discharge S] [--particles init_particles.csv]`

use std::path::PathBuf;
use std::time::Instant;

use silo_dem::Simulation;
use silo_dem::mesh;
use silo_model::{MeshWalls, Scenario};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut walls = "mesh".to_string();
    let mut threads = 1usize;
    let mut out = std::env::temp_dir().join("silo_mesh_walls");
    let (mut settle, mut discharge) = (0.5, 0.6);
    let mut particles = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--walls" => walls = value()?,
            "--threads" => threads = value()?.parse()?,
            "--out" => out = PathBuf::from(value()?),
            "--settle" => settle = value()?.parse()?,
            "--discharge" => discharge = value()?.parse()?,
            "--particles" => particles = Some(PathBuf::from(value()?)),
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    let bench = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../bench/silo-mini");
    std::fs::create_dir_all(&out)?;
    let mut s = Scenario::silo_mini();
    s.dem.particle_file = Some(particles.unwrap_or(bench.join("init_particles.csv")));
    s.dem.settle_time = settle;
    s.dem.discharge_time = discharge;
    let (cylinder, bottom) = match walls.as_str() {
        "mesh" => (true, true),
        "cylinder" => (true, false),
        "bottom" => (false, true),
        "analytic" => (false, false),
        other => return Err(format!("--walls {other}: mesh, analytic, cylinder or bottom").into()),
    };
    if cylinder || bottom {
        let mut m = MeshWalls::default();
        if cylinder {
            let path = out.join("cylinder.stl");
            mesh::cylinder(s.silo.radius, 0.16, 96, 32).write_stl(&path)?;
            m.cylinder = Some(path);
        }
        if bottom {
            let path = bench.join("bottom_annulus.stl");
            m.bottom = Some(if path.exists() {
                path
            } else {
                let p = out.join("bottom_annulus.stl");
                mesh::annulus(0.0, &[0.0075, 0.0095, 0.0115, 0.0135, 0.0155], 96).write_stl(&p)?;
                p
            });
        }
        s.dem.mesh = Some(m);
    }
    let start = Instant::now();
    let mut sim = Simulation::new(s, threads)?;
    sim.run(&mut (), None)?;
    let wall = start.elapsed().as_secs_f64();
    println!("walls = {walls}");
    println!(
        "Q_kg_s = {:.6}",
        sim.flow_rate_between(0.1, 0.5).unwrap_or(f64::NAN)
    );
    println!(
        "rho_b_kg_m3 = {:.2}",
        sim.settled_bulk_density().unwrap_or(f64::NAN)
    );
    println!("wall_time_s = {wall:.1}");
    for (_, name, m) in sim.mesh_walls() {
        let (mesh, f) = sim
            .engine
            .mesh_wall_loads(m)
            .ok_or(format!("no loads measured for mesh {m} by this engine"))?;
        let area: f64 = (0..mesh.len()).map(|t| mesh.area(t)).sum();
        let fz: f64 = f.iter().map(|x| x.z).sum();
        let fr: f64 = (0..mesh.len())
            .map(|t| -f[t].dot(&mesh.normal(t)))
            .sum::<f64>();
        println!("{name}_mean_normal_force_N = {fr:.5}");
        println!("{name}_mean_vertical_force_N = {fz:.5}");
        println!("{name}_mean_pressure_Pa = {:.3}", fr / area);
    }
    for p in sim.write_mesh_walls(&out)? {
        println!("wrote {}", p.display());
    }
    Ok(())
}
