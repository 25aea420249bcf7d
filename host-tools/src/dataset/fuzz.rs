//! Hostile dataset files: arbitrary bytes, arbitrary records under a valid
//! header, headers with arbitrary fields (checksum recomputed), and
//! mutations of valid logs. Property: a typed error, or entries that are
//! records the file was written with, in order; one damaged record costs
//! that record alone.

use super::*;
use proptest::prelude::*;

fn header() -> Header {
    Header {
        robot: "dubins".into(),
        nx: 4,
        nu: 2,
        nodes: 3,
        seed: 1,
        count: 50,
        shard: 0,
        shards: 1,
        velocity_margin: 0.0,
        region: crate::pairs::Region::Default,
    }
}

fn entry(i: u64, v: f64) -> Entry {
    if i % 4 == 3 {
        Entry::Failure {
            index: i,
            status: STATUSES[1 + (i as usize / 4) % 4],
        }
    } else {
        Entry::Optimum(Record {
            index: i,
            tf: v,
            start: vec![v; 4],
            goal: vec![-v; 4],
            x: vec![vec![v * 0.5; 4]; 3],
            u: vec![vec![v * 0.25; 2]; 3],
        })
    }
}

/// A log of `n` entries, and each record's byte range.
fn log_bytes(n: u64, v: f64) -> (Vec<u8>, Vec<std::ops::Range<usize>>) {
    let mut b = header().encode();
    let mut ranges = Vec::new();
    for i in 0..n {
        let r = encode_entry(&entry(i, v));
        ranges.push(b.len()..b.len() + r.len());
        b.extend(r);
    }
    (b, ranges)
}

/// Whether `got` is a subsequence of `all`.
fn subsequence(got: &[Entry], all: &[Entry]) -> bool {
    let mut it = all.iter();
    got.iter().all(|g| it.any(|a| a == g))
}

proptest! {
    #![proptest_config(crate::fuzz::config(512))]

    #[test]
    fn arbitrary_bytes(b in prop::collection::vec(any::<u8>(), 0..600)) {
        let mut with_magic = MAGIC.to_vec();
        with_magic.extend(&b);
        for bytes in [b, with_magic] {
            let _ = parse_log(&bytes);
        }
    }

    #[test]
    fn arbitrary_records_under_a_valid_header(
        recs in prop::collection::vec(
            (prop_oneof![Just(FAILURE_LEN as u32), Just(header().optimum_len().unwrap() as u32), any::<u32>()],
             prop::collection::vec(any::<u8>(), 0..260),
             any::<bool>()),
            0..6),
    ) {
        let mut b = header().encode();
        for (len, payload, good_crc) in recs {
            b.extend(len.to_le_bytes());
            let crc = if good_crc { crc32fast::hash(&payload) } else { 0 };
            b.extend(&payload);
            b.extend(crc.to_le_bytes());
        }
        if let Ok(log) = parse_log(&b) {
            prop_assert!(log.valid_len as usize <= b.len());
            prop_assert_eq!(log.valid_len + log.tail_bytes, b.len() as u64);
        }
    }

    #[test]
    fn headers_with_arbitrary_fields(
        robot in "[a-z]{0,12}",
        (nx, nu, nodes) in (any::<u32>(), any::<u32>(), any::<u32>()),
        (shard, shards) in (any::<u32>(), any::<u32>()),
        margin in any::<f64>(),
        sizes in 0u8..3,
        tail in prop::collection::vec(any::<u8>(), 0..300),
    ) {
        // Small sizes, so that records get decoded; degenerate ones (no
        // state or control values, any node count: a record of a few
        // bytes that once decoded into billions of empty vectors); any.
        let (nx, nu, nodes) = match sizes {
            0 => (nx % 6, nu % 4, nodes % 5),
            1 => (nx % 2, nu % 2, nodes),
            _ => (nx, nu, nodes),
        };
        let h = Header { robot, nx, nu, nodes, seed: 0, count: 9, shard, shards, velocity_margin: margin, region: Region::Default };
        let mut b = h.encode();
        b.extend(encode_entry(&Entry::Failure { index: 0, status: "infeasible" }));
        // An optimum record of the length these sizes give, if short.
        let values = (nodes as u64)
            .saturating_mul(nx as u64 + nu as u64)
            .saturating_add(2 * nx as u64);
        if values <= 512 {
            let mut p = vec![0u8; 17 + 8 * values as usize];
            p[9..17].copy_from_slice(&1.5f64.to_le_bytes());
            b.extend((p.len() as u32).to_le_bytes());
            b.extend(&p);
            b.extend(crc32fast::hash(&p).to_le_bytes());
        }
        b.extend(tail);
        if let Ok(log) = parse_log(&b) {
            prop_assert!(log.header.nx >= 1 && log.header.shard < log.header.shards);
            prop_assert!(!log.entries.is_empty());
        }
    }

    #[test]
    fn mutated_logs(
        n in 1u64..12,
        v in -100.0f64..100.0,
        edits in prop::collection::vec((any::<usize>(), any::<u8>(), 0u8..3), 1..5),
    ) {
        let (clean, _) = log_bytes(n, v);
        let all: Vec<Entry> = (0..n).map(|i| entry(i, v)).collect();
        let mut b = clean.clone();
        for &(p, x, op) in &edits {
            let i = p % b.len();
            match op {
                0 => b[i] ^= x | 1,
                1 => { b.insert(i, x); }
                _ => { b.remove(i); }
            }
        }
        if let Ok(log) = parse_log(&b) {
            prop_assert!(subsequence(&log.entries, &all), "entries that were never written");
        }
    }

    #[test]
    fn one_damaged_record_costs_that_record_alone(
        n in 2u64..12,
        v in -100.0f64..100.0,
        k in any::<usize>(),
        at in any::<usize>(),
        bit in 0u8..8,
    ) {
        let (mut b, ranges) = log_bytes(n, v);
        let k = k % n as usize;
        let r = &ranges[k];
        b[r.start + at % r.len()] ^= 1 << bit;
        let log = parse_log(&b).unwrap();
        let want: Vec<Entry> = (0..n).filter(|&i| i != k as u64).map(|i| entry(i, v)).collect();
        prop_assert_eq!(&log.entries, &want);
        if k + 1 < n as usize {
            prop_assert_eq!(log.skipped.clone(), vec![Skipped { offset: r.start as u64, bytes: r.len() as u64 }]);
            prop_assert_eq!(log.valid_len as usize, b.len());
        } else {
            // The last record damaged is a tail: --resume cuts it alone.
            prop_assert!(log.skipped.is_empty());
            prop_assert_eq!(log.valid_len as usize, r.start);
        }
    }
}
