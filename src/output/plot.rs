//! PNG plots of a run's time series (plotters, with the DejaVu Sans font shipped in
//! `assets/fonts/`): components of the first Piola–Kirchhoff stress P (Pa) against time (s)
//! and against an engineering strain component F_kl − δ_kl.
//!
//! Degenerate series (one row, constant or all-zero values) are drawn on padded ranges;
//! non-finite values are left out. The path must end in `.png`.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{OutputError, Result, SeriesRow};

/// Registers the shipped font as plotters' `sans-serif` family (once per process).
fn register_font(path: &Path) -> Result<()> {
    if crate::plot_font::register_sans_serif() {
        Ok(())
    } else {
        Err(OutputError::Plot {
            path: path.to_path_buf(),
            message: "the shipped TTF font could not be registered".into(),
        })
    }
}

/// Line colours of the series, in order.
const COLOURS: [RGBColor; 6] = [
    RGBColor(40, 90, 200),
    RGBColor(200, 60, 40),
    RGBColor(30, 150, 70),
    RGBColor(150, 60, 170),
    RGBColor(230, 140, 20),
    RGBColor(60, 60, 60),
];

/// Series with at most this many points also get a marker at every point.
const MARKER_LIMIT: usize = 60;

/// Components (i, j) (0-based) of P with the largest max |P_ij| over the rows, largest first
/// (ties in row-major order), at most 3; components below 10⁻⁶ of the largest (round-off of a
/// zero component) are left out. All zero or no rows: `[(0, 0)]`.
pub fn default_components(rows: &[SeriesRow]) -> Vec<(usize, usize)> {
    let mut peaks: Vec<((usize, usize), f64)> = (0..9)
        .map(|k| {
            let (i, j) = (k / 3, k % 3);
            let m = rows
                .iter()
                .map(|r| r.p[(i, j)].abs())
                .filter(|v| v.is_finite())
                .fold(0.0, f64::max);
            ((i, j), m)
        })
        .collect();
    peaks.sort_by(|a, b| b.1.total_cmp(&a.1));
    let top = peaks[0].1;
    let chosen: Vec<(usize, usize)> = peaks
        .iter()
        .take(3)
        .filter(|(_, m)| top > 0.0 && *m >= 1e-6 * top)
        .map(|(c, _)| *c)
        .collect();
    if chosen.is_empty() {
        vec![(0, 0)]
    } else {
        chosen
    }
}

/// Plots components (i, j) (0-based) of P (Pa) against time (s), one line each, with a legend.
/// An empty `components` plots [`default_components`].
pub fn stress_vs_time(
    path: impl AsRef<Path>,
    rows: &[SeriesRow],
    components: &[(usize, usize)],
) -> Result<()> {
    let path = path.as_ref();
    let components = checked_components(components, rows)?;
    let series: Vec<Series> = components
        .iter()
        .map(|&(i, j)| Series {
            label: format!("P{}{}", i + 1, j + 1),
            points: rows.iter().map(|r| (r.time, r.p[(i, j)])).collect(),
        })
        .collect();
    draw(
        path,
        "First Piola–Kirchhoff stress vs. time",
        "time t (s)",
        "stress P (Pa)",
        &series,
    )
}

/// Plots P_ij (Pa) against the engineering strain F_kl − δ_kl (dimensionless); indices 0-based.
pub fn stress_vs_strain(
    path: impl AsRef<Path>,
    rows: &[SeriesRow],
    component: (usize, usize),
    strain_component: (usize, usize),
) -> Result<()> {
    let path = path.as_ref();
    let (i, j) = checked_components(&[component], rows)?[0];
    let (k, l) = checked_components(&[strain_component], rows)?[0];
    let delta = if k == l { 1.0 } else { 0.0 };
    let series = [Series {
        label: format!("P{}{}", i + 1, j + 1),
        points: rows
            .iter()
            .map(|r| (r.f[(k, l)] - delta, r.p[(i, j)]))
            .collect(),
    }];
    let strain = if k == l {
        format!("F{0}{0} − 1", k + 1)
    } else {
        format!("F{}{}", k + 1, l + 1)
    };
    draw(
        path,
        &format!("P{}{} vs. engineering strain {strain}", i + 1, j + 1),
        &format!("engineering strain {strain} (–)"),
        &format!("stress P{}{} (Pa)", i + 1, j + 1),
        &series,
    )
}

/// Plots the effect outputs called `names` (e.g. bond counts) against time (s), one line each:
/// the run's columns `<effect>.<name>`. Names not in the rows are an error.
pub fn outputs_vs_time(
    path: impl AsRef<Path>,
    rows: &[SeriesRow],
    names: &[&str],
    title: &str,
    y_label: &str,
) -> Result<()> {
    let path = path.as_ref();
    let mut series = Vec::with_capacity(names.len());
    for name in names {
        let points: Option<Vec<(f64, f64)>> = rows
            .iter()
            .map(|r| {
                r.effect_outputs
                    .iter()
                    .find(|(n, _)| n == name)
                    .map(|(_, v)| (r.time, *v))
            })
            .collect();
        let points = points.ok_or_else(|| {
            OutputError::Invalid(format!("no effect output {name:?} in the series"))
        })?;
        series.push(Series {
            label: (*name).to_string(),
            points,
        });
    }
    draw(path, title, "time t (s)", y_label, &series)
}

