//! Speed on the chip, in instructions (under QEMU's `-icount shift=0`;
//! see [`crate::measure`]): a policy forward pass, a steering call, and the
//! f32 transcendentals the policy's encoding and squashing use, from `libm`
//! (what s3f-core calls) and from `micromath`'s approximations.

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
}
