//! Exact footprint collision against a [`MapRef`], and checked propagation.
//!
//! Discs are tested against every obstacle cell their bounding box touches
//! with the exact disc–rectangle test (closest point of the rectangle to the
//! centre). The quadrotor's sphere is tested against each column as a box
//! `[x0, x1] x [y0, y1] x [0, height]`. Touching (distance equal to the
//! radius) is free; overlap by any amount is a collision. The world outside
//! the grid is an obstacle.
//!
//! # The motion between sub-steps
//!
//! Trajectories are integrated in RK4 sub-steps of a [`Propagator`] (every
//! 0.025 s by default, 7.5 cm at the car's 3 m/s), and checking only the
//! sub-step states would let a footprint cut a cell corner in between. So
//! each sub-step is checked continuously, with a bound that is proven rather
//! than sampled: if a footprint centre `c(t)` goes from `c0` to `c1` in time
//! `h` with acceleration at most `A`, then `e(t) = c(t) - lerp(c0, c1, t/h)`
//! vanishes at both ends and has `e'' = c''`, so (Green's function of the
//! second derivative on `[0, h]`) `|e(t)| <= A t (h - t) / 2 <= A h^2 / 8`.
//! The footprint therefore stays inside the capsule around the chord
//! `c0 c1` of radius `r + A h^2 / 8` (plus [`SWEEP_MARGIN`]), and that
//! capsule is tested exactly against every cell its bounding box reaches
//! ([`segment_box_dist_sq`]). Each robot supplies `A` from its dynamics and
//! the held control ([`Dynamics::footprint_accel_bound`]): at most 0.7 mm of
//! inflation for the car at 3 m/s and full curvature (the arc's own sagitta
//! is `k (v h)^2 / 8`, the same), 0.3 mm for the trailer, 1.5 mm for the
//! quadrotor near hover and 3.4 mm at full thrust, against footprints of
//! 0.15 m: a little free space is given up, and a graze is never missed.
//!
//! Why not parry's queries (`parry2d`/`parry3d`, no_std without alloc):
//! its time-of-impact and swept-shape queries move a shape along a straight
//! line or a constant-velocity rigid motion, which is not the robot's
//! motion either, so the bound above is needed whichever primitive tests the
//! capsule. For that primitive, parry's segment–cuboid distance is
//! iterative (GJK): measured 2 to 4 times slower than the closed form here,
//! and at footprint scale up to 2 mm above the true distance in 3D (0.06 mm
//! in 2D), which would call a graze free (`tests/against_parry.rs`).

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
    let (lo, hi) = cell_box(map, col, row);
    let dx = (lo[0] - x).max(0.0).max(x - hi[0]);
    let dy = (lo[1] - y).max(0.0).max(y - hi[1]);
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

/// Added to every sweep's inflation, in metres: covers the difference
/// between an RK4 sub-step's end state and the exact motion's, and f32
/// rounding. Measured against a 1 ms f64 integration over the robots'
/// sampled states and controls: under 0.5 um at the default 0.025 s
/// sub-step, 2.3 um at 0.1 s; at 0.2 s RK4's own error reaches 0.1 mm
/// (trailer) and exceeds it, so sub-steps longer than 0.1 s are covered
/// only up to the integrator's accuracy.
pub const SWEEP_MARGIN: Real = 1e-5;

/// How far, in metres, a footprint centre with acceleration at most `accel`
/// can stray from the chord between its positions `h` seconds apart, plus
/// [`SWEEP_MARGIN`]. Not finite when the inputs are not.
pub fn sweep_inflation(accel: Real, h: Real) -> Real {
    accel.abs() * h * h / 8.0 + SWEEP_MARGIN
}

