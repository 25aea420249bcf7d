//! What a crash can and cannot do to the files s3f writes: `dataset merge`
//! killed at any moment leaves no output or the whole output (never a
//! partial file that the next run refuses); the cost of forcing appended
//! records to disk (`--ignored`: a measurement, not a check).

use host_tools::dataset::{read_log, shard_path, Entry, Header, Record, Writer};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn header(shard: u32, nodes: u32) -> Header {
    Header {
        robot: "dubins".into(),
        nx: 4,
        nu: 2,
        nodes,
        seed: 7,
        count: 100_000,
        shard,
        shards: 2,
        velocity_margin: 0.0,
        region: host_tools::pairs::Region::Default,
    }
}

fn record(i: u64, nodes: usize) -> Entry {
    let v = i as f64 * 1e-3;
    Entry::Optimum(Record {
        index: i,
        tf: 1.0 + v,
        start: vec![v; 4],
        goal: vec![-v; 4],
        x: vec![vec![v; 4]; nodes],
        u: vec![vec![v; 2]; nodes],
    })
}

/// Shard `shard` of 2 in `dir` with `n` records of `nodes` nodes.
fn shard(dir: &Path, shard: u32, n: u64, nodes: u32) {
    let (mut w, _) = Writer::open(&shard_path(dir, shard, 2), header(shard, nodes), false).unwrap();
    w.sync_every(None);
    for i in (shard as u64..2 * n).step_by(2) {
        w.append(&record(i, nodes as usize)).unwrap();
    }
    w.sync().unwrap();
}

#[test]
fn merge_killed_at_any_moment_leaves_nothing_or_everything() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // About 20 MB: a merge takes long enough to be killed mid-way.
    shard(&d.join("in"), 0, 4000, 50);
    shard(&d.join("in"), 1, 4000, 50);
    // Kill times spread over an uninterrupted merge's duration and past it.
    let t = Instant::now();
    let st = Command::new(env!("CARGO_BIN_EXE_s3f"))
        .args(["dataset", "merge", "--out"])
        .arg(d.join("timed"))
        .arg(d.join("in"))
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    let full = t.elapsed().as_secs_f64();
    let mut outcomes = [0usize; 2];
    for k in 0..12u64 {
        let wait = Duration::from_secs_f64(full * k as f64 / 8.0);
        let out = d.join(format!("m{k}"));
        let mut child = Command::new(env!("CARGO_BIN_EXE_s3f"))
            .args(["dataset", "merge", "--out"])
            .arg(&out)
            .arg(d.join("in"))
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(wait);
        let _ = child.kill(); // SIGKILL, if it is still running
        child.wait().unwrap();
        let merged = shard_path(&out, 0, 1);
        if merged.exists() {
            assert_eq!(
                read_log(&merged).unwrap().entries.len(),
                8000,
                "kill after {} ms",
                15 * k
            );
            outcomes[1] += 1;
        } else {
            // Nothing to refuse: the re-run goes through.
            outcomes[0] += 1;
            let st = Command::new(env!("CARGO_BIN_EXE_s3f"))
                .args(["dataset", "merge", "--out"])
                .arg(&out)
                .arg(d.join("in"))
                .stdout(std::process::Stdio::null())
                .status()
                .unwrap();
            assert!(st.success());
            assert_eq!(read_log(&merged).unwrap().entries.len(), 8000);
        }
        // No file beside it but temporary ones (a kill leaves those).
        for e in std::fs::read_dir(&out).into_iter().flatten() {
            let name = e.unwrap().file_name().to_string_lossy().into_owned();
            assert!(
                name == "shard-0-of-1.s3fd" || name.ends_with(".tmp"),
                "{name}"
            );
        }
    }
    eprintln!(
        "killed before the rename {} times, after it {} times",
        outcomes[0], outcomes[1]
    );
}

/// Appending records of a 50-node dubins dataset (2.5 KB each) with each
/// sync policy: never until the end, at most a second after a record (the
/// default), after every record.
#[test]
#[ignore = "a measurement: cargo test -p host-tools --test durability -- --ignored --nocapture"]
fn cost_of_forcing_appends_to_disk() {
    let dir = tempfile::tempdir().unwrap();
    for (name, every) in [
        ("at the end only", None),
        ("every second", Some(Duration::from_secs(1))),
        ("every record", Some(Duration::ZERO)),
    ] {
        let p = dir.path().join(format!("{}.s3fd", name.replace(' ', "-")));
        let (mut w, _) = Writer::open(
            &p,
            Header {
                shards: 1,
                shard: 0,
                ..header(0, 50)
            },
            false,
        )
        .unwrap();
        w.sync_every(every);
        let n = 2000;
        let t = Instant::now();
        for i in 0..n {
            w.append(&record(i, 50)).unwrap();
        }
        w.sync().unwrap();
        let s = t.elapsed().as_secs_f64();
        eprintln!(
            "sync {name:16}: {n} records in {:.3} s, {:.1} us per record",
            s,
            1e6 * s / n as f64
        );
    }
}
