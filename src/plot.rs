//! PNG plots with plotters, drawn with the DejaVu Sans font the repository ships
//! (`assets/DejaVuSans.ttf`), so no system font library is needed.
//!
//! Each quantity has one colour in every plot, found from its curve's label ([`colour::of`]):
//! the DEM blue, the model (the ODE) orange (its inertial form brown), Beverloo's rule green, a
//! reference or set point black, LIGGGHTS red, an estimate purple, a drive or actuator cyan,
//! bounds and windows grey. A second curve of the same colour and dash in a panel (LIGGGHTS on
//! one and on two processes) is drawn a shade darker. Each panel's legend is drawn in a column
//! beside it, outside the data, and shows a dashed curve's dashes.

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::coord::Shift;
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

/// The colour of each quantity, the same in every plot.
pub mod colour {
    use plotters::style::RGBColor;

    /// the DEM (silo-dem's flow and masses; a DEM plant)
    pub const DEM: RGBColor = RGBColor(31, 119, 180);
    /// the model: the energy-balance ODE, quasi-static form (and an ODE plant)
    pub const MODEL: RGBColor = RGBColor(255, 127, 14);
    /// the model's inertial form
    pub const MODEL_INERTIAL: RGBColor = RGBColor(140, 86, 75);
    /// Beverloo's rule (drawn dashed)
    pub const BEVERLOO: RGBColor = RGBColor(44, 160, 44);
    /// a reference, such as a controller's set point (drawn dashed)
    pub const REFERENCE: RGBColor = RGBColor(0, 0, 0);
    /// LIGGGHTS
    pub const LIGGGHTS: RGBColor = RGBColor(214, 39, 40);
    /// a rig's measurement
    pub const RIG: RGBColor = RGBColor(0, 0, 128);
    /// an estimate (a controller's estimator)
    pub const ESTIMATE: RGBColor = RGBColor(148, 103, 189);
    /// a drive's schedule or an actuator's value
    pub const DRIVE: RGBColor = RGBColor(23, 190, 207);
    /// limits and windows, such as an actuator's bounds or a fit window
    pub const BOUND: RGBColor = RGBColor(127, 127, 127);
    /// the work of gravity
    pub const GRAVITY_WORK: RGBColor = RGBColor(188, 189, 34);
    /// the energy dissipated in contacts
    pub const DISSIPATED: RGBColor = RGBColor(227, 119, 194);
    /// the energy carried out through the orifice
    pub const OUTFLOW: RGBColor = RGBColor(0, 128, 128);
    /// an energy budget's residual
    pub const RESIDUAL: RGBColor = RGBColor(64, 64, 64);
    /// quantities not named here, in turn
    pub const OTHERS: [RGBColor; 4] = [
        RGBColor(204, 163, 0),
        RGBColor(199, 21, 133),
        RGBColor(50, 160, 160),
        RGBColor(120, 120, 200),
    ];

    /// The colour of the quantity a curve's label names (None: not one of those above). The
    /// first rule that matches wins, so that "Beverloo for the DEM's rho_b" is Beverloo's,
    /// "ODE for the DEM's packing" the model's and "DEM, windowed" the DEM's.
    pub fn of(label: &str) -> Option<RGBColor> {
        let lower = label.to_lowercase();
        let has = |w: &str| lower.contains(w);
        Some(if label.contains("LIGGGHTS") {
            LIGGGHTS
        } else if label.contains("Beverloo") {
            BEVERLOO
        } else if has("reference") || has("setpoint") || has("set point") || has("q_ref") {
            REFERENCE
        } else if has("estimate") {
            ESTIMATE
        } else if has("inertial") {
            MODEL_INERTIAL
        } else if label.contains("ODE") || has("model") {
            MODEL
        } else if label.contains("DEM") || has("silo-dem") {
            DEM
        } else if has("bound") || has("window") {
            BOUND
        } else if has("rig") {
            RIG
        } else if label.starts_with("W_g") {
            GRAVITY_WORK
        } else if label.starts_with("W_D") {
            DISSIPATED
        } else if label.starts_with("E_out") {
            OUTFLOW
        } else if has("residual") {
            RESIDUAL
        } else if ["gate", "piston", "vibration", "surcharge", "amplitude"]
            .iter()
            .any(|w| has(w))
        {
            DRIVE
        } else {
            return None;
        })
    }
}

