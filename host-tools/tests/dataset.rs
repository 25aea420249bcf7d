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

/// `s3f dataset --pairs FILE`: the file's pairs are solved in order and
/// stored with their own start and goal; a resume finds nothing to do; a
/// resume against a different file is refused (the file's checksum is the
/// dataset's seed).
#[test]
fn pairs_file_dataset_and_its_resume() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = dir.path().join("pairs.txt");
    std::fs::write(
        &pairs,
        "# two dubins pairs\n0 0 0 0  2 1 0.5 0\n1 -1 1.0 0.5  -1 2 -2.0 0\n",
    )
    .unwrap();
    let out = dir.path().join("d");
    let run = |extra: &[&str], file: &Path| {
        Command::new(env!("CARGO_BIN_EXE_s3f"))
            .args(["dataset", "--robot", "dubins", "--threads", "2", "--pairs"])
            .arg(file)
            .arg("--out")
            .arg(&out)
            .args(FAST)
            .args(extra)
            .output()
            .unwrap()
    };
    let o = run(&[], &pairs);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = read_log(&shard_path(&out, 0, 1)).unwrap();
    assert_eq!(log.header.count, 2);
    let mut got: Vec<(u64, Vec<f64>)> = log
        .entries
        .iter()
        .filter_map(|e| match e {
            Entry::Optimum(r) => Some((r.index, r.start.clone())),
            Entry::Failure { .. } => None,
        })
        .collect();
    got.sort_by_key(|g| g.0);
    assert!(!got.is_empty(), "neither pair converged");
    for (i, start) in got {
        let want = [vec![0.0, 0.0, 0.0, 0.0], vec![1.0, -1.0, 1.0, 0.5]][i as usize].clone();
        assert_eq!(start, want);
    }
    let o = run(&["--resume"], &pairs);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("0 to go"));
    let other = dir.path().join("other.txt");
    std::fs::write(&other, "0 0 0 0  3 1 0.5 0\n1 -1 1.0 0.5  -1 2 -2.0 0\n").unwrap();
    let o = run(&["--resume"], &other);
    assert!(!o.status.success(), "a resume against another file");
    // --pairs takes the count from the file.
    let o = Command::new(env!("CARGO_BIN_EXE_s3f"))
        .args(["dataset", "--robot", "dubins", "--count", "5", "--pairs"])
        .arg(&pairs)
        .arg("--out")
        .arg(dir.path().join("e"))
        .output()
        .unwrap();
    assert!(!o.status.success());
}
