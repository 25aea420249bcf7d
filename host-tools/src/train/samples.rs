//! Training samples from optimal trajectories: at times t in [0, tf - tau]
//! the state G*(t), the goal, the state G*(t + tau) one policy step later
//! (state supervision) and the tau-average of the optimal control (the
//! control-supervised ablation).
//!
//! Sub-goals: a piece G*[t, t1] of a minimum-time trajectory is itself the
//! minimum-time connection from G*(t) to G*(t1) (principle of optimality; the
//! boundary conditions fix the full state), so a fraction of the samples take
//! G*(t1), t1 uniform in [t + tau, tf], as their goal instead of x_f. Every
//! trajectory then teaches many connections, short ones included, for free.
//!
//! State noise: the policy input (and F's start) may be G*(t) plus a small
//! perturbation, `noise` in the state metric's units per dimension, while the
//! target stays G*(t + tau): the policy then also learns to steer back onto
//! the optimum from where its own rollout drifts to.
//!
//! G* between collocation nodes is the cubic Hermite interpolant through the
//! node states and their derivatives f(x_k, u_k): the state polynomial of the
//! Hermite-Simpson transcription that produced the data, so no re-integration
//! (and none of its drift on unstable motions) enters the targets.

use crate::dataset::{Entry, Record};
use s3f_core::rng::Rng;
use s3f_core::robot::{DimKind, Dynamics, Symmetry};

/// Flat sample arrays (row-major per sample).
#[derive(Clone, Debug, Default)]
pub struct Samples {
    /// G*(t), `nx` per sample.
    pub x: Vec<f64>,
    /// The trajectory's goal, `nx` per sample.
    pub goal: Vec<f64>,
    /// G*(t + tau), `nx` per sample.
    pub target: Vec<f64>,
    /// Mean optimal control over [t, t + tau], `nu` per sample.
    pub u_avg: Vec<f64>,
}

impl Samples {
    /// Number of samples.
    pub fn len(&self, nx: usize) -> usize {
        self.x.len() / nx
    }
}

/// A trajectory held out for rollout validation.
#[derive(Clone, Debug)]
pub struct Query<const NX: usize> {
    /// Start state.
    pub start: [f64; NX],
    /// Goal state.
    pub goal: [f64; NX],
    /// Optimal time.
    pub tf: f64,
}

fn arr<const N: usize>(v: &[f64]) -> Option<[f64; N]> {
    v.try_into().ok()
}

/// Node states and controls.
type Nodes<const NX: usize, const NU: usize> = (Vec<[f64; NX]>, Vec<[f64; NU]>);

/// A record's nodes as fixed arrays, or `None` if its sizes are wrong.
fn nodes<const NX: usize, const NU: usize>(r: &Record) -> Option<Nodes<NX, NU>> {
    let x: Option<Vec<[f64; NX]>> = r.x.iter().map(|v| arr(v)).collect();
    let u: Option<Vec<[f64; NU]>> = r.u.iter().map(|v| arr(v)).collect();
    let (x, u) = (x?, u?);
    (x.len() >= 2 && x.len() == u.len() && r.tf > 0.0).then_some((x, u))
}

/// The Hermite state interpolant of a trajectory.
pub struct Interp<'a, D, const NX: usize, const NU: usize> {
    x: &'a [[f64; NX]],
    u: &'a [[f64; NU]],
    f: Vec<[f64; NX]>,
    h: f64,
    _robot: D,
}

impl<'a, D: Dynamics<NX, NU>, const NX: usize, const NU: usize> Interp<'a, D, NX, NU> {
    /// Over nodes uniform in time on [0, tf].
    pub fn new(robot: D, x: &'a [[f64; NX]], u: &'a [[f64; NU]], tf: f64) -> Self {
        let f = x
            .iter()
            .zip(u)
            .map(|(x, u)| robot.derivative(x, u))
            .collect();
        Self {
            x,
            u,
            f,
            h: tf / (x.len() - 1) as f64,
            _robot: robot,
        }
    }

    fn locate(&self, t: f64) -> (usize, f64) {
        let n = self.x.len();
        let s = (t / self.h).clamp(0.0, (n - 1) as f64);
        let k = (s.floor() as usize).min(n - 2);
        (k, s - k as f64)
    }

