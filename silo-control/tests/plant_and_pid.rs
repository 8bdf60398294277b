//! The ODE plant (its integration against the model's own solver, its load cell, its
//! violation count) and the PID tuning search.

use silo_control::pid::{TuningSpace, tune};
use silo_control::{Actuator, Actuators, Input, LoadCell, OdePlant, Plant, Sensor};
use silo_model::drive::Gate;
use silo_model::{FlowModel, Scenario, Schedule};

#[test]
fn ode_plant_follows_the_models_own_solution() {
    // a gate held at 12 mm: the plant's RK4 on sqrt(M) (8 steps a sample) against Dopri5
    let mut s = Scenario::silo_mini();
    s.drive.gate = Some(Gate {
        diameter: Schedule::Constant(0.012),
    });
    let model = FlowModel::new(&s).unwrap();
    let solution = model.solve(s.model.form, &s.solver).unwrap();
    let actuators = Actuators::default().resolve(&model).unwrap();
    let u = Input {
        surcharge: 0.0,
        amplitude: 0.0,
        orifice_diameter: 0.012,
    };
    let mut plant = OdePlant::new(model.clone(), actuators, Sensor::default(), u).unwrap();
    let dt = 0.02;
    let mut worst: f64 = 0.0;
    for k in 1..=60 {
        plant.apply(u);
        let y = plant.advance(dt).unwrap();
        let t = k as f64 * dt;
        let exact = solution
            .samples
            .iter()
            .find(|p| (p.t - t).abs() < 1e-9)
            .unwrap();
        worst = worst.max((plant.mass() - exact.mass).abs() / model.initial_mass);
        assert_eq!(y.mass, plant.mass());
    }
    assert!(worst < 1e-7, "largest relative mass error {worst}");
}

#[test]
fn ode_plant_applies_what_it_is_given_and_counts_violations() {
    let model = FlowModel::new(&Scenario::silo_mini()).unwrap();
    let actuators = Actuators {
        gate: Some(Actuator::active(0.008, 0.020, 0.02, 0.015)),
        ..Actuators::default()
    }
    .resolve(&model)
    .unwrap();
    let rest = actuators.rest_input();
    let mut plant = OdePlant::new(model.clone(), actuators, Sensor::default(), rest).unwrap();
    // a jump of 10 mm in one sample (rate 20 mm/s allows 0.4 mm) beyond the bound of 20 mm
    let wide = Input {
        orifice_diameter: 0.025,
        ..rest
    };
    plant.apply(wide);
    plant.advance(0.02).unwrap();
    let v = plant.violations();
    assert_eq!((v.bounds, v.rate), (1, 1));
    // nothing was clamped: the plant ran the 25 mm gate
    let expected = model.free_flow_under(
        model.initial_mass,
        &wide.actuation(&model.vibration_axis(), 0.0),
    );
    let truth = plant.truth().unwrap();
    assert!((truth.interval_flow / expected - 1.0).abs() < 1e-6);
    // a feasible move is not counted; an inactive actuator moved is
    plant.apply(Input {
        orifice_diameter: 0.0196,
        ..rest
    });
    plant.advance(0.02).unwrap();
    assert_eq!(plant.violations().total(), 3, "{:?}", plant.violations());
    plant.apply(Input {
        orifice_diameter: 0.0196,
        surcharge: 1.0,
        ..rest
    });
    plant.advance(0.02).unwrap();
    assert_eq!(plant.violations().total(), 5);
}

#[test]
fn load_cell_noise_resolution_delay_and_scale() {
    let model = FlowModel::new(&Scenario::silo_mini()).unwrap();
    let actuators = Actuators::default().resolve(&model).unwrap();
    let u = actuators.rest_input();
    let sensor = Sensor {
        load_cell: LoadCell::Scale,
        noise_std: 1e-5,
        resolution: 1e-4,
        delay: 2,
        seed: 11,
    };
    let run = |sensor: Sensor| {
        let mut p = OdePlant::new(model.clone(), actuators, sensor, u).unwrap();
        let mut readings = vec![p.read().unwrap().mass];
        let mut truth = vec![0.0];
        for _ in 0..10 {
            p.apply(u);
            readings.push(p.advance(0.02).unwrap().mass);
            truth.push(model.initial_mass - p.mass());
        }
        (readings, truth)
    };
    let (a, truth) = run(sensor.clone());
    let (b, _) = run(sensor.clone());
    // seeded: the same readings twice
    assert_eq!(a, b);
    for (k, y) in a.iter().enumerate() {
        // every reading is a multiple of the resolution
        assert!(((y / 1e-4).round() * 1e-4 - y).abs() < 1e-15);
        // delayed by two samples: the scale read 0 before the opening
        let delayed = if k >= 2 { truth[k - 2] } else { 0.0 };
        assert!(
            (y - delayed).abs() <= 0.5e-4 + 5.0 * 1e-5,
            "sample {k}: {y} vs {delayed}"
        );
    }
    // another seed, other readings
    let (c, _) = run(Sensor { seed: 12, ..sensor });
    assert_ne!(a, c);
}

#[test]
fn tuning_search_finds_the_minimum_of_a_known_cost() {
    // a smooth bowl in log-gains with its minimum inside the space, off the grid
    let space = TuningSpace {
        kp: [0.01, 100.0],
        ti: [0.001, 10.0],
        td: [1e-4, 1.0],
        grid: 4,
        evaluations: 300,
    };
    let (kp, ti, td) = (0.37_f64, 0.042_f64, 0.0063_f64);
    let result = tune(&space, |g| {
        (g.kp.ln() - kp.ln()).powi(2)
            + 2.0 * (g.ti.ln() - ti.ln()).powi(2)
            + 0.5 * (g.td.ln() - td.ln()).powi(2)
    });
    assert!(result.cost < 1e-8, "cost {}", result.cost);
    assert!((result.gains.kp / kp - 1.0).abs() < 1e-3);
    assert!((result.gains.ti / ti - 1.0).abs() < 1e-3);
    assert!((result.gains.td / td - 1.0).abs() < 1e-3);
    assert!(result.cost <= result.grid_cost);
    // an infinite cost (a run that violates a constraint) is never chosen
    let result = tune(&space, |g| if g.kp > 1.0 { f64::INFINITY } else { -g.kp });
    assert!(result.gains.kp <= 1.0 && result.cost.is_finite());
}
