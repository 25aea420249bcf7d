use super::*;

fn header() -> Header {
    Header {
        robot: "dubins".into(),
        nx: 4,
        nu: 2,
        nodes: 3,
        seed: 1,
        count: 10,
        shard: 0,
        shards: 2,
        velocity_margin: 0.0,
        region: crate::pairs::Region::Default,
    }
}

fn rec(i: u64) -> Entry {
    Entry::Optimum(Record {
        index: i,
        tf: 1.5 + i as f64,
        start: vec![0.0, 1.0, 2.0, 3.0],
        goal: vec![4.0, 5.0, 6.0, 7.0],
        x: vec![vec![0.5; 4]; 3],
        u: vec![vec![-0.5; 2]; 3],
    })
}

#[test]
fn round_trip_torn_tail_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let p = shard_path(dir.path(), 0, 2);
    let (mut w, done) = Writer::open(&p, header(), false).unwrap();
    assert!(done.is_empty());
    w.append(&rec(0)).unwrap();
    w.append(&Entry::Failure {
        index: 2,
        status: "infeasible",
    })
    .unwrap();
    w.append(&rec(4)).unwrap();
    drop(w);
    // Tear the last record as a kill -9 mid-write would.
    let len = std::fs::metadata(&p).unwrap().len();
    OpenOptions::new()
        .write(true)
        .open(&p)
        .unwrap()
        .set_len(len - 5)
        .unwrap();
    let log = read_log(&p).unwrap();
    assert_eq!(
        log.entries,
        vec![
            rec(0),
            Entry::Failure {
                index: 2,
                status: "infeasible"
            }
        ]
    );
    assert!(log.tail_bytes > 0);
    assert!(
        Writer::open(&p, header(), false).is_err(),
        "no silent overwrite"
    );
    let other = Header {
        nodes: 9,
        ..header()
    };
    assert!(Writer::open(&p, other, true).is_err(), "no mixing settings");
    let margin = Header {
        velocity_margin: 0.1,
        ..header()
    };
    assert!(
        Writer::open(&p, margin.clone(), true).is_err(),
        "no mixing velocity margins"
    );
    assert!(!header().compatible(&margin));
    let (mut w, done) = Writer::open(&p, header(), true).unwrap();
    assert_eq!(done, vec![0, 2]);
    assert_eq!(
        todo(Source::Random(RobotKind::Dubins), &header(), &done)
            .iter()
            .map(|t| t.0)
            .collect::<Vec<_>>(),
        vec![4, 6, 8]
    );
    w.append(&rec(4)).unwrap();
    drop(w);
    let log = read_log(&p).unwrap();
    assert_eq!(log.entries.len(), 3);
    assert_eq!(log.tail_bytes, 0);
}

#[test]
fn velocity_margin_is_an_optional_trailing_field() {
    let plain = header().encode();
    let (h, n) = Header::decode(&plain).unwrap();
    assert_eq!((h, n), (header(), plain.len()));
    let m = Header {
        velocity_margin: 0.1,
        ..header()
    };
    let bytes = m.encode();
    assert_eq!(bytes.len(), plain.len() + 8, "written only when non-zero");
    assert_eq!(Header::decode(&bytes).unwrap().0, m);
    let bad = Header {
        velocity_margin: 0.7,
        ..header()
    };
    assert!(
        Header::decode(&bad.encode()).is_err(),
        "margin out of range"
    );
}

#[test]
fn the_region_is_an_optional_trailing_field_and_resumes_in_kind() {
    use crate::pairs::{random_pair_in, Region};
    let plain = header().encode();
    let any = Header {
        robot: "quadrotor".into(),
        nx: 12,
        nu: 4,
        region: Region::AnyYaw,
        ..header()
    };
    let bytes = any.encode();
    // The margin (zero here) and a byte: files of the default region keep
    // their bytes.
    assert_eq!(
        bytes.len(),
        plain.len() + "quadrotor".len() - "dubins".len() + 9
    );
    assert_eq!(Header::decode(&bytes).unwrap().0, any);
    let default = Header {
        region: Region::Default,
        ..any.clone()
    };
    assert!(!any.compatible(&default), "no mixing regions");
    // A resumed run draws the rest of its pairs in its header's region.
    let t = todo(Source::Random(RobotKind::Quadrotor), &any, &[0, 2]);
    assert_eq!(t[0].0, 4);
    assert_eq!(
        t[0].1,
        random_pair_in(RobotKind::Quadrotor, Region::AnyYaw, 1, 4)
    );
    // An unknown region code is refused (checksum recomputed).
    let mut body = bytes[12..bytes.len() - 4].to_vec();
    *body.last_mut().unwrap() = 9;
    let mut bad = MAGIC.to_vec();
    put_u32(&mut bad, body.len() as u32);
    bad.extend_from_slice(&body);
    put_u32(&mut bad, crc32fast::hash(&body));
    let e = Header::decode(&bad).unwrap_err().to_string();
    assert!(e.contains("unknown region"), "{e}");
}

