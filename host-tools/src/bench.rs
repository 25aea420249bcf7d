//! The benchmark harness of `s3f bench`: one planner run per problem of a
//! problems file, written as it goes (results, best-cost trace, best
//! solutions as CSV), so an interrupted benchmark keeps what it measured.

use crate::io::map::load_map;
use crate::io::problems::ProblemSpec;
use crate::run::{run, with_big_stack, PlannerKind, Report, RunSettings};
use crate::HostMap;
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Columns of the results CSV, a row per problem.
pub const RESULTS_HEADER: [&str; 8] = [
    "problem",
    "planner",
    "solved",
    "time_to_first_s",
    "first_cost_s",
    "best_cost_s",
    "iterations",
    "nodes",
];

/// Columns of the trace CSV, a row per improvement of a problem's best
/// cost: `t_s` the planning thread's CPU seconds by then (`s3f bench`'s
/// clock), `iteration` the planner iterations by then.
pub const TRACE_HEADER: [&str; 5] = ["problem", "planner", "t_s", "best_cost_s", "iteration"];

/// Where a benchmark writes.
#[derive(Clone, Debug)]
pub struct Outputs {
    /// Results CSV ([`RESULTS_HEADER`]).
    pub results: PathBuf,
    /// Best-cost trace CSV ([`TRACE_HEADER`]).
    pub trace: Option<PathBuf>,
    /// Best solutions CSV: `problem,segment,duration_s,u1..`, the controls
    /// piecewise constant (padded to the widest robot of the file).
    pub solutions: Option<PathBuf>,
    /// What the CSVs' `planner` column says (`None`: the planner's name):
    /// variants of one planner (other settings, another model) then sit
    /// side by side in one `s3f report`.
    pub label: Option<String>,
    /// Search counts CSV ([`counts_header`]), a row per problem, for a
    /// steering RRT* (other planners write none).
    pub counts: Option<PathBuf>,
}

/// The search counts CSV's columns after `problem` and `solved`, named:
/// the iterations, [`SearchCounts`](s3f_core::planner::SearchCounts)'s
/// fields and the nodes rewiring moved. One list, so that the header and
/// every row keep one order.
fn count_columns(
    iterations: u64,
    c: &s3f_core::planner::SearchCounts,
    rewired: u64,
) -> [(&'static str, u64); 24] {
    [
        ("iterations", iterations),
        ("samples_pruned", c.samples_pruned),
        ("unreachable_samples", c.unreachable_samples),
        ("steers_to", c.steers_to),
        ("steers_empty", c.steers_empty),
        ("collided", c.collided),
        ("arrived", c.arrived),
        ("arrival_nodes", c.arrival_nodes),
        ("partial_nodes", c.partial_nodes),
        ("rewire_steers", c.rewire_steers),
        ("rewired", rewired),
        ("goal_steers", c.goal_steers),
        ("goal_arrivals", c.goal_arrivals),
        ("goals_lost", c.goals_lost),
        ("shortcut_steers", c.shortcut_steers),
        ("shortcuts", c.shortcuts),
        ("shortcut_idle", c.shortcut_idle),
        ("shortcut_empty", c.shortcut_empty),
        ("shortcut_dearer", c.shortcut_dearer),
        ("shortcut_collided", c.shortcut_collided),
        ("shortcut_missed", c.shortcut_missed),
        ("shortcut_tail", c.shortcut_tail),
        ("smooth_steers", c.smooth_steers),
        ("smooths", c.smooths),
    ]
}

/// Columns of the search counts CSV: `problem`, `solved`, then
/// [`count_columns`]'s.
pub fn counts_header() -> Vec<&'static str> {
    let cols = count_columns(0, &Default::default(), 0);
    ["problem", "solved"]
        .into_iter()
        .chain(cols.iter().map(|(name, _)| *name))
        .collect()
}

/// What a benchmark found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    /// Problems run.
    pub problems: usize,
    /// Problems solved.
    pub solved: usize,
    /// Seconds to the first solution of every solved problem.
    pub firsts: Vec<f64>,
}

impl Summary {
    /// Percentage of problems left unsolved.
    pub fn failure_rate(&self) -> f64 {
        100.0 * (self.problems - self.solved) as f64 / self.problems.max(1) as f64
    }

    /// Median time to the first solution over the solved problems.
    pub fn median_first(&self) -> Option<f64> {
        let mut v = self.firsts.clone();
        if v.is_empty() {
            return None;
        }
        v.sort_by(|a, b| a.total_cmp(b));
        let n = v.len();
        Some(if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        })
    }
}

/// Refuse a problem set `planner` cannot bench: none, or several robots
/// for S3F-RRT* (one model per run).
pub fn check_problems(problems: &[ProblemSpec], planner: PlannerKind, file: &Path) -> Result<()> {
    if problems.is_empty() {
        bail!("{} holds no problems", file.display());
    }
    let robots: std::collections::BTreeSet<&str> =
        problems.iter().map(|p| p.robot.name()).collect();
    if planner == PlannerKind::S3fRrtStar && robots.len() > 1 {
        bail!("s3f-rrt* benches one robot per problems file (its model); this one has {robots:?}");
    }
    Ok(())
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x:.6}"))
}

