//! File formats: text maps (and BARN grids), problem files, CSV output.

pub mod map;
pub mod problems;
