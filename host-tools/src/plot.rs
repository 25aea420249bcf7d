//! Pictures: the planning tree and best path over the map (like the paper's
//! figure of sample planning trees), as SVG through plotters.

use crate::HostMap;
use plotters::prelude::*;
use plotters::style::FontStyle;
use s3f_core::Real;
use std::path::Path;
use std::sync::Once;

static FONT: Once = Once::new();

/// Register the bundled DejaVu Sans as "sans-serif" (plotters' ab_glyph
/// backend has no system font lookup, which keeps fontconfig out).
pub fn register_fonts() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/DejaVuSans.ttf");
        // The font is bundled and known good; a failure would only lose text.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, bytes);
    });
}

/// What to draw in a plan picture.
pub struct PlanPicture<'a> {
    /// The map.
    pub map: &'a HostMap,
    /// Tree edges (parent, child) in the plane.
    pub edges: &'a [([Real; 2], [Real; 2])],
    /// Tree nodes (x, y, z).
    pub nodes: &'a [[Real; 3]],
    /// The best path, densely sampled (state vectors; x, y first).
    pub path: &'a [Vec<Real>],
    /// Start and goal states.
    pub start: &'a [Real],
    /// Goal state.
    pub goal: &'a [Real],
    /// Title line.
    pub title: String,
}

fn to_px(x: Real, y: Real, size: u32, margin: u32) -> (i32, i32) {
    let s = (size - 2 * margin) as f64 / 10.0;
    (
        (margin as f64 + (x as f64 + 5.0) * s).round() as i32,
        (margin as f64 + (5.0 - y as f64) * s).round() as i32,
    )
}

const SIZE: u32 = 800;

/// Write the picture: PNG if `out` ends in `.png`, SVG otherwise.
pub fn plan_svg(pic: &PlanPicture<'_>, out: &Path) -> anyhow::Result<()> {
    register_fonts();
    let dims = (SIZE, SIZE + 30);
    if out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        draw_plan(pic, BitMapBackend::new(out, dims).into_drawing_area())
    } else {
        draw_plan(pic, SVGBackend::new(out, dims).into_drawing_area())
    }
}

fn draw_plan<DB: DrawingBackend>(
    pic: &PlanPicture<'_>,
    root: DrawingArea<DB, plotters::coord::Shift>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let (size, margin, top) = (SIZE, 20u32, 30u32);
    root.fill(&WHITE)?;
    root.draw(&Text::new(
        pic.title.clone(),
        (margin as i32, 8),
        ("sans-serif", 16).into_font().color(&BLACK),
    ))?;
    let area = root.margin(top, 0, 0, 0);
    let px = |x: Real, y: Real| to_px(x, y, size, margin);
    // Obstacles: full height black, columns gray by height.
    let v = pic.map.view();
    for row in 0..v.width() {
        for col in 0..v.width() {
            let Some(h) = v.height(col as isize, row as isize) else {
                continue;
            };
            let (x0, y0, x1, y1) = v.cell_rect(col, row);
            let shade = if h.is_finite() {
                (200.0 - 30.0 * h).clamp(60.0, 200.0) as u8
            } else {
                40
            };
            area.draw(&Rectangle::new(
                [px(x0, y1), px(x1, y0)],
                RGBColor(shade, shade, shade).filled(),
            ))?;
        }
    }
    area.draw(&Rectangle::new(
        [px(-5.0, 5.0), px(5.0, -5.0)],
        BLACK.stroke_width(1),
    ))?;
    let orange = RGBColor(245, 140, 30).mix(0.6);
    for (a, b) in pic.edges {
        area.draw(&PathElement::new(
            vec![px(a[0], a[1]), px(b[0], b[1])],
            orange.stroke_width(1),
        ))?;
    }
    for n in pic.nodes {
        area.draw(&Circle::new(
            px(n[0], n[1]),
            1,
            RGBColor(90, 90, 90).filled(),
        ))?;
    }
    if !pic.path.is_empty() {
        let pts: Vec<_> = pic.path.iter().map(|s| px(s[0], s[1])).collect();
        area.draw(&PathElement::new(
            pts.clone(),
            RGBColor(30, 80, 220).stroke_width(3),
        ))?;
        for p in pts.iter().step_by(4) {
            area.draw(&Circle::new(*p, 2, RGBColor(120, 120, 120).filled()))?;
        }
    }
    area.draw(&Circle::new(
        px(pic.start[0], pic.start[1]),
        7,
        RGBColor(20, 170, 60).filled(),
    ))?;
    area.draw(&Circle::new(
        px(pic.goal[0], pic.goal[1]),
        7,
        RGBColor(220, 30, 30).filled(),
    ))?;
    root.present()
        .map_err(|e| anyhow::anyhow!("cannot write the picture: {e}"))?;
    Ok(())
}

/// One curve of a CDF plot.
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// The sample (any order).
    pub values: Vec<f64>,
    /// Dashed (e.g. the fixed-point twin of a curve).
    pub dashed: bool,
    /// Palette index (a curve and its dashed twin share one).
    pub colour: usize,
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(30, 80, 220),
    RGBColor(220, 60, 30),
    RGBColor(20, 150, 60),
    RGBColor(150, 60, 190),
    RGBColor(200, 140, 0),
    RGBColor(60, 60, 60),
];

/// Empirical CDFs of several samples on one figure (like the paper's
/// steering figures), SVG or PNG by extension; `marker` draws a vertical
/// line at a threshold of interest.
pub fn cdf_plot(
    out: &Path,
    title: &str,
    x_label: &str,
    curves: &[Curve],
    x_range: (f64, f64),
    marker: Option<f64>,
) -> anyhow::Result<()> {
    register_fonts();
    let dims = (760, 520);
    if out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        draw_cdf(
            BitMapBackend::new(out, dims).into_drawing_area(),
            title,
            x_label,
            curves,
            x_range,
            marker,
        )
    } else {
        draw_cdf(
            SVGBackend::new(out, dims).into_drawing_area(),
            title,
            x_label,
            curves,
            x_range,
            marker,
        )
    }
}

fn draw_cdf<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    curves: &[Curve],
    (x0, x1): (f64, f64),
    marker: Option<f64>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, 0.0..1.0)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("fraction of queries")
        .label_style(("sans-serif", 13))
        .draw()?;
    if let Some(m) = marker {
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(m, 0.0), (m, 1.0)],
            RGBColor(150, 150, 150).stroke_width(1),
        )))?;
    }
    for c in curves {
        let mut v: Vec<f64> = c.values.iter().copied().filter(|x| !x.is_nan()).collect();
        v.sort_by(|a, b| a.total_cmp(b));
        let n = v.len().max(1) as f64;
        let mut pts = vec![(x0, 0.0)];
        for (i, x) in v.iter().enumerate() {
            let x = x.clamp(x0, x1);
            pts.push((x, i as f64 / n));
            pts.push((x, (i + 1) as f64 / n));
        }
        pts.push((x1, v.iter().filter(|&&x| x <= x1).count() as f64 / n));
        let col = PALETTE[c.colour % PALETTE.len()];
        let style = col.stroke_width(2);
        if c.dashed {
            chart
                .draw_series(DashedLineSeries::new(pts, 6, 4, style))?
                .label(c.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(1))
                });
        } else {
            chart
                .draw_series(LineSeries::new(pts, style))?
                .label(c.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2))
                });
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    root.present()
        .map_err(|e| anyhow::anyhow!("cannot write the plot: {e}"))?;
    Ok(())
}
