//! Training checkpoints: the epoch, the network, Adam's moments and the
//! best epoch so far, behind a magic, the run's fingerprint (settings and
//! data) and a CRC32, written atomically, so a killed run resumes where it
//! stopped and never from another run's state.

use super::net::{Adam, Net};
use anyhow::{ensure, Context, Result};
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

struct Cur<'a>(&'a [u8], usize);
impl Cur<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        let s = self
            .0
            .get(self.1..self.1 + n)
            .context("checkpoint is truncated")?;
        self.1 += n;
        Ok(s)
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into()?))
    }
    fn vecs(&mut self) -> Result<Vec<Vec<f32>>> {
        let n = self.u64()? as usize;
        ensure!(n < 64, "checkpoint is malformed");
        (0..n)
            .map(|_| {
                let m = self.u64()? as usize;
                let b = self.take(4 * m)?;
                Ok(b.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect())
            })
            .collect()
    }
}

/// Write `c` to `path` under the run's fingerprint `fp`, atomically.
pub(super) fn save_checkpoint(path: &Path, fp: &str, c: &Checkpoint) -> Result<()> {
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
    // Write then rename: a kill mid-write leaves the previous checkpoint.
    let tmp = path.with_extension("ckpt.tmp");
    std::fs::write(&tmp, &b)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Read the checkpoint at `path`; refuses one of another fingerprint or
/// network size, or damaged.
pub(super) fn load_checkpoint(path: &Path, fp: &str, widths: &[usize]) -> Result<Checkpoint> {
    let b = std::fs::read(path)?;
    ensure!(
        b.len() > 12 && &b[..8] == CKPT_MAGIC,
        "{} is not a checkpoint",
        path.display()
    );
    let (body, crc) = b.split_at(b.len() - 4);
    ensure!(
        crc32fast::hash(body).to_le_bytes() == crc,
        "{} is corrupted (checksum)",
        path.display()
    );
    let mut c = Cur(body, 8);
    let n = c.u64()? as usize;
    let got = std::str::from_utf8(c.take(n)?)?.to_string();
    ensure!(
        got == fp,
        "{} was written with other settings or data ({got}); remove it or match them",
        path.display()
    );
    let epoch = c.u64()? as usize;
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
    let best = match c.take(1)?[0] {
        1 => {
            let e = c.u64()? as usize;
            let k = f64::from_le_bytes(c.take(8)?.try_into()?);
            Some((e, k, mk(c.vecs()?)))
        }
        _ => None,
    };
    let ok = |p: &[Vec<f32>]| {
        p.len() + 1 == widths.len()
            && p.iter()
                .zip(widths.windows(2))
                .all(|(l, w)| l.len() == w[0] * w[1] + w[1])
    };
    ensure!(
        ok(&net.params) && ok(&adam.m) && ok(&adam.v),
        "checkpoint sizes do not match the network"
    );
    Ok(Checkpoint {
        epoch,
        net,
        adam,
        best,
    })
}
