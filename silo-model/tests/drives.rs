//! The drive terms of the ODE against their exact limits: a gate step lands on Beverloo's rule
//! for the new diameter, a surcharge is screened by a tall column and felt in full by an empty
//! one, vertical vibration acts through the silo frame's gravity g + s'', a velocity piston
//! sets Q and the force it reports reproduces that Q, and the balance closes under every drive.

use silo_model::drive::{Direction, Drives, Gate, Piston, Schedule, Vibration};
use silo_model::ode::{Actuation, paper_gamma};
use silo_model::{FlowModel, OdeForm, Scenario};

fn beverloo_energy(s: &Scenario, d_o: f64) -> f64 {
    // the paper's law gives Q = (pi sqrt2 / 4) rho_o sqrt(g) D_o^2 sqrt(gamma(D_o))
    std::f64::consts::PI * std::f64::consts::SQRT_2 / 4.0
        * 0.5
        * s.fill.bulk_density
        * s.gravity.sqrt()
        * d_o
        * d_o
        * paper_gamma(d_o, s.grains.diameter, s.model.beverloo_k).sqrt()
}

#[test]
fn gate_step_lands_on_beverloo_for_the_new_diameter() {
    let mut s = Scenario::paper();
    s.drive.gate = Some(Gate {
        diameter: Schedule::Points(vec![[0.0, 0.015], [0.5, 0.015], [0.51, 0.010]]),
    });
    s.solver.t_end = 1.5;
    let model = FlowModel::new(&s).unwrap();
    let sol = model.solve(OdeForm::QuasiStatic, &s.solver).unwrap();
    let before = sol
        .samples
        .iter()
        .find(|x| (x.t - 0.3).abs() < 1e-9)
        .unwrap();
    let after = sol
        .samples
        .iter()
        .find(|x| (x.t - 1.0).abs() < 1e-9)
        .unwrap();
    let q15 = beverloo_energy(&s, 0.015);
    let q10 = beverloo_energy(&s, 0.010);
    assert!((before.q / q15 - 1.0).abs() < 1e-9, "{} vs {q15}", before.q);
    assert!((after.q / q10 - 1.0).abs() < 1e-9, "{} vs {q10}", after.q);
    assert_eq!(after.actuation.orifice_diameter, 0.010);
    // Beverloo's 5/2 power of the effective orifice, not the area ratio
    let ratio = ((0.010f64 - 1.4e-3) / (0.015 - 1.4e-3)).powf(2.5);
    assert!((after.q / before.q / ratio - 1.0).abs() < 1e-9);
    // a gate narrower than k d stops the flow, and it resumes when it reopens
    let mut c = s.clone();
    c.drive.gate = Some(Gate {
        diameter: Schedule::Points(vec![
            [0.0, 0.015],
            [0.2, 0.015],
            [0.21, 0.001],
            [0.4, 0.001],
            [0.41, 0.015],
        ]),
    });
    let sol = FlowModel::new(&c)
        .unwrap()
        .solve(OdeForm::QuasiStatic, &c.solver)
        .unwrap();
    let shut = sol
        .samples
        .iter()
        .find(|x| (x.t - 0.3).abs() < 1e-9)
        .unwrap();
    let open = sol
        .samples
        .iter()
        .find(|x| (x.t - 0.6).abs() < 1e-9)
        .unwrap();
    assert_eq!(shut.q, 0.0);
    assert!((open.q / q15 - 1.0).abs() < 1e-9);
}

fn loaded(sigma0: f64) -> Scenario {
    let mut s = Scenario::paper();
    s.fill.height = 0.2;
    s.drive.piston = Some(Piston::Force {
        pressure: Schedule::Constant(sigma0),
        mass: 0.01,
        preload_time: 0.1,
    });
    s
}

