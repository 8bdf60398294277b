//! The MPC's QP against what it must equal or guarantee: the analytic unconstrained LQ solution
//! when no constraint is active; the safe action when the QP is infeasible or its data are not
//! finite.

use nalgebra::{DMatrix, DVector};
use silo_control::{
    Actuator, Actuators, Channel, Estimate, FlowCorrection, Input, MassTracking, MoveBlocking, Mpc,
    MpcConfig, QpStatus, SafeAction,
};

use silo_model::{FlowModel, PressureLaw, Scenario};

/// A wide-open actuator: bounds and rate limits far from anything the test asks.
fn wide(min: f64, max: f64, rest: f64, move_weight: f64, use_weight: f64) -> Actuator {
    Actuator::active(min, max, 1e3 * (max - min), rest)
        .move_weight(move_weight)
        .use_weight(use_weight)
}

fn estimate(mass: f64, correction: FlowCorrection) -> Estimate {
    Estimate {
        mass,
        flow: 0.0,
        disturbance: 0.0,
        correction,
        mass_std: 0.0,
        flow_std: 0.0,
    }
}

/// The first move of the unconstrained LQ problem the MPC's first sample poses, in closed form:
/// the flow linearised along the held input `u0` from `mass` (Euler steps of the corrected
/// model flow), the predicted flows affine in the input sequence, and the normal equations of
/// the weighted least squares of the module's cost.
#[allow(clippy::too_many_arguments)]
fn analytic_first_move(
    model: &FlowModel,
    channels: &[(Channel, Actuator)],
    config: &MpcConfig,
    u0: Input,
    mass: f64,
    c: FlowCorrection,
    reference: &[f64],
    blocks: &[usize],
) -> Input {
    let n = config.horizon;
    let nu = channels.len();
    let dt = config.sample_period;
    // linearisation trajectory
    let mut mbar = vec![mass];
    let mut jac = Vec::new();
    for k in 0..n {
        let j = model.mean_flow_jacobian(mbar[k], &u0, 1);
        mbar.push(mbar[k] - dt * (c.gain * j.q + c.bias));
        jac.push(j);
    }
    // dM_k = psi_k . du, dQ_k = phi_k . du
    let mut psi = DVector::<f64>::zeros(n * nu).transpose();
    let mut phi = DMatrix::<f64>::zeros(n, n * nu);
    // dM_(k+1) = chi_k . du
    let mut chi = DMatrix::<f64>::zeros(n, n * nu);
    // the input acting at sample k through the lag: dv_k = lag_k . du
    let lambda = if config.input_lag > 0.0 {
        (-dt / config.input_lag).exp()
    } else {
        0.0
    };
    let mut lag = DVector::<f64>::zeros(n * nu).transpose();
    for k in 0..n {
        lag *= lambda;
        for jj in 0..nu {
            lag[k * nu + jj] += 1.0 - lambda;
        }
        let mut row = psi.clone() * (c.gain * jac[k].dq_dm);
        for (jj, (ch, _)) in channels.iter().enumerate() {
            for i in 0..=k {
                row[i * nu + jj] += c.gain * jac[k].dq_du[ch.index()] * lag[i * nu + jj];
            }
        }
        phi.set_row(k, &row);
        psi -= row * dt;
        chi.set_row(k, &psi);
    }
    let qbar: Vec<f64> = jac.iter().map(|j| c.gain * j.q + c.bias).collect();
    // least squares rows: sqrt(w) (A du - y); with mass tracking, n more rows: the mass at the
    // end of each sample against the estimate less the reference's integral
    let tracking = config.mass_tracking.as_ref();
    let rows = n + 2 * n * nu + if tracking.is_some() { n } else { 0 };
    let mut a = DMatrix::<f64>::zeros(rows, n * nu);
    let mut y = DVector::<f64>::zeros(rows);
    let qs = config.flow_scale;
    let wt = config.tracking_weight.sqrt() / qs;
    for k in 0..n {
        a.set_row(k, &(phi.row(k) * wt));
        y[k] = wt * (reference[k.min(reference.len() - 1)] - qbar[k]);
    }
    let base = u0.to_array();
    for k in 0..n {
        for (jj, (ch, act)) in channels.iter().enumerate() {
            let r = act.max - act.min;
            let i = k * nu + jj;
            // move: u_k - u_(k-1) = du_k - du_(k-1) (u0 held, so the held parts cancel)
            let wm = act.move_weight.sqrt() / r;
            let row = n + i;
            a[(row, i)] = wm;
            if k >= 1 {
                a[(row, i - nu)] = -wm;
            }
            // use: u_k - rest = du_k - (rest - u0)
            let wu = act.use_weight.sqrt() / r;
            let row = n + n * nu + i;
            a[(row, i)] = wu;
            y[row] = wu * (act.rest - base[ch.index()]);
        }
    }
    if let Some(mt) = tracking {
        let w = mt.weight.sqrt() / (qs * mt.time_scale);
        let mut reference_mass = mass;
        for k in 0..n {
            reference_mass -= dt * reference[k.min(reference.len() - 1)];
            let row = n + 2 * n * nu + k;
            a.set_row(row, &(chi.row(k) * w));
            y[row] = w * (reference_mass - mbar[k + 1]);
        }
    }
    // du = T dv: each block's input held over its samples (moves inside a block vanish)
    let mut t = DMatrix::<f64>::zeros(n * nu, blocks.len() * nu);
    let mut k = 0;
    for (b, len) in blocks.iter().enumerate() {
        for _ in 0..*len {
            for jj in 0..nu {
                t[(k * nu + jj, b * nu + jj)] = 1.0;
            }
            k += 1;
        }
    }
    let a = a * t;
    let normal = a.transpose() * &a;
    let rhs = a.transpose() * y;
    let du = normal.cholesky().expect("positive definite").solve(&rhs);
    let mut u = base;
    for (jj, (ch, _)) in channels.iter().enumerate() {
        u[ch.index()] += du[jj];
    }
    Input::from_array(u)
}

