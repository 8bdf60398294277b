//! The flow-rate ODE against its analytic limits: Beverloo from the paper's pressure law,
//! Torricelli without friction, the energy balance closing along every solution, and the inertial
//! form tending to the quasi-static one as the silo widens.

mod common;

use silo_model::ode::{C_ENERGY, paper_gamma};
use silo_model::{FlowModel, OdeForm, PressureLaw, Rheology, Scenario, StopReason};

fn paper() -> Scenario {
    Scenario::paper()
}

#[test]
fn paper_pressure_law_gives_constant_beverloo_flow() {
    let s = paper();
    let model = FlowModel::new(&s).unwrap();
    let sol = model.solve(OdeForm::QuasiStatic, &s.solver).unwrap();
    assert_eq!(sol.stop, StopReason::Empty);
    let rho_o = 0.5 * s.fill.bulk_density;
    let d_o = s.silo.orifice_diameter;
    let gamma = paper_gamma(d_o, s.grains.diameter, 1.4);
    let expected = std::f64::consts::PI * std::f64::consts::SQRT_2 / 4.0
        * rho_o
        * s.gravity.sqrt()
        * d_o
        * d_o
        * gamma.sqrt();
    let tall: Vec<_> = sol.samples.iter().filter(|x| x.height > gamma).collect();
    assert!(tall.len() > 100, "only {} samples above gamma", tall.len());
    for x in &tall {
        assert!(
            (x.q / expected - 1.0).abs() < 1e-9,
            "Q = {} at t = {}, expected {expected}",
            x.q,
            x.t
        );
    }
    // and that is Beverloo with C = pi sqrt2 / 8
    let bev =
        silo_model::beverloo::flow_rate(C_ENERGY, s.fill.bulk_density, s.gravity, d_o, 1.4, 0.001);
    assert!((bev / expected - 1.0).abs() < 1e-12);
    // the mass falls linearly while the column is above gamma
    let m0 = model.initial_mass;
    for x in &tall {
        let err = (x.mass - (m0 - expected * x.t)).abs() / m0;
        // (Dopri5 takes a few long steps here; its 4th-order dense output sets this bound)
        assert!(err < 1e-7, "t = {}: relative mass error {err}", x.t);
    }
}

#[test]
fn frictionless_silo_drains_like_torricelli() {
    let mut s = paper();
    s.model.rheology = Rheology::Constant { mu: 0.0 };
    s.solver.output_interval = 0.005;
    let model = FlowModel::new(&s).unwrap();
    let sol = model.solve(OdeForm::QuasiStatic, &s.solver).unwrap();
    assert_eq!(sol.stop, StopReason::Empty);
    // dM/dt = -rho_o A_o sqrt(2 g M / (rho_b A_s))  =>  sqrt(M) = sqrt(M0) - b t
    let rho_b = s.fill.bulk_density;
    let rho_o = 0.5 * rho_b;
    let a_o = s.silo.orifice_area();
    let a_s = s.silo.section_area();
    let b = 0.5 * rho_o * a_o * (2.0 * s.gravity / (rho_b * a_s)).sqrt();
    let m0 = model.initial_mass;
    for x in &sol.samples {
        let exact = (m0.sqrt() - b * x.t).max(0.0).powi(2);
        assert!(
            (x.mass - exact).abs() < 1e-8 * m0,
            "t = {}: M = {}, Torricelli {exact}",
            x.t,
            x.mass
        );
    }
    // the silo empties when one grain is left: sqrt(m_grain) = sqrt(M0) - b t_end
    let t_empty = (m0.sqrt() - s.grains.grain_mass().sqrt()) / b;
    assert!(
        (sol.stop_time / t_empty - 1.0).abs() < 1e-8,
        "{} vs {t_empty}",
        sol.stop_time
    );
}