/// Squared distance from the segment `a b` to the axis-aligned box
/// `[lo, hi]` (bounds may be infinite) in `N <= 3` dimensions, exact up to
/// rounding.
///
/// The squared distance from `a + t (b - a)` to the box is convex and
/// piecewise quadratic in `t`, with pieces split where a coordinate crosses
/// a face of the box; on each piece the set of violated faces is fixed, so
/// its minimum is at the piece's own vertex (clamped into the piece).
pub fn segment_box_dist_sq<const N: usize>(
    a: [Real; N],
    b: [Real; N],
    lo: [Real; N],
    hi: [Real; N],
) -> Real {
    const { assert!(N <= 3, "two breakpoints per axis must fit in `ts`") };
    let mut d = [0.0; N];
    for i in 0..N {
        d[i] = b[i] - a[i];
    }
    let at = |t: Real| {
        let mut s = 0.0;
        for i in 0..N {
            let z = a[i] + t * d[i];
            let e = (lo[i] - z).max(z - hi[i]).max(0.0);
            s += e * e;
        }
        s
    };
    // Breakpoints strictly inside (0, 1), between the two ends.
    let mut ts = [0.0 as Real; 8];
    let mut n = 1;
    for i in 0..N {
        if d[i] == 0.0 {
            continue;
        }
        for f in [lo[i], hi[i]] {
            let t = (f - a[i]) / d[i];
            if t > 0.0 && t < 1.0 {
                ts[n] = t;
                n += 1;
            }
        }
    }
    ts[n] = 1.0;
    n += 1;
    let ts = &mut ts[..n];
    // Insertion sort: at most 8 values.
    for i in 1..ts.len() {
        let mut j = i;
        while j > 0 && ts[j - 1] > ts[j] {
            ts.swap(j - 1, j);
            j -= 1;
        }
    }
    let mut best = at(0.0).min(at(1.0));
    for w in ts.windows(2) {
        let (t0, t1) = (w[0], w[1]);
        if t1 <= t0 {
            continue;
        }
        let mid = 0.5 * (t0 + t1);
        let (mut q, mut p) = (0.0, 0.0);
        for i in 0..N {
            let z = a[i] + mid * d[i];
            let f = if z < lo[i] {
                lo[i]
            } else if z > hi[i] {
                hi[i]
            } else {
                continue;
            };
            q += d[i] * d[i];
            p += (a[i] - f) * d[i];
        }
        if q > 0.0 {
            // max/min rather than clamp: no panic path.
            best = best.min(at((-p / q).max(t0).min(t1)));
        }
    }
    best
}

/// Whether the capsule of radius `r` around `a b` overlaps the box
/// `[lo, hi]`, with two cheap exact tests before the full distance: an end
/// within `r` overlaps; a box at least `r` plus half the length from the
/// midpoint cannot (every point of the segment is within half its length
/// of the midpoint).
fn capsule_hits_box<const N: usize>(
    a: [Real; N],
    b: [Real; N],
    lo: [Real; N],
    hi: [Real; N],
    r: Real,
) -> bool {
    let point = |p: [Real; N]| {
        let mut s = 0.0;
        for i in 0..N {
            let e = (lo[i] - p[i]).max(p[i] - hi[i]).max(0.0);
            s += e * e;
        }
        s
    };
    let r2 = r * r;
    if point(a) < r2 || point(b) < r2 {
        return true;
    }
    let mut mid = a;
    let mut len2 = 0.0;
    for i in 0..N {
        mid[i] = 0.5 * (a[i] + b[i]);
        len2 += (b[i] - a[i]) * (b[i] - a[i]);
    }
    let reach = r + 0.5 * libm::sqrtf(len2);
    if point(mid) >= reach * reach {
        return false;
    }
    segment_box_dist_sq(a, b, lo, hi) < r2
}

/// Whether the capsule of radius `r` around the segment `a b` overlaps any
/// obstacle cell (or leaves the map). Touching is free, as for discs.
pub fn capsule_collides(map: &MapRef<'_>, a: [Real; 2], b: [Real; 2], r: Real) -> bool {
    let Some((c0, c1, r0, r1)) = reach(map, a, b, r) else {
        return true;
    };
    for row in r0..r1 {
        for col in c0..c1 {
            if map.occupied(col, row) {
                let (lo, hi) = cell_box(map, col, row);
                if capsule_hits_box(a, b, lo, hi, r) {
                    return true;
                }
            }
        }
    }
    false
}

/// Whether the sphere of radius `r` swept along the segment `a b` overlaps
/// any obstacle column (or leaves the map's footprint).
pub fn swept_sphere_collides(map: &MapRef<'_>, a: [Real; 3], b: [Real; 3], r: Real) -> bool {
    let Some((c0, c1, r0, r1)) = reach(map, [a[0], a[1]], [b[0], b[1]], r) else {
        return true;
    };
    for row in r0..r1 {
        for col in c0..c1 {
            if let Some(h) = map.height(col, row) {
                let (lo, hi) = cell_box(map, col, row);
                let (lo, hi) = ([lo[0], lo[1], Real::NEG_INFINITY], [hi[0], hi[1], h]);
                if capsule_hits_box(a, b, lo, hi, r) {
                    return true;
                }
            }
        }
    }
    false
}

