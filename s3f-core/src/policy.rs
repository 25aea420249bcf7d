//! The learned policy onboard: input encoding, normalisation, the network
//! (f32 or fixed point) and the squashing of outputs into control bounds.
//!
//! Encoding 1 (invariant to where the robot is and which way it faces, so
//! the network need not learn the symmetry from data), read through the
//! robot's [`Frame`]:
//! - car-like robots: the goal's position in the robot's frame, sin and
//!   cos of the heading error, the current and goal speeds; the trailer adds
//!   sin and cos of the hitch angle (theta - alpha) now and at the goal;
//! - quadrotor: the goal's position, the current and goal velocities, all
//!   rotated by minus the current yaw; sin and cos of the yaw error; pitch,
//!   roll and rates now; pitch and roll at the goal.
//!
//! Encoding 0 ("raw", the baseline it was measured against): the state
//! then the goal, each dimension as it is except wrapped angles, which
//! become their sine and cosine.
//!
//! Outputs `y` map to controls by `u = lo + (hi - lo) (tanh(y) + 1) / 2`.

use crate::mlp::{from_q12, to_q12, MAX_BATCH, MAX_INPUTS};
use crate::model::{Model, ModelError};
use crate::robot::{sin_cos, DimKind, Dynamics, Frame};
use crate::space::wrap_angle;
use crate::steer::Policy;
use crate::{Error, Real};

/// The encoding identifier stored in model blobs for [`encode`] (the
/// default: frame-invariant).
pub const ENCODING: u8 = 1;
/// The identifier of [`encode_raw`].
pub const ENCODING_RAW: u8 = 0;

/// Inputs of every shipped robot's encodings at most (the quadrotor's raw
/// encoding has 26): a policy step's buffers hold this many when the
/// model's inputs fit, not [`MAX_INPUTS`] (clearing three 64-entry buffers
/// took a car's policy step about 300 instructions on the chip).
pub const STEP_INPUTS: usize = 32;

/// The smallest class of a policy step's buffers: the car's six inputs
/// (clearing 32-entry ones was about 50 instructions of its step).
const STEP_INPUTS_SMALL: usize = 8;

/// Inputs of [`encode`] for a robot in `frame`.
pub const fn encoded_len(frame: &Frame) -> usize {
    match frame {
        Frame::Planar { trailer: None, .. } => 6,
        Frame::Planar { .. } => 10,
        Frame::Spatial { .. } => 18,
    }
}

/// Inputs of encoding `encoding` for robot `D` (`None`: unknown encoding or
/// no encoding for this robot).
pub fn input_len<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    encoding: u8,
) -> Option<usize> {
    match encoding {
        ENCODING_RAW => {
            let wrapped = D::KINDS
                .iter()
                .filter(|k| **k == DimKind::Angle { wrap: true })
                .count();
            let n = 2 * (NX + wrapped);
            (n <= MAX_INPUTS).then_some(n)
        }
        ENCODING => D::FRAME.filter(|f| f.fits(NX)).map(|f| encoded_len(&f)),
        _ => None,
    }
}

/// Encode with the encoding named by `encoding`; returns the inputs
/// written (0 for an unknown encoding, or when the inputs do not fit
/// `out`: never for a `[Real; MAX_INPUTS]`).
pub fn encode_as<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    encoding: u8,
    x: &[Real; NX],
    g: &[Real; NX],
    out: &mut [Real],
) -> usize {
    match encoding {
        ENCODING_RAW => encode_raw::<D, NX, NU>(x, g, out),
        ENCODING => encode::<D, NX, NU>(x, g, out),
        _ => 0,
    }
}

/// Encoding 0: state then goal, wrapped angles as sine and cosine (0 when
/// the inputs do not fit `out`).
pub fn encode_raw<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    x: &[Real; NX],
    g: &[Real; NX],
    out: &mut [Real],
) -> usize {
    let Some(len) = input_len::<D, NX, NU>(ENCODING_RAW).filter(|&n| n <= out.len()) else {
        return 0;
    };
    let mut n = 0;
    for s in [x, g] {
        for (v, k) in s.iter().zip(D::KINDS) {
            if k == (DimKind::Angle { wrap: true }) {
                out[n] = libm::sinf(*v);
                out[n + 1] = libm::cosf(*v);
                n += 2;
            } else {
                out[n] = *v;
                n += 1;
            }
        }
    }
    debug_assert_eq!(n, len);
    n
}

