//! The drives in the DEM: the piston's work is the integral of the force it reports over its
//! travel, the energy budget closes with the work the moving walls do, a zero amplitude is the
//! undriven run bit for bit, a loaded packing at rest stands on the walls with its weight and
//! its load, a silo shaken below Gamma = 1 with its orifice shut keeps its
//! packing at rest on the bottom (and one shaken above does not), and a gate's aperture follows
//! its schedule and throttles the flow.

use crate::common::{self, Keep};

use silo_dem::{DemSample, InputBounds, Phase, RunStatus, Simulation};
use silo_model::Scenario;
use silo_model::drive::{Direction, Gate, Piston, Schedule, Vibration};
use silo_model::ode::jacobian::Input;

fn run(s: Scenario) -> (Simulation, Keep) {
    let mut sim = Simulation::new(s, 1).unwrap();
    let mut keep = Keep::default();
    sim.run(&mut keep, None).unwrap();
    (sim, keep)
}

fn omega() -> f64 {
    std::f64::consts::TAU * 50.0
}

#[test]
fn piston_work_is_the_integral_of_its_force_over_its_travel() {
    let mut s = common::small(250, 0.1, 0.08);
    let a_s = s.silo.section_area();
    s.drive.piston = Some(Piston::Force {
        pressure: Schedule::Points(vec![[0.0, 200.0], [0.04, 400.0]]),
        mass: 0.002,
        preload_time: 0.03,
    });
    s.dem.sample_interval = s.dem.time_step; // every step: the trapezoid is then exact enough
    let (_sim, keep) = run(s);
    let d = common::assert_piston_work_is_its_force_integral(&keep.0, 400.0);
    let last = d.last().unwrap();
    // the servo's surcharge followed the schedule from its start
    assert!((d[0].surcharge - 200.0).abs() < 1.0);
    // on average the grains carry the load: the piston's force is near sigma_0 A_s
    let mean_f: f64 = d.iter().map(|x| x.piston_force).sum::<f64>() / d.len() as f64;
    let mean_load: f64 = d.iter().map(|x| x.surcharge * a_s).sum::<f64>() / d.len() as f64;
    assert!(
        (mean_f / mean_load - 1.0).abs() < 0.1,
        "{mean_f} vs {mean_load}"
    );
    // and the budget, with the piston's work, closes
    let b = &last.budget;
    assert!(
        b.residual().abs() < 0.01 * (b.gravity + b.piston),
        "residual {:e} of {:e}: {b:?}",
        b.residual(),
        b.gravity + b.piston
    );
}

fn vibrated(n: usize, amplitude: Schedule, direction: Direction, discharge: f64) -> Scenario {
    let mut s = common::small(n, 0.1, discharge);
    s.drive.vibration = Some(Vibration {
        direction,
        frequency: 50.0,
        amplitude,
    });
    s
}

#[test]
fn zero_amplitude_is_the_undriven_run_bit_for_bit() {
    let free = common::small(150, 0.1, 0.05);
    let still = vibrated(150, Schedule::Constant(0.0), Direction::Vertical, 0.05);
    let (a, ka) = run(free);
    let (b, kb) = run(still);
    assert_eq!(ka.0.len(), kb.0.len());
    assert_eq!(a.engine.state().pos, b.engine.state().pos);
    assert_eq!(a.engine.state().vel, b.engine.state().vel);
    assert!(ka.0.last().unwrap().removed > 0);
}

#[test]
fn vibrated_discharge_closes_its_budget_with_the_walls_work() {
    for dir in [Direction::Vertical, Direction::Horizontal] {
        let amp = 2.0 * 9.81 / omega().powi(2); // Gamma = 2
        let s = vibrated(
            200,
            Schedule::Points(vec![[0.0, 0.0], [0.02, amp]]),
            dir,
            0.1,
        );
        let (_sim, keep) = run(s);
        let last = keep.0.last().unwrap();
        let b = &last.budget;
        assert!(
            b.walls.abs() > 1e-4 * b.gravity,
            "{dir:?}: the walls must work: {b:?}"
        );
        let scale = b.gravity + b.walls.abs();
        assert!(
            b.residual().abs() < 0.01 * scale,
            "{dir:?}: residual {:e} of {scale:e}: {b:?}",
            b.residual()
        );
        // the walls moved as prescribed
        let peak = keep
            .0
            .iter()
            .map(|x| x.silo_offset.abs())
            .fold(0.0, f64::max);
        assert!(
            (peak / amp - 1.0).abs() < 0.05,
            "{dir:?}: peak {peak} vs {amp}"
        );
    }
}

