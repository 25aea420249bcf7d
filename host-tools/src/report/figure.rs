//! The paper's figure: mean best cost against planning time, a panel per
//! problem set, every planner on it. As in the paper, the mean at time t is
//! over the problems solved by t (a best cost exists only once a solution
//! does), so a curve can rise when a hard problem joins it; the fraction of
//! problems solved by t is drawn under each panel to show how many the mean
//! is over.

use super::{ReportError, Set};
use crate::plot::register_fonts;
use plotters::prelude::*;
use std::path::Path;

/// The curve of one planner: a point at every improvement of any problem.
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    /// The set.
    pub set: String,
    /// The planner.
    pub planner: String,
    /// Problems in the set.
    pub problems: usize,
    /// From each point until the next, the curve holds its values.
    pub points: Vec<CurvePoint>,
}

/// The curve's values from `t_s` on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurvePoint {
    /// Wall-clock seconds.
    pub t_s: f64,
    /// Problems solved by then.
    pub solved: usize,
    /// Their mean best cost by then, seconds.
    pub mean_cost: f64,
}

/// The curves of `set`'s planners, in its order.
pub fn curves(set: &Set) -> Vec<Curve> {
    set.benches
        .iter()
        .map(|b| {
            // (time, problem, cost): a solved run with no improvement was
            // solved at its start.
            let mut events: Vec<(f64, usize, f64)> = Vec::new();
            for (i, r) in b.runs.iter().enumerate() {
                match (r.trace.is_empty(), r.best_cost) {
                    (true, Some(c)) => events.push((0.0, i, c)),
                    _ => events.extend(r.trace.iter().map(|&(t, c)| (t, i, c))),
                }
            }
            events.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut best: Vec<Option<f64>> = vec![None; b.runs.len()];
            let mut points: Vec<CurvePoint> = Vec::new();
            let mut k = 0;
            while k < events.len() {
                let t = events[k].0;
                while k < events.len() && events[k].0 == t {
                    best[events[k].1] = Some(events[k].2);
                    k += 1;
                }
                let have: Vec<f64> = best.iter().flatten().copied().collect();
                points.push(CurvePoint {
                    t_s: t,
                    solved: have.len(),
                    mean_cost: have.iter().sum::<f64>() / have.len() as f64,
                });
            }
            Curve {
                set: set.name.clone(),
                planner: b.planner.clone(),
                problems: b.runs.len(),
                points,
            }
        })
        .collect()
}

/// Write the curves as CSV: `set,planner,t_s,solved,problems,mean_best_cost_s`.
pub fn write_curves(curves: &[Curve], path: &Path) -> Result<(), ReportError> {
    let csv_err = |source| ReportError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let mut w = csv::Writer::from_path(path).map_err(csv_err)?;
    w.write_record([
        "set",
        "planner",
        "t_s",
        "solved",
        "problems",
        "mean_best_cost_s",
    ])
    .map_err(csv_err)?;
    for c in curves {
        for p in &c.points {
            w.write_record([
                c.set.clone(),
                c.planner.clone(),
                format!("{:.6}", p.t_s),
                p.solved.to_string(),
                c.problems.to_string(),
                format!("{:.6}", p.mean_cost),
            ])
            .map_err(csv_err)?;
        }
    }
    w.flush().map_err(|e| ReportError::io(path, e))
}

const COLOURS: [RGBColor; 4] = [
    RGBColor(200, 140, 0),
    RGBColor(20, 150, 60),
    RGBColor(150, 60, 190),
    RGBColor(30, 80, 220),
];

/// Colours of planners the paper does not name (variants such as
/// `s3f-rrt* f32`), picked by their name so that a planner keeps its colour
/// in every panel.
const OTHER_COLOURS: [RGBColor; 5] = [
    RGBColor(220, 60, 30),
    RGBColor(60, 60, 60),
    RGBColor(0, 160, 170),
    RGBColor(230, 90, 170),
    RGBColor(130, 90, 40),
];

fn colour(planner: &str) -> RGBColor {
    match COLOURS.get(super::planner_rank(planner).0) {
        Some(c) => *c,
        None => {
            let h = planner
                .bytes()
                .fold(0usize, |h, b| h.wrapping_mul(31).wrapping_add(b as usize));
            OTHER_COLOURS[h % OTHER_COLOURS.len()]
        }
    }
}

/// The mesh: major lines only (minor ones make the PNG several times larger).
const GRID: RGBColor = RGBColor(225, 225, 225);

/// A panel's size: the cost chart above the fraction-solved strip.
const PANEL: (u32, u32) = (560, 470);
const COST_H: u32 = 320;
const HEADER_H: u32 = 70;
const COLUMNS: usize = 3;

