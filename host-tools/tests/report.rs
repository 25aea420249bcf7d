//! `s3f report` on small synthetic benches: the table's and the curves'
//! figures exactly, the files written, and the errors for CSVs that are
//! malformed or do not belong together.

use host_tools::report::{
    curves, inputs_in_dir, load_sets, summarise, write_report, CurvePoint, Input, ReportError,
    ReportSettings, Set,
};
use std::path::{Path, PathBuf};
use std::process::Command;

const RESULTS: &str =
    "problem,planner,solved,time_to_first_s,first_cost_s,best_cost_s,iterations,nodes\n";
const TRACE: &str = "problem,planner,t_s,best_cost_s,iteration\n";

/// SST: problems 0 and 1 solved (best 20 and 30 s), 2 and 3 not.
const SST: &str = "0,sst,true,2.000000,25.000000,20.000000,1000,50\n\
                   1,sst,true,4.000000,30.000000,30.000000,2000,60\n\
                   2,sst,false,,,,3000,70\n\
                   3,sst,false,,,,4000,80\n";
const SST_TRACE: &str = "0,sst,2.000000,25.000000,100\n\
                         0,sst,5.000000,20.000000,500\n\
                         1,sst,4.000000,30.000000,800\n";
/// S3F-RRT*: all four solved, problem 3 at once (its start in the goal).
const S3F: &str = "0,s3f-rrt*,true,0.500000,14.000000,10.000000,10,5\n\
                   1,s3f-rrt*,true,2.500000,18.000000,18.000000,20,6\n\
                   2,s3f-rrt*,true,1.500000,12.000000,12.000000,30,7\n\
                   3,s3f-rrt*,true,0.000000,5.000000,5.000000,40,8\n";
const S3F_TRACE: &str = "0,s3f-rrt*,0.500000,14.000000,1\n\
                         0,s3f-rrt*,3.000000,10.000000,6\n\
                         1,s3f-rrt*,2.500000,18.000000,9\n\
                         2,s3f-rrt*,1.500000,12.000000,12\n";

fn write(dir: &Path, name: &str, header: &str, body: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, format!("{header}{body}")).unwrap();
    p
}

/// `root/dubins/{sst,s3f-rrt-star}.csv` with their traces.
fn benches(root: &Path) {
    let d = root.join("dubins");
    write(&d, "sst.csv", RESULTS, SST);
    write(&d, "sst-trace.csv", TRACE, SST_TRACE);
    write(&d, "s3f-rrt-star.csv", RESULTS, S3F);
    write(&d, "s3f-rrt-star-trace.csv", TRACE, S3F_TRACE);
}

fn settings() -> ReportSettings {
    ReportSettings {
        default_limit: Some(10.0),
        ..ReportSettings::default()
    }
}

fn load(root: &Path) -> Result<Vec<Set>, ReportError> {
    load_sets(&inputs_in_dir(root)?, &settings())
}

fn close(a: Option<f64>, b: f64) {
    let a = a.unwrap_or(f64::NAN);
    assert!((a - b).abs() < 1e-12, "{a} != {b}");
}

#[test]
fn the_table_has_the_papers_figures() {
    let dir = tempfile::tempdir().unwrap();
    benches(dir.path());
    let sets = load(dir.path()).unwrap();
    assert_eq!(sets.len(), 1);
    let rows = summarise(&sets[0], "sst");
    // The paper's planner order: SST before S3F-RRT*.
    let (sst, s3f) = (&rows[0], &rows[1]);
    assert_eq!(
        (sst.planner.as_str(), s3f.planner.as_str()),
        ("sst", "s3f-rrt*")
    );
    assert_eq!((sst.problems, sst.solved), (4, 2));
    assert_eq!(sst.failure_pct, 50.0);
    close(sst.first_mean, 3.0);
    close(sst.first_median, 3.0);
    close(sst.cost_mean, 25.0);
    assert_eq!(
        (sst.both, sst.ratio_mean, sst.ratio_of_means),
        (None, None, None)
    );
    assert_eq!(sst.iterations_per_s, 250.0);
    assert_eq!(sst.iterations_median, 2500.0);

    assert_eq!((s3f.problems, s3f.solved), (4, 4));
    assert_eq!(s3f.failure_pct, 0.0);
    close(s3f.first_mean, (0.5 + 2.5 + 1.5 + 0.0) / 4.0);
    close(s3f.first_median, 1.0);
    close(s3f.cost_mean, (10.0 + 18.0 + 12.0 + 5.0) / 4.0);
    // Both solve problems 0 and 1: 10/20 and 18/30.
    assert_eq!(s3f.both, Some(2));
    close(s3f.ratio_mean, (0.5 + 0.6) / 2.0);
    close(s3f.ratio_of_means, 14.0 / 25.0);
    assert_eq!(s3f.iterations_per_s, 2.5);
    assert_eq!(s3f.iterations_median, 25.0);
}