fn checked_components(
    components: &[(usize, usize)],
    rows: &[SeriesRow],
) -> Result<Vec<(usize, usize)>> {
    if let Some(c) = components.iter().find(|(i, j)| *i > 2 || *j > 2) {
        return Err(OutputError::Invalid(format!(
            "tensor component {c:?} out of range (indices are 0, 1, 2)"
        )));
    }
    Ok(if components.is_empty() {
        default_components(rows)
    } else {
        components.to_vec()
    })
}

/// One line of a plot.
struct Series {
    label: String,
    points: Vec<(f64, f64)>,
}

/// A plotting range covering the finite values, padded by 5 %; a single value c is padded by
/// 5 % of |c| (±1 if c = 0); no finite values give [0, 1].
fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    let scale = lo.abs().max(hi.abs());
    let pad = if span > 1e-12 * scale && span.is_finite() {
        0.05 * span
    } else if scale > 0.0 {
        0.05 * scale
    } else {
        1.0
    };
    let (a, b) = (lo - pad, hi + pad);
    if a.is_finite() && b.is_finite() && a < b {
        (a, b)
    } else {
        (-1.0, 1.0)
    }
}

/// Tick label: plain for moderate magnitudes, exponent notation otherwise.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if (1e-2..1e4).contains(&a) {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    } else {
        let s = format!("{v:.3e}");
        match s.split_once('e') {
            Some((mantissa, exponent)) if mantissa.contains('.') => {
                format!(
                    "{}e{exponent}",
                    mantissa.trim_end_matches('0').trim_end_matches('.')
                )
            }
            _ => s,
        }
    }
}

fn draw(path: &Path, title: &str, x_desc: &str, y_desc: &str, series: &[Series]) -> Result<()> {
    register_font(path)?;
    let err = |e: &dyn std::fmt::Display| OutputError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let root: DrawingArea<BitMapBackend, Shift> =
        BitMapBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let finite = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let (x0, x1) = padded_range(
        series
            .iter()
            .flat_map(|s| s.points.iter().filter(finite).map(|p| p.0)),
    );
    let (y0, y1) = padded_range(
        series
            .iter()
            .flat_map(|s| s.points.iter().filter(finite).map(|p| p.1)),
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 26))
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(100)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&|x| tick(*x))
        .y_label_formatter(&|y| tick(*y))
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()
        .map_err(|e| err(&e))?;
    for (k, s) in series.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let points: Vec<(f64, f64)> = s.points.iter().filter(finite).copied().collect();
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                colour.stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(s.label.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        if points.len() <= MARKER_LIMIT {
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 4, colour.filled())))
                .map_err(|e| err(&e))?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

/// One line of a log–log plot: a label and (x, y) points; points with a non-positive or
/// non-finite coordinate are left out (they have no place on a log axis).
pub struct LogSeries {
    /// Legend text.
    pub label: String,
    /// (x, y) points, joined in order.
    pub points: Vec<(f64, f64)>,
    /// Text written next to each point (e.g. the knob's value); empty: none.
    pub tags: Vec<String>,
}

/// Log–log plot of several series (e.g. relative error against wall time), each point tagged.
/// Errors if no series has a point with both coordinates positive.
pub fn loglog(
    path: impl AsRef<Path>,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[LogSeries],
) -> Result<()> {
    let path = path.as_ref();
    register_font(path)?;
    let err = |e: &dyn std::fmt::Display| OutputError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let ok = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite() && p.0 > 0.0 && p.1 > 0.0;
    let all: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied().filter(ok))
        .collect();
    if all.is_empty() {
        return Err(OutputError::Invalid(
            "nothing to plot on log axes (no positive finite points)".into(),
        ));
    }
    let range = |v: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) = v.fold((f64::INFINITY, 0.0f64), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        });
        (lo / 1.5, hi * 1.5)
    };
    let (x0, x1) = range(&mut all.iter().map(|p| p.0));
    let (y0, y1) = range(&mut all.iter().map(|p| p.1));
    let root: DrawingArea<BitMapBackend, Shift> =
        BitMapBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(100)
        .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&|x| tick(*x))
        .y_label_formatter(&|y| tick(*y))
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()
        .map_err(|e| err(&e))?;
    for (k, s) in series.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let kept: Vec<((f64, f64), &str)> = s
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| ok(p))
            .map(|(i, p)| (*p, s.tags.get(i).map_or("", String::as_str)))
            .collect();
        if kept.is_empty() {
            continue;
        }
        chart
            .draw_series(LineSeries::new(
                kept.iter().map(|(p, _)| *p),
                colour.stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(s.label.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        chart
            .draw_series(
                kept.iter()
                    .map(|(p, _)| Circle::new(*p, 4, colour.filled())),
            )
            .map_err(|e| err(&e))?;
        chart
            .draw_series(kept.iter().filter(|(_, t)| !t.is_empty()).map(|(p, t)| {
                Text::new(
                    t.to_string(),
                    *p,
                    ("sans-serif", 14).into_font().color(&colour),
                )
            }))
            .map_err(|e| err(&e))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}