fn unconstrained_case(scenario: &Scenario, mass: f64, c: FlowCorrection, blocking: MoveBlocking) {
    unconstrained_case_with(scenario, mass, c, blocking, None, 0.0);
}

fn unconstrained_case_with(
    scenario: &Scenario,
    mass: f64,
    c: FlowCorrection,
    blocking: MoveBlocking,
    mass_tracking: Option<MassTracking>,
    input_lag: f64,
) {
    let model = FlowModel::new(scenario).unwrap();
    let gate = wide(0.005, 0.029, 0.015, 0.3, 0.05);
    let surcharge = wide(0.0, 2000.0, 0.0, 0.2, 0.1);
    let actuators = Actuators {
        gate: Some(gate.clone()),
        surcharge: Some(surcharge.clone()),
        ..Actuators::default()
    }
    .resolve(&model)
    .unwrap();
    // start off rest, so that the use cost pulls and the bounds stay far
    let u0 = Input {
        surcharge: 300.0,
        amplitude: 0.0,
        orifice_diameter: 0.014,
    };
    let q = model.free_flow_under(mass, &model.at_rest());
    let config = MpcConfig {
        sample_period: 0.02,
        horizon: 12,
        min_authority: 0.0,
        tolerance: 1e-9,
        time_limit: 60.0,
        move_blocking: blocking.clone(),
        mass_tracking,
        input_lag,
        ..MpcConfig::new(q)
    };
    let blocks = blocking.lengths(12).unwrap();
    let reference: Vec<f64> = (0..12).map(|k| q * (1.1 + 0.2 * k as f64 / 11.0)).collect();
    let mut mpc = Mpc::new(&model, actuators, config.clone(), u0).unwrap();
    let result = mpc.plan(&estimate(mass, c), &reference).unwrap();
    assert!(result.qp_status.is_solved(), "{:?}", result.qp_status);
    assert!(!result.safe);
    let expected = analytic_first_move(
        &model,
        &[(Channel::Surcharge, surcharge), (Channel::Gate, gate)],
        &config,
        u0,
        mass,
        c,
        &reference,
        &blocks,
    );
    // the first move is not tiny: the comparison means something
    assert!((expected.orifice_diameter - u0.orifice_diameter).abs() > 1e-5);
    assert!((expected.surcharge - u0.surcharge).abs() > 1.0);
    // to the solver's tolerance (1e-9 on order-one scaled variables)
    let tol_gate = 1e-5 * (expected.orifice_diameter - u0.orifice_diameter).abs();
    let tol_s0 = 1e-4 * (expected.surcharge - u0.surcharge).abs();
    assert!(
        (result.input.orifice_diameter - expected.orifice_diameter).abs() < tol_gate,
        "gate: QP {} vs LQ {}",
        result.input.orifice_diameter,
        expected.orifice_diameter
    );
    assert!(
        (result.input.surcharge - expected.surcharge).abs() < tol_s0,
        "surcharge: QP {} vs LQ {}",
        result.input.surcharge,
        expected.surcharge
    );
    assert_eq!(result.input.amplitude, 0.0);
}

