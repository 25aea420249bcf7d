//! criterion benches of S3F onboard inference: one forward pass of the
//! policy network (f32 and fixed point) per robot, one full steer call, and
//! one steer call followed by terminal refinement.
//!
//! Uses the shipped `models/ROBOT.s3f` when present; otherwise an untrained
//! network of the paper's sizes (same cost per forward pass; a steer call
//! then runs its full n steps, the worst case).

#[path = "common/cpu_time.rs"]
mod cpu_time;

use cpu_time::CpuTime;
use criterion::measurement::Measurement;
use criterion::Criterion;
use host_tools::train::export::{blob, requantize, BlobInfo};
use host_tools::train::net::Net;
use s3f_core::mlp::{to_q12, WeightBits, MAX_INPUTS};
use s3f_core::policy::{input_len, load_model, MlpPolicy, ENCODING};
use s3f_core::robot::{Dubins, Dynamics, Frame, Quadrotor, Trailer};
use s3f_core::steer::refine::{refine_rollout, RefineSettings, RefineWork};
use s3f_core::steer::{
    rollout, rollout_ensemble_in, steer_policies, SteerScratch, SteerSettings, SteerWork, Steering,
};
use s3f_core::Real;
use std::hint::black_box;

fn model_bytes<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>() -> (Vec<u8>, &'static str) {
    let path = format!("{}/../models/{}.s3f", env!("CARGO_MANIFEST_DIR"), D::NAME);
    if let Ok(b) = std::fs::read(&path) {
        if load_model::<D, NX, NU>(&b).is_ok() {
            return (b, "shipped");
        }
    }
    let n_in = input_len::<D, NX, NU>(ENCODING).unwrap();
    // The paper's sizes: three hidden layers in space, two in the plane.
    let hidden = if matches!(D::FRAME, Some(Frame::Spatial { .. })) {
        3
    } else {
        2
    };
    let mut widths = vec![n_in];
    widths.extend(std::iter::repeat_n(256, hidden));
    widths.push(NU);
    let net = Net::new(&widths, 1);
    let info = BlobInfo {
        robot: D::NAME,
        encoding: ENCODING,
        mean: &vec![0.0; n_in],
        scale: &vec![1.0; n_in],
        tau: 0.05,
        substeps: 2,
        steer: SteerSettings::default(),
        weight_bits: WeightBits::I8,
    };
    (blob(&net, &info).unwrap(), "untrained")
}

