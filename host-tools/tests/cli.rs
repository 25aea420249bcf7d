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
    let dir = tempfile::tempdir().unwrap();
    let out = s3f().arg("plan").current_dir(dir.path()).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("solved (verified)"), "{stdout}");
    let svg = std::fs::read_to_string(dir.path().join("plan.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("<circle") && svg.contains("<polyline"));
}

#[test]
fn plan_with_refined_steering_and_a_bad_tolerance() {
    let dir = tempfile::tempdir().unwrap();
    let out = s3f()
        .args(["plan", "--refine", "10", "--refine-shorten", "5"])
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
        Some("problem,planner,t_s,best_cost_s")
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
    assert_eq!(lines[0], "index,status,tf,solve_s,iterations,x,y,theta,v");
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(row[1], "converged");
    let tf: f64 = row[2].parse().unwrap();
    assert!((tf - 4.0).abs() < 0.04, "{tf}");
    let x: f64 = row[5].parse().unwrap();
    assert!((x - 4.0).abs() < 0.01);
    assert!(lines[2].starts_with("1,infeasible,,"), "{}", lines[2]);
}