/// One curve of a time series plot; its colour is its quantity's, found from the label
/// ([`colour::of`]). A curve with an empty label has the colour of the one before it and no
/// legend entry of its own (a second bound line, say).
#[derive(Debug, Clone)]
pub struct Curve {
    /// legend label
    pub label: String,
    /// (x, y) points
    pub points: Vec<(f64, f64)>,
    /// draw dashed (for references such as Beverloo)
    pub dashed: bool,
}

impl Curve {
    /// A solid curve.
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            points,
            dashed: false,
        }
    }

    /// The same curve, dashed.
    #[must_use]
    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }
}

/// One panel: a y axis with its label, and curves.
#[derive(Debug, Clone)]
pub struct Panel {
    /// y-axis label with unit
    pub y_label: String,
    /// curves
    pub curves: Vec<Curve>,
    /// where the legend goes in its column beside the panel (the upper positions: at the top,
    /// the lower ones: at the bottom, the middle ones: in the middle); it never covers data
    pub legend: SeriesLabelPosition,
}

impl Panel {
    /// A panel of curves, its legend at the top of the column beside it.
    pub fn new(y_label: impl Into<String>, curves: Vec<Curve>) -> Self {
        Self {
            y_label: y_label.into(),
            curves,
            legend: SeriesLabelPosition::UpperRight,
        }
    }
}

/// A shaded span of the x axis, such as a fit window, with its legend entry.
#[derive(Debug, Clone)]
pub struct Band {
    /// legend label
    pub label: String,
    /// where it begins on the x axis
    pub from: f64,
    /// where it ends
    pub to: f64,
}

/// A panel with what a plain [`Panel`] does not have: spans of the x axis shaded behind the
/// curves, and a fixed span of the y axis. [`stacked_png`] takes either.
#[derive(Debug, Clone)]
pub struct Framed {
    /// the panel
    pub panel: Panel,
    /// spans of the x axis shaded behind the curves
    pub bands: Vec<Band>,
    /// the y axis's span (None: the curves' range, with 0), padded by 5% each way so that a
    /// curve on a limit stays in sight
    pub y_range: Option<(f64, f64)>,
}

impl From<Panel> for Framed {
    fn from(panel: Panel) -> Self {
        Self {
            panel,
            bands: Vec::new(),
            y_range: None,
        }
    }
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    padded(lo, hi)
}

fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else {
        0.05 * hi.abs().max(1e-12)
    };
    (lo - pad, hi + pad)
}

/// Width of the image \[px\], and of the legend column to the right of each panel.
const WIDTH: u32 = 1250;
const LEGEND_WIDTH: u32 = 270;
const LEGEND_FONT: u32 = 15;
const LEGEND_ROW: i32 = 22;
const MARKER: i32 = 34;

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// The colours of a panel's curves: each its quantity's ([`colour::of`]), a curve like one
/// before it (same colour and dash) a shade darker, an empty label the colour of the curve
/// before it, an unnamed quantity the next of [`colour::OTHERS`].
fn curve_colours(curves: &[Curve]) -> Vec<RGBColor> {
    let mut out: Vec<RGBColor> = Vec::new();
    let mut others = 0;
    for (k, c) in curves.iter().enumerate() {
        if c.label.is_empty()
            && let Some(&last) = out.last()
        {
            out.push(last);
            continue;
        }
        let base = colour::of(&c.label).unwrap_or_else(|| {
            others += 1;
            colour::OTHERS[(others - 1) % colour::OTHERS.len()]
        });
        let twins = (0..k)
            .filter(|&j| {
                !curves[j].label.is_empty()
                    && curves[j].dashed == c.dashed
                    && colour::of(&curves[j].label) == Some(base)
            })
            .count();
        let shade = |v: u8| (f64::from(v) * 0.62f64.powi(twins as i32)).round() as u8;
        out.push(RGBColor(shade(base.0), shade(base.1), shade(base.2)));
    }
    out
}

/// Splits `text` into lines that fit `width` pixels in the legend's font.
fn wrap(area: &Area, text: &str, width: u32) -> Vec<String> {
    let style = TextStyle::from(("sans-serif", LEGEND_FONT).into_font());
    let fits = |s: &str| {
        area.estimate_text_size(s, &style)
            .map_or(s.len() as u32 * 8, |(w, _)| w)
            <= width
    };
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in text.split(' ') {
        let longer = if line.is_empty() {
            word.to_string()
        } else {
            format!("{line} {word}")
        };
        if fits(&longer) || line.is_empty() {
            line = longer;
        } else {
            lines.push(std::mem::replace(&mut line, word.to_string()));
        }
    }
    lines.push(line);
    lines
}