/// RMS speed of the grains relative to the shaking silo, over the last half of a vibration
/// with the orifice shut (a gate of zero diameter).
fn relative_motion(gamma: f64) -> (f64, f64) {
    let amp = gamma * 9.81 / omega().powi(2);
    let ramp = Schedule::Points(vec![[0.0, 0.0], [0.02, amp]]);
    let mut s = vibrated(200, ramp, Direction::Vertical, 0.1);
    s.drive.gate = Some(Gate {
        diameter: Schedule::Constant(0.0),
    });
    s.dem.sample_interval = 0.001;
    let mut sim = Simulation::new(s, 1).unwrap();
    let mut keep = Keep::default();
    while sim.driver.phase.before_discharge() {
        sim.step_once(&mut keep).unwrap();
    }
    let h0 = sim.column_height();
    let mut sum = 0.0;
    let mut count = 0usize;
    while sim.driver.phase != Phase::Done {
        sim.step_once(&mut ()).unwrap();
        if sim.time() > 0.05 && sim.engine.state().step % 50 == 0 {
            let st = sim.engine.state();
            let u = st.wall_motion[0].velocity;
            for i in 0..st.pos.len() {
                if st.alive[i] {
                    sum += (st.vel[i] - u).norm_squared();
                    count += 1;
                }
            }
        }
    }
    assert_eq!(
        sim.grains_in_simulation(),
        sim.total_grains(),
        "the orifice is shut"
    );
    let rms = (sum / count as f64).sqrt();
    let dh = (sim.column_height() - h0).abs();
    (rms / (amp * omega()), dh)
}

#[test]
fn shaken_below_gamma_one_the_packing_rests_on_the_bottom() {
    let d = 0.002;
    let (gentle, dh) = relative_motion(0.5);
    let (strong, dh3) = relative_motion(3.0);
    // at Gamma = 0.5 the grains follow the silo up to the soft contacts' elastic breathing
    // (E = 5 MPa: measured 0.13 A w RMS), and the column keeps its height in the silo
    assert!(
        gentle < 0.2,
        "RMS relative speed {gentle} of A w at Gamma = 0.5"
    );
    assert!(
        dh < 0.025 * d,
        "the column moved by {dh} m relative to the silo"
    );
    // at Gamma = 3 the packing leaves the bottom every period and dilates
    assert!(
        strong > 4.0 * gentle,
        "Gamma = 3: {strong} (Gamma = 0.5: {gentle})"
    );
    assert!(
        dh3 > 10.0 * dh,
        "Gamma = 3 moved the column by {dh3} m (0.5: {dh} m)"
    );
}

#[test]
fn gate_aperture_follows_its_schedule_and_throttles_the_flow() {
    let mut s = common::small(300, 0.12, 0.2);
    s.drive.gate = Some(Gate {
        diameter: Schedule::Points(vec![[0.0, 0.010], [0.08, 0.010], [0.09, 0.006]]),
    });
    let (_sim, keep) = run(s);
    let d: Vec<&DemSample> = keep
        .0
        .iter()
        .filter(|x| x.phase == Phase::Discharging)
        .collect();
    for x in &d {
        let expected = if x.t <= 0.08 {
            0.010
        } else if x.t >= 0.09 {
            0.006
        } else {
            0.010 - 0.004 * (x.t - 0.08) / 0.01
        };
        assert!(
            (x.orifice_diameter - expected).abs() < 1e-9,
            "t = {}: {}",
            x.t,
            x.orifice_diameter
        );
    }
    let at = |t: f64| d.iter().find(|x| (x.t - t).abs() < 1e-6).unwrap().mass_out;
    let q_open = (at(0.075) - at(0.025)) / 0.05;
    let q_shut = (at(0.2) - at(0.15)) / 0.05;
    assert!(q_open > 0.0);
    assert!(
        q_shut < 0.6 * q_open,
        "open {q_open} kg/s, throttled {q_shut} kg/s"
    );
    // the budget, with the rim's work, closes
    let b = &d.last().unwrap().budget;
    assert!(b.residual().abs() < 0.01 * b.gravity, "{b:?}");
}

#[test]
fn drives_too_fast_for_the_time_step_are_refused() {
    let mut s = common::small(50, 0.01, 0.01);
    s.drive.gate = Some(Gate {
        diameter: Schedule::Points(vec![[0.0, 0.010], [1e-4, 0.006]]),
    });
    let e = Simulation::new(s, 1).err().unwrap().to_string();
    assert!(
        e.contains("drive.gate.diameter") && e.contains("faster than the DEM allows"),
        "{e}"
    );
    let mut s = common::small(50, 0.01, 0.01);
    s.drive.vibration = Some(Vibration {
        direction: Direction::Vertical,
        frequency: 20000.0,
        amplitude: Schedule::Constant(1e-6),
    });
    let e = Simulation::new(s, 1).err().unwrap().to_string();
    assert!(e.contains("drive.vibration.frequency"), "{e}");
}