#[test]
fn surcharge_is_screened_by_a_tall_column_and_felt_by_an_empty_one() {
    let s0 = 2.0 * 1160.0 * 9.81 * 0.03; // 2 rho_b g D_s
    let free = FlowModel::new(&loaded(0.0)).unwrap();
    let model = FlowModel::new(&loaded(s0)).unwrap();
    let act = model.actuation(0.0);
    assert_eq!(act.surcharge, s0);
    let rho_b = 1160.0;
    let g = 9.81;
    let gamma = model.gamma();
    let lambda = model.coefficients.screening_length * 0.03;
    // eta = kappa_s (D_o - k d)^6 / (D_o^4 D_s^2), kappa_s = 1 by default
    let open = 0.015 - model.beverloo_k * model.grain_diameter;
    let eta = open.powi(6) / (0.015f64.powi(4) * 0.03f64.powi(2));
    for &h in &[0.2, 0.1, 0.05, 0.02, 0.005] {
        let m = rho_b * model.section_area() * h;
        let q = model.quasi_static_flow_under(m, &act);
        let q_free = free.quasi_static_flow_under(m, &free.actuation(0.0));
        // e = g min(h, gamma) + eta e^(-h/lambda) sigma0 / rho_b exactly (the paper's law
        // carries no pressure below gamma)
        let e_free = g * h.min(gamma);
        let expected = (1.0 + eta * (-h / lambda).exp() * s0 / (rho_b * e_free)).sqrt();
        assert!(
            (q / q_free / expected - 1.0).abs() < 1e-10,
            "h = {h}: {} vs {expected}",
            q / q_free
        );
    }
    // screening: at h = 0.2 m (6.7 D_s) the load of twice the column's weight per D_s moves Q
    // by well under 1 %; the empty silo feels it by tens of percent
    let tall = rho_b * model.section_area() * 0.2;
    let r_tall = model.quasi_static_flow_under(tall, &act) / free.quasi_static_flow(tall);
    assert!(r_tall > 1.0 && r_tall < 1.005, "{r_tall}");
    let low = rho_b * model.section_area() * 0.002;
    let r_low = model.quasi_static_flow_under(low, &act) / free.quasi_static_flow(low);
    assert!(r_low > 1.3, "{r_low}");
    // so a forced discharge accelerates as the silo empties (Madrid et al. EPL 2018): under
    // four times the load, by more than a fifth
    let s_heavy = loaded(4.0 * s0);
    let model = FlowModel::new(&s_heavy).unwrap();
    let sol = model.solve(OdeForm::QuasiStatic, &s_heavy.solver).unwrap();
    let q_first = sol.samples[1].q;
    let q_late = sol
        .samples
        .iter()
        .rev()
        .find(|x| x.height > 0.003)
        .unwrap()
        .q;
    assert!(q_late > 1.2 * q_first, "{q_first} -> {q_late}");
    // and the balance, with the piston's work, closes along it
    for x in &sol.samples {
        let p = &x.powers;
        assert!(p.forcing > 0.0 || x.q == 0.0);
        assert!(
            p.residual().abs() <= 1e-9 * (p.gravity + p.forcing),
            "{p:?}"
        );
    }
}

