//! `s3f problems`: a problems file on generated BARN-style maps or on the
//! real BARN grids.

use crate::opts::shipped;
use anyhow::{Context, Result};
use clap::Args;
use host_tools::args::{count, in_range};
use host_tools::io::barn::{self, BarnSettings};
use host_tools::io::problems::{generate, write_problem_set, GenSettings};
use host_tools::robot::RobotKind;
use s3f_core::map::CaSettings;
use s3f_core::Real;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ProblemsArgs {
    /// Robot.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Number of problems.
    #[arg(long, default_value_t = 25, value_parser = count)]
    count: usize,
    /// Number of maps they are spread over.
    #[arg(long, default_value_t = 5, value_parser = count)]
    maps: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Initial fill probability of the map generator.
    #[arg(long, default_value_t = CaSettings::default().fill, value_parser = in_range(0.0f32, 1.0))]
    fill: Real,
    /// Smoothing passes of the map generator.
    #[arg(long, default_value_t = CaSettings::default().smoothing, value_parser = in_range(0u32, 64))]
    smoothing: u32,
    /// Put the problems on these real BARN grids instead of generated maps
    /// (indices 0..299, comma-separated; problem i on the (i mod K)-th):
    /// each start at rest facing +x within 1 m of the left edge, each goal
    /// likewise at the right edge, connected. The grids are copied into
    /// --out. BARN's cells are 0.15 m (4.5 m across); here, as every s3f
    /// map, a grid spans [-5, 5] m: cells of 1/3 m, a 10 m course.
    #[arg(long, value_delimiter = ',', value_name = "I,J,..",
          conflicts_with_all = ["maps", "fill", "smoothing", "barn_maps"])]
    barn: Vec<usize>,
    /// Like --barn, on this many real BARN grids picked with --seed.
    #[arg(long, value_name = "K", conflicts_with_all = ["maps", "fill", "smoothing"])]
    barn_maps: Option<usize>,
    /// Folder of the BARN grids (grid_<i>.txt) [default: the shipped maps/barn].
    #[arg(long, value_name = "DIR")]
    barn_dir: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: ProblemsArgs) -> Result<()> {
    if !a.barn.is_empty() || a.barn_maps.is_some() {
        return barn_problems(a);
    }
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

fn barn_problems(a: ProblemsArgs) -> Result<()> {
    let dir = match &a.barn_dir {
        Some(d) => d.clone(),
        None => shipped(Path::new("maps/barn"))
            .context("no maps/barn folder of BARN grids here; pass --barn-dir")?,
    };
    let available = barn::grids_in(&dir)?;
    let (ids, choice) = match a.barn_maps {
        Some(k) => (
            barn::pick(&available, k, a.seed)?,
            format!("--barn-maps {k}"),
        ),
        None => {
            if let Some(i) = a.barn.iter().find(|i| !available.contains(i)) {
                anyhow::bail!("no BARN grid {i} in {}", dir.display());
            }
            let list: Vec<String> = a.barn.iter().map(|i| i.to_string()).collect();
            (a.barn.clone(), format!("--barn {}", list.join(",")))
        }
    };
    let s = BarnSettings {
        count: a.count,
        seed: a.seed,
        ..BarnSettings::default()
    };
    let header = format!(
        "s3f problems --robot {} --count {} --seed {} {choice} (BARN grids {:?})",
        a.robot, a.count, a.seed, ids
    );
    let (path, n) = barn::write_barn_set(&dir, &ids, a.robot, &s, &a.out, &header)?;
    println!(
        "wrote {} BARN grids and {n} problems to {}",
        ids.len(),
        path.display()
    );
    Ok(())
}
