//! `s3f`: plan, generate problems, benchmark planners.

mod cmd_learn;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use host_tools::collocation::Settings;
use host_tools::dataset;
use host_tools::io::map::load_map;
use host_tools::io::problems::{
    free_rest_state, generate, read_problems, write_problem_set, GenSettings,
};
use host_tools::nlp::{median_p95, solve_pair};
use host_tools::pairs::{parse_pairs, random_pair};
use host_tools::plot::{plan_svg, PlanPicture};
use host_tools::robot::RobotKind;
use host_tools::run::{run, with_big_stack, PlannerKind, Report, RunSettings};
use host_tools::{with_robot, HostMap};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use s3f_core::map::{cells_connected, CaSettings};
use s3f_core::planner::Propagation;
use s3f_core::Real;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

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

#[derive(Subcommand)]
enum Cmd {
    /// Plan once and draw the tree and path (defaults: dubins, generated map).
    Plan(PlanArgs),
    /// Generate BARN-style maps and a problems file.
    Problems(ProblemsArgs),
    /// Run a planner on every problem of a file and write CSV results.
    Bench(BenchArgs),
    /// Solve minimum-time boundary value problems by collocation.
    Nlp(NlpArgs),
    /// Generate a dataset of optimal trajectories (or `merge`, `stats`).
    Dataset(DatasetArgs),
    /// Train an S3F policy on a dataset and write a model blob.
    Train(cmd_learn::TrainArgs),
    /// Evaluate models against NLP optima on fresh random pairs (CSV, CDF plots).
    EvalSteer(cmd_learn::EvalArgs),
    /// Rewrite a model blob with fixed-point weights of another width (8 or
    /// 16 bits), from its f32 weights; also upgrades a format-2 blob.
    Requantize(cmd_learn::RequantizeArgs),
    /// Drop a model blob's f32 network: a fixed-point-only blob (about a
    /// third of the bytes at int16) for an MCU without an FPU.
    Strip(cmd_learn::StripArgs),
    /// Choose a model's reward settings (alpha, beta, mu) anew on fresh
    /// trajectories under the deployed steering; the network is untouched.
    Retune(cmd_learn::RetuneArgs),
    /// Steer with a model between the pairs of a file (CSV of end states).
    Steer(cmd_learn::SteerArgs),
    /// States a model's rollouts visit, paired with their goals (a pairs
    /// file for `dataset --pairs`: DAgger-style data aggregation).
    Dagger(cmd_learn::DaggerArgs),
}

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
struct DatasetArgs {
    #[command(subcommand)]
    action: Option<DatasetAction>,
    #[command(flatten)]
    gen: DatasetGen,
}

#[derive(Subcommand)]
enum DatasetAction {
    /// Join shard files (or folders of them) into OUT/shard-0-of-1.s3fd.
    Merge {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Shard files or folders.
        inputs: Vec<PathBuf>,
    },
    /// Summarise the dataset files of a folder.
    Stats {
        /// Dataset folder.
        dir: PathBuf,
    },
}

#[derive(Args)]
struct DatasetGen {
    /// Robot.
    #[arg(long, value_enum)]
    robot: Option<RobotKind>,
    /// Pairs in the whole dataset (all shards).
    #[arg(long)]
    count: Option<u64>,
    /// Seed of the random pairs.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: Option<PathBuf>,
    /// This job's part of the index space, i/n (a job array's task).
    #[arg(long, default_value = "0/1")]
    shard: String,
    /// Solve the pairs of this file (the `nlp` pairs format, e.g. from
    /// `s3f dagger`) instead of random ones; `--count` and `--seed` then
    /// come from the file (its pair count and a checksum).
    #[arg(long, conflicts_with_all = ["count", "seed"])]
    pairs: Option<PathBuf>,
    /// Continue an interrupted run: keep its records, solve the rest.
    #[arg(long)]
    resume: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    nlp: NlpOpts,
}