fn variants() -> Vec<(String, Scenario)> {
    let mut out = Vec::new();
    let mut laws = common::laws().to_vec();
    laws.push((
        "janssen+load",
        PressureLaw::Janssen {
            k: 0.45,
            wall_friction: 0.8,
            surcharge: 200.0,
        },
    ));
    let rheologies = [
        ("const", Rheology::default()),
        ("jop", Rheology::glass_beads()),
        ("frictionless", Rheology::Constant { mu: 0.0 }),
    ];
    for (ln, law) in laws {
        for (rn, rh) in rheologies {
            let mut s = paper();
            s.model.pressure = law;
            s.model.rheology = rh;
            s.solver.output_interval = 1e-3;
            if let (PressureLaw::Paper { .. }, Rheology::Jop { mu_s, .. }) = (law, rh) {
                // the paper's law assumes its own mu: give it mu_s so that the column can flow
                s.model.pressure = PressureLaw::Paper { mu: mu_s };
            }
            if let PressureLaw::Hydrostatic { .. } = law {
                // unscreened pressure arrests a tall column: a short one flows
                s.fill.height = 0.008;
            }
            out.push((format!("{ln}/{rn}"), s));
        }
    }
    out
}

#[test]
fn energy_balance_closes_along_every_solution() {
    let mut long_solutions = 0;
    let mut short = Vec::new();
    let cases = variants();
    for (name, s) in &cases {
        let model = FlowModel::new(s).unwrap();
        for form in [OdeForm::QuasiStatic, OdeForm::Inertial] {
            let sol = model
                .solve(form, &s.solver)
                .unwrap_or_else(|e| panic!("{name} {form:?}: {e}"));
            assert!(
                sol.samples.len() > 2 || sol.stop == StopReason::Arrested,
                "{name} {form:?}: {:?}",
                sol.stop
            );
            if sol.samples.len() > 100 {
                long_solutions += 1;
            } else {
                short.push(format!(
                    "{name} {form:?} {:?} {}",
                    sol.stop,
                    sol.samples.len()
                ));
            }
            for x in &sol.samples {
                let r = x.powers.residual();
                assert!(
                    r.abs() <= 1e-9 * x.powers.gravity.abs().max(1e-300),
                    "{name} {form:?} t = {}: residual {r} W of W_g = {} W",
                    x.t,
                    x.powers.gravity
                );
                assert!(x.q >= 0.0 && x.mass >= 0.0 && x.pressure >= 0.0);
            }
        }
    }
    assert!(long_solutions == 2 * cases.len(), "{short:?}");
}

#[test]
fn inertial_kinetic_term_matches_finite_differences_of_the_trajectory() {
    // an independent check of dK_in/dt: differentiate K = M v^2 / 2 along the computed samples
    let mut s = paper();
    s.silo.radius = 0.009; // narrow: a long transient
    s.solver.output_interval = 1e-4;
    let model = FlowModel::new(&s).unwrap();
    let sol = model.solve(OdeForm::Inertial, &s.solver).unwrap();
    let rho_a = s.fill.bulk_density * s.silo.section_area();
    let k = |i: usize| {
        let x = &sol.samples[i];
        0.5 * x.mass * (x.q / rho_a).powi(2)
    };
    let mut checked = 0;
    for i in 1..sol.samples.len().min(3000) - 1 {
        let dt = sol.samples[i + 1].t - sol.samples[i - 1].t;
        let fd = (k(i + 1) - k(i - 1)) / dt;
        let x = &sol.samples[i];
        let scale = x.powers.gravity.abs();
        assert!(
            (fd - x.powers.kinetic_rate).abs() < 1e-4 * scale,
            "t = {}: FD {fd} vs {}",
            x.t,
            x.powers.kinetic_rate
        );
        checked += 1;
    }
    assert!(checked > 100);
}

/// Q(t) of the inertial form and the quasi-static Q at the same mass.
fn inertial_vs_quasi_static(radius: f64) -> (f64, f64) {
    let mut s = paper();
    s.silo.radius = radius;
    s.fill.height = 0.1;
    let model = FlowModel::new(&s).unwrap();
    // stop at 80% of the quasi-static emptying time: near empty the inertial form is stiff
    s.solver.t_end = 0.8 * model.initial_mass / model.quasi_static_flow(model.initial_mass);
    s.solver.output_interval = s.solver.t_end / 4000.0;
    let sol = model.solve(OdeForm::Inertial, &s.solver).unwrap();
    // time to reach 90% of the quasi-static flow
    let t90 = sol
        .samples
        .iter()
        .find(|x| x.q >= 0.9 * model.quasi_static_flow(x.mass))
        .map(|x| x.t)
        .unwrap();
    // mid-discharge mismatch
    let mid = sol
        .samples
        .iter()
        .find(|x| x.mass < 0.5 * model.initial_mass)
        .unwrap();
    let rel = (mid.q / model.quasi_static_flow(mid.mass) - 1.0).abs();
    assert_eq!(sol.stop, StopReason::EndTime);
    (t90 / sol.stop_time, rel)
}

