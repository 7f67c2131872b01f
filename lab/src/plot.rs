//! The paper's Figures 6 and 7 (twist angle and skew trolley displacement
//! against time, all controllers on shared axes) and a panel each for the
//! feedback gains F and the Lyapunov matrix P; a run's report adds the
//! histogram of the loop's round trip. PNG or SVG by the extension.

use std::path::Path;

use anyhow::{bail, Context};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::experiment::Run;

use commission::figure::register_font;

const COLORS: [RGBColor; 5] = [
    RGBColor(120, 120, 120),
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
];

/// Draws the figure for `runs` of the scenario `title` into `path`.
pub fn draw(path: &Path, title: &str, runs: &[Run]) -> anyhow::Result<()> {
    draw_with(path, title, runs, None)
}

/// A report's latency panel: what is measured, and its values per run.
#[derive(Debug, Clone, Copy)]
pub struct Latency<'a> {
    /// The panel's caption (what the latency is, from where to where).
    pub caption: &'a str,
    /// Each run's values, ns, in the runs' order.
    pub per_run_ns: &'a [Vec<u64>],
}

/// Draws a run's report: the figure's panels and, below, a histogram of
/// each run's latency (the loop's round trip over Zenoh, or the control
/// law's step time in-process).
pub fn draw_report(
    path: &Path,
    title: &str,
    runs: &[Run],
    latency: Latency<'_>,
) -> anyhow::Result<()> {
    draw_with(path, title, runs, Some(latency))
}

fn draw_with(
    path: &Path,
    title: &str,
    runs: &[Run],
    latency: Option<Latency<'_>>,
) -> anyhow::Result<()> {
    register_font()?;
    let size = (1400, if latency.is_some() { 2100 } else { 1750 });
    match path.extension().and_then(|e| e.to_str()) {
        Some("png") => draw_on(
            BitMapBackend::new(path, size).into_drawing_area(),
            title,
            runs,
            latency,
        ),
        Some("svg") => draw_on(
            SVGBackend::new(path, size).into_drawing_area(),
            title,
            runs,
            latency,
        ),
        _ => bail!(
            "--plot {}: the file must end in .png or .svg",
            path.display()
        ),
    }
    .with_context(|| format!("drawing {}", path.display()))
}

type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>, bool);

fn draw_on<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    runs: &[Run],
    latency: Option<Latency<'_>>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
    let root = root
        .titled(title, ("sans-serif", 26))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let panels = root.split_evenly((if latency.is_some() { 6 } else { 5 }, 1));
    // The twist settles in the first seconds of a run that goes on for
    // tens: the angle and the couple are drawn whole (left) and over the
    // transient (right, transient_window_s).
    let transient_s = transient_window_s(runs);
    let (angle_whole, angle_transient) =
        panels[0].split_horizontally(plotters::style::RelativeSize::Width(0.5));
    let (command_whole, command_transient) =
        panels[1].split_horizontally(plotters::style::RelativeSize::Width(0.5));
    let color = |i: usize| COLORS[i % COLORS.len()];
    let series = |f: &dyn Fn(&crate::experiment::Point) -> f64, r: &Run| -> Vec<(f64, f64)> {
        r.points.iter().map(|p| (p.time_s, f(p))).collect()
    };
    let mut angle = Vec::new();
    let mut displacement = Vec::new();
    let mut rope = Vec::new();
    let mut gains = Vec::new();
    let mut lyapunov = Vec::new();
    for (i, r) in runs.iter().enumerate() {
        let key = r.law.key();
        angle.push((key, color(i), series(&|p| p.twist_angle_deg, r), false));
        displacement.push((key, color(i), series(&|p| p.command_m, r), false));
        rope.push((key, color(i), series(&|p| p.rope_length_m, r), false));
        if r.law != controller::LawName::None {
            gains.push((
                key,
                color(i),
                series(&|p| p.law.feedback_gain_f[0], r),
                false,
            ));
            gains.push((
                key,
                color(i),
                series(&|p| p.law.feedback_gain_f[1], r),
                true,
            ));
        }
        if matches!(
            r.law,
            controller::LawName::Adaptive | controller::LawName::Irl | controller::LawName::IrlPi
        ) {
            lyapunov.push((
                key,
                color(i),
                series(&|p| p.law.lyapunov_p[0].max(1e-9), r),
                false,
            ));
            lyapunov.push((
                key,
                color(i),
                series(&|p| p.law.lyapunov_p[2].max(1e-9), r),
                true,
            ));
        }
    }
    let whole = None;
    let first = Some(transient_s);
    for (area, caption, y, data, until) in [
        (
            &angle_whole,
            "Figure 6: twist angle".to_owned(),
            "angle / deg",
            &angle,
            whole,
        ),
        (
            &angle_transient,
            format!("twist angle, the first {transient_s:.1} s"),
            "angle / deg",
            &angle,
            first,
        ),
        (
            &command_whole,
            "Figure 7: skew trolley displacement".to_owned(),
            "u / m",
            &displacement,
            whole,
        ),
        (
            &command_transient,
            format!("skew trolley displacement, the first {transient_s:.1} s"),
            "u / m",
            &displacement,
            first,
        ),
    ] {
        panel_axes(area, &caption, "time / s", y, data, false, until)?;
    }
    panel(
        &panels[4],
        "rope length l(t) (the input gain B = Mga / (2 l J_z) of eq. 21 moves with it)",
        "l / m",
        &rope,
        false,
    )?;
    panel(
        &panels[2],
        "feedback gain F (solid: F_phi in m/rad, dashed: F_rate in m s/rad)",
        "F",
        &gains,
        false,
    )?;
    panel(
        &panels[3],
        "Lyapunov matrix P in use (solid: p11, dashed: p22; log scale)",
        "P",
        &lyapunov,
        true,
    )?;
    if let Some(latency) = latency {
        let histograms: Vec<Series<'_>> = runs
            .iter()
            .zip(latency.per_run_ns)
            .enumerate()
            .map(|(i, (r, values))| (r.law.key(), color(i), histogram_us(values), false))
            .collect();
        panel_x(
            &panels[5],
            latency.caption,
            "latency / us",
            "share of samples / %",
            &histograms,
        )?;
    }
    root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// A histogram as a line: (bin centre in us, percent of the samples), 20
