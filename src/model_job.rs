//! The model job: solve a scenario's flow-rate ODE (quasi-static, inertial or both), put
//! Beverloo's rule beside it, and write the trace CSVs, a summary and a plot.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use silo_model::ode::{C_ENERGY, Solution};
use silo_model::{FlowModel, OdeForm, Scenario, beverloo};

use crate::output::{Summary, write_csv};
use crate::plot::{Curve, Panel, stacked_png};

/// Header of a model trace, every column with its unit.
pub const TRACE_HEADER: [&str; 22] = [
    "t [s]",
    "mass [kg]",
    "discharged [kg]",
    "q [kg/s]",
    "q_beverloo [kg/s]",
    "height [m]",
    "pressure [Pa]",
    "inertial_number [-]",
    "mu [-]",
    "radicand [m]",
    "W_g [W]",
    "dK_in/dt [W]",
    "W_out [W]",
    "W_D [W]",
    "residual [W]",
    "W_p [W]",
    "W_v [W]",
    "surcharge [Pa]",
    "piston_force [N]",
    "orifice_diameter [m]",
    "silo_acceleration [m/s^2]",
    "gamma_vibration [-]",
];

/// What a model job produced.
#[derive(Debug)]
pub struct ModelReport {
    /// the folder written
    pub dir: PathBuf,
    /// the solutions, one per form
    pub solutions: Vec<Solution>,
    /// the `name = value` summary (also in `summary.txt`)
    pub summary: Summary,
}

/// The flow rate halfway through a solution (first sample with M <= M_0 / 2), if reached.
pub fn mid_flow(solution: &Solution, initial_mass: f64) -> Option<f64> {
    solution
        .samples
        .iter()
        .find(|s| s.mass <= 0.5 * initial_mass)
        .map(|s| s.q)
}

/// A form's legend label (which gives its colour, the same in every plot).
pub fn form_label(form: OdeForm) -> &'static str {
    match form {
        OdeForm::QuasiStatic => "ODE, quasi-static",
        OdeForm::Inertial => "ODE, inertial",
    }
}

fn form_tag(form: OdeForm) -> &'static str {
    match form {
        OdeForm::QuasiStatic => "quasi_static",
        OdeForm::Inertial => "inertial",
    }
}

/// Solves `scenario` in each of `forms` and writes into `dir`:
/// `trace_<form>.csv`, `summary.txt`, `discharge.png` and the resolved `scenario.toml`.
pub fn run(scenario: &Scenario, forms: &[OdeForm], dir: &Path) -> Result<ModelReport> {
    let model = FlowModel::new(scenario)?;
    let q_bev = beverloo::flow_rate(
        scenario.model.beverloo_c,
        scenario.fill.bulk_density,
        scenario.gravity,
        scenario.silo.orifice_diameter,
        scenario.model.beverloo_k,
        scenario.grains.diameter,
    );
    std::fs::write(dir.join("scenario.toml"), scenario.to_toml_string())
        .with_context(|| format!("cannot write {}", dir.display()))?;

    let mut summary = Summary::default();
    summary
        .text("scenario", &scenario.name)
        .num("initial_mass_kg", model.initial_mass)
        .num("gamma_m", model.gamma())
        .num("C_energy", C_ENERGY)
        .num("Q_beverloo_kg_s", q_bev);
    let mut solutions = Vec::new();
    let mut m_curves = Vec::new();
    let mut q_curves = Vec::new();
    for &form in forms {
        let sol = model.solve(form, &scenario.solver)?;
        let tag = form_tag(form);
        let rows: Vec<Vec<f64>> = sol
            .samples
            .iter()
            .map(|s| {
                vec![
                    s.t,
                    s.mass,
                    s.discharged,
                    s.q,
                    q_bev,
                    s.height,
                    s.pressure,
                    s.inertial_number,
                    s.mu,
                    s.radicand,
                    s.powers.gravity,
                    s.powers.kinetic_rate,
                    s.powers.outflow,
                    s.powers.dissipation,
                    s.powers.residual(),
                    s.powers.forcing,
                    s.powers.vibration,
                    s.actuation.surcharge,
                    s.piston_force,
                    s.actuation.orifice_diameter,
                    s.actuation.silo_acceleration,
                    scenario
                        .drive
                        .vibration
                        .as_ref()
                        .map_or(0.0, |v| v.gamma(s.t, scenario.gravity)),
                ]
            })
            .collect();
        write_csv(&dir.join(format!("trace_{tag}.csv")), &TRACE_HEADER, &rows)?;
        let worst = sol
            .samples
            .iter()
            .filter(|s| s.powers.gravity > 0.0)
            .map(|s| {
                s.powers.residual().abs()
                    / (s.powers.gravity + s.powers.forcing + s.powers.vibration.abs())
            })
            .fold(0.0, f64::max);
        summary
            .text(&format!("{tag}_stop"), sol.stop.as_str())
            .num(&format!("{tag}_stop_time_s"), sol.stop_time)
            .num(
                &format!("{tag}_Q_mid_kg_s"),
                mid_flow(&sol, model.initial_mass).unwrap_or(f64::NAN),
            )
            .num(&format!("{tag}_max_residual_over_W_g"), worst)
            .text(&format!("{tag}_rhs_evaluations"), sol.stats.rhs_evaluations);
        let label = form_label(form);
        m_curves.push(Curve::new(
            label,
            sol.samples.iter().map(|s| (s.t, s.mass)).collect(),
        ));
        q_curves.push(Curve::new(
            label,
            sol.samples.iter().map(|s| (s.t, s.q)).collect(),
        ));
        solutions.push(sol);
    }
    let t_max = solutions.iter().map(|s| s.stop_time).fold(0.0, f64::max);
    q_curves.push(
        Curve::new(
            format!(
                "Beverloo, C = {}, k = {}",
                scenario.model.beverloo_c, scenario.model.beverloo_k
            ),
            vec![(0.0, q_bev), (t_max, q_bev)],
        )
        .dashed(),
    );
    let mut panels = vec![
        Panel::new("mass in the silo M [kg]", m_curves),
        Panel::new("flow rate Q [kg/s]", q_curves),
    ];
    let times: Vec<f64> = solutions
        .first()
        .map(|s| s.samples.iter().map(|x| x.t).collect())
        .unwrap_or_default();
    panels.extend(crate::plot::drive_panels(scenario, &times));
    stacked_png(
        &dir.join("discharge.png"),
        &format!("silo discharge: {}", scenario.name),
        "t [s]",
        &panels,
    )?;
    summary.write(&dir.join("summary.txt"))?;
    Ok(ModelReport {
        dir: dir.to_path_buf(),
        solutions,
        summary,
    })
}
