//! Reading one bench (a results CSV and its trace) and finding the benches
//! of a folder, every value checked.

use super::ReportError;
use crate::bench::{RESULTS_HEADER, TRACE_HEADER};
use std::path::{Path, PathBuf};

/// One problem's run, from the results and trace CSVs.
#[derive(Clone, Debug, PartialEq)]
pub struct ProblemRun {
    /// Whether it was solved.
    pub solved: bool,
    /// Seconds to the first solution (solved runs).
    pub time_to_first: Option<f64>,
    /// Best cost at the end, seconds (solved runs).
    pub best_cost: Option<f64>,
    /// Planner iterations run.
    pub iterations: u64,
    /// (planning s, best cost s) at every improvement, in time order.
    pub trace: Vec<(f64, f64)>,
}

/// A planner's bench on a problem set.
#[derive(Clone, Debug, PartialEq)]
pub struct Bench {
    /// The planner, as its CSVs name it.
    pub planner: String,
    /// One per problem, in problem order.
    pub runs: Vec<ProblemRun>,
    /// Where the results came from (for messages).
    pub results: PathBuf,
}

/// The trace file beside a results file: `NAME.csv` → `NAME-trace.csv`.
pub fn trace_beside(results: &Path) -> PathBuf {
    let stem = results
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    results.with_file_name(format!("{stem}-trace.csv"))
}

/// The problem sets under `dir`: each sub-folder holding results CSVs (any
/// `NAME.csv` but `NAME-trace.csv`, `NAME-solutions.csv` and
/// `NAME-counts.csv`, which `s3f bench --counts` writes beside them), with
/// the results files sorted by name.
pub fn sets_in_dir(dir: &Path) -> Result<Vec<(String, Vec<PathBuf>)>, ReportError> {
    let mut sets = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|e| ReportError::io(dir, e))?;
    let mut subs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    subs.sort();
    for sub in subs {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&sub)
            .map_err(|e| ReportError::io(&sub, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| is_results_name(p))
            .collect();
        if files.is_empty() {
            continue;
        }
        files.sort();
        let name = sub
            .file_name()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
        sets.push((name, files));
    }
    Ok(sets)
}

fn is_results_name(p: &Path) -> bool {
    let name = p
        .file_name()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    p.is_file()
        && name.ends_with(".csv")
        && !name.ends_with("-trace.csv")
        && !name.ends_with("-solutions.csv")
        && !name.ends_with("-counts.csv")
}

fn reader(path: &Path) -> Result<csv::Reader<std::fs::File>, ReportError> {
    let f = std::fs::File::open(path).map_err(|e| ReportError::io(path, e))?;
    Ok(csv::ReaderBuilder::new().has_headers(true).from_reader(f))
}

fn check_header(
    r: &mut csv::Reader<std::fs::File>,
    path: &Path,
    expected: &[&str],
    what: &'static str,
) -> Result<(), ReportError> {
    let h = r.headers().map_err(|source| ReportError::Csv {
        path: path.to_path_buf(),
        source,
    })?;
    if h.iter().ne(expected.iter().copied()) {
        return Err(ReportError::Header {
            path: path.to_path_buf(),
            what,
            found: h.iter().collect::<Vec<_>>().join(","),
            expected: expected.join(","),
        });
    }
    Ok(())
}

/// A row's fields with where they are, for messages.
struct Row<'a> {
    path: &'a Path,
    line: u64,
    rec: &'a csv::StringRecord,
    header: &'a [&'static str],
}

impl Row<'_> {
    fn err(&self, column: &'static str, why: String) -> ReportError {
        ReportError::Field {
            path: self.path.to_path_buf(),
            line: self.line,
            column,
            why,
        }
    }

    fn get(&self, column: &'static str) -> &str {
        let i = self.header.iter().position(|h| *h == column).unwrap_or(0);
        self.rec.get(i).unwrap_or("")
    }

    fn count(&self, column: &'static str) -> Result<u64, ReportError> {
        let v = self.get(column);
        v.parse()
            .map_err(|_| self.err(column, format!("`{v}` is not a count")))
    }

    /// A finite, non-negative number; `None` when empty.
    fn secs(&self, column: &'static str) -> Result<Option<f64>, ReportError> {
        let v = self.get(column);
        if v.is_empty() {
            return Ok(None);
        }
        match v.parse::<f64>() {
            Ok(x) if x.is_finite() && x >= 0.0 => Ok(Some(x)),
            _ => Err(self.err(
                column,
                format!("`{v}` is not a non-negative number of seconds"),
            )),
        }
    }
}

fn record(
    r: &mut csv::Reader<std::fs::File>,
    path: &Path,
) -> Result<Option<(u64, csv::StringRecord)>, ReportError> {
    let mut rec = csv::StringRecord::new();
    let more = r.read_record(&mut rec).map_err(|source| ReportError::Csv {
        path: path.to_path_buf(),
        source,
    })?;
    let line = rec.position().map_or(0, |p| p.line());
    Ok(more.then_some((line, rec)))
}

