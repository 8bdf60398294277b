//! Invalid configurations are refused with an error that names the field and the value.

use silo_control::pid::Split;
use silo_control::{
    Actuator, Actuators, ControlError, Disturbance, EstimatorConfig, Input, LoadCell, MassTracking,
    MoveBlocking, Mpc, MpcConfig, Pid, PidConfig, PidGains, Sensor,
};
use silo_model::{FlowModel, Scenario};

fn model() -> FlowModel {
    FlowModel::new(&Scenario::silo_mini()).unwrap()
}

/// The error's field and value, asserting it is `Invalid`, and that its message names them.
fn field_of(e: ControlError) -> (String, f64) {
    let message = e.to_string();
    match e {
        ControlError::Invalid { field, value, .. } => {
            assert!(
                message.contains(&format!("`{field}`")),
                "{message} does not name {field}"
            );
            (field, value)
        }
        other => panic!("not an Invalid error: {other}"),
    }
}

fn gate_error(gate: Actuator) -> (String, f64) {
    let a = Actuators {
        gate: Some(gate),
        ..Actuators::default()
    };
    field_of(a.resolve(&model()).unwrap_err())
}

#[test]
fn actuator_errors_name_the_field() {
    let good = Actuator::active(0.008, 0.020, 0.02, 0.015);
    assert!(
        Actuators {
            gate: Some(good.clone()),
            ..Actuators::default()
        }
        .resolve(&model())
        .is_ok()
    );
    // min > max
    let (f, v) = gate_error(Actuator {
        min: 0.021,
        ..good.clone()
    });
    assert_eq!((f.as_str(), v), ("actuators.gate.min", 0.021));
    // a negative rate
    let (f, v) = gate_error(Actuator {
        rate: -0.01,
        ..good.clone()
    });
    assert_eq!((f.as_str(), v), ("actuators.gate.rate", -0.01));
    // a gate wider than the silo (2 R_s = 30 mm)
    let (f, v) = gate_error(Actuator {
        max: 0.031,
        ..good.clone()
    });
    assert_eq!((f.as_str(), v), ("actuators.gate.max", 0.031));
    // rest outside the bounds
    let (f, _) = gate_error(Actuator {
        rest: 0.025,
        ..good.clone()
    });
    assert_eq!(f, "actuators.gate.rest");
    // an active actuator without a range
    let (f, _) = gate_error(Actuator {
        min: 0.02,
        ..good.clone()
    });
    assert_eq!(f, "actuators.gate.max");
    // negative weights
    let (f, _) = gate_error(good.clone().move_weight(-1.0));
    assert_eq!(f, "actuators.gate.move_weight");
    // a negative surcharge, a negative amplitude
    let a = Actuators {
        surcharge: Some(Actuator::active(-10.0, 100.0, 100.0, 0.0)),
        ..Actuators::default()
    };
    assert_eq!(
        field_of(a.resolve(&model()).unwrap_err()),
        ("actuators.surcharge.min".to_string(), -10.0)
    );
    let a = Actuators {
        amplitude: Some(Actuator::held(-1e-4)),
        ..Actuators::default()
    };
    assert_eq!(
        field_of(a.resolve(&model()).unwrap_err()).0,
        "actuators.amplitude.rest"
    );
}

