//! `s3f eval-cost`: a model's learned cost-to-go T̂ against the NLP's optimal
//! times on the reference pairs, beside the state metric
//! (`host_tools::cost::eval`).

use anyhow::{Context, Result};
use clap::Args;
use host_tools::cost::eval::{evaluate, SUMMARY_HEADER};
use host_tools::pairs::Region;
use host_tools::references::{cache_path, references};
use host_tools::robot::RobotKind;
use std::path::PathBuf;

#[derive(Args)]
pub struct EvalCostArgs {
    /// Robot of the model.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Model blob with a cost-to-go section.
    #[arg(long)]
    model: PathBuf,
    /// Converged NLP references to score against.
    #[arg(long, default_value_t = 1500, value_parser = host_tools::args::count)]
    queries: usize,
    /// Seed of the reference pairs (one the training did not use).
    #[arg(long, default_value_t = 9001)]
    seed: u64,
    /// Folder of the NLP reference cache (ROBOT-nlp-seedS.csv); missing
    /// references are solved and appended.
    #[arg(long)]
    references: PathBuf,
    /// Output folder: ROBOT-cost.csv (per query), ROBOT-cost-summary.csv,
    /// ROBOT-cost-scatter.svg.
    #[arg(long)]
    out: PathBuf,
    /// The planner's arrival tolerance, for the policy's reach.
    #[arg(long, default_value_t = s3f_core::planner::RrtStarSettings::default().r_error)]
    r_error: f32,
    /// Worker threads for missing NLP references.
    #[arg(long, default_value = "1", value_parser = host_tools::args::threads)]
    threads: Option<usize>,
}

pub fn run(a: EvalCostArgs) -> Result<()> {
    let blob = std::fs::read(&a.model)
        .with_context(|| format!("cannot read model {}", a.model.display()))?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let refs = references(
        a.robot,
        Region::Default,
        a.seed,
        a.queries,
        &cache_path(&a.references, a.robot, Region::Default, a.seed),
        a.threads,
    )?;
    let e = evaluate(a.robot, &blob, a.seed, &refs, a.queries, a.r_error)?;
    let r = a.robot;
    e.write_queries(&a.out.join(format!("{r}-cost.csv")))?;
    let mut w = csv::Writer::from_path(a.out.join(format!("{r}-cost-summary.csv")))?;
    w.write_record(SUMMARY_HEADER)?;
    for row in e.summary() {
        w.write_record(row)?;
    }
    for fixed in [false, true] {
        let (acc, c) = e.reach_confusion(fixed);
        w.write_record([
            r.to_string(),
            format!("unreachable_{}", if fixed { "fixed" } else { "f32" }),
            e.tf.len().to_string(),
            String::new(),
            String::new(),
            String::new(),
            String::new(),
            format!(
                "accuracy {acc:.4} against the policy's reach; called unreachable {} right {} wrong, called reachable {} wrong {} right",
                c[0], c[1], c[2], c[3]
            ),
        ])?;
    }
    w.flush()?;
    let label = a
        .model
        .file_stem()
        .map_or_else(|| r.to_string(), |s| s.to_string_lossy().into_owned());
    e.scatter(&a.out.join(format!("{r}-cost-scatter.svg")), &label)?;
    print!("{}", e.describe());
    println!(
        "wrote {}/{{{r}-cost.csv, {r}-cost-summary.csv, {r}-cost-scatter.svg}}",
        a.out.display()
    );
    Ok(())
}