/// Encode (state, goal) into `out` in the robot's frame ([`Dynamics::FRAME`]);
/// returns the number of inputs written (0 for a robot without a frame, or
/// when the inputs do not fit `out`).
pub fn encode<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    x: &[Real; NX],
    g: &[Real; NX],
    out: &mut [Real],
) -> usize {
    let Some(frame) = D::FRAME.filter(|f| f.fits(NX) && encoded_len(f) <= out.len()) else {
        return 0;
    };
    match frame {
        Frame::Planar {
            position: [ix, iy],
            heading,
            speed,
            trailer,
        } => {
            let (dx, dy) = (g[ix] - x[ix], g[iy] - x[iy]);
            let (s, c) = sin_cos(x[heading]);
            let e = wrap_angle(g[heading] - x[heading]);
            let (se, ce) = sin_cos(e);
            let mut v = [
                c * dx + s * dy,
                -s * dx + c * dy,
                se,
                ce,
                x[speed],
                g[speed],
                0.0,
                0.0,
                0.0,
                0.0,
            ];
            let n = if let Some(t) = trailer {
                let (h, hg) = (x[heading] - x[t], g[heading] - g[t]);
                (v[6], v[7]) = sin_cos(h);
                (v[8], v[9]) = sin_cos(hg);
                10
            } else {
                6
            };
            out[..n].copy_from_slice(&v[..n]);
            n
        }
        Frame::Spatial {
            position: [ix, iy, iz],
            velocity: [jx, jy, jz],
            yaw,
            tilt: [pitch, roll],
            rates: [rp, rr, ry],
        } => {
            let (dx, dy) = (g[ix] - x[ix], g[iy] - x[iy]);
            let (s, c) = libm::sincosf(x[yaw]);
            let rot = |a: Real, b: Real| (c * a + s * b, -s * a + c * b);
            let (px, py) = rot(dx, dy);
            let (vx, vy) = rot(x[jx], x[jy]);
            let (gx, gy) = rot(g[jx], g[jy]);
            let e = wrap_angle(g[yaw] - x[yaw]);
            let v = [
                px,
                py,
                g[iz] - x[iz],
                vx,
                vy,
                x[jz],
                gx,
                gy,
                g[jz],
                libm::sinf(e),
                libm::cosf(e),
                x[pitch],
                x[roll],
                x[rp],
                x[rr],
                x[ry],
                g[pitch],
                g[roll],
            ];
            out[..18].copy_from_slice(&v);
            18
        }
    }
}

/// Load a model blob for robot `D`: the input count follows from the blob's
/// encoding; every `model::load` check applies.
pub fn load_model<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    blob: &[u8],
) -> Result<Model<'_>, ModelError> {
    crate::model::load_with(blob, D::NAME, NU, input_len::<D, NX, NU>)
}

/// A model as a [`Policy`], in f32 or in fixed point. Build it with
/// [`MlpPolicy::new`], which checks the model fits the robot.
pub struct MlpPolicy<'m, 'a, D> {
    /// The robot (for control bounds).
    pub robot: D,
    /// The loaded model.
    pub model: &'m Model<'a>,
    /// Use the integer-only network.
    pub fixed_point: bool,
}

impl<'m, 'a, D> MlpPolicy<'m, 'a, D> {
    /// A policy over `model` for `robot`: refuses an unknown input encoding,
    /// network sizes that do not fit the robot, and f32 inference of a
    /// fixed-point-only model ([`Error::NoF32Network`]).
    pub fn new<const NX: usize, const NU: usize>(
        robot: D,
        model: &'m Model<'a>,
        fixed_point: bool,
    ) -> Result<Self, Error>
    where
        D: Dynamics<NX, NU>,
    {
        let n = input_len::<D, NX, NU>(model.header.encoding)
            .ok_or(Error::InvalidSetting("model input encoding"))?;
        if model.mlp_q.inputs() != n || model.mlp_q.outputs() != NU {
            return Err(Error::InvalidSetting("model sizes"));
        }
        if !fixed_point && model.mlp.is_none() {
            return Err(Error::NoF32Network);
        }
        Ok(Self {
            robot,
            model,
            fixed_point,
        })
    }
}

