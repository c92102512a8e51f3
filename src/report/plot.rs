//! PNG plots with `plotters`: a grid of panels, each a set of series.

use plotters::prelude::*;
use std::path::Path;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeriesKind {
    Line,
    /// Bounds and references.
    Dashed,
    /// Independent segments: consecutive point pairs (glyphs, outlines).
    Segments,
    Points,
}

/// One named series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    pub kind: SeriesKind,
}

impl Series {
    pub fn line(name: &str, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            name: name.into(),
            points,
            color,
            kind: SeriesKind::Line,
        }
    }

    pub fn dashed(name: &str, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            kind: SeriesKind::Dashed,
            ..Self::line(name, points, color)
        }
    }

    pub fn segments(name: &str, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            kind: SeriesKind::Segments,
            ..Self::line(name, points, color)
        }
    }

    pub fn points(name: &str, points: Vec<(f64, f64)>, color: RGBColor) -> Self {
        Self {
            kind: SeriesKind::Points,
            ..Self::line(name, points, color)
        }
    }
}

/// One chart.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Keep one metre on x equal to one metre on y (maps).
    pub equal_aspect: bool,
}

/// A plot could not be drawn or written.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw {path}: {why}")]
pub struct PlotError {
    pub path: String,
    pub why: String,
}

/// Colours used across the reports, so plan and flight read the same way.
pub mod palette {
    use plotters::style::RGBColor;
    pub const PLAN: RGBColor = RGBColor(200, 30, 30);
    pub const FLIGHT: RGBColor = RGBColor(20, 20, 20);
    pub const FREE: RGBColor = RGBColor(90, 90, 90);
    pub const BOUND: RGBColor = RGBColor(30, 110, 200);
    pub const SAFETY: RGBColor = RGBColor(0, 170, 190);
    pub const WALL: RGBColor = RGBColor(200, 0, 200);
    pub const DRONE: RGBColor = RGBColor(20, 150, 40);
    pub const AXES: [RGBColor; 4] = [
        RGBColor(200, 30, 30),
        RGBColor(30, 130, 30),
        RGBColor(30, 60, 200),
        RGBColor(160, 90, 0),
    ];
}

fn range(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for s in &panel.series {
        for &(a, b) in &s.points {
            if a.is_finite() && b.is_finite() {
                x = (x.0.min(a), x.1.max(a));
                y = (y.0.min(b), y.1.max(b));
            }
        }
    }
    let pad = |(lo, hi): (f64, f64)| {
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        let span = (hi - lo).max(1e-9 * hi.abs().max(1.0)).max(1e-12);
        (lo - 0.05 * span, hi + 0.05 * span)
    };
    let (mut x, mut y) = (pad(x), pad(y));
    if panel.equal_aspect {
        let (wx, wy) = (x.1 - x.0, y.1 - y.0);
        if wx > wy {
            let c = 0.5 * (y.0 + y.1);
            y = (c - 0.5 * wx, c + 0.5 * wx);
        } else {
            let c = 0.5 * (x.0 + x.1);
            x = (c - 0.5 * wy, c + 0.5 * wy);
        }
    }
    (x, y)
}

/// Draw `panels` on a grid with `cols` columns into the PNG at `path`.
pub fn draw(path: &Path, size: (u32, u32), cols: usize, panels: &[Panel]) -> Result<(), PlotError> {
    let err = |why: String| PlotError {
        path: path.display().to_string(),
        why,
    };
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols).max(1);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let areas = root.split_evenly((rows, cols));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        draw_panel(area, panel).map_err(err)?;
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> Result<(), String> {
    let ((x0, x1), (y0, y1)) = range(panel);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(|e| e.to_string())?;
    for s in &panel.series {
        let color = s.color;
        let style = ShapeStyle::from(&color).stroke_width(2);
        let finite: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(a, b)| a.is_finite() && b.is_finite())
            .collect();
        let anno = match s.kind {
            SeriesKind::Line => chart.draw_series(LineSeries::new(finite, style)),
            SeriesKind::Dashed => {
                chart.draw_series(DashedLineSeries::new(finite, 6, 4, style.stroke_width(1)))
            }
            SeriesKind::Segments => chart.draw_series(finite.chunks_exact(2).map(move |c| {
                PathElement::new(vec![c[0], c[1]], ShapeStyle::from(&color).stroke_width(1))
            })),
            SeriesKind::Points => chart.draw_series(
                finite
                    .into_iter()
                    .map(move |p| Circle::new(p, 4, color.filled())),
            ),
        }
        .map_err(|e| e.to_string())?;
        if !s.name.is_empty() {
            anno.label(s.name.as_str()).legend(move |(x, y)| {
                PathElement::new(
                    vec![(x, y), (x + 18, y)],
                    ShapeStyle::from(&color).stroke_width(2),
                )
            });
        }
    }
    if panel.series.iter().any(|s| !s.name.is_empty()) {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// A 3-D polyline for [`draw_3d`]: points (x, y, z) in plot axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Series3 {
    pub name: String,
    pub points: Vec<(f64, f64, f64)>,
    pub color: RGBColor,
    pub kind: SeriesKind,
}

