//! The learning pipeline end to end through the `s3f` binary: a small
//! dataset, training (deterministic across thread counts, resumable after
//! a stop), the blob loaded by s3f-core, `steer` columns, `eval-steer`
//! outputs, and clear errors for bad models.

use std::path::Path;
use std::process::{Command, Output};

fn s3f() -> Command {
    Command::new(env!("CARGO_BIN_EXE_s3f"))
}

fn ok(out: Output) -> String {
    let s = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{s}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    s
}

fn train(data: &Path, out: &Path, extra: &[&str]) -> Output {
    s3f()
        .args(["train", "--robot", "dubins", "--data"])
        .arg(data)
        .arg("--out")
        .arg(out)
        .args([
            "--epochs",
            "3",
            "--hidden",
            "24,24",
            "--samples-per-traj",
            "16",
            "--val-fraction",
            "0.2",
            "--steps",
            "120",
            "--seed",
            "5",
        ])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn dataset_train_steer_and_evaluate() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = d.join("data");
    ok(s3f()
        .args([
            "dataset",
            "--robot",
            "dubins",
            "--count",
            "40",
            "--seed",
            "3",
            "--noisy-guesses",
            "0",
            "--no-refine-check",
            "--out",
        ])
        .arg(&data)
        .output()
        .unwrap());

    // Same seed, one or two threads: the same bytes.
    let a = d.join("a.s3f");
    let stdout = ok(train(&data, &a, &["--threads", "1"]));
    assert!(stdout.contains("validation steering"), "{stdout}");
    let b = d.join("b.s3f");
    ok(train(&data, &b, &["--threads", "2"]));
    let blob = std::fs::read(&a).unwrap();
    assert_eq!(
        blob,
        std::fs::read(&b).unwrap(),
        "training is not deterministic"
    );
    let log = std::fs::read_to_string(d.join("a.s3f.train.csv")).unwrap();
    assert_eq!(log.lines().count(), 4, "{log}");

    // Stopped after one epoch, resumed: the same model as uninterrupted.
    let c = d.join("c.s3f");
    let out = train(&data, &c, &["--stop-after", "1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--resume"));
    assert!(!c.exists() && d.join("c.s3f.ckpt").exists());
    let out = train(&data, &c, &[]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--resume"),
        "refuses to overwrite"
    );
    ok(train(&data, &c, &["--resume"]));
    assert_eq!(
        blob,
        std::fs::read(&c).unwrap(),
        "resume changed the result"
    );
    let log = std::fs::read_to_string(d.join("c.s3f.train.csv")).unwrap();
    assert_eq!(log.lines().count(), 4, "{log}");

    // Sub-goals with fresh samples every epoch: a different model, and a
    // stopped run resumes to the same bytes (the draws follow the epoch).
    // Symmetric images and near-goal weights ride along.
    let sub = [
        "--subgoal",
        "0.5",
        "--resample",
        "--weight-decay",
        "0.01",
        "--symmetries",
        "--near-goal",
        "1",
    ];
    let e = d.join("e.s3f");
    let said = ok(train(&data, &e, &sub));
    assert!(said.contains("symmetric images"), "{said}");
    assert!(!said.contains("(+0 symmetric"), "{said}");
    let sub_blob = std::fs::read(&e).unwrap();
    assert_ne!(sub_blob, blob, "--subgoal/--resample changed nothing");
    let f = d.join("f.s3f");
    let stop: Vec<&str> = sub.iter().copied().chain(["--stop-after", "1"]).collect();
    assert!(!train(&data, &f, &stop).status.success());
    let resume: Vec<&str> = sub.iter().copied().chain(["--resume"]).collect();
    ok(train(&data, &f, &resume));
    assert_eq!(sub_blob, std::fs::read(&f).unwrap(), "resampled resume");
    let out = train(&data, &d.join("g.s3f"), &["--subgoal", "1.5"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--subgoal") && err.contains("outside [0, 1]"),
        "{err}"
    );
    let out = train(&data, &d.join("g.s3f"), &["--near-goal", "0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--near-goal") && err.contains("must be above 0"),
        "{err}"
    );

    // s3f-core loads it, in both arithmetics.
    let m = s3f_core::policy::load_model::<s3f_core::robot::Dubins, 4, 2>(&blob).unwrap();
    assert_eq!(m.header.steps, 120);
    assert_eq!(m.mlp.as_ref().unwrap().inputs(), 6);

    // retune: the reward chosen anew on trajectories, the network kept, the
    // score no lower than the model's own settings'; a robot mismatch is
    // refused.
    let r = d.join("r.s3f");
    let retune = |robot: &str| {
        s3f()
            .args(["retune", "--robot", robot, "--model"])
            .arg(&a)
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(&r)
            .output()
            .unwrap()
    };
    let said = ok(retune("dubins"));
    let pct: Vec<f64> = said
        .split('%')
        .filter_map(|p| p.rsplit(' ').next()?.parse().ok())
        .collect();
    assert_eq!(pct.len(), 4, "{said}");
    let key = |r: f64, c: f64| r.min(c) + 1e-3 * (r + c);
    assert!(key(pct[2], pct[3]) >= key(pct[0], pct[1]) - 1e-9, "{said}");
    let rm =
        s3f_core::policy::load_model::<s3f_core::robot::Dubins, 4, 2>(&std::fs::read(&r).unwrap())
            .unwrap()
            .header
            .f32_weights
            .to_vec();
    assert_eq!(rm, m.header.f32_weights, "retune changed the network");
    // --reward writes the settings given (the network kept) and says so;
    // two values are refused.
    let given = |vals: &str| {
        s3f()
            .args(["retune", "--robot", "dubins", "--model"])
            .arg(&a)
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(&r)
            .args(["--reward", vals])
            .output()
            .unwrap()
    };
    let said = ok(given("20,2,0.5"));
    assert!(said.contains("after (alpha 20, beta 2, mu 0.5)"), "{said}");
    let rb = std::fs::read(&r).unwrap();
    let rh = s3f_core::policy::load_model::<s3f_core::robot::Dubins, 4, 2>(&rb)
        .unwrap()
        .header;
    assert_eq!((rh.alpha, rh.beta, rh.mu), (20.0, 2.0, 0.5));
    assert_eq!(
        rh.f32_weights, m.header.f32_weights,
        "--reward changed the network"
    );
    let out = given("20,2");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("three values"),
        "{err}"
    );
    let out = given("20,-2,0.5");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("below 0"), "{err}");
    let out = retune("trailer");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("robot"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // steer: columns exactly index,tf, then the end state.
    std::fs::write(
        d.join("pairs.txt"),
        "0 0 0 0  2 1 0.5 0\n1 1 1 1  -1 -1 0 0\n",
    )
    .unwrap();
    let steer = |extra: &[&str], out: &Path| {
        s3f()
            .args(["steer", "--robot", "dubins"])
            .args(extra)
            .arg("--model")
            .arg(&a)
            .arg("--pairs")
            .arg(d.join("pairs.txt"))
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    };
    let res = d.join("steer.csv");
    ok(steer(&[], &res));
    let csv = std::fs::read_to_string(&res).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "index,tf,x,y,theta,v");
    assert_eq!(lines.len(), 3);
    let row: Vec<f64> = lines[1].split(',').map(|v| v.parse().unwrap()).collect();
    assert_eq!(row.len(), 6);
    assert!(row[1] > 0.0 && row[1] <= 120.0 * 0.05 + 1e-6, "{row:?}");

    // With terminal refinement every end is at least as close to its goal
    // (a toy model misses by a lot; refinement only accepts improvements).
    let refined = d.join("steer-refined.csv");
    ok(steer(&["--refine", "10"], &refined));
    let goals = [[2.0, 1.0, 0.5, 0.0], [-1.0, -1.0, 0.0, 0.0]];
    let miss = |path: &Path| -> Vec<f64> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .skip(1)
            .zip(goals)
            .map(|(l, g)| {
                let v: Vec<f64> = l.split(',').map(|v| v.parse().unwrap()).collect();
                // Weights 1, 1, 0.5, 0.5 (dubins); headings the short way.
                let dth = (v[4] - g[2] + std::f64::consts::PI)
                    .rem_euclid(2.0 * std::f64::consts::PI)
                    - std::f64::consts::PI;
                ((v[2] - g[0]).powi(2)
                    + (v[3] - g[1]).powi(2)
                    + (0.5 * dth).powi(2)
                    + (0.5 * (v[5] - g[3])).powi(2))
                .sqrt()
            })
            .collect()
    };
    for (p, r) in miss(&res).into_iter().zip(miss(&refined)) {
        assert!(r <= p + 1e-3, "refined {r} against plain {p}");
    }
    // With the policy's mirror image as a second candidate (the default),
    // every kept rollout's reward R(t) is at least the policy's own one's.
    let plain = d.join("steer-plain.csv");
    ok(steer(&["--no-symmetric"], &plain));
    let st = m.header.steer_settings();
    let starts = [[0.0f32, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0]];
    let reward = |path: &Path| -> Vec<f32> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .skip(1)
            .zip(starts.iter().zip(goals))
            .map(|(l, (a, g))| {
                let v: Vec<f32> = l.split(',').map(|v| v.parse().unwrap()).collect();
                let g = g.map(|x| x as f32);
                let robot = s3f_core::robot::Dubins::default();
                let end = [v[2], v[3], v[4], v[5]];
                let ds = s3f_core::space::distance(&robot, a, &g);
                st.reward(ds, s3f_core::space::distance(&robot, &end, &g), v[1])
            })
            .collect()
    };
    for (s, p) in reward(&res).into_iter().zip(reward(&plain)) {
        assert!(s >= p - 1e-3, "symmetric {s} against plain {p}");
    }
    // With a second model as an ensemble member, the same: every kept
    // reward (the main model's R(t)) is at least the main model's alone; a
    // member for another robot, or a corrupted one, is refused.
    let ens = d.join("steer-ensemble.csv");
    let e_arg = e.to_str().unwrap();
    ok(steer(&["--ensemble", e_arg], &ens));
    for (s, p) in reward(&ens).into_iter().zip(reward(&res)) {
        assert!(s >= p - 1e-3, "ensemble {s} against one model {p}");
    }
    let trailer = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/trailer.s3f");
    let bad = steer(&["--ensemble", trailer], &d.join("never.csv"));
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("is for trailer"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    let mut corrupt = std::fs::read(&e).unwrap();
    let k = corrupt.len() / 2;
    corrupt[k] ^= 0x55;
    std::fs::write(d.join("corrupt.s3f"), corrupt).unwrap();
    let bad = steer(
        &["--ensemble", d.join("corrupt.s3f").to_str().unwrap()],
        &d.join("never.csv"),
    );
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("corrupt"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    let bad = steer(
        &["--refine", "3", "--refine-tolerance", "0"],
        &d.join("never.csv"),
    );
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("--refine-tolerance"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );

    // eval-steer: per-query CSV, summary, both plots; resumes its NLP cache.
    let ev = d.join("eval");
    let run = || {
        s3f()
            .args(["eval-steer", "--robot", "dubins", "--model"])
            .arg(&a)
            .args(["--queries", "3", "--seed", "77", "--threads", "2", "--out"])
            .arg(&ev)
            .output()
            .unwrap()
    };
    let stdout = ok(run());
    assert!(
        stdout.contains("fixed point:") && stdout.contains("faster"),
        "{stdout}"
    );
    let q = std::fs::read_to_string(ev.join("a.csv")).unwrap();
    assert!(q.starts_with("index,d_s,d_f,s3f_cost,nlp_cost,"), "{q}");
    assert_eq!(q.lines().count(), 4);
    for f in ["summary.csv", "dist_cdf.svg", "cost_cdf.svg"] {
        assert!(ev.join(f).exists(), "{f}");
    }
    let cache = std::fs::read_to_string(ev.join("dubins-nlp-seed77.csv")).unwrap();
    ok(run());
    assert_eq!(
        cache,
        std::fs::read_to_string(ev.join("dubins-nlp-seed77.csv")).unwrap(),
        "the second run must reuse the references"
    );
    // --references: another folder's cache, reused as it is.
    let ev2 = d.join("eval2");
    ok(s3f()
        .args(["eval-steer", "--robot", "dubins", "--model"])
        .arg(&a)
        .args(["--queries", "3", "--seed", "77", "--out"])
        .arg(&ev2)
        .arg("--references")
        .arg(&ev)
        .output()
        .unwrap());
    assert!(ev2.join("summary.csv").exists());
    assert!(!ev2.join("dubins-nlp-seed77.csv").exists());
    assert_eq!(
        cache,
        std::fs::read_to_string(ev.join("dubins-nlp-seed77.csv")).unwrap()
    );
}

#[test]
fn bad_models_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("pairs.txt"), "0 0 0 0  2 1 0.5 0\n").unwrap();
    let steer = |model: &Path| {
        let out = s3f()
            .args(["steer", "--robot", "dubins", "--model"])
            .arg(model)
            .arg("--pairs")
            .arg(d.join("pairs.txt"))
            .arg("--out")
            .arg(d.join("o.csv"))
            .output()
            .unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    std::fs::write(d.join("junk.s3f"), b"not a model at all").unwrap();
    assert!(steer(&d.join("junk.s3f")).contains("bad magic"));
    assert!(steer(&d.join("missing.s3f")).contains("cannot read model"));
    // A real blob, one byte flipped: corrupted.
    let net = host_tools::train::net::Net::new(&[6, 8, 2], 1);
    let info = host_tools::train::export::BlobInfo {
        robot: "dubins",
        encoding: 1,
        mean: &[0.0; 6],
        scale: &[1.0; 6],
        tau: 0.05,
        substeps: 2,
        steer: s3f_core::steer::SteerSettings::default(),
        weight_bits: s3f_core::mlp::WeightBits::I8,
    };
    let mut b = host_tools::train::export::blob(&net, &info).unwrap();
    std::fs::write(d.join("good.s3f"), &b).unwrap();
    let out = s3f()
        .args(["steer", "--robot", "trailer", "--model"])
        .arg(d.join("good.s3f"))
        .arg("--pairs")
        .arg(d.join("pairs.txt"))
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("another robot"));
    let n = b.len();
    b[n / 2] ^= 0x40;
    std::fs::write(d.join("bad.s3f"), &b).unwrap();
    assert!(steer(&d.join("bad.s3f")).contains("corrupted"));
    b.truncate(n / 3);
    std::fs::write(d.join("short.s3f"), &b).unwrap();
    assert!(steer(&d.join("short.s3f")).contains("truncated"));
}