    /// G*(t).
    pub fn state(&self, t: f64) -> [f64; NX] {
        let (k, s) = self.locate(t);
        let (s2, s3) = (s * s, s * s * s);
        let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
        let h10 = s3 - 2.0 * s2 + s;
        let h01 = -2.0 * s3 + 3.0 * s2;
        let h11 = s3 - s2;
        core::array::from_fn(|i| {
            h00 * self.x[k][i]
                + h10 * self.h * self.f[k][i]
                + h01 * self.x[k + 1][i]
                + h11 * self.h * self.f[k + 1][i]
        })
    }

    /// The optimal control at t (linear between nodes).
    pub fn control(&self, t: f64) -> [f64; NU] {
        let (k, s) = self.locate(t);
        core::array::from_fn(|i| (1.0 - s) * self.u[k][i] + s * self.u[k + 1][i])
    }
}

/// Wrap circular angles of `x` into [-pi, pi).
pub fn wrap<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(x: &mut [f64; NX]) {
    use std::f64::consts::PI;
    for (v, k) in x.iter_mut().zip(D::KINDS) {
        if k == (DimKind::Angle { wrap: true }) {
            *v = (*v + PI).rem_euclid(2.0 * PI) - PI;
        }
    }
}

/// Sample weights `1 / (d + d0)`, d the metric distance from the sample's
/// state to its goal, scaled to mean 1. Why: the one-step loss counts an
/// error the same anywhere, but only errors near the goal survive into the
/// end state (farther ones are corrected on the way), and the evaluation
/// asks for precision relative to the start distance.
pub fn near_goal_weights<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    s: &Samples,
    d0: f64,
) -> Vec<f64> {
    let n = s.len(NX);
    let mut w: Vec<f64> = (0..n)
        .map(|k| {
            let a: [f32; NX] = core::array::from_fn(|i| s.x[k * NX + i] as f32);
            let g: [f32; NX] = core::array::from_fn(|i| s.goal[k * NX + i] as f32);
            1.0 / (s3f_core::space::distance(&robot, &a, &g) as f64 + d0)
        })
        .collect();
    let mean = w.iter().sum::<f64>() / n.max(1) as f64;
    if mean > 0.0 {
        w.iter_mut().for_each(|v| *v /= mean);
    }
    w
}

/// The image of a record under a symmetry of its robot (see
/// `s3f_core::robot::Symmetry`): nodes mapped, and for a time-reversing map
/// also read backwards with start and goal exchanged. `k` tags the image's
/// index (high bits) so it draws its own sample times. `None` if the record's
/// sizes are wrong.
pub fn image<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    sym: &Symmetry<NX, NU>,
    r: &Record,
    k: usize,
) -> Option<Record> {
    let (x, u) = nodes::<NX, NU>(r)?;
    let (start, goal) = (arr::<NX>(&r.start)?, arr::<NX>(&r.goal)?);
    let map = |v: &[f64; NX]| {
        let mut m = sym.state(v);
        wrap::<D, NX, NU>(&mut m);
        m.to_vec()
    };
    // Nodes stay unwrapped, as the solver wrote them: the interpolant
    // between a node at pi - e and one at -pi + e would swing the long way.
    let mut xs: Vec<Vec<f64>> = x.iter().map(|v| sym.state(v).to_vec()).collect();
    let mut us: Vec<Vec<f64>> = u.iter().map(|v| sym.control(v).to_vec()).collect();
    let (mut s, mut g) = (map(&start), map(&goal));
    if sym.reverses_time {
        xs.reverse();
        us.reverse();
        core::mem::swap(&mut s, &mut g);
    }
    Some(Record {
        index: r.index ^ ((k as u64 + 1) << 56),
        tf: r.tf,
        start: s,
        goal: g,
        x: xs,
        u: us,
    })
}

/// Every record's images under all of the robot's symmetries.
pub fn images<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    records: &[&Record],
) -> Vec<Record> {
    D::SYMMETRIES
        .iter()
        .enumerate()
        .flat_map(|(k, sym)| {
            records
                .iter()
                .filter_map(move |r| image::<D, NX, NU>(sym, r, k))
        })
        .collect()
}

/// Whether a record belongs to the validation split (by its pair index, so
/// the split does not depend on file order or sharding).
pub fn is_validation(index: u64, fraction: f64) -> bool {
    let h = index.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11;
    (h as f64 / (1u64 << 53) as f64) < fraction
}

