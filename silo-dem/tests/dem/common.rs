//! Small DEM systems shared by the integration tests.

use silo_dem::contact::{HertzMindlin, Material};
use silo_dem::engine::Law;
use silo_model::Scenario;

/// Hertz-Mindlin with the silo-mini material (E = 5 MPa, nu = 0.3, e = 0.5) and friction 0.5.
pub fn hertz() -> Law {
    Law::Hertz(
        HertzMindlin::new(&Material {
            youngs_modulus: 5e6,
            poisson_ratio: 0.3,
            restitution: 0.5,
            friction: 0.5,
        })
        .unwrap(),
    )
}

/// A small silo: R_s = 6 mm, D_o = 10 mm (5 grains), `n` grains of 2 mm inserted on the seeded
/// lattice; the silo-mini material; short phases.
pub fn small(n: usize, settle: f64, discharge: f64) -> Scenario {
    let mut s = Scenario::silo_mini();
    s.name = "small".into();
    s.silo.radius = 0.006;
    s.silo.orifice_diameter = 0.010;
    s.dem.grains = Some(n);
    s.dem.settle_time = settle;
    s.dem.settle_max_time = settle.max(s.dem.settle_max_time);
    s.dem.discharge_time = discharge;
    s.dem.sample_interval = 0.005;
    s
}

/// The discharge samples of a piston run: the piston's work over them equals the integral of
/// F dz it reports (trapezoids over every step, to 1%), it pushed the column down, and its
/// servo ended at `final_surcharge` \[Pa\]. Returns the samples.
pub fn assert_piston_work_is_its_force_integral(
    samples: &[silo_dem::DemSample],
    final_surcharge: f64,
) -> Vec<&silo_dem::DemSample> {
    let d: Vec<&silo_dem::DemSample> = samples
        .iter()
        .filter(|x| x.phase == silo_dem::Phase::Discharging)
        .collect();
    assert!(d.len() > 700, "{} samples", d.len());
    let mut integral = 0.0;
    for w in d.windows(2) {
        // work on the grains: minus the grains' force on the piston times its displacement
        integral -= 0.5 * (w[0].piston_force + w[1].piston_force) * (w[1].piston_z - w[0].piston_z);
    }
    let last = d.last().unwrap();
    let work = last.budget.piston - d[0].budget.piston;
    assert!(work > 0.0, "the piston pushes the column down: {work}");
    assert!(
        (integral / work - 1.0).abs() < 0.01,
        "integral of F dz {integral:e} J, work {work:e} J"
    );
    assert!(last.piston_z < d[0].piston_z);
    assert!((last.surcharge - final_surcharge).abs() < 1e-9);
    d
}

/// Every drive at once, for the checkpoint tests: a force piston (100 to 300 Pa over the
/// discharge, 10 ms preload), a horizontal vibration ramped to 0.2 mm at 50 Hz, and a gate
/// closing from 10 to 8 mm between 0.01 and 0.03 s.
pub fn all_drives(s: &mut Scenario) {
    use silo_model::drive::{Direction, Gate, Piston, Schedule, Vibration};
    s.drive.piston = Some(Piston::Force {
        pressure: Schedule::Points(vec![[0.0, 100.0], [0.04, 300.0]]),
        mass: 0.002,
        preload_time: 0.01,
    });
    s.drive.vibration = Some(Vibration {
        direction: Direction::Horizontal,
        frequency: 50.0,
        amplitude: Schedule::Points(vec![[0.0, 0.0], [0.02, 2e-4]]),
    });
    s.drive.gate = Some(Gate {
        diameter: Schedule::Points(vec![[0.0, 0.010], [0.01, 0.010], [0.03, 0.008]]),
    });
}

/// In the silo + falling + removed - re-inserted = the `total` grains of the start, at every
/// sample.
pub fn assert_grains_conserved(samples: &[silo_dem::DemSample], total: usize) {
    for smp in samples {
        assert_eq!(
            smp.in_silo as u64 + smp.falling as u64 + smp.removed - smp.reinserted,
            total as u64,
            "grain count at t = {}",
            smp.t
        );
    }
}

/// Keeps every sample.
#[derive(Default)]
pub struct Keep(pub Vec<silo_dem::DemSample>);

impl silo_dem::Observer for Keep {
    fn sample(
        &mut self,
        _sim: &silo_dem::Simulation,
        s: &silo_dem::DemSample,
    ) -> Result<(), silo_dem::DemError> {
        self.0.push(*s);
        Ok(())
    }
}

/// The bit patterns of every grain's position, velocity and angular velocity.
pub fn fingerprint(sim: &silo_dem::Simulation) -> Vec<u64> {
    let st = sim.engine.state();
    let mut v = Vec::new();
    for i in 0..st.pos.len() {
        for x in st.pos[i]
            .iter()
            .chain(st.vel[i].iter())
            .chain(st.omega[i].iter())
        {
            v.push(x.to_bits());
        }
    }
    v
}

/// The last sample of a small discharge: more than 20 grains out, gravity did work, both
/// dissipation channels took some, and the energy budget closes to 1% of the gravity work.
pub fn assert_discharged_with_closed_budget(last: &silo_dem::DemSample) {
    assert!(
        last.removed > 20,
        "the silo must discharge: {} out",
        last.removed
    );
    let b = &last.budget;
    assert!(b.gravity > 0.0 && b.dissipated_normal > 0.0 && b.dissipated_tangential > 0.0);
    assert!(
        b.residual().abs() < 0.01 * b.gravity,
        "budget residual {:e} J of W_g = {:e} J: {b:?}",
        b.residual(),
        b.gravity
    );
}