#[test]
fn unconstrained_first_move_equals_the_lq_solution_with_the_papers_pressure() {
    // the paper's law: Q does not depend on M while the column is taller than gamma
    let s = Scenario::silo_mini();
    let m = FlowModel::new(&s).unwrap().initial_mass;
    unconstrained_case(
        &s,
        m,
        FlowCorrection {
            gain: 1.2,
            bias: 0.0,
        },
        MoveBlocking::None,
    );
}

#[test]
fn unconstrained_first_move_equals_the_lq_solution_when_q_depends_on_m() {
    // Janssen's law: Q grows with M, so the horizon's masses couple the inputs
    let (s, m) = janssen_case();
    let model = FlowModel::new(&s).unwrap();
    let j = model.mean_flow_jacobian(m, &model.input(0.0), 1);
    assert!(j.dq_dm > 0.01, "dQ/dM = {}", j.dq_dm);
    unconstrained_case(
        &s,
        m,
        FlowCorrection {
            gain: 0.9,
            bias: 0.002,
        },
        MoveBlocking::Doubling { free: 3 },
    );
}

/// silo-mini under Janssen's law at 30% of its fill (scenario, mass \[kg\]): the case of the LQ
/// tests where Q depends on M.
fn janssen_case() -> (Scenario, f64) {
    let mut s = Scenario::silo_mini();
    s.model.pressure = PressureLaw::Janssen {
        k: 0.5,
        wall_friction: 0.55,
        surcharge: 0.0,
    };
    let model = FlowModel::new(&s).unwrap();
    let m = 0.3 * model.initial_mass;
    (s, m)
}

/// The flow correction of the mass-tracking and input-lag LQ tests.
const TRACKING_CORRECTION: FlowCorrection = FlowCorrection {
    gain: 1.1,
    bias: -0.001,
};

#[test]
fn unconstrained_first_move_equals_the_lq_solution_with_mass_tracking() {
    // the mass terms couple every input before a sample to its mass: Janssen's law and
    // blocking exercise the condensed masses inside blocks and across them
    let (s, m) = janssen_case();
    let c = TRACKING_CORRECTION;
    for blocking in [MoveBlocking::None, MoveBlocking::Doubling { free: 2 }] {
        unconstrained_case_with(
            &s,
            m,
            c,
            blocking,
            Some(MassTracking {
                time_scale: 0.05,
                ..MassTracking::new(3.0)
            }),
            0.0,
        );
    }
}

#[test]
fn unconstrained_first_move_equals_the_lq_solution_with_an_input_lag() {
    // the lagged inputs at the blocks' ends are variables of the QP: each sample's flow
    // depends on every input before it, with and without mass tracking, blocked or not
    let (s, m) = janssen_case();
    let c = TRACKING_CORRECTION;
    for blocking in [MoveBlocking::None, MoveBlocking::Doubling { free: 2 }] {
        for tracking in [None, Some(MassTracking::new(2.0))] {
            unconstrained_case_with(&s, m, c, blocking.clone(), tracking, 0.04);
        }
    }
}

fn gate_mpc(initial_gate: f64, config: MpcConfig) -> (FlowModel, Mpc) {
    let model = FlowModel::new(&Scenario::silo_mini()).unwrap();
    let actuators = Actuators {
        gate: Some(Actuator::active(0.008, 0.020, 0.02, 0.015)),
        ..Actuators::default()
    }
    .resolve(&model)
    .unwrap();
    let mut u0 = actuators.rest_input();
    u0.orifice_diameter = initial_gate;
    let mpc = Mpc::new(&model, actuators, config, u0).unwrap();
    (model, mpc)
}

