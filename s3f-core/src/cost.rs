//! The learned cost-to-go T̂(x_a, x_b): the estimated minimum time of a
//! trajectory from `x_a` to `x_b`, the paper's measure of "near" for
//! NearTo and NearFrom (S3F defines a vertex as near a sample when the
//! optimal trajectory between them is short in time, not in distance).
//!
//! The network ([`crate::model::CostNet`], shipped in the model blob)
//! reads the policy's input encoding ([`crate::policy::encode_as`]) and
//! has two outputs: the normalised log of the time, and the logit of
//! "unreachable" (the steering cannot connect the two states). Two
//! outputs rather than one large time for unreachable pairs: a
//! regression toward an arbitrary large constant would pull the nearby
//! reachable estimates up, while a separate logit leaves the time head
//! fitting only times that exist. Inference is allocation-free, in f32 or
//! in fixed point (Q12).

use crate::mlp::{from_q12, to_q12, MAX_INPUTS};
use crate::model::{CostNet, COST_OUTPUTS};
use crate::policy::encode_as;
use crate::robot::Dynamics;
use crate::Real;

/// One estimate of the network.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// Estimated minimum time, seconds (clamped into `(0, max_time]`),
    /// whatever the unreachable output says.
    pub time: Real,
    /// The logit of "unreachable" (above 0: more likely than not).
    pub unreachable_logit: Real,
}

impl Estimate {
    /// What a planner ranks by: the time, or `Real::INFINITY` when the
    /// network calls the pair unreachable.
    pub fn time_or_infinity(&self) -> Real {
        if self.unreachable_logit > 0.0 {
            Real::INFINITY
        } else {
            self.time
        }
    }
}

