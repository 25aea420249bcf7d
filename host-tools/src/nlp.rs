//! One boundary-value solve per pair, reported in plain vectors for the CLI
//! and the dataset writer; many of them in parallel, as `s3f nlp` writes
//! and summarises them.

use crate::collocation::{solve, timed, Settings};
use crate::pairs::Pair;
use crate::robot::RobotKind;
use anyhow::{Context, Result};
use s3f_core::robot::Dynamics;
use std::path::Path;

/// What one solve produced.
#[derive(Clone, Debug, PartialEq)]
pub struct NlpResult {
    /// `converged`, `infeasible`, `max_iterations`, `numerical_error` or `invalid_input`.
    pub status: &'static str,
    /// The failure's message (empty when converged).
    pub message: String,
    /// Optimal time, seconds.
    pub tf: Option<f64>,
    /// Wall time of the solve, seconds.
    pub solve_s: f64,
    /// The solving thread's CPU time, seconds (what a paired comparison on
    /// a loaded machine reads; NaN where the platform has no thread clock).
    pub cpu_s: f64,
    /// SCvx iterations over all of the solve's subproblems.
    pub iterations: usize,
    /// State reached by re-integrating the returned controls.
    pub reached: Option<Vec<f64>>,
    /// States at the collocation nodes.
    pub x: Vec<Vec<f64>>,
    /// Controls at the collocation nodes.
    pub u: Vec<Vec<f64>>,
    /// The guess family the optimum came from (empty unless converged).
    pub family: String,
}

fn generic<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    pair: &Pair,
    s: &Settings,
) -> NlpResult {
    let (Ok(a), Ok(b)) = (
        <[f64; NX]>::try_from(pair.0.as_slice()),
        <[f64; NX]>::try_from(pair.1.as_slice()),
    ) else {
        return NlpResult {
            status: "invalid_input",
            message: format!("expected {NX} values per state"),
            tf: None,
            solve_s: 0.0,
            cpu_s: 0.0,
            iterations: 0,
            reached: None,
            x: vec![],
            u: vec![],
            family: String::new(),
        };
    };
    let cpu0 = cpu_time::ThreadTime::try_now().ok();
    let (r, secs) = timed(|| solve(&robot, &a, &b, s));
    let cpu = cpu0.map_or(f64::NAN, |t| t.elapsed().as_secs_f64());
    match r {
        Ok(o) => NlpResult {
            status: "converged",
            message: String::new(),
            tf: Some(o.traj.tf),
            solve_s: secs,
            cpu_s: cpu,
            iterations: o.total_iterations,
            reached: Some(o.reached.to_vec()),
            x: o.traj.x.iter().map(|v| v.to_vec()).collect(),
            u: o.traj.u.iter().map(|v| v.to_vec()).collect(),
            family: o.family,
        },
        Err(e) => NlpResult {
            status: e.status(),
            message: e.to_string(),
            tf: None,
            solve_s: secs,
            cpu_s: cpu,
            iterations: 0,
            reached: None,
            x: vec![],
            u: vec![],
            family: String::new(),
        },
    }
}

/// Solve one pair for `robot`.
pub fn solve_pair(robot: RobotKind, pair: &Pair, s: &Settings) -> NlpResult {
    crate::with_robot!(robot, |r| generic(r, pair, s))
}