#[test]
fn inertial_form_tends_to_quasi_static_as_the_silo_widens() {
    let radii = [0.009, 0.015, 0.03, 0.06];
    let results: Vec<(f64, f64)> = radii.iter().map(|&r| inertial_vs_quasi_static(r)).collect();
    for w in results.windows(2) {
        assert!(w[1].0 < w[0].0, "transient share must shrink: {results:?}");
        assert!(w[1].1 < w[0].1, "mismatch must shrink: {results:?}");
    }
    // narrow silo (R_s = 0.6 D_o): a visible start-up transient and a percent-level mismatch
    assert!(results[0].0 > 1e-3, "{results:?}");
    assert!(results[0].1 > 1e-2, "{results:?}");
    // wide silo (R_s = 4 D_o): the transient is a small share and Q agrees to 1e-4
    assert!(results[3].0 < 1e-2, "{results:?}");
    assert!(results[3].1 < 1e-4, "{results:?}");
}

#[test]
fn mismatch_follows_the_plug_kinetic_energy_flux() {
    // at steady state the inertial form differs from the quasi-static one only by the kinetic
    // energy the plug brings to the orifice: Q_in / Q_qs = 1 / sqrt(1 - (rho_o A_o / (rho_b A_s))^2)
    let s = paper();
    let model = FlowModel::new(&s).unwrap();
    let mut settings = s.solver.clone();
    settings.output_interval = 1e-3;
    let sol = model.solve(OdeForm::Inertial, &settings).unwrap();
    let ratio = 0.5 * s.silo.orifice_area() / s.silo.section_area();
    let expected = 1.0 / (1.0 - ratio * ratio).sqrt();
    let x = sol
        .samples
        .iter()
        .find(|x| x.mass < 0.5 * model.initial_mass)
        .unwrap();
    // with the paper's law Q_qs is constant, so the inertial Q settles exactly to this ratio
    assert!((x.q / model.quasi_static_flow(x.mass) / expected - 1.0).abs() < 1e-6);
}

#[test]
fn wall_friction_arrests_the_flow_at_the_radicand_zero() {
    // A surcharge on the free surface (without the piston's power, which the drives add) only
    // raises the pressure: once the column is short enough that Janssen no longer screens it, the
    // radicand at rest, h - mu P (2 h / R_s + alpha) / (rho_b g), falls to zero at a height h*.
    let mut s = paper();
    let law = PressureLaw::Janssen {
        k: 0.5,
        wall_friction: 0.55,
        surcharge: 300.0,
    };
    s.model.pressure = law;
    let model = FlowModel::new(&s).unwrap();
    let ctx = *model.pressure_context();
    let radicand = |h: f64| {
        h - 0.26 * law.mean_pressure(&ctx, h) * (2.0 * h / ctx.radius + ctx.alpha)
            / (ctx.bulk_density * ctx.gravity)
    };
    // h* by bisection on the closed form, independently of the solver
    let (mut a, mut b) = (1e-4, s.fill.height);
    assert!(radicand(a) < 0.0 && radicand(b) > 0.0);
    for _ in 0..100 {
        let m = 0.5 * (a + b);
        if radicand(m) > 0.0 { b = m } else { a = m }
    }
    let h_star = b;
    for form in [OdeForm::QuasiStatic, OdeForm::Inertial] {
        let sol = model.solve(form, &s.solver).unwrap();
        assert_eq!(sol.stop, StopReason::Arrested, "{form:?}");
        let last = sol.samples.last().unwrap();
        assert_eq!(last.q, 0.0);
        if form == OdeForm::QuasiStatic {
            assert!(
                (last.height / h_star - 1.0).abs() < 1e-6,
                "{} vs {h_star}",
                last.height
            );
        } else {
            // the inertial column overshoots h* a little: it decelerates before it stops
            assert!(
                last.height < h_star && last.height > 0.5 * h_star,
                "{} vs {h_star}",
                last.height
            );
        }
        for x in &sol.samples {
            assert!(x.q.is_finite() && x.mass.is_finite());
        }
    }
    // a tall hydrostatic column never flows with enough friction: arrested at t = 0
    let mut s2 = paper();
    s2.model.pressure = PressureLaw::Hydrostatic { surcharge: 0.0 };
    s2.model.rheology = Rheology::Constant { mu: 0.4 };
    let sol = FlowModel::new(&s2)
        .unwrap()
        .solve(OdeForm::QuasiStatic, &s2.solver)
        .unwrap();
    assert_eq!(
        (sol.stop, sol.stop_time, sol.samples.len()),
        (StopReason::Arrested, 0.0, 1)
    );
}

