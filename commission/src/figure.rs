//! A verification's figure: the measured twist after the release overlaid
//! on the predicted one, with the settle band (PNG or SVG by the
//! extension). And the font every figure of the project measures its text
//! with (lab's figures take it from here).

use std::path::Path;

use anyhow::{bail, Context};
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::verify::Verification;

/// Where a TrueType font is looked for (PNG and SVG layout both measure
/// text); Debian's fonts-dejavu-core provides the first.
pub const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers the first font of [`FONT_PATHS`] as plotters' "sans-serif",
/// once per process.
pub fn register_font() -> anyhow::Result<()> {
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

/// Draws `v` into `path`.
pub fn draw_verification(path: &Path, v: &Verification) -> anyhow::Result<()> {
    register_font()?;
    let size = (1200, 600);
    match path.extension().and_then(|e| e.to_str()) {
        Some("png") => draw_on(BitMapBackend::new(path, size).into_drawing_area(), v),
        Some("svg") => draw_on(SVGBackend::new(path, size).into_drawing_area(), v),
        _ => bail!(
            "--plot {}: the file must end in .png or .svg",
            path.display()
        ),
    }
    .with_context(|| format!("drawing {}", path.display()))
}

fn draw_on<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, v: &Verification) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e}");
    root.fill(&WHITE).map_err(e)?;
    let end = v.series.last().map_or(1.0, |s| s.0);
    let largest = v
        .series
        .iter()
        .fold(v.settle_band_deg, |m, s| m.max(s.1.abs()).max(s.2.abs()));
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "Release with {}: measured against predicted (RMS difference {:.3} deg; {})",
                v.law, v.rms_difference_deg, v.verdict
            ),
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..end, -1.1 * largest..1.1 * largest)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("time since the hand-over, s")
        .y_desc("twist angle, deg")
        .draw()
        .map_err(e)?;
    let band = v.settle_band_deg;
    for y in [band, -band] {
        chart
            .draw_series(LineSeries::new([(0.0, y), (end, y)], BLACK.mix(0.3)))
            .map_err(e)?;
    }
    chart
        .draw_series(LineSeries::new(
            v.series.iter().map(|s| (s.0, s.2)),
            RGBColor(255, 127, 14).mix(0.6).stroke_width(6),
        ))
        .map_err(e)?
        .label("predicted (identified model)")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RGBColor(255, 127, 14)));
    chart
        .draw_series(LineSeries::new(
            v.series.iter().map(|s| (s.0, s.1)),
            RGBColor(31, 119, 180).stroke_width(2),
        ))
        .map_err(e)?
        .label("measured (the crane's encoder)")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RGBColor(31, 119, 180)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}
