//! File formats: text maps (and BARN grids), problem files (generated or
//! on the real BARN grids), CSV output.

pub mod barn;
pub mod map;
pub mod problems;
