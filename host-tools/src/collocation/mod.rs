//! Minimum-time two-point boundary value problems by direct collocation,
//! solved as a sequence of convex programs in clarabel.
//!
//! **Transcription: Hermite–Simpson** (compressed form, controls at nodes and
//! interval midpoints). Its state error is O(h^4) against trapezoidal's
//! O(h^2), so 50 nodes resolve a 10 s manoeuvre to well under a centimetre,
//! which the feasibility re-integration checks; the quadratic control model
//! per interval also bends around bang-bang switches better than linear.
//!
//! **Solver: successive convexification** (SCvx; Mao, Szmuk and Acikmese
//! 2016, Malyuta et al. 2021). Each iteration linearises the defects about the
//! current trajectory with exact Jacobians (forward-mode dual numbers over
//! the same generic dynamics used onboard), adds virtual controls with an
//! L1 penalty so every subproblem is feasible, and bounds the step by an
//! L-infinity trust region, which together with the state and control
//! bounds stays a sparse QP with only linear cones: clarabel's home ground.
//! Steps are accepted by the ratio of actual to predicted decrease of the
//! penalised cost `tf + lambda * |defects|_1`; the trust region grows and
//! shrinks by that ratio. An SQP with a merit line search would need a
//! nonconvex Hessian treatment (or BFGS) and an infeasibility-handling
//! phase; SCvx gets both from the virtual controls.
//!
//! **Local minima** (an independent IPOPT collocation from one straight-line
//! guess missed the best known time by over 1 % on 17 of 44 dubins pairs,
//! from thirty guesses on 1; they come from angle windings, forward vs reverse,
//! routes): several guesses are solved on a coarse grid, the best few are
//! refined at full resolution, and the winner is re-solved at twice the
//! nodes and kept only if its time moves by at most 1 % (which catches the
//! spurious long "optima" of near-infeasible pairs). The trailer's folded
//! hitch adds classes (the hitch unfolding either way round, manoeuvres with
//! a cusp) that get guess families of their own; `Settings::wide` is the
//! wide search a default solve is measured against. Every returned optimum
//! has passed a re-integration of its transcribed controls from the start.

mod guess;
pub mod transcription;

pub use transcription::Trajectory;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use s3f_core::robot::{DimKind, Dynamics};
use std::f64::consts::PI;
use std::time::Instant;
use transcription::{defect_jacobian, gather, l1_defect, local_len, max_defect, reintegrate};