/// A legend entry's marker.
#[derive(Clone, Copy)]
enum Marker {
    /// a curve's line, dashed where the curve is
    Line(RGBColor, bool),
    /// a band's faint box
    Box(RGBColor),
    /// a point with an error bar
    ErrorBar(RGBColor),
    /// a point
    Dot(RGBColor),
}

/// Draws legend entries into `area` (a column beside the data): the markers, drawn as their
/// curves are, with the labels wrapped beside them; at the top, middle or bottom of the column
/// as `at` says.
fn legend(area: &Area, entries: &[(Marker, &str)], at: &SeriesLabelPosition) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    let style = ("sans-serif", LEGEND_FONT).into_font().color(&BLACK);
    let text_x = 8 + MARKER + 8;
    let text_width = LEGEND_WIDTH.saturating_sub(text_x as u32 + 10);
    let wrapped: Vec<Vec<String>> = entries
        .iter()
        .map(|(_, label)| wrap(area, label, text_width))
        .collect();
    let rows = |lines: &[String]| LEGEND_ROW + (lines.len() as i32 - 1) * (LEGEND_ROW - 4) + 4;
    let total: i32 = wrapped.iter().map(|l| rows(l)).sum();
    let height = area.dim_in_pixel().1 as i32;
    let mut y = match at {
        SeriesLabelPosition::LowerLeft
        | SeriesLabelPosition::LowerMiddle
        | SeriesLabelPosition::LowerRight => (height - 50 - total).max(12),
        SeriesLabelPosition::MiddleLeft
        | SeriesLabelPosition::MiddleMiddle
        | SeriesLabelPosition::MiddleRight => ((height - total) / 2).max(12),
        _ => 12,
    };
    for ((marker, _), lines) in entries.iter().zip(&wrapped) {
        let ym = y + LEGEND_ROW / 2;
        let (x0, x1) = (8, 8 + MARKER);
        match *marker {
            Marker::Line(c, dashed) => {
                let stroke = c.stroke_width(2);
                // dashes of 8 px with gaps of 5 px, as the curve's
                let (dash, step) = if dashed { (8, 13) } else { (MARKER, MARKER) };
                let mut x = x0;
                while x < x1 {
                    area.draw(&PathElement::new(
                        vec![(x, ym), ((x + dash).min(x1), ym)],
                        stroke,
                    ))
                    .map_err(e)?;
                    x += step;
                }
            }
            Marker::Box(c) => area
                .draw(&Rectangle::new(
                    [(x0, ym - 7), (x1, ym + 7)],
                    c.mix(0.18).filled(),
                ))
                .map_err(e)?,
            Marker::ErrorBar(c) => {
                area.draw(&PathElement::new(
                    vec![(x0, ym), (x1, ym)],
                    c.stroke_width(2),
                ))
                .map_err(e)?;
                area.draw(&Circle::new((x0 + MARKER / 2, ym), 4, c.filled()))
                    .map_err(e)?;
            }
            Marker::Dot(c) => area
                .draw(&Circle::new((x0 + MARKER / 2, ym), 5, c.filled()))
                .map_err(e)?,
        }
        for (k, line) in lines.iter().enumerate() {
            area.draw_text(line, &style, (text_x, y + 3 + k as i32 * (LEGEND_ROW - 4)))
                .map_err(e)?;
        }
        y += rows(lines);
    }
    Ok(())
}