/// bins from the smallest to the 99.9th percentile (the slowest 0.1
/// percent would stretch the axis past everything else).
fn histogram_us(round_trips_ns: &[u64]) -> Vec<(f64, f64)> {
    let mut sorted = round_trips_ns.to_vec();
    sorted.sort_unstable();
    let (Some(&lo), false) = (sorted.first(), sorted.is_empty()) else {
        return Vec::new();
    };
    let hi = sorted[(sorted.len() - 1) * 999 / 1000].max(lo + 1);
    const BINS: u64 = 20;
    let width = (hi - lo).div_ceil(BINS).max(1);
    let mut counts = [0u64; BINS as usize];
    for &v in sorted.iter().filter(|&&v| v <= hi) {
        counts[(((v - lo) / width) as usize).min(BINS as usize - 1)] += 1;
    }
    counts
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let centre = lo + width * i as u64 + width / 2;
            (centre as f64 / 1e3, 100.0 * c as f64 / sorted.len() as f64)
        })
        .collect()
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    y_label: &str,
    series: &[Series<'_>],
    log_y: bool,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    panel_axes(area, caption, "time / s", y_label, series, log_y, None)
}

/// The transient of the controlled runs: until the last time any of them
/// is outside 2 % of the initial twist (tighter than the metrics' settling
/// band, the paper's +-1 deg, which a 2.5 deg twist reaches while still
/// moving), plus a fifth, at least 2 s and at most the runs' length. The
/// uncontrolled run never settles and is drawn over the same window.
fn transient_window_s(runs: &[Run]) -> f64 {
    let length = runs
        .iter()
        .filter_map(|r| r.points.last())
        .map(|p| p.time_s)
        .fold(0.0, f64::max);
    let controlled = || runs.iter().filter(|r| r.law != controller::LawName::None);
    let initial = controlled()
        .filter_map(|r| r.points.first())
        .map(|p| p.twist_angle_deg.abs())
        .fold(0.0, f64::max);
    let band = 0.02 * initial;
    let last_outside = controlled()
        .flat_map(|r| r.points.iter())
        .filter(|p| p.twist_angle_deg.abs() > band)
        .map(|p| p.time_s)
        .fold(0.0, f64::max);
    (1.2 * last_outside).clamp(2.0_f64.min(length), length.max(f64::MIN_POSITIVE))
}

fn panel_x<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series<'_>],
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    panel_axes(area, caption, x_label, y_label, series, false, None)
}

fn panel_axes<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series<'_>],
    log_y: bool,
    x_until: Option<f64>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e}");
    // Only the points drawn set the axes (a panel over the transient
    // scales to it).
    let clipped: Vec<Series<'_>>;
    let series = match x_until {
        Some(until) => {
            clipped = series
                .iter()
                .map(|(label, color, data, dashed)| {
                    let data = data.iter().copied().filter(|&(t, _)| t <= until).collect();
                    (*label, *color, data, *dashed)
                })
                .collect();
            &clipped[..]
        }
        None => series,
    };
    let points = series.iter().flat_map(|s| s.2.iter());
    let (mut t_max, mut lo, mut hi) = (0.0f64, f64::INFINITY, f64::NEG_INFINITY);
    for &(t, y) in points {
        t_max = t_max.max(t);
        lo = lo.min(y);
        hi = hi.max(y);
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    // A constant series (the lab rig's fixed rope) gets an axis a tenth of
    // its value wide, not one of 1e-9 whose ticks all print the same.
    let scale = hi.abs().max(lo.abs()).max(1.0);
    let pad = if hi - lo > 1e-9 * scale {
        (hi - lo) * 0.05
    } else {
        0.05 * scale
    };
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(caption, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(70);
    macro_rules! finish {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc(y_label)
                .draw()
                .map_err(err)?;
            for (label, color, data, dashed) in series {
                let style = color.stroke_width(2);
                let drawn = if *dashed {
                    chart.draw_series(DashedLineSeries::new(data.iter().copied(), 6, 4, style))
                } else {
                    chart.draw_series(LineSeries::new(data.iter().copied(), style))
                }
                .map_err(err)?;
                if !dashed {
                    let c = *color;
                    drawn.label(*label).legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2))
                    });
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(err)?;
        }};
    }
    if log_y {
        let lo = lo.max(1e-9);
        finish!(builder
            .build_cartesian_2d(0.0..t_max, (lo * 0.8..hi * 1.25).log_scale())
            .map_err(err)?);
    } else {
        finish!(builder
            .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))
            .map_err(err)?);
    }
    Ok(())
}
