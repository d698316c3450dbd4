//! PNG line charts: accuracy against the number of classes (the paper's Fig. 8), against the view gap, and the
//! unknown-object trade-off.

use std::ops::Range;
use std::path::Path;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

/// One line of a chart.
pub struct Series {
    /// Legend text.
    pub label: String,
    /// Points in data coordinates.
    pub points: Vec<(f64, f64)>,
}

/// A chart to draw. Its y axis is a rate, 0 to 1, as every chart of the evaluation shows one.
pub struct Chart<'a> {
    /// Title above the plot.
    pub title: String,
    /// Label of the x axis.
    pub x_label: &'a str,
    /// Label of the y axis.
    pub y_label: &'a str,
    /// x range.
    pub x: Range<f64>,
    /// Lines, drawn in order with a fixed palette.
    pub series: Vec<Series>,
    /// Single points to mark, one per series (e.g. the memory's own threshold), or empty.
    pub marks: Vec<Option<(f64, f64)>>,
}

/// The y range: a little above 1, so a line at 1 is not drawn on the frame.
const RATE: Range<f64> = 0.0..1.02;

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(127, 127, 127),
];

/// Draws `chart` into a PNG file at `path` (800 × 500 pixels).
pub fn draw(path: &Path, chart: &Chart<'_>) -> Result<()> {
    let fail = |e: &dyn std::fmt::Display| anyhow!("cannot draw {}: {e}", path.display());
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let mut ctx = ChartBuilder::on(&root)
        .caption(chart.title.as_str(), ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(56)
        .build_cartesian_2d(chart.x.clone(), RATE)
        .map_err(|e| fail(&e))?;
    // Class counts and degrees read better without decimals; fractions keep one.
    let decimals = if chart.x.end - chart.x.start > 2.0 {
        0
    } else {
        1
    };
    let x_format = move |x: &f64| format!("{x:.decimals$}");
    ctx.configure_mesh()
        .x_label_formatter(&x_format)
        .x_desc(chart.x_label)
        .y_desc(chart.y_label)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(|e| fail(&e))?;
    for (i, series) in chart.series.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let style = ShapeStyle::from(&color).stroke_width(2);
        ctx.draw_series(LineSeries::new(series.points.iter().copied(), style))
            .map_err(|e| fail(&e))?
            .label(series.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        if series.points.len() <= 40 {
            ctx.draw_series(
                series
                    .points
                    .iter()
                    .map(|&p| Circle::new(p, 3, ShapeStyle::from(&color).filled())),
            )
            .map_err(|e| fail(&e))?;
        }
        if let Some(Some(mark)) = chart.marks.get(i) {
            ctx.draw_series(std::iter::once(Cross::new(*mark, 8, color.stroke_width(3))))
                .map_err(|e| fail(&e))?;
        }
    }
    ctx.configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()
        .map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_a_png() {
        let png = tempfile::Builder::new().suffix(".png").tempfile().unwrap();
        let chart = Chart {
            title: "test".into(),
            x_label: "x",
            y_label: "y",
            x: 0.0..3.0,
            series: vec![Series {
                label: "a".into(),
                points: vec![(1.0, 0.5), (2.0, 0.7)],
            }],
            marks: vec![Some((1.5, 0.6))],
        };
        draw(png.path(), &chart).unwrap();
        let bytes = std::fs::read(png.path()).unwrap();
        assert!(bytes.starts_with(b"\x89PNG"));
    }
}