/// Whether the motion from footprint `a` to footprint `b` (the two ends of
/// one sub-step) can overlap an obstacle, each centre allowed to stray
/// `inflation` metres from its chord. Footprints of different kinds or
/// counts, and non-finite inputs, count as a collision.
pub fn sweep_collides(map: &MapRef<'_>, a: &Footprint, b: &Footprint, inflation: Real) -> bool {
    if !(inflation.is_finite() && inflation >= 0.0) {
        return true;
    }
    match (*a, *b) {
        (
            Footprint::Discs {
                centers: ca,
                count: na,
                radius,
            },
            Footprint::Discs {
                centers: cb,
                count: nb,
                radius: rb,
            },
        ) if na == nb && radius == rb => ca
            .iter()
            .zip(&cb)
            .take(na)
            .any(|(p, q)| capsule_collides(map, *p, *q, radius + inflation)),
        (
            Footprint::Sphere { center: p, radius },
            Footprint::Sphere {
                center: q,
                radius: rb,
            },
        ) if radius == rb => swept_sphere_collides(map, p, q, radius + inflation),
        _ => true,
    }
}

/// The cells (`col0..col1`, `row0..row1`, half-open) that the capsule around
/// `a b` of radius `r` can reach, all inside the grid; `None` when it
/// reaches past the grid's edge (an obstacle) or a coordinate is not finite.
fn reach(
    map: &MapRef<'_>,
    a: [Real; 2],
    b: [Real; 2],
    r: Real,
) -> Option<(isize, isize, isize, isize)> {
    let (x0, x1) = (a[0].min(b[0]) - r, a[0].max(b[0]) + r);
    let (y0, y1) = (a[1].min(b[1]) - r, a[1].max(b[1]) + r);
    let (lo, hi) = (
        crate::map::WORLD_MIN,
        crate::map::WORLD_MIN + crate::map::WORLD_SIZE,
    );
    // Written so that NaN fails every comparison and lands in `None`.
    if !(x0 >= lo && y0 >= lo && x1 <= hi && y1 <= hi) {
        return None;
    }
    // `MapRef::cell_of`'s arithmetic; the offsets are non-negative here, so
    // truncation is its floor (libm's `floorf` is software, and this runs
    // for every sub-step).
    let (s, last) = (map.cell_size(), map.width() as isize - 1);
    let cell = |offset: Real| ((offset / s) as isize).min(last);
    Some((
        cell(x0 - lo),
        cell(x1 - lo) + 1,
        cell(hi - y1),
        cell(hi - y0) + 1,
    ))
}

