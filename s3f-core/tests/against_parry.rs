//! The sweep's segment–box distance against parry's (dimforge/parry)
//! distance between a segment and a cuboid: never above it (any pair of
//! points parry reports bounds the distance from above) and within 1 % of
//! it; and what each costs and how far above the exact value parry lands
//! at footprint scale (printed with `--nocapture`). The planners keep the
//! closed form: parry's iterative answer can sit millimetres above the
//! true distance, a graze it would call free. See `s3f_core::collision`.

use proptest::prelude::*;
use s3f_core::collision::segment_box_dist_sq;
use std::hint::black_box;
use std::time::Instant;

fn parry_2d(a: [f32; 2], b: [f32; 2], lo: [f32; 2], hi: [f32; 2]) -> f32 {
    use parry2d::math::{Pose, Vector};
    use parry2d::shape::{Cuboid, Segment};
    let seg = Segment::new(Vector::new(a[0], a[1]), Vector::new(b[0], b[1]));
    let cub = Cuboid::new(Vector::new(0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1])));
    let at = Pose::translation(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]));
    parry2d::query::distance(&Pose::identity(), &seg, &at, &cub)
        .map(|d| d.distance)
        .unwrap_or(f32::NAN)
}

fn parry_3d(a: [f32; 3], b: [f32; 3], lo: [f32; 3], hi: [f32; 3]) -> f32 {
    use parry3d::math::{Pose, Vector};
    use parry3d::shape::{Cuboid, Segment};
    let v = |p: [f32; 3]| Vector::new(p[0], p[1], p[2]);
    let seg = Segment::new(v(a), v(b));
    let half = [0, 1, 2].map(|i| 0.5 * (hi[i] - lo[i]));
    let mid = [0, 1, 2].map(|i| 0.5 * (hi[i] + lo[i]));
    let cub = Cuboid::new(v(half));
    let at = Pose::translation(mid[0], mid[1], mid[2]);
    parry3d::query::distance(&Pose::identity(), &seg, &at, &cub)
        .map(|d| d.distance)
        .unwrap_or(f32::NAN)
}

proptest! {
    #[test]
    fn same_distance_in_2d(
        a in prop::array::uniform2(-3.0f32..3.0),
        b in prop::array::uniform2(-3.0f32..3.0),
        c in prop::array::uniform2(-2.0f32..2.0),
        e in prop::array::uniform2(0.05f32..2.0),
    ) {
        let (lo, hi) = (c, [c[0] + e[0], c[1] + e[1]]);
        let ours = segment_box_dist_sq(a, b, lo, hi).sqrt();
        let theirs = parry_2d(a, b, lo, hi);
        prop_assert!(ours <= theirs + 1e-5, "{ours} vs parry {theirs}");
        prop_assert!(theirs - ours <= 1e-2 * theirs.max(0.1), "{ours} vs parry {theirs}");
    }

    #[test]
    fn same_distance_in_3d(
        a in prop::array::uniform3(-3.0f32..3.0),
        b in prop::array::uniform3(-3.0f32..3.0),
        c in prop::array::uniform3(-2.0f32..2.0),
        e in prop::array::uniform3(0.05f32..2.0),
    ) {
        let (lo, hi) = (c, [c[0] + e[0], c[1] + e[1], c[2] + e[2]]);
        let ours = segment_box_dist_sq(a, b, lo, hi).sqrt();
        let theirs = parry_3d(a, b, lo, hi);
        prop_assert!(ours <= theirs + 1e-5, "{ours} vs parry {theirs}");
        prop_assert!(theirs - ours <= 1e-2 * theirs.max(0.1), "{ours} vs parry {theirs}");
    }
}

/// A segment's two ends.
type Seg = ([f32; 3], [f32; 3]);

/// Sub-step-sized segments (7.5 cm) near a 1/3 m cell, as the planners
/// query them: nanoseconds per query, closed form against parry.
#[test]
fn cost_per_query() {
    let mut rng = s3f_core::rng::Rng::new(3);
    let n = 20_000;
    let q: Vec<Seg> = (0..n)
        .map(|_| {
            let a = [0, 1, 2].map(|_| rng.uniform(-0.6, 0.9));
            let d = [0, 1, 2].map(|_| rng.uniform(-0.043, 0.043));
            (a, [a[0] + d[0], a[1] + d[1], a[2] + d[2]])
        })
        .collect();
    let (lo, hi) = ([0.0, 0.0, 0.0], [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0]);
    let time = |f: &dyn Fn(&Seg) -> f32| {
        let t = Instant::now();
        let mut s = 0.0;
        for _ in 0..5 {
            for e in &q {
                s += f(black_box(e));
            }
        }
        black_box(s);
        t.elapsed().as_nanos() as f64 / (5 * n) as f64
    };
    let ours2 = time(&|(a, b)| {
        segment_box_dist_sq([a[0], a[1]], [b[0], b[1]], [lo[0], lo[1]], [hi[0], hi[1]])
    });
    let parry2 =
        time(&|(a, b)| parry_2d([a[0], a[1]], [b[0], b[1]], [lo[0], lo[1]], [hi[0], hi[1]]));
    let ours3 = time(&|(a, b)| segment_box_dist_sq(*a, *b, lo, hi));
    let parry3 = time(&|(a, b)| parry_3d(*a, *b, lo, hi));
    // How far above the exact distance parry lands, at footprint scale
    // (distances of 0.1 to 0.2 m).
    let over = |f: &dyn Fn(&Seg) -> (f32, f32)| {
        q.iter()
            .map(f)
            .filter(|(o, _)| (0.1..0.2).contains(o))
            .map(|(o, p)| p - o)
            .fold(0.0f32, f32::max)
    };
    let over2 = over(&|(a, b)| {
        let (a, b) = ([a[0], a[1]], [b[0], b[1]]);
        let (lo, hi) = ([lo[0], lo[1]], [hi[0], hi[1]]);
        (
            segment_box_dist_sq(a, b, lo, hi).sqrt(),
            parry_2d(a, b, lo, hi),
        )
    });
    let over3 = over(&|(a, b)| {
        (
            segment_box_dist_sq(*a, *b, lo, hi).sqrt(),
            parry_3d(*a, *b, lo, hi),
        )
    });
    eprintln!(
        "segment-box distance, ns per query: 2D closed form {ours2:.0}, parry2d {parry2:.0}; \
         3D closed form {ours3:.0}, parry3d {parry3:.0}; at 0.1 to 0.2 m parry is above the \
         exact distance by up to {over2:.1e} m (2D), {over3:.1e} m (3D)"
    );
}
