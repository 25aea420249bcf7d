//! `s3f bench`: a planner on every problem of a file (`host_tools::bench`).

use crate::opts::{Budget, PlannerOpts};
use anyhow::Result;
use clap::Args;
use host_tools::args::{count_u64, positive_secs};
use host_tools::bench::{bench, check_problems, Outputs};
use host_tools::io::problems::read_problems;
use host_tools::run::{PlannerKind, RunClock};
use std::io::Write;
use std::path::PathBuf;

#[derive(Args)]
pub struct BenchArgs {
    /// Planner.
    #[arg(long, value_enum)]
    planner: PlannerKind,
    /// Problems file.
    #[arg(long)]
    problems: PathBuf,
    /// Seconds per problem [default: 10, none with --iterations alone], of
    /// the planning thread's CPU time: each planner gets the same budget
    /// however loaded the machine is (on a quiet machine, one bench per core,
    /// the same as wall-clock seconds). The times reported count the same.
    #[arg(long, value_parser = positive_secs)]
    time: Option<f64>,
    /// Iteration budget per problem: stop after N planner iterations. Alone,
    /// it makes the benchmark independent of the machine (the same seed and
    /// N write the same files but for their time columns); with
    /// --time, each run ends at whichever budget runs out first.
    #[arg(long, value_name = "N", value_parser = count_u64)]
    iterations: Option<u64>,
    /// Results CSV.
    #[arg(long, default_value = "results.csv")]
    out: PathBuf,
    /// Best-cost trace CSV (a row per improvement).
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Best solutions CSV (piecewise-constant controls).
    #[arg(long)]
    solutions: Option<PathBuf>,
    /// The CSVs' planner column (default: the planner's name), e.g.
    /// `--label 's3f-rrt* metric'` for a variant beside the default in one
    /// `s3f report`.
    #[arg(long)]
    label: Option<String>,
    /// Search counts CSV of s3f-rrt* (where its iterations and steer calls
    /// went), a row per problem.
    #[arg(long)]
    counts: Option<PathBuf>,
    #[command(flatten)]
    opts: PlannerOpts,
}

pub fn run(a: BenchArgs) -> Result<()> {
    let problems = read_problems(&a.problems)?;
    check_problems(&problems, a.planner, &a.problems)?;
    let budget = Budget::new(a.time, 10.0, a.iterations)?;
    let mut settings = a.opts.settings_for(problems[0].robot, a.planner, &budget)?;
    settings.clock = RunClock::ThreadCpu;
    let out = Outputs {
        results: a.out.clone(),
        trace: a.trace.clone(),
        solutions: a.solutions.clone(),
        label: a.label.clone(),
        counts: a.counts.clone(),
    };
    let n = problems.len();
    let summary = bench(&problems, &a.problems, &settings, &out, |i, _, solved| {
        print!("\r[{}/{}] {} solved so far", i + 1, n, solved);
        std::io::stdout().flush()?;
        Ok(())
    })?;
    println!();
    println!(
        "{}: failure rate {:.1}% ({} of {n} unsolved), median time to first solution {}",
        a.label.as_deref().unwrap_or(a.planner.name()),
        summary.failure_rate(),
        n - summary.solved,
        summary
            .median_first()
            .map_or("n/a".to_string(), |m| format!("{m:.3} s"))
    );
    println!("wrote {}", a.out.display());
    Ok(())
}
