//! Training checkpoints: the epoch, the network, Adam's moments and the
//! best epoch so far, behind a magic, the run's fingerprint (settings and
//! data) and a CRC32, written atomically, so a killed run resumes where it
//! stopped and never from another run's state.

use super::net::{Adam, Net};
use anyhow::{bail, ensure, Context, Result};
use std::path::Path;

const CKPT_MAGIC: &[u8; 8] = b"S3FCKPT1";

/// What resuming a training run needs.
pub(super) struct Checkpoint {
    /// Epochs done.
    pub(super) epoch: usize,
    /// The network after them.
    pub(super) net: Net,
    /// The optimiser's state.
    pub(super) adam: Adam,
    /// The best epoch so far: its number, validation key and network.
    pub(super) best: Option<(usize, f64, Net)>,
}

fn put_vecs(b: &mut Vec<u8>, v: &[Vec<f32>]) {
    b.extend((v.len() as u64).to_le_bytes());
    for x in v {
        b.extend((x.len() as u64).to_le_bytes());
        for f in x {
            b.extend(f.to_le_bytes());
        }
    }
}

/// A cursor over a checkpoint's bytes: every length it is given comes from
/// the file, so every offset is checked.
struct Cur<'a>(&'a [u8], usize);
impl Cur<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        let end = self.1.checked_add(n).context("checkpoint is malformed")?;
        let s = self.0.get(self.1..end).context("checkpoint is truncated")?;
        self.1 = end;
        Ok(s)
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into()?))
    }
    fn len(&mut self) -> Result<usize> {
        usize::try_from(self.u64()?).context("checkpoint is malformed")
    }
    fn vecs(&mut self) -> Result<Vec<Vec<f32>>> {
        let n = self.len()?;
        ensure!(n < 64, "checkpoint is malformed");
        (0..n)
            .map(|_| {
                let m = self.len()?;
                let b = self.take(m.checked_mul(4).context("checkpoint is malformed")?)?;
                Ok(b.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect())
            })
            .collect()
    }
}

fn encode_checkpoint(fp: &str, c: &Checkpoint) -> Vec<u8> {
    let mut b = CKPT_MAGIC.to_vec();
    b.extend((fp.len() as u64).to_le_bytes());
    b.extend(fp.as_bytes());
    b.extend((c.epoch as u64).to_le_bytes());
    put_vecs(&mut b, &c.net.params);
    put_vecs(&mut b, &c.adam.m);
    put_vecs(&mut b, &c.adam.v);
    b.extend(c.adam.t.to_le_bytes());
    match &c.best {
        Some((e, k, n)) => {
            b.push(1);
            b.extend((*e as u64).to_le_bytes());
            b.extend(k.to_le_bytes());
            put_vecs(&mut b, &n.params);
        }
        None => b.push(0),
    }
    b.extend(crc32fast::hash(&b).to_le_bytes());
    b
}

pub(super) fn save_checkpoint(path: &Path, fp: &str, c: &Checkpoint) -> Result<()> {
    // A kill or power loss mid-write leaves the previous checkpoint.
    crate::io::atomic_write(path, &encode_checkpoint(fp, c))
        .with_context(|| format!("cannot write {}", path.display()))
}

pub(super) fn load_checkpoint(
    path: &Path,
    fp: &str,
    widths: &[usize],
    epochs: usize,
) -> Result<Checkpoint> {
    let b = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    decode_checkpoint(&b, fp, widths, epochs).with_context(|| format!("{}", path.display()))
}

/// A checkpoint of the network `widths` written with fingerprint `fp` by a
/// run of `epochs` epochs.
fn decode_checkpoint(b: &[u8], fp: &str, widths: &[usize], epochs: usize) -> Result<Checkpoint> {
    ensure!(b.len() > 12 && &b[..8] == CKPT_MAGIC, "not a checkpoint");
    let (body, crc) = b.split_at(b.len() - 4);
    ensure!(
        crc32fast::hash(body).to_le_bytes() == crc,
        "corrupted (checksum)"
    );
    let mut c = Cur(body, 8);
    let n = c.len()?;
    let got = std::str::from_utf8(c.take(n)?)?.to_string();
    ensure!(
        got == fp,
        "written with other settings or data ({got}); remove it or match them"
    );
    let epoch = c.len()?;
    ensure!(
        epoch <= epochs,
        "checkpoint after epoch {epoch} of {epochs}"
    );
    let mk = |p: Vec<Vec<f32>>| Net {
        widths: widths.to_vec(),
        params: p,
    };
    let net = mk(c.vecs()?);
    let adam = Adam {
        m: c.vecs()?,
        v: c.vecs()?,
        t: c.u64()?,
    };
    // Adam's bias correction raises to the power t as an i32.
    ensure!(
        adam.t <= i32::MAX as u64,
        "checkpoint's Adam step is out of range"
    );
    let best = match c.take(1)?[0] {
        1 => {
            let e = c.len()?;
            let k = f64::from_le_bytes(c.take(8)?.try_into()?);
            ensure!(
                (1..=epoch).contains(&e) && k.is_finite(),
                "checkpoint's best epoch is malformed"
            );
            Some((e, k, mk(c.vecs()?)))
        }
        0 => None,
        f => bail!("checkpoint is malformed (best-epoch flag {f})"),
    };
    ensure!(c.1 == body.len(), "checkpoint has trailing bytes");
    let ok = |p: &[Vec<f32>]| {
        p.len() + 1 == widths.len()
            && p.iter().zip(widths.windows(2)).all(|(l, w)| {
                Some(l.len()) == w[0].checked_mul(w[1]).and_then(|n| n.checked_add(w[1]))
            })
    };
    ensure!(
        ok(&net.params)
            && ok(&adam.m)
            && ok(&adam.v)
            && best.as_ref().is_none_or(|(_, _, n)| ok(&n.params)),
        "checkpoint sizes do not match the network"
    );
    Ok(Checkpoint {
        epoch,
        net,
        adam,
        best,
    })
}

