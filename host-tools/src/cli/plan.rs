//! `s3f plan`: one planner run, drawn.

use crate::opts::{Budget, PlannerOpts};
use anyhow::{Context, Result};
use clap::Args;
use host_tools::args::{count_u64, parse_state_for, positive_secs};
use host_tools::io::map::load_map;
use host_tools::io::problems::free_rest_state;
use host_tools::plot::{plan_svg, PlanPicture};
use host_tools::robot::RobotKind;
use host_tools::run::{run as run_planner, with_big_stack, PlannerKind, Report};
use host_tools::{with_robot, HostMap};
use s3f_core::map::{cells_connected, CaSettings};
use s3f_core::Real;
use std::path::PathBuf;

#[derive(Args)]
pub struct PlanArgs {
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
    /// Wall-clock budget in seconds [default: 5, none with --iterations alone].
    #[arg(long, value_parser = positive_secs)]
    time: Option<f64>,
    /// Iteration budget: stop after N planner iterations. Alone, it makes
    /// the run independent of the machine (the same seed and N draw the same
    /// picture); with --time, the run ends at whichever budget runs out first.
    #[arg(long, value_name = "N", value_parser = count_u64)]
    iterations: Option<u64>,
    /// Output picture.
    #[arg(long, default_value = "plan.svg")]
    out: PathBuf,
    #[command(flatten)]
    opts: PlannerOpts,
}

/// Where a state is, "(x, y)" (and z for the quadrotor), for the title.
fn place(robot: RobotKind, s: &[Real]) -> String {
    if robot == RobotKind::Quadrotor {
        format!("({:.2}, {:.2}, {:.2})", s[0], s[1], s[2])
    } else {
        format!("({:.2}, {:.2})", s[0], s[1])
    }
}

pub fn run(a: PlanArgs) -> Result<()> {
    let map = match &a.map {
        Some(p) => load_map(p).with_context(|| format!("cannot load map {}", p.display()))?,
        None => HostMap::generate(&CaSettings::default(), a.map_seed)?,
    };
    let robot = a.robot;
    let start = match &a.start {
        Some(s) => parse_state_for(robot, "--start", s).map_err(anyhow::Error::msg)?,
        None => with_robot!(robot, |r| free_rest_state(r, &map, -4.3, 0.0))
            .context("no free default start on this map; pass --start")?,
    };
    let goal = match &a.goal {
        Some(s) => parse_state_for(robot, "--goal", s).map_err(anyhow::Error::msg)?,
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
    let budget = Budget::new(a.time, 5.0, a.iterations)?;
    let mut settings = a.opts.settings_for(robot, planner, &budget)?;
    settings.collect_edges = true;
    let map_name = a.map.as_ref().map_or_else(
        || format!("generated map (seed {})", a.map_seed),
        |p| p.display().to_string(),
    );
    println!(
        "planning: {robot} with {} on {map_name} ({}x{}), {budget}",
        planner.name(),
        map.width(),
        map.width(),
    );
    println!("  start {:?}\n  goal  {:?}", start, goal);
    let report =
        with_big_stack(|| with_robot!(robot, |r| run_planner(r, &map, &start, &goal, &settings)))?;
    print_report(&report);
    let shown_map = a
        .map
        .as_ref()
        .and_then(|p| p.file_name())
        .map_or(map_name.clone(), |n| n.to_string_lossy().to_string());
    let result = match report.best_cost {
        Some(c) => format!(
            "best cost {c:.2} s ({} legs); {} nodes, {} iterations ({budget})",
            report.legs.len(),
            report.nodes,
            report.iterations
        ),
        None => format!(
            "no solution; {} nodes, {} iterations ({budget})",
            report.nodes, report.iterations
        ),
    };
    plan_svg(
        &PlanPicture {
            map: &map,
            edges: &report.edges,
            nodes: &report.nodes_xyz,
            path: &report.path_states,
            path_step: settings.prop.h(),
            start: &start,
            goal: &goal,
            goal_radius: s3f_core::space::Tolerances::default().position,
            title: vec![
                format!(
                    "{robot} with {}, {shown_map} ({w}x{w} cells of {:.2} m)",
                    planner.name(),
                    10.0 / map.width() as f64,
                    w = map.width()
                ),
                format!(
                    "start {} \u{2192} goal {}: {result}",
                    place(robot, &start),
                    place(robot, &goal)
                ),
            ],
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
    if let Some((c, rewired)) = r.search {
        println!(
            "search: {} samples pruned, {} out of reach; {} steers toward samples ({} empty, {} collided, {} arrived); nodes: {} arrivals, {} partial; {} rewiring steers ({rewired} rewired); {} goal steers ({} in the goal); {} shortcut steers ({} shortcuts; of the calls {} steered nothing; of the steers {} empty, {} dearer, {} collided, {} missed, {} with a tail that failed); {} waypoint moves steered ({} kept)",
            c.samples_pruned,
            c.unreachable_samples,
            c.steers_to,
            c.steers_empty,
            c.collided,
            c.arrived,
            c.arrival_nodes,
            c.partial_nodes,
            c.rewire_steers,
            c.goal_steers,
            c.goal_arrivals,
            c.shortcut_steers,
            c.shortcuts,
            c.shortcut_idle,
            c.shortcut_empty,
            c.shortcut_dearer,
            c.shortcut_collided,
            c.shortcut_missed,
            c.shortcut_tail,
            c.smooth_steers,
            c.smooths
        );
    }
}
