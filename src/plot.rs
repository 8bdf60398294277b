//! PNG plots with plotters, drawn with the DejaVu Sans font the repository ships
//! (`assets/DejaVuSans.ttf`), so no system font library is needed.

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use plotters::style::FontStyle;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // the bytes are a valid TrueType font compiled into the binary
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One curve of a time series plot.
#[derive(Debug, Clone)]
pub struct Curve {
    /// legend label
    pub label: String,
    /// (x, y) points
    pub points: Vec<(f64, f64)>,
    /// draw dashed (for references such as Beverloo)
    pub dashed: bool,
}

/// One panel: a title, axis labels and curves.
#[derive(Debug, Clone)]
pub struct Panel {
    /// y-axis label with unit
    pub y_label: String,
    /// curves
    pub curves: Vec<Curve>,
    /// where the legend goes
    pub legend: SeriesLabelPosition,
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else {
        0.05 * hi.abs().max(1e-12)
    };
    (lo - pad, hi + pad)
}

/// Draws panels stacked vertically, sharing the x axis, into a PNG at `path`.
pub fn stacked_png(path: &Path, title: &str, x_label: &str, panels: &[Panel]) -> Result<()> {
    register_font();
    let height = 360 * panels.len() as u32 + 60;
    let root = BitMapBackend::new(path, (1000, height)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 26))
        .map_err(|e| err(&e))?;
    let areas = root.split_evenly((panels.len(), 1));
    let (x0, x1) = range(
        panels
            .iter()
            .flat_map(|p| p.curves.iter())
            .flat_map(|c| c.points.iter().map(|p| p.0)),
    );
    for (area, panel) in areas.iter().zip(panels) {
        let (y0, y1) = range(
            panel
                .curves
                .iter()
                .flat_map(|c| c.points.iter().map(|p| p.1)),
        );
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, y0.min(0.0)..y1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| err(&e))?;
        for (k, curve) in panel.curves.iter().enumerate() {
            let colour = COLOURS[k % COLOURS.len()];
            let style = colour.stroke_width(2);
            let series = if curve.dashed {
                chart.draw_series(DashedLineSeries::new(
                    curve.points.iter().copied(),
                    8,
                    6,
                    style,
                ))
            } else {
                chart.draw_series(LineSeries::new(curve.points.iter().copied(), style))
            };
            series
                .map_err(|e| err(&e))?
                .label(curve.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        }
        chart
            .configure_series_labels()
            .position(panel.legend.clone())
            .label_font(("sans-serif", 16))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// One panel per drive of the scenario, its schedule over `times` [s]: the surcharge [Pa] or
/// the piston's speed [m/s], the vibration's Gamma [-], the gate's diameter [mm]. Empty for a
/// free discharge.
pub fn drive_panels(scenario: &silo_model::Scenario, times: &[f64]) -> Vec<Panel> {
    use silo_model::Piston;
    let d = &scenario.drive;
    let series = |label: &str, f: &dyn Fn(f64) -> f64| Curve {
        label: label.to_string(),
        points: times.iter().map(|&t| (t, f(t))).collect(),
        dashed: false,
    };
    let mut panels = Vec::new();
    match &d.piston {
        Some(Piston::Force { pressure, .. }) => panels.push(Panel {
            y_label: "surcharge [Pa]".into(),
            curves: vec![series("piston, force control", &|t| pressure.value(t))],
            legend: SeriesLabelPosition::UpperRight,
        }),
        Some(Piston::Velocity { speed, .. }) => panels.push(Panel {
            y_label: "piston speed [m/s]".into(),
            curves: vec![series("piston, velocity control", &|t| speed.value(t))],
            legend: SeriesLabelPosition::UpperRight,
        }),
        None => {}
    }
    if let Some(v) = &d.vibration {
        let g = scenario.gravity;
        panels.push(Panel {
            y_label: "vibration Gamma [-]".into(),
            curves: vec![series(
                &format!("{:?}, {} Hz", v.direction, v.frequency).to_lowercase(),
                &|t| v.gamma(t, g),
            )],
            legend: SeriesLabelPosition::UpperRight,
        });
    }
    if let Some(gate) = &d.gate {
        panels.push(Panel {
            y_label: "gate D_o [mm]".into(),
            curves: vec![series("gate", &|t| 1e3 * gate.diameter.value(t))],
            legend: SeriesLabelPosition::UpperRight,
        });
    }
    panels
}
