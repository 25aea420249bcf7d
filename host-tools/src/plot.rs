//! Pictures: the planning tree and best path over the map (like the paper's
//! figure of sample planning trees), with axes in metres, a legend and the
//! problem in the title; CDF plots of steering figures. SVG or PNG through
//! plotters.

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
    /// Seconds between consecutive states of `path`.
    pub path_step: Real,
    /// Start state.
    pub start: &'a [Real],
    /// Goal state.
    pub goal: &'a [Real],
    /// Radius of the goal region in the plane (its position tolerance), m.
    pub goal_radius: Real,
    /// Title lines: the problem, then the result.
    pub title: Vec<String>,
}

/// Picture size: the map's square chart, the legend beside it, the title above.
const CHART: (u32, u32) = (800, 790);
const LEGEND_W: u32 = 240;
const TITLE_H: u32 = 58;

/// Write the picture: PNG if `out` ends in `.png`, SVG otherwise.
pub fn plan_svg(pic: &PlanPicture<'_>, out: &Path) -> anyhow::Result<()> {
    register_fonts();
    let dims = (CHART.0 + LEGEND_W, CHART.1 + TITLE_H);
    if out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        draw_plan(pic, BitMapBackend::new(out, dims).into_drawing_area())
    } else {
        draw_plan(pic, SVGBackend::new(out, dims).into_drawing_area())
    }
}

const EDGE: RGBColor = RGBColor(245, 140, 30);
const NODE: RGBColor = RGBColor(90, 90, 90);
const PATH: RGBColor = RGBColor(30, 80, 220);
const WAYPOINT: RGBColor = RGBColor(20, 30, 90);
/// States of the path between two of its dots.
const DOT_EVERY: usize = 4;
const START: RGBColor = RGBColor(20, 170, 60);
const GOAL: RGBColor = RGBColor(220, 30, 30);

/// Grey of an obstacle cell: darker the taller, darkest at full height.
fn shade(cell: u8) -> RGBColor {
    let g = if cell == s3f_core::map::FULL {
        30
    } else {
        (222 - 15 * cell.min(9) as i32) as u8
    };
    RGBColor(g, g, g)
}

/// Legend text of an obstacle cell value.
fn height_label(cell: u8) -> String {
    if cell == s3f_core::map::FULL {
        "obstacle, full height".to_string()
    } else {
        format!(
            "obstacle column {:.1} m",
            cell as Real * s3f_core::map::DIGIT_HEIGHT
        )
    }
}

/// A legend entry's sample.
enum Glyph {
    Line(RGBColor, u32),
    Dot(RGBColor, u32),
    Ring(RGBColor),
    Cell(RGBColor),
}