/// Solver settings; `Default` holds the values the closing notes measured.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// Collocation nodes of the returned trajectory.
    pub nodes: usize,
    /// Nodes of the multi-start (coarse) solves.
    pub coarse_nodes: usize,
    /// Noisy guesses added to the structured ones.
    pub noisy_guesses: usize,
    /// Coarse solutions refined at full resolution.
    pub refine: usize,
    /// SCvx iterations per coarse (multi-start) solve: enough to rank the
    /// guesses; a feasible iterate that runs out still seeds a refinement.
    pub coarse_iterations: usize,
    /// SCvx iterations per full-resolution solve.
    pub max_iterations: usize,
    /// Largest defect (state units) of a converged trajectory.
    pub defect_tol: f64,
    /// Largest defect accepted from a coarse (multi-start) solve: those only
    /// rank guesses and seed the full-resolution solve.
    pub coarse_defect_tol: f64,
    /// Predicted decrease below which a feasible iterate has converged.
    pub decrease_tol: f64,
    /// A feasible iterate whose time fell by less than this fraction over
    /// the last 5 accepted steps has converged (SCvx's tail is linear and
    /// can crawl along flat valleys).
    pub stall_tol: f64,
    /// L1 penalty weight on the virtual controls.
    pub penalty: f64,
    /// Initial trust radius, as a fraction of each variable's range.
    pub trust_init: f64,
    /// Trust radius below which a solve stops.
    pub trust_min: f64,
    /// Weight of the proximal term (per squared range).
    pub prox: f64,
    /// Largest final time considered, seconds.
    pub tf_max: f64,
    /// Re-solve the winner at twice the nodes and require tf within 1 %.
    pub refine_check: bool,
    /// Seed of the noisy guesses.
    pub seed: u64,
    /// Interior-point iterations clarabel may spend on one subproblem.
    pub qp_max_iter: u32,
    /// Fraction by which every velocity bound is pulled in toward the
    /// middle of its range at the interior nodes (0 = the robot's bounds).
    /// Optima then leave room for a tracking policy's error instead of
    /// riding the bound (constraint tightening, as in robust MPC). The
    /// boundary states keep the full bounds, and the interior ones are never
    /// held tighter than the boundary states, so every query stays posable.
    pub velocity_margin: f64,
    /// A towed trailer's extra guess families (hitch folding either way,
    /// one-cusp manoeuvres: see `guess::structured`); the best `refine`
    /// distinct coarse solutions are then all refined and the fastest kept.
    pub hitch_families: bool,
    /// Wide search: exactly this many guesses (every structured family,
    /// the rest random), 0 for the default set plus `noisy_guesses`.
    pub starts: usize,
    /// Refine the best `refine` distinct coarse solutions and keep the
    /// fastest checked optimum, instead of the first that passes.
    pub keep_best: bool,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            nodes: 50,
            coarse_nodes: 20,
            noisy_guesses: 4,
            refine: 2,
            coarse_iterations: 30,
            max_iterations: 160,
            defect_tol: 1e-5,
            coarse_defect_tol: 1e-3,
            decrease_tol: 1e-7,
            stall_tol: 2e-4,
            penalty: 20.0,
            trust_init: 0.3,
            trust_min: 1e-6,
            prox: 1e-2,
            tf_max: 100.0,
            refine_check: true,
            seed: 0,
            qp_max_iter: 100,
            velocity_margin: 0.0,
            hitch_families: true,
            starts: 0,
            keep_best: false,
        }
    }
}

impl Settings {
    /// A wide search of `starts` guesses that refines the best `refine`
    /// distinct coarse solutions and keeps the fastest: the reference the
    /// default multi-start is measured against.
    pub fn wide(starts: usize, refine: usize) -> Self {
        Self {
            starts,
            refine,
            keep_best: true,
            hitch_families: true,
            ..Self::default()
        }
    }

    /// Refuse settings no solve can use.
    pub fn validate(&self) -> Result<(), SolveError> {
        if self.nodes < 3 || self.coarse_nodes < 3 {
            return Err(SolveError::InvalidInput(
                "nodes and coarse_nodes must be at least 3".into(),
            ));
        }
        if !(0.0..0.5).contains(&self.velocity_margin) {
            return Err(SolveError::InvalidInput(format!(
                "velocity_margin must be in [0, 0.5), got {}",
                self.velocity_margin
            )));
        }
        Ok(())
    }
}

/// A converged, checked minimum-time trajectory.
#[derive(Clone, Debug)]
pub struct Optimum<const NX: usize, const NU: usize> {
    /// The trajectory at `Settings::nodes` nodes (goal angles as reached,
    /// possibly a 2 pi multiple away from the requested ones). With the 2N
    /// check on, these are every other node of the 2N - 1 node solution.
    pub traj: Trajectory<NX, NU>,
    /// SCvx iterations of the final full-resolution solve.
    pub iterations: usize,
    /// SCvx iterations over all solves of this query.
    pub total_iterations: usize,
    /// The state reached by re-integrating the transcribed controls.
    pub reached: [f64; NX],
    /// Final time at twice the nodes (when checked).
    pub tf_fine: Option<f64>,
    /// The guess family this optimum was refined from.
    pub family: String,
}

/// Why no optimum was returned.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// The query itself is malformed (non-finite, out of bounds, bad settings).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// No feasible trajectory: a viability pre-check failed, or every guess
    /// converged to a point the dynamics cannot meet.
    #[error("infeasible: {0}")]
    Infeasible(String),
    /// Iteration limits hit before convergence on every guess.
    #[error("no convergence within {0} iterations")]
    MaxIterations(usize),
    /// The convex solver failed, or the result did not pass its checks.
    #[error("numerical error: {0}")]
    NumericalError(String),
}