#[derive(Args, Clone)]
struct NlpOpts {
    /// Collocation nodes.
    #[arg(long, default_value_t = Settings::default().nodes)]
    nodes: usize,
    /// Nodes of the multi-start solves.
    #[arg(long, default_value_t = Settings::default().coarse_nodes)]
    coarse_nodes: usize,
    /// Noisy guesses beyond the structured ones.
    #[arg(long, default_value_t = Settings::default().noisy_guesses)]
    noisy_guesses: usize,
    /// Skip the re-solve at twice the nodes.
    #[arg(long)]
    no_refine_check: bool,
    /// Pull every velocity bound in by this fraction of its half range at
    /// the interior nodes, so optima leave a tracking policy room (0: the
    /// robot's bounds; the dataset header records it).
    #[arg(long, default_value_t = 0.0)]
    velocity_margin: f64,
}

impl NlpOpts {
    fn settings(&self) -> Settings {
        Settings {
            nodes: self.nodes,
            coarse_nodes: self.coarse_nodes,
            noisy_guesses: self.noisy_guesses,
            refine_check: !self.no_refine_check,
            velocity_margin: self.velocity_margin,
            ..Settings::default()
        }
    }
}

#[derive(Args)]
struct NlpArgs {
    /// Robot.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Pairs file (start values then goal values per line).
    #[arg(long, conflicts_with = "random")]
    pairs: Option<PathBuf>,
    /// Solve this many random pairs instead (see `pairs::random_state`).
    #[arg(long)]
    random: Option<usize>,
    /// Seed of the random pairs.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Results CSV.
    #[arg(long, default_value = "nlp.csv")]
    out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    nlp: NlpOpts,
}

#[derive(Args, Clone)]
struct PlannerOpts {
    /// Planner seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seconds per control step (tau).
    #[arg(long, default_value_t = 0.05)]
    tau: Real,
    /// RK4 sub-steps per control step (also the collision-check resolution).
    #[arg(long, default_value_t = 2)]
    substeps: u16,
    /// Most control steps per random propagation.
    #[arg(long, default_value_t = 10)]
    max_steps: u16,
    /// Random controls tried per extension (best toward the sample is kept).
    #[arg(long, default_value_t = Propagation::default().control_samples)]
    control_samples: u16,
    /// Probability of sampling the goal.
    #[arg(long, default_value_t = 0.05)]
    goal_bias: Real,
    /// SST best-near selection radius (state metric).
    #[arg(long, default_value_t = s3f_core::planner::SstSettings::default().selection_radius)]
    selection_radius: Real,
    /// SST witness pruning radius (state metric).
    #[arg(long, default_value_t = s3f_core::planner::SstSettings::default().pruning_radius)]
    pruning_radius: Real,
    /// Model blob for s3f-rrt* (default: the shipped models/ROBOT.s3f).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Run s3f-rrt*'s policy in fixed point.
    #[arg(long)]
    fixed_point: bool,
    /// Most policy steps per s3f-rrt* steer call.
    #[arg(long, default_value_t = RunSettings::default().steer_steps)]
    steer_steps: u16,
    #[command(flatten)]
    rollout: cmd_learn::RolloutArgs,
}