#[test]
fn end_time_stops_cleanly() {
    let mut s = paper();
    s.solver.t_end = 0.5;
    let model = FlowModel::new(&s).unwrap();
    let sol = model.solve(OdeForm::QuasiStatic, &s.solver).unwrap();
    assert_eq!(sol.stop, StopReason::EndTime);
    assert!((sol.stop_time - 0.5).abs() < 1e-12);
    assert!(sol.samples.last().unwrap().mass > 0.0);
}

#[test]
fn random_valid_scenarios_never_give_nan_or_panic() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let mut solved = 0;
    let mut failed = 0;
    for _ in 0..150 {
        let mut s = paper();
        s.silo.radius = rng.random_range(0.005..0.2);
        s.grains.diameter = rng.random_range(1e-4..3e-3);
        let d_min = 1.6 * s.grains.diameter;
        let d_max = 1.9 * s.silo.radius;
        if d_min >= d_max {
            continue;
        }
        s.silo.orifice_diameter = rng.random_range(d_min..d_max);
        s.model.beverloo_k = rng.random_range(0.0..1.5);
        s.fill.height = rng.random_range(1e-3..1.0);
        s.fill.bulk_density = rng.random_range(300.0..1900.0);
        s.model.alpha = rng.random_range(0.0..10.0);
        s.model.orifice_density_ratio = rng.random_range(0.1..1.0);
        s.model.rheology = if rng.random_bool(0.5) {
            Rheology::Constant {
                mu: rng.random_range(0.0..0.8),
            }
        } else {
            let mu_s = rng.random_range(0.0..0.5);
            Rheology::Jop {
                mu_s,
                mu_2: mu_s + rng.random_range(0.0..0.5),
                i0: rng.random_range(0.01..1.0),
            }
        };
        s.model.pressure = match rng.random_range(0..3) {
            0 => PressureLaw::Paper {
                mu: rng.random_range(0.05..0.8),
            },
            1 => PressureLaw::Janssen {
                k: rng.random_range(0.2..1.0),
                wall_friction: rng.random_range(0.05..1.0),
                surcharge: rng.random_range(0.0..2000.0),
            },
            _ => PressureLaw::Hydrostatic {
                surcharge: rng.random_range(0.0..500.0),
            },
        };
        s.solver.t_end = 20.0;
        s.solver.output_interval = 0.05;
        s.solver.max_steps = 20_000;
        let model = FlowModel::new(&s).unwrap();
        for form in [OdeForm::QuasiStatic, OdeForm::Inertial] {
            match model.solve(form, &s.solver) {
                Ok(sol) => {
                    solved += 1;
                    for x in &sol.samples {
                        for v in [
                            x.t,
                            x.mass,
                            x.q,
                            x.pressure,
                            x.mu,
                            x.radicand,
                            x.powers.residual(),
                        ] {
                            assert!(v.is_finite(), "{s:?} {form:?}: {x:?}");
                        }
                        assert!(x.mass >= 0.0 && x.q >= 0.0);
                    }
                }
                // running out of steps is a clean, named error (stiff wide silos, inertial)
                Err(e) => {
                    failed += 1;
                    assert!(e.to_string().contains("ODE solver failed"), "{e}")
                }
            }
        }
    }
    println!("solved {solved}, too stiff {failed}");
    assert!(
        solved > 150 && failed < solved / 10,
        "solved {solved}, failed {failed}"
    );
}