#[test]
fn corruption_is_detected() {
    let dir = tempfile::tempdir().unwrap();
    let p = shard_path(dir.path(), 0, 2);
    let (mut w, _) = Writer::open(&p, header(), false).unwrap();
    w.append(&rec(0)).unwrap();
    w.append(&rec(2)).unwrap();
    drop(w);
    let mut b = std::fs::read(&p).unwrap();
    let n = b.len();
    b[n - 20] ^= 0xff; // inside the second record's payload
    std::fs::write(&p, &b).unwrap();
    assert_eq!(read_log(&p).unwrap().entries, vec![rec(0)]);
    b[3] = b'X';
    std::fs::write(&p, &b).unwrap();
    assert!(read_log(&p).is_err(), "bad magic");
}

/// `n` entries, optima and failures mixed, written by a `Writer`; the
/// file's bytes and each record's byte range.
fn written(dir: &Path, n: u64) -> (PathBuf, Vec<u8>, Vec<std::ops::Range<usize>>) {
    let p = shard_path(dir, 0, 2);
    let (mut w, _) = Writer::open(&p, header(), false).unwrap();
    for i in 0..n {
        w.append(&entry(i)).unwrap();
    }
    drop(w);
    let b = std::fs::read(&p).unwrap();
    let mut at = header().encode().len();
    let ranges = (0..n)
        .map(|i| {
            let len = encode_entry(&entry(i)).len();
            at += len;
            at - len..at
        })
        .collect();
    (p, b, ranges)
}

fn entry(i: u64) -> Entry {
    if i % 3 == 2 {
        Entry::Failure {
            index: i,
            status: "infeasible",
        }
    } else {
        rec(i)
    }
}

#[test]
fn a_flipped_bit_mid_file_loses_one_record_and_resume_keeps_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let (p, clean, ranges) = written(dir.path(), 7);
    // A bit in the payload, in the length field, in the checksum: each
    // time the other six records are read, and the damage is reported.
    for (k, at) in [
        (3, ranges[3].start + 30),
        (1, ranges[1].start),
        (2, ranges[2].end - 1),
    ] {
        let mut b = clean.clone();
        b[at] ^= 0x10;
        std::fs::write(&p, &b).unwrap();
        let log = read_log(&p).unwrap();
        let want: Vec<Entry> = (0..7).filter(|&i| i != k).map(entry).collect();
        assert_eq!(log.entries, want, "flip in record {k}");
        assert_eq!(
            log.skipped,
            vec![Skipped {
                offset: ranges[k as usize].start as u64,
                bytes: ranges[k as usize].len() as u64,
            }]
        );
        assert_eq!((log.tail_bytes, log.skipped_records()), (0, 1));
        let warn = log.warning(&p).unwrap();
        assert!(
            warn.contains("skipped") && warn.contains("6 good records"),
            "{warn}"
        );
        // --resume keeps every good record, and says what it skipped.
        let (mut w, done) = Writer::open(&p, header(), true).unwrap();
        assert_eq!(done, (0..7).filter(|&i| i != k).collect::<Vec<_>>());
        assert!(w.resumed().unwrap().warning.is_some());
        assert_eq!(w.resumed().unwrap().cut_bytes, 0);
        w.append(&entry(k)).unwrap();
        drop(w);
        let log = read_log(&p).unwrap();
        let mut got: Vec<u64> = log.entries.iter().map(Entry::index).collect();
        got.sort();
        assert_eq!(got, (0..7).collect::<Vec<_>>());
        assert_eq!(
            std::fs::metadata(&p).unwrap().len() as usize,
            clean.len() + ranges[k as usize].len()
        );
    }
}

#[test]
fn a_torn_tail_is_cut_and_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let (p, clean, ranges) = written(dir.path(), 4);
    // A record cut short, as a kill mid-write leaves it.
    let cut = ranges[3].start + 7;
    std::fs::write(&p, &clean[..cut]).unwrap();
    let log = read_log(&p).unwrap();
    assert_eq!(log.entries.len(), 3);
    assert!(log.skipped.is_empty() && log.warning(&p).is_none());
    assert_eq!((log.valid_len, log.tail_bytes), (ranges[3].start as u64, 7));
    let (mut w, done) = Writer::open(&p, header(), true).unwrap();
    assert_eq!(done, vec![0, 1, 2]);
    assert_eq!(w.resumed().unwrap().cut_bytes, 7);
    w.append(&entry(3)).unwrap();
    drop(w);
    assert_eq!(
        std::fs::read(&p).unwrap(),
        clean,
        "the same bytes as an uninterrupted run"
    );
}

