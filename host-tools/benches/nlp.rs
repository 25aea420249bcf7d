//! criterion benches of one collocation solve per robot on fixed pairs
//! (default settings: multi-start, refinement and the 2N check).

use criterion::{criterion_group, criterion_main, Criterion};
use host_tools::collocation::{solve, Settings};
use s3f_core::robot::{Dubins, Quadrotor, Trailer};
use std::time::Duration;

fn solves(c: &mut Criterion) {
    let s = Settings::default();
    let mut g = c.benchmark_group("nlp_solve");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    g.bench_function("dubins_turn_and_park", |b| {
        b.iter(|| {
            solve(
                &Dubins::default(),
                &[-3.0, -2.0, 0.5, 1.0],
                &[2.0, 3.0, 2.0, 0.0],
                &s,
            )
            .unwrap()
        })
    });
    g.bench_function("trailer_offset_park", |b| {
        b.iter(|| {
            solve(
                &Trailer::default(),
                &[-2.0, 0.0, 0.0, 0.0, 0.0],
                &[1.0, 1.0, 0.5, 0.0, 0.5],
                &s,
            )
            .unwrap()
        })
    });
    let mut a = [0.0; 12];
    a[2] = 1.0;
    let mut b2 = [0.0; 12];
    b2[0] = 2.0;
    b2[1] = 1.0;
    b2[2] = 2.0;
    g.bench_function("quadrotor_hover_to_hover", |b| {
        b.iter(|| solve(&Quadrotor::default(), &a, &b2, &s).unwrap())
    });
    g.finish();
}

criterion_group!(benches, solves);
criterion_main!(benches);
