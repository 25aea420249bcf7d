//! `s3f requantize` and `s3f strip`: a model blob rewritten
//! (`host_tools::train::export`), checked to load before it is written.

use crate::opts::parse_weight_bits;
use anyhow::{Context, Result};
use clap::Args;
use host_tools::robot::RobotKind;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct RequantizeArgs {
    /// Model blob to read (this format or the previous one).
    #[arg(long)]
    model: PathBuf,
    /// Bits per fixed-point weight: 8 or 16.
    #[arg(long, value_parser = parse_weight_bits)]
    bits: s3f_core::mlp::WeightBits,
    /// Blob to write (may be the same file).
    #[arg(long)]
    out: PathBuf,
}

/// `s3f requantize`: the same f32 policy with fixed-point weights of
/// another width, in the current blob format.
pub fn requantize(a: RequantizeArgs) -> Result<()> {
    let (_, out, robot) = rewrite_blob(&a.model, &a.out, "requantize", |b| {
        host_tools::train::export::requantize(b, a.bits)
    })?;
    println!(
        "wrote {} ({} bytes, {robot}, {}-bit fixed-point weights)",
        a.out.display(),
        out.len(),
        a.bits.bits()
    );
    Ok(())
}

/// Read the blob `model`, rewrite it with `f` (which also names its robot),
/// check that the result loads as that robot's model, write it to `out`
/// atomically (the old file or the new one, never a partial one);
/// returns both blobs and the robot.
fn rewrite_blob(
    model: &Path,
    out: &Path,
    what: &str,
    f: impl FnOnce(&[u8]) -> Result<(Vec<u8>, String)>,
) -> Result<(Vec<u8>, Vec<u8>, RobotKind)> {
    let blob =
        std::fs::read(model).with_context(|| format!("cannot read model {}", model.display()))?;
    let (new, robot) = f(&blob).with_context(|| format!("cannot {what} {}", model.display()))?;
    let robot: RobotKind = robot.parse().map_err(|e| anyhow::anyhow!("{e}"))?;
    host_tools::steering::check_blob(robot, &new)?;
    host_tools::io::atomic_write(out, &new)
        .with_context(|| format!("cannot write {}", out.display()))?;
    Ok((blob, new, robot))
}

#[derive(Args)]
pub struct StripArgs {
    /// Model blob to read (this format).
    #[arg(long)]
    model: PathBuf,
    /// Blob to write (may be the same file).
    #[arg(long)]
    out: PathBuf,
}

/// `s3f strip`: the blob without its f32 network, for an MCU that runs the
/// fixed-point policy only.
pub fn strip(a: StripArgs) -> Result<()> {
    let (blob, out, robot) = rewrite_blob(
        &a.model,
        &a.out,
        "strip",
        host_tools::train::export::fixed_only,
    )?;
    println!(
        "wrote {} ({} bytes of {}, {robot}, fixed point only)",
        a.out.display(),
        out.len(),
        blob.len()
    );
    Ok(())
}
