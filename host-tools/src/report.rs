//! `s3f report`: the paper's planning evaluation from `s3f bench` outputs
//! of several planners on the same problems: its table (failure rate, time
//! to the first solution) with the best cost at the limit, the cost against
//! SST's and the iteration rate, and its figure (mean best cost against
//! planning time, a panel per problem set).
//!
//! Input: per problem set (a robot on one kind of map), a results CSV and a
//! trace CSV per planner, as `s3f bench --out --trace` writes them. The
//! files are checked against each other, so a table never mixes problem
//! sets or pairs a trace with another run's results.

pub mod figure;
pub mod load;
pub mod table;

use std::path::{Path, PathBuf};

pub use figure::{curves, draw_figure, write_curves, Curve, CurvePoint};
pub use load::{load_bench, sets_in_dir, Bench, ProblemRun};
pub use table::{summarise, write_csv, write_markdown, Row};

/// What a report could not read or match.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A file is not CSV as `s3f bench` writes it.
    #[error("{path}: {source}")]
    Csv { path: PathBuf, source: csv::Error },
    /// A CSV's header is not the expected one.
    #[error("{path}: header `{found}`, expected `{expected}` (an `s3f bench` {what} CSV)")]
    Header {
        path: PathBuf,
        what: &'static str,
        found: String,
        expected: String,
    },
    /// A value that cannot be what its column says.
    #[error("{path}:{line}: column {column}: {why}")]
    Field {
        path: PathBuf,
        line: u64,
        column: &'static str,
        why: String,
    },
    /// A trace that does not belong to its results.
    #[error("{trace} does not match {results}: {why}")]
    Mismatch {
        trace: PathBuf,
        results: PathBuf,
        why: String,
    },
    /// Two benches of one set that did not run the same problems.
    #[error("set {set}: {a} has {na} problems, {b} has {nb}: not the same problem set")]
    ProblemCount {
        set: String,
        a: PathBuf,
        na: usize,
        b: PathBuf,
        nb: usize,
    },
    /// One planner twice in a set.
    #[error("set {set}: planner {planner} in both {a} and {b}")]
    Duplicate {
        set: String,
        planner: String,
        a: PathBuf,
        b: PathBuf,
    },
    /// A figure could not be drawn.
    #[error("cannot draw {path}: {why}")]
    Draw { path: PathBuf, why: String },
    /// Nothing to report on.
    #[error("no results CSVs found{0}")]
    Empty(String),
    /// A bad setting.
    #[error("{0}")]
    Settings(String),
}

impl ReportError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// How to read and summarise the benches.
#[derive(Clone, Debug, PartialEq)]
pub struct ReportSettings {
    /// Wall-clock budget per run of each set, seconds (the benches' `--time`;
    /// a CSV does not record it): the iteration rate divides by it.
    pub limits: Vec<(String, f64)>,
    /// The budget of the sets `limits` does not name, if any.
    pub default_limit: Option<f64>,
    /// The planner the costs are compared with (the paper's strongest
    /// baseline).
    pub baseline: String,
}

impl Default for ReportSettings {
    fn default() -> Self {
        Self {
            limits: Vec::new(),
            default_limit: None,
            baseline: "sst".to_string(),
        }
    }
}

impl ReportSettings {
    /// Refuse budgets that are not positive and finite.
    pub fn validate(&self) -> Result<(), ReportError> {
        let bad = |v: f64| !(v.is_finite() && v > 0.0);
        if let Some((set, v)) = self.limits.iter().find(|(_, v)| bad(*v)) {
            return Err(ReportError::Settings(format!(
                "limit of {set}: {v} is not a positive number of seconds"
            )));
        }
        if let Some(v) = self.default_limit.filter(|v| bad(*v)) {
            return Err(ReportError::Settings(format!(
                "limit {v} is not a positive number of seconds"
            )));
        }
        Ok(())
    }

    /// The budget of `set`.
    pub fn limit(&self, set: &str) -> Result<f64, ReportError> {
        self.limits
            .iter()
            .find(|(s, _)| s == set)
            .map(|(_, v)| *v)
            .or(self.default_limit)
            .ok_or_else(|| {
                ReportError::Settings(format!(
                    "no time limit for set {set}: pass --limit {set}=SECS (the benches' --time)"
                ))
            })
    }
}

/// The benches of one problem set, checked to be on the same problems.
#[derive(Clone, Debug, PartialEq)]
pub struct Set {
    /// Its name (the folder of its CSVs).
    pub name: String,
    /// Wall-clock budget per run, seconds.
    pub limit: f64,
    /// One per planner, in [`planner_rank`] order.
    pub benches: Vec<Bench>,
}