#[test]
fn toml_actuators_refuse_unknown_fields_and_missing_rates() {
    let ok: Actuators = toml::from_str(
        "[gate]\nmin = 0.008\nmax = 0.02\nrate = 0.02\nrest = 0.015\nmove_weight = 0.5\n\
         [surcharge]\nactive = false\nrest = 100.0\n",
    )
    .unwrap();
    let set = ok.resolve(&model()).unwrap();
    assert_eq!(set.rest_input().surcharge, 100.0);
    assert_eq!(set.active(), vec![silo_control::Channel::Gate]);
    // a typo is refused, naming the key
    let err = toml::from_str::<Actuators>(
        "[gate]\nmin = 0.008\nmax = 0.02\nrates = 0.02\nrest = 0.015\n",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("rates"), "{err}");
    let err = toml::from_str::<Actuators>("[valve]\nrest = 1.0\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("valve"), "{err}");
    // an active actuator needs a rate limit
    let a: Actuators = toml::from_str("[gate]\nmin = 0.008\nmax = 0.02\nrest = 0.015\n").unwrap();
    let (f, v) = field_of(a.resolve(&model()).unwrap_err());
    assert_eq!(f, "actuators.gate.rate");
    assert!(v.is_nan());
}

#[test]
fn controller_settings_errors_name_the_field() {
    let m = model();
    let actuators = Actuators {
        gate: Some(Actuator::active(0.008, 0.020, 0.02, 0.015)),
        ..Actuators::default()
    }
    .resolve(&m)
    .unwrap();
    let u0 = actuators.rest_input();
    let mpc = |c: MpcConfig| field_of(Mpc::new(&m, actuators, c, u0).err().unwrap()).0;
    let base = MpcConfig::new(0.03);
    assert_eq!(
        mpc(MpcConfig {
            sample_period: 0.0,
            ..base.clone()
        }),
        "mpc.sample_period"
    );
    assert_eq!(
        mpc(MpcConfig {
            horizon: 0,
            ..base.clone()
        }),
        "mpc.horizon"
    );
    assert_eq!(
        mpc(MpcConfig {
            flow_scale: -1.0,
            ..base.clone()
        }),
        "mpc.flow_scale"
    );
    assert_eq!(
        mpc(MpcConfig {
            move_blocking: MoveBlocking::Blocks {
                lengths: vec![10, 10]
            },
            ..base.clone()
        }),
        "mpc.move_blocking.lengths"
    );
    assert_eq!(
        mpc(MpcConfig {
            mass_tracking: Some(MassTracking::new(-1.0)),
            ..base.clone()
        }),
        "mpc.mass_tracking.weight"
    );
    assert_eq!(
        mpc(MpcConfig {
            mass_tracking: Some(MassTracking {
                time_scale: 0.0,
                ..MassTracking::new(1.0)
            }),
            ..base.clone()
        }),
        "mpc.mass_tracking.time_scale"
    );
    assert_eq!(
        mpc(MpcConfig {
            mass_tracking: Some(MassTracking {
                memory: Some(-0.1),
                ..MassTracking::new(1.0)
            }),
            ..base.clone()
        }),
        "mpc.mass_tracking.memory"
    );
    assert_eq!(
        mpc(MpcConfig {
            input_lag: f64::NAN,
            ..base.clone()
        }),
        "mpc.input_lag"
    );
    // no active actuator
    let none = Actuators::default().resolve(&m).unwrap();
    assert_eq!(
        field_of(
            Mpc::new(&m, none, base.clone(), none.rest_input())
                .err()
                .unwrap()
        )
        .0,
        "actuators"
    );
    // an inactive actuator away from its rest
    let off_rest = Input {
        surcharge: 50.0,
        ..u0
    };
    assert_eq!(
        field_of(Mpc::new(&m, actuators, base, off_rest).err().unwrap()).0,
        "initial.surcharge"
    );
    // the estimator and the sensor
    let est = EstimatorConfig {
        load_cell: LoadCell::Silo,
        measurement_std: 1e-5,
        resolution: 0.0,
        delay: 0,
        disturbance: Disturbance::FlowGain,
        disturbance_walk: 0.1,
        mass_walk: 0.0,
        initial_mass_std: 1e-3,
        initial_disturbance_std: 0.3,
        input_lag: 0.0,
    };
    assert!(est.validate().is_ok());
    let bad = EstimatorConfig {
        disturbance_walk: -0.1,
        ..est.clone()
    };
    assert_eq!(
        field_of(bad.validate().unwrap_err()),
        ("estimator.disturbance_walk".to_string(), -0.1)
    );
    let exact = EstimatorConfig {
        measurement_std: 0.0,
        ..est
    };
    assert_eq!(
        field_of(exact.validate().unwrap_err()).0,
        "estimator.measurement_std"
    );
    let sensor = Sensor {
        noise_std: -1.0,
        ..Sensor::default()
    };
    assert_eq!(
        field_of(sensor.validate().unwrap_err()).0,
        "sensor.noise_std"
    );
    // a PID share on an inactive actuator
    let pid = PidConfig {
        gains: PidGains {
            kp: 1.0,
            ti: 0.1,
            td: 0.0,
        },
        sample_period: 0.02,
        flow_scale: 0.03,
        split: Split {
            surcharge: 1.0,
            amplitude: 0.0,
            gate: 0.0,
        },
        derivative_filter: 10.0,
    };
    assert_eq!(
        field_of(Pid::new(pid, actuators, u0).err().unwrap()).0,
        "pid.split.surcharge"
    );
}

#[test]
fn mass_tracking_and_input_lag_read_from_control_mpc() {
    use silo_control::config::MpcSettings;
    let s: MpcSettings =
        toml::from_str("mass_tracking = { weight = 2.0, memory = 0.3 }\ninput_lag = 0.01\n")
            .unwrap();
    let mt = s.mass_tracking.unwrap();
    assert_eq!(mt.weight, 2.0);
    assert_eq!(mt.memory, Some(0.3));
    // the rest take their defaults
    assert_eq!(mt.time_scale, MassTracking::new(2.0).time_scale);
    assert_eq!(mt.reset_step, MassTracking::new(2.0).reset_step);
    assert_eq!(s.input_lag, Some(0.01));
    // an unknown key is refused, naming it
    let err = toml::from_str::<MpcSettings>("mass_tracking = { weigth = 2.0 }\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("weigth"), "{err}");
}