/// Draw 3-D series (lines, dashed lines, segments, points) in one view.
pub fn draw_3d(
    path: &Path,
    size: (u32, u32),
    title: &str,
    series: &[Series3],
) -> Result<(), PlotError> {
    let err = |why: String| PlotError {
        path: path.display().to_string(),
        why,
    };
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for s in series {
        for p in &s.points {
            for (k, v) in [p.0, p.1, p.2].into_iter().enumerate() {
                if v.is_finite() {
                    lo[k] = lo[k].min(v);
                    hi[k] = hi[k].max(v);
                }
            }
        }
    }
    for k in 0..3 {
        if !lo[k].is_finite() {
            (lo[k], hi[k]) = (0.0, 1.0);
        }
        let span = (hi[k] - lo[k]).max(1e-6);
        lo[k] -= 0.05 * span;
        hi[k] += 0.05 * span;
    }
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .build_cartesian_3d(lo[0]..hi[0], lo[2]..hi[2], lo[1]..hi[1])
        .map_err(|e| err(e.to_string()))?;
    chart.with_projection(|mut p| {
        p.pitch = 0.45;
        p.yaw = 0.6;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart
        .configure_axes()
        .x_labels(6)
        .y_labels(5)
        .z_labels(6)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    // plotters' 3-D y axis is vertical: map (x, y, z) → (x, z, y).
    for s in series {
        let color = s.color;
        let pts: Vec<(f64, f64, f64)> = s
            .points
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
            .map(|p| (p.0, p.2, p.1))
            .collect();
        let style = ShapeStyle::from(&color).stroke_width(2);
        let anno = match s.kind {
            SeriesKind::Line => chart.draw_series(LineSeries::new(pts, style)),
            SeriesKind::Dashed => {
                chart.draw_series(DashedLineSeries::new(pts, 6, 4, style.stroke_width(1)))
            }
            SeriesKind::Segments => chart.draw_series(pts.chunks_exact(2).map(move |c| {
                PathElement::new(vec![c[0], c[1]], ShapeStyle::from(&color).stroke_width(1))
            })),
            SeriesKind::Points => chart.draw_series(
                pts.into_iter()
                    .map(move |p| Circle::new(p, 4, color.filled())),
            ),
        }
        .map_err(|e| err(e.to_string()))?;
        if !s.name.is_empty() {
            anno.label(s.name.as_str()).legend(move |(x, y)| {
                PathElement::new(
                    vec![(x, y), (x + 18, y)],
                    ShapeStyle::from(&color).stroke_width(2),
                )
            });
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_a_png_with_every_kind_of_series() {
        let dir = std::env::temp_dir().join(format!("morphlink-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.png");
        let pts: Vec<(f64, f64)> = (0..50)
            .map(|i| (i as f64 * 0.1, (i as f64 * 0.1).sin()))
            .collect();
        let panel = Panel {
            title: "test".into(),
            x_label: "t [s]".into(),
            y_label: "y".into(),
            series: vec![
                Series::line("sin", pts.clone(), palette::PLAN),
                Series::dashed("bound", vec![(0.0, 1.0), (5.0, 1.0)], palette::BOUND),
                Series::segments(
                    "",
                    vec![(1.0, 0.0), (1.0, 0.5), (2.0, 0.0), (2.0, 0.5)],
                    palette::DRONE,
                ),
                Series::points("wp", vec![(0.0, 0.0), (f64::NAN, 1.0)], palette::FLIGHT),
            ],
            equal_aspect: true,
        };
        draw(&p, (640, 480), 2, &[panel.clone(), panel]).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert!(bytes.len() > 2000);
        let q = dir.join("t3.png");
        let helix: Vec<(f64, f64, f64)> = (0..100)
            .map(|i| {
                let t = i as f64 * 0.1;
                (t.cos(), t.sin(), 0.1 * t)
            })
            .collect();
        let s3 = Series3 {
            name: "helix".into(),
            points: helix,
            color: palette::PLAN,
            kind: SeriesKind::Line,
        };
        draw_3d(&q, (640, 480), "3-D", &[s3]).unwrap();
        assert_eq!(&std::fs::read(&q).unwrap()[1..4], b"PNG");
    }
}