impl SolveError {
    /// Short status name used in CSV files.
    pub fn status(&self) -> &'static str {
        match self {
            SolveError::InvalidInput(_) => "invalid_input",
            SolveError::Infeasible(_) => "infeasible",
            SolveError::MaxIterations(_) => "max_iterations",
            SolveError::NumericalError(_) => "numerical_error",
        }
    }
}

/// How one SCvx run ended.
enum RunEnd<const NX: usize, const NU: usize> {
    Converged(Trajectory<NX, NU>, usize),
    Infeasible,
    /// Out of iterations; the last iterate if it was feasible.
    MaxIterations(Option<Trajectory<NX, NU>>),
    Numerical(String),
}

fn is_wrapped(k: DimKind) -> bool {
    k == DimKind::Angle { wrap: true }
}

/// Scale (range) of each decision variable, for the trust region and prox.
fn state_scales<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(robot: &D) -> [f64; NX] {
    let b = robot.state_bounds();
    core::array::from_fn(|i| {
        if is_wrapped(D::KINDS[i]) {
            2.0 * PI
        } else {
            (b[i].1 - b[i].0) as f64
        }
    })
}

/// One SCvx solve from `guess` with fixed boundary states.
fn scvx<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    xb: &[f64; NX],
    guess: Trajectory<NX, NU>,
    s: &Settings,
    defect_tol: f64,
) -> RunEnd<NX, NU> {
    let n = guess.nodes();
    let ni = n - 1;
    let (ox, ou, oum) = (0, n * NX, n * NX + n * NU);
    let itf = oum + ni * NU;
    let onu = itf + 1;
    let os = onu + ni * NX;
    let nvar = os + ni * NX;
    let nprim = itf + 1;
    let sb = robot.state_bounds();
    let cb = robot.control_bounds();
    let sx = state_scales(robot);
    let su: [f64; NU] = core::array::from_fn(|i| (cb[i].1 - cb[i].0) as f64);
    // Per-primal-variable bounds and scales.
    let mut lo = vec![0.0; nprim];
    let mut hi = vec![0.0; nprim];
    let mut sc = vec![0.0; nprim];
    for k in 0..n {
        for i in 0..NX {
            let j = ox + k * NX + i;
            if is_wrapped(D::KINDS[i]) {
                lo[j] = f64::NEG_INFINITY;
                hi[j] = f64::INFINITY;
            } else {
                let (l, h) = (sb[i].0 as f64, sb[i].1 as f64);
                (lo[j], hi[j]) = if D::KINDS[i] == DimKind::Velocity && k > 0 && k + 1 < n {
                    // Never tighter than the boundary states themselves, so
                    // a query posable without the margin stays posable.
                    let m = s.velocity_margin * 0.5 * (h - l);
                    ((l + m).min(xa[i]).min(xb[i]), (h - m).max(xa[i]).max(xb[i]))
                } else {
                    (l, h)
                };
            }
            sc[j] = sx[i];
        }
        for (o, count) in [(ou, n), (oum, ni)] {
            if k < count {
                for i in 0..NU {
                    let j = o + k * NU + i;
                    lo[j] = cb[i].0 as f64;
                    hi[j] = cb[i].1 as f64;
                    sc[j] = su[i];
                }
            }
        }
    }
    lo[itf] = 1e-3;
    hi[itf] = s.tf_max;

    let flat = |t: &Trajectory<NX, NU>| -> Vec<f64> {
        let mut z = Vec::with_capacity(nprim);
        t.x.iter().for_each(|v| z.extend_from_slice(v));
        t.u.iter().for_each(|v| z.extend_from_slice(v));
        t.um.iter().for_each(|v| z.extend_from_slice(v));
        z.push(t.tf);
        z
    };
    let unflat = |z: &[f64]| -> Trajectory<NX, NU> {
        Trajectory {
            x: (0..n)
                .map(|k| core::array::from_fn(|i| z[ox + k * NX + i]))
                .collect(),
            u: (0..n)
                .map(|k| core::array::from_fn(|i| z[ou + k * NU + i]))
                .collect(),
            um: (0..ni)
                .map(|k| core::array::from_fn(|i| z[oum + k * NU + i]))
                .collect(),
            tf: z[itf],
        }
    };
    // Clamp the guess into bounds and onto the boundary states.
    let mut cur = guess;
    cur.x[0] = *xa;
    cur.x[n - 1] = *xb;
    let mut z = flat(&cur);
    for j in 0..nprim {
        z[j] = z[j].clamp(lo[j], hi[j]);
    }
    cur = unflat(&z);
    let merit = |t: &Trajectory<NX, NU>| t.tf + s.penalty * l1_defect(robot, t);
    let mut j_cur = merit(&cur);
    let mut r = s.trust_init;
    let settings = DefaultSettingsBuilder::<f64>::default()
        .verbose(false)
        .presolve_enable(false)
        .max_iter(s.qp_max_iter)
        .build()
        .expect("static clarabel settings are valid");
    let ll = local_len(NX, NU);
    let mut feasible_tfs: Vec<f64> = Vec::new();
    let debug = std::env::var_os("S3F_SCVX_DEBUG").is_some();
    for it in 1..=s.max_iterations {
        let z = flat(&cur);
        // Equality rows: boundary (2 NX) then linearised defects (ni NX).
        let (mut ri, mut ci, mut vv) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::new();
        let mut row = 0;
        for (k, target) in [(0usize, xa), (n - 1, xb)] {
            for (i, &t) in target.iter().enumerate() {
                ri.push(row);
                ci.push(ox + k * NX + i);
                vv.push(1.0);
                b.push(t);
                row += 1;
            }
        }
        for k in 0..ni {
            let v = gather(&cur, k);
            let (d, jac) = defect_jacobian(robot, &v, ni);
            let col = |j: usize| -> usize {
                if j < NX {
                    ox + k * NX + j
                } else if j < 2 * NX {
                    ox + (k + 1) * NX + (j - NX)
                } else if j < 2 * NX + NU {
                    ou + k * NU + (j - 2 * NX)
                } else if j < 2 * NX + 2 * NU {
                    ou + (k + 1) * NU + (j - 2 * NX - NU)
                } else if j < 2 * NX + 3 * NU {
                    oum + k * NU + (j - 2 * NX - 2 * NU)
                } else {
                    itf
                }
            };
            for i in 0..NX {
                let mut rhs = -d[i];
                for j in 0..ll {
                    let a = jac[i * ll + j];
                    if a != 0.0 {
                        ri.push(row);
                        ci.push(col(j));
                        vv.push(a);
                        rhs += a * v[j];
                    }
                }
                ri.push(row);
                ci.push(onu + k * NX + i);
                vv.push(1.0);
                b.push(rhs);
                row += 1;
            }
        }
        let n_eq = row;
        // |nu| <= s.
        for q in 0..ni * NX {
            for sign in [1.0, -1.0] {
                ri.push(row);
                ci.push(onu + q);
                vv.push(sign);
                ri.push(row);
                ci.push(os + q);
                vv.push(-1.0);
                b.push(0.0);
                row += 1;
            }
        }
        // Bounds intersected with the trust region.
        for j in 0..nprim {
            // The time scales every defect smoothly: give it a wider leash
            // so a poor time estimate does not cost dozens of iterations.
            let rad = if j == itf {
                (0.5 + r) * z[j].max(1.0)
            } else {
                r * sc[j]
            };
            let upper = hi[j].min(z[j] + rad);
            let lower = lo[j].max(z[j] - rad);
            ri.push(row);
            ci.push(j);
            vv.push(1.0);
            b.push(upper);
            row += 1;
            ri.push(row);
            ci.push(j);
            vv.push(-1.0);
            b.push(-lower);
            row += 1;
        }
        let n_in = row - n_eq;
        let a = CscMatrix::new_from_triplets(row, nvar, ri, ci, vv);
        // Objective: tf + lambda sum(s) + prox/2 sum ((z - zbar)/scale)^2.
        let mut q = vec![0.0; nvar];
        let mut pdiag = Vec::with_capacity(nprim);
        for j in 0..nprim {
            let w = if j == itf {
                s.prox / z[j].max(1.0).powi(2)
            } else {
                s.prox / (sc[j] * sc[j])
            };
            pdiag.push(w);
            q[j] = -w * z[j];
        }
        q[itf] += 1.0;
        for qq in q.iter_mut().skip(os) {
            *qq = s.penalty;
        }
        let p = CscMatrix::new_from_triplets(
            nvar,
            nvar,
            (0..nprim).collect(),
            (0..nprim).collect(),
            pdiag,
        );
        let cones = [
            SupportedConeT::ZeroConeT(n_eq),
            SupportedConeT::NonnegativeConeT(n_in),
        ];
        let mut solver = match DefaultSolver::new(&p, &q, &a, &b, &cones, settings.clone()) {
            Ok(sv) => sv,
            Err(e) => return RunEnd::Numerical(format!("clarabel setup: {e}")),
        };
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            st => return RunEnd::Numerical(format!("clarabel: {st:?}")),
        }
        let zs = &solver.solution.x;
        if zs.iter().any(|v| !v.is_finite()) {
            return RunEnd::Numerical("clarabel returned non-finite values".into());
        }
        let cand = unflat(&zs[..nprim]);
        let l_model = cand.tf + s.penalty * zs[os..].iter().sum::<f64>();
        let pred = j_cur - l_model;
        let j_new = merit(&cand);
        let actual = j_cur - j_new;
        if pred <= s.decrease_tol * (1.0 + j_cur.abs()) {
            // The model sees no further progress.
            return if max_defect(robot, &cur) <= defect_tol {
                RunEnd::Converged(cur, it)
            } else if max_defect(robot, &cand) <= defect_tol {
                RunEnd::Converged(cand, it)
            } else {
                RunEnd::Infeasible
            };
        }
        let rho = actual / pred;
        if debug {
            eprintln!("it {it} n {n} r {r:.2e} tf {:.5} -> {:.5} J {j_cur:.6} pred {pred:.3e} act {actual:.3e} rho {rho:.3} defect {:.2e}", cur.tf, cand.tf, max_defect(robot, &cand));
        }
        if rho >= 0.1 {
            let dtf = (cand.tf - cur.tf).abs();
            cur = cand;
            j_cur = j_new;
            if max_defect(robot, &cur) <= defect_tol {
                if dtf <= 1e-6 * cur.tf {
                    return RunEnd::Converged(cur, it);
                }
                feasible_tfs.push(cur.tf);
                let k = feasible_tfs.len();
                if k > 5 && feasible_tfs[k - 6] - cur.tf <= s.stall_tol * cur.tf {
                    return RunEnd::Converged(cur, it);
                }
            } else {
                feasible_tfs.clear();
            }
            if rho > 0.75 {
                r = (2.0 * r).min(1.0);
            } else if rho < 0.25 {
                r *= 0.5;
            }
        } else {
            r *= 0.5;
        }
        if r < s.trust_min {
            return if max_defect(robot, &cur) <= defect_tol {
                RunEnd::Converged(cur, it)
            } else {
                RunEnd::Infeasible
            };
        }
    }
    let feasible = max_defect(robot, &cur) <= defect_tol;
    RunEnd::MaxIterations(feasible.then_some(cur))
}