/// Through the start-up the column has not built its screening: a share phi(t) =
/// epsilon_s / (1 + (t / t_s)^8) of the load reaches the orifice as if the column were empty.
/// With epsilon_s = 1 a tall column feels the load at the opening as an empty one does; the
/// share is gone after a few t_s, and with epsilon_s = 0 nothing changes, bit for bit.
#[test]
fn a_load_reaches_the_orifice_unscreened_through_the_start_up() {
    let s0 = 2.0 * 1160.0 * 9.81 * 0.03;
    let plain = FlowModel::new(&loaded(s0)).unwrap();
    let mut s = loaded(s0);
    s.model.drive.surcharge_startup = 1.0;
    s.model.drive.surcharge_startup_time = 0.16;
    let start = FlowModel::new(&s).unwrap();
    let free = FlowModel::new(&loaded(0.0)).unwrap();
    assert_eq!(start.surcharge_startup(0.0), 1.0);
    assert_eq!(start.surcharge_startup(0.16), 0.5);
    assert!(start.surcharge_startup(0.5) < 1e-3);
    assert_eq!(plain.surcharge_startup(0.0), 0.0);
    let tall = plain.bulk_density * plain.section_area() * 0.2;
    let (e, g) = (plain.gamma(), 9.81);
    // at the opening: the unscreened share of the empty silo, eta sigma_0 / rho_b over g gamma
    let open = 0.015 - plain.beverloo_k * plain.grain_diameter;
    let eta = open.powi(6) / (0.015f64.powi(4) * 0.03f64.powi(2));
    let q0 = start.quasi_static_flow_under(tall, &start.actuation(0.0));
    let q_free = free.quasi_static_flow(tall);
    let expected = (1.0 + eta * s0 / (plain.bulk_density * g * e)).sqrt();
    assert!(
        (q0 / q_free / expected - 1.0).abs() < 1e-10,
        "{} vs {expected}",
        q0 / q_free
    );
    let screened = plain.quasi_static_flow_under(tall, &plain.actuation(0.0));
    assert!(q0 > screened * 1.05, "{q0} vs {screened}");
    // half of it at t_s, nothing after a few
    let half = start.quasi_static_flow_under(tall, &start.actuation(0.16));
    assert!(half > screened && half < q0, "{screened} {half} {q0}");
    let later = start.quasi_static_flow_under(tall, &start.actuation(1.6));
    assert!(
        (later / screened - 1.0).abs() < 1e-6,
        "{later} vs {screened}"
    );
    // epsilon_s = 0 is the screened model exactly
    let mut none = loaded(s0);
    none.model.drive.surcharge_startup = 0.0;
    let none = FlowModel::new(&none).unwrap();
    for t in [0.0, 0.1, 0.3] {
        assert_eq!(
            none.quasi_static_flow_under(tall, &none.actuation(t))
                .to_bits(),
            plain
                .quasi_static_flow_under(tall, &plain.actuation(t))
                .to_bits()
        );
    }
    // the whole discharge: more mass out early, and the balance still closes
    let sol = start.solve(OdeForm::QuasiStatic, &s.solver).unwrap();
    let base = plain
        .solve(OdeForm::QuasiStatic, &loaded(s0).solver)
        .unwrap();
    let at = |sol: &silo_model::ode::Solution, t: f64| {
        sol.samples.iter().find(|x| x.t >= t - 1e-12).unwrap().mass
    };
    assert!(at(&sol, 0.3) < at(&base, 0.3));
    for x in &sol.samples {
        let p = &x.powers;
        assert!(
            p.residual().abs() <= 1e-9 * (p.gravity + p.forcing),
            "{p:?}"
        );
    }
}

/// A weak surcharge's effect on an empty column grows with the free orifice D_o - k d
/// (eta = kappa_s gamma (D_o - k d) / D_s^2 over the driving energy g gamma), as drive_sweep's
/// DEM shows from 12 to 18 mm; and a load that dominates gravity gives the forced flow
/// sqrt(rho_b P) (D_o - k d)^3 / D_s of Pugnaloni, Madrid & Darias (2025).
#[test]
fn a_surcharge_acts_in_proportion_to_the_free_orifice() {
    let flow = |d_o: f64, sigma0: f64, h: f64| {
        let mut s = loaded(sigma0);
        s.silo.orifice_diameter = d_o;
        let model = FlowModel::new(&s).unwrap();
        let m = model.bulk_density * model.section_area() * h;
        let k_d = model.beverloo_k * model.grain_diameter;
        (
            model.quasi_static_flow_under(m, &model.actuation(0.0)),
            d_o - k_d,
        )
    };
    // 1 Pa over a column 2 cm high (above gamma, so e = g gamma): a first-order effect
    let effect = |d_o: f64| {
        let (q, free) = flow(d_o, 1.0, 0.02);
        (q / flow(d_o, 0.0, 0.02).0 - 1.0, free)
    };
    let (e12, f12) = effect(0.012);
    let (e18, f18) = effect(0.018);
    assert!(e12 > 0.0 && e18 > e12, "{e12} {e18}");
    let ratio = (e18 / e12) / (f18 / f12);
    assert!((ratio - 1.0).abs() < 1e-3, "{ratio}");
    // a load of 1 MPa on a near-empty column: Q ~ (D_o - k d)^3 sqrt(sigma0)
    let (q12, f12) = flow(0.012, 1e6, 1e-4);
    let (q18, f18) = flow(0.018, 1e6, 1e-4);
    let (q18b, _) = flow(0.018, 4e6, 1e-4);
    let scaling = (q18 / q12) / (f18 / f12).powi(3);
    assert!((scaling - 1.0).abs() < 1e-3, "{scaling}");
    assert!((q18b / q18 / 2.0 - 1.0).abs() < 1e-3, "{}", q18b / q18);
}

