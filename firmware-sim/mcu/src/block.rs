//! The run's disturbance: an obstacle that appears on the plan ahead, as
//! perception would report it through a map update.
//!
//! Where: the first point of the plan ahead at least `RANGE` from the
//! robot (and beyond its braking distance at 1 m/s^2 with a metre to
//! spare) and a metre from the goal; a disc of 0.35 m of cells there,
//! sparing the cells within a metre of the robot and 0.6 m of the goal,
//! and only if the robot's cell still reaches the goal's through free
//! cells (with a cell of margin where there was one before): the host's
//! mission tests' rule, and one more condition: the disc's nearest cell,
//! not only its centre, must lie beyond the braking distance with a metre
//! to spare (`min_gap`). Why: the cells within 0.35 m of the centre reach
//! up to 0.8 m toward the robot (a cell is a third of a metre), so a disc
//! placed by its centre alone could leave a car at 2 m/s no room to stop
//! (measured on 2026-12-22: the car's 2 x 64 student, at 1.99 m/s when the
//! obstacle appeared 3.07 m ahead, braked at once, 2.08 m to rest against
//! the model's 1.93 m under the plant's 2 % actuator error and process
//! noise, and touched it, fault 0x40).

use s3f_core::map::{cells_connected, MapRef, FULL};
use s3f_core::Real;

/// Cells of the grid.
pub const CELLS: usize = 900;

/// Metres ahead the obstacle appears at least.
pub const RANGE: Real = 2.0;

/// Put the disc at `at` into `cells` (a copy of `map`'s), unless one of
/// its cells lies within `min_gap` of `robot`; whether it was put.
pub fn block(
    map: &MapRef<'_>,
    cells: &mut [u8; CELLS],
    at: (Real, Real),
    robot: (Real, Real),
    goal: (Real, Real),
    min_gap: Real,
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
                if near(c, r, robot, min_gap) {
                    return false;
                }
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
    if put == 0 || !connected(&t, inflate) {
        return false;
    }
    *cells = trial;
    true
}
