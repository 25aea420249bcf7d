//! `s3f`: plan, generate problems, benchmark planners, make datasets, train
//! and evaluate S3F models. Each command's module parses its arguments and
//! calls the `host_tools` library, which does the work.

mod bench;
mod blob;
mod dataset;
mod distil;
mod eval_cost;
mod eval_steer;
mod nlp;
mod opts;
mod plan;
mod problems;
mod report;
mod steer;
mod train;
mod train_cost;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "s3f",
    version,
    about = "Kinodynamic planning with learned steering functions (S3F)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// Every command takes negative numbers as option values (`--time -1`),
/// so that its checked parser refuses them by the option's name.
#[derive(Subcommand)]
enum Cmd {
    /// Plan once and draw the tree and path (defaults: dubins, generated map).
    #[command(allow_negative_numbers = true)]
    Plan(plan::PlanArgs),
    /// Generate BARN-style maps and a problems file.
    #[command(allow_negative_numbers = true)]
    Problems(problems::ProblemsArgs),
    /// Run a planner on every problem of a file and write CSV results.
    #[command(allow_negative_numbers = true)]
    Bench(bench::BenchArgs),
    /// Solve minimum-time boundary value problems by collocation.
    #[command(allow_negative_numbers = true)]
    Nlp(nlp::NlpArgs),
    /// The paper's planning table and figure from `bench` results and traces
    /// of several planners (markdown, CSV, SVG, PNG).
    #[command(allow_negative_numbers = true)]
    Report(report::ReportArgs),
    /// Generate a dataset of optimal trajectories (or `merge`, `stats`).
    #[command(allow_negative_numbers = true)]
    Dataset(dataset::DatasetArgs),
    /// Train an S3F policy on a dataset and write a model blob.
    #[command(allow_negative_numbers = true)]
    Train(train::TrainArgs),
    /// Evaluate models against NLP optima on fresh random pairs (CSV, CDF plots).
    #[command(allow_negative_numbers = true)]
    EvalSteer(eval_steer::EvalArgs),
    /// Train a learned cost-to-go T̂ (estimated minimum time between two
    /// states) on a model's own rollouts and write it into the model blob.
    #[command(allow_negative_numbers = true)]
    TrainCost(train_cost::TrainCostArgs),
    /// Evaluate a model's T̂ against NLP optimal times, beside the state
    /// metric (CSV, scatter plot).
    #[command(allow_negative_numbers = true)]
    EvalCost(eval_cost::EvalCostArgs),
    /// Rewrite a model blob with fixed-point weights of another width (8 or
    /// 16 bits), from its f32 weights; also upgrades a format-2 blob.
    #[command(allow_negative_numbers = true)]
    Requantize(blob::RequantizeArgs),
    /// Drop a model blob's f32 network: a fixed-point-only blob (about a
    /// third of the bytes at int16) for an MCU without an FPU.
    #[command(allow_negative_numbers = true)]
    Strip(blob::StripArgs),
    /// Choose a model's reward settings (alpha, beta, mu) anew on fresh
    /// trajectories under the deployed steering; the network is untouched.
    #[command(allow_negative_numbers = true)]
    Retune(train::RetuneArgs),
    /// Steer with a model between the pairs of a file (CSV of end states).
    #[command(allow_negative_numbers = true)]
    Steer(steer::SteerArgs),
    /// States a model's rollouts visit, paired with their goals (a pairs
    /// file for `dataset --pairs`: DAgger-style data aggregation).
    #[command(allow_negative_numbers = true)]
    Dagger(steer::DaggerArgs),
    /// Train a smaller student policy on a teacher model's steering (its
    /// reaching rollouts on random pairs, then optional DAgger rounds).
    #[command(allow_negative_numbers = true)]
    Distil(distil::DistilArgs),
}

fn main() {
    // A closed pipe (`s3f dataset stats | head`) ends the process quietly, as
    // for any Unix filter, instead of println! panicking on EPIPE.
    #[cfg(unix)]
    // SAFETY: called first thing, before any thread exists; SIG_DFL is a
    // valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Plan(a) => plan::run(a),
        Cmd::Problems(a) => problems::run(a),
        Cmd::Bench(a) => bench::run(a),
        Cmd::Report(a) => report::run(a),
        Cmd::Nlp(a) => nlp::run(a),
        Cmd::Dataset(a) => dataset::run(a),
        Cmd::Train(a) => train::run(a),
        Cmd::EvalSteer(a) => eval_steer::run(a),
        Cmd::TrainCost(a) => train_cost::run(a),
        Cmd::EvalCost(a) => eval_cost::run(a),
        Cmd::Requantize(a) => blob::requantize(a),
        Cmd::Strip(a) => blob::strip(a),
        Cmd::Retune(a) => train::retune(a),
        Cmd::Steer(a) => steer::steer(a),
        Cmd::Dagger(a) => steer::dagger(a),
        Cmd::Distil(a) => distil::run(a),
    };
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