/// Read the results CSV `results` and its trace CSV `trace`, and check
/// that they are one bench: one planner, problems 0, 1, … in order, a first
/// solution time and best cost for exactly the solved problems, and a trace
/// of solved problems only, each starting at its first solution and never
/// getting worse.
pub fn load_bench(results: &Path, trace: &Path) -> Result<Bench, ReportError> {
    let mut r = reader(results)?;
    check_header(&mut r, results, &RESULTS_HEADER, "results")?;
    let mut planner: Option<String> = None;
    let mut runs = Vec::new();
    while let Some((line, rec)) = record(&mut r, results)? {
        let row = Row {
            path: results,
            line,
            rec: &rec,
            header: &RESULTS_HEADER,
        };
        let problem = row.count("problem")?;
        if problem != runs.len() as u64 {
            return Err(row.err(
                "problem",
                format!("problem {problem} where {} was due", runs.len()),
            ));
        }
        let name = row.get("planner");
        match &planner {
            None => planner = Some(name.to_string()),
            Some(p) if p != name => {
                return Err(row.err("planner", format!("`{name}` in a bench of `{p}`")))
            }
            Some(_) => {}
        }
        let solved = match row.get("solved") {
            "true" => true,
            "false" => false,
            v => return Err(row.err("solved", format!("`{v}` is neither true nor false"))),
        };
        let time_to_first = row.secs("time_to_first_s")?;
        let best_cost = row.secs("best_cost_s")?;
        row.secs("first_cost_s")?;
        for (column, v) in [
            ("time_to_first_s", time_to_first),
            ("best_cost_s", best_cost),
        ] {
            if v.is_some() != solved {
                let why = if solved {
                    "empty in a solved run"
                } else {
                    "set in an unsolved run"
                };
                return Err(row.err(column, why.to_string()));
            }
        }
        let iterations = row.count("iterations")?;
        row.count("nodes")?;
        runs.push(ProblemRun {
            solved,
            time_to_first,
            best_cost,
            iterations,
            trace: Vec::new(),
        });
    }
    let planner = planner.ok_or_else(|| ReportError::Field {
        path: results.to_path_buf(),
        line: 1,
        column: "problem",
        why: "no runs".to_string(),
    })?;
    read_trace(trace, results, &planner, &mut runs)?;
    Ok(Bench {
        planner,
        runs,
        results: results.to_path_buf(),
    })
}

fn read_trace(
    trace: &Path,
    results: &Path,
    planner: &str,
    runs: &mut [ProblemRun],
) -> Result<(), ReportError> {
    let mismatch = |why: String| ReportError::Mismatch {
        trace: trace.to_path_buf(),
        results: results.to_path_buf(),
        why,
    };
    let mut r = reader(trace)?;
    check_header(&mut r, trace, &TRACE_HEADER, "trace")?;
    let mut last_problem = 0u64;
    while let Some((line, rec)) = record(&mut r, trace)? {
        let row = Row {
            path: trace,
            line,
            rec: &rec,
            header: &TRACE_HEADER,
        };
        let problem = row.count("problem")?;
        if problem < last_problem {
            return Err(row.err(
                "problem",
                format!("problem {problem} after problem {last_problem}"),
            ));
        }
        last_problem = problem;
        let name = row.get("planner");
        if name != planner {
            return Err(mismatch(format!(
                "line {line}: planner `{name}`, the results' is `{planner}`"
            )));
        }
        let t = row
            .secs("t_s")?
            .ok_or_else(|| row.err("t_s", "empty".to_string()))?;
        let cost = row
            .secs("best_cost_s")?
            .ok_or_else(|| row.err("best_cost_s", "empty".to_string()))?;
        row.count("iteration")?;
        let n = runs.len();
        let run = usize::try_from(problem)
            .ok()
            .and_then(|i| runs.get_mut(i))
            .ok_or_else(|| {
                mismatch(format!(
                    "line {line}: problem {problem}, the results have {n}"
                ))
            })?;
        if !run.solved {
            return Err(mismatch(format!(
                "line {line}: an improvement of problem {problem}, unsolved in the results"
            )));
        }
        if let Some(&(t0, c0)) = run.trace.last() {
            if t < t0 {
                return Err(row.err("t_s", format!("{t} s before the previous row's {t0} s")));
            }
            if cost > c0 {
                return Err(row.err(
                    "best_cost_s",
                    format!("{cost} s, worse than the previous best {c0} s"),
                ));
            }
        }
        run.trace.push((t, cost));
    }
    for (i, run) in runs.iter().enumerate() {
        let Some(first) = run.time_to_first else {
            continue;
        };
        match run.trace.first() {
            Some(&(t, _)) if (t - first).abs() > 1e-9 => {
                return Err(mismatch(format!(
                    "problem {i}: first improvement at {t} s, first solution at {first} s"
                )))
            }
            // A start inside the goal region: solved at once, no improvement.
            None if first != 0.0 => {
                return Err(mismatch(format!(
                    "problem {i}: solved at {first} s but no improvement traced"
                )))
            }
            _ => {}
        }
    }
    Ok(())
}
