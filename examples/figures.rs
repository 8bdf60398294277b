//! The figures of `docs/validation.md` and the README, drawn with the repository's own plotting
//! code (`silo::plot`) from the CSV files the runs write:
//!
//! * `model_discharge.png` — the paper's silo: M(t) and Q(t) of the ODE in both forms beside
//!   Beverloo (solved here; the same plot `silo run` draws).
//! * `silo_mini_discharge.png` — silo-mini: the discharged mass and Q(t) of silo-dem (the trace
//!   of `cargo run --release --example silo_mini -- --trace F`), of LIGGGHTS with one and two
//!   processes (`bench/silo-mini/liggghts_discharge_np*.csv`), and of the ODE with its default
//!   parameters, with the fit window [0.1, 0.5] s marked.
//! * `drive_effects.png` — each validation effect of a drive on Q, DEM (with twice its scatter
//!   as the error bar) against the calibrated ODE (`effects.csv` of
//!   `cargo run --release --example drive_sweep -- --jobs 2`, or of `silo fit`).
//! * `mpc_dem.png` — the MPC on the DEM plant (`trace.csv` of
//!   `cargo run --release --example mpc_dem -- --actuator gate`): the DEM's flow over 0.1 s
//!   windows against the setpoint, and the gate.
//!
//! `cargo run --release --example figures -- [--dem-trace F] [--effects F] [--mpc-trace F]
//! [--out docs/img]`. A figure whose input is missing is not drawn, with a line that says which
//! command makes the input; the run fails if no figure could be drawn.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Parser;
use silo::plot::{Band, Curve, EffectBar, Framed, Panel, effects_png, stacked_png};
use silo::silo_model::{FlowModel, OdeForm, Scenario, beverloo};

#[derive(Parser)]
struct Args {
    /// silo-dem's silo-mini trace (`silo_mini --trace F`)
    #[arg(long, default_value = "target/silo_mini/trace.csv")]
    dem_trace: PathBuf,
    /// the effect checks of a drive sweep (`drive_sweep` writes `effects.csv` into its folder)
    #[arg(long, default_value = "target/drive_sweep/effects.csv")]
    effects: PathBuf,
    /// the closed-loop trace of `mpc_dem`
    #[arg(long, default_value = "target/mpc_dem/trace.csv")]
    mpc_trace: PathBuf,
    /// where the PNG files go
    #[arg(long, default_value = "docs/img")]
    out: PathBuf,
}

/// Columns of a CSV file by header name.
struct Table {
    headers: Vec<String>,
    rows: Vec<Vec<String>>,
    path: PathBuf,
}