fn robot_benches<M: Measurement, D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    c: &mut Criterion<M>,
    robot: D,
    xa: [Real; NX],
    xb: [Real; NX],
) {
    let (bytes, kind) = model_bytes::<D, NX, NU>();
    let m = load_model::<D, NX, NU>(&bytes).unwrap();
    let n = m.mlp_q.inputs();
    let x: Vec<f32> = (0..n).map(|i| ((i as f32) * 0.37).sin()).collect();
    let xq: Vec<i16> = x.iter().map(|&v| to_q12(v)).collect();
    let mut g = c.benchmark_group(format!("s3f_{}_{kind}", D::NAME));
    if let Some(mlp) = &m.mlp {
        g.bench_function("forward_f32", |b| {
            let mut out = [0.0f32; MAX_INPUTS];
            b.iter(|| mlp.forward(black_box(&x), &mut out[..NU]).unwrap())
        });
    }
    g.bench_function("forward_fixed_point", |b| {
        let mut out = [0i16; MAX_INPUTS];
        b.iter(|| m.mlp_q.forward(black_box(&xq), &mut out[..NU]).unwrap())
    });
    // Batched passes (the lockstep rollouts'): B rows at once; criterion's
    // time divided by B is the cost per row, against B = 1 above.
    for rows in [2usize, 4, 8] {
        let xb: Vec<f32> = (0..rows).flat_map(|_| x.iter().copied()).collect();
        let xbq: Vec<i16> = xb.iter().map(|&v| to_q12(v)).collect();
        if let Some(mlp) = &m.mlp {
            g.bench_function(format!("forward_f32_batch{rows}"), |b| {
                let mut out = [0.0f32; MAX_INPUTS];
                b.iter(|| {
                    mlp.forward_batch(black_box(&xb), rows, &mut out[..rows * NU])
                        .unwrap()
                })
            });
        }
        g.bench_function(format!("forward_fixed_point_batch{rows}"), |b| {
            let mut out = [0i16; MAX_INPUTS];
            b.iter(|| {
                m.mlp_q
                    .forward_batch(black_box(&xbq), rows, &mut out[..rows * NU])
                    .unwrap()
            })
        });
    }
    // The same network with the other weight width.
    let other = if m.header.q_bits == 16 {
        WeightBits::I8
    } else {
        WeightBits::I16
    };
    let (wide, _) = requantize(&bytes, other).unwrap();
    let mw = load_model::<D, NX, NU>(&wide).unwrap();
    g.bench_function(format!("forward_fixed_point_int{}", other.bits()), |b| {
        let mut out = [0i16; MAX_INPUTS];
        b.iter(|| mw.mlp_q.forward(black_box(&xq), &mut out[..NU]).unwrap())
    });
    let steering = Steering {
        robot,
        prop: m.header.propagator(),
        settings: m.header.steer_settings(),
    };
    for fixed in [false, true] {
        let name = if fixed {
            "steer_fixed_point"
        } else {
            "steer_f32"
        };
        g.bench_function(name, |b| {
            let mut p = MlpPolicy::new(robot, &m, fixed).unwrap();
            b.iter(|| rollout(&steering, &mut p, black_box(&xa), black_box(&xb)))
        });
    }
    // One steer call of the onboard code, its candidates (the policy and
    // its images) one after the other (a bare SteerWork) or in lockstep
    // (a SteerScratch's tracks, batched forward passes): the same result.
    for fixed in [false, true] {
        let arith = if fixed { "fixed_point" } else { "f32" };
        g.bench_function(format!("steer_call_{arith}_sequential"), |b| {
            let mut p = MlpPolicy::new(robot, &m, fixed).unwrap();
            let mut work = Box::new(SteerWork::<NX, NU>::new());
            b.iter(|| {
                rollout_ensemble_in(
                    &steering,
                    std::iter::once(&mut p),
                    black_box(&xa),
                    black_box(&xb),
                    &mut |_| true,
                    &mut work,
                )
                .map(|r| r.duration)
            })
        });
        g.bench_function(format!("steer_call_{arith}_lockstep"), |b| {
            let mut p = MlpPolicy::new(robot, &m, fixed).unwrap();
            let mut work = Box::new(SteerScratch::new());
            b.iter(|| {
                steer_policies(
                    &steering,
                    None,
                    std::iter::once(&mut p),
                    black_box(&xa),
                    black_box(&xb),
                    &mut |_| true,
                    &mut work,
                )
                .map(|r| r.duration)
            })
        });
    }
    // The same steer (f32) followed by terminal refinement, 10 iterations.
    g.bench_function("steer_f32_refine10", |b| {
        let mut p = MlpPolicy::new(robot, &m, false).unwrap();
        let rs = RefineSettings {
            iterations: 10,
            ..RefineSettings::default()
        };
        let mut work = Box::new(RefineWork::new());
        b.iter(|| {
            let mut r = rollout(&steering, &mut p, black_box(&xa), black_box(&xb));
            if let Some(r) = r.as_mut() {
                refine_rollout(&steering, &rs, &xa, &xb, r, &mut work);
            }
            r
        })
    });
    g.finish();
}

fn steering<M: Measurement>(c: &mut Criterion<M>) {
    robot_benches(
        c,
        Dubins::default(),
        [0.0, 0.0, 0.0, 0.0],
        [2.5, 1.0, 0.8, 0.0],
    );
    robot_benches(
        c,
        Trailer::default(),
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [2.0, 1.0, 0.5, 0.0, 0.5],
    );
    let mut a = [0.0; 12];
    a[2] = 2.0;
    let mut b = a;
    b[0] = 1.5;
    b[1] = -1.0;
    b[2] = 2.5;
    robot_benches(c, Quadrotor::default(), a, b);
}

fn main() {
    if std::env::var_os("S3F_BENCH_CPU_TIME").is_some_and(|v| v == "1") {
        let mut c = Criterion::default()
            .with_measurement(CpuTime)
            .configure_from_args();
        steering(&mut c);
        c.final_summary();
    } else {
        let mut c = Criterion::default().configure_from_args();
        steering(&mut c);
        c.final_summary();
    }
}
