//! # host-tools
//!
//! The host (std) side of s3f: text and BARN map files, problem files,
//! planner runs with wall-clock or iteration budgets, the benchmark
//! harness, NLP solves and datasets, training and evaluation of S3F models,
//! and plots. The `s3f` binary (`src/cli/`) is a thin clap front end over
//! this crate: each command parses its arguments and calls in here.

pub mod args;
pub mod bench;
pub mod collocation;
pub mod cost;
pub mod dagger;
pub mod dataset;
pub mod dataset_gen;
pub mod distil;
pub mod eval;
#[cfg(test)]
mod fuzz;
pub mod io;
pub mod nlp;
pub mod nlp_steer;
pub mod pairs;
pub mod par;
pub mod plot;
pub mod references;
pub mod report;
pub mod robot;
pub mod run;
pub mod steering;
pub mod train;

/// Cells a host-side map may have (256 x 256).
pub const MAX_CELLS: usize = 256 * 256;
/// Host-side map storage.
pub type HostMap = s3f_core::map::Grid<MAX_CELLS>;
/// Tree capacity of host-side planner runs.
pub const HOST_CAP: usize = 60_000;
