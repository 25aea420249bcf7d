//! `s3f problems`: a problems file on generated BARN-style maps.

use anyhow::Result;
use clap::Args;
use host_tools::io::problems::{generate, write_problem_set, GenSettings};
use host_tools::robot::RobotKind;
use s3f_core::map::CaSettings;
use s3f_core::Real;
use std::path::PathBuf;

#[derive(Args)]
pub struct ProblemsArgs {
    /// Robot.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Number of problems.
    #[arg(long, default_value_t = 25)]
    count: usize,
    /// Number of maps they are spread over.
    #[arg(long, default_value_t = 5)]
    maps: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Initial fill probability of the map generator.
    #[arg(long, default_value_t = CaSettings::default().fill)]
    fill: Real,
    /// Smoothing passes of the map generator.
    #[arg(long, default_value_t = CaSettings::default().smoothing)]
    smoothing: u32,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: ProblemsArgs) -> Result<()> {
    let s = GenSettings {
        count: a.count,
        maps: a.maps,
        seed: a.seed,
        ca: CaSettings {
            fill: a.fill,
            smoothing: a.smoothing,
            ..CaSettings::default()
        },
        ..GenSettings::default()
    };
    let (maps, problems) = generate(a.robot, &s)?;
    let header = format!(
        "s3f problems --robot {} --count {} --maps {} --seed {} --fill {} --smoothing {}",
        a.robot, a.count, a.maps, a.seed, a.fill, a.smoothing
    );
    let path = write_problem_set(&a.out, a.robot, &maps, &problems, &header)?;
    println!(
        "wrote {} maps and {} problems to {}",
        maps.len(),
        problems.len(),
        path.display()
    );
    Ok(())
}
