//! Exact footprint collision against a [`MapRef`], and checked propagation.
//!
//! Discs are tested against every obstacle cell their bounding box touches
//! with the exact disc–rectangle test (closest point of the rectangle to the
//! centre). The quadrotor's sphere is tested against each column as a box
//! `[x0, x1] x [y0, y1] x [0, height]`. Touching (distance equal to the
//! radius) is free; overlap by any amount is a collision. The world outside
//! the grid is an obstacle.
//!
//! Trajectories are checked at the end of every RK4 sub-step of a
//! [`Propagator`]: with the default 0.05 s step in 2 sub-steps that is every
//! 0.025 s, 7.5 cm at the car's 3 m/s. Between two checked states a corner
//! can be grazed by at most `r - sqrt(r^2 - (s/2)^2)` for spacing `s` and
//! radius `r` (under 5 mm for the car): documented, not hidden.

use crate::integrate::{rk4_step, Propagator};
use crate::map::MapRef;
use crate::robot::{Dynamics, Footprint};
use crate::space::{in_bounds, normalize};
use crate::Real;

/// Whether a disc overlaps any obstacle cell (or leaves the map).
pub fn disc_collides(map: &MapRef<'_>, cx: Real, cy: Real, r: Real) -> bool {
    let (c0, r1) = map.cell_of(cx - r, cy - r);
    let (c1, r0) = map.cell_of(cx + r, cy + r);
    for row in r0..=r1 {
        for col in c0..=c1 {
            if map.occupied(col, row) && rect_dist_sq(map, col, row, cx, cy) < r * r {
                return true;
            }
        }
    }
    false
}

/// Whether a sphere overlaps any obstacle column (or leaves the map's footprint).
pub fn sphere_collides(map: &MapRef<'_>, c: [Real; 3], r: Real) -> bool {
    let (c0, r1) = map.cell_of(c[0] - r, c[1] - r);
    let (c1, r0) = map.cell_of(c[0] + r, c[1] + r);
    for row in r0..=r1 {
        for col in c0..=c1 {
            if let Some(h) = map.height(col, row) {
                let dz = if c[2] > h { c[2] - h } else { 0.0 };
                if rect_dist_sq(map, col, row, c[0], c[1]) + dz * dz < r * r {
                    return true;
                }
            }
        }
    }
    false
}

/// Squared distance from (x, y) to a cell's rectangle (cells outside the grid
/// extend the grid's lattice).
fn rect_dist_sq(map: &MapRef<'_>, col: isize, row: isize, x: Real, y: Real) -> Real {
    let s = map.cell_size();
    let x0 = crate::map::WORLD_MIN + col as Real * s;
    let y1 = crate::map::WORLD_MIN + crate::map::WORLD_SIZE - row as Real * s;
    let dx = (x0 - x).max(0.0).max(x - (x0 + s));
    let dy = ((y1 - s) - y).max(0.0).max(y - y1);
    dx * dx + dy * dy
}

/// Whether a footprint overlaps an obstacle.
pub fn footprint_collides(map: &MapRef<'_>, fp: &Footprint) -> bool {
    match *fp {
        Footprint::Discs {
            centers,
            count,
            radius,
        } => centers
            .iter()
            .take(count)
            .any(|c| disc_collides(map, c[0], c[1], radius)),
        Footprint::Sphere { center, radius } => sphere_collides(map, center, radius),
    }
}

/// A state is valid when it is within bounds and its footprint is free.
pub fn state_valid<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    map: &MapRef<'_>,
    x: &[Real; NX],
) -> bool {
    in_bounds(robot, x) && !footprint_collides(map, &robot.footprint(x))
}

/// Where a checked propagation stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Blocked {
    /// Left the state bounds at this control step (0-based).
    OutOfBounds(u32),
    /// Hit an obstacle at this control step (0-based).
    Collision(u32),
}

