//! Speed on the chip, in instructions (under QEMU's `-icount shift=0`;
//! see [`crate::measure`]): a policy forward pass, a steering call, and the
//! f32 transcendentals: `libm`'s, `micromath`'s approximations, and the
//! single-precision sine and cosine s3f-core's f32 paths call
//! (`s3f_core::trig`); and a policy step's parts.

use crate::measure::now;
use core::hint::black_box;
use cortex_m_semihosting::hprintln;
use micromath::F32Ext;
use s3f_core::edge::{Controls, Steer};
use s3f_core::mlp::MlpQ;

/// Instructions of `f` run `n` times, per run.
fn per_run(ipt: u64, n: u32, mut f: impl FnMut(u32)) -> u64 {
    let t0 = now();
    for i in 0..n {
        f(i);
    }
    (now() - t0) * ipt / 1000 / n as u64
}

/// Instructions per forward pass of the fixed-point network.
pub fn forward_pass(ipt: u64, net: &MlpQ<'_>) -> u64 {
    let mut buf = [0i16; s3f_core::mlp::MAX_INPUTS];
    let x = &mut buf[..net.inputs().min(s3f_core::mlp::MAX_INPUTS)];
    let mut y = [0i16; 8];
    let y = &mut y[..net.outputs().min(8)];
    per_run(ipt, 20, |i| {
        for (k, v) in x.iter_mut().enumerate() {
            *v = ((i as i32 * 37 + k as i32 * 911) % 8192 - 4096) as i16;
        }
        let _ = net.forward(black_box(x), y);
        black_box(&y);
    })
}

/// Instructions per forward pass of a fixed-point network of three layers
/// of the given widths with seeded random int16 weights (sums within i32,
/// as a trained blob's), its layers one byte off a word as the car's
/// blob's are: what a pass of another width costs before a model of it
/// exists. `None` when the layers do not fit `buf`.
#[cfg(not(any(feature = "trailer", feature = "quadrotor")))]
pub fn forward_pass_random(ipt: u64, widths: [usize; 4], buf: &mut [u8]) -> Option<u64> {
    use s3f_core::mlp::{DenseQ, WeightBits};
    let mut seed = 0x2545_f491u32;
    let mut spans = [(0usize, 0usize); 3];
    let mut at = 1;
    for (k, span) in spans.iter_mut().enumerate() {
        let (n_in, n_out) = (widths[k], widths[k + 1]);
        let len = DenseQ::byte_len(n_in, n_out, WeightBits::I16);
        let bytes = buf.get_mut(at..at + len)?;
        let (q, rest) = bytes.split_at_mut(2 * n_in * n_out);
        for pair in q.chunks_exact_mut(2) {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            let v = (seed % 16001) as i16 - 8000;
            pair.copy_from_slice(&v.to_le_bytes());
        }
        // Multipliers scaling a sum of n_in products of 8000 * 4096 to
        // about one in Q12; biases 0.
        let (m, b) = rest.split_at_mut(4 * n_out);
        let mult = (1i32 << 24) / (8000 * n_in as i32).max(1);
        for c in m.chunks_exact_mut(4) {
            c.copy_from_slice(&mult.to_le_bytes());
        }
        b.fill(0);
        *span = (at, len);
        at += len;
    }
    let layer = |k: usize| {
        let (a, len) = spans[k];
        DenseQ::new(widths[k], widths[k + 1], WeightBits::I16, &buf[a..a + len]).ok()
    };
    let layers = [layer(0)?, layer(1)?, layer(2)?];
    let net = MlpQ::new(&layers).ok()?;
    Some(forward_pass(ipt, &net))
}

/// Instructions per steering call from `from` toward each of `targets`,
/// and the control steps each call returned on average.
pub fn steer_calls<S: Steer<NX, NU>, const NX: usize, const NU: usize>(
    ipt: u64,
    steer: &mut S,
    from: &[f32; NX],
    targets: &[[f32; NX]],
    out: &mut Controls<NU>,
) -> (u64, u32) {
    let mut steps = 0u32;
    let n = targets.len() as u32;
    let per = per_run(ipt, n, |i| {
        out.clear();
        steer.steer(from, &targets[i as usize], out);
        steps += out.iter().map(|s| s.steps as u32).sum::<u32>();
    });
    (per, steps / n.max(1))
}

/// Instructions of one steering call from `from` toward `to`, the control
/// steps it returned, and how far from `to` they end (the state metric;
/// infinite when the call returned nothing).
#[cfg(not(any(feature = "trailer", feature = "quadrotor")))]
pub fn steer_one<S, D, const NX: usize, const NU: usize>(
    ipt: u64,
    steer: &mut S,
    robot: &D,
    prop: &s3f_core::integrate::Propagator,
    from: &[f32; NX],
    to: &[f32; NX],
    out: &mut Controls<NU>,
) -> (u64, u32, f32)
where
    S: Steer<NX, NU>,
    D: s3f_core::robot::Dynamics<NX, NU>,
{
    out.clear();
    let t0 = now();
    let ok = steer.steer(from, to, out);
    let per = (now() - t0) * ipt / 1000;
    let mut x = *from;
    for s in out.iter() {
        x = prop.propagate(robot, &x, &s.u, s.steps as u32);
        s3f_core::space::normalize::<D, NX, NU>(&mut x);
    }
    let steps = out.iter().map(|s| s.steps as u32).sum();
    let d = if ok {
        s3f_core::space::distance(robot, &x, to)
    } else {
        f32::INFINITY
    };
    (per, steps, d)
}