/// The network's estimate from `x` to `goal` for robot `D`, in fixed point
/// if `fixed_point` or if the blob has no f32 cost network. `None` when
/// the encoding does not fit the robot or a state is not finite.
pub fn estimate<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    net: &CostNet<'_>,
    x: &[Real; NX],
    goal: &[Real; NX],
    fixed_point: bool,
) -> Option<Estimate> {
    if x.iter().chain(goal).any(|v| !v.is_finite()) {
        return None;
    }
    let h = &net.header;
    let mut raw = [0.0; MAX_INPUTS];
    let n = encode_as::<D, NX, NU>(h.encoding, x, goal, &mut raw);
    if n == 0 || n != net.mlp_q.inputs() || n > h.input_mean.len() {
        return None;
    }
    let mut inp = [0.0; MAX_INPUTS];
    for i in 0..n {
        inp[i] = (raw[i] - h.input_mean[i]) * h.input_scale[i];
    }
    let mut y = [0.0; COST_OUTPUTS];
    match (&net.mlp, fixed_point) {
        (Some(m), false) => m.forward(&inp[..n], &mut y).ok()?,
        _ => {
            let mut q = [0i16; MAX_INPUTS];
            for i in 0..n {
                q[i] = to_q12(inp[i]);
            }
            let mut out = [0i16; COST_OUTPUTS];
            net.mlp_q.forward(&q[..n], &mut out).ok()?;
            for k in 0..COST_OUTPUTS {
                y[k] = from_q12(out[k]);
            }
        }
    }
    // Clamped before exp: a pathological blob must not overflow to inf
    // (which would read as "unreachable").
    let ln_t = (h.log_time_mean + h.log_time_scale * y[0]).clamp(-30.0, 30.0);
    let time = libm::expf(ln_t).min(h.max_time);
    Some(Estimate {
        time,
        unreachable_logit: y[1],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mlp::{Dense, DenseQ, WeightBits};
    use crate::model::{encode_with, load, CostHeader, ModelHeader};
    use crate::robot::Dubins;
    use std::vec;
    use std::vec::Vec;

    /// A dubins blob whose cost network is 6 -> 4 -> 2 with zero weights
    /// and output biases (b0, b1): every estimate is exp(m + s b0).
    fn blob(b0: f32, b1: f32, with_f32: bool) -> Vec<u8> {
        let pol_f = vec![0u8; Dense::byte_len(6, 4) + Dense::byte_len(4, 2)];
        let pol_q = vec![
            0u8;
            DenseQ::byte_len(6, 4, WeightBits::I8)
                + DenseQ::byte_len(4, 2, WeightBits::I8)
        ];
        let mut cf = vec![0u8; Dense::byte_len(6, 4) + Dense::byte_len(4, 2)];
        let n = cf.len();
        cf[n - 8..n - 4].copy_from_slice(&b0.to_le_bytes());
        cf[n - 4..].copy_from_slice(&b1.to_le_bytes());
        let mut cq = vec![
            0u8;
            DenseQ::byte_len(6, 4, WeightBits::I8)
                + DenseQ::byte_len(4, 2, WeightBits::I8)
        ];
        let n = cq.len();
        let q = |v: f32| ((v * 4096.0).round() as i32).to_le_bytes();
        cq[n - 8..n - 4].copy_from_slice(&q(b0));
        cq[n - 4..].copy_from_slice(&q(b1));
        let h = ModelHeader {
            robot: "dubins",
            widths: heapless::Vec::from_slice(&[6, 4, 2]).unwrap(),
            encoding: 1,
            input_mean: heapless::Vec::from_slice(&[0.0; 6]).unwrap(),
            input_scale: heapless::Vec::from_slice(&[1.0; 6]).unwrap(),
            tau: 0.05,
            substeps: 2,
            steps: 64,
            alpha: 10.0,
            beta: 5.0,
            mu: 0.2,
            q_bits: 8,
            align: &[],
            f32_weights: &pol_f,
            q_weights: &pol_q,
        };
        let c = CostHeader {
            widths: heapless::Vec::from_slice(&[6, 4, 2]).unwrap(),
            encoding: 1,
            input_mean: heapless::Vec::from_slice(&[0.0; 6]).unwrap(),
            input_scale: heapless::Vec::from_slice(&[1.0; 6]).unwrap(),
            log_time_mean: 1.0,
            log_time_scale: 0.5,
            max_time: 8.0,
            q_bits: 8,
            align: &[],
            f32_weights: if with_f32 { &cf } else { &[] },
            q_weights: &cq,
        };
        let mut buf = vec![0u8; 8192];
        let n = encode_with(&h, Some(&c), &mut buf).unwrap();
        buf.truncate(n);
        buf
    }

    #[test]
    fn both_arithmetics_decode_the_time_and_the_logit() {
        let x = [0.0, 0.0, 0.0, 1.0];
        let g = [1.0, 2.0, 0.5, 0.0];
        for with_f32 in [true, false] {
            let b = blob(0.8, -1.5, with_f32);
            let m = load(&b, "dubins", 6, 2).unwrap();
            let net = m.cost.as_ref().unwrap();
            assert_eq!(net.mlp.is_some(), with_f32);
            let want = libm::expf(1.0 + 0.5 * 0.8);
            for fixed in [false, true] {
                let e = estimate::<Dubins, 4, 2>(net, &x, &g, fixed).unwrap();
                assert!((e.time - want).abs() < 1e-2 * want, "{e:?} vs {want}");
                assert!((e.unreachable_logit + 1.5).abs() < 1e-3);
                assert_eq!(e.time_or_infinity(), e.time);
            }
            assert_eq!(
                estimate::<Dubins, 4, 2>(net, &[f32::NAN; 4], &g, false),
                None
            );
        }
        // Unreachable, and a time beyond the bound clamped to it.
        let b = blob(7.0, 2.0, true);
        let m = load(&b, "dubins", 6, 2).unwrap();
        let e = estimate::<Dubins, 4, 2>(m.cost.as_ref().unwrap(), &x, &g, false).unwrap();
        assert_eq!(e.time, 8.0);
        assert_eq!(e.time_or_infinity(), Real::INFINITY);
    }

    #[test]
    fn policy_steer_estimates_only_with_a_cost_network() {
        use crate::edge::Steer;
        use crate::model::Model;
        use crate::policy::MlpPolicy;
        use crate::steer::{PolicySteer, SteerSettings};
        let (x, g) = ([0.0, 0.0, 0.0, 1.0], [1.0, 2.0, 0.5, 0.0]);
        let d = Dubins::default();
        let want = libm::expf(1.0 + 0.5 * 0.8);
        let b = blob(0.8, -1.5, true);
        let m = load(&b, "dubins", 6, 2).unwrap();
        let none = Model {
            cost: None,
            ..m.clone()
        };
        let far = blob(0.8, 3.0, true);
        let far = load(&far, "dubins", 6, 2).unwrap();
        for fixed in [false, true] {
            let steer = |m| {
                let p = MlpPolicy::new(d, m, fixed).unwrap();
                let prop = m.header.propagator();
                std::boxed::Box::new(
                    PolicySteer::new(d, p, prop, SteerSettings::default()).unwrap(),
                )
            };
            let t = steer(&m).time_to(&x, &g).unwrap();
            assert!((t - want).abs() < 1e-2 * want, "{t} vs {want}");
            assert_eq!(steer(&none).time_to(&x, &g), None);
            assert_eq!(steer(&far).time_to(&x, &g), Some(Real::INFINITY));
            // An ensemble takes the smallest estimate of its members.
            let mut both = steer(&far);
            both.add_other(MlpPolicy::new(d, &m, fixed).unwrap())
                .unwrap();
            assert_eq!(both.time_to(&x, &g), Some(t));
        }
    }
}