impl<D> MlpPolicy<'_, '_, D> {
    /// The network's normalised inputs for (state, goal) into `inp`,
    /// encoded there and normalised in place; returns how many (0: they do
    /// not fit `inp`).
    fn inputs<const NX: usize, const NU: usize>(
        &self,
        x: &[Real; NX],
        goal: &[Real; NX],
        inp: &mut [Real],
    ) -> usize
    where
        D: Dynamics<NX, NU>,
    {
        let h = &self.model.header;
        let n = encode_as::<D, NX, NU>(h.encoding, x, goal, inp);
        // The loader checked that the model has a mean and a scale per input.
        let norm = h.input_mean.iter().zip(&h.input_scale);
        for (v, (m, s)) in inp[..n].iter_mut().zip(norm) {
            *v = (*v - m) * s;
        }
        n
    }

    /// The fixed-point network's inputs for (state, goal): encoded,
    /// normalised and rounded to Q12 into `q`, as a fixed-point policy
    /// step feeds them to its network; returns how many (0: they do not fit
    /// `q`, or an unknown encoding).
    pub fn inputs_q12<const NX: usize, const NU: usize>(
        &self,
        x: &[Real; NX],
        goal: &[Real; NX],
        q: &mut [i16],
    ) -> usize
    where
        D: Dynamics<NX, NU>,
    {
        if q.len() <= STEP_INPUTS_SMALL {
            self.inputs_q12_in::<NX, NU, STEP_INPUTS_SMALL>(x, goal, q)
        } else if q.len() <= STEP_INPUTS {
            self.inputs_q12_in::<NX, NU, STEP_INPUTS>(x, goal, q)
        } else {
            self.inputs_q12_in::<NX, NU, MAX_INPUTS>(x, goal, q)
        }
    }

    /// [`MlpPolicy::inputs_q12`] through an f32 buffer of `W`.
    fn inputs_q12_in<const NX: usize, const NU: usize, const W: usize>(
        &self,
        x: &[Real; NX],
        goal: &[Real; NX],
        q: &mut [i16],
    ) -> usize
    where
        D: Dynamics<NX, NU>,
    {
        let mut inp = [0.0; W];
        let n = self.inputs::<NX, NU>(x, goal, &mut inp);
        if n > q.len() {
            return 0;
        }
        for (q, v) in q.iter_mut().zip(&inp[..n]) {
            *q = to_q12(*v);
        }
        n
    }

    /// The fixed-point network's outputs for (state, goal) into `y` (its
    /// inputs in `q`, which must hold them); whether the pass ran.
    fn forward_q12<const NX: usize, const NU: usize>(
        &self,
        x: &[Real; NX],
        goal: &[Real; NX],
        q: &mut [i16],
        y: &mut [Real; NU],
    ) -> bool
    where
        D: Dynamics<NX, NU>,
    {
        let n = self.inputs_q12::<NX, NU>(x, goal, q);
        let mut out = [0i16; NU];
        let r = self.model.mlp_q.forward(&q[..n], &mut out);
        for k in 0..NU {
            y[k] = from_q12(out[k]);
        }
        r.is_ok()
    }

    /// The controls of the network's outputs `y` (`ok`: the pass ran).
    fn squash<const NX: usize, const NU: usize>(&self, y: &[Real], ok: bool) -> [Real; NU]
    where
        D: Dynamics<NX, NU>,
    {
        let b = self.robot.control_bounds();
        // A model that does not fit the robot holds the middle of the
        // bounds (load() already refuses mismatched sizes).
        core::array::from_fn(|k| {
            let t = if ok { libm::tanhf(y[k]) } else { 0.0 };
            b[k].0 + (b[k].1 - b[k].0) * (t + 1.0) * 0.5
        })
    }
}

