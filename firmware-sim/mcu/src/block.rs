//! The run's disturbance: an obstacle that appears on the plan ahead, as
//! perception would report it through a map update.
//!
//! Where: the first point of the plan ahead at least `RANGE` from the
//! robot and a metre from the goal; a disc of 0.35 m of cells there,
//! sparing the cells within a metre of the robot and 0.6 m of the goal,
//! and only if the robot's cell still reaches the goal's through free
//! cells (with a cell of margin where there was one before): the host's
//! mission tests' rule, and one more condition: the robot must be able to
//! stop short of it (`fair`, checked by the caller on the map with the
//! disc: the firmware's reaction delay, then its brake law, by the model).
//! Why: a real robot cannot avoid an obstacle that appears inside its
//! stopping distance, and a mission that passes or fails by where the
//! planner's work lands between ticks proves nothing (measured on
//! 2026-12-22: with a placement by the disc's centre or its nearest cell
//! beyond a braking distance, the car and the quadrotor touched it, fault
//! 0x40, in some builds and not in others).

use s3f_core::map::{cells_connected, MapRef, FULL};
use s3f_core::Real;

/// Cells of the grid.
pub const CELLS: usize = 900;

/// Metres ahead the obstacle appears at least.
pub const RANGE: Real = 2.0;

/// Put the disc at `at` into `cells` (a copy of `map`'s), if the robot's
/// cell still reaches the goal's and `fair` accepts the map with it;
/// whether it was put.
pub fn block(
    map: &MapRef<'_>,
    cells: &mut [u8; CELLS],
    at: (Real, Real),
    robot: (Real, Real),
    goal: (Real, Real),
    fair: impl FnOnce(&MapRef<'_>) -> bool,
) -> bool {
    let near = |c: usize, r: usize, p: (Real, Real), d: Real| {
        let (x0, y0, x1, y1) = map.cell_rect(c, r);
        let dx = (x0 - p.0).max(0.0).max(p.0 - x1);
        let dy = (y0 - p.1).max(0.0).max(p.1 - y1);
        dx * dx + dy * dy < d * d
    };
    let w = map.width();
    let mut trial = *cells;
    let mut put = 0;
    for r in 0..w {
        for c in 0..w {
            if near(c, r, at, 0.35) && !near(c, r, robot, 1.0) && !near(c, r, goal, 0.6) {
                trial[r * w + c] = FULL;
                put += 1;
            }
        }
    }
    let cell = |p: (Real, Real)| {
        let (c, r) = map.cell_of(p.0, p.1);
        (c.max(0) as usize, r.max(0) as usize)
    };
    let (a, b) = (cell(robot), cell(goal));
    let connected =
        |m: &MapRef<'_>, inflate| cells_connected::<CELLS>(m, a, b, inflate) == Ok(true);
    let inflate = if connected(map, 1) { 1 } else { 0 };
    let Ok(t) = MapRef::new(w, &trial) else {
        return false;
    };
    if put == 0 || !connected(&t, inflate) || !fair(&t) {
        return false;
    }
    *cells = trial;
    true
}