/// libm against micromath: instructions per call of tanh, sin, cos, atan2.
pub fn transcendentals(ipt: u64) {
    const N: u32 = 200;
    let arg = |i: u32| black_box(i as f32 * 0.0137 - 1.3);
    let rows: [(&str, u64, u64); 4] = [
        (
            "tanh",
            per_run(ipt, N, |i| {
                black_box(libm::tanhf(arg(i)));
            }),
            per_run(ipt, N, |i| {
                // micromath has no tanh: through its exp, as tanh x = 1 - 2 / (e^2x + 1).
                black_box(1.0 - 2.0 / ((2.0 * arg(i)).exp() + 1.0));
            }),
        ),
        (
            "sin",
            per_run(ipt, N, |i| {
                black_box(libm::sinf(arg(i)));
            }),
            per_run(ipt, N, |i| {
                black_box(arg(i).sin());
            }),
        ),
        (
            "cos",
            per_run(ipt, N, |i| {
                black_box(libm::cosf(arg(i)));
            }),
            per_run(ipt, N, |i| {
                black_box(arg(i).cos());
            }),
        ),
        (
            "atan2",
            per_run(ipt, N, |i| {
                black_box(libm::atan2f(arg(i), 0.7));
            }),
            per_run(ipt, N, |i| {
                black_box(arg(i).atan2(0.7));
            }),
        ),
    ];
    for (name, l, m) in rows {
        hprintln!("speed: {} libm {} / micromath {} instructions", name, l, m);
    }
    // What s3f-core's f32 paths call: sine and cosine together, in f32.
    let both = per_run(ipt, N, |i| {
        black_box(s3f_core::trig::sin_cos(arg(i)));
    });
    let both_libm = per_run(ipt, N, |i| {
        black_box(libm::sincosf(arg(i)));
    });
    hprintln!(
        "speed: sin and cos together: s3f_core::trig::sin_cos {} / libm sincosf {} instructions",
        both,
        both_libm
    );
}

/// Where one policy step of a steering rollout spends its instructions:
/// the input encoding (frame, sines and cosines, normalisation to Q12),
/// the network (its layers' inner products, requantisation and tanh
/// apart), the squashing of the outputs (tanh), the step through the
/// bound filter (RK4), and the reward and early-stop checks. Each part is
/// run on its own, `N` times, at states along a turn toward a goal ahead.
pub fn step_parts<D: s3f_core::robot::Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    ipt: u64,
    robot: D,
    model: &s3f_core::model::Model<'_>,
    steering: &s3f_core::steer::Steering<D>,
    from: &[f32; NX],
    to: &[f32; NX],
) {
    use s3f_core::policy::{MlpPolicy, STEP_INPUTS};
    use s3f_core::steer::{bounded_step, may_improve, Policy};
    const N: u32 = 50;
    let x = |i: u32| {
        let mut x = *from;
        x[0] += i as f32 * 0.01;
        x[2] = black_box(i as f32 * 0.05 - 1.2);
        x[NX - 1] = 1.0;
        x
    };
    let h = &model.header;
    let mut policy = match MlpPolicy::new(robot, model, true) {
        Ok(p) => p,
        Err(_) => return,
    };
    // What a fixed-point policy step feeds its network.
    let encode = per_run(ipt, N, |i| {
        let mut q = [0i16; STEP_INPUTS];
        black_box(policy.inputs_q12::<NX, NU>(&black_box(x(i)), to, &mut q));
        black_box(&q);
    });
    let forward = forward_pass(ipt, &model.mlp_q);
    let (n0, n1) = (h.widths[0] as usize, h.widths[1] as usize);
    // One row of the blob's own weight width (int16 or int8).
    let int8 = h.q_bits == 8;
    let row = &h.q_weights[..2 * n1.max(n0)];
    let xs = [1234i16; 512];
    let dot = per_run(ipt, N, |i| {
        if int8 {
            black_box(s3f_core::mlp_dsp::dot_i8(black_box(&row[..n1]), &xs[..n1]));
        } else {
            black_box(s3f_core::mlp_dsp::dot_i16(black_box(row), &xs[..n1]));
        }
        black_box(i);
    });
    let tanh_q = per_run(ipt, N, |i| {
        black_box(s3f_core::mlp::tanh_q12(black_box(i as i32 * 311 - 8000)));
    });
    let squash = per_run(ipt, N, |i| {
        let y = black_box(i as f32 * 0.03 - 0.7);
        black_box([libm::tanhf(y), libm::tanhf(-y)]);
    });
    let control = per_run(ipt, N, |i| {
        black_box(policy.control(&black_box(x(i)), to));
    });
    let u = |i: u32| core::array::from_fn::<f32, NU, _>(|k| (i as f32 * 0.02 + k as f32) % 1.0);
    let step = per_run(ipt, N, |i| {
        black_box(bounded_step(&robot, &steering.prop, &black_box(x(i)), u(i)));
    });
    let ds = s3f_core::space::distance(&robot, from, to);
    let checks = per_run(ipt, N, |i| {
        let y = black_box(x(i));
        let d = s3f_core::space::distance(&robot, &y, to);
        let r = steering.settings.reward(ds, d, 0.05 * i as f32);
        black_box(may_improve(
            &robot,
            &steering.settings,
            steering.prop.tau,
            &y,
            to,
            ds,
            i as usize,
            r - 1.0,
        ));
    });
    hprintln!(
        "speed: policy step parts, instructions: encoding {} | forward pass {} (one {}-input row {}, tanh_q12 {}) | squash {} | policy control in all {} | bounded RK4 step {} | reward and early-stop check {}",
        encode,
        forward,
        n1,
        dot,
        tanh_q,
        squash,
        control,
        step,
        checks
    );
}