#[test]
fn end_of_forced_discharge_scales_as_sqrt_p_and_d_o_cubed() {
    // far above g gamma the end-of-discharge flow follows sqrt(rho_b P) D_o^3 / D_s, with
    // Beverloo's empty annulus: (D_o - k d)^3 (k d = 1.4 mm here)
    let q_end = |s0: f64, d_o: f64| {
        let mut s = loaded(s0);
        s.silo.orifice_diameter = d_o;
        let m = FlowModel::new(&s).unwrap();
        m.quasi_static_flow_under(m.empty_mass * 2.0, &m.actuation(0.0))
    };
    let big = 1e6;
    let ep = (q_end(4.0 * big, 0.012) / q_end(big, 0.012)).ln() / 4f64.ln();
    let ed = (q_end(big, 0.016) / q_end(big, 0.008)).ln()
        / ((0.016 - 0.0014) / (0.008 - 0.0014f64)).ln();
    assert!((ep - 0.5).abs() < 0.01, "P exponent {ep}");
    assert!((ed - 3.0).abs() < 0.05, "D_o exponent {ed}");
}

fn vibrated(amplitude: f64, direction: Direction) -> Scenario {
    let mut s = Scenario::paper();
    s.drive.vibration = Some(Vibration {
        direction,
        frequency: 50.0,
        amplitude: Schedule::Constant(amplitude),
    });
    s.solver.t_end = 0.6;
    s
}

#[test]
fn vertical_vibration_acts_through_the_silo_frame_gravity() {
    let w = std::f64::consts::TAU * 50.0;
    let gamma = 0.5;
    let s = vibrated(gamma * 9.81 / (w * w), Direction::Vertical);
    let model = FlowModel::new(&s).unwrap();
    let sol = model.solve(OdeForm::QuasiStatic, &s.solver).unwrap();
    // over whole periods, the paper's law gives <Q> = Q_0 <sqrt(1 - Gamma sin)>
    let n = 20000;
    let mean: f64 = (0..n)
        .map(|k| (1.0 - gamma * (std::f64::consts::TAU * (k as f64 + 0.5) / n as f64).sin()).sqrt())
        .sum::<f64>()
        / n as f64;
    let q0 = beverloo_energy(&s, 0.015);
    let at = |t: f64| sol.samples.iter().find(|x| (x.t - t).abs() < 1e-9).unwrap();
    let (a, b) = (at(0.1), at(0.5)); // 20 periods
    let q_mean = (a.mass - b.mass) / 0.4;
    assert!(
        (q_mean / (q0 * mean) - 1.0).abs() < 1e-6,
        "{q_mean} vs {}",
        q0 * mean
    );
    assert!(mean < 1.0 && mean > 0.98);
    // Gamma reported, and the balance (with the pseudo-force's power) closes
    let v = s.drive.vibration.as_ref().unwrap();
    assert!((v.gamma(0.0, 9.81) - gamma).abs() < 1e-12);
    for x in &sol.samples {
        let p = &x.powers;
        assert!(
            p.residual().abs() <= 1e-9 * p.gravity.abs().max(1e-12),
            "{p:?}"
        );
    }
    // zero amplitude is the free discharge, sample for sample
    let z = vibrated(0.0, Direction::Vertical);
    let still = FlowModel::new(&z)
        .unwrap()
        .solve(OdeForm::QuasiStatic, &z.solver);
    let mut free = Scenario::paper();
    free.solver.t_end = 0.6;
    let free = FlowModel::new(&free)
        .unwrap()
        .solve(OdeForm::QuasiStatic, &free.solver)
        .unwrap();
    let still = still.unwrap();
    assert_eq!(still.samples.len(), free.samples.len());
    for (a, b) in still.samples.iter().zip(&free.samples) {
        assert_eq!(a.mass, b.mass);
        assert_eq!(a.q, b.q);
    }
}