impl Table {
    fn read(path: &Path) -> Result<Self> {
        let mut r = csv::Reader::from_path(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let headers = r.headers()?.iter().map(String::from).collect();
        let rows = r
            .records()
            .map(|rec| rec.map(|r| r.iter().map(String::from).collect()))
            .collect::<std::result::Result<_, _>>()
            .with_context(|| format!("malformed CSV {}", path.display()))?;
        Ok(Self {
            headers,
            rows,
            path: path.to_path_buf(),
        })
    }

    fn index(&self, name: &str) -> Result<usize> {
        self.headers
            .iter()
            .position(|h| h == name)
            .with_context(|| format!("{}: no column `{name}`", self.path.display()))
    }

    /// The column `name` as numbers.
    fn column(&self, name: &str) -> Result<Vec<f64>> {
        let k = self.index(name)?;
        self.rows
            .iter()
            .enumerate()
            .map(|(i, r)| {
                r[k].parse::<f64>().with_context(|| {
                    format!(
                        "{}, row {}: `{name}` = {:?}",
                        self.path.display(),
                        i + 2,
                        r[k]
                    )
                })
            })
            .collect()
    }

    /// The column `name` as text.
    fn text(&self, name: &str) -> Result<Vec<String>> {
        let k = self.index(name)?;
        Ok(self.rows.iter().map(|r| r[k].clone()).collect())
    }
}

fn curve(label: &str, points: Vec<(f64, f64)>, dashed: bool) -> Curve {
    Curve {
        label: label.into(),
        points,
        dashed,
    }
}

/// Q(t) = (m(t) - m(t - window)) / window from a discharged mass sampled at `t` \[s\], \[kg\].
fn windowed_flow(t: &[f64], m: &[f64], window: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for i in 0..t.len() {
        if let Some(j) = (0..i).rev().find(|&j| t[i] - t[j] >= window - 1e-9) {
            out.push((t[i], (m[i] - m[j]) / (t[i] - t[j])));
        }
    }
    out
}

/// The paper's silo, as `silo run` draws it.
fn model_discharge(out: &Path) -> Result<()> {
    let dir = tempfile::tempdir()?;
    let forms = [OdeForm::QuasiStatic, OdeForm::Inertial];
    silo::model_job::run(&Scenario::paper(), &forms, dir.path())?;
    std::fs::copy(
        dir.path().join("discharge.png"),
        out.join("model_discharge.png"),
    )?;
    Ok(())
}

/// silo-mini: silo-dem, LIGGGHTS (1 and 2 processes) and the ODE.
fn silo_mini(dem_trace: &Path, out: &Path) -> Result<()> {
    let dem = Table::read(dem_trace)?;
    let phase = dem.text("phase")?;
    let keep: Vec<bool> = phase.iter().map(|p| p == "discharge").collect();
    let pick = |v: Vec<f64>| -> Vec<f64> {
        v.into_iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(x, _)| x)
            .collect()
    };
    let t = pick(dem.column("t [s]")?);
    let m = pick(dem.column("mass_out [kg]")?);
    if t.len() < 10 {
        bail!("{}: fewer than 10 discharge samples", dem_trace.display());
    }
    let t_end = *t.last().unwrap();
    // silo-dem's Q column is over its flow window; LIGGGHTS' is made alike from its mass
    let window = 0.05;
    let mut m_curves = vec![curve(
        "silo-dem",
        t.iter().copied().zip(m.iter().copied()).collect(),
        false,
    )];
    let mut q_curves = vec![curve("silo-dem", windowed_flow(&t, &m, window), false)];
    let bench = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/silo-mini");
    for (np, label) in [(1, "LIGGGHTS, 1 process"), (2, "LIGGGHTS, 2 processes")] {
        let lig = Table::read(&bench.join(format!("liggghts_discharge_np{np}.csv")))?;
        let (lt, lm) = (lig.column("t_s")?, lig.column("m_out_kg")?);
        m_curves.push(curve(
            label,
            lt.iter().copied().zip(lm.iter().copied()).collect(),
            false,
        ));
        q_curves.push(curve(label, windowed_flow(&lt, &lm, window), false));
    }
    // the ODE with the scenario's default parameters, from the opening
    let s = Scenario::silo_mini();
    let model = FlowModel::new(&s)?;
    let sol = model.solve(OdeForm::QuasiStatic, &s.solver)?;
    let ode: Vec<_> = sol.samples.iter().filter(|x| x.t <= t_end).collect();
    m_curves.push(curve(
        "ODE (quasi-static, default parameters)",
        ode.iter().map(|x| (x.t, x.discharged)).collect(),
        false,
    ));
    q_curves.push(curve(
        "ODE (quasi-static, default parameters)",
        ode.iter().map(|x| (x.t, x.q)).collect(),
        false,
    ));
    let q_b = beverloo::flow_rate(
        s.model.beverloo_c,
        s.fill.bulk_density,
        s.gravity,
        s.silo.orifice_diameter,
        s.model.beverloo_k,
        s.grains.diameter,
    );
    q_curves.push(curve(
        &format!(
            "Beverloo, C = {}, k = {}",
            s.model.beverloo_c, s.model.beverloo_k
        ),
        vec![(0.0, q_b), (t_end, q_b)],
        true,
    ));
    // the window over which Q is fitted, shaded in both panels
    let window_band = || Band {
        label: "fit window [0.1, 0.5] s".into(),
        from: 0.1,
        to: 0.5,
    };
    let panels = [
        Framed {
            panel: Panel {
                y_label: "discharged mass [kg]".into(),
                curves: m_curves,
                legend: plotters::prelude::SeriesLabelPosition::UpperRight,
            },
            bands: vec![window_band()],
            y_range: None,
        },
        Framed {
            panel: Panel {
                y_label: format!("Q over {window} s [kg/s]"),
                curves: q_curves,
                legend: plotters::prelude::SeriesLabelPosition::UpperRight,
            },
            bands: vec![window_band()],
            y_range: None,
        },
    ];
    stacked_png(
        &out.join("silo_mini_discharge.png"),
        "silo-mini: silo-dem, LIGGGHTS and the ODE",
        "time since the opening t [s]",
        &panels,
    )
}