fn draw_plan<DB: DrawingBackend>(
    pic: &PlanPicture<'_>,
    root: DrawingArea<DB, plotters::coord::Shift>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    for (k, line) in pic.title.iter().enumerate() {
        let size = if k == 0 { 19 } else { 15 };
        root.draw(&Text::new(
            line.clone(),
            (14, 8 + 26 * k as i32),
            ("sans-serif", size).into_font().color(&BLACK),
        ))?;
    }
    let body = root.margin(TITLE_H, 0, 0, 0);
    let (left, right) = body.split_horizontally(CHART.0);
    let mut chart = ChartBuilder::on(&left)
        .margin(10)
        .x_label_area_size(50)
        .y_label_area_size(60)
        .build_cartesian_2d(-5.0f64..5.0, -5.0f64..5.0)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(11)
        .y_labels(11)
        .x_desc("x [m]")
        .y_desc("y [m]")
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()?;
    let pt = |x: Real, y: Real| (x as f64, y as f64);
    // Obstacles, shaded by height; remember which heights occur.
    let v = pic.map.view();
    let mut present = [false; 256];
    let mut cells = Vec::new();
    for row in 0..v.width() {
        for col in 0..v.width() {
            let c = v.get(col as isize, row as isize);
            if c == 0 {
                continue;
            }
            present[c as usize] = true;
            let (x0, y0, x1, y1) = v.cell_rect(col, row);
            cells.push(Rectangle::new([pt(x0, y1), pt(x1, y0)], shade(c).filled()));
        }
    }
    chart.draw_series(cells)?;
    chart.draw_series(
        pic.edges
            .iter()
            .map(|(a, b)| PathElement::new(vec![pt(a[0], a[1]), pt(b[0], b[1])], EDGE.mix(0.6))),
    )?;
    chart.draw_series(
        pic.nodes
            .iter()
            .map(|n| Circle::new(pt(n[0], n[1]), 1, NODE.filled())),
    )?;
    if !pic.path.is_empty() {
        let pts: Vec<_> = pic.path.iter().map(|s| pt(s[0], s[1])).collect();
        chart.draw_series(std::iter::once(PathElement::new(
            pts.clone(),
            PATH.stroke_width(3),
        )))?;
        chart.draw_series(
            pts.iter()
                .step_by(DOT_EVERY)
                .map(|p| Circle::new(*p, 2, WAYPOINT.filled())),
        )?;
    }
    let ring: Vec<_> = (0..=64)
        .map(|k| {
            let a = k as f64 / 64.0 * std::f64::consts::TAU;
            let r = pic.goal_radius as f64;
            (
                pic.goal[0] as f64 + r * a.cos(),
                pic.goal[1] as f64 + r * a.sin(),
            )
        })
        .collect();
    chart.draw_series(std::iter::once(PathElement::new(
        ring,
        GOAL.stroke_width(2),
    )))?;
    chart.draw_series([
        Circle::new(pt(pic.start[0], pic.start[1]), 7, START.filled()),
        Circle::new(pt(pic.goal[0], pic.goal[1]), 7, GOAL.filled()),
    ])?;
    // The legend, beside the chart.
    let mut entries = Vec::new();
    if !pic.edges.is_empty() {
        entries.push((Glyph::Line(EDGE, 1), "tree edge".to_string()));
    }
    if !pic.nodes.is_empty() {
        entries.push((Glyph::Dot(NODE, 2), "tree node".to_string()));
    }
    if !pic.path.is_empty() {
        entries.push((Glyph::Line(PATH, 3), "best path".to_string()));
        entries.push((
            Glyph::Dot(WAYPOINT, 2),
            format!(
                "best path, a dot every {:.2} s",
                DOT_EVERY as Real * pic.path_step
            ),
        ));
    }
    entries.push((Glyph::Dot(START, 7), "start".to_string()));
    entries.push((Glyph::Dot(GOAL, 7), "goal".to_string()));
    entries.push((
        Glyph::Ring(GOAL),
        format!("goal region ({:.1} m)", pic.goal_radius),
    ));
    for c in (1..=255u8).rev().filter(|&c| present[c as usize]) {
        entries.push((Glyph::Cell(shade(c)), height_label(c)));
    }
    let font = ("sans-serif", 14).into_font().color(&BLACK);
    right.draw(&Text::new(
        "Legend",
        (8, 14),
        ("sans-serif", 16).into_font(),
    ))?;
    for (k, (g, label)) in entries.iter().enumerate() {
        let y = 48 + 26 * k as i32;
        let (x0, x1) = (10, 40);
        match *g {
            Glyph::Line(c, w) => {
                right.draw(&PathElement::new(vec![(x0, y), (x1, y)], c.stroke_width(w)))?
            }
            Glyph::Dot(c, r) => right.draw(&Circle::new((25, y), r, c.filled()))?,
            Glyph::Ring(c) => right.draw(&Circle::new((25, y), 8, c.stroke_width(2)))?,
            Glyph::Cell(c) => right.draw(&Rectangle::new(
                [(x0 + 5, y - 9), (x1 - 5, y + 9)],
                c.filled(),
            ))?,
        }
        right.draw(&Text::new(label.clone(), (48, y - 8), font.clone()))?;
    }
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
