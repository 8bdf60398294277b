//! The rapier engine on small systems: grain-count conservation through a discharge, results
//! independent of the thread count, a ball resting on the floor at the right height, the
//! scenario switch and the refusal of bad rapier settings; the drives (vibration, gate, piston)
//! as kinematic bodies.

use crate::common::{self, Keep, fingerprint};

use silo_dem::{DemError, DemSample, Observer, Quality, Simulation};
use silo_model::{EngineKind, ModelError, Scenario};

/// The small silo on rapier, at rapier's step (ten times the soft-sphere engine's).
fn small_rapier(n: usize, settle: f64, discharge: f64) -> Scenario {
    let mut s = common::small(n, settle, discharge);
    s.dem.engine = EngineKind::Rapier;
    s.dem.time_step = 1e-4;
    s
}

#[test]
fn grain_count_is_conserved_through_a_discharge() {
    let mut sim = Simulation::new(small_rapier(150, 0.15, 0.15), 1).unwrap();
    assert_eq!(sim.engine.kind(), EngineKind::Rapier);
    let mut keep = Keep::default();
    sim.run(&mut keep, None).unwrap();
    assert_grains_conserved(&sim, &keep);
    assert_eq!(sim.grains_in_simulation(), sim.engine.alive_count());
    let last = keep.0.last().unwrap();
    assert!(last.removed > 10, "only {} grains out", last.removed);
    // the mass out is the removed grains' mass
    let m = sim.scenario.grains.grain_mass();
    assert!((last.mass_out - last.removed as f64 * m).abs() < 1e-9 * m * sim.total_grains() as f64);
    // what rapier cannot measure is NaN and said so
    assert!(last.budget.elastic.is_nan() && last.budget.residual().is_nan());
    assert!(last.budget.gravity > 0.0 && last.budget.gravity.is_finite());
    assert!(
        sim.caveats()
            .iter()
            .any(|c| c.quality == Quality::NotMeasured && c.columns.contains(&"dE [J]"))
    );
    assert!(
        sim.caveats()
            .iter()
            .any(|c| c.quality == Quality::Unreliable && c.columns.contains(&"P [Pa]"))
    );
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let run = |threads| {
        let mut sim = Simulation::new(small_rapier(80, 0.05, 0.05), threads).unwrap();
        let mut keep = Keep::default();
        sim.run(&mut keep, None).unwrap();
        let q: Vec<u64> = keep.0.iter().map(|s| s.mass_out.to_bits()).collect();
        (fingerprint(&sim), q)
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn a_ball_rests_on_the_floor_at_its_radius() {
    // one grain dropped from 2 mm above the shutter (the floor while settling): it must come to
    // rest with its centre one radius above the floor, within rapier's allowed penetration
    let mut s = small_rapier(1, 0.3, 0.0);
    s.dem.settle_max_time = 0.3;
    let mut sim = Simulation::new(s, 1).unwrap();
    let r = sim.engine.state().radius[0];
    let z0 = sim.engine.state().pos[0].z;
    assert!(z0 > r, "it starts above the floor");
    sim.settle(&mut ()).unwrap();
    let st = sim.engine.state();
    let gap = st.pos[0].z - r;
    // the static overlap of the penetration spring is g / (2 pi f)^2 (0.25 um at 1 kHz); the
    // slop is 0.005 d
    assert!(
        gap.abs() < 0.005 * 2.0 * r,
        "centre {} m, gap {gap:e} m",
        st.pos[0].z
    );
    assert!(
        st.vel[0].norm() < 1e-3,
        "still moving at {} m/s",
        st.vel[0].norm()
    );
    // it lies inside the silo
    let rho = (st.pos[0].x.powi(2) + st.pos[0].y.powi(2)).sqrt();
    assert!(rho + r <= sim.scenario.silo.radius * 1.001);
}

#[test]
fn a_heavily_loaded_ball_rests_at_the_static_overlap_of_its_contact_spring() {
    // one grain on the floor under 50 g: its contact must hold 50 times its weight at rest,
    // overlapping by the penetration spring's static overlap g_eff / (2 pi f)^2 (m* = m against
    // a wall), and must not creep into the floor. The spring holds the load through the
    // solver's push-out velocity, g_eff / (2 zeta omega) = 0.039 m/s here: rapier's default cap
    // (6 mm/s at the length unit d) is below it, and the ball would sink on and on.
    let mut s = small_rapier(1, 0.3, 0.0);
    s.gravity = 50.0 * 9.81;
    s.dem.settle_max_time = 0.3;
    let rs = s.dem.rapier;
    let omega = 2.0 * std::f64::consts::PI * rs.contact_frequency;
    assert!(
        s.gravity / (2.0 * rs.contact_damping_ratio * omega) < rs.max_corrective_speed,
        "the test needs a load the default cap holds"
    );
    let mut sim = Simulation::new(s, 1).unwrap();
    let r = sim.engine.state().radius[0];
    sim.settle(&mut ()).unwrap();
    let z_settled = sim.engine.state().pos[0].z;
    for _ in 0..500 {
        sim.engine.step();
    }
    let st = sim.engine.state();
    let overlap = r - st.pos[0].z;
    let expected = sim.scenario.gravity / (omega * omega);
    assert!(
        (overlap - expected).abs() < 0.2 * expected,
        "overlap {overlap:e} m, the spring's {expected:e} m"
    );
    // no creep over the last 0.05 s: less than 1% of the static overlap
    assert!(
        (st.pos[0].z - z_settled).abs() < 0.01 * expected,
        "moved by {:e} m after settling",
        st.pos[0].z - z_settled
    );
}

#[test]
fn the_engine_switch_parses_and_bad_settings_name_their_field() {
    let base = Scenario::silo_mini().to_toml_string();
    assert!(
        !base.contains("engine"),
        "the default engine is not written"
    );
    let text = format!("{base}\n");
    assert!(text.contains("[dem]\n"));
    let with = |extra: &str| {
        Scenario::from_toml_str(&text.replace("[dem]\n", &format!("[dem]\n{extra}\n")))
    };
    let s = with("engine = \"rapier\"").unwrap();
    assert_eq!(s.dem.engine, EngineKind::Rapier);
    assert!(with("engine = \"bullet\"").is_err());
    // rapier's settings, as a table
    let rapier = |setting: &str| {
        let t = format!("{text}\n[dem.rapier]\n{setting}\n");
        Scenario::from_toml_str(&t)
    };
    assert_eq!(
        rapier("solver_iterations = 12")
            .unwrap()
            .dem
            .rapier
            .solver_iterations,
        12
    );
    for (setting, field) in [
        ("solver_iterations = 0", "dem.rapier.solver_iterations"),
        ("contact_frequency = -5.0", "dem.rapier.contact_frequency"),
        (
            "contact_damping_ratio = 0.0",
            "dem.rapier.contact_damping_ratio",
        ),
        ("max_speed = nan", "dem.rapier.max_speed"),
        (
            "max_corrective_speed = 0.0",
            "dem.rapier.max_corrective_speed",
        ),
        ("pgs_iterations = 0", "dem.rapier.pgs_iterations"),
    ] {
        match rapier(setting) {
            Err(ModelError::Invalid { field: f, .. }) => assert_eq!(f, field, "{setting}"),
            other => panic!("{setting}: {other:?}"),
        }
    }
    assert!(rapier("speed = 1.0").is_err(), "unknown keys are refused");
    // what rapier cannot run is refused by the DEM check, naming the field
    let mut s = small_rapier(10, 0.01, 0.01);
    s.dem.time_step = 1e-3;
    match Simulation::new(s, 1) {
        Err(DemError::Scenario(ModelError::Invalid { field, .. })) => {
            assert_eq!(field, "dem.time_step")
        }
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("a step past the speed cap ran"),
    }
}

#[test]
fn a_driven_rapier_run_resumed_from_checkpoints_is_bitwise_the_uninterrupted_one() {
    let mut s = small_rapier(200, 0.03, 0.04);
    common::all_drives(&mut s);
    let mut straight = Simulation::new(s.clone(), 1).unwrap();
    straight.run(&mut (), None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt.bin");
    let mut first = Simulation::new(s.clone(), 1).unwrap();
    // stop while the piston loads, then again mid-discharge while the gate closes
    first.run(&mut (), Some(350)).unwrap();
    assert_eq!(first.driver.phase, silo_dem::Phase::Loading);
    first.save_checkpoint(&path).unwrap();
    let mut second = Simulation::resume(&path, 2).unwrap();
    assert_eq!(second.engine.kind(), EngineKind::Rapier);
    second.run(&mut (), Some(250)).unwrap();
    assert_eq!(second.driver.phase, silo_dem::Phase::Discharging);
    assert!(second.orifice_diameter() < 0.010);
    second.save_checkpoint(&path).unwrap();
    let mut third = Simulation::resume(&path, 1).unwrap();
    third.run(&mut (), None).unwrap();
    assert_eq!(fingerprint(&third), fingerprint(&straight));
    assert_eq!(third.driver.piston, straight.driver.piston);
    // the accounts hold NaN where rapier measures nothing: compared bit for bit
    let bits = |sim: &Simulation| format!("{:?}", sim.engine.state().accounts);
    assert_eq!(bits(&third), bits(&straight));
    // grains flowed out through the closing gate (none has fallen to the removal depth yet)
    assert!(straight.engine.state().accounts.orifice_mass > 0.0);
    // a rapier checkpoint does not resume on the other engine
    let e = Simulation::resume_with(&path, 1, |s| s.dem.engine = EngineKind::SoftSphere)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("rapier"), "{e}");
}

#[test]
fn a_vibrated_silo_moves_its_walls_as_kinematic_bodies() {
    use silo_model::{Direction, Schedule, Vibration};
    let run = |amplitude: f64| {
        let mut s = small_rapier(120, 0.1, 0.05);
        s.drive.vibration = Some(Vibration {
            direction: Direction::Horizontal,
            frequency: 50.0,
            amplitude: Schedule::Constant(amplitude),
        });
        let mut sim = Simulation::new(s, 1).unwrap();
        let mut keep = Keep::default();
        sim.run(&mut keep, None).unwrap();
        (fingerprint(&sim), keep.0)
    };
    let (still, _) = run(0.0);
    let (shaken, samples) = run(1e-4);
    let moved = samples
        .iter()
        .map(|s| s.silo_offset.abs())
        .fold(0.0, f64::max);
    assert!(moved > 0.5e-4, "the silo moved by at most {moved} m");
    // the grains felt the walls move
    assert_ne!(still, shaken);
}

#[test]
fn mesh_walls_hold_and_discharge_the_grains_on_rapier() {
    use silo_dem::mesh;
    use silo_model::MeshWalls;
    let dir = tempfile::tempdir().unwrap();
    let mut s = small_rapier(150, 0.15, 0.15);
    let (rs, ro) = (s.silo.radius, 0.5 * s.silo.orifice_diameter);
    let cylinder = dir.path().join("cylinder.stl");
    mesh::cylinder(rs, 0.12, 48, 24)
        .write_stl(&cylinder)
        .unwrap();
    let bottom = dir.path().join("bottom.stl");
    mesh::annulus(0.0, &[ro, 0.5 * (ro + rs), rs, rs + 0.002], 48)
        .write_stl(&bottom)
        .unwrap();
    s.dem.mesh = Some(MeshWalls {
        cylinder: Some(cylinder),
        bottom: Some(bottom),
        ..MeshWalls::default()
    });
    let mut sim = Simulation::new(s, 1).unwrap();
    assert_eq!(sim.mesh_walls().len(), 2);
    let mut keep = Keep::default();
    sim.run(&mut keep, None).unwrap();
    assert_grains_conserved(&sim, &keep);
    // the meshes hold the grains in: none beyond the cylinder's faces, and every grain below
    // the floor is falling (none resting under it)
    let st = sim.engine.state();
    for i in (0..st.pos.len()).filter(|&i| st.alive[i]) {
        let x = st.pos[i];
        let r = (x.x * x.x + x.y * x.y).sqrt();
        assert!(r < rs, "grain {i} at r = {r} m outside the mesh cylinder");
        assert!(
            x.z > 0.0 || st.vel[i].z < -0.05,
            "grain {i} below the floor at {x:?}, not falling ({:?})",
            st.vel[i]
        );
    }
    let last = keep.0.last().unwrap();
    assert!(last.removed > 10, "only {} grains out", last.removed);
    // rapier measures no loads per triangle: no wall files
    assert!(sim.write_mesh_walls(dir.path()).unwrap().is_empty());
}

/// In the silo + falling + removed - reinserted = all grains, at every sample.
fn assert_grains_conserved(sim: &Simulation, keep: &Keep) {
    common::assert_grains_conserved(&keep.0, sim.total_grains());
}

/// Samples one grain's centre through a run: (time \[s\], x \[m\]).
#[derive(Default)]
struct Track(Vec<(f64, nalgebra::Vector3<f64>)>);

impl Observer for Track {
    fn sample(&mut self, sim: &Simulation, s: &DemSample) -> Result<(), DemError> {
        if s.phase == silo_dem::Phase::Discharging {
            self.0.push((s.t, sim.engine.state().pos[0]));
        }
        Ok(())
    }
}

#[test]
fn a_closing_gate_drags_a_grain_on_its_plate_at_two_sevenths_of_its_rim_speed_on_both_engines() {
    // one grain on the orifice plate, away from the rim, while the iris closes: the plate's
    // material moves inwards at half the diameter's rate, and a ball it carries by friction
    // alone rolls without slipping, its centre at 2/7 of the surface's speed (the friction
    // impulse J changes the contact point's velocity by J/m + r^2 J/I = 7 J / (2 m))
    use silo_model::{Gate, Schedule};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("one.csv");
    std::fs::write(&path, "id,x,y,z,d\n1,0.006,0,0.00102,0.002\n").unwrap();
    let rate = -0.04; // d D_o / dt [m/s]
    let run = |engine: EngineKind| {
        let mut s = common::small(1, 0.05, 0.06);
        s.silo.radius = 0.010;
        s.silo.orifice_diameter = 0.006;
        s.dem.particle_file = Some(path.clone());
        s.dem.sample_interval = 0.002;
        s.drive.gate = Some(Gate {
            diameter: Schedule::Points(vec![[0.0, 0.006], [0.1, 0.006 + 0.1 * rate]]),
        });
        if engine == EngineKind::Rapier {
            s.dem.engine = engine;
            s.dem.time_step = 1e-4;
        }
        let mut sim = Simulation::new(s, 1).unwrap();
        let mut track = Track::default();
        sim.run(&mut track, None).unwrap();
        track.0
    };
    for engine in [EngineKind::SoftSphere, EngineKind::Rapier] {
        let t = run(engine);
        // after the first 20 ms (the contact takes up the rim's motion), the mean velocity
        let (t0, x0) = t[t.len() / 3];
        let (t1, x1) = *t.last().unwrap();
        let v = (x1 - x0) / (t1 - t0);
        let expected = 2.0 / 7.0 * 0.5 * rate;
        assert!(
            (v.x / expected - 1.0).abs() < 0.1,
            "{engine:?}: radial velocity {} m/s, expected {expected} m/s",
            v.x
        );
        // it moves along the radius only, and stays on the plate
        assert!(v.y.abs() < 1e-3 * expected.abs(), "{engine:?}: {v:?}");
        assert!((x1.z - 0.001).abs() < 2e-5, "{engine:?}: z = {}", x1.z);
    }
}

#[test]
fn a_gate_throttles_and_stops_the_flow_on_rapier() {
    use silo_model::{Gate, Schedule};
    let run = |gate: Schedule| {
        let mut s = small_rapier(250, 0.15, 0.2);
        s.silo.radius = 0.008;
        s.silo.orifice_diameter = 0.008;
        s.drive.gate = Some(Gate { diameter: gate });
        let mut sim = Simulation::new(s, 1).unwrap();
        let mut keep = Keep::default();
        sim.run(&mut keep, None).unwrap();
        assert_grains_conserved(&sim, &keep);
        (sim, keep.0)
    };
    let (_, open) = run(Schedule::Constant(0.008));
    // closed from 8 mm to nothing over 40 ms, from 0.04 s
    let (sim, closing) = run(Schedule::Points(vec![[0.04, 0.008], [0.08, 0.0]]));
    let discharging = |k: &[DemSample]| -> Vec<DemSample> {
        k.iter()
            .filter(|x| x.phase == silo_dem::Phase::Discharging)
            .copied()
            .collect()
    };
    let (open, closing) = (discharging(&open), discharging(&closing));
    let at = |k: &[DemSample], t: f64| *k.iter().find(|x| x.t >= t - 1e-9).unwrap();
    // the same flow until the gate starts to close (the same packing, the same walls)
    assert_eq!(at(&open, 0.03).mass_out, at(&closing, 0.03).mass_out);
    // the aperture follows the schedule
    assert!((at(&closing, 0.06).orifice_diameter - 0.004).abs() < 1e-4);
    assert_eq!(at(&closing, 0.1).orifice_diameter, 0.0);
    // closed, it holds the column: nothing more crosses the plate once the grains below it
    // have fallen out (0.06 s after closing is ample for a fall of the removal depth)
    let (a, b) = (at(&closing, 0.14), *closing.last().unwrap());
    assert_eq!(a.removed, b.removed, "grains still leave a closed silo");
    assert!(
        b.in_silo > 100,
        "the closed gate holds {} grains",
        b.in_silo
    );
    let st = sim.engine.state();
    for i in (0..st.pos.len()).filter(|&i| st.alive[i]) {
        assert!(
            st.pos[i].z > 0.0 || st.vel[i].z < -0.05,
            "grain {i} rests below the closed gate at {:?}",
            st.pos[i]
        );
    }
    // and the open silo went on flowing
    let open_last = open.last().unwrap();
    assert!(
        open_last.removed > b.removed + 10,
        "open {} against closed {}",
        open_last.removed,
        b.removed
    );
}

#[test]
fn piston_work_is_the_integral_of_its_force_and_it_carries_its_load_on_rapier() {
    use silo_model::{Piston, Schedule};
    let mut s = small_rapier(250, 0.15, 0.08);
    let a_s = s.silo.section_area();
    s.drive.piston = Some(Piston::Force {
        pressure: Schedule::Points(vec![[0.0, 200.0], [0.04, 400.0]]),
        mass: 0.002,
        preload_time: 0.03,
    });
    s.dem.sample_interval = s.dem.time_step;
    let mut sim = Simulation::new(s, 1).unwrap();
    let mut keep = Keep::default();
    sim.run(&mut keep, None).unwrap();
    assert_grains_conserved(&sim, &keep);
    common::assert_piston_work_is_its_force_integral(&keep.0, 400.0);
    // on the column at rest (the last 5 ms of the preload, the shutter closed, after the
    // piston has pressed the packing 0.7 mm together) it carries its load: the grains' force
    // on it is sigma_0 A_s, and it no longer moves
    let rest: Vec<&DemSample> = keep
        .0
        .iter()
        .filter(|x| x.phase == silo_dem::Phase::Loading && x.t > -0.005)
        .collect();
    assert!(rest.len() > 40);
    let mean_f: f64 = rest.iter().map(|x| x.piston_force).sum::<f64>() / rest.len() as f64;
    let load = 200.0 * a_s;
    assert!(
        (mean_f / load - 1.0).abs() < 0.05,
        "force {mean_f} N against the load {load} N"
    );
    let creep = rest[0].piston_z - rest.last().unwrap().piston_z;
    assert!(
        creep.abs() < 2e-5,
        "the loaded piston moved {creep} m in 5 ms"
    );
    // and the piston's force is flagged as the impulse-based figure it is
    assert!(
        sim.caveats()
            .iter()
            .any(|c| c.quality == Quality::Unreliable && c.columns.contains(&"piston_force [N]"))
    );
}