#[test]
fn fluidisation_coefficients_inject_energy_per_unit_mass() {
    let w = std::f64::consts::TAU * 50.0;
    let amp = 1e-4;
    for dir in [Direction::Vertical, Direction::Horizontal] {
        let mut s = vibrated(amp, dir);
        s.model.drive.vertical_vibration = 0.7;
        s.model.drive.horizontal_vibration = 0.3;
        // the orifice's sweep would change gamma (its own test is below)
        s.model.drive.horizontal_orifice_sweep = 0.0;
        let model = FlowModel::new(&s).unwrap();
        // at a phase where s'' = 0 (t = 0), e = g gamma + c (A w)^2
        let act = model.actuation(0.0);
        let c = match dir {
            Direction::Vertical => 0.7,
            Direction::Horizontal => 0.3,
        };
        let m = model.initial_mass;
        let e = model.driving_energy_under(m, 0.0, &act);
        let expected = 9.81 * model.gamma() + c * (amp * w).powi(2);
        assert!((e / expected - 1.0).abs() < 1e-12, "{e} vs {expected}");
    }
}

#[test]
fn horizontal_shaking_flows_through_the_swept_orifice() {
    // no fluidisation: the shaken silo is the still one with the orifice D_o - c_A A
    let amp = 3e-4;
    let mut s = vibrated(amp, Direction::Horizontal);
    s.model.drive.horizontal_orifice_sweep = 2.0;
    let shaken = FlowModel::new(&s).unwrap();
    let mut still = Scenario::paper();
    still.silo.orifice_diameter -= 2.0 * amp;
    let still = FlowModel::new(&still).unwrap();
    for m in [0.5, 1.0].map(|f| f * shaken.initial_mass) {
        let a = shaken.quasi_static_flow_under(m, &shaken.actuation(0.013));
        let b = still.quasi_static_flow_under(m, &still.at_rest());
        assert!((a / b - 1.0).abs() < 1e-12, "{a} vs {b}");
    }
    // and a vertical shaking does not sweep it
    let v = FlowModel::new(&vibrated(amp, Direction::Vertical)).unwrap();
    assert_eq!(v.actuation(0.013).orifice_diameter, v.orifice_diameter);
}

#[test]
fn horizontal_fluidisation_divides_the_dissipation() {
    // e = G - D f with f = 1 / (1 + c_mu (A w)^2 / (g d)): G from a huge c_mu (f -> 0)
    let amp = 1e-4;
    let w2 = (std::f64::consts::TAU * 50.0 * amp).powi(2);
    let energy = |c_mu: f64| {
        let mut s = vibrated(amp, Direction::Horizontal);
        s.model.drive.horizontal_orifice_sweep = 0.0;
        s.model.drive.horizontal_friction = c_mu;
        let model = FlowModel::new(&s).unwrap();
        let m = 0.8 * model.initial_mass;
        model.driving_energy_under(m, 0.0, &model.actuation(0.0))
    };
    let g = energy(1e15);
    let (e0, e1) = (energy(0.0), energy(2.0));
    let d = s_grain_diameter();
    let f = 1.0 / (1.0 + 2.0 * w2 / (9.81 * d));
    assert!(e1 > e0, "shaking must lower the dissipation");
    assert!(
        ((g - e1) / (g - e0) / f - 1.0).abs() < 1e-6,
        "{} vs {f}",
        (g - e1) / (g - e0)
    );
}

fn s_grain_diameter() -> f64 {
    Scenario::paper().grains.diameter
}

#[test]
fn velocity_piston_sets_q_and_reports_the_force_that_does() {
    let mut s = Scenario::paper();
    s.fill.height = 0.1;
    let free_q = FlowModel::new(&s).unwrap().quasi_static_flow(0.05);
    let a_s = s.silo.section_area();
    let v_p = 1.5 * free_q / (1160.0 * a_s);
    s.drive.piston = Some(Piston::Velocity {
        speed: Schedule::Constant(v_p),
        preload_time: 0.1,
        mass: 0.01,
    });
    let model = FlowModel::new(&s).unwrap();
    let act = model.actuation(0.0);
    let m = 0.5 * model.initial_mass;
    let q = model.quasi_static_flow_under(m, &act);
    assert!((q / (1160.0 * a_s * v_p) - 1.0).abs() < 1e-12);
    let f = model.piston_force(m, &act);
    assert!(f > 0.0);
    // the surcharge f / A_s on a free column gives the same flow rate
    let as_load = Actuation {
        surcharge: f / a_s,
        piston_speed: 0.0,
        ..act
    };
    let q_load = model.free_flow_under(m, &as_load);
    assert!((q_load / q - 1.0).abs() < 1e-9, "{q_load} vs {q}");
    // a slow piston loses contact: free flow, no force
    let slow = Actuation {
        piston_speed: 0.5 * v_p / 1.5,
        ..act
    };
    assert_eq!(model.piston_force(m, &slow), 0.0);
    assert_eq!(
        model.quasi_static_flow_under(m, &slow),
        model.free_flow_under(m, &slow)
    );
    // the inertial form cannot take a velocity piston: an error naming the field
    let e = model
        .solve(OdeForm::Inertial, &s.solver)
        .unwrap_err()
        .to_string();
    assert!(e.contains("drive.piston.speed"), "{e}");
}

