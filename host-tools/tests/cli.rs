//! The `s3f` binary end to end: defaults, files, CSV columns, bad input.

use host_tools::io::map::load_map;
use host_tools::io::problems::read_problems;
use s3f_core::integrate::Propagator;
use s3f_core::robot::Dubins;
use s3f_core::space::GoalRegion;
use s3f_core::verify::{verify_path, Leg, Path, VerifyError};
use std::process::Command;

fn s3f() -> Command {
    Command::new(env!("CARGO_BIN_EXE_s3f"))
}

#[test]
fn plan_with_no_arguments_writes_a_picture() {
    // The README's main command: its 5 s wall-clock budget solves on an idle
    // machine, not always on a loaded one, so this checks the run and the
    // picture; the same default problem under an iteration budget must be
    // solved (below), which does not depend on the machine.
    let dir = tempfile::tempdir().unwrap();
    let out = s3f().arg("plan").current_dir(dir.path()).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("wrote plan.svg"), "{stdout}");
    let out = s3f()
        .args(["plan", "--iterations", "300"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("solved (verified)"),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let svg = std::fs::read_to_string(dir.path().join("plan.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("<circle") && svg.contains("<polyline"));
    // A picture that reads without the source: axes in metres, a legend,
    // the problem and the result in the title.
    for text in [
        "x [m]",
        "y [m]",
        "-5.0",
        "5.0",
        "tree edge",
        "best path",
        "start",
        "goal region",
        "obstacle, full height",
        "dubins with s3f-rrt*, generated map (seed 6)",
        "start (-4.30, 0.00) \u{2192} goal (4.30, 0.00): best cost",
    ] {
        assert!(svg.contains(text), "no `{text}` in the picture");
    }
}

#[test]
fn plan_with_refined_steering_and_a_bad_tolerance() {
    let dir = tempfile::tempdir().unwrap();
    let out = s3f()
        .args([
            "plan",
            "--refine",
            "10",
            "--refine-shorten",
            "5",
            "--iterations",
            "300",
        ])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("solved (verified)"),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bad = s3f()
        .args(["plan", "--refine", "10", "--refine-tolerance", "0"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--refine-tolerance"));
}

#[test]
fn problems_bench_and_solutions_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let st = s3f()
        .args([
            "problems", "--robot", "dubins", "--count", "3", "--maps", "2", "--seed", "5", "--out",
        ])
        .arg(d.join("set"))
        .status()
        .unwrap();
    assert!(st.success());
    let out = s3f()
        .args([
            "bench",
            "--planner",
            "rrt",
            "--time",
            "1",
            "--seed",
            "3",
            "--problems",
        ])
        .arg(d.join("set/problems.txt"))
        .arg("--out")
        .arg(d.join("r.csv"))
        .arg("--trace")
        .arg(d.join("t.csv"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(stdout.contains("failure rate") && stdout.contains("median time to first solution"));
    let results = std::fs::read_to_string(d.join("r.csv")).unwrap();
    let mut lines = results.lines();
    assert_eq!(
        lines.next(),
        Some("problem,planner,solved,time_to_first_s,first_cost_s,best_cost_s,iterations,nodes")
    );
    assert_eq!(lines.count(), 3);
    let trace = std::fs::read_to_string(d.join("t.csv")).unwrap();
    assert_eq!(
        trace.lines().next(),
        Some("problem,planner,t_s,best_cost_s,iteration")
    );
    // Re-integrate every solution from the CSV alone and check it, as an
    // outside tool would; then tamper with one and see it rejected. The
    // generated problems above take RRT longer than a second (often all
    // three fail), so these are short drives on a free map: RRT solves each
    // in well under a millisecond, and all three must be checked.
    std::fs::write(
        d.join("free.txt"),
        format!("{}\n", ".".repeat(30)).repeat(30),
    )
    .unwrap();
    std::fs::write(
        d.join("easy.txt"),
        "free.txt dubins -2 0 0 0  -1.5 0 0 0\n\
         free.txt dubins 1 1 1.5707964 0  1 1.5 1.5707964 0\n\
         free.txt dubins 0 -2 3.1415925 0  -0.5 -2 3.1415925 0\n",
    )
    .unwrap();
    let out = s3f()
        .args([
            "bench",
            "--planner",
            "rrt",
            "--time",
            "1",
            "--seed",
            "3",
            "--problems",
        ])
        .arg(d.join("easy.txt"))
        .arg("--out")
        .arg(d.join("r2.csv"))
        .arg("--solutions")
        .arg(d.join("s.csv"))
        .args(["--label", "rrt variant"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let results = std::fs::read_to_string(d.join("r2.csv")).unwrap();
    let sol = std::fs::read_to_string(d.join("s.csv")).unwrap();
    assert_eq!(sol.lines().next(), Some("problem,segment,duration_s,u1,u2"));
    // The label names the planner column of every row.
    assert!(results
        .lines()
        .skip(1)
        .all(|l| l.split(',').nth(1) == Some("rrt variant")));
    // A label that would break the CSV is refused before anything is written.
    let bad = s3f()
        .args([
            "bench",
            "--planner",
            "rrt",
            "--iterations",
            "1",
            "--label",
            "a,b",
        ])
        .arg("--problems")
        .arg(d.join("easy.txt"))
        .arg("--out")
        .arg(d.join("r3.csv"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("label"));
    assert!(!d.join("r3.csv").exists());
    let problems = read_problems(&d.join("easy.txt")).unwrap();
    let prop = Propagator::default();
    let mut checked = 0;
    for (i, p) in problems.iter().enumerate() {
        let rows: Vec<Vec<f32>> = sol
            .lines()
            .skip(1)
            .map(|l| {
                l.split(',')
                    .map(|v| v.parse().unwrap())
                    .collect::<Vec<f32>>()
            })
            .filter(|r| r[0] as usize == i)
            .collect();
        assert!(!rows.is_empty(), "problem {i} unsolved: {results}");
        let map = load_map(&p.map_path).unwrap();
        let robot = Dubins::default();
        let mut path: Path<4, 2> = Path::new(p.start.clone().try_into().unwrap(), prop.tau);
        let mut x = path.start;
        for r in &rows {
            let steps = (r[2] / prop.tau).round() as u16;
            let u = [r[3], r[4]];
            x = prop.propagate(&robot, &x, &u, steps as u32);
            s3f_core::space::normalize::<Dubins, 4, 2>(&mut x);
            path.legs.push(Leg { u, steps, end: x }).unwrap();
        }
        let goal = GoalRegion::new(p.goal.clone().try_into().unwrap());
        let cost = verify_path(&robot, &map.view(), &prop, &goal, &path).unwrap();
        let best: f32 = results
            .lines()
            .nth(i + 1)
            .unwrap()
            .split(',')
            .nth(5)
            .unwrap()
            .parse()
            .unwrap();
        assert!((cost - best).abs() < 1e-3, "{cost} vs {best}");
        let mut bad = path.clone();
        bad.legs.last_mut().unwrap().u[0] = -bad.legs.last().unwrap().u[0];
        bad.legs.last_mut().unwrap().steps += 10;
        assert!(matches!(
            verify_path(&robot, &map.view(), &prop, &goal, &bad),
            Err(VerifyError::StateMismatch { .. })
                | Err(VerifyError::OutOfBounds { .. })
                | Err(VerifyError::Collision { .. })
        ));
        checked += 1;
    }
    assert_eq!(checked, 3, "re-integrated {checked} solutions of 3");
}

/// `csv` without the columns named in `drop` (the wall-clock ones).
fn without(csv: &str, drop: &[&str]) -> String {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !drop.contains(&header[i]))
        .collect();
    assert_eq!(keep.len() + drop.len(), header.len(), "{header:?}");
    std::iter::once(header.join(","))
        .chain(lines.map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| v[i]).collect::<Vec<_>>().join(",")
        }))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn an_iteration_budget_reproduces_files_and_pictures() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let st = s3f()
        .args([
            "problems", "--robot", "dubins", "--count", "2", "--maps", "1", "--seed", "4", "--out",
        ])
        .arg(d.join("set"))
        .status()
        .unwrap();
    assert!(st.success());
    let bench = |k: usize| {
        let out = s3f()
            .args([
                "bench",
                "--planner",
                "sst",
                "--iterations",
                "4000",
                "--seed",
                "3",
                "--problems",
            ])
            .arg(d.join("set/problems.txt"))
            .arg("--out")
            .arg(d.join(format!("r{k}.csv")))
            .arg("--trace")
            .arg(d.join(format!("t{k}.csv")))
            .arg("--solutions")
            .arg(d.join(format!("s{k}.csv")))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let read = |f: &str| std::fs::read_to_string(d.join(format!("{f}{k}.csv"))).unwrap();
        (
            without(&read("r"), &["time_to_first_s"]),
            without(&read("t"), &["t_s"]),
            read("s"),
        )
    };
    let (r0, t0, s0) = bench(0);
    let (r1, t1, s1) = bench(1);
    assert_eq!(r0, r1);
    assert_eq!(t0, t1);
    assert_eq!(s0, s1);
    // Every run used the whole budget, and the trace says when it improved.
    for row in r0.lines().skip(1) {
        assert_eq!(row.split(',').nth(5), Some("4000"), "{r0}");
    }
    assert!(t0.lines().skip(1).all(|l| {
        let it: u64 = l.rsplit(',').next().unwrap().parse().unwrap();
        (1..=4000).contains(&it)
    }));
    for planner in ["rrt", "s3f-rrt*"] {
        let plan = |k: usize| {
            let svg = d.join(format!("plan{k}.svg"));
            let out = s3f()
                .args(["plan", "--planner", planner, "--iterations", "120", "--out"])
                .arg(&svg)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            std::fs::read(svg).unwrap()
        };
        assert!(plan(0) == plan(1), "{planner}: the pictures differ");
    }
    let out = s3f()
        .args(["plan", "--iterations", "0"])
        .current_dir(d)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("'--iterations <N>'") && err.contains("0 is below 1"),
        "{err}"
    );
}

/// The ablation's switches set the searches they name: `--paper-search` is
/// the paper's flags spelt out, `--no-cost-to-go` plans as the metric and
/// the bound do without an estimate, and a switch does not combine with
/// the flags it sets.
#[test]
fn ablation_switches_set_the_searches_they_name() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let st = s3f()
        .args([
            "problems", "--robot", "dubins", "--count", "2", "--maps", "1", "--seed", "6", "--out",
        ])
        .arg(d.join("set"))
        .status()
        .unwrap();
    assert!(st.success());
    let bench = |name: &str, flags: &[&str]| {
        let out = s3f()
            .args(["bench", "--planner", "s3f-rrt*", "--iterations", "40"])
            .args(flags)
            .arg("--problems")
            .arg(d.join("set/problems.txt"))
            .arg("--out")
            .arg(d.join(format!("{name}.csv")))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let csv = std::fs::read_to_string(d.join(format!("{name}.csv"))).unwrap();
        without(&csv, &["time_to_first_s"])
    };
    let paper = bench("paper", &["--paper-search"]);
    let spelt = bench(
        "spelt",
        &[
            "--near",
            "metric",
            "--steer-from",
            "32",
            "--near-from",
            "all",
            "--no-prune",
            "--no-connect-goal",
        ],
    );
    assert_eq!(paper, spelt);
    let none = bench("none", &["--no-cost-to-go"]);
    let by_bound = bench(
        "bound",
        &[
            "--no-cost-to-go",
            "--near",
            "metric",
            "--near-from",
            "bound",
        ],
    );
    assert_eq!(none, by_bound);
    let out = s3f()
        .args([
            "bench",
            "--planner",
            "s3f-rrt*",
            "--paper-search",
            "--no-prune",
        ])
        .arg("--problems")
        .arg(d.join("set/problems.txt"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("'--paper-search' cannot be used with '--no-prune'"),
        "{err}"
    );
}

/// A grid in BARN's text format: walls on the top and bottom rows and a
/// few obstacles in between.
fn barn_grid(k: usize) -> String {
    (0..30)
        .map(|r| {
            (0..30)
                .map(|c| {
                    let wall = r == 0 || r == 29 || (c == 10 + k && (5..12).contains(&r));
                    if wall {
                        "1"
                    } else {
                        "0"
                    }
                })
                .collect::<Vec<_>>()
                .join(" ")
                + "\n"
        })
        .collect()
}

#[test]
fn problems_on_real_barn_grids() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let barn = d.join("barn");
    std::fs::create_dir(&barn).unwrap();
    for k in [4, 9, 20] {
        std::fs::write(barn.join(format!("grid_{k}.txt")), barn_grid(k)).unwrap();
    }
    let problems = |out: &str, pick: &[&str]| {
        let o = s3f()
            .args([
                "problems", "--robot", "dubins", "--count", "4", "--seed", "2",
            ])
            .args(pick)
            .arg("--barn-dir")
            .arg(&barn)
            .arg("--out")
            .arg(d.join(out))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(d.join(out).join("problems.txt")).unwrap()
    };
    problems("set", &["--barn", "9,4"]);
    let set = read_problems(&d.join("set/problems.txt")).unwrap();
    let names: Vec<&str> = set.iter().map(|p| p.map.as_str()).collect();
    assert_eq!(
        names,
        ["grid_9.txt", "grid_4.txt", "grid_9.txt", "grid_4.txt"]
    );
    for p in &set {
        // The grids travel with the problems, unchanged.
        let k: usize = p.map[5..p.map.len() - 4].parse().unwrap();
        assert_eq!(std::fs::read_to_string(&p.map_path).unwrap(), barn_grid(k));
        assert!(p.start[0] < -4.0 && p.goal[0] > 4.0, "{p:?}");
    }
    let out = s3f()
        .args([
            "bench",
            "--planner",
            "rrt",
            "--iterations",
            "200",
            "--problems",
        ])
        .arg(d.join("set/problems.txt"))
        .arg("--out")
        .arg(d.join("r.csv"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // --barn-maps picks with the seed.
    let a = problems("a", &["--barn-maps", "2"]);
    assert_eq!(a, problems("b", &["--barn-maps", "2"]));
    assert!(a.contains("--barn-maps 2"), "{a}");
    let o = s3f()
        .args(["problems", "--robot", "dubins", "--barn", "5", "--barn-dir"])
        .arg(&barn)
        .arg("--out")
        .arg(d.join("c"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no BARN grid 5"));
    // Out of the box, with the grids the repository ships.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    if !root.join("maps/barn/grid_12.txt").exists() {
        eprintln!("maps/barn not in this checkout: the shipped grids are not tried");
        return;
    }
    let o = s3f()
        .args([
            "problems", "--robot", "dubins", "--barn", "0,12,57", "--count", "6", "--out",
        ])
        .arg(d.join("shipped"))
        .current_dir(&root)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = s3f()
        .args([
            "plan",
            "--planner",
            "rrt",
            "--iterations",
            "500",
            "--map",
            "maps/barn/grid_12.txt",
            "--out",
        ])
        .arg(d.join("barn.svg"))
        .current_dir(&root)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("bad.txt"), "...\n.x.\n...\n").unwrap();
    let out = s3f()
        .args(["plan", "--time", "0.1", "--map"])
        .arg(d.join("bad.txt"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("line 2, column 2"), "{err}");
    // A start inside an obstacle.
    std::fs::write(
        d.join("m.txt"),
        format!("{}\n", "#".repeat(3) + &".".repeat(27)).repeat(30),
    )
    .unwrap();
    let out = s3f()
        .args([
            "plan",
            "--time",
            "0.1",
            "--start",
            "-4.5 0 0 0",
            "--goal",
            "3 0 0 0",
            "--map",
        ])
        .arg(d.join("m.txt"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("start state is in collision"),
        "{err}"
    );
    let out = s3f()
        .args([
            "plan", "--time", "0.1", "--start", "0 0 0 9", "--goal", "3 0 0 0",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("dimension 3"),
        "{err}"
    );
    std::fs::write(d.join("p.txt"), "m.txt dubins 1 2 3\n").unwrap();
    let out = s3f()
        .args(["bench", "--planner", "sst", "--problems"])
        .arg(d.join("p.txt"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("p.txt:1"), "{err}");
}

#[test]
fn nlp_writes_the_documented_columns() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(
        d.join("pairs.txt"),
        "# start then goal\n0 0 0 0  4 0 0 0\n4.9 0 0 3  0 0 0 0\n",
    )
    .unwrap();
    let out = s3f()
        .args(["nlp", "--robot", "dubins", "--threads", "1", "--pairs"])
        .arg(d.join("pairs.txt"))
        .arg("--out")
        .arg(d.join("n.csv"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    assert!(
        stdout.contains("1 of 2 converged") && stdout.contains("p95"),
        "{stdout}"
    );
    let csv = std::fs::read_to_string(d.join("n.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "index,status,tf,solve_s,cpu_s,iterations,x,y,theta,v,guess"
    );
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(row[1], "converged");
    let tf: f64 = row[2].parse().unwrap();
    assert!((tf - 4.0).abs() < 0.04, "{tf}");
    let cpu: f64 = row[4].parse().unwrap();
    assert!(cpu > 0.0 && cpu.is_finite(), "{cpu}");
    let x: f64 = row[6].parse().unwrap();
    assert!((x - 4.0).abs() < 0.01);
    assert!(lines[2].starts_with("1,infeasible,,"), "{}", lines[2]);
}

/// Every command refuses hostile input before doing work: a missing file,
/// NaN, absurd or out-of-range numbers, an unknown robot; each exits
/// non-zero with a message naming the option or the file, never a panic.
/// The commands are cut short by a bad file after their defaults are
/// parsed, so each default passes its option's checked parser too.
#[test]
fn hostile_arguments_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let missing = d.join("missing");
    let m = missing.to_str().unwrap();
    let out = d.join("out");
    let o = out.to_str().unwrap();
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["plan", "--time", "0.1", "--map", m],
            &["cannot load map", m],
        ),
        (&["bench", "--planner", "sst", "--problems", m], &[m]),
        (
            &[
                "plan",
                "--planner",
                "s3f-rrt*",
                "--time",
                "0.1",
                "--model",
                m,
            ],
            &["cannot read model", m],
        ),
        (
            &["steer", "--robot", "dubins", "--model", m, "--pairs", m],
            &["cannot read model", m],
        ),
        (
            &["dagger", "--robot", "dubins", "--model", m, "--out", o],
            &["cannot read model", m],
        ),
        (
            &[
                "retune", "--robot", "dubins", "--model", m, "--data", m, "--out", o,
            ],
            &["cannot read model", m],
        ),
        (
            &["distil", "--robot", "dubins", "--teacher", m, "--out", o],
            &["cannot read teacher", m],
        ),
        (
            &["requantize", "--model", m, "--bits", "8", "--out", o],
            &["cannot read model", m],
        ),
        (
            &["strip", "--model", m, "--out", o],
            &["cannot read model", m],
        ),
        (
            &["train-cost", "--robot", "dubins", "--model", m, "--out", o],
            &["cannot read model", m],
        ),
        (
            &[
                "train-cost",
                "--robot",
                "dubins",
                "--model",
                m,
                "--out",
                o,
                "--seed",
                "9001",
            ],
            &["seed 9001 is the evaluation's"],
        ),
        (
            &[
                "eval-cost",
                "--robot",
                "dubins",
                "--model",
                m,
                "--references",
                o,
                "--out",
                o,
            ],
            &["cannot read model", m],
        ),
        (
            &["dataset", "--robot", "dubins", "--pairs", m, "--out", o],
            &[m],
        ),
        (
            &["train", "--robot", "dubins", "--data", m, "--out", o],
            &[m],
        ),
        (
            &[
                "eval-steer",
                "--robot",
                "dubins",
                "--robot",
                "trailer",
                "--model",
                m,
                "--out",
                o,
            ],
            &["one --model per --robot"],
        ),
        (
            &["plan", "--start", "0 NaN 0 0"],
            &["--start", "value 2 (y)", "finite"],
        ),
        (&["plan", "--goal", "1 2 3"], &["--goal", "needs 4 values"]),
        (&["plan", "--time", "1e20"], &["--time", "longest budget"]),
        (&["plan", "--time", "-1"], &["--time", "must be above 0"]),
        (
            &["plan", "--time", "NaN"],
            &["--time", "not a finite number"],
        ),
        (
            &[
                "bench",
                "--planner",
                "sst",
                "--problems",
                m,
                "--time",
                "1e20",
            ],
            &["--time"],
        ),
        (&["plan", "--iterations", "0"], &["--iterations", "below 1"]),
        (&["plan", "--tau", "0"], &["--tau"]),
        (&["plan", "--substeps", "0"], &["--substeps"]),
        (
            &["plan", "--goal-bias", "1.5"],
            &["--goal-bias", "outside [0, 1]"],
        ),
        (&["plan", "--pruning-radius", "-0.1"], &["--pruning-radius"]),
        (
            &["plan", "--refine-tolerance", "inf"],
            &["--refine-tolerance"],
        ),
        (
            &["problems", "--robot", "dubins", "--count", "0", "--out", o],
            &["--count", "below 1"],
        ),
        (
            &["problems", "--robot", "dubins", "--fill", "2", "--out", o],
            &["--fill"],
        ),
        (
            &["dataset", "--robot", "dubins", "--count", "0", "--out", o],
            &["--count", "below 1"],
        ),
        (
            &[
                "dataset",
                "--robot",
                "dubins",
                "--count",
                "1",
                "--velocity-margin",
                "0.5",
                "--out",
                o,
            ],
            &["--velocity-margin"],
        ),
        (
            &["nlp", "--robot", "dubins", "--random", "2", "--nodes", "1"],
            &["--nodes", "below 2"],
        ),
        (
            &[
                "nlp",
                "--robot",
                "dubins",
                "--random",
                "2",
                "--threads",
                "100000",
            ],
            &["--threads"],
        ),
        (
            &[
                "train", "--robot", "dubins", "--data", m, "--out", o, "--epochs", "0",
            ],
            &["--epochs"],
        ),
        (
            &[
                "train", "--robot", "dubins", "--data", m, "--out", o, "--steps", "100000",
            ],
            &["--steps"],
        ),
        (
            &[
                "train", "--robot", "dubins", "--data", m, "--out", o, "--lr", "NaN",
            ],
            &["--lr"],
        ),
        (&["plan", "--robot", "unicycle"], &["--robot", "unicycle"]),
        (
            &["problems", "--robot", "car", "--out", o],
            &["--robot", "car"],
        ),
    ];
    for (args, wanted) in cases {
        let r = s3f().args(*args).current_dir(d).output().unwrap();
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success(), "{args:?} succeeded");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
        for w in *wanted {
            assert!(err.contains(w), "{args:?}: no `{w}` in: {err}");
        }
    }
    assert!(!out.exists(), "a refused command wrote {o}");
}

/// A damaged record in the middle of a shard: `dataset stats`, `dataset
/// merge` and `dataset --resume` each warn about it on stderr, keep the
/// good records around it, and succeed.
#[test]
fn damaged_dataset_records_are_reported() {
    use host_tools::dataset::{read_log, shard_path, Entry, Header, Writer};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let p = shard_path(&data, 0, 1);
    let header = Header {
        robot: "dubins".into(),
        nx: 4,
        nu: 2,
        nodes: 10,
        seed: 0,
        count: 5,
        shard: 0,
        shards: 1,
        velocity_margin: 0.0,
        region: host_tools::pairs::Region::Default,
    };
    let (mut w, _) = Writer::open(&p, header, false).unwrap();
    let mut ends = Vec::new();
    for index in 0..5 {
        w.append(&Entry::Failure {
            index,
            status: "infeasible",
        })
        .unwrap();
        w.sync().unwrap();
        ends.push(std::fs::metadata(&p).unwrap().len() as usize);
    }
    drop(w);
    let mut b = std::fs::read(&p).unwrap();
    b[(ends[1] + ends[2]) / 2] ^= 0x10; // inside record 2
    std::fs::write(&p, &b).unwrap();
    let warned = |args: &[&str]| {
        let r = s3f().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(
            r.status.success(),
            "{args:?}: {err}{}",
            String::from_utf8_lossy(&r.stdout)
        );
        assert!(
            err.contains("warning:") && err.contains("skipped") && err.contains("4 good records"),
            "{args:?}: {err}"
        );
        String::from_utf8_lossy(&r.stdout).to_string()
    };
    let d = data.to_str().unwrap();
    let stats = warned(&["dataset", "stats", d]);
    assert!(stats.contains("4 entries"), "{stats}");
    let merged = dir.path().join("merged");
    let m = merged.to_str().unwrap();
    let out = warned(&["dataset", "merge", "--out", m, d]);
    assert!(out.contains("merged 4 entries"), "{out}");
    let kept: Vec<u64> = read_log(&shard_path(&merged, 0, 1))
        .unwrap()
        .entries
        .iter()
        .map(Entry::index)
        .collect();
    assert_eq!(kept, [0, 1, 3, 4]);
    // Resume solves the damaged pair again (small solves) and keeps the rest.
    let out = warned(&[
        "dataset",
        "--robot",
        "dubins",
        "--count",
        "5",
        "--out",
        d,
        "--resume",
        "--nodes",
        "10",
        "--coarse-nodes",
        "5",
        "--noisy-guesses",
        "0",
        "--no-refine-check",
        "--threads",
        "1",
    ]);
    assert!(out.contains("4 pairs done, 1 to go"), "{out}");
    let mut all: Vec<u64> = read_log(&p)
        .unwrap()
        .entries
        .iter()
        .map(Entry::index)
        .collect();
    all.sort();
    assert_eq!(all, [0, 1, 2, 3, 4]);
}