/// Per-dimension end tolerance of the feasibility re-integration
/// ([`check_feasible`]: one sweep from the start, or, for open-loop
/// unstable motions, interval by interval within 1/30 of it): a third of
/// the planners' goal region (0.1 m, 0.1 rad, 0.167 m/s, 0.167 rad/s), so a
/// checked optimum always ends well inside the goal region it serves. The
/// open-loop re-integration of the quadrotor (a chain of integrators from
/// attitude to position) drifts by centimetres over seconds even when the
/// collocation defects are 1e-5; the car's optima typically land within
/// millimetres (see the `reached` columns of `s3f nlp`). Along the way,
/// positions and angles must stay within 1 mm (1 mrad) of their bounds;
/// velocities and rates within 5 % of their range: the quadratic control
/// model overshoots where a bang-bang control switches inside an interval
/// (measured: 0.1 % for the car's speed, 2.2 % and up to 5.1 % for the
/// quadrotor's climb rate at N = 50).
pub fn end_tolerance(k: DimKind) -> f64 {
    let t = s3f_core::space::Tolerances::default();
    let v = match k {
        DimKind::Position => t.position,
        DimKind::Angle { .. } => t.angle,
        DimKind::Velocity => t.velocity,
        DimKind::Rate => t.rate,
    };
    v as f64 / 3.0
}