#[test]
fn drives_round_trip_through_toml() {
    let text = r#"
        [silo]
        radius = 0.015
        orifice_diameter = 0.015
        [grains]
        diameter = 0.001
        [fill]
        height = 0.1
        bulk_density = 1160.0
        [drive.piston]
        control = "force"
        pressure = [[0.0, 0.0], [0.1, 300.0]]
        [drive.vibration]
        direction = "horizontal"
        frequency = 50.0
        amplitude = 1e-4
        [drive.gate]
        diameter = [[0.0, 0.015], [1.0, 0.01]]
    "#;
    let s = Scenario::from_toml_str(text).unwrap();
    let d: &Drives = &s.drive;
    assert_eq!(d.surcharge(0.05), 150.0);
    assert_eq!(d.orifice_diameter(0.5, 0.015), 0.0125);
    assert!(d.is_time_dependent());
    let back = Scenario::from_toml_str(&s.to_toml_string()).unwrap();
    assert_eq!(back, s);
    // a gate wider than the silo is refused, naming the field
    let bad = text.replace("[1.0, 0.01]", "[1.0, 0.05]");
    let e = Scenario::from_toml_str(&bad).unwrap_err().to_string();
    assert!(e.contains("drive.gate.diameter[1] value"), "{e}");
    let bad = text.replace("frequency = 50.0", "frequency = -50.0");
    let e = Scenario::from_toml_str(&bad).unwrap_err().to_string();
    assert!(e.contains("drive.vibration.frequency"), "{e}");
}

#[test]
fn inertial_form_under_strong_vibration_stays_arrested_without_backflow() {
    // Gamma = 2: the silo frame's gravity is negative part of each period; the flow stops
    // there and restarts, never running backwards, and the balance still closes
    let w = std::f64::consts::TAU * 50.0;
    let mut s = vibrated(2.0 * 9.81 / (w * w), Direction::Vertical);
    s.model.form = OdeForm::Inertial;
    s.solver.t_end = 0.2;
    let sol = FlowModel::new(&s)
        .unwrap()
        .solve(OdeForm::Inertial, &s.solver)
        .unwrap();
    assert!(sol.samples.iter().all(|x| x.q >= 0.0));
    assert!(sol.samples.last().unwrap().discharged > 0.0);
}

#[test]
fn an_absolute_orifice_density_is_the_ratio_at_the_calibrated_packing_and_ignores_others() {
    let base = Scenario::paper();
    let rho_b = base.fill.bulk_density;
    let q = |s: &Scenario| {
        let m = FlowModel::new(s).unwrap();
        m.quasi_static_flow_under(m.initial_mass, &m.at_rest())
    };
    let mut abs = base.clone();
    abs.model.orifice_density = Some(base.model.orifice_density_ratio * rho_b);
    assert!((q(&abs) / q(&base) - 1.0).abs() < 1e-12);
    // a denser packing: the ratio scales the orifice density with it, the absolute one does not
    let denser = |mut s: Scenario| {
        s.fill.bulk_density *= 1.04;
        s
    };
    let (r, a) = (q(&denser(base.clone())), q(&denser(abs.clone())));
    assert!((r / q(&base) - 1.04).abs() < 0.01, "{}", r / q(&base));
    assert!((a / q(&base) - 1.0).abs() < 0.01, "{}", a / q(&base));
    // refused beyond the packing's own density, naming the field
    abs.model.orifice_density = Some(2.0 * rho_b);
    let e = FlowModel::new(&abs).unwrap_err().to_string();
    assert!(e.contains("model.orifice_density"), "{e}");
}