impl Set {
    /// Gather `benches` into a set: the same number of problems in each,
    /// one per planner.
    pub fn new(name: &str, limit: f64, mut benches: Vec<Bench>) -> Result<Self, ReportError> {
        benches.sort_by_key(|b| planner_rank(&b.planner));
        for w in benches.windows(2) {
            if w[0].runs.len() != w[1].runs.len() {
                return Err(ReportError::ProblemCount {
                    set: name.to_string(),
                    a: w[0].results.clone(),
                    na: w[0].runs.len(),
                    b: w[1].results.clone(),
                    nb: w[1].runs.len(),
                });
            }
            if w[0].planner == w[1].planner {
                return Err(ReportError::Duplicate {
                    set: name.to_string(),
                    planner: w[0].planner.clone(),
                    a: w[0].results.clone(),
                    b: w[1].results.clone(),
                });
            }
        }
        Ok(Self {
            name: name.to_string(),
            limit,
            benches,
        })
    }

    /// Problems in the set.
    pub fn problems(&self) -> usize {
        self.benches.first().map_or(0, |b| b.runs.len())
    }
}

/// Order of planners in tables and legends: the paper's, then by name.
pub fn planner_rank(name: &str) -> (usize, String) {
    let known = ["rrt", "sst", "nlp-rrt*", "s3f-rrt*"];
    let i = known.iter().position(|k| *k == name).unwrap_or(known.len());
    (i, name.to_string())
}

/// Order of sets: generated maps before real BARN grids (`barn-` prefix),
/// robots as the paper lists them, then by name.
pub fn set_rank(name: &str) -> (bool, usize, String) {
    let (barn, robot) = match name.strip_prefix("barn-") {
        Some(r) => (true, r),
        None => (false, name),
    };
    let known = ["dubins", "trailer", "quadrotor"];
    let i = known
        .iter()
        .position(|k| *k == robot)
        .unwrap_or(known.len());
    (barn, i, name.to_string())
}

/// One bench to read: its set, results CSV and trace CSV.
#[derive(Clone, Debug, PartialEq)]
pub struct Input {
    /// The problem set it ran on.
    pub set: String,
    /// Its results CSV.
    pub results: PathBuf,
    /// Its trace CSV.
    pub trace: PathBuf,
}

/// The inputs of `dir` laid out as `SET/NAME.csv` with `SET/NAME-trace.csv`
/// beside each (see [`sets_in_dir`]).
pub fn inputs_in_dir(dir: &Path) -> Result<Vec<Input>, ReportError> {
    let sets = sets_in_dir(dir)?;
    if sets.is_empty() {
        return Err(ReportError::Empty(format!(
            " in the sub-folders of {}",
            dir.display()
        )));
    }
    Ok(sets
        .into_iter()
        .flat_map(|(set, files)| {
            files.into_iter().map(move |results| Input {
                set: set.clone(),
                trace: load::trace_beside(&results),
                results,
            })
        })
        .collect())
}

/// Read and check every input and gather them into sets, in [`set_rank`]
/// order.
pub fn load_sets(inputs: &[Input], settings: &ReportSettings) -> Result<Vec<Set>, ReportError> {
    settings.validate()?;
    if inputs.is_empty() {
        return Err(ReportError::Empty(String::new()));
    }
    let mut names: Vec<&str> = inputs.iter().map(|i| i.set.as_str()).collect();
    names.sort_by_key(|n| set_rank(n));
    names.dedup();
    names
        .into_iter()
        .map(|name| {
            let limit = settings.limit(name)?;
            let benches = inputs
                .iter()
                .filter(|i| i.set == name)
                .map(|i| load_bench(&i.results, &i.trace))
                .collect::<Result<Vec<_>, _>>()?;
            Set::new(name, limit, benches)
        })
        .collect()
}

/// Files a report writes in its folder.
pub const OUTPUTS: [&str; 5] = [
    "table.md",
    "table.csv",
    "best-cost.csv",
    "best-cost.svg",
    "best-cost.png",
];

/// Write the report of `sets` into `out` ([`OUTPUTS`]); returns the table.
pub fn write_report(
    sets: &[Set],
    settings: &ReportSettings,
    out: &Path,
) -> Result<Vec<Row>, ReportError> {
    std::fs::create_dir_all(out).map_err(|e| ReportError::io(out, e))?;
    let rows: Vec<Row> = sets
        .iter()
        .flat_map(|s| summarise(s, &settings.baseline))
        .collect();
    write_markdown(&rows, sets, &settings.baseline, &out.join(OUTPUTS[0]))?;
    write_csv(&rows, &out.join(OUTPUTS[1]))?;
    let curves: Vec<Curve> = sets.iter().flat_map(curves).collect();
    write_curves(&curves, &out.join(OUTPUTS[2]))?;
    draw_figure(sets, &curves, &out.join(OUTPUTS[3]))?;
    draw_figure(sets, &curves, &out.join(OUTPUTS[4]))?;
    Ok(rows)
}