/// Re-integrate and check a trajectory; returns the reached state. The
/// transcribed (quadratic) controls are integrated with RK4, 16 steps per
/// interval, from the start: the end must be within [`end_tolerance`] of
/// the goal. If that single sweep fails, each interval is integrated from
/// its own node and must land within 1/30 of that tolerance on the next
/// node (multiple shooting), which is what decides for unstable motions.
/// Bounds are checked along every integrated state either way.
pub fn check_feasible<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    t: &Trajectory<NX, NU>,
    xb: &[f64; NX],
) -> Result<[f64; NX], String> {
    // One sweep from the start.
    let states = reintegrate(robot, t, 16);
    let sweep = check_states::<D, NX, NU>(robot, &states).and_then(|()| {
        let end = *states.last().expect("at least one state");
        within::<D, NX, NU>(&end, xb, 1.0).map(|()| end)
    });
    if sweep.is_ok() {
        return sweep;
    }
    // Multiple shooting: each interval from its own node must land on the
    // next node within 1/30 of the end tolerance (so 30 intervals' worth of
    // drift is the end tolerance). Open-loop unstable motions, a reversing
    // trailer above all (its hitch angle diverges at v / D = 2 per second),
    // amplify even 1e-6 defects beyond any tolerance in one sweep; a
    // trajectory that holds interval by interval is still a solution of the
    // dynamics under its controls.
    let n = t.nodes() - 1;
    let sub = 16;
    let h = t.tf / (n * sub) as f64;
    let mut end = t.x[0];
    for k in 0..n {
        let mut x = t.x[k];
        let mut seg = vec![x];
        for j in 0..sub {
            let u = t.control_at((k * sub + j) as f64 * h + 0.5 * h);
            x = s3f_core::integrate::rk4_step(robot, &x, &u, h);
            seg.push(x);
        }
        check_states::<D, NX, NU>(robot, &seg).map_err(|e| format!("{e} (interval {k})"))?;
        let next = if k + 1 == n { *xb } else { t.x[k + 1] };
        within::<D, NX, NU>(&x, &next, 1.0 / 30.0).map_err(|e| {
            format!(
                "{} (single sweep: {})",
                e.replace("misses the goal", &format!("misses node {}", k + 1)),
                sweep.as_ref().err().map_or("", |s| s.as_str())
            )
        })?;
        end = x;
    }
    Ok(end)
}