#[test]
fn a_driven_run_resumed_from_checkpoints_is_bitwise_the_uninterrupted_one() {
    let mut s = common::small(200, 0.03, 0.04);
    common::all_drives(&mut s);
    let (straight, _) = run(s.clone());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ckpt.bin");
    let mut first = Simulation::new(s, 1).unwrap();
    // stop while the piston loads, then again mid-discharge while the gate closes
    first.run(&mut (), Some(3_500)).unwrap();
    assert_eq!(first.driver.phase, Phase::Loading);
    first.save_checkpoint(&path).unwrap();
    let mut second = Simulation::resume(&path, 2).unwrap();
    second.run(&mut (), Some(2_000)).unwrap();
    assert_eq!(second.driver.phase, Phase::Discharging);
    second.save_checkpoint(&path).unwrap();
    let mut third = Simulation::resume(&path, 1).unwrap();
    third.run(&mut (), None).unwrap();
    assert_eq!(third.engine.state().pos, straight.engine.state().pos);
    assert_eq!(third.engine.state().vel, straight.engine.state().vel);
    assert_eq!(third.driver.piston, straight.driver.piston);
    assert_eq!(
        third.engine.state().accounts,
        straight.engine.state().accounts
    );
}

/// An undriven run on a piston run's time line (`Simulation::rest`): a settled packing rests
/// with the shutter shut, keeps every grain in the silo and its height, and the discharge that
/// follows still starts its clock at the opening. A rest before settling is done, or of a
/// negative or non-finite time, is refused, naming what is wrong.
#[test]
fn a_settled_packing_rests_with_the_shutter_shut_and_its_clock_starts_at_the_opening() {
    let mut sim = Simulation::new(common::small(150, 0.1, 0.05), 1).unwrap();
    let err = sim.rest(0.01).unwrap_err().to_string();
    assert!(err.contains("`settle`"), "{err}");
    sim.settle(&mut ()).unwrap();
    let (mass, height) = (sim.mass_in_silo(), sim.column_height());
    for bad in [-0.01, f64::NAN] {
        let err = sim.rest(bad).unwrap_err().to_string();
        assert!(err.contains("rest time"), "{err}");
    }
    let step = sim.engine.state().step;
    sim.rest(0.01).unwrap();
    let dt = sim.engine.dt();
    assert_eq!(sim.engine.state().step - step, (0.01 / dt).round() as u64);
    assert_eq!(sim.driver.phase, Phase::Settled);
    assert_eq!(sim.mass_in_silo(), mass, "the shutter kept every grain in");
    assert!(
        (sim.column_height() / height - 1.0).abs() < 1e-3,
        "a settled packing stays put: {height} -> {}",
        sim.column_height()
    );
    let mut keep = Keep::default();
    sim.run(&mut keep, None).unwrap();
    let first = keep
        .0
        .iter()
        .find(|s| s.phase == Phase::Discharging)
        .unwrap();
    assert!(
        (first.t - 0.005).abs() < 1e-9,
        "first sample at {}",
        first.t
    );
    assert!(keep.0.last().unwrap().removed > 0);
}

/// A packing loaded by the piston and at rest (the preload, the orifice still shut) is in
/// equilibrium: the bottom, the shutter and the side wall push up on the grains with their
/// weight plus the piston's push (to 1%; measured 0.2%), the piston pushes with its servo's
/// load (to 5%), and the side wall carries part of the whole (Janssen's screening: with wall
/// friction the bottom does not take all of it; measured 27%).
#[test]
fn a_loaded_packing_at_rest_stands_on_the_walls_with_its_weight_and_its_load() {
    use silo_dem::sim::{WALL_BOTTOM, WALL_CYLINDER, WALL_PISTON, WALL_SHUTTER};
    let mut s = common::small(250, 0.1, 0.01);
    let (a_s, g) = (s.silo.section_area(), s.gravity);
    let sigma_0 = 300.0;
    s.drive.piston = Some(Piston::Force {
        pressure: Schedule::Constant(sigma_0),
        mass: 0.002,
        preload_time: 0.06,
    });
    let mut sim = Simulation::new(s, 1).unwrap();
    sim.settle(&mut ()).unwrap();
    let weight = sim.mass_in_silo() * g;
    // the means over the last 30 ms of the preload
    let (mut support, mut side, mut piston, mut n) = (0.0, 0.0, 0.0, 0);
    while sim.driver.phase.before_discharge() {
        sim.step_once(&mut ()).unwrap();
        if sim.driver.phase == Phase::Loading && sim.time() > -0.03 {
            let f = &sim.engine.state().contact.walls.force;
            support += f[WALL_BOTTOM].z + f[WALL_SHUTTER].z + f[WALL_CYLINDER].z;
            side += f[WALL_CYLINDER].z;
            piston += -f[WALL_PISTON].z;
            n += 1;
        }
    }
    assert!(n > 100, "{n} steps of the preload measured");
    let (support, side, piston) = (support / n as f64, side / n as f64, piston / n as f64);
    let load = sigma_0 * a_s;
    assert!(
        (piston / load - 1.0).abs() < 0.05,
        "the piston presses with {piston} N, its servo's load is {load} N"
    );
    assert!(
        (support / (weight + piston) - 1.0).abs() < 0.01,
        "the walls hold {support} N up against a weight of {weight} N and a load of {piston} N"
    );
    assert!(
        side > 0.1 * (weight + piston) && side < 0.9 * (weight + piston),
        "the side wall carries {side} N of {} N",
        weight + piston
    );
}

