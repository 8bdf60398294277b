//! One MPC sample at N = 40: linearisation along the shifted plan and the clarabel QP, for the
//! gate alone and for gate, surcharge and vibration together, with and without move
//! blocking. The estimate alternates between two masses so that every QP is solved afresh.
//!
//! `cargo bench -p silo-control --bench mpc_step`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use silo_control::{Actuator, Actuators, Estimate, FlowCorrection, MoveBlocking, Mpc, MpcConfig};
use silo_model::{FlowModel, Scenario};

fn estimate(mass: f64) -> Estimate {
    Estimate {
        mass,
        flow: 0.0,
        disturbance: 0.1,
        correction: FlowCorrection {
            gain: 1.1,
            bias: 0.0,
        },
        mass_std: 0.0,
        flow_std: 0.0,
    }
}

fn bench(c: &mut Criterion) {
    let mut scenario = Scenario::silo_mini();
    scenario.fill.height = 0.05;
    let model = FlowModel::new(&scenario).unwrap();
    let q0 = model.quasi_static_flow(model.initial_mass);
    let gate = Actuator::active(0.008, 0.020, 0.02, 0.015).move_weight(0.5);
    let cases = [
        (
            "gate",
            Actuators {
                gate: Some(gate.clone()),
                ..Actuators::default()
            },
        ),
        (
            "gate_surcharge_amplitude",
            Actuators {
                gate: Some(gate.clone()),
                surcharge: Some(Actuator::active(0.0, 500.0, 1000.0, 0.0).use_weight(0.05)),
                amplitude: Some(Actuator::active(0.0, 2e-4, 2e-3, 0.0).use_weight(0.2)),
            },
        ),
    ];
    for (name, actuators) in cases {
        let set = actuators.resolve(&model).unwrap();
        for (blocking, label) in [
            (MoveBlocking::default(), "blocked"),
            (MoveBlocking::None, "free"),
        ] {
            let config = MpcConfig {
                horizon: 40,
                min_authority: 0.0,
                move_blocking: blocking,
                ..MpcConfig::new(q0)
            };
            let mut mpc = Mpc::new(&model, set, config, set.rest_input()).unwrap();
            let reference: Vec<f64> = (0..40).map(|k| q0 * (1.0 + 0.005 * k as f64)).collect();
            let masses = [0.9 * model.initial_mass, 0.8 * model.initial_mass];
            let mut k = 0;
            c.bench_function(&format!("mpc_sample_n40_{name}_{label}"), |b| {
                b.iter(|| {
                    k += 1;
                    black_box(mpc.plan(&estimate(masses[k % 2]), &reference).unwrap())
                })
            });
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