/// How [`build`] draws samples from the trajectories.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sampling {
    /// The policy step, seconds: a sample's target lies one step after it.
    pub tau: f64,
    /// Sample times drawn per trajectory.
    pub per_traj: usize,
    /// Fraction of the samples that aim at a later state of their own
    /// trajectory instead of its end.
    pub subgoal: f64,
    /// Standard deviation of the perturbation of the sampled states, in the
    /// state metric's units (0: none).
    pub noise: f64,
    /// Seed of the sample times, sub-goals and perturbations.
    pub seed: u64,
}

impl Default for Sampling {
    /// The paper's sampling at the default policy step: 64 samples per
    /// trajectory aiming at its end, unperturbed.
    fn default() -> Self {
        Self {
            tau: 0.05,
            per_traj: 64,
            subgoal: 0.0,
            noise: 0.0,
            seed: 0,
        }
    }
}

impl Sampling {
    /// Refuse a step that is not positive, a sub-goal fraction outside
    /// [0, 1] and a negative or non-finite noise.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.tau.is_finite() && self.tau > 0.0,
            "the policy step must be finite and positive"
        );
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.subgoal),
            "the sub-goal fraction must be in [0, 1]"
        );
        anyhow::ensure!(
            self.noise.is_finite() && self.noise >= 0.0,
            "the state noise must be finite and non-negative"
        );
        Ok(())
    }
}

/// Draw `per_traj` sample times on every converged record (uniform on
/// [0, tf - tau], a fresh generator per record so the set is reproducible);
/// a `subgoal` fraction of them aim at a later state of the same trajectory,
/// and the start is perturbed by `noise` (metric units, standard deviation).
pub fn build<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    records: &[&Record],
    sampling: &Sampling,
) -> Samples {
    let Sampling {
        tau,
        per_traj,
        subgoal,
        noise,
        seed,
    } = *sampling;
    let mut out = Samples::default();
    let w = robot.metric_weights();
    for r in records {
        let Some((x, u)) = nodes::<NX, NU>(r) else {
            continue;
        };
        if r.tf <= tau {
            continue;
        }
        let Some(goal) = arr::<NX>(&r.goal) else {
            continue;
        };
        let g = Interp::new(robot, &x, &u, r.tf);
        let mut rng = Rng::new(seed ^ r.index.wrapping_mul(0xD1B5_4A32_D192_ED03));
        for _ in 0..per_traj {
            let t = rng.unit() as f64 * (r.tf - tau);
            let mut a = g.state(t);
            let mut b = g.state(t + tau);
            wrap::<D, NX, NU>(&mut a);
            wrap::<D, NX, NU>(&mut b);
            // Drawn for every sample so the times do not depend on `subgoal`.
            let (pick, at) = (rng.unit() as f64, rng.unit() as f64);
            let goal = if pick < subgoal {
                let mut c = g.state(t + tau + at * (r.tf - t - tau));
                wrap::<D, NX, NU>(&mut c);
                c
            } else {
                goal
            };
            // Five-point Simpson-free average: the control is linear per
            // interval, a midpoint rule over 4 sub-intervals is ample.
            if noise > 0.0 {
                for (v, wi) in a.iter_mut().zip(w) {
                    *v += noise / (wi as f64).max(1e-6) * rng.normal() as f64;
                }
                wrap::<D, NX, NU>(&mut a);
            }
            let mut ua = [0.0; NU];
            for j in 0..4 {
                let c = g.control(t + tau * (j as f64 + 0.5) / 4.0);
                for i in 0..NU {
                    ua[i] += c[i] / 4.0;
                }
            }
            out.x.extend_from_slice(&a);
            out.goal.extend_from_slice(&goal);
            out.target.extend_from_slice(&b);
            out.u_avg.extend_from_slice(&ua);
        }
    }
    out
}

/// The converged records of entries, split into (training, validation).
pub fn split(entries: &[Entry], val_fraction: f64) -> (Vec<&Record>, Vec<&Record>) {
    let mut tr = Vec::new();
    let mut va = Vec::new();
    for e in entries {
        if let Entry::Optimum(r) = e {
            if is_validation(r.index, val_fraction) {
                va.push(r);
            } else {
                tr.push(r);
            }
        }
    }
    (tr, va)
}