/// A small run with a gate held at the silo's orifice.
fn gated() -> Scenario {
    let mut s = common::small(400, 0.02, 0.04);
    s.drive.gate = Some(Gate {
        diameter: Schedule::Constant(s.silo.orifice_diameter),
    });
    s
}

#[test]
fn inputs_set_during_the_run_are_the_schedule_rewritten_then_bit_for_bit() {
    let bounds = InputBounds {
        orifice_diameter: Some([0.004, 0.011]),
        ..InputBounds::default()
    };
    let mut set = Simulation::new(gated(), 1).unwrap();
    assert_eq!(set.run_until(0.01).unwrap(), RunStatus::Stopped);
    set.set_input_bounds(bounds).unwrap();
    let before = set.inputs();
    assert_eq!(before.orifice_diameter, 0.010);
    let t0 = set.time();
    set.set_inputs_over(
        Input {
            orifice_diameter: 0.008,
            ..before
        },
        0.01,
    )
    .unwrap();
    assert_eq!(set.inputs().orifice_diameter, 0.008);
    set.run_until(f64::INFINITY).unwrap();
    // the same ramp written into the scenario's schedule at t0 (as a control plant did)
    let mut written = Simulation::new(gated(), 1).unwrap();
    written.run_until(0.01).unwrap();
    assert_eq!(written.time(), t0);
    written.scenario.drive.gate = Some(Gate {
        diameter: Schedule::Points(vec![[t0, 0.010], [t0 + 0.01, 0.008]]),
    });
    written.run(&mut (), None).unwrap();
    assert!(common::fingerprint(&set) == common::fingerprint(&written));
    assert_eq!(set.orifice_diameter(), 0.008);
}

#[test]
fn inputs_outside_their_bounds_or_without_a_drive_are_refused_by_name() {
    let mut sim = Simulation::new(gated(), 1).unwrap();
    let u = sim.inputs();
    // no bounds yet
    assert!(sim.set_inputs(u).is_err());
    // bounds for a drive the scenario lacks
    let e = sim
        .set_input_bounds(InputBounds {
            surcharge: Some([0.0, 100.0]),
            ..InputBounds::default()
        })
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("input.surcharge") && e.contains("no force-controlled piston"),
        "{e}"
    );
    sim.set_input_bounds(InputBounds {
        orifice_diameter: Some([0.004, 0.011]),
        ..InputBounds::default()
    })
    .unwrap();
    let refused = |sim: &mut Simulation, u: Input, field: &str, value: &str| {
        let before = sim.inputs();
        let e = sim.set_inputs(u).unwrap_err().to_string();
        assert!(e.contains(field) && e.contains(value), "{e}");
        assert_eq!(sim.inputs(), before);
    };
    let d = u.orifice_diameter;
    refused(
        &mut sim,
        Input {
            orifice_diameter: 0.012,
            ..u
        },
        "input.orifice_diameter",
        "0.012",
    );
    refused(
        &mut sim,
        Input {
            orifice_diameter: f64::NAN,
            ..u
        },
        "input.orifice_diameter",
        "NaN",
    );
    refused(
        &mut sim,
        Input {
            surcharge: 50.0,
            ..u
        },
        "input.surcharge",
        "50",
    );
    refused(
        &mut sim,
        Input {
            amplitude: 1e-4,
            ..u
        },
        "input.amplitude",
        "0.0001",
    );
    // a step the rim cannot follow in one time step
    refused(
        &mut sim,
        Input {
            orifice_diameter: 0.005,
            ..u
        },
        "input.orifice_diameter",
        "cannot follow",
    );
    assert_eq!(sim.inputs().orifice_diameter, d);
    // a small step is taken from the next step on
    let small = d - 1e-6;
    sim.set_inputs(Input {
        orifice_diameter: small,
        ..u
    })
    .unwrap();
    assert_eq!(sim.inputs().orifice_diameter, small);
    sim.run_until(0.001).unwrap();
    assert_eq!(sim.orifice_diameter(), small);
}