impl<D: Dynamics<NX, NU>, const NX: usize, const NU: usize> Policy<NX, NU>
    for MlpPolicy<'_, '_, D>
{
    fn control(&mut self, x: &[Real; NX], goal: &[Real; NX]) -> [Real; NU] {
        let mut y = [0.0; NU];
        let ok = if self.fixed_point {
            // Buffers of the model's size class (see STEP_INPUTS).
            if self.model.mlp_q.inputs() <= STEP_INPUTS_SMALL {
                // On a word: the network's first layer reads it in place.
                #[repr(align(4))]
                struct Words([i16; STEP_INPUTS_SMALL]);
                let mut q = Words([0; STEP_INPUTS_SMALL]);
                self.forward_q12::<NX, NU>(x, goal, &mut q.0, &mut y)
            } else if self.model.mlp_q.inputs() <= STEP_INPUTS {
                let mut q = [0i16; STEP_INPUTS];
                self.forward_q12::<NX, NU>(x, goal, &mut q, &mut y)
            } else {
                let mut q = [0i16; MAX_INPUTS];
                self.forward_q12::<NX, NU>(x, goal, &mut q, &mut y)
            }
        } else {
            let mut inp = [0.0; MAX_INPUTS];
            let n = self.inputs::<NX, NU>(x, goal, &mut inp);
            // `new` refused f32 inference without an f32 network.
            self.model
                .mlp
                .as_ref()
                .is_some_and(|m| m.forward(&inp[..n], &mut y).is_ok())
        };
        self.squash::<NX, NU>(&y, ok)
    }

    /// One batched forward pass per [`MAX_BATCH`] pairs
    /// ([`crate::mlp::Network::forward_batch`]): in f32, and in fixed point
    /// on x86_64, whose AVX2 kernel loads each weight once for every row;
    /// elsewhere fixed point one pass per pair (a chip's kernel gains
    /// nothing from sharing the weights, measured 10 to 15 % slower steer
    /// calls batched, and the batch buffers would take its stack). Each
    /// control exactly [`Policy::control`]'s.
    fn control_batch(&mut self, xs: &[[Real; NX]], goals: &[[Real; NX]], out: &mut [[Real; NU]]) {
        let rows = xs.len().min(goals.len()).min(out.len());
        let batch_fixed = cfg!(target_arch = "x86_64");
        if NU > MAX_INPUTS || (self.fixed_point && !batch_fixed) {
            // Fixed point off x86_64, or wider than the batch buffers below
            // (no robot is): one by one.
            for r in 0..rows {
                out[r] = self.control(&xs[r], &goals[r]);
            }
            return;
        }
        let mut r0 = 0;
        while r0 < rows {
            let b = (rows - r0).min(MAX_BATCH);
            let mut inp = [0.0; MAX_BATCH * MAX_INPUTS];
            let mut n = 0;
            for r in 0..b {
                let mut row = [0.0; MAX_INPUTS];
                n = self.inputs::<NX, NU>(&xs[r0 + r], &goals[r0 + r], &mut row);
                inp[r * n..(r + 1) * n].copy_from_slice(&row[..n]);
            }
            let mut y = [0.0; MAX_BATCH * MAX_INPUTS];
            let ok = if self.fixed_point {
                let mut q = [0i16; MAX_BATCH * MAX_INPUTS];
                for (q, &v) in q.iter_mut().zip(&inp[..b * n]) {
                    *q = to_q12(v);
                }
                let mut yq = [0i16; MAX_BATCH * MAX_INPUTS];
                let r = self.model.mlp_q.forward_batch(&q[..b * n], b, &mut yq);
                for (y, &v) in y.iter_mut().zip(&yq[..b * NU]) {
                    *y = from_q12(v);
                }
                r.is_ok()
            } else {
                // `new` refused f32 inference without an f32 network.
                self.model
                    .mlp
                    .as_ref()
                    .is_some_and(|m| m.forward_batch(&inp[..b * n], b, &mut y).is_ok())
            };
            for r in 0..b {
                out[r0 + r] = self.squash::<NX, NU>(&y[r * NU..(r + 1) * NU], ok);
            }
            r0 += b;
        }
    }

    /// The model's cost-to-go network, in the policy's arithmetic (`None`
    /// without one).
    fn time_to(&mut self, x: &[Real; NX], goal: &[Real; NX]) -> Option<Real> {
        let net = self.model.cost.as_ref()?;
        crate::cost::estimate::<D, NX, NU>(net, x, goal, self.fixed_point)
            .map(|e| e.time_or_infinity())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{Dubins, Quadrotor, Trailer};

    #[test]
    fn mlp_policy_maps_outputs_into_bounds_in_both_arithmetics() {
        use crate::mlp::{Dense, DenseQ, WeightBits};
        use crate::model::{encode as encode_blob, load, ModelHeader};
        use std::vec;
        use std::vec::Vec;
        // Zero weights, output bias 0.5: u = lo + (hi - lo) (tanh(0.5) + 1) / 2.
        let mut f = vec![0u8; Dense::byte_len(6, 8)];
        let mut out = vec![0u8; Dense::byte_len(8, 2)];
        let n = out.len();
        for k in 0..2 {
            out[n - 8 + 4 * k..n - 4 + 4 * k].copy_from_slice(&0.5f32.to_le_bytes());
        }
        f.extend(out);
        let mut q = vec![0u8; DenseQ::byte_len(6, 8, WeightBits::I8)];
        let mut qo = vec![0u8; DenseQ::byte_len(8, 2, WeightBits::I8)];
        let n = qo.len();
        for k in 0..2 {
            qo[n - 8 + 4 * k..n - 4 + 4 * k].copy_from_slice(&2048i32.to_le_bytes());
        }
        q.extend(qo);
        let h = ModelHeader {
            robot: "dubins",
            widths: heapless::Vec::from_slice(&[6, 8, 2]).unwrap(),
            encoding: ENCODING,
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
            f32_weights: &f,
            q_weights: &q,
        };
        let mut buf: Vec<u8> = vec![0; 8192];
        let len = encode_blob(&h, &mut buf).unwrap();
        let m = load(&buf[..len], "dubins", 6, 2).unwrap();
        let want = -1.0 + 2.0 * (libm::tanhf(0.5) + 1.0) * 0.5;
        for fixed_point in [false, true] {
            let mut p = MlpPolicy::new(Dubins::default(), &m, fixed_point).unwrap();
            let u = p.control(&[0.0, 0.0, 0.0, 1.0], &[1.0, 1.0, 0.0, 0.0]);
            for v in u {
                assert!(
                    (v - want).abs() < 2e-3,
                    "fixed {fixed_point}: {v} vs {want}"
                );
            }
        }
    }

    #[test]
    fn encodings_are_frame_invariant() {
        // The same relative situation, rotated and shifted, encodes the same.
        let mut a = [0.0; MAX_INPUTS];
        let mut b = [0.0; MAX_INPUTS];
        let n = encode::<Dubins, 4, 2>(&[0.0, 0.0, 0.0, 1.0], &[1.0, 0.0, 0.5, 0.0], &mut a);
        let q = core::f32::consts::FRAC_PI_2;
        encode::<Dubins, 4, 2>(&[2.0, 3.0, q, 1.0], &[2.0, 4.0, q + 0.5, 0.0], &mut b);
        assert_eq!(input_len::<Dubins, 4, 2>(ENCODING), Some(n));
        assert_eq!(n, 6);
        for i in 0..n {
            assert!((a[i] - b[i]).abs() < 1e-5, "{i}: {} vs {}", a[i], b[i]);
        }
        assert_eq!(encode::<Trailer, 5, 2>(&[0.0; 5], &[1.0; 5], &mut a), 10);
        let mut x = [0.0; 12];
        x[8] = 1.0;
        assert_eq!(encode::<Quadrotor, 12, 4>(&x, &[0.5; 12], &mut a), 18);
        assert_eq!(input_len::<Quadrotor, 12, 4>(ENCODING), Some(18));
        assert_eq!(input_len::<Quadrotor, 12, 4>(ENCODING_RAW), Some(26));
        assert_eq!(input_len::<Trailer, 5, 2>(ENCODING_RAW), Some(14));
        assert_eq!(encode_raw::<Dubins, 4, 2>(&[0.0; 4], &[1.0; 4], &mut a), 10);
        assert_eq!(input_len::<Dubins, 4, 2>(7), None);
    }
}