/// Hostile checkpoints: arbitrary bytes, and mutations of a real one with
/// its checksum recomputed so that they reach the decoder. Property: a typed
/// error, or a checkpoint whose sizes fit the network and whose epoch the
/// run can continue from.
#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    const WIDTHS: [usize; 3] = [6, 8, 2];
    const FP: &str = "dubins|fuzz";

    fn real(best: bool) -> Vec<u8> {
        let net = Net::new(&WIDTHS, 3);
        let mut adam = Adam::new(&net);
        adam.t = 40;
        let c = Checkpoint {
            epoch: 2,
            best: best.then(|| (1, 0.5, net.clone())),
            net,
            adam,
        };
        encode_checkpoint(FP, &c)
    }

    fn reseal(mut b: Vec<u8>) -> Vec<u8> {
        if b.len() >= 4 {
            let n = b.len() - 4;
            let crc = crc32fast::hash(&b[..n]);
            b[n..].copy_from_slice(&crc.to_le_bytes());
        }
        b
    }

    fn check(b: &[u8]) {
        if let Ok(c) = decode_checkpoint(b, FP, &WIDTHS, 5) {
            assert!(c.epoch <= 5 && c.adam.t <= i32::MAX as u64);
            for p in [&c.net.params, &c.adam.m, &c.adam.v] {
                assert_eq!(p.len(), 2);
                assert_eq!((p[0].len(), p[1].len()), (6 * 8 + 8, 8 * 2 + 2));
            }
            if let Some((e, k, n)) = &c.best {
                assert!((1..=c.epoch).contains(e) && k.is_finite());
                assert_eq!(n.params.len(), 2);
            }
        }
    }

    proptest! {
        #![proptest_config(crate::fuzz::config(512))]

        #[test]
        fn arbitrary_bytes(b in prop::collection::vec(any::<u8>(), 0..400)) {
            let mut with_magic = CKPT_MAGIC.to_vec();
            with_magic.extend(&b);
            check(&b);
            check(&reseal(with_magic));
        }

        #[test]
        fn mutated_checkpoints(
            best in any::<bool>(),
            edits in prop::collection::vec((any::<usize>(), any::<u8>(), 0u8..4), 1..5),
        ) {
            let mut b = real(best);
            prop_assert!(decode_checkpoint(&b, FP, &WIDTHS, 5).is_ok());
            for &(p, x, op) in &edits {
                // Mostly the small fields: fingerprint, epoch, lengths.
                let i = if p % 2 == 0 { p % 64.min(b.len()) } else { p % b.len() };
                match op {
                    0 => b[i] ^= x | 1,
                    1 => b[i] = x,
                    2 => { b.insert(i, x); }
                    _ => { b.remove(i); }
                }
            }
            check(&reseal(b));
        }
    }

    #[test]
    fn found_by_fuzzing() {
        // A length of 2^64 - 1 used to overflow the cursor's offset; a best
        // network of another size was never checked.
        let mut b = real(false);
        let at = 8 + 8 + FP.len() + 8; // the first vector count
        b[at..at + 8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(decode_checkpoint(&reseal(b), FP, &WIDTHS, 5).is_err());
        let mut b = real(false);
        b[at + 8..at + 16].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(decode_checkpoint(&reseal(b), FP, &WIDTHS, 5).is_err());
        let mut other = Net::new(&[6, 4, 2], 1);
        let c = Checkpoint {
            epoch: 2,
            best: Some((1, 0.5, other.clone())),
            net: Net::new(&WIDTHS, 3),
            adam: Adam::new(&Net::new(&WIDTHS, 3)),
        };
        other.widths = WIDTHS.to_vec();
        let e = decode_checkpoint(&encode_checkpoint(FP, &c), FP, &WIDTHS, 5);
        assert!(e.err().unwrap().to_string().contains("sizes do not match"));
        let e = decode_checkpoint(&real(false), FP, &WIDTHS, 1);
        assert!(e.err().unwrap().to_string().contains("after epoch 2 of 1"));
    }

    #[test]
    fn checkpoints_round_trip_through_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.s3f.ckpt");
        let c = decode_checkpoint(&real(true), FP, &WIDTHS, 5).unwrap();
        save_checkpoint(&p, FP, &c).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), real(true));
        let back = load_checkpoint(&p, FP, &WIDTHS, 5).unwrap();
        assert_eq!((back.epoch, back.adam.t), (2, 40));
        assert_eq!(back.net.params, c.net.params);
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temporary file left"
        );
    }
}