/// Draws panels (each a [`Panel`] or a [`Framed`] one) stacked vertically, sharing the x axis,
/// into a PNG at `path`; each panel's legend goes in a column to its right.
pub fn stacked_png<P: Clone + Into<Framed>>(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[P],
) -> Result<()> {
    register_font();
    let panels: Vec<Framed> = panels.iter().cloned().map(Into::into).collect();
    let height = 360 * panels.len() as u32 + 60;
    let root = BitMapBackend::new(path, (WIDTH, height)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 26))
        .map_err(|e| err(&e))?;
    let areas = root.split_evenly((panels.len(), 1));
    let (x0, x1) = range(
        panels
            .iter()
            .flat_map(|p| p.panel.curves.iter())
            .flat_map(|c| c.points.iter().map(|p| p.0)),
    );
    for (area, framed) in areas.iter().zip(&panels) {
        let panel = &framed.panel;
        let (plot_area, legend_area) = area.split_horizontally(WIDTH - LEGEND_WIDTH);
        let (y0, y1) = match framed.y_range {
            Some((lo, hi)) => padded(lo, hi),
            None => {
                let (lo, hi) = range(
                    panel
                        .curves
                        .iter()
                        .flat_map(|c| c.points.iter().map(|p| p.1)),
                );
                (lo.min(0.0), hi)
            }
        };
        let mut chart = ChartBuilder::on(&plot_area)
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| err(&e))?;
        for band in &framed.bands {
            let (a, b) = (band.from.max(x0), band.to.min(x1));
            if a < b {
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(a, y0), (b, y1)],
                        colour::BOUND.mix(0.18).filled(),
                    )))
                    .map_err(|e| err(&e))?;
            }
        }
        let colours = curve_colours(&panel.curves);
        for (curve, &c) in panel.curves.iter().zip(&colours) {
            let style = c.stroke_width(2);
            let points = curve.points.iter().copied();
            if curve.dashed {
                chart
                    .draw_series(DashedLineSeries::new(points, 8, 5, style))
                    .map_err(|e| err(&e))?;
            } else {
                chart
                    .draw_series(LineSeries::new(points, style))
                    .map_err(|e| err(&e))?;
            }
        }
        let entries: Vec<(Marker, &str)> = panel
            .curves
            .iter()
            .zip(&colours)
            .filter(|(c, _)| !c.label.is_empty())
            .map(|(c, &col)| (Marker::Line(col, c.dashed), c.label.as_str()))
            .chain(
                framed
                    .bands
                    .iter()
                    .map(|b| (Marker::Box(colour::BOUND), b.label.as_str())),
            )
            .collect();
        legend(&legend_area, &entries, &panel.legend).map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// One row of an effect chart ([`effects_png`]): a measured value with its error, and a
/// prediction of it.
#[derive(Debug, Clone)]
pub struct EffectBar {
    /// the row's label
    pub label: String,
    /// the measured value (the DEM's)
    pub measured: f64,
    /// the half-width of the measured value's error bar
    pub error: f64,
    /// the predicted value (the model's)
    pub predicted: f64,
}

/// A chart of effects, one row per bar: the measured value as a point with its error bar
/// (the DEM's colour) and the prediction as a point (the model's), against a line at 0. `names`
/// are the legend's names of the measured and the predicted values.
pub fn effects_png(
    path: &Path,
    title: &str,
    x_label: &str,
    names: (&str, &str),
    bars: &[EffectBar],
) -> Result<()> {
    register_font();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let height = (34 * bars.len() as u32 + 150).max(300);
    let root = BitMapBackend::new(path, (WIDTH, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    let (x0, x1) = range(
        bars.iter()
            .flat_map(|b| [b.measured - b.error, b.measured + b.error, b.predicted])
            .chain([0.0]),
    );
    let (plot_area, legend_area) = root.split_horizontally(WIDTH - LEGEND_WIDTH);
    let n = bars.len();
    let label_of = |y: &f64| {
        let k = y.round();
        if (y - k).abs() < 1e-6 && k >= 0.0 && (k as usize) < n {
            // the first bar on top
            bars[n - 1 - k as usize].label.clone()
        } else {
            String::new()
        }
    };
    let mut chart = ChartBuilder::on(&plot_area)
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(300)
        .build_cartesian_2d(x0..x1, -0.6..(n as f64 - 0.4))
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_labels(2 * n + 1)
        .y_label_formatter(&label_of)
        .disable_y_mesh()
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 18))
        .draw()
        .map_err(|e| err(&e))?;
    let (y_lo, y_hi) = (-0.6, n as f64 - 0.4);
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(0.0, y_lo), (0.0, y_hi)],
            BLACK.stroke_width(1),
        )))
        .map_err(|e| err(&e))?;
    for (k, b) in bars.iter().enumerate() {
        let y = (n - 1 - k) as f64;
        let dem = colour::DEM;
        chart
            .draw_series([
                PathElement::new(
                    vec![
                        (b.measured - b.error, y + 0.08),
                        (b.measured + b.error, y + 0.08),
                    ],
                    dem.stroke_width(2),
                ),
                PathElement::new(
                    vec![
                        (b.measured - b.error, y - 0.04),
                        (b.measured - b.error, y + 0.2),
                    ],
                    dem.stroke_width(2),
                ),
                PathElement::new(
                    vec![
                        (b.measured + b.error, y - 0.04),
                        (b.measured + b.error, y + 0.2),
                    ],
                    dem.stroke_width(2),
                ),
            ])
            .map_err(|e| err(&e))?;
        chart
            .draw_series([
                Circle::new((b.measured, y + 0.08), 4, dem.filled()),
                Circle::new((b.predicted, y - 0.14), 5, colour::MODEL.filled()),
            ])
            .map_err(|e| err(&e))?;
    }
    let entries = [
        (Marker::ErrorBar(colour::DEM), names.0),
        (Marker::Dot(colour::MODEL), names.1),
    ];
    legend(&legend_area, &entries, &SeriesLabelPosition::UpperRight).map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// One panel per drive of the scenario, its schedule over `times` \[s\]: the surcharge \[Pa\] or
