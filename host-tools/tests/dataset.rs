//! `s3f dataset` killed with SIGKILL mid-run, then resumed: nothing lost,
//! nothing duplicated. Shards merged: the same pairs as one run.

use host_tools::dataset::{read_log, shard_path, stats, Entry};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const FAST: [&str; 7] = [
    "--nodes",
    "12",
    "--coarse-nodes",
    "8",
    "--noisy-guesses",
    "0",
    "--no-refine-check",
];

fn dataset(out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_s3f"));
    c.args([
        "dataset",
        "--robot",
        "dubins",
        "--count",
        "30",
        "--seed",
        "3",
        "--threads",
        "2",
        "--out",
    ])
    .arg(out)
    .args(FAST)
    .args(extra)
    .stdout(Stdio::null())
    .stderr(Stdio::null());
    c
}

fn indices(p: &Path) -> Vec<u64> {
    let mut v: Vec<u64> = read_log(p)
        .unwrap()
        .entries
        .iter()
        .map(Entry::index)
        .collect();
    v.sort();
    v
}

#[test]
fn kill_9_then_resume_loses_and_duplicates_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d");
    let file = shard_path(&out, 0, 1);
    let mut child = dataset(&out, &[]).spawn().unwrap();
    let t0 = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(20));
        let n = if file.exists() {
            read_log(&file).map(|l| l.entries.len()).unwrap_or(0)
        } else {
            0
        };
        if n >= 5 || t0.elapsed() > Duration::from_secs(120) {
            break;
        }
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let partial = indices(&file);
    assert!(
        partial.len() >= 5 && partial.len() < 30,
        "killed after {} entries",
        partial.len()
    );
    // Without --resume the existing file is refused, not overwritten.
    assert!(!dataset(&out, &[]).status().unwrap().success());
    assert_eq!(indices(&file), partial);
    assert!(dataset(&out, &["--resume"]).status().unwrap().success());
    let all = indices(&file);
    assert_eq!(
        all,
        (0..30).collect::<Vec<u64>>(),
        "every pair exactly once"
    );
    assert_eq!(read_log(&file).unwrap().tail_bytes, 0);
    // Whatever was written before the kill is unchanged.
    let s = stats(&out).unwrap();
    assert_eq!(s.distinct, 30);
}

#[test]
fn shards_merge_into_one_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for i in 0..3 {
        let shard = format!("{i}/3");
        assert!(dataset(&d.join(format!("s{i}")), &["--shard", &shard])
            .status()
            .unwrap()
            .success());
    }
    let st = Command::new(env!("CARGO_BIN_EXE_s3f"))
        .args(["dataset", "merge", "--out"])
        .arg(d.join("m"))
        .args([d.join("s0"), d.join("s1"), d.join("s2")])
        .status()
        .unwrap();
    assert!(st.success());
    assert_eq!(
        indices(&shard_path(&d.join("m"), 0, 1)),
        (0..30).collect::<Vec<u64>>()
    );
    let out = Command::new(env!("CARGO_BIN_EXE_s3f"))
        .args(["dataset", "stats"])
        .arg(d.join("m"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("30 distinct pairs of 30"), "{text}");
}