#[test]
fn merge_leaves_damage_out_and_reports_it() {
    let dir = tempfile::tempdir().unwrap();
    let (p, mut b, ranges) = written(&dir.path().join("a"), 5);
    b[ranges[2].start + 12] ^= 1;
    std::fs::write(&p, &b).unwrap();
    let m = merge_all(&[dir.path().join("a")], &dir.path().join("m")).unwrap();
    assert_eq!(m.entries, 4);
    assert_eq!(m.warnings.len(), 1);
    let log = read_log(&shard_path(&dir.path().join("m"), 0, 1)).unwrap();
    assert!(log.skipped.is_empty() && log.tail_bytes == 0);
    assert_eq!(
        log.entries.iter().map(Entry::index).collect::<Vec<_>>(),
        vec![0, 1, 3, 4]
    );
    // A second merge into the same place is refused, the first intact.
    assert!(merge_all(&[dir.path().join("a")], &dir.path().join("m")).is_err());
    assert_eq!(
        read_log(&shard_path(&dir.path().join("m"), 0, 1))
            .unwrap()
            .entries
            .len(),
        4
    );
    let s = stats(&dir.path().join("a")).unwrap();
    assert_eq!(
        (s.skipped_bytes, s.warnings.len()),
        (ranges[2].len() as u64, 1)
    );
}

#[test]
fn records_are_synced_at_the_interval() {
    let dir = tempfile::tempdir().unwrap();
    let p = shard_path(dir.path(), 0, 2);
    let (mut w, _) = Writer::open(&p, header(), false).unwrap();
    w.sync_every(Some(Duration::ZERO));
    let before = w.last_sync;
    w.append(&rec(0)).unwrap();
    assert!(w.last_sync > before, "synced after the record");
    w.sync_every(None);
    let at = w.last_sync;
    w.append(&rec(2)).unwrap();
    assert_eq!(w.last_sync, at, "no sync without an interval");
}

#[test]
fn a_header_with_impossible_sizes_is_refused() {
    for bad in [
        Header { nx: 0, ..header() },
        Header { nu: 0, ..header() },
        Header {
            nodes: 0,
            ..header()
        },
        Header {
            shards: 0,
            shard: 0,
            ..header()
        },
        Header {
            shard: 2,
            ..header()
        },
        Header { nx: 65, ..header() },
        // No values per node and four billion nodes: a 17-byte record
        // decoded into that many empty vectors before this was refused.
        Header {
            nx: 0,
            nu: 0,
            nodes: u32::MAX,
            ..header()
        },
    ] {
        let e = Header::decode(&bad.encode()).unwrap_err().to_string();
        assert!(e.contains("corrupt header"), "{e}");
    }
}

#[test]
fn stats_keys_pairs_by_seed_and_index() {
    // Two runs side by side (seeds 1 and 2, same indices) and the second
    // shard of run 1: 3 + 2 distinct pairs of 10 + 10 promised.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (mut a, _) = Writer::open(&shard_path(d, 0, 2), header(), false).unwrap();
    a.append(&rec(0)).unwrap();
    a.append(&rec(2)).unwrap();
    let one = Header {
        shard: 1,
        ..header()
    };
    let (mut b, _) = Writer::open(&shard_path(d, 1, 2), one, false).unwrap();
    b.append(&rec(1)).unwrap();
    let two = Header {
        seed: 2,
        shards: 1,
        ..header()
    };
    let (mut c, _) = Writer::open(&d.join("seed2.s3fd"), two, false).unwrap();
    c.append(&rec(0)).unwrap();
    c.append(&rec(2)).unwrap();
    drop((a, b, c));
    let s = stats(d).unwrap();
    assert_eq!((s.files, s.distinct, s.count, s.seeds), (3, 5, 20, 2));
    assert_eq!(s.by_status["converged"], 5);
}

#[test]
fn merge_joins_shards_and_refuses_conflicts() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (mut a, _) = Writer::open(&shard_path(&d.join("a"), 0, 2), header(), false).unwrap();
    a.append(&rec(0)).unwrap();
    a.append(&rec(2)).unwrap();
    let (mut b, _) = Writer::open(
        &shard_path(&d.join("b"), 1, 2),
        Header {
            shard: 1,
            ..header()
        },
        false,
    )
    .unwrap();
    b.append(&rec(1)).unwrap();
    b.append(&Entry::Failure {
        index: 3,
        status: "max_iterations",
    })
    .unwrap();
    drop((a, b));
    let (n, h) = merge(&[d.join("a"), d.join("b")], &d.join("m")).unwrap();
    assert_eq!((n, h.shards), (4, 1));
    let s = stats(&d.join("m")).unwrap();
    assert_eq!(s.by_status["converged"], 3);
    assert_eq!(s.by_status["max_iterations"], 1);
    let log = read_log(&shard_path(&d.join("m"), 0, 1)).unwrap();
    assert_eq!(
        log.entries.iter().map(Entry::index).collect::<Vec<_>>(),
        vec![0, 1, 2, 3]
    );
    let (mut c, _) = Writer::open(&shard_path(&d.join("c"), 0, 2), header(), false).unwrap();
    let mut bad = rec(0);
    if let Entry::Optimum(r) = &mut bad {
        r.tf = 99.0;
    }
    c.append(&bad).unwrap();
    drop(c);
    assert!(merge(&[d.join("a"), d.join("c")], &d.join("m2")).is_err());
}