/// Run `settings` on every problem (read from `file`, named in errors),
/// problem i with planner seed `settings.seed + i`; `on_problem(i, report,
/// solved so far)` follows the progress.
pub fn bench(
    problems: &[ProblemSpec],
    file: &Path,
    settings: &RunSettings,
    out: &Outputs,
    mut on_problem: impl FnMut(usize, &Report, usize) -> Result<()>,
) -> Result<Summary> {
    let name = match &out.label {
        None => settings.planner.name(),
        Some(l) if l.trim().is_empty() || l.contains(['\n', '\r', ',']) => {
            anyhow::bail!(
                "a planner label needs a non-blank name without commas or line breaks, not {l:?}"
            )
        }
        Some(l) => l.as_str(),
    };
    let mut results = csv::Writer::from_path(&out.results)
        .with_context(|| format!("cannot write {}", out.results.display()))?;
    results.write_record(RESULTS_HEADER)?;
    let mut trace = out.trace.as_ref().map(csv::Writer::from_path).transpose()?;
    if let Some(t) = trace.as_mut() {
        t.write_record(TRACE_HEADER)?;
    }
    let max_nu = problems
        .iter()
        .map(|p| p.robot.control_names().len())
        .max()
        .unwrap_or(0);
    let mut sol = out
        .solutions
        .as_ref()
        .map(csv::Writer::from_path)
        .transpose()?;
    if let Some(w) = sol.as_mut() {
        let mut h = vec!["problem".to_string(), "segment".into(), "duration_s".into()];
        h.extend((1..=max_nu).map(|i| format!("u{i}")));
        w.write_record(&h)?;
    }
    let mut counts = out
        .counts
        .as_ref()
        .filter(|_| settings.planner == PlannerKind::S3fRrtStar)
        .map(csv::Writer::from_path)
        .transpose()?;
    if let Some(w) = counts.as_mut() {
        w.write_record(counts_header())?;
    }
    let mut maps: HashMap<PathBuf, HostMap> = HashMap::new();
    let mut summary = Summary {
        problems: problems.len(),
        ..Summary::default()
    };
    for (i, p) in problems.iter().enumerate() {
        if !maps.contains_key(&p.map_path) {
            let m = load_map(&p.map_path).with_context(|| {
                format!("line {}: cannot load map {}", p.line, p.map_path.display())
            })?;
            maps.insert(p.map_path.clone(), m);
        }
        let map = &maps[&p.map_path];
        let mut s = settings.clone();
        s.seed = settings.seed.wrapping_add(i as u64);
        let r = with_big_stack(|| {
            crate::with_robot!(p.robot, |rb| run(rb, map, &p.start, &p.goal, &s))
        })
        .with_context(|| format!("{}:{}", file.display(), p.line))?;
        results.write_record([
            i.to_string(),
            name.to_string(),
            r.solved.to_string(),
            opt(r.time_to_first),
            opt(r.first_cost),
            opt(r.best_cost),
            r.iterations.to_string(),
            r.nodes.to_string(),
        ])?;
        results.flush()?;
        if let Some(t) = trace.as_mut() {
            for im in &r.trace {
                t.write_record([
                    i.to_string(),
                    name.to_string(),
                    format!("{:.6}", im.t_s),
                    format!("{:.6}", im.cost),
                    im.iteration.to_string(),
                ])?;
            }
            t.flush()?;
        }
        if let Some(w) = sol.as_mut() {
            for (k, (d, u)) in r.legs.iter().enumerate() {
                let mut row = vec![i.to_string(), k.to_string(), format!("{d:.6}")];
                row.extend(u.iter().map(|v| format!("{v}")));
                row.resize(3 + max_nu, String::new());
                w.write_record(&row)?;
            }
            w.flush()?;
        }
        if let (Some(w), Some((c, rewired))) = (counts.as_mut(), r.search) {
            let cols = count_columns(r.iterations, &c, rewired);
            let mut rec = vec![i.to_string(), r.solved.to_string()];
            rec.extend(cols.iter().map(|(_, v)| v.to_string()));
            w.write_record(&rec)?;
            w.flush()?;
        }
        if r.solved {
            summary.solved += 1;
            summary.firsts.extend(r.time_to_first);
        }
        on_problem(i, &r, summary.solved)?;
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_of_first_solutions() {
        let mut s = Summary {
            problems: 4,
            solved: 3,
            firsts: vec![3.0, 1.0, 2.0],
        };
        assert_eq!(s.median_first(), Some(2.0));
        assert_eq!(s.failure_rate(), 25.0);
        s.firsts.push(10.0);
        assert_eq!(s.median_first(), Some(2.5));
        assert_eq!(Summary::default().median_first(), None);
    }
}