/// the piston's speed \[m/s\], the vibration's Gamma \[-\], the gate's diameter \[mm\]. Empty for a
/// free discharge.
pub fn drive_panels(scenario: &silo_model::Scenario, times: &[f64]) -> Vec<Panel> {
    use silo_model::Piston;
    let d = &scenario.drive;
    let series = |label: &str, f: &dyn Fn(f64) -> f64| {
        Curve::new(label, times.iter().map(|&t| (t, f(t))).collect())
    };
    let mut panels = Vec::new();
    match &d.piston {
        Some(Piston::Force { pressure, .. }) => panels.push(Panel::new(
            "surcharge [Pa]",
            vec![series("piston, force control", &|t| pressure.value(t))],
        )),
        Some(Piston::Velocity { speed, .. }) => panels.push(Panel::new(
            "piston speed [m/s]",
            vec![series("piston, velocity control", &|t| speed.value(t))],
        )),
        None => {}
    }
    if let Some(v) = &d.vibration {
        let g = scenario.gravity;
        panels.push(Panel::new(
            "vibration Gamma [-]",
            vec![series(
                &format!("vibration, {:?}, {} Hz", v.direction, v.frequency).to_lowercase(),
                &|t| v.gamma(t, g),
            )],
        ));
    }
    if let Some(gate) = &d.gate {
        panels.push(Panel::new(
            "gate D_o [mm]",
            vec![series("gate", &|t| 1e3 * gate.diameter.value(t))],
        ));
    }
    panels
}

#[cfg(test)]
mod tests {
    use super::{Curve, colour, curve_colours};

    #[test]
    fn a_quantity_has_one_colour_in_every_plot() {
        for (label, c) in [
            ("Beverloo, C = 0.58, k = 1.4", colour::BEVERLOO),
            (
                "Beverloo, C = 0.58, k = 1.4, the DEM's rho_b = 1059 kg/m^3",
                colour::BEVERLOO,
            ),
            ("ODE, quasi-static", colour::MODEL),
            ("ODE, quasi-static, the DEM's rho_b and M_0", colour::MODEL),
            ("ODE plant, mean over each sample", colour::MODEL),
            ("ODE, inertial", colour::MODEL_INERTIAL),
            ("DEM, windowed", colour::DEM),
            ("silo-dem", colour::DEM),
            ("DEM plant", colour::DEM),
            ("LIGGGHTS, 2 processes", colour::LIGGGHTS),
            ("reference Q_ref", colour::REFERENCE),
            ("setpoint Q_ref", colour::REFERENCE),
            ("estimated by the filter", colour::ESTIMATE),
            ("gate", colour::DRIVE),
            ("bounds [8, 20]", colour::BOUND),
        ] {
            assert_eq!(colour::of(label), Some(c), "{label}");
        }
        assert_eq!(colour::of("something else"), None);
    }

    #[test]
    fn a_second_curve_of_a_quantity_is_a_shade_darker() {
        let c = |label: &str| Curve::new(label, vec![]);
        let colours = curve_colours(&[
            c("LIGGGHTS, 1 process"),
            c("LIGGGHTS, 2 processes"),
            c("DEM, in the silo"),
            c("DEM, discharged").dashed(),
            c("bounds"),
            c(""),
        ]);
        assert_eq!(colours[0], colour::LIGGGHTS);
        assert_ne!(colours[1], colour::LIGGGHTS);
        // a dashed twin is told apart by its dashes
        assert_eq!(colours[2], colour::DEM);
        assert_eq!(colours[3], colour::DEM);
        assert_eq!(colours[5], colour::BOUND);
    }
}