/// Integrate `steps` control steps of `u` from `x`, checking every sub-step;
/// returns the end state with circular angles wrapped, or where it failed.
pub fn propagate_checked<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    map: &MapRef<'_>,
    prop: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
    steps: u32,
) -> Result<[Real; NX], Blocked> {
    let h = prop.h();
    let mut s = *x;
    for step in 0..steps {
        for _ in 0..prop.substeps {
            s = rk4_step(robot, &s, u, h);
            normalize::<D, NX, NU>(&mut s);
            if !in_bounds(robot, &s) {
                return Err(Blocked::OutOfBounds(step));
            }
            if footprint_collides(map, &robot.footprint(&s)) {
                return Err(Blocked::Collision(step));
            }
        }
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{Grid, FULL};
    use crate::robot::{Dubins, Quadrotor, Trailer};
    use proptest::prelude::*;

    fn one_block() -> Grid<100> {
        // 10x10 map, 1 m cells; cell (5, 4) spans x in [0, 1], y in [0, 1].
        let mut g = Grid::<100>::new(10).unwrap();
        g.set(5, 4, FULL).unwrap();
        g
    }

    #[test]
    fn disc_rectangle_edges() {
        let g = one_block();
        let m = g.view();
        assert!(disc_collides(&m, 0.5, 0.5, 0.1), "inside");
        assert!(disc_collides(&m, -0.14, 0.5, 0.15), "side overlap");
        assert!(!disc_collides(&m, -0.16, 0.5, 0.15), "side clear");
        assert!(!disc_collides(&m, -0.15, 0.5, 0.15), "touching is free");
        // Corner at (0, 0): along the diagonal the clearance is sqrt(2) d.
        let d = 0.15 / 2f32.sqrt();
        assert!(
            disc_collides(&m, -d + 0.01, -d + 0.01, 0.15),
            "corner overlap"
        );
        assert!(
            !disc_collides(&m, -d - 0.01, -d - 0.01, 0.15),
            "corner clear"
        );
        // Bounding box touches the cell but the disc does not (corner case).
        assert!(!disc_collides(&m, -0.12, -0.12, 0.15));
        assert!(
            disc_collides(&m, -4.9, 0.0, 0.15),
            "outside the world is an obstacle"
        );
        assert!(!disc_collides(&m, -4.8, 0.0, 0.15));
    }

    #[test]
    fn sphere_against_columns() {
        let mut g = Grid::<100>::new(10).unwrap();
        g.set(5, 4, 2).unwrap(); // 1 m tall column
        let m = g.view();
        assert!(sphere_collides(&m, [0.5, 0.5, 0.5], 0.15));
        assert!(sphere_collides(&m, [0.5, 0.5, 1.1], 0.15));
        assert!(
            !sphere_collides(&m, [0.5, 0.5, 1.2], 0.15),
            "above the column"
        );
        assert!(!sphere_collides(&m, [-0.2, 0.5, 0.5], 0.15));
        g.set(5, 4, FULL).unwrap();
        assert!(sphere_collides(&g.view(), [0.5, 0.5, 4.9], 0.15));
    }

    #[test]
    fn trailer_disc_counts() {
        let g = one_block();
        let t = Trailer::default();
        // Tractor clear at x = -0.5 facing +x with the trailer behind: free.
        assert!(state_valid(&t, &g.view(), &[-0.5, 0.5, 0.0, 0.0, 0.0]));
        // Trailer swung to point -x puts its disc at x = 0.0: collides.
        assert!(!state_valid(
            &t,
            &g.view(),
            &[-0.5, 0.5, 0.0, 0.0, core::f32::consts::PI]
        ));
    }

    #[test]
    fn checked_propagation_stops_at_obstacles() {
        let g = one_block();
        let d = Dubins::default();
        let p = Propagator::default();
        let r = propagate_checked(&d, &g.view(), &p, &[-2.0, 0.5, 0.0, 2.0], &[0.0, 0.0], 20);
        // Hits x = -0.15 after 1.85 m, i.e. during step 18 (0.1 m per step).
        assert_eq!(r, Err(Blocked::Collision(18)));
        let r = propagate_checked(&d, &g.view(), &p, &[-2.0, 2.5, 0.0, 2.0], &[0.0, 0.0], 20);
        assert!(r.is_ok());
        let r = propagate_checked(&d, &g.view(), &p, &[4.0, 2.5, 0.0, 2.9], &[1.0, 0.0], 20);
        assert!(matches!(
            r,
            Err(Blocked::OutOfBounds(_)) | Err(Blocked::Collision(_))
        ));
    }

    #[test]
    fn quadrotor_sphere_validity() {
        let g = Grid::<100>::new(10).unwrap();
        let q = Quadrotor::default();
        let mut x = [0.0; 12];
        x[2] = 1.0;
        assert!(state_valid(&q, &g.view(), &x));
        x[2] = 5.5;
        assert!(!state_valid(&q, &g.view(), &x));
    }

    proptest! {
        /// Moving a disc away from a lone block never creates a collision, and
        /// the test agrees with a direct distance computation.
        #[test]
        fn disc_matches_direct_distance(x in -3.0f32..3.0, y in -3.0f32..3.0, r in 0.01f32..1.0) {
            let g = one_block();
            let dx = (0.0 - x).max(0.0).max(x - 1.0);
            let dy = (0.0 - y).max(0.0).max(y - 1.0);
            let d2 = dx * dx + dy * dy;
            prop_assume!((d2 - r * r).abs() > 1e-4);
            prop_assert_eq!(disc_collides(&g.view(), x, y, r), d2 < r * r);
        }
    }
}
