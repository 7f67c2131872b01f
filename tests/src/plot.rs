//! The paper's Figures 6 and 7 (twist angle and skew trolley displacement
//! against time, all controllers on shared axes) and a panel each for the
//! feedback gains F and the Lyapunov matrix P; a run's report adds the
//! histogram of the loop's round trip. PNG or SVG by the extension.

use std::path::Path;

use anyhow::{bail, Context};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::experiment::Run;

/// Where a TrueType font is looked for (PNG and SVG layout both measure
/// text); Debian's fonts-dejavu-core provides the first.
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

fn register_font() -> anyhow::Result<()> {
    static REGISTERED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let bytes = FONT_PATHS
                .iter()
                .find_map(|p| std::fs::read(p).ok())
                .ok_or_else(|| {
                    format!(
                        "no TrueType font found (looked in {}); install Debian's fonts-dejavu-core",
                        FONT_PATHS.join(", ")
                    )
                })?;
            let leaked: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, leaked)
                .map_err(|_| "the font file is not a valid TrueType font".to_owned())
        })
        .clone()
        .map_err(anyhow::Error::msg)
}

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
    let size = (1200, if latency.is_some() { 1750 } else { 1400 });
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
    let panels = root.split_evenly((if latency.is_some() { 5 } else { 4 }, 1));
    let color = |i: usize| COLORS[i % COLORS.len()];
    let series = |f: &dyn Fn(&crate::experiment::Point) -> f64, r: &Run| -> Vec<(f64, f64)> {
        r.points.iter().map(|p| (p.time_s, f(p))).collect()
    };
    let mut angle = Vec::new();
    let mut displacement = Vec::new();
    let mut gains = Vec::new();
    let mut lyapunov = Vec::new();
    for (i, r) in runs.iter().enumerate() {
        let key = r.law.key();
        angle.push((key, color(i), series(&|p| p.twist_angle_deg, r), false));
        displacement.push((key, color(i), series(&|p| p.command_m, r), false));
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
    panel(
        &panels[0],
        "Figure 6: twist angle",
        "angle / deg",
        &angle,
        false,
    )?;
    panel(
        &panels[1],
        "Figure 7: skew trolley displacement",
        "u / m",
        &displacement,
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
            &panels[4],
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
    panel_axes(area, caption, "time / s", y_label, series, log_y)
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
    panel_axes(area, caption, x_label, y_label, series, false)
}

fn panel_axes<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    caption: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series<'_>],
    log_y: bool,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e}");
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
    let pad = ((hi - lo) * 0.05).max(1e-9);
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