fn check_states<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    states: &[[f64; NX]],
) -> Result<(), String> {
    let sb = robot.state_bounds();
    for (j, x) in states.iter().enumerate() {
        for i in 0..NX {
            if is_wrapped(D::KINDS[i]) {
                continue;
            }
            // Speeds overshoot at control switches (see `end_tolerance`);
            // positions and angles must hold to 1 mm / 1 mrad.
            let slack = match D::KINDS[i] {
                DimKind::Velocity | DimKind::Rate => 0.05 * (sb[i].1 - sb[i].0) as f64,
                _ => 1e-3,
            };
            if !(x[i] >= sb[i].0 as f64 - slack && x[i] <= sb[i].1 as f64 + slack) {
                return Err(format!(
                    "re-integration leaves the bounds of {} at sub-step {j} ({:.4})",
                    D::STATE_NAMES[i],
                    x[i]
                ));
            }
        }
    }
    Ok(())
}

fn within<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    x: &[f64; NX],
    target: &[f64; NX],
    fraction: f64,
) -> Result<(), String> {
    for i in 0..NX {
        let err = (x[i] - target[i]).abs();
        if err.is_nan() || err > fraction * end_tolerance(D::KINDS[i]) {
            return Err(format!(
                "re-integration misses the goal in {} by {err:.3e}",
                D::STATE_NAMES[i]
            ));
        }
    }
    Ok(())
}

