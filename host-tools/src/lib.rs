//! # host-tools
//!
//! The host (std) side of s3f: text and BARN map files, problem files,
//! planner runs with wall-clock limits, benchmarks writing CSV, and plots.
//! The `s3f` binary (`src/main.rs`) is a thin clap front end over this crate.

pub mod args;
pub mod collocation;
pub mod dagger;
pub mod dataset;
#[cfg(test)]
mod fuzz;
pub mod io;
pub mod nlp;
pub mod nlp_steer;
pub mod pairs;
pub mod plot;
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