/// Median and 95th percentile of a sample (nearest rank).
pub fn median_p95(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| s[((p * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
    Some((q(0.5), q(0.95)))
}

/// Solve every pair on `threads` workers (`None`: all cores) behind a
/// progress bar; results in the pairs' order.
pub fn solve_pairs(
    robot: RobotKind,
    pairs: &[Pair],
    s: &Settings,
    threads: Option<usize>,
) -> Result<Vec<NlpResult>> {
    let mut out = vec![None; pairs.len()];
    crate::par::solve_all(
        pairs,
        threads,
        &format!("nlp {robot}"),
        |p| solve_pair(robot, p, s),
        |i, _, r| {
            let ok = r.status == "converged";
            out[i] = Some(r);
            Ok(ok)
        },
    )?;
    Ok(out.into_iter().flatten().collect())
}

/// Write results as `s3f nlp`'s CSV: `index,status,tf,solve_s,cpu_s,iterations`,
/// then the reached state and the winning guess family (empty unless
/// converged).
pub fn write_csv(path: &Path, robot: RobotKind, results: &[NlpResult]) -> Result<()> {
    let mut w =
        csv::Writer::from_path(path).with_context(|| format!("cannot write {}", path.display()))?;
    let mut header: Vec<String> = ["index", "status", "tf", "solve_s", "cpu_s", "iterations"]
        .map(String::from)
        .to_vec();
    header.extend(robot.state_names().iter().map(|n| n.to_string()));
    header.push("guess".into());
    w.write_record(&header)?;
    for (i, r) in results.iter().enumerate() {
        let mut row = vec![
            i.to_string(),
            r.status.to_string(),
            r.tf.map_or(String::new(), |t| format!("{t:.6}")),
            format!("{:.6}", r.solve_s),
            format!("{:.6}", r.cpu_s),
            r.iterations.to_string(),
        ];
        match &r.reached {
            Some(x) => row.extend(x.iter().map(|v| format!("{v:.6}"))),
            None => row.extend(std::iter::repeat_n(String::new(), robot.nx())),
        }
        row.push(r.family.clone());
        w.write_record(&row)?;
    }
    w.flush()?;
    Ok(())
}

/// The results in words: how many converged, by status, and solve times.
pub fn describe(robot: RobotKind, results: &[NlpResult]) -> String {
    let n = results.len();
    let conv: Vec<f64> = results
        .iter()
        .filter(|r| r.status == "converged")
        .map(|r| r.solve_s)
        .collect();
    let all: Vec<f64> = results.iter().map(|r| r.solve_s).collect();
    let mut by_status: std::collections::BTreeMap<&str, usize> = Default::default();
    for r in results {
        *by_status.entry(r.status).or_default() += 1;
    }
    let mut text = format!(
        "{robot}: {} of {n} converged ({:.1}%); {}",
        conv.len(),
        100.0 * conv.len() as f64 / n.max(1) as f64,
        by_status
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if let Some((m, p)) = median_p95(&all) {
        text += &format!("\nsolve time over all pairs: median {m:.3} s, p95 {p:.3} s");
    }
    if let Some((m, p)) = median_p95(&conv) {
        text += &format!("\nsolve time of converged pairs: median {m:.3} s, p95 {p:.3} s");
    }
    let cpu: Vec<f64> = results
        .iter()
        .map(|r| r.cpu_s)
        .filter(|t| t.is_finite())
        .collect();
    if let Some((m, p)) = median_p95(&cpu) {
        text += &format!("\nthread CPU time over all pairs: median {m:.3} s, p95 {p:.3} s");
    }
    text
}

/// One solution drawn by [`plot_solutions`].
pub struct Drawn<'a> {
    /// Legend label (e.g. the search and its time).
    pub label: String,
    /// The solution.
    pub result: &'a NlpResult,
}

fn footprint_points<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    x: &[Vec<f64>],
) -> Vec<Vec<(f64, f64)>> {
    use s3f_core::robot::Footprint;
    let mut lines = vec![vec![], vec![]];
    for v in x {
        let s: [f32; NX] = core::array::from_fn(|i| v.get(i).copied().unwrap_or(0.0) as f32);
        match robot.footprint(&s) {
            Footprint::Discs { centers, count, .. } => {
                for (line, c) in lines.iter_mut().zip(&centers[..count]) {
                    line.push((c[0] as f64, c[1] as f64));
                }
            }
            Footprint::Sphere { center, .. } => {
                lines[0].push((center[0] as f64, center[1] as f64));
            }
        }
    }
    lines.retain(|l| !l.is_empty());
    lines
}

/// Draw solutions of one pair in the plane (SVG, or PNG by extension): the
/// robot's first footprint disc solid with a dot at every node, a towed
/// trailer's disc dashed, a colour per solution; start (green) and goal
/// (black) marked.
pub fn plot_solutions(
    out: &Path,
    robot: RobotKind,
    pair: &Pair,
    title: &str,
    drawn: &[Drawn<'_>],
) -> Result<()> {
    use plotters::prelude::*;
    crate::plot::register_fonts();
    let dims = (640, 660);
    if out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        draw_solutions(
            BitMapBackend::new(out, dims).into_drawing_area(),
            robot,
            pair,
            title,
            drawn,
        )
    } else {
        draw_solutions(
            SVGBackend::new(out, dims).into_drawing_area(),
            robot,
            pair,
            title,
            drawn,
        )
    }
}

fn draw_solutions<DB: plotters::prelude::DrawingBackend>(
    root: plotters::prelude::DrawingArea<DB, plotters::coord::Shift>,
    robot: RobotKind,
    pair: &Pair,
    title: &str,
    drawn: &[Drawn<'_>],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    use plotters::prelude::*;
    const COLOURS: [RGBColor; 4] = [
        RGBColor(30, 80, 220),
        RGBColor(220, 60, 30),
        RGBColor(20, 150, 60),
        RGBColor(150, 60, 190),
    ];
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 17))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(-5.5f64..5.5, -5.5f64..5.5)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 12))
        .draw()?;
    for (k, d) in drawn.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        let lines = crate::with_robot!(robot, |r| footprint_points(r, &d.result.x));
        for (j, line) in lines.iter().enumerate() {
            if j == 0 {
                chart
                    .draw_series(LineSeries::new(line.clone(), c.stroke_width(2)))?
                    .label(d.label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                    });
                chart.draw_series(line.iter().map(|&p| Circle::new(p, 2, c.filled())))?;
            } else {
                chart.draw_series(DashedLineSeries::new(line.clone(), 5, 4, c.stroke_width(1)))?;
            }
        }
    }
    for (x, colour) in [(&pair.0, RGBColor(20, 170, 60)), (&pair.1, BLACK)] {
        let pts = crate::with_robot!(robot, |r| footprint_points(r, std::slice::from_ref(x)));
        for (j, p) in pts.iter().enumerate() {
            let size = if j == 0 { 6 } else { 4 };
            chart.draw_series(
                p.iter()
                    .map(|&q| Circle::new(q, size, colour.stroke_width(2))),
            )?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()?;
    Ok(())
}