#[test]
fn the_curves_average_over_the_problems_solved_by_then() {
    let dir = tempfile::tempdir().unwrap();
    benches(dir.path());
    let sets = load(dir.path()).unwrap();
    let c = curves(&sets[0]);
    let pt = |t_s, solved, mean_cost| CurvePoint {
        t_s,
        solved,
        mean_cost,
    };
    assert_eq!(c[0].planner, "sst");
    assert_eq!(
        c[0].points,
        vec![pt(2.0, 1, 25.0), pt(4.0, 2, 27.5), pt(5.0, 2, 25.0)]
    );
    assert_eq!(c[1].planner, "s3f-rrt*");
    let want = [
        (0.0, 1, 5.0),
        (0.5, 2, 9.5),
        (1.5, 3, 31.0 / 3.0),
        (2.5, 4, 12.25),
        (3.0, 4, 11.25),
    ];
    assert_eq!(c[1].points.len(), want.len());
    for (p, (t, n, m)) in c[1].points.iter().zip(want) {
        assert_eq!((p.t_s, p.solved), (t, n));
        assert!((p.mean_cost - m).abs() < 1e-12, "{p:?}");
    }
}

#[test]
fn the_report_writes_its_files() {
    let dir = tempfile::tempdir().unwrap();
    benches(&dir.path().join("bench"));
    let sets = load(&dir.path().join("bench")).unwrap();
    let out = dir.path().join("report");
    write_report(&sets, &settings(), &out).unwrap();
    let csv = std::fs::read_to_string(out.join("table.csv")).unwrap();
    assert_eq!(
        csv,
        "set,planner,problems,solved,failure_pct,first_mean_s,first_median_s,best_cost_mean_s,\
         both_with_baseline,cost_ratio_mean,cost_ratio_of_means,iterations_per_s,iterations_median\n\
         dubins,sst,4,2,50.0,3.000000,3.000000,25.000000,,,,250.000,2500.0\n\
         dubins,s3f-rrt*,4,4,0.0,1.125000,1.000000,11.250000,2,0.550000,0.560000,2.500,25.0\n"
    );
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(
        md.contains("| dubins (10 s) | s3f-rrt* | 4 | 0 | 1.125 | 1.000 | 11.25 | 2 | 0.55 | 0.56 | 2.5 | 25 |"),
        "{md}"
    );
    assert!(md.contains(
        "| dubins (10 s) | sst | 4 | 50 | 3.000 | 3.000 | 25.00 | — | — | — | 250 | 2500 |"
    ));
    let curves = std::fs::read_to_string(out.join("best-cost.csv")).unwrap();
    assert!(curves.starts_with("set,planner,t_s,solved,problems,mean_best_cost_s\n"));
    assert!(curves.contains("dubins,s3f-rrt*,1.500000,3,4,10.333333\n"));
    let svg = std::fs::read_to_string(out.join("best-cost.svg")).unwrap();
    for text in [
        "s3f-rrt*",
        "sst",
        "mean best cost [s]",
        "planning time (thread CPU) [s]",
        "dubins: 4 problems, 10 s",
    ] {
        assert!(svg.contains(text), "no `{text}` in the SVG");
    }
    let png = std::fs::read(out.join("best-cost.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG"));
}

/// The error of loading the standard benches with one file replaced.
fn error_with(name: &str, header: &str, body: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    benches(dir.path());
    write(&dir.path().join("dubins"), name, header, body);
    load(dir.path()).unwrap_err().to_string()
}

#[test]
fn malformed_csvs_are_refused_with_where_and_why() {
    let e = error_with("sst.csv", "problem,planner,solved\n", "0,sst,true\n");
    assert!(
        e.contains("sst.csv: header `problem,planner,solved`"),
        "{e}"
    );
    let e = error_with("sst.csv", RESULTS, "0,sst,yes,1,1,1,1,1\n");
    assert!(e.contains("sst.csv:2: column solved: `yes`"), "{e}");
    let e = error_with("sst.csv", RESULTS, "0,sst,true,,,,1,1\n");
    assert!(
        e.contains("column time_to_first_s: empty in a solved run"),
        "{e}"
    );
    let e = error_with(
        "sst.csv",
        RESULTS,
        "0,sst,false,,,,1,1\n1,sst,false,,,-3,1,1\n",
    );
    assert!(e.contains("sst.csv:3: column best_cost_s: `-3`"), "{e}");
    let e = error_with("sst.csv", RESULTS, "1,sst,false,,,,1,1\n");
    assert!(e.contains("problem 1 where 0 was due"), "{e}");
    let e = error_with(
        "sst.csv",
        RESULTS,
        "0,sst,false,,,,1,1\n1,rrt,false,,,,1,1\n",
    );
    assert!(e.contains("`rrt` in a bench of `sst`"), "{e}");
    let e = error_with(
        "sst-trace.csv",
        TRACE,
        "0,sst,2.0,25.0,1\n0,sst,5.0,26.0,2\n",
    );
    assert!(e.contains("26 s, worse than the previous best 25 s"), "{e}");
}