/// Draw the figure of `sets` (their `curves`, in order): PNG if `out`
/// ends in `.png`, SVG otherwise.
pub fn draw_figure(sets: &[Set], curves: &[Curve], out: &Path) -> Result<(), ReportError> {
    register_fonts();
    let cols = sets.len().clamp(1, COLUMNS);
    let rows = sets.len().div_ceil(cols).max(1);
    let dims = (PANEL.0 * cols as u32, HEADER_H + PANEL.1 * rows as u32);
    let r = if out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        draw(
            BitMapBackend::new(out, dims).into_drawing_area(),
            sets,
            curves,
            cols,
        )
    } else {
        draw(
            SVGBackend::new(out, dims).into_drawing_area(),
            sets,
            curves,
            cols,
        )
    };
    r.map_err(|e| ReportError::Draw {
        path: out.to_path_buf(),
        why: format!("{e:#}"),
    })
}

/// The step function through `pts` up to `t_end`, as a polyline.
fn steps(pts: &[(f64, f64)], t_end: f64) -> Vec<(f64, f64)> {
    let mut v = Vec::with_capacity(2 * pts.len() + 1);
    for (i, &(t, y)) in pts.iter().enumerate() {
        if i > 0 {
            v.push((t, pts[i - 1].1));
        }
        v.push((t, y));
    }
    if let Some(&(_, y)) = pts.last() {
        v.push((t_end, y));
    }
    v
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    sets: &[Set],
    curves: &[Curve],
    cols: usize,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    root.draw(&Text::new(
        "Mean best cost against planning time (over the problems solved by then; \
         below: the fraction solved)",
        (14, 10),
        ("sans-serif", 19).into_font().color(&BLACK),
    ))?;
    // The legend: every planner of any set, once.
    let mut planners: Vec<&str> = curves.iter().map(|c| c.planner.as_str()).collect();
    planners.sort_by_key(|p| super::planner_rank(p));
    planners.dedup();
    for (k, p) in planners.iter().enumerate() {
        let x = 20 + 170 * k as i32;
        let y = 50;
        root.draw(&PathElement::new(
            vec![(x, y), (x + 30, y)],
            colour(p).stroke_width(3),
        ))?;
        root.draw(&Text::new(
            p.to_string(),
            (x + 38, y - 8),
            ("sans-serif", 15).into_font().color(&BLACK),
        ))?;
    }
    let body = root.margin(HEADER_H, 0, 0, 0);
    let rows = sets.len().div_ceil(cols).max(1);
    let cells = body.split_evenly((rows, cols));
    for (set, cell) in sets.iter().zip(cells.iter()) {
        let mine: Vec<&Curve> = curves.iter().filter(|c| c.set == set.name).collect();
        let t_end = mine
            .iter()
            .filter_map(|c| c.points.last())
            .map(|p| p.t_s)
            .fold(set.limit, f64::max);
        let y_max = mine
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.mean_cost))
            .fold(0.0, f64::max);
        let y_max = if y_max > 0.0 { 1.08 * y_max } else { 1.0 };
        let (top, bottom) = cell.split_vertically(COST_H);
        let mut chart = ChartBuilder::on(&top)
            .caption(
                format!("{}: {} problems, {} s", set.name, set.problems(), set.limit),
                ("sans-serif", 17),
            )
            .margin(8)
            .x_label_area_size(22)
            .y_label_area_size(52)
            .build_cartesian_2d(0.0..t_end, 0.0..y_max)?;
        chart
            .configure_mesh()
            .y_desc("mean best cost [s]")
            .bold_line_style(GRID)
            .light_line_style(TRANSPARENT)
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 13))
            .draw()?;
        for c in &mine {
            let pts: Vec<(f64, f64)> = c.points.iter().map(|p| (p.t_s, p.mean_cost)).collect();
            chart.draw_series(std::iter::once(PathElement::new(
                steps(&pts, t_end),
                colour(&c.planner).stroke_width(2),
            )))?;
        }
        let mut frac = ChartBuilder::on(&bottom)
            .margin(8)
            .x_label_area_size(34)
            .y_label_area_size(52)
            .build_cartesian_2d(0.0..t_end, 0.0..1.0)?;
        frac.configure_mesh()
            .x_desc("planning time (thread CPU) [s]")
            .y_desc("solved")
            .y_labels(3)
            .bold_line_style(GRID)
            .light_line_style(TRANSPARENT)
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 13))
            .draw()?;
        for c in &mine {
            let n = c.problems.max(1) as f64;
            let mut pts = vec![(0.0, 0.0)];
            pts.extend(c.points.iter().map(|p| (p.t_s, p.solved as f64 / n)));
            frac.draw_series(std::iter::once(PathElement::new(
                steps(&pts, t_end),
                colour(&c.planner).stroke_width(2),
            )))?;
        }
    }
    root.present()
        .map_err(|e| anyhow::anyhow!("cannot write the figure: {e}"))?;
    Ok(())
}