/// Solve the minimum-time problem from `xa` to `xb` (goal reached exactly;
/// circular angles modulo 2 pi: the nearest equivalent goal angle, and the
/// neighbouring windings as further guesses).
pub fn solve<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    xb: &[f64; NX],
    s: &Settings,
) -> Result<Optimum<NX, NU>, SolveError> {
    validate(robot, xa, "start")?;
    validate(robot, xb, "goal")?;
    s.validate()?;
    if let Some(why) = guess::not_viable(robot, xa, xb) {
        return Err(SolveError::Infeasible(why));
    }
    let mut total = 0;
    let mut counts = [0usize; 3]; // infeasible, max-iterations, numerical
    let mut last_numerical = String::new();
    let mut coarse: Vec<([f64; NX], Trajectory<NX, NU>, String)> = Vec::new();
    let coarse_settings = Settings {
        max_iterations: s.coarse_iterations,
        ..s.clone()
    };
    for g in guess::guesses(robot, xa, xb, s.coarse_nodes, s) {
        let (goal, family) = (g.goal, g.family);
        match scvx(
            robot,
            xa,
            &goal,
            g.traj,
            &coarse_settings,
            s.coarse_defect_tol,
        ) {
            RunEnd::Converged(t, it) => {
                total += it;
                coarse.push((goal, t, family));
            }
            RunEnd::Infeasible => counts[0] += 1,
            RunEnd::MaxIterations(last) => {
                total += s.coarse_iterations;
                counts[1] += 1;
                // A feasible coarse iterate still seeds the refinement well.
                if let Some(t) = last {
                    coarse.push((goal, t, family));
                }
            }
            RunEnd::Numerical(e) => {
                counts[2] += 1;
                last_numerical = e
            }
        }
    }
    coarse.sort_by(|a, b| a.1.tf.total_cmp(&b.1.tf));
    // With its extra families the trailer's coarse ranking is close between
    // classes: refine the best `refine` distinct ones and keep the fastest.
    let keep_best = s.keep_best || (s.hitch_families && guess::tows_trailer::<D, NX, NU>());
    if keep_best {
        // Two coarse solutions to the same goal within 0.5 % of each other
        // are taken for one local optimum: refine only the first.
        let mut kept: Vec<([f64; NX], Trajectory<NX, NU>, String)> = Vec::new();
        for c in coarse {
            let same = kept
                .iter()
                .any(|k| k.0 == c.0 && (k.1.tf - c.1.tf).abs() <= 0.005 * c.1.tf);
            if !same {
                kept.push(c);
            }
        }
        coarse = kept;
    }
    let mut last_err = None;
    let candidates = coarse.into_iter().take(s.refine.max(1));
    if keep_best {
        // Every candidate at N nodes first, then the 2N check of the
        // fastest, and of the next only if it fails: the check (twice the
        // nodes) is the costliest solve, and its tf is within 1 % of the
        // N-node one, so checking the slower candidates too buys nothing.
        let mut fine: Vec<([f64; NX], (Trajectory<NX, NU>, usize), String)> = Vec::new();
        for (goal, t, family) in candidates {
            match refine_at_nodes(robot, xa, &goal, t, s, &mut total) {
                Ok(f) => fine.push((goal, f, family)),
                Err(e) => last_err = Some(e),
            }
        }
        fine.sort_by(|a, b| a.1 .0.tf.total_cmp(&b.1 .0.tf));
        for (goal, f, family) in fine {
            match finish(robot, xa, &goal, f, family, s, &mut total) {
                Ok(mut o) => {
                    o.total_iterations = total;
                    return Ok(o);
                }
                Err(e) => last_err = Some(e),
            }
        }
    } else {
        for (goal, t, family) in candidates {
            let done = refine_at_nodes(robot, xa, &goal, t, s, &mut total)
                .and_then(|f| finish(robot, xa, &goal, f, family, s, &mut total));
            match done {
                Ok(o) => return Ok(o),
                Err(e) => last_err = Some(e),
            }
        }
    }
    if let Some(e) = last_err {
        return Err(e);
    }
    Err(if counts[1] > 0 {
        SolveError::MaxIterations(s.max_iterations)
    } else if counts[2] > 0 && counts[0] == 0 {
        SolveError::NumericalError(last_numerical)
    } else {
        SolveError::Infeasible("every guess converged to an infeasible point".into())
    })
}