/// Validation queries (start, goal, optimal time) of records.
pub fn queries<const NX: usize>(records: &[&Record]) -> Vec<Query<NX>> {
    records
        .iter()
        .filter_map(|r| {
            Some(Query {
                start: arr(&r.start)?,
                goal: arr(&r.goal)?,
                tf: r.tf,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use s3f_core::robot::Dubins;

    #[test]
    fn hermite_interpolant_tracks_the_dynamics() {
        // Straight acceleration at 1 m/s^2 from rest: x = t^2 / 2 exactly
        // representable by the cubic.
        let d = Dubins::default();
        let n = 5;
        let tf = 2.0;
        let x: Vec<[f64; 4]> = (0..n)
            .map(|k| {
                let t = tf * k as f64 / (n - 1) as f64;
                [t * t / 2.0, 0.0, 0.0, t]
            })
            .collect();
        let u = vec![[1.0, 0.0]; n];
        let g = Interp::new(d, &x, &u, tf);
        for t in [0.1, 0.77, 1.3, 1.99] {
            let s = g.state(t);
            assert!((s[0] - t * t / 2.0).abs() < 1e-12 && (s[3] - t).abs() < 1e-12);
        }
        let r = Record {
            index: 3,
            tf,
            start: x[0].to_vec(),
            goal: x[n - 1].to_vec(),
            x: x.iter().map(|v| v.to_vec()).collect(),
            u: u.iter().map(|v| v.to_vec()).collect(),
        };
        let ten = Sampling {
            per_traj: 10,
            seed: 1,
            ..Sampling::default()
        };
        let s = build::<Dubins, 4, 2>(d, &[&r], &ten);
        assert_eq!(s.len(4), 10);
        for k in 0..10 {
            let (a, b) = (s.x[4 * k + 3], s.target[4 * k + 3]);
            assert!((b - a - 0.05).abs() < 1e-12);
            assert!((s.u_avg[2 * k] - 1.0).abs() < 1e-12);
        }
        // Same seed, same samples.
        let again = build::<Dubins, 4, 2>(d, &[&r], &ten);
        assert_eq!(s.x, again.x);
        assert!(s.goal.chunks(4).all(|g| g == r.goal.as_slice()));
        // Sub-goals: same sample times, goals on the trajectory after t + tau.
        let all_sub = Sampling {
            subgoal: 1.0,
            ..ten
        };
        let sub = build::<Dubins, 4, 2>(d, &[&r], &all_sub);
        assert_eq!(s.x, sub.x);
        for k in 0..10 {
            let (v0, vg) = (sub.x[4 * k + 3], sub.goal[4 * k + 3]);
            // On this trajectory speed = time, so the goal's speed is its time.
            assert!(vg >= v0 + 0.05 - 1e-12 && vg <= tf + 1e-12, "{v0} {vg}");
            assert!((sub.goal[4 * k] - vg * vg / 2.0).abs() < 1e-12);
        }
    }

    #[test]
    fn images_are_trajectories_of_the_robot() {
        use s3f_core::integrate::rk4_step;
        use s3f_core::robot::{Quadrotor, Trailer};
        // A trajectory from the planners' integrator: RK4 under
        // piecewise-constant controls, nodes every h.
        fn check<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
            robot: D,
            x0: [f64; NX],
            u: &[[f64; NU]],
        ) {
            let h = 0.05;
            let rk4 = |x: &[f64; NX], u: &[f64; NU]| rk4_step(&robot, x, u, h);
            let mut xs = vec![x0];
            for uk in u {
                let next = rk4(xs.last().unwrap(), uk);
                xs.push(next);
            }
            let mut us = u.to_vec();
            us.push(*u.last().unwrap());
            let r = Record {
                index: 5,
                tf: h * u.len() as f64,
                start: xs[0].to_vec(),
                goal: xs.last().unwrap().to_vec(),
                x: xs.iter().map(|v| v.to_vec()).collect(),
                u: us.iter().map(|v| v.to_vec()).collect(),
            };
            let imgs = images::<D, NX, NU>(&[&r]);
            assert_eq!(imgs.len(), D::SYMMETRIES.len());
            for (img, sym) in imgs.iter().zip(D::SYMMETRIES) {
                let wrapped = |v: &Vec<f64>| {
                    let mut a: [f64; NX] = v.as_slice().try_into().unwrap();
                    wrap::<D, NX, NU>(&mut a);
                    a.to_vec()
                };
                assert_eq!(wrapped(img.x.first().unwrap()), img.start, "{}", sym.name);
                assert_eq!(wrapped(img.x.last().unwrap()), img.goal, "{}", sym.name);
                // Nodes are continuous (unwrapped) like the solver's.
                for w in img.x.windows(2) {
                    let jump = w[0].iter().zip(&w[1]).map(|(a, b)| (a - b).abs());
                    assert!(jump.fold(0.0, f64::max) < 1.0, "{}", sym.name);
                }
                assert_ne!(img.index, r.index);
                // Each node follows from the previous one under the image's
                // controls: forwards under the control of the interval, or,
                // reversed, backwards (RK4 with -h) under the later node's.
                for k in 0..u.len() {
                    let a: [f64; NX] = img.x[k].as_slice().try_into().unwrap();
                    let b: [f64; NX] = img.x[k + 1].as_slice().try_into().unwrap();
                    let uk: [f64; NU] = if sym.reverses_time {
                        img.u[k + 1].as_slice().try_into().unwrap()
                    } else {
                        img.u[k].as_slice().try_into().unwrap()
                    };
                    // The reversed RK4 step is the forward step's inverse only
                    // to O(h^5): compare with that tolerance.
                    let mut step = rk4(&a, &uk);
                    wrap::<D, NX, NU>(&mut step);
                    let m = s3f_core::space::distance(
                        &robot,
                        &step.map(|v| v as f32),
                        &b.map(|v| v as f32),
                    );
                    assert!(m < 1e-4, "{} {}: node {k} off by {m}", D::NAME, sym.name);
                }
            }
            // Samples drawn on the images: one tau of RK4 under the averaged
            // control lands on the target (the controls vary slowly here).
            let refs: Vec<&Record> = imgs.iter().collect();
            let sampling = Sampling {
                per_traj: 8,
                subgoal: 0.5,
                seed: 3,
                ..Sampling::default()
            };
            let s = build::<D, NX, NU>(robot, &refs, &sampling);
            for i in 0..s.len(NX) {
                let a: [f64; NX] = s.x[NX * i..NX * (i + 1)].try_into().unwrap();
                let u: [f64; NU] = s.u_avg[NU * i..NU * (i + 1)].try_into().unwrap();
                let b: [f64; NX] = s.target[NX * i..NX * (i + 1)].try_into().unwrap();
                let m = s3f_core::space::distance(
                    &robot,
                    &rk4(&a, &u).map(|v| v as f32),
                    &b.map(|v| v as f32),
                );
                assert!(m < 1e-2, "{}: sample {i} off by {m}", D::NAME);
            }
        }
        let dubins_u: Vec<[f64; 2]> = (0..30).map(|k| [0.8 - 0.05 * k as f64, 0.6]).collect();
        // Heading from 3.0 across pi: images must not wrap their nodes.
        check(Dubins::default(), [0.5, -1.0, 3.0, 0.4], &dubins_u);
        let trailer_u: Vec<[f64; 2]> = (0..30).map(|k| [0.5, 0.4 - 0.03 * k as f64]).collect();
        check(Trailer::default(), [0.5, -1.0, 3.0, 0.6, 2.9], &trailer_u);
        let q = Quadrotor::default();
        let hv = q.hover_thrust() as f64;
        let quad_u: Vec<[f64; 4]> = (0..30)
            .map(|k| {
                [
                    hv + 0.3,
                    hv - 0.1 * (k % 3) as f64,
                    hv + 0.05 * k as f64 / 30.0,
                    hv,
                ]
            })
            .collect();
        let mut x0 = [0.0; 12];
        x0[2] = 2.0;
        x0[3] = 0.4;
        x0[8] = 0.7;
        x0[11] = 0.2;
        check(q, x0, &quad_u);
    }

    #[test]
    fn near_goal_weights_favour_the_end_and_average_one() {
        let d = Dubins::default();
        let g = [2.0, 0.0, 0.0, 0.0];
        let s = Samples {
            x: [[0.0; 4], [1.0, 0.0, 0.0, 0.0], [1.9, 0.0, 0.0, 0.0]].concat(),
            goal: [g, g, g].concat(),
            target: vec![0.0; 12],
            u_avg: vec![0.0; 6],
        };
        let w = near_goal_weights::<Dubins, 4, 2>(d, &s, 0.5);
        assert!((w.iter().sum::<f64>() / 3.0 - 1.0).abs() < 1e-12);
        assert!(w[0] < w[1] && w[1] < w[2]);
        // 1 / (2 + 0.5) against 1 / (0.1 + 0.5): a ratio of 2.5 / 0.6.
        assert!((w[2] / w[0] - 2.5 / 0.6).abs() < 1e-5, "{w:?}");
    }

    #[test]
    fn split_is_by_index() {
        let n = (0..10000).filter(|&i| is_validation(i, 0.1)).count();
        assert!((800..1200).contains(&n), "{n}");
        assert_eq!(is_validation(17, 0.1), is_validation(17, 0.1));
    }
}
