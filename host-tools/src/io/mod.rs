//! File formats: text maps (and BARN grids), problem files (generated or
//! on the real BARN grids), CSV output, and the crash-safe whole-file write
//! every model, checkpoint and merged dataset goes through.

pub mod atomic;
pub mod barn;
pub mod map;
pub mod problems;

pub use atomic::{atomic_write, atomic_write_new};