/// A coarse solution refined at `s.nodes` nodes: the trajectory and its
/// SCvx iterations (added to `total`).
fn refine_at_nodes<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    goal: &[f64; NX],
    coarse: Trajectory<NX, NU>,
    s: &Settings,
    total: &mut usize,
) -> Result<(Trajectory<NX, NU>, usize), SolveError> {
    match scvx(robot, xa, goal, coarse.resample(s.nodes), s, s.defect_tol) {
        RunEnd::Converged(t, it) => {
            *total += it;
            Ok((t, it))
        }
        RunEnd::Numerical(e) => Err(SolveError::NumericalError(e)),
        RunEnd::MaxIterations(_) => Err(SolveError::MaxIterations(s.max_iterations)),
        RunEnd::Infeasible => Err(SolveError::Infeasible(
            "the refined solve lost feasibility".into(),
        )),
    }
}

/// The optimum of an N-node solution `fine`: re-integrated and checked
/// as it is without the 2N check; with it, re-solved at 2N - 1 nodes, its
/// tf required within 1 % and the finer solution kept.
fn finish<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    goal: &[f64; NX],
    fine: (Trajectory<NX, NU>, usize),
    family: String,
    s: &Settings,
    total: &mut usize,
) -> Result<Optimum<NX, NU>, SolveError> {
    if !s.refine_check {
        let reached = check_feasible(robot, &fine.0, goal).map_err(SolveError::NumericalError)?;
        return Ok(Optimum {
            traj: fine.0,
            iterations: fine.1,
            total_iterations: *total,
            reached,
            tf_fine: None,
            family,
        });
    }
    // The 2N - 1 node grid contains the N-node grid (every other node),
    // so the finer solution, 16x more accurate (O(h^4)), is what is kept
    // (on the N nodes) and re-integrated: open-loop unstable motions
    // (a reversing trailer) amplify the transcription error.
    let fine2 = match scvx(
        robot,
        xa,
        goal,
        fine.0.resample(2 * s.nodes - 1),
        s,
        s.defect_tol,
    ) {
        RunEnd::Converged(t2, it) => {
            *total += it;
            if (t2.tf - fine.0.tf).abs() > 0.01 * fine.0.tf {
                return Err(SolveError::NumericalError(format!(
                    "tf {:.4} s at {} nodes but {:.4} s at {}",
                    fine.0.tf,
                    s.nodes,
                    t2.tf,
                    2 * s.nodes - 1
                )));
            }
            t2
        }
        _ => {
            return Err(SolveError::NumericalError(
                "the 2N check did not converge".into(),
            ))
        }
    };
    let reached = check_feasible(robot, &fine2, goal).map_err(SolveError::NumericalError)?;
    let traj = Trajectory {
        x: fine2.x.iter().step_by(2).copied().collect(),
        u: fine2.u.iter().step_by(2).copied().collect(),
        um: fine2.u.iter().skip(1).step_by(2).copied().collect(),
        tf: fine2.tf,
    };
    Ok(Optimum {
        traj,
        iterations: fine.1,
        total_iterations: *total,
        reached,
        tf_fine: Some(fine2.tf),
        family,
    })
}

fn validate<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    x: &[f64; NX],
    what: &str,
) -> Result<(), SolveError> {
    let b = robot.state_bounds();
    for i in 0..NX {
        if !x[i].is_finite() {
            return Err(SolveError::InvalidInput(format!(
                "{what} {} is not finite",
                D::STATE_NAMES[i]
            )));
        }
        let inside = x[i] >= b[i].0 as f64 && x[i] <= b[i].1 as f64;
        if !(is_wrapped(D::KINDS[i]) || inside) {
            return Err(SolveError::InvalidInput(format!(
                "{what} {} = {} is outside [{}, {}]",
                D::STATE_NAMES[i],
                x[i],
                b[i].0,
                b[i].1
            )));
        }
    }
    Ok(())
}

/// Wall time of a closure, seconds.
pub fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let r = f();
    (r, t.elapsed().as_secs_f64())
}

#[cfg(test)]
mod tests;