/// Each validation effect: the DEM's with twice its scatter, the calibrated ODE's.
fn drive_effects(effects: &Path, out: &Path) -> Result<()> {
    let e = Table::read(effects)?;
    let (runs, windows) = (e.text("run")?, e.text("window")?);
    let (dem, ode, scatter) = (
        e.column("effect_dem [-]")?,
        e.column("effect_ode [-]")?,
        e.column("scatter [-]")?,
    );
    let bars: Vec<EffectBar> = (0..runs.len())
        .map(|i| EffectBar {
            label: format!("{} ({})", runs[i], windows[i]),
            measured: 100.0 * dem[i],
            error: 200.0 * scatter[i],
            predicted: 100.0 * ode[i],
        })
        .collect();
    if bars.is_empty() {
        bail!("{}: no effect checked", effects.display());
    }
    effects_png(
        &out.join("drive_effects.png"),
        "drive effects on Q: DEM (bar: twice its scatter) against the calibrated ODE",
        "effect on Q [%]",
        ("DEM", "ODE"),
        &bars,
    )
}

/// The MPC on the DEM plant: the flow over 0.1 s windows, the setpoint, the gate.
fn mpc_dem(trace: &Path, out: &Path) -> Result<()> {
    let c = Table::read(trace)?;
    let t = c.column("t [s]")?;
    // from `from` [s] on (a windowed flow once its first window is whole)
    let series = |name: &str, scale: f64, from: f64| -> Result<Vec<(f64, f64)>> {
        Ok(t.iter()
            .zip(c.column(name)?)
            .filter(|(t, _)| **t >= from - 1e-9)
            .map(|(t, y)| (*t, scale * y))
            .collect())
    };
    let panels = [
        Panel {
            y_label: "flow rate Q [kg/s]".into(),
            curves: vec![
                curve(
                    "DEM, over 0.1 s windows",
                    series("Q_dem_0.1s [kg/s]", 1.0, 0.1)?,
                    false,
                ),
                curve(
                    "estimated by the filter",
                    series("Q_estimated [kg/s]", 1.0, 0.02)?,
                    false,
                ),
                curve("setpoint Q_ref", series("Q_ref [kg/s]", 1.0, 0.0)?, true),
            ],
            legend: plotters::prelude::SeriesLabelPosition::LowerLeft,
        },
        Panel {
            y_label: "gate D_o [mm]".into(),
            curves: vec![curve("gate", series("gate [m]", 1e3, 0.0)?, false)],
            legend: plotters::prelude::SeriesLabelPosition::UpperRight,
        },
    ];
    // the gate's axis spans its bounds (mpc_dem's gate moves in 8-20 mm)
    let panels = [
        Framed::from(panels[0].clone()),
        Framed {
            y_range: Some((8.0, 20.0)),
            ..Framed::from(panels[1].clone())
        },
    ];
    stacked_png(
        &out.join("mpc_dem.png"),
        "MPC on the DEM plant (silo-mini, gate 8-20 mm)",
        "time since the opening t [s]",
        &panels,
    )
}

fn main() -> Result<()> {
    let args = Args::parse();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut drawn = 0;
    let mut report = |name: &str, result: Result<()>, makes: &str| match result {
        Ok(()) => {
            println!("{name} = {}", args.out.join(name).display());
            drawn += 1;
        }
        Err(e) => eprintln!("{name}: not drawn: {e:#} (made by: {makes})"),
    };
    report("model_discharge.png", model_discharge(&args.out), "-");
    report(
        "silo_mini_discharge.png",
        silo_mini(&args.dem_trace, &args.out),
        "cargo run --release --example silo_mini -- --trace target/silo_mini/trace.csv",
    );
    report(
        "drive_effects.png",
        drive_effects(&args.effects, &args.out),
        "cargo run --release --example drive_sweep -- --jobs 2",
    );
    report(
        "mpc_dem.png",
        mpc_dem(&args.mpc_trace, &args.out),
        "cargo run --release --example mpc_dem -- --actuator gate",
    );
    if drawn == 0 {
        bail!("no figure drawn");
    }
    Ok(())
}
