//! `s3f report`: the paper's planning table and figure from `s3f bench`
//! outputs (`host_tools::report`).

use anyhow::{bail, Context, Result};
use clap::Args;
use host_tools::report::{
    inputs_in_dir, load::trace_beside, load_sets, write_report, Input, ReportSettings, OUTPUTS,
};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ReportArgs {
    /// Folder of benches: a sub-folder per problem set (its name names the
    /// set), holding a results CSV per planner (`NAME.csv`, any NAME) and
    /// its trace beside it (`NAME-trace.csv`), as `docs/planning/run.sh`
    /// lays them out.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["results", "traces"])]
    dir: Option<PathBuf>,
    /// Results CSVs instead of --dir (comma-separated); each one's set is
    /// the name of the folder it is in.
    #[arg(long, value_delimiter = ',', value_name = "A.csv,B.csv,..")]
    results: Vec<PathBuf>,
    /// Their traces, in the same order [default: NAME-trace.csv beside
    /// each NAME.csv].
    #[arg(long, value_delimiter = ',', value_name = "A-trace.csv,..")]
    traces: Vec<PathBuf>,
    /// The benches' wall-clock budget per run (their --time), the same for
    /// every set (SECS) or per set (SET=SECS, comma-separated; a plain SECS
    /// among them applies to the sets not named).
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "SECS|SET=SECS,..",
        required = true
    )]
    limit: Vec<String>,
    /// The planner costs are compared with.
    #[arg(long, default_value_t = ReportSettings::default().baseline)]
    baseline: String,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

fn secs(v: &str, what: &str) -> Result<f64> {
    let x: f64 = v
        .parse()
        .ok()
        .filter(|x: &f64| x.is_finite() && *x > 0.0)
        .with_context(|| format!("--limit {what}: `{v}` is not a positive number of seconds"))?;
    Ok(x)
}

fn settings(a: &ReportArgs) -> Result<ReportSettings> {
    let mut s = ReportSettings {
        baseline: a.baseline.clone(),
        ..ReportSettings::default()
    };
    for item in &a.limit {
        match item.split_once('=') {
            Some((set, v)) => s.limits.push((set.to_string(), secs(v, item)?)),
            None if s.default_limit.is_none() => s.default_limit = Some(secs(item, item)?),
            None => bail!("--limit: two limits for every set ({item})"),
        }
    }
    s.validate()?;
    Ok(s)
}

fn inputs(a: &ReportArgs) -> Result<Vec<Input>> {
    if let Some(d) = &a.dir {
        return Ok(inputs_in_dir(d)?);
    }
    if a.results.is_empty() {
        bail!("name the benches: --dir DIR or --results A.csv,B.csv,..");
    }
    if !a.traces.is_empty() && a.traces.len() != a.results.len() {
        bail!(
            "{} results but {} traces: give a trace per results CSV, in the same order",
            a.results.len(),
            a.traces.len()
        );
    }
    Ok(a.results
        .iter()
        .enumerate()
        .map(|(i, r)| Input {
            set: set_of(r),
            results: r.clone(),
            trace: a.traces.get(i).cloned().unwrap_or_else(|| trace_beside(r)),
        })
        .collect())
}

/// The name of the folder a results file is in.
fn set_of(results: &Path) -> String {
    results
        .canonicalize()
        .ok()
        .as_deref()
        .and_then(Path::parent)
        .and_then(Path::file_name)
        .map_or_else(|| ".".to_string(), |n| n.to_string_lossy().into_owned())
}

pub fn run(a: ReportArgs) -> Result<()> {
    let s = settings(&a)?;
    let sets = load_sets(&inputs(&a)?, &s)?;
    let rows = write_report(&sets, &s, &a.out)?;
    let table = std::fs::read_to_string(a.out.join(OUTPUTS[0]))?;
    print!("{table}");
    println!(
        "{} rows over {} sets; wrote {} in {}",
        rows.len(),
        sets.len(),
        OUTPUTS.join(", "),
        a.out.display()
    );
    Ok(())
}