#[test]
fn benches_that_do_not_belong_together_are_refused() {
    // A trace of another run: its first improvement is not the first solution.
    let e = error_with(
        "sst-trace.csv",
        TRACE,
        "0,sst,2.5,25.0,1\n1,sst,4.0,30.0,2\n",
    );
    assert!(e.contains("sst-trace.csv does not match"), "{e}");
    assert!(
        e.contains("problem 0: first improvement at 2.5 s, first solution at 2 s"),
        "{e}"
    );
    // An improvement of a problem the results call unsolved.
    let e = error_with(
        "sst-trace.csv",
        TRACE,
        &format!("{SST_TRACE}2,sst,6.0,9.0,3\n"),
    );
    assert!(
        e.contains("line 5: an improvement of problem 2, unsolved in the results"),
        "{e}"
    );
    // A solved problem without an improvement.
    let e = error_with("sst-trace.csv", TRACE, "0,sst,2.0,25.0,1\n");
    assert!(
        e.contains("problem 1: solved at 4 s but no improvement traced"),
        "{e}"
    );
    // The trace of another planner.
    let e = error_with("sst-trace.csv", TRACE, S3F_TRACE);
    assert!(
        e.contains("planner `s3f-rrt*`, the results' is `sst`"),
        "{e}"
    );
    // Another number of problems than the set's other bench.
    let dir = tempfile::tempdir().unwrap();
    benches(dir.path());
    let d = dir.path().join("dubins");
    write(&d, "sst.csv", RESULTS, "0,sst,false,,,,1,1\n");
    write(&d, "sst-trace.csv", TRACE, "");
    let e = load(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("set dubins:") && e.contains("has 1 problems") && e.contains("has 4"),
        "{e}"
    );
    // The same planner twice.
    benches(dir.path());
    write(&d, "sst-again.csv", RESULTS, SST);
    write(&d, "sst-again-trace.csv", TRACE, SST_TRACE);
    let e = load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("planner sst in both"), "{e}");
    // A results file without its trace.
    std::fs::remove_file(d.join("sst-again-trace.csv")).unwrap();
    let e = load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("sst-again-trace.csv"), "{e}");
}

#[test]
fn search_counts_beside_the_benches_are_not_read_as_results() {
    let dir = tempfile::tempdir().unwrap();
    benches(dir.path());
    let header = format!("{}\n", host_tools::bench::counts_header().join(","));
    let row = vec!["0"; host_tools::bench::counts_header().len()].join(",");
    write(
        &dir.path().join("dubins"),
        "s3f-rrt-star-counts.csv",
        &header,
        &format!("{row}\n"),
    );
    let sets = load(dir.path()).unwrap();
    assert_eq!(sets.len(), 1);
    assert_eq!(summarise(&sets[0], "sst").len(), 2);
}

#[test]
fn a_set_needs_its_time_limit() {
    let dir = tempfile::tempdir().unwrap();
    benches(dir.path());
    let inputs: Vec<Input> = inputs_in_dir(dir.path()).unwrap();
    let s = ReportSettings {
        limits: vec![("trailer".into(), 10.0)],
        ..ReportSettings::default()
    };
    let e = load_sets(&inputs, &s).unwrap_err().to_string();
    assert!(
        e.contains("no time limit for set dubins: pass --limit dubins=SECS"),
        "{e}"
    );
    let s = ReportSettings {
        limits: vec![("dubins".into(), 0.0)],
        ..ReportSettings::default()
    };
    assert!(matches!(
        load_sets(&inputs, &s),
        Err(ReportError::Settings(_))
    ));
    let e = inputs_in_dir(&dir.path().join("dubins"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no results CSVs found in the sub-folders of"),
        "{e}"
    );
}

#[test]
fn the_command_prints_the_table_and_says_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    benches(&dir.path().join("bench"));
    let s3f = env!("CARGO_BIN_EXE_s3f");
    let out = Command::new(s3f)
        .args([
            "report",
            "--dir",
            "bench",
            "--limit",
            "dubins=10",
            "--out",
            "report",
        ])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("| dubins (10 s) | s3f-rrt* | 4 | 0 |"),
        "{stdout}"
    );
    assert!(dir.path().join("report/best-cost.png").is_file());
    // --results with the traces beside them: the set is their folder.
    let out = Command::new(s3f)
        .args([
            "report",
            "--results",
            "bench/dubins/sst.csv,bench/dubins/s3f-rrt-star.csv",
            "--limit",
            "10",
            "--out",
            "report2",
        ])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read(dir.path().join("report/table.csv")).unwrap(),
        std::fs::read(dir.path().join("report2/table.csv")).unwrap()
    );
    let out = Command::new(s3f)
        .args([
            "report",
            "--results",
            "bench/dubins/sst.csv",
            "--traces",
            "bench/dubins/sst-trace.csv,bench/dubins/s3f-rrt-star-trace.csv",
            "--limit",
            "10",
            "--out",
            "report3",
        ])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("1 results but 2 traces"), "{stderr}");
    let out = Command::new(s3f)
        .args([
            "report",
            "--dir",
            "bench",
            "--limit",
            "dubins=ten",
            "--out",
            "r",
        ])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("--limit dubins=ten: `ten` is not a positive number"),
        "{stderr}"
    );
}
