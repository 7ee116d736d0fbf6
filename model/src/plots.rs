//! Line charts (plotters, PNG) for the evaluation figures.
//!
//! The font is compiled in (DejaVu Sans, see `assets/DejaVuSans.LICENSE`), so
//! a chart has its labels on any machine, with or without system fonts.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, Result};
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

fn ensure_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // A font that fails to parse leaves charts without text, not broken.
        let _ = register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

/// One labelled line.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// Bold line when `true`, thin when `false`.
    pub emphasised: bool,
}

/// A chart's text and axis ranges.
#[derive(Debug, Clone)]
pub struct Chart<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub x: (f64, f64),
    pub y: (f64, f64),
}

const COLOURS: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(127, 127, 127),
];

/// Writes a line chart with markers and a legend to `path` (PNG, 900 x 600).
pub fn line_chart(path: &Path, chart: &Chart<'_>, series: &[Series]) -> Result<()> {
    panels(path, (900, 600), &[(chart.clone(), series.to_vec())])
}

/// Writes line charts stacked top to bottom into one PNG of `size` pixels,
/// each with its markers and legend.
pub fn panels(path: &Path, size: (u32, u32), charts: &[(Chart<'_>, Vec<Series>)]) -> Result<()> {
    ensure_font();
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        root.fill(&WHITE)?;
        let areas = root.split_evenly((charts.len().max(1), 1));
        for ((chart, series), area) in charts.iter().zip(&areas) {
            draw_chart(area, chart, series)?;
        }
        root.present()?;
        Ok(())
    };
    draw()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("drawing {}", path.display()))
}

fn draw_chart(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    chart: &Chart<'_>,
    series: &[Series],
) -> Result<(), Box<dyn std::error::Error>> {
    let mut ctx = ChartBuilder::on(area)
        .caption(chart.title, (FAMILY, 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(chart.x.0..chart.x.1, chart.y.0..chart.y.1)?;
    ctx.configure_mesh()
        .x_desc(chart.x_label)
        .y_desc(chart.y_label)
        .label_style((FAMILY, 16))
        .axis_desc_style((FAMILY, 18))
        .draw()?;
    for (i, s) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let width = if s.emphasised { 3 } else { 1 };
        let style = ShapeStyle::from(&colour).stroke_width(width);
        ctx.draw_series(LineSeries::new(s.points.iter().copied(), style))?
            .label(s.label.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3))
            });
        ctx.draw_series(
            s.points
                .iter()
                .map(|p| Circle::new(*p, 3 + width, colour.filled())),
        )?;
    }
    ctx.configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, 16))
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_is_a_png_with_ink_on_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let s = Series {
            label: "MP-Net".into(),
            points: (1..=10)
                .map(|e| (f64::from(e), 9.0 * f64::from(e)))
                .collect(),
            emphasised: true,
        };
        let chart = Chart {
            title: "t",
            x_label: "x",
            y_label: "y",
            x: (1.0, 10.0),
            y: (0.0, 100.0),
        };
        line_chart(&path, &chart, &[s]).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert!(bytes.len() > 5000, "{} bytes", bytes.len());
    }
}
