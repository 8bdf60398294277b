//! The analytic Jacobians of the flow-rate ODE against Richardson-extrapolated finite
//! differences of the model's own public functions (`free_flow_under`,
//! `inertial_dq_dt_under`), over the paper's silo with every pressure law and rheology, with
//! and without surcharge and vibration, two gates and masses from full to nearly empty.

mod common;
use common::laws;

use std::f64::consts::{PI, TAU};

use silo_model::ode::jacobian::{FlowJacobian, Input, VibrationAxis};
use silo_model::{Direction, FlowModel, PressureLaw, Rheology, Scenario, Schedule, Vibration};

/// Relative agreement required of every entry.
const REL: f64 = 1e-6;
/// An entry below this share of its natural scale counts as zero (its error is measured
/// against the scale instead).
const ZERO: f64 = 1e-4;

fn rheologies() -> [(&'static str, Rheology); 2] {
    [
        ("constant", Rheology::Constant { mu: 0.26 }),
        ("jop", Rheology::glass_beads()),
    ]
}

/// The paper's silo with a pressure law, a rheology, a vibration axis (50 Hz; no amplitude in
/// the scenario: the inputs set it) and kappa_s; the fluidisation coefficients are non-zero so
/// that their terms are tested.
fn model(law: PressureLaw, rheology: Rheology, direction: Direction, kappa: f64) -> FlowModel {
    let mut s = Scenario::paper();
    s.model.pressure = law;
    s.model.rheology = rheology;
    s.model.drive.surcharge_efficiency = kappa;
    s.model.drive.vertical_vibration = 0.4;
    s.model.drive.horizontal_vibration = 0.7;
    // the sweep (default 4 / pi) and a fluidised friction take part in the gains too
    s.model.drive.horizontal_friction = 0.8;
    s.drive.vibration = Some(Vibration {
        direction,
        frequency: 50.0,
        amplitude: Schedule::Constant(0.0),
    });
    FlowModel::new(&s).unwrap()
}

fn mass_at(model: &FlowModel, height: f64) -> f64 {
    height * model.bulk_density * model.section_area()
}

/// Richardson-extrapolated difference of `f` at `x` with step `h`: central to O(h^6), or
/// forward (where `f` has a kink at `x`) to O(h^4).
fn derivative(f: &dyn Fn(f64) -> f64, x: f64, h: f64, forward: bool) -> f64 {
    if forward {
        let f0 = f(x);
        let d1 = |h: f64| (f(x + h) - f0) / h;
        let r1 = |h: f64| 2.0 * d1(0.5 * h) - d1(h);
        let r2 = |h: f64| (4.0 * r1(0.5 * h) - r1(h)) / 3.0;
        (8.0 * r2(0.5 * h) - r2(h)) / 7.0
    } else {
        let d = |h: f64| (f(x + h) - f(x - h)) / (2.0 * h);
        let r1 = |h: f64| (4.0 * d(0.5 * h) - d(h)) / 3.0;
        (16.0 * r1(0.5 * h) - r1(h)) / 15.0
    }
}

/// Tracks the worst mismatch over a test and fails on the first entry beyond [`REL`].
struct Checker {
    worst: f64,
    worst_at: String,
    entries: usize,
    nonzero: usize,
    skipped: usize,
    worst_nonzero: f64,
    worst_nonzero_at: String,
}

impl Checker {
    fn new() -> Self {
        Self {
            worst: 0.0,
            worst_at: String::new(),
            entries: 0,
            nonzero: 0,
            skipped: 0,
            worst_nonzero: 0.0,
            worst_nonzero_at: String::new(),
        }
    }

    /// Compares an analytic entry with its difference quotient; `scale` is the entry's natural
    /// size (what it is ~0 against).
    fn check(&mut self, analytic: f64, fd: f64, scale: f64, at: &str) {
        assert!(
            analytic.is_finite() && fd.is_finite(),
            "{at}: {analytic} vs {fd}"
        );
        let size = analytic.abs().max(fd.abs()).max(ZERO * scale);
        let mismatch = (analytic - fd).abs() / size;
        assert!(
            mismatch <= REL,
            "{at}: analytic {analytic:e} vs difference {fd:e} (relative {mismatch:e})"
        );
        self.entries += 1;
        if analytic.abs() > ZERO * scale {
            self.nonzero += 1;
            let own = (analytic - fd).abs() / analytic.abs();
            if own > self.worst_nonzero {
                self.worst_nonzero = own;
                self.worst_nonzero_at = at.to_string();
            }
        }
        if mismatch > self.worst {
            self.worst = mismatch;
            self.worst_at = at.to_string();
        }
    }

    fn report(&self, name: &str) {
        eprintln!(
            "{name}: {} entries ({} non-zero, {} singular skipped), worst relative mismatch \
             {:.3e} at {}",
            self.entries, self.nonzero, self.skipped, self.worst, self.worst_at
        );
        eprintln!(
            "{name}: worst relative mismatch of a non-zero entry {:.3e} at {}",
            self.worst_nonzero, self.worst_nonzero_at
        );
    }
}

/// One operating point of the grid.
#[derive(Debug, Clone, Copy)]
struct Point {
    mass: f64,
    input: Input,
    theta: f64,
}

/// The natural scales of (M, sigma_0, A, D_o): the full silo's mass, rho_b g R_s, the amplitude
/// whose acceleration is g, and the gate's diameter.
fn scales(model: &FlowModel, input: &Input) -> [f64; 4] {
    let w = model.vibration_axis().omega();
    [
        model.initial_mass,
        model.bulk_density * model.gravity * model.radius,
        model.gravity / (w * w),
        input.orifice_diameter,
    ]
}

/// Steps for (M, sigma_0, A, D_o) at a point, and whether each difference must be one-sided (a
/// zero surcharge: the paper's law adds its surcharge term only for sigma_0 > 0). `pressure`
/// is the least column pressure the point sees: with mu(I), mu P bends on the scale of P, which
/// can be a fraction of a pascal under near-weightlessness (Gamma about 1), so the surcharge's
/// step stays below a thousandth of it (and of rho_b g R_s, and at least 1 mPa).
fn steps(p: &Point, scale: &[f64; 4], pressure: f64) -> [(f64, bool); 4] {
    let s0_scale = p.input.surcharge.max(pressure.min(scale[1])).max(1.0);
    [
        (1e-3 * p.mass, false),
        (1e-3 * s0_scale, p.input.surcharge == 0.0),
        (1e-3 * p.input.amplitude.max(scale[2]), false),
        (1e-3 * p.input.orifice_diameter, false),
    ]
}

/// The least column pressure over phases `thetas` at a point \[Pa\].
fn least_pressure(model: &FlowModel, p: &Point, thetas: &[f64]) -> f64 {
    let axis = model.vibration_axis();
    thetas
        .iter()
        .map(|&t| model.pressure_under(p.mass, &p.input.actuation(&axis, t)))
        .fold(f64::INFINITY, f64::min)
}

/// The point with coordinate `j` of (M, sigma_0, A, D_o) set to `x`.
fn moved(p: &Point, j: usize, x: f64) -> Point {
    let mut q = *p;
    match j {
        0 => q.mass = x,
        1 => q.input.surcharge = x,
        2 => q.input.amplitude = x,
        _ => q.input.orifice_diameter = x,
    }
    q
}

fn coordinate(p: &Point, j: usize) -> f64 {
    [
        p.mass,
        p.input.surcharge,
        p.input.amplitude,
        p.input.orifice_diameter,
    ][j]
}

fn flow(model: &FlowModel, p: &Point) -> f64 {
    let axis = model.vibration_axis();
    model.quasi_static_flow_under(p.mass, &p.input.actuation(&axis, p.theta))
}

fn dq_dt(model: &FlowModel, p: &Point, q: f64) -> f64 {
    let axis = model.vibration_axis();
    model.inertial_dq_dt_under(p.mass, q, &p.input.actuation(&axis, p.theta))
}

/// True where the surcharge column has no Taylor expansion: with mu(I), a zero surcharge on a
/// column without pressure (the paper's law below gamma) leaves I infinite, and a surcharge
/// s makes P ~ s, I ~ s^(-1/2), so mu P ~ mu_2 P - O(P^(3/2)) over s of a few mPa. The
/// analytic right derivative is checked against its closed form there instead
/// (`the_surcharge_gain_at_zero_pressure_is_the_right_derivative`).
fn singular_surcharge(model: &FlowModel, p: &Point) -> bool {
    let act = p.input.actuation(&model.vibration_axis(), p.theta);
    !model.rheology.is_constant()
        && p.input.surcharge == 0.0
        && model.pressure_under(p.mass, &act) == 0.0
}

/// A flow rate to measure dQ/dx against: the paper's Beverloo flow through the gate.
fn flow_scale(model: &FlowModel, d_o: f64) -> f64 {
    let area = 0.25 * PI * d_o * d_o;
    let gamma = silo_model::ode::paper_gamma(d_o, model.grain_diameter, model.beverloo_k);
    model.orifice_density * area * (2.0 * model.gravity * gamma).sqrt()
}

/// Every operating point of the grid for one model.
fn grid(model: &FlowModel) -> Vec<Point> {
    let direction = model.vibration_axis().direction;
    // (amplitude, phase): at rest, 0.1 mm (Gamma = 1.006) on either half of the cycle, and
    // 0.12 mm (Gamma = 1.2) at the top of the cycle, where the silo frame's gravity is
    // negative (-2 m/s^2): P is clamped at 0 unless the surcharge holds it up
    let vibrations: &[(f64, f64)] = match direction {
        Direction::Vertical => &[(0.0, 1.0), (1e-4, 1.0), (1e-4, 4.0), (1.2e-4, 0.5 * PI)],
        Direction::Horizontal => &[(0.0, 1.0), (1e-4, 2.5)],
    };
    let mut points = Vec::new();
    // full, half, between the two gates' gamma (4.7 and 9.2 mm), below both
    for &height in &[0.1, 0.05, 0.007, 0.003] {
        for &surcharge in &[0.0, 400.0, 1500.0] {
            for &(amplitude, theta) in vibrations {
                for &orifice_diameter in &[0.010, 0.015] {
                    points.push(Point {
                        mass: mass_at(model, height),
                        input: Input {
                            surcharge,
                            amplitude,
                            orifice_diameter,
                        },
                        theta,
                    });
                }
            }
        }
    }
    points
}

/// Every model of the grid: laws x rheologies x axes x kappa_s (1: eta below saturation for
/// both gates; 10: saturated for the 15 mm gate, not for the 10 mm one).
fn models() -> Vec<(String, FlowModel)> {
    let mut out = Vec::new();
    for (ln, law) in laws() {
        for (rn, rheology) in rheologies() {
            for direction in [Direction::Vertical, Direction::Horizontal] {
                for kappa in [1.0, 10.0] {
                    out.push((
                        format!("{ln}/{rn}/{direction:?}/kappa={kappa}"),
                        model(law, rheology, direction, kappa),
                    ));
                }
            }
        }
    }
    out
}

fn check_flow_point(
    model: &FlowModel,
    p: &Point,
    j: &FlowJacobian,
    name: &str,
    checker: &mut Checker,
) {
    let scale = scales(model, &p.input);
    let q_scale = flow_scale(model, p.input.orifice_diameter);
    let analytic = [j.dq_dm, j.dq_du[0], j.dq_du[1], j.dq_du[2]];
    for (k, &(h, forward)) in steps(p, &scale, least_pressure(model, p, &[p.theta]))
        .iter()
        .enumerate()
    {
        if k == 1 && singular_surcharge(model, p) {
            checker.skipped += 1;
            continue;
        }
        let x = coordinate(p, k);
        let q_at = |y: f64| flow(model, &moved(p, k, y));
        // near an arrest boundary Q ~ sqrt(e) bends fast: shrink the step until Q changes by
        // less than 1 % over it
        let mut h = h;
        let q0 = q_at(x);
        for _ in 0..30 {
            let lo = if forward { x } else { x - h };
            if q0 == 0.0 || (q_at(x + h) - q_at(lo)).abs() <= 1e-2 * q0 {
                break;
            }
            h *= 0.5;
        }
        // no arrest boundary within the stencil: all flowing or all arrested
        let lo = if forward { x } else { x - h };
        let flowing: Vec<bool> = [lo, x, x + h]
            .iter()
            .map(|&y| flow(model, &moved(p, k, y)) > 0.0)
            .collect();
        assert!(
            flowing.iter().all(|&f| f == flowing[0]),
            "{name} {p:?}: the grid point sits on an arrest boundary in coordinate {k}"
        );
        let fd = derivative(&q_at, x, h, forward);
        let at = format!("{name} {p:?} dQ/dx[{k}]");
        checker.check(analytic[k], fd, q_scale / scale[k], &at);
    }
}

#[test]
fn quasi_static_flow_jacobian_matches_finite_differences() {
    let mut checker = Checker::new();
    let (mut flowing, mut arrested) = (0, 0);
    for (name, model) in models() {
        for p in grid(&model) {
            let j = model.flow_jacobian(p.mass, &p.input, p.theta);
            assert_eq!(j.q, flow(&model, &p), "{name} {p:?}");
            if j.q > 0.0 {
                flowing += 1;
            } else {
                arrested += 1;
                assert_eq!((j.dq_dm, j.dq_du), (0.0, [0.0; 3]), "{name} {p:?}");
            }
            check_flow_point(&model, &p, &j, &name, &mut checker);
        }
    }
    checker.report("quasi-static");
    eprintln!("quasi-static: {flowing} flowing points, {arrested} arrested");
    // the grid must mostly flow, or the comparison is empty (the hydrostatic law, and the
    // paper's law with Jop's mu_s = 0.383 > mu_p = 0.26, arrest tall columns)
    assert!(flowing > arrested, "{flowing} flowing, {arrested} arrested");
    assert!(checker.nonzero > checker.entries / 2);
}

#[test]
fn inertial_jacobian_matches_finite_differences() {
    let mut checker = Checker::new();
    for (name, model) in models() {
        // every other point of the grid keeps the test short; the flow rates below cover
        // rest, slower and faster than quasi-static
        for p in grid(&model).iter().step_by(2) {
            let q_scale = flow_scale(&model, p.input.orifice_diameter);
            let q_qs = flow(&model, p);
            let q_ref = if q_qs > 0.0 { q_qs } else { 0.3 * q_scale };
            // (no backflow: with the clamp dQ/dt >= 0 at Q <= 0, Q never goes below 0)
            for q in [0.0, 0.5 * q_ref, 1.5 * q_ref] {
                let (df_dx, df_du) = model.inertial_jacobian(p.mass, q, &p.input, p.theta);
                let scale = scales(&model, &p.input);
                // dQ/dt's scale: (rho_b A_s)^2 / M c Q^2 with Q the gate's Beverloo flow
                let rho_a = model.bulk_density * model.section_area();
                let c = model.outflow_coefficient_for(p.input.orifice_diameter);
                let f1_scale =
                    (rho_a * rho_a / p.mass * c * q_scale * q_scale).max(dq_dt(&model, p, q).abs());
                let at = |what: &str| format!("{name} {p:?} q = {q:e}: {what}");
                // the state's Q column: one-sided at rest (mu(I) has a kink in Q there)
                let hq = 1e-3 * q_scale;
                if q == 0.0 && dq_dt(&model, p, 0.0) == 0.0 && dq_dt(&model, p, hq) < 0.0 {
                    // arrested with a negative balance: the flow stays at rest (no backflow),
                    // so dQ/dt is 0 with all its derivatives, and jumps below 0 for Q > 0
                    assert_eq!(df_dx[1], [0.0, 0.0], "{}", at("arrested"));
                    assert_eq!(df_du[1], [0.0; 3], "{}", at("arrested"));
                    checker.skipped += 1;
                    continue;
                }
                let forward = q == 0.0;
                let fd_q = derivative(&|y| dq_dt(&model, p, y), q, hq, forward);
                checker.check(df_dx[1][1], fd_q, f1_scale / q_scale, &at("d(dQ/dt)/dQ"));
                let fd_mq = derivative(&|y| -y.max(0.0), q, hq, forward);
                checker.check(df_dx[0][1], fd_mq, 1.0, &at("d(dM/dt)/dQ"));
                assert_eq!(df_dx[0][0], 0.0);
                assert_eq!(df_du[0], [0.0; 3]);
                let analytic = [df_dx[1][0], df_du[1][0], df_du[1][1], df_du[1][2]];
                for (k, &(h, fwd)) in steps(p, &scale, least_pressure(&model, p, &[p.theta]))
                    .iter()
                    .enumerate()
                {
                    if k == 1 && singular_surcharge(&model, p) {
                        checker.skipped += 1;
                        continue;
                    }
                    let x = coordinate(p, k);
                    let f = |y: f64| dq_dt(&model, &moved(p, k, y), q);
                    if q <= 0.0 && (f(x - h) == 0.0 || f(x + h) == 0.0) {
                        // the no-backflow clamp (dQ/dt >= 0 at Q <= 0) has a kink here
                        checker.skipped += 1;
                        continue;
                    }
                    let fd = derivative(&f, x, h, fwd);
                    checker.check(analytic[k], fd, f1_scale / scale[k], &at(&format!("[{k}]")));
                }
            }
        }
    }
    checker.report("inertial");
}

/// The mean over the midpoint nodes, as the controller's cycle average should be.
fn node_mean(nodes: usize, f: impl Fn(f64) -> f64) -> f64 {
    (0..nodes)
        .map(|k| f(TAU * (k as f64 + 0.5) / nodes as f64))
        .sum::<f64>()
        / nodes as f64
}

#[test]
fn cycle_averaged_jacobians_match_finite_differences_of_the_averages() {
    let mut checker = Checker::new();
    let nodes = 16;
    let thetas: Vec<f64> = (0..nodes)
        .map(|k| TAU * (k as f64 + 0.5) / nodes as f64)
        .collect();
    for (ln, law) in laws() {
        for (rn, rheology) in rheologies() {
            for direction in [Direction::Vertical, Direction::Horizontal] {
                let model = model(law, rheology, direction, 1.0);
                let name = format!("{ln}/{rn}/{direction:?}");
                for &height in &[0.05, 0.003] {
                    for &surcharge in &[0.0, 300.0] {
                        let p = Point {
                            mass: mass_at(&model, height),
                            input: Input {
                                surcharge,
                                amplitude: 1e-4,
                                orifice_diameter: 0.012,
                            },
                            theta: 0.0,
                        };
                        let scale = scales(&model, &p.input);
                        let q_scale = flow_scale(&model, p.input.orifice_diameter);
                        let mean_q = |p: &Point| {
                            node_mean(nodes, |t| flow(&model, &Point { theta: t, ..*p }))
                        };
                        let j = model.mean_flow_jacobian(p.mass, &p.input, nodes);
                        assert!((j.q - mean_q(&p)).abs() <= 1e-14 * q_scale);
                        let analytic = [j.dq_dm, j.dq_du[0], j.dq_du[1], j.dq_du[2]];
                        for (k, &(h, fwd)) in steps(&p, &scale, least_pressure(&model, &p, &thetas))
                            .iter()
                            .enumerate()
                        {
                            if k == 1 && singular_surcharge(&model, &p) {
                                checker.skipped += 1;
                                continue;
                            }
                            let x = coordinate(&p, k);
                            let fd = derivative(&|y| mean_q(&moved(&p, k, y)), x, h, fwd);
                            let at = format!("{name} {p:?} <dQ/dx[{k}]>");
                            checker.check(analytic[k], fd, q_scale / scale[k], &at);
                        }
                        // the inertial average at the mean flow rate
                        let q = 0.8 * j.q.max(0.1 * q_scale);
                        let lin = model.mean_inertial_linearisation(p.mass, q, &p.input, nodes);
                        let mean_f1 = |p: &Point, q: f64| {
                            node_mean(nodes, |t| dq_dt(&model, &Point { theta: t, ..*p }, q))
                        };
                        let rho_a = model.bulk_density * model.section_area();
                        let c = model.outflow_coefficient_for(p.input.orifice_diameter);
                        let f1_scale = rho_a * rho_a / p.mass * c * q_scale * q_scale;
                        assert!((lin.f[1] - mean_f1(&p, q)).abs() <= 1e-12 * f1_scale);
                        assert_eq!(lin.f[0], -q);
                        let fd_q = derivative(&|y| mean_f1(&p, y), q, 1e-3 * q_scale, false);
                        let at = format!("{name} {p:?} <d(dQ/dt)/dQ>");
                        checker.check(lin.df_dx[1][1], fd_q, f1_scale / q_scale, &at);
                        let analytic = [
                            lin.df_dx[1][0],
                            lin.df_du[1][0],
                            lin.df_du[1][1],
                            lin.df_du[1][2],
                        ];
                        for (k, &(h, fwd)) in steps(&p, &scale, least_pressure(&model, &p, &thetas))
                            .iter()
                            .enumerate()
                        {
                            if k == 1 && singular_surcharge(&model, &p) {
                                checker.skipped += 1;
                                continue;
                            }
                            let x = coordinate(&p, k);
                            let fd = derivative(&|y| mean_f1(&moved(&p, k, y), q), x, h, fwd);
                            let at = format!("{name} {p:?} <d(dQ/dt)/dx[{k}]>");
                            checker.check(analytic[k], fd, f1_scale / scale[k], &at);
                        }
                        let (dx, du) = model.mean_inertial_jacobian(p.mass, q, &p.input, nodes);
                        assert_eq!((dx, du), lin.jacobians());
                    }
                }
            }
        }
    }
    checker.report("cycle-averaged");
}

#[test]
fn averages_at_zero_amplitude_equal_the_instantaneous_jacobians() {
    for (ln, law) in laws() {
        for (rn, rheology) in rheologies() {
            for direction in [Direction::Vertical, Direction::Horizontal] {
                let model = model(law, rheology, direction, 1.0);
                // below gamma, where every law and rheology flows without surcharge
                let mass = mass_at(&model, 0.006);
                for (surcharge, theta) in [(0.0, 0.0), (0.0, 1.0), (0.0, 4.0), (50.0, 1.0)] {
                    let input = Input {
                        surcharge,
                        amplitude: 0.0,
                        orifice_diameter: 0.015,
                    };
                    let at = format!("{ln}/{rn}/{direction:?} {input:?} theta = {theta}");
                    let inst = model.flow_jacobian(mass, &input, theta);
                    if surcharge == 0.0 {
                        assert!(inst.q > 0.0, "{at}");
                    }
                    for nodes in [1, 3, 16] {
                        let mean = model.mean_flow_jacobian(mass, &input, nodes);
                        // bit for bit where the phase does not enter
                        assert_eq!(mean.q, inst.q, "{at}");
                        assert_eq!(mean.dq_dm, inst.dq_dm, "{at}");
                        assert_eq!(mean.dq_du[0], inst.dq_du[0], "{at}");
                        assert_eq!(mean.dq_du[2], inst.dq_du[2], "{at}");
                        let (dx, du) = model.inertial_jacobian(mass, 0.7 * inst.q, &input, theta);
                        let (mdx, mdu) =
                            model.mean_inertial_jacobian(mass, 0.7 * inst.q, &input, nodes);
                        assert_eq!(mdx, dx, "{at}");
                        assert_eq!([mdu[1][0], mdu[1][2]], [du[1][0], du[1][2]], "{at}");
                        match direction {
                            Direction::Horizontal => {
                                // no silo-frame gravity, fluidisation ~ A^2: at A = 0 only the
                                // orifice's sweep acts, dQ/dA = -c_A dQ/dD_o
                                let sweep = model.vibration_axis().sweep;
                                assert!(sweep > 0.0);
                                let expected = -sweep * inst.dq_du[2];
                                assert!(
                                    (inst.dq_du[1] - expected).abs() <= 1e-12 * expected.abs(),
                                    "{at}"
                                );
                                assert_eq!(mean.dq_du[1], inst.dq_du[1], "{at}");
                                assert_eq!(mdu, du, "{at}");
                            }
                            Direction::Vertical => {
                                // the instantaneous gain is ~ sin(theta); a cycle cancels it
                                let peak = model.flow_jacobian(mass, &input, 0.5 * PI).dq_du[1];
                                assert!(peak.abs() > 0.0 || inst.q == 0.0, "{at}");
                                let expected = peak * theta.sin();
                                assert!(
                                    (inst.dq_du[1] - expected).abs() <= 1e-12 * peak.abs(),
                                    "{at}"
                                );
                                if nodes > 1 {
                                    assert!(
                                        mean.dq_du[1].abs() <= 1e-12 * peak.abs(),
                                        "{at}: {}",
                                        mean.dq_du[1]
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn a_tall_column_screens_the_surcharge_a_nearly_empty_one_does_not() {
    let model = model(
        PressureLaw::default(),
        Rheology::Constant { mu: 0.26 },
        Direction::Vertical,
        1.0,
    );
    let input = Input {
        surcharge: 300.0,
        amplitude: 0.0,
        orifice_diameter: 0.015,
    };
    // relative change of Q per kPa of surcharge
    let per_kpa = |height: f64| {
        let j = model.flow_jacobian(mass_at(&model, height), &input, 0.0);
        (j.dq_du[Input::SURCHARGE] * 1000.0 / j.q, j)
    };
    let (tall, jt) = per_kpa(0.1);
    let (empty, je) = per_kpa(0.003);
    eprintln!("dlnQ/dsigma_0 per kPa: tall {tall:.4}, nearly empty {empty:.4}");
    assert!(tall > 0.0 && tall < 0.05, "tall: {tall}");
    assert!(empty > 0.5, "nearly empty: {empty}");
    assert!(empty > 20.0 * tall);
    // and both as the closed form: with mu = mu_p, e = g gamma (or g h below gamma) plus the
    // transmitted share of sigma_0 / rho_b, Q = rho_o A_o sqrt(2 e)
    for (height, j) in [(0.1, jt), (0.003, je)] {
        let share = model.surcharge_transmission(height, input.orifice_diameter, 0.0);
        let e = model.gravity * height.min(model.gamma())
            + share * input.surcharge / model.bulk_density;
        let area = 0.25 * PI * input.orifice_diameter.powi(2);
        let q = model.orifice_density * area * (2.0 * e).sqrt();
        assert!((j.q / q - 1.0).abs() < 1e-12, "{} vs {q}", j.q);
        let dq = q * share / (2.0 * e * model.bulk_density);
        assert!((j.dq_du[Input::SURCHARGE] / dq - 1.0).abs() < 1e-12);
        // Beverloo: above gamma only the screening depends on the height, below it g h too
        let lambda = model.coefficients.screening_length * 2.0 * model.radius;
        let de_dh = if height < model.gamma() {
            model.gravity
        } else {
            0.0
        } - share / lambda * input.surcharge / model.bulk_density;
        let rho_a = model.bulk_density * model.section_area();
        let dq_dm = q * de_dh / (2.0 * e * rho_a);
        assert!(
            (j.dq_dm / dq_dm - 1.0).abs() < 1e-12,
            "{} vs {dq_dm}",
            j.dq_dm
        );
    }
}

#[test]
fn closed_gates_and_arrested_columns_give_zero_gains() {
    let jop = model(
        PressureLaw::default(),
        Rheology::glass_beads(),
        Direction::Vertical,
        1.0,
    );
    let closed = Input {
        surcharge: 300.0,
        amplitude: 1e-4,
        orifice_diameter: 0.0012, // below k d = 1.4 mm
    };
    let mass = mass_at(&jop, 0.05);
    let j = jop.flow_jacobian(mass, &closed, 1.0);
    assert_eq!((j.q, j.dq_dm, j.dq_du), (0.0, 0.0, [0.0; 3]));
    assert_eq!(jop.mean_flow_jacobian(mass, &closed, 8), j);
    // the inertial form stops the flow within 1 ms and nothing else moves it
    let lin = jop.inertial_linearisation(mass, 0.02, &closed, 1.0);
    assert_eq!(lin.f, [-0.02, -20.0]);
    assert_eq!(lin.df_dx, [[0.0, -1.0], [0.0, -1000.0]]);
    assert_eq!(lin.df_du, [[0.0; 3]; 2]);
    // without wall support a tall column arrests: the hydrostatic law at 5 cm
    let hydro = model(
        PressureLaw::Hydrostatic { surcharge: 0.0 },
        Rheology::Constant { mu: 0.26 },
        Direction::Vertical,
        1.0,
    );
    let open = Input {
        surcharge: 0.0,
        amplitude: 0.0,
        orifice_diameter: 0.015,
    };
    let j = hydro.flow_jacobian(mass_at(&hydro, 0.05), &open, 0.0);
    assert_eq!((j.q, j.dq_dm, j.dq_du), (0.0, 0.0, [0.0; 3]));
    assert!(hydro.flow_jacobian(mass_at(&hydro, 0.003), &open, 0.0).q > 0.0);
    // (the paper's law with Jop's mu_s = 0.383 > mu_p = 0.26 dissipates more than gravity
    // gives above about 3 gamma: a tall column arrests too)
    assert_eq!(jop.flow_jacobian(mass, &open, 0.0).q, 0.0);
    // and the quasi-static right-hand side is dM/dt = -Q
    let j = jop.flow_jacobian(mass_at(&jop, 0.006), &open, 0.0);
    let rhs = j.rhs();
    assert!(j.q > 0.0 && j.dq_dm != 0.0);
    assert_eq!(rhs.f, [-j.q]);
    assert_eq!(rhs.df_dx, [[-j.dq_dm]]);
    assert_eq!(rhs.df_du, [[-j.dq_du[0], -j.dq_du[1], -j.dq_du[2]]]);
}

#[test]
fn inputs_give_back_the_scenarios_own_actuation() {
    for direction in [Direction::Vertical, Direction::Horizontal] {
        let mut s = Scenario::paper();
        s.drive.vibration = Some(Vibration {
            direction,
            frequency: 37.0,
            amplitude: Schedule::Constant(2e-4),
        });
        s.drive.piston = Some(silo_model::Piston::Force {
            pressure: Schedule::Points(vec![[0.0, 0.0], [1.0, 800.0]]),
            mass: 0.01,
            preload_time: 0.1,
        });
        s.drive.gate = Some(silo_model::Gate {
            diameter: Schedule::Points(vec![[0.0, 0.015], [1.0, 0.009]]),
        });
        let model = FlowModel::new(&s).unwrap();
        let axis = model.vibration_axis();
        assert_eq!(
            axis,
            VibrationAxis {
                direction,
                frequency: 37.0,
                gain: 1.0,
                sweep: match direction {
                    Direction::Horizontal => 4.0 / std::f64::consts::PI,
                    Direction::Vertical => 0.0,
                },
            }
        );
        for t in [0.0, 0.0123, 0.31, 0.77] {
            let input = model.input(t);
            let mine = input.actuation(&axis, axis.phase(t));
            let theirs = model.actuation(t);
            assert_eq!(input.surcharge, 800.0 * t);
            assert_eq!(input.amplitude, 2e-4);
            assert!(axis.phase(t) >= 0.0 && axis.phase(t) < TAU);
            assert_eq!(mine.surcharge, theirs.surcharge);
            assert_eq!(mine.orifice_diameter, theirs.orifice_diameter);
            assert_eq!(mine.vertical_vibration, theirs.vertical_vibration);
            assert_eq!(mine.horizontal_vibration, theirs.horizontal_vibration);
            let peak = 2e-4 * axis.omega().powi(2);
            assert!((mine.silo_acceleration - theirs.silo_acceleration).abs() <= 1e-12 * peak);
        }
    }
    // no vibration in the scenario: vertical at 50 Hz
    let model = FlowModel::new(&Scenario::paper()).unwrap();
    assert_eq!(model.vibration_axis(), VibrationAxis::default());
    assert_eq!(VibrationAxis::default().frequency, 50.0);
    let u = Input {
        surcharge: 1.0,
        amplitude: 2.0,
        orifice_diameter: 3.0,
    };
    assert_eq!(Input::from_array(u.to_array()), u);
    assert_eq!(u.to_array()[Input::AMPLITUDE], 2.0);
}

#[test]
fn the_surcharge_gain_at_zero_pressure_is_the_right_derivative() {
    // the paper's law below gamma without surcharge: P = 0, I infinite, mu = mu_2; a surcharge
    // s adds P = s (1 - share) / (mu_p b), dissipated at mu_2 as s -> 0+
    let (mu_s, mu_2, i0) = (0.383, 0.643, 0.279);
    let model = model(
        PressureLaw::default(),
        Rheology::Jop { mu_s, mu_2, i0 },
        Direction::Vertical,
        1.0,
    );
    let height = 0.003;
    let mass = mass_at(&model, height);
    let input = Input {
        surcharge: 0.0,
        amplitude: 0.0,
        orifice_diameter: 0.015,
    };
    assert_eq!(
        model.pressure_under(mass, &input.actuation(&VibrationAxis::default(), 0.0)),
        0.0
    );
    let j = model.flow_jacobian(mass, &input, 0.0);
    let share = model.surcharge_transmission(height, input.orifice_diameter, 0.0);
    let e = model.gravity * height;
    let c = model.outflow_coefficient_for(input.orifice_diameter);
    assert!((j.q / (e / c).sqrt() - 1.0).abs() < 1e-14);
    let de_ds0 = (1.0 - mu_2 / 0.26 * (1.0 - share)) / model.bulk_density;
    let expected = j.q / (2.0 * e) * de_ds0;
    let gain = j.dq_du[Input::SURCHARGE];
    assert!(
        (gain / expected - 1.0).abs() < 1e-12,
        "{gain} vs {expected}"
    );
    // forward differences approach it as sqrt(s): far off at 1 Pa, close at 1 uPa
    let q = |s0: f64| {
        let u = Input {
            surcharge: s0,
            ..input
        };
        model.quasi_static_flow_under(mass, &u.actuation(&VibrationAxis::default(), 0.0))
    };
    let error = |h: f64| ((q(h) - q(0.0)) / h / gain - 1.0).abs();
    let (coarse, fine) = (error(1.0), error(1e-6));
    eprintln!("forward differences at 1 Pa and 1 uPa: {coarse:.2e}, {fine:.2e}");
    assert!(coarse > 0.1, "{coarse}");
    assert!(fine < 1e-2 && fine < 1e-2 * coarse, "{fine}");
}

/// A gate shut to within Beverloo's empty annulus k d of closed, or closed, under a surcharge:
/// nothing flows and nothing is transmitted, and the linearisation stays finite (eta and its
/// slope are 0 there, not 0 / 0).
#[test]
fn a_shut_gate_under_a_surcharge_has_a_finite_linearisation() {
    let m = model(
        PressureLaw::default(),
        Rheology::default(),
        Direction::Vertical,
        1.0,
    );
    let k_d = m.beverloo_k * m.grain_diameter;
    for d_o in [0.0, 0.5 * k_d, k_d] {
        assert_eq!(m.surcharge_efficiency(d_o), (0.0, 0.0));
        let input = Input {
            surcharge: 500.0,
            amplitude: 0.0,
            orifice_diameter: d_o,
        };
        let j: FlowJacobian = m.flow_jacobian(mass_at(&m, 0.05), &input, 0.0);
        assert_eq!(j.q, 0.0, "D_o = {d_o}");
        assert!(
            j.dq_dm.is_finite() && j.dq_du.iter().all(|d| d.is_finite()),
            "{j:?}"
        );
    }
}