/// A cell's rectangle as box bounds `([x0, y0], [x1, y1])` (cells outside
/// the grid extend its lattice).
fn cell_box(map: &MapRef<'_>, col: isize, row: isize) -> ([Real; 2], [Real; 2]) {
    let s = map.cell_size();
    let x0 = crate::map::WORLD_MIN + col as Real * s;
    let y1 = crate::map::WORLD_MIN + crate::map::WORLD_SIZE - row as Real * s;
    ([x0, y1 - s], [x0 + s, y1])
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

/// Integrate `steps` control steps of `u` from `x`, checking the state at
/// the end of every sub-step against the bounds and the motion through each
/// sub-step against the obstacles (see the module doc); returns the end
/// state with circular angles wrapped, or where it failed. The start state
/// itself is the caller's to check ([`state_valid`]).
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
    let mut fp = robot.footprint(&s);
    for step in 0..steps {
        for _ in 0..prop.substeps {
            let mut next = rk4_step(robot, &s, u, h);
            normalize::<D, NX, NU>(&mut next);
            if !in_bounds(robot, &next) {
                return Err(Blocked::OutOfBounds(step));
            }
            let fp_next = robot.footprint(&next);
            let grow = sweep_inflation(robot.footprint_accel_bound(&s, &next, u), h);
            if sweep_collides(map, &fp, &fp_next, grow) {
                return Err(Blocked::Collision(step));
            }
            (s, fp) = (next, fp_next);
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

    #[test]
    fn segment_box_distances() {
        let (lo, hi) = ([0.0, 0.0], [1.0, 1.0]);
        // Crossing the box, along a face, past a corner, degenerate.
        assert_eq!(segment_box_dist_sq([-1.0, 0.5], [2.0, 0.5], lo, hi), 0.0);
        let d = segment_box_dist_sq([-1.0, -0.5], [2.0, -0.5], lo, hi);
        assert!((d - 0.25).abs() < 1e-6, "{d}");
        let d = segment_box_dist_sq([-1.0, 0.0], [0.0, -1.0], lo, hi);
        assert!((d - 0.5).abs() < 1e-6, "{d}");
        let d = segment_box_dist_sq([2.0, 3.0], [2.0, 3.0], lo, hi);
        assert!((d - 5.0).abs() < 1e-5, "{d}");
        // A column with no floor and an infinite one.
        let (lo3, hi3) = ([0.0, 0.0, Real::NEG_INFINITY], [1.0, 1.0, 2.0]);
        let d = segment_box_dist_sq([-1.0, 0.5, 3.0], [2.0, 0.5, 3.0], lo3, hi3);
        assert!((d - 1.0).abs() < 1e-6, "{d}");
        let d = segment_box_dist_sq([0.5, 2.0, -7.0], [0.5, 2.0, 9.0], lo3, hi3);
        assert!((d - 1.0).abs() < 1e-6, "{d}");
        let tall = [1.0, 1.0, Real::INFINITY];
        assert_eq!(
            segment_box_dist_sq([0.5, 0.5, 9.0], [0.6, 0.5, 9.0], lo3, tall),
            0.0
        );
    }

    #[test]
    fn sweeps_refuse_what_they_cannot_check() {
        let g = one_block();
        let m = g.view();
        let disc = Dubins::default().footprint(&[-2.0, -2.0, 0.0, 0.0]);
        let ball = Quadrotor::default().footprint(&[-2.0; 12]);
        assert!(!sweep_collides(&m, &disc, &disc, 0.0));
        assert!(sweep_collides(&m, &disc, &ball, 0.0), "kinds differ");
        assert!(sweep_collides(&m, &disc, &disc, Real::NAN));
        assert!(sweep_collides(&m, &disc, &disc, -1.0));
        assert!(capsule_collides(&m, [Real::NAN, 0.0], [0.0, 0.0], 0.1));
        // Touching the world's edge is free, past it is not.
        assert!(!capsule_collides(&m, [-4.85, 2.0], [-4.85, 3.0], 0.15));
        assert!(capsule_collides(&m, [-4.85, 2.0], [-4.86, 3.0], 0.15));
        // A sweep across the block collides though both ends are free.
        assert!(!disc_collides(&m, -0.5, 0.5, 0.15) && !disc_collides(&m, 1.5, 0.5, 0.15));
        assert!(capsule_collides(&m, [-0.5, 0.5], [1.5, 0.5], 0.15));
        assert!(swept_sphere_collides(
            &m,
            [-0.5, 0.5, 1.0],
            [1.5, 0.5, 1.0],
            0.15
        ));
    }

    proptest! {
        /// The exact segment–box distance is the minimum over the segment:
        /// never above a fine sampling of it, and within the sampling's
        /// spacing below it.
        #[test]
        fn segment_box_matches_sampling(
            a in prop::array::uniform3(-3.0f32..3.0),
            b in prop::array::uniform3(-3.0f32..3.0),
            c in prop::array::uniform3(-2.0f32..2.0),
            e in prop::array::uniform3(0.0f32..2.0),
        ) {
            let (lo, hi) = (c, [c[0] + e[0], c[1] + e[1], c[2] + e[2]]);
            let exact = libm::sqrtf(segment_box_dist_sq(a, b, lo, hi));
            let n = 4000;
            let mut sampled = Real::INFINITY;
            for i in 0..=n {
                let t = i as Real / n as Real;
                let p = [0, 1, 2].map(|k| a[k] + t * (b[k] - a[k]));
                let q = [0, 1, 2].map(|k| (lo[k] - p[k]).max(p[k] - hi[k]).max(0.0));
                sampled = sampled.min(libm::sqrtf(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]));
            }
            let len = libm::sqrtf((0..3).map(|k| (b[k] - a[k]) * (b[k] - a[k])).sum());
            prop_assert!(exact <= sampled + 1e-4, "{exact} > {sampled}");
            prop_assert!(exact >= sampled - len / n as Real - 1e-4, "{exact} << {sampled}");
        }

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