#[test]
fn an_infeasible_qp_holds_within_the_rate_limit_until_the_bounds_are_reachable() {
    // the rig starts with the gate at 25 mm, outside the bounds [8, 20] mm by more than one
    // sample's move (0.4 mm at 20 mm/s): no input sequence meets every constraint
    let q = 0.032;
    let config = MpcConfig {
        time_limit: 60.0,
        ..MpcConfig::new(q)
    };
    let (model, mut mpc) = gate_mpc(0.025, config);
    let e = estimate(model.initial_mass, FlowCorrection::NONE);
    let step = 0.02 * 0.02;
    let mut gate = 0.025;
    let mut samples_infeasible = 0;
    for _ in 0..20 {
        let r = mpc.plan(&e, &[q]).unwrap();
        if r.safe {
            samples_infeasible += 1;
            assert_eq!(r.qp_status, QpStatus::PrimalInfeasible);
            // the safe action: hold, i.e. move toward the bounds at the full rate
            assert!((r.input.orifice_diameter - (gate - step)).abs() < 1e-12);
            assert!(r.predicted_flow.is_empty());
        } else {
            assert!(r.qp_status.is_solved());
            assert!(r.input.orifice_diameter <= 0.020 + 1e-12);
        }
        assert!((r.input.orifice_diameter - gate).abs() <= step + 1e-12);
        gate = r.input.orifice_diameter;
    }
    // 12 moves of 0.4 mm bring 25 mm to 20.2 mm; the 13th sample's QP reaches 20 mm
    assert_eq!(samples_infeasible, 12);
    assert!(gate <= 0.020 + 1e-12);
}

#[test]
fn failed_qps_give_the_safe_action_without_panicking() {
    let q = 0.032;
    // one iteration cannot solve the QP
    let config = MpcConfig {
        max_iterations: 1,
        time_limit: 60.0,
        ..MpcConfig::new(q)
    };
    let (model, mut mpc) = gate_mpc(0.015, config);
    let e = estimate(model.initial_mass, FlowCorrection::NONE);
    let r = mpc.plan(&e, &[1.2 * q]).unwrap();
    assert_eq!(r.qp_status, QpStatus::MaxIterations);
    assert!(r.safe);
    assert_eq!(r.input.orifice_diameter, 0.015);

    // a non-finite estimate is not solved at all
    let config = MpcConfig {
        time_limit: 60.0,
        safe_action: SafeAction::TowardRest,
        ..MpcConfig::new(q)
    };
    let (model, mut mpc) = gate_mpc(0.012, config);
    let bad = estimate(
        f64::NAN,
        FlowCorrection {
            gain: f64::INFINITY,
            bias: 0.0,
        },
    );
    let r = mpc.plan(&bad, &[q]).unwrap();
    assert_eq!(r.qp_status, QpStatus::NonFinite);
    assert!(r.safe);
    // toward rest (15 mm) at the full rate
    assert!((r.input.orifice_diameter - (0.012 + 0.02 * 0.02)).abs() < 1e-12);
    // and the next good sample is solved again
    let r = mpc
        .plan(&estimate(model.initial_mass, FlowCorrection::NONE), &[q])
        .unwrap();
    assert!(r.qp_status.is_solved(), "{:?}", r.qp_status);

    // a bad reference is an error that names it, not a panic
    let err = mpc.plan(&e, &[]).unwrap_err().to_string();
    assert!(err.contains("`reference`"), "{err}");
    let err = mpc.plan(&e, &[q, f64::NAN]).unwrap_err().to_string();
    assert!(err.contains("`reference[1]`"), "{err}");
}

#[test]
fn a_weak_actuator_is_frozen_and_reported() {
    // the paper's silo at its full height screens a surcharge: exp(-h / lambda) of about
    // 0.03 and (D_o / D_s)^2 = 1/4 leave a gain of about 1e-7 kg/(s Pa)
    let model = FlowModel::new(&Scenario::paper()).unwrap();
    let actuators = Actuators {
        gate: Some(Actuator::active(0.008, 0.020, 0.02, 0.015)),
        surcharge: Some(Actuator::active(0.0, 200.0, 2000.0, 0.0)),
        ..Actuators::default()
    }
    .resolve(&model)
    .unwrap();
    let q = model.quasi_static_flow(model.initial_mass);
    let config = MpcConfig {
        time_limit: 60.0,
        min_authority: 0.01,
        ..MpcConfig::new(q)
    };
    let mut mpc = Mpc::new(&model, actuators, config, actuators.rest_input()).unwrap();
    let r = mpc
        .plan(
            &estimate(model.initial_mass, FlowCorrection::NONE),
            &[1.1 * q],
        )
        .unwrap();
    let gain = r.authority.get(Channel::Surcharge);
    let expected = model.mean_flow_jacobian(model.initial_mass, &actuators.rest_input(), 1);
    assert_eq!(gain, expected.dq_du[Input::SURCHARGE]);
    assert!(gain > 0.0 && gain * 200.0 / q < 0.01, "gain {gain}");
    assert_eq!(r.frozen, vec![Channel::Surcharge]);
    assert_eq!(r.input.surcharge, 0.0);
    // the gate does the work
    assert!(r.input.orifice_diameter > 0.015);
}