/// The shipped model of `robot`: `models/ROBOT.s3f` under the current
/// folder, else under the workspace this binary was built from.
fn shipped_model(robot: RobotKind) -> Option<PathBuf> {
    let name = format!("{robot}.s3f");
    [
        PathBuf::from("models").join(&name),
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../models")
            .join(&name),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

impl PlannerOpts {
    /// The planner to use when none is named: S3F-RRT* when a model exists.
    fn default_planner(&self, robot: RobotKind) -> PlannerKind {
        if self.model.is_some() || shipped_model(robot).is_some() {
            PlannerKind::S3fRrtStar
        } else {
            eprintln!("note: no model for {robot} (models/{robot}.s3f); planning with SST");
            PlannerKind::Sst
        }
    }

    fn settings_for(
        &self,
        robot: RobotKind,
        planner: PlannerKind,
        time: f64,
    ) -> Result<RunSettings> {
        let mut s = self.settings(planner, time)?;
        if planner == PlannerKind::S3fRrtStar {
            let path = self
                .model
                .clone()
                .or_else(|| shipped_model(robot))
                .with_context(|| {
                    format!("s3f-rrt* needs a model: no models/{robot}.s3f, pass --model")
                })?;
            let blob = std::fs::read(&path)
                .with_context(|| format!("cannot read model {}", path.display()))?;
            s.model = Some(blob.into());
            s.steering = self.rollout.options(self.fixed_point)?;
            s.ensemble = self.rollout.ensemble_for(robot, &[robot])?;
            s.steer_steps = self.steer_steps;
        }
        Ok(s)
    }

    fn settings(&self, planner: PlannerKind, time: f64) -> Result<RunSettings> {
        if !(time.is_finite() && time > 0.0) {
            bail!("--time must be a positive number of seconds");
        }
        let mut s = RunSettings {
            planner,
            time_limit: Duration::from_secs_f64(time),
            seed: self.seed,
            ..RunSettings::default()
        };
        s.prop.tau = self.tau;
        s.prop.substeps = self.substeps;
        s.propagation.max_steps = self.max_steps;
        s.propagation.control_samples = self.control_samples;
        s.propagation.goal_bias = self.goal_bias;
        s.sst.selection_radius = self.selection_radius;
        s.sst.pruning_radius = self.pruning_radius;
        Ok(s)
    }
}

#[derive(Args)]
struct PlanArgs {
    /// Robot.
    #[arg(long, value_enum, default_value_t = RobotKind::Dubins)]
    robot: RobotKind,
    /// Planner (default: s3f-rrt* with the shipped model, else sst).
    #[arg(long, value_enum)]
    planner: Option<PlannerKind>,
    /// Map file (text map or BARN grid); default: a generated BARN-style map.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Seed of the generated map (6: a default where both baselines find a
    /// path within a few seconds).
    #[arg(long, default_value_t = 6)]
    map_seed: u64,
    /// Start state, values separated by spaces or commas (default: left side, at rest).
    #[arg(long, allow_hyphen_values = true)]
    start: Option<String>,
    /// Goal state (default: right side, at rest).
    #[arg(long, allow_hyphen_values = true)]
    goal: Option<String>,
    /// Wall-clock budget in seconds.
    #[arg(long, default_value_t = 5.0)]
    time: f64,
    /// Output picture.
    #[arg(long, default_value = "plan.svg")]
    out: PathBuf,
    #[command(flatten)]
    opts: PlannerOpts,
}

#[derive(Args)]
struct ProblemsArgs {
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

#[derive(Args)]
struct BenchArgs {
    /// Planner.
    #[arg(long, value_enum)]
    planner: PlannerKind,
    /// Problems file.
    #[arg(long)]
    problems: PathBuf,
    /// Wall-clock seconds per problem.
    #[arg(long, default_value_t = 10.0)]
    time: f64,
    /// Results CSV.
    #[arg(long, default_value = "results.csv")]
    out: PathBuf,
    /// Best-cost trace CSV (a row per improvement).
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Best solutions CSV (piecewise-constant controls).
    #[arg(long)]
    solutions: Option<PathBuf>,
    #[command(flatten)]
    opts: PlannerOpts,
}

fn parse_state(s: &str, robot: RobotKind, what: &str) -> Result<Vec<Real>> {
    let vals: Vec<Real> = s
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<Real>()
                .with_context(|| format!("{what}: `{t}` is not a number"))
        })
        .collect::<Result<_>>()?;
    if vals.len() != robot.nx() {
        bail!(
            "{what}: {robot} needs {} values ({}), got {}",
            robot.nx(),
            robot.state_names().join(" "),
            vals.len()
        );
    }
    Ok(vals)
}

fn cmd_plan(a: PlanArgs) -> Result<()> {
    let map = match &a.map {
        Some(p) => load_map(p).with_context(|| format!("cannot load map {}", p.display()))?,
        None => HostMap::generate(&CaSettings::default(), a.map_seed)?,
    };
    let robot = a.robot;
    let start = match &a.start {
        Some(s) => parse_state(s, robot, "--start")?,
        None => with_robot!(robot, |r| free_rest_state(r, &map, -4.3, 0.0))
            .context("no free default start on this map; pass --start")?,
    };
    let goal = match &a.goal {
        Some(s) => parse_state(s, robot, "--goal")?,
        None => {
            let g = with_robot!(robot, |r| free_rest_state(r, &map, 4.3, 0.0))
                .context("no free default goal on this map; pass --goal")?;
            let v = map.view();
            let (ca, ra) = v.cell_of(start[0], start[1]);
            let (cb, rb) = v.cell_of(g[0], g[1]);
            if !cells_connected::<{ host_tools::MAX_CELLS }>(
                &v,
                (ca as usize, ra as usize),
                (cb as usize, rb as usize),
                0,
            )? {
                eprintln!("warning: the default start and goal are not connected on this map");
            }
            g
        }
    };
    let planner = a.planner.unwrap_or_else(|| a.opts.default_planner(robot));
    let mut settings = a.opts.settings_for(robot, planner, a.time)?;
    settings.collect_edges = true;
    println!(
        "planning: {robot} with {} on {} ({}x{}), {:.1} s budget",
        planner.name(),
        a.map.as_ref().map_or_else(
            || format!("generated map (seed {})", a.map_seed),
            |p| p.display().to_string()
        ),
        map.width(),
        map.width(),
        a.time
    );
    println!("  start {:?}\n  goal  {:?}", start, goal);
    let report = with_big_stack(|| with_robot!(robot, |r| run(r, &map, &start, &goal, &settings)))?;
    print_report(&report);
    let title = match report.best_cost {
        Some(c) => format!(
            "{} / {}: best {c:.2} s, {} nodes, {} iterations",
            robot,
            planner.name(),
            report.nodes,
            report.iterations
        ),
        None => format!(
            "{} / {}: no solution in {:.1} s, {} nodes",
            robot,
            planner.name(),
            a.time,
            report.nodes
        ),
    };
    plan_svg(
        &PlanPicture {
            map: &map,
            edges: &report.edges,
            nodes: &report.nodes_xyz,
            path: &report.path_states,
            start: &start,
            goal: &goal,
            title,
        },
        &a.out,
    )?;
    println!("wrote {}", a.out.display());
    Ok(())
}

fn print_report(r: &Report) {
    match (r.time_to_first, r.first_cost, r.best_cost) {
        (Some(t), Some(f), Some(b)) => println!(
            "solved (verified): first solution after {t:.3} s with cost {f:.2} s; best cost {b:.2} s ({} legs); {} iterations, {} nodes",
            r.legs.len(),
            r.iterations,
            r.nodes
        ),
        _ => println!("no solution: {} iterations, {} nodes", r.iterations, r.nodes),
    }
}

fn cmd_problems(a: ProblemsArgs) -> Result<()> {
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

fn median(v: &mut [f64]) -> Option<f64> {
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

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x:.6}"))
}

fn cmd_bench(a: BenchArgs) -> Result<()> {
    let problems = read_problems(&a.problems)?;
    if problems.is_empty() {
        bail!("{} holds no problems", a.problems.display());
    }
    let robots: std::collections::BTreeSet<&str> =
        problems.iter().map(|p| p.robot.name()).collect();
    if a.planner == PlannerKind::S3fRrtStar && robots.len() > 1 {
        bail!("s3f-rrt* benches one robot per problems file (its model); this one has {robots:?}");
    }
    let settings = a.opts.settings_for(problems[0].robot, a.planner, a.time)?;
    let mut out = csv::Writer::from_path(&a.out)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    out.write_record([
        "problem",
        "planner",
        "solved",
        "time_to_first_s",
        "first_cost_s",
        "best_cost_s",
        "iterations",
        "nodes",
    ])?;
    let mut trace = a.trace.as_ref().map(csv::Writer::from_path).transpose()?;
    if let Some(t) = trace.as_mut() {
        t.write_record(["problem", "planner", "t_s", "best_cost_s"])?;
    }
    let max_nu = problems
        .iter()
        .map(|p| p.robot.control_names().len())
        .max()
        .unwrap_or(0);
    let mut sol = a
        .solutions
        .as_ref()
        .map(csv::Writer::from_path)
        .transpose()?;
    if let Some(w) = sol.as_mut() {
        let mut h = vec!["problem".to_string(), "segment".into(), "duration_s".into()];
        h.extend((1..=max_nu).map(|i| format!("u{i}")));
        w.write_record(&h)?;
    }
    let mut maps: std::collections::HashMap<PathBuf, HostMap> = Default::default();
    let (mut solved, mut firsts) = (0usize, Vec::new());
    let name = a.planner.name();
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
        let r = with_big_stack(|| with_robot!(p.robot, |rb| run(rb, map, &p.start, &p.goal, &s)))
            .with_context(|| format!("{}:{}", a.problems.display(), p.line))?;
        out.write_record([
            i.to_string(),
            name.to_string(),
            r.solved.to_string(),
            opt(r.time_to_first),
            opt(r.first_cost),
            opt(r.best_cost),
            r.iterations.to_string(),
            r.nodes.to_string(),
        ])?;
        out.flush()?;
        if let Some(t) = trace.as_mut() {
            for (ts, c) in &r.trace {
                t.write_record([
                    i.to_string(),
                    name.to_string(),
                    format!("{ts:.6}"),
                    format!("{c:.6}"),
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
        if r.solved {
            solved += 1;
            firsts.extend(r.time_to_first);
        }
        print!("\r[{}/{}] {} solved so far", i + 1, problems.len(), solved);
        std::io::stdout().flush()?;
    }
    println!();
    let n = problems.len();
    let fail = 100.0 * (n - solved) as f64 / n as f64;
    println!(
        "{name}: failure rate {fail:.1}% ({} of {n} unsolved), median time to first solution {}",
        n - solved,
        median(&mut firsts).map_or("n/a".to_string(), |m| format!("{m:.3} s"))
    );
    println!("wrote {}", a.out.display());
    Ok(())
}

fn progress(n: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(n);
    pb.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}")
            .expect("static template")
            .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

fn cmd_nlp(a: NlpArgs) -> Result<()> {
    let pairs = match (&a.pairs, a.random) {
        (Some(p), None) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            parse_pairs(&text, a.robot, &p.display().to_string())?
        }
        (None, Some(k)) => (0..k as u64)
            .map(|i| random_pair(a.robot, a.seed, i))
            .collect(),
        _ => bail!("give --pairs FILE or --random K"),
    };
    let settings = a.nlp.settings();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    let pb = progress(pairs.len() as u64, &format!("nlp {}", a.robot));
    let done = std::sync::atomic::AtomicUsize::new(0);
    let ok = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<_> = pool.install(|| {
        pairs
            .par_iter()
            .map(|p| {
                let r = solve_pair(a.robot, p, &settings);
                let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                let o = ok.fetch_add((r.status == "converged") as usize, Ordering::Relaxed)
                    + (r.status == "converged") as usize;
                pb.inc(1);
                pb.set_message(format!("{:.0}% converged", 100.0 * o as f64 / d as f64));
                r
            })
            .collect()
    });
    pb.finish_and_clear();
    let mut w = csv::Writer::from_path(&a.out)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    let mut header: Vec<String> = ["index", "status", "tf", "solve_s", "iterations"]
        .map(String::from)
        .to_vec();
    header.extend(a.robot.state_names().iter().map(|n| n.to_string()));
    w.write_record(&header)?;
    for (i, r) in results.iter().enumerate() {
        let mut row = vec![
            i.to_string(),
            r.status.to_string(),
            r.tf.map_or(String::new(), |t| format!("{t:.6}")),
            format!("{:.6}", r.solve_s),
            r.iterations.to_string(),
        ];
        match &r.reached {
            Some(x) => row.extend(x.iter().map(|v| format!("{v:.6}"))),
            None => row.extend(std::iter::repeat_n(String::new(), a.robot.nx())),
        }
        w.write_record(&row)?;
    }
    w.flush()?;
    for (i, r) in results
        .iter()
        .enumerate()
        .filter(|(_, r)| r.status != "converged")
        .take(5)
    {
        eprintln!("pair {i}: {}", r.message);
    }
    let n = results.len();
    let conv: Vec<f64> = results
        .iter()
        .filter(|r| r.status == "converged")
        .map(|r| r.solve_s)
        .collect();
    let all: Vec<f64> = results.iter().map(|r| r.solve_s).collect();
    let mut by_status: std::collections::BTreeMap<&str, usize> = Default::default();
    for r in &results {
        *by_status.entry(r.status).or_default() += 1;
    }
    println!(
        "{}: {} of {n} converged ({:.1}%); {}",
        a.robot,
        conv.len(),
        100.0 * conv.len() as f64 / n.max(1) as f64,
        by_status
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if let Some((m, p)) = median_p95(&all) {
        println!("solve time over all pairs: median {m:.3} s, p95 {p:.3} s");
    }
    if let Some((m, p)) = median_p95(&conv) {
        println!("solve time of converged pairs: median {m:.3} s, p95 {p:.3} s");
    }
    println!("wrote {}", a.out.display());
    Ok(())
}

fn cmd_dataset(a: DatasetArgs) -> Result<()> {
    match a.action {
        Some(DatasetAction::Merge { out, inputs }) => {
            let (n, h) = dataset::merge(&inputs, &out)?;
            println!(
                "merged {n} entries of a {} dataset into {}",
                h.robot,
                dataset::shard_path(&out, 0, 1).display()
            );
            Ok(())
        }
        Some(DatasetAction::Stats { dir }) => {
            let s = dataset::stats(&dir)?;
            let total: usize = s.by_status.values().sum();
            println!(
                "{} file(s), {} entries ({} distinct pairs of {} promised, {} seed(s))",
                s.files, total, s.distinct, s.count, s.seeds
            );
            for (k, v) in &s.by_status {
                println!(
                    "  {k:16} {v:7} ({:.1}%)",
                    100.0 * *v as f64 / total.max(1) as f64
                );
            }
            if let Some((m, p)) = median_p95(&s.tfs) {
                let max = s.tfs.iter().cloned().fold(0.0, f64::max);
                let min = s.tfs.iter().cloned().fold(f64::INFINITY, f64::min);
                println!("  tf: min {min:.3} s, median {m:.3} s, p95 {p:.3} s, max {max:.3} s");
            }
            if s.tail_bytes > 0 {
                println!(
                    "  {} bytes of torn tail (an interrupted run; --resume cuts them)",
                    s.tail_bytes
                );
            }
            Ok(())
        }
        None => dataset_generate(a.gen),
    }
}

fn dataset_generate(g: DatasetGen) -> Result<()> {
    let robot = g.robot.context("dataset needs --robot")?;
    let out = g.out.context("dataset needs --out")?;
    let file_pairs = match &g.pairs {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            let pairs = host_tools::pairs::parse_pairs(&text, robot, &p.display().to_string())?;
            anyhow::ensure!(!pairs.is_empty(), "{}: no pairs", p.display());
            Some((pairs, dataset::file_seed(&text)))
        }
        None => None,
    };
    let (count, seed) = match &file_pairs {
        Some((p, seed)) => (p.len() as u64, *seed),
        None => (
            g.count.context("dataset needs --count (or --pairs)")?,
            g.seed,
        ),
    };
    let (shard, shards) = dataset::parse_shard(&g.shard)?;
    let settings = g.nlp.settings();
    let header = dataset::Header {
        robot: robot.name().to_string(),
        nx: robot.nx() as u32,
        nu: robot.control_names().len() as u32,
        nodes: settings.nodes as u32,
        seed,
        count,
        shard,
        shards,
        velocity_margin: settings.velocity_margin,
    };
    let path = dataset::shard_path(&out, shard, shards);
    let (mut writer, done) = dataset::Writer::open(&path, header.clone(), g.resume)?;
    let source = match &file_pairs {
        Some((p, _)) => dataset::Source::File(p),
        None => dataset::Source::Random(robot),
    };
    let todo = dataset::todo(source, &header, &done);
    if !done.is_empty() {
        println!(
            "resuming {}: {} pairs done, {} to go",
            path.display(),
            done.len(),
            todo.len()
        );
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(g.threads.unwrap_or(0))
        .build()?;
    let pb = progress(
        todo.len() as u64,
        &format!("dataset {robot} {shard}/{shards}"),
    );
    let (tx, rx) = std::sync::mpsc::channel();
    let mut ok = 0usize;
    let mut seen = 0usize;
    std::thread::scope(|sc| -> Result<()> {
        sc.spawn(|| {
            pool.install(|| {
                todo.par_iter().for_each_with(tx, |tx, (i, pair)| {
                    let r = solve_pair(robot, pair, &settings);
                    let _ = tx.send((*i, pair.clone(), r));
                })
            })
        });
        for (i, pair, r) in rx {
            let e = match r.tf {
                Some(tf) if r.status == "converged" => {
                    ok += 1;
                    dataset::Entry::Optimum(dataset::Record {
                        index: i,
                        tf,
                        start: pair.0,
                        goal: pair.1,
                        x: r.x,
                        u: r.u,
                    })
                }
                _ => dataset::Entry::Failure {
                    index: i,
                    status: r.status,
                },
            };
            writer.append(&e)?;
            seen += 1;
            pb.inc(1);
            pb.set_message(format!("{:.0}% converged", 100.0 * ok as f64 / seen as f64));
        }
        Ok(())
    })?;
    writer.sync()?;
    pb.finish_and_clear();
    let rate = pb.elapsed().as_secs_f64();
    println!(
        "{}: {seen} pairs solved in {rate:.1} s ({:.2} pairs/s), {ok} converged ({:.1}%); wrote {}",
        robot,
        seen as f64 / rate.max(1e-9),
        100.0 * ok as f64 / seen.max(1) as f64,
        path.display()
    );
    Ok(())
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
        Cmd::Plan(a) => cmd_plan(a),
        Cmd::Problems(a) => cmd_problems(a),
        Cmd::Bench(a) => cmd_bench(a),
        Cmd::Nlp(a) => cmd_nlp(a),
        Cmd::Dataset(a) => cmd_dataset(a),
        Cmd::Train(a) => cmd_learn::cmd_train(a),
        Cmd::EvalSteer(a) => cmd_learn::cmd_eval_steer(a),
        Cmd::Requantize(a) => cmd_learn::cmd_requantize(a),
        Cmd::Strip(a) => cmd_learn::cmd_strip(a),
        Cmd::Retune(a) => cmd_learn::cmd_retune(a),
        Cmd::Steer(a) => cmd_learn::cmd_steer(a),
        Cmd::Dagger(a) => cmd_learn::cmd_dagger(a),
    };
    if let Err(e) = r {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
