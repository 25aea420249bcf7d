use super::refine::RefineSettings;
use super::step::held_in_bounds;
use super::*;
use crate::edge::{Controls, Steer};
use crate::integrate::Propagator;
use crate::robot::Dubins;
use crate::robot::Dynamics;
use crate::space::in_bounds;
use crate::space::{distance, normalize};
use crate::Real;

/// Along the x axis: full throttle until braking distance, then brake.
struct BangBang;
impl Policy<4, 2> for BangBang {
    fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
        let d = g[0] - x[0];
        let v = x[3];
        let a = if d > v * v / 2.0 + 0.05 * v.abs() {
            1.0
        } else {
            -1.0
        };
        [
            if d.abs() < 0.02 && v.abs() < 0.05 {
                0.0
            } else {
                a
            },
            0.0,
        ]
    }
}

/// [`BangBang`] that stops `short` metres before its goal, counting its
/// calls.
struct Short {
    short: Real,
    calls: usize,
}
impl Policy<4, 2> for Short {
    fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
        self.calls += 1;
        let mut g = *g;
        g[0] -= self.short;
        BangBang.control(x, &g)
    }
}

#[test]
fn retargeting_corrects_a_systematic_miss() {
    let (d, p) = (Dubins::default(), Propagator::default());
    let goal = [4.0, 0.0, 0.0, 0.0];
    let run = |short: Real, retarget: u8| {
        let st = SteerSettings {
            retarget,
            ..SteerSettings::default()
        };
        let mut pol = Short { short, calls: 0 };
        let r = rollout(
            &Steering {
                robot: d,
                prop: p,
                settings: st,
            },
            &mut pol,
            &[0.0; 4],
            &goal,
        )
        .unwrap();
        let miss = distance(&d, r.states.last().unwrap(), &goal);
        (r, miss, pol.calls)
    };
    // Stopping 0.8 m short: one rollout misses by about that; moving
    // the aim by the miss lands within mu, and the reward says so.
    let (r0, miss0, _) = run(0.8, 0);
    let (r2, miss2, _) = run(0.8, 2);
    assert!(miss0 > 0.6, "{miss0}");
    assert!(miss2 < 0.2, "{miss2}");
    assert!(r2.reward > r0.reward);
    // The kept controls replay onto the kept end.
    let mut x = [0.0; 4];
    for s in &r2.controls {
        x = p.propagate(&d, &x, &s.u, s.steps as u32);
    }
    assert!(distance(&d, &x, r2.states.last().unwrap()) < 1e-4);
    // A rollout that arrives (within mu) is not rolled out again.
    let (a0, _, calls0) = run(0.0, 0);
    let (a3, _, calls3) = run(0.0, 3);
    assert_eq!((a0, calls0), (a3, calls3));
}

/// [`BangBang`], but 0.8 m short when its goal lies to its left: not
/// mirror-equivariant.
struct Lopsided;
impl Policy<4, 2> for Lopsided {
    fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
        let short = if g[1] > x[1] { 0.8 } else { 0.0 };
        Short { short, calls: 0 }.control(x, g)
    }
}

#[test]
fn symmetric_images_steer_where_the_policy_misses() {
    let (d, p) = (Dubins::default(), Propagator::default());
    let run = |pol: &mut dyn Policy<4, 2>, symmetric: bool, goal: &[Real; 4]| {
        let st = SteerSettings {
            symmetric,
            ..SteerSettings::default()
        };
        struct Dyn<'a>(&'a mut dyn Policy<4, 2>);
        impl Policy<4, 2> for Dyn<'_> {
            fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
                self.0.control(x, g)
            }
        }
        rollout(
            &Steering {
                robot: d,
                prop: p,
                settings: st,
            },
            &mut Dyn(pol),
            &[0.0; 4],
            goal,
        )
        .unwrap()
    };
    // The goal a hair to the left: the policy stops short, its mirror
    // image (which sees the goal to its right) arrives, and is kept.
    let goal = [4.0, 0.001, 0.0, 0.0];
    let plain = run(&mut Lopsided, false, &goal);
    let sym = run(&mut Lopsided, true, &goal);
    let miss = |r: &Rollout<4, 2>| distance(&d, r.states.last().unwrap(), &goal);
    assert!(miss(&plain) > 0.6, "{}", miss(&plain));
    assert!(miss(&sym) < 0.2, "{}", miss(&sym));
    assert!(sym.reward > plain.reward);
    // Its controls drive the robot itself (not its image) to the end.
    let mut x = [0.0; 4];
    for s in &sym.controls {
        x = p.propagate(&d, &x, &s.u, s.steps as u32);
    }
    assert!(distance(&d, &x, sym.states.last().unwrap()) < 1e-4);
    // Mirrored, the query is the policy's good side: nothing to gain,
    // and an equivariant policy's image ties and the rollout stands.
    let right = [4.0, -0.001, 0.0, 0.0];
    assert_eq!(
        run(&mut Lopsided, true, &right),
        run(&mut Lopsided, false, &right)
    );
    assert_eq!(
        run(&mut BangBang, true, &goal),
        run(&mut BangBang, false, &goal)
    );
}

/// The images are rolled out on demand: not when the policy's own rollout
/// ends within `mu` (the call costs one rollout, the same as without
/// images), and when it misses.
#[test]
fn images_are_rolled_out_only_when_the_policy_misses() {
    let (d, p) = (Dubins::default(), Propagator::default());
    let goal = [4.0, 0.001, 0.0, 0.0];
    let run = |short: Real, symmetric: bool| {
        let st = SteerSettings {
            symmetric,
            ..SteerSettings::default()
        };
        let mut pol = Short { short, calls: 0 };
        let steering = Steering {
            robot: d,
            prop: p,
            settings: st,
        };
        let r = rollout(&steering, &mut pol, &[0.0; 4], &goal).unwrap();
        (r, pol.calls)
    };
    let (arrives, calls) = run(0.0, true);
    assert!(distance(&d, arrives.states.last().unwrap(), &goal) <= 0.2);
    assert_eq!((arrives, calls), run(0.0, false));
    // Short of the goal on both sides: the image is rolled out too (and,
    // no better, not kept).
    let ((sym, with), (plain, without)) = (run(0.8, true), run(0.8, false));
    assert!(with > without, "{with} against {without} policy calls");
    assert_eq!(sym, plain);
    // Within mu but not within a tenth of the start's distance: not
    // arrived, the image is rolled out too.
    let near = [1.0, 0.001, 0.0, 0.0];
    let st = |symmetric| Steering {
        robot: d,
        prop: p,
        settings: SteerSettings {
            symmetric,
            ..SteerSettings::default()
        },
    };
    let mut calls = [0; 2];
    for (k, sym) in [true, false].into_iter().enumerate() {
        let mut pol = Short {
            short: 0.15,
            calls: 0,
        };
        let r = rollout(&st(sym), &mut pol, &[0.0; 4], &near).unwrap();
        let miss = distance(&d, r.states.last().unwrap(), &near);
        assert!(miss > 0.1 && miss <= 0.2, "{miss}");
        calls[k] = pol.calls;
    }
    assert!(calls[0] > calls[1], "{calls:?}");
}

/// A policy with a fixed estimate of the optimal time (a cost-to-go).
struct Estimated<P> {
    inner: P,
    t: Real,
}
impl<P: Policy<4, 2>> Policy<4, 2> for Estimated<P> {
    fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
        self.inner.control(x, g)
    }
    fn time_to(&mut self, _: &[Real; 4], _: &[Real; 4]) -> Option<Real> {
        Some(self.t)
    }
}

/// With the policy's estimate of the optimal time: a miss whose target the
/// estimate puts beyond the rollout's steps rolls no image, nor does an
/// arrival about as fast as estimated; a slow arrival does.
#[test]
fn the_estimate_decides_when_an_image_can_pay() {
    let (d, p) = (Dubins::default(), Propagator::default());
    let goal = [4.0, 0.001, 0.0, 0.0];
    let run = |short: Real, t: Real, symmetric: bool| {
        let st = SteerSettings {
            symmetric,
            ..SteerSettings::default()
        };
        let mut pol = Estimated {
            inner: Short { short, calls: 0 },
            t,
        };
        let steering = Steering {
            robot: d,
            prop: p,
            settings: st,
        };
        let r = rollout(&steering, &mut pol, &[0.0; 4], &goal).unwrap();
        (r, pol.inner.calls)
    };
    let horizon = SteerSettings::default().steps as Real * p.tau;
    let calls = |short, t, sym| run(short, t, sym).1;
    // A miss: the image within the horizon, none beyond it.
    assert!(calls(0.8, 3.0, true) > calls(0.8, 3.0, false));
    assert_eq!(
        calls(0.8, 1.5 * horizon, true),
        calls(0.8, 1.5 * horizon, false)
    );
    // "Unreachable" (an infinite estimate) is the policy's own miss: the
    // image may arrive.
    let inf = Real::INFINITY;
    assert!(calls(0.8, inf, true) > calls(0.8, inf, false));
    // An arrival (about 4 s): none when the estimate says so, one when the
    // arrival took far longer than estimated.
    let (r, _) = run(0.0, 4.0, false);
    assert!(distance(&d, r.states.last().unwrap(), &goal) <= 0.2);
    assert_eq!(calls(0.0, r.duration, true), calls(0.0, r.duration, false));
    assert!(calls(0.0, 0.5 * r.duration, true) > calls(0.0, 0.5 * r.duration, false));
}

/// One `SteerWork` reused across queries (corrections, images and the
/// backwards candidates all on) gives each query's fresh result, and a
/// query with nothing to steer returns `None`, not the last result.
#[test]
fn steer_work_is_reused_without_leftovers() {
    let (d, p) = (Dubins::default(), Propagator::default());
    let st = SteerSettings {
        retarget: 2,
        reversed: true,
        ..SteerSettings::default()
    };
    let goals = [
        [4.0, 0.001, 0.0, 0.0],
        [-3.0, 0.5, 0.0, 0.0],
        [1.0, -0.2, 0.3, 0.5],
    ];
    let mut work = SteerWork::<4, 2>::new();
    for g in &goals {
        let fresh = rollout(
            &Steering {
                robot: d,
                prop: p,
                settings: st,
            },
            &mut Lopsided,
            &[0.0; 4],
            g,
        )
        .unwrap();
        let reused = rollout_in(
            &Steering {
                robot: d,
                prop: p,
                settings: st,
            },
            &mut Lopsided,
            &[0.0; 4],
            g,
            &mut |_| true,
            &mut work,
        );
        assert_eq!(reused.map(|r| r.clone()), Some(fresh));
    }
    let none = rollout_in(
        &Steering {
            robot: d,
            prop: p,
            settings: st,
        },
        &mut Lopsided,
        &[0.0; 4],
        &[0.0; 4],
        &mut |_| true,
        &mut work,
    );
    assert!(none.is_none());
}

/// An ensemble keeps the best reward over its members' candidates; a
/// one-member ensemble is the policy alone;
/// `PolicySteer` refuses more than `MAX_ENSEMBLE` members.
#[test]
fn an_ensemble_keeps_its_best_members_rollout() {
    let (d, p) = (Dubins::default(), Propagator::default());
    let st = SteerSettings {
        symmetric: false,
        ..SteerSettings::default()
    };
    // Two policies as one type: each stops `short` before the goal.
    let goal = [4.0, 0.0, 0.0, 0.0];
    let mut work = SteerWork::<4, 2>::new();
    let mut run = |members: &mut [Short]| {
        rollout_ensemble_in(
            &Steering {
                robot: d,
                prop: p,
                settings: st,
            },
            members,
            &[0.0; 4],
            &goal,
            &mut |_| true,
            &mut work,
        )
        .map(|r| r.clone())
        .unwrap()
    };
    let alone = |short: Real| {
        rollout(
            &Steering {
                robot: d,
                prop: p,
                settings: st,
            },
            &mut Short { short, calls: 0 },
            &[0.0; 4],
            &goal,
        )
        .unwrap()
    };
    let (far, near) = (alone(0.8), alone(0.0));
    assert!(near.reward > far.reward);
    assert_eq!(
        run(&mut [Short {
            short: 0.8,
            calls: 0
        }]),
        far
    );
    // The better member wins in either order.
    let both = [
        Short {
            short: 0.8,
            calls: 0,
        },
        Short {
            short: 0.0,
            calls: 0,
        },
    ];
    let mut ab = both.map(|s| Short { calls: 0, ..s });
    assert_eq!(run(&mut ab), near);
    assert!(ab.iter().all(|s| s.calls > 0), "every member rolled out");
    ab.reverse();
    assert_eq!(run(&mut ab), near);
    let steer = PolicySteer::<_, _, 4, 2>::new(
        d,
        Short {
            short: 0.8,
            calls: 0,
        },
        p,
        st,
    )
    .unwrap();
    let many = (0..MAX_ENSEMBLE).map(|_| Short {
        short: 0.0,
        calls: 0,
    });
    assert!(steer.with_others(many).is_err());
    let steer = PolicySteer::<_, _, 4, 2>::new(
        d,
        Short {
            short: 0.8,
            calls: 0,
        },
        p,
        st,
    )
    .unwrap();
    let mut steer = steer
        .with_others([Short {
            short: 0.0,
            calls: 0,
        }])
        .unwrap();
    let mut out: Controls<2> = Controls::new();
    assert!(steer.steer(&[0.0; 4], &goal, &mut out));
    assert_eq!(out, near.controls);
}

/// Bang-bang along x both ways, 0.8 m short of goals ahead (+x).
struct ShortAhead;
impl Policy<4, 2> for ShortAhead {
    fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
        let d = g[0] - x[0] - if g[0] > x[0] { 0.8 } else { 0.0 };
        let v = x[3];
        let a = if d.abs() > v * v / 2.0 + 0.05 * v.abs() {
            d.signum()
        } else {
            -v.signum()
        };
        [
            if d.abs() < 0.02 && v.abs() < 0.05 {
                0.0
            } else {
                a
            },
            0.0,
        ]
    }
}

#[test]
fn steering_backwards_in_time_replays_from_the_start() {
    let (d, p) = (Dubins::default(), Propagator::default());
    let goal = [4.0, 0.0, 0.0, 0.0];
    let run = |reversed: bool| {
        let st = SteerSettings {
            symmetric: false,
            reversed,
            ..SteerSettings::default()
        };
        rollout(
            &Steering {
                robot: d,
                prop: p,
                settings: st,
            },
            &mut ShortAhead,
            &[0.0; 4],
            &goal,
        )
        .unwrap()
    };
    // Forward the policy stops short; the reversed query (from the
    // goal back to the start, driven in reverse) it drives exactly, and
    // that rollout run backwards from the start arrives.
    let (fwd, rev) = (run(false), run(true));
    let miss = |r: &Rollout<4, 2>| distance(&d, r.states.last().unwrap(), &goal);
    assert!(miss(&fwd) > 0.6, "{}", miss(&fwd));
    assert!(miss(&rev) < 0.2, "{}", miss(&rev));
    assert!(rev.reward > fwd.reward);
    assert!(rev.states.iter().all(|x| x[3] >= -1e-3), "driven forwards");
    let mut x = [0.0; 4];
    for s in &rev.controls {
        x = p.propagate(&d, &x, &s.u, s.steps as u32);
    }
    assert!(distance(&d, &x, rev.states.last().unwrap()) < 1e-4);
    assert_eq!(
        rev.controls.iter().map(|s| s.steps as usize).sum::<usize>(),
        rev.states.len()
    );
}

#[test]
fn rollout_stops_at_the_goal() {
    let d = Dubins::default();
    let p = Propagator::default();
    let r = rollout(
        &Steering {
            robot: d,
            prop: p,
            settings: SteerSettings::default(),
        },
        &mut BangBang,
        &[0.0; 4],
        &[4.0, 0.0, 0.0, 0.0],
    )
    .unwrap();
    // Bang-bang rest to rest over 4 m takes 4 s; the reward cuts the
    // rollout (10 s long) near there instead of running on.
    assert!((r.duration - 4.0).abs() < 0.3, "{}", r.duration);
    let end = r.states.last().unwrap();
    assert!(distance(&d, end, &[4.0, 0.0, 0.0, 0.0]) < 0.2, "{end:?}");
    assert_eq!(
        r.controls.iter().map(|s| s.steps as usize).sum::<usize>(),
        r.states.len()
    );
    // Replaying the controls lands on the recorded end state.
    let mut x = [0.0; 4];
    for s in &r.controls {
        x = p.propagate(&d, &x, &s.u, s.steps as u32);
    }
    assert!(distance(&d, &x, end) < 1e-4);
}

#[test]
fn bounded_step_holds_speed_bounds() {
    use crate::robot::{Quadrotor, Trailer};
    let p = Propagator::default();
    // Trailer at 0.99 m/s, full throttle and some steering: the speed
    // stops at its bound; the steering moves only a little (it keeps
    // the heading where the policy's control would have put it).
    let t = Trailer::default();
    let x = [0.0, 0.0, 0.3, 0.99, 0.2];
    let (y, u) = bounded_step(&t, &p, &x, [1.0, 0.15]);
    assert!(in_bounds(&t, &y) && y[3] > 0.995, "{y:?}");
    assert!(u[0] < 0.3 && (u[1] - 0.15).abs() < 0.05, "{u:?}");
    // A step that stays inside is not touched.
    let (y2, u2) = bounded_step(&t, &p, &x, [-1.0, 0.15]);
    assert_eq!(u2, [-1.0, 0.15]);
    assert_eq!(y2, {
        let mut y = p.propagate(&t, &x, &[-1.0, 0.15], 1);
        normalize::<Trailer, 5, 2>(&mut y);
        y
    });
    // Quadrotor climbing at 0.99 m/s on full thrust: the climb rate stops
    // at 1 m/s and, the thrusts being equal, no torque appears.
    let q = Quadrotor::default();
    let mut x = [0.0; 12];
    x[2] = 2.0;
    x[5] = 0.99;
    let (y, u) = bounded_step(&q, &p, &x, [10.0; 4]);
    assert!(in_bounds(&q, &y) && y[5] > 0.99, "{y:?}");
    assert!(
        u.iter().all(|&v| (v - u[0]).abs() < 1e-3 && v < 10.0),
        "{u:?}"
    );
    assert!(y[9].abs() < 1e-4 && y[10].abs() < 1e-4 && y[11].abs() < 1e-4);
    // Three motors already at their minimum (an aggressive turn while
    // climbing, met in a rollout): only the fourth can give, and does.
    let x = [
        1.68, -3.22, 1.45, 2.27, 0.38, 0.9998, 0.015, 0.344, 0.303, -0.157, -1.49, -0.313,
    ];
    let lo = q.control_bounds()[0].0;
    let (y, u) = bounded_step(&q, &p, &x, [lo, lo, lo, 7.04]);
    assert!(in_bounds(&q, &y), "{y:?}");
    assert!(u[..3].iter().all(|&v| v == lo) && u[3] < 7.04, "{u:?}");
}

/// Pitch hard and keep climbing: the kind of control that takes a
/// quadrotor past its bounds a few steps later, not in the next one.
struct Reckless;
impl Policy<12, 4> for Reckless {
    fn control(&mut self, _x: &[Real; 12], _g: &[Real; 12]) -> [Real; 4] {
        [4.2, 3.3, 2.6, 3.3]
    }
}

#[test]
fn safety_filter_keeps_a_reckless_quadrotor_within_bounds() {
    use crate::robot::Quadrotor;
    let (q, p) = (Quadrotor::default(), Propagator::default());
    let mut hover = [0.0; 12];
    hover[2] = 2.5;
    let goal = hover;
    let held = |x: &[Real; 12]| held_in_bounds(&q, x);
    // The one-step projection alone lets it leave the bounds ...
    let mut onestep = SteerSettings {
        lookahead: 0,
        ..Default::default()
    };
    let mut x = hover;
    let mut left = false;
    for _ in 0..100 {
        x = policy_step(
            &Steering {
                robot: q,
                prop: p,
                settings: onestep,
            },
            &mut Reckless,
            &x,
            &goal,
        )
        .0;
        left |= !held(&x);
    }
    assert!(left, "{x:?}");
    // ... the filter keeps every state of the same 100 steps within
    // them, and lets the policy act on some steps (it is not the
    // backup controller throughout).
    onestep.lookahead = 60;
    let mut x = hover;
    let mut untouched = 0;
    for _ in 0..100 {
        let (y, u) = policy_step(
            &Steering {
                robot: q,
                prop: p,
                settings: onestep,
            },
            &mut Reckless,
            &x,
            &goal,
        );
        assert!(held(&y), "{y:?}");
        untouched += (u == Reckless.control(&x, &goal)) as usize;
        x = y;
    }
    assert!(untouched > 5, "{untouched}");
}

/// Holds hover and turns toward the goal's yaw with a PD law, but only
/// when the yaw error it is shown is within pi/2 (beyond, it has learned
/// nothing and only hovers), recording the largest error it was shown.
struct SmallTurns {
    largest: Real,
}
impl Policy<12, 4> for SmallTurns {
    fn control(&mut self, x: &[Real; 12], g: &[Real; 12]) -> [Real; 4] {
        let e = crate::space::wrap_angle(g[8] - x[8]);
        self.largest = self.largest.max(e.abs());
        let h = crate::robot::Quadrotor::default().hover_thrust();
        let d = if e.abs() <= core::f32::consts::FRAC_PI_2 {
            (4.0 * e - 6.0 * x[11]).clamp(-0.9, 0.9)
        } else {
            0.0
        };
        [h + d, h - d, h + d, h - d]
    }
}

/// The carrot: a policy that turns only by what it learned reaches a half
/// turn when it is shown the goal's yaw error limited to `carrot`, never
/// more, while the reward is measured against the goal itself; without
/// the carrot it is shown the whole error and never turns.
#[test]
fn the_carrot_turns_a_small_turn_policy_to_any_heading() {
    use crate::robot::Quadrotor;
    let (q, p) = (Quadrotor::default(), Propagator::default());
    let mut xa = [0.0; 12];
    xa[2] = 2.5;
    let mut xb = xa;
    xb[8] = 3.0;
    let run = |carrot: Real| {
        let steering = Steering {
            robot: q,
            prop: p,
            settings: SteerSettings {
                steps: 400,
                carrot,
                symmetric: false,
                ..SteerSettings::default()
            },
        };
        let mut pol = SmallTurns { largest: 0.0 };
        let r = rollout(&steering, &mut pol, &xa, &xb).unwrap();
        let end = *r.states.last().unwrap();
        let (ds, df) = (distance(&q, &xa, &xb), distance(&q, &end, &xb));
        // The cut's reward is the true goal's.
        let want = steering.settings.reward(ds, df, r.duration);
        assert!((r.reward - want).abs() < 1e-4, "{} {want}", r.reward);
        (df / ds, pol.largest)
    };
    let (miss, largest) = run(core::f32::consts::FRAC_PI_4);
    assert!(miss < 0.1, "{miss}");
    assert!(largest <= core::f32::consts::FRAC_PI_4 + 1e-5, "{largest}");
    let (miss, largest) = run(Real::INFINITY);
    assert!(miss > 0.9, "{miss}");
    assert!((largest - 3.0).abs() < 1e-3, "{largest}");
    // Inside a planner, no carrot.
    let planner = SteerSettings::default().for_planner(0.25, 80);
    assert_eq!(planner.carrot, Real::INFINITY);
}

/// A robot without a goal limit (the car) rolls out the same whatever
/// the carrot.
#[test]
fn the_carrot_changes_nothing_for_a_robot_without_a_goal_limit() {
    let (d, p) = (Dubins::default(), Propagator::default());
    let run = |carrot: Real| {
        let steering = Steering {
            robot: d,
            prop: p,
            settings: SteerSettings {
                carrot,
                ..SteerSettings::default()
            },
        };
        rollout(&steering, &mut BangBang, &[0.0; 4], &[4.0, 0.0, 3.0, 0.0]).unwrap()
    };
    assert_eq!(run(0.1), run(Real::INFINITY));
}

#[test]
fn safety_filter_is_the_projection_without_a_recovery_or_danger() {
    use crate::robot::{Quadrotor, Trailer};
    let p = Propagator::default();
    // No recovery controller (the trailer): exactly bounded_step.
    let t = Trailer::default();
    let x = [0.0, 0.0, 0.3, 0.99, 0.2];
    assert_eq!(
        safe_step(&t, &p, &x, [1.0, 0.15], 20),
        bounded_step(&t, &p, &x, [1.0, 0.15])
    );
    // A gentle step from hover: untouched.
    let q = Quadrotor::default();
    let mut x = [0.0; 12];
    x[2] = 2.0;
    let u = [3.0, 2.95, 2.9, 2.95];
    assert_eq!(safe_step(&q, &p, &x, u, 20), bounded_step(&q, &p, &x, u));
    // Look-ahead 0: the projection.
    let u = [4.2, 3.3, 2.6, 3.3];
    assert_eq!(safe_step(&q, &p, &x, u, 0), bounded_step(&q, &p, &x, u));
}

#[test]
fn degenerate_queries_and_settings() {
    let d = Dubins::default();
    let p = Propagator::default();
    assert!(rollout(
        &Steering {
            robot: d,
            prop: p,
            settings: SteerSettings::default()
        },
        &mut BangBang,
        &[1.0; 4],
        &[1.0; 4]
    )
    .is_none());
    let bad = SteerSettings {
        steps: 0,
        ..SteerSettings::default()
    };
    assert!(bad.validate().is_err());
    let bad = SteerSettings {
        mu: f32::NAN,
        ..SteerSettings::default()
    };
    assert!(bad.validate().is_err());
    for carrot in [0.0, -1.0, f32::NAN] {
        let bad = SteerSettings {
            carrot,
            ..SteerSettings::default()
        };
        assert!(bad.validate().is_err(), "{carrot}");
    }
    let no_carrot = SteerSettings {
        carrot: f32::INFINITY,
        ..SteerSettings::default()
    };
    assert!(no_carrot.validate().is_ok());
}

/// `refining_only_toward` refines the steer calls toward its state (the
/// planner's goal) and leaves the others as the rollout made them.
#[test]
fn refinement_only_toward_the_goal() {
    let (d, p) = (Dubins::default(), Propagator::default());
    let (goal, other) = ([4.0, 0.0, 0.0, 0.0], [3.0, 0.0, 0.0, 0.0]);
    let refine = RefineSettings {
        iterations: 10,
        tolerance: 0.01,
        shorten: 0,
    };
    // 0: unrefined, 1: every call refined, 2: only toward the goal.
    let miss = |to: &[Real; 4], mode: u8| {
        let pol = Short {
            short: 0.5,
            calls: 0,
        };
        let mut s = PolicySteer::new(d, pol, p, SteerSettings::default()).unwrap();
        if mode > 0 {
            s = s.with_refine(refine);
        }
        if mode == 2 {
            s = s.refining_only_toward(goal);
        }
        let mut out: Controls<2> = Controls::new();
        assert!(s.steer(&[0.0; 4], to, &mut out));
        let mut x = [0.0; 4];
        for seg in &out {
            x = p.propagate(&d, &x, &seg.u, seg.steps as u32);
        }
        distance(&d, &x, to)
    };
    for to in [goal, other] {
        assert!(miss(&to, 1) < 0.8 * miss(&to, 0), "{to:?}");
    }
    assert_eq!(miss(&goal, 2), miss(&goal, 1));
    assert_eq!(miss(&other, 2), miss(&other, 0));
}

#[test]
fn policy_steer_refuses_settings_that_cannot_steer() {
    let bad = SteerSettings {
        mu: Real::NAN,
        ..SteerSettings::default()
    };
    assert!(bad.validate().is_err());
    let s = PolicySteer::<_, _, 4, 2>::new(
        Dubins::default(),
        Short {
            short: 0.8,
            calls: 0,
        },
        Propagator::default(),
        bad,
    );
    assert!(s.is_err());
}

/// A model blob for `D` with random weights (hidden layers of 32, both
/// arithmetics), for comparing steering code paths on a real network.
fn random_blob<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    seed: u64,
) -> std::vec::Vec<u8> {
    use crate::mlp::Dense;
    use crate::model::{encode as encode_blob, ModelHeader};
    use crate::policy::{input_len, ENCODING};
    use std::vec;
    use std::vec::Vec;
    let mut rng = crate::rng::Rng::new(seed);
    let n = input_len::<D, NX, NU>(ENCODING).unwrap();
    let widths = [n, 32, 32, NU];
    let (mut f, mut q) = (Vec::new(), Vec::new());
    for w in widths.windows(2) {
        let (i, o) = (w[0], w[1]);
        let start = f.len();
        f.resize(start + Dense::byte_len(i, o), 0);
        for c in f[start..].chunks_exact_mut(4) {
            c.copy_from_slice(&(0.6 * rng.normal() / (i as f32).sqrt()).to_le_bytes());
        }
        for _ in 0..i * o {
            q.push((rng.normal() * 40.0).clamp(-127.0, 127.0) as i8 as u8);
        }
        let mult = (2.0 / (40.0 * (i as f64).sqrt()) * (1u64 << 24) as f64) as i32;
        for _ in 0..o {
            q.extend(mult.to_le_bytes());
        }
        for _ in 0..o {
            q.extend(((rng.normal() * 400.0) as i32).to_le_bytes());
        }
    }
    let h = ModelHeader {
        robot: D::NAME,
        widths: widths.iter().map(|&w| w as u16).collect(),
        encoding: ENCODING,
        input_mean: heapless::Vec::from_slice(&vec![0.0; n]).unwrap(),
        input_scale: heapless::Vec::from_slice(&vec![0.5; n]).unwrap(),
        tau: 0.05,
        substeps: 2,
        steps: 60,
        alpha: 10.0,
        beta: 5.0,
        mu: 0.6,
        q_bits: 8,
        align: &[],
        f32_weights: &f,
        q_weights: &q,
    };
    let mut buf: Vec<u8> = vec![0; 1 << 16];
    let len = encode_blob(&h, &mut buf).unwrap();
    buf.truncate(len);
    buf
}

fn same_rollout<const NX: usize, const NU: usize>(
    a: &Rollout<NX, NU>,
    b: &Rollout<NX, NU>,
) -> bool {
    let bits = |v: &[Real]| v.iter().map(|x| x.to_bits()).collect::<std::vec::Vec<_>>();
    a.controls.len() == b.controls.len()
        && a.controls
            .iter()
            .zip(&b.controls)
            .all(|(s, t)| s.steps == t.steps && bits(&s.u) == bits(&t.u))
        && a.states.len() == b.states.len()
        && a.states
            .iter()
            .zip(&b.states)
            .all(|(s, t)| bits(s) == bits(t))
        && a.duration.to_bits() == b.duration.to_bits()
        && a.reward.to_bits() == b.reward.to_bits()
}

/// Lockstep rollouts (a [`SteerScratch`]'s tracks, batched forward passes)
/// give exactly the rollouts one after the other (a bare [`SteerWork`]):
/// random networks in both arithmetics, with images, backwards candidates,
/// corrections and an obstacle, an ensemble of two.
fn lockstep_is_sequential<D: Dynamics<NX, NU> + Default, const NX: usize, const NU: usize>(
    queries: usize,
) {
    use crate::policy::{load_model, MlpPolicy};
    let (b1, b2) = (random_blob::<D, NX, NU>(1), random_blob::<D, NX, NU>(2));
    let (m1, m2) = (
        load_model::<D, NX, NU>(&b1).unwrap(),
        load_model::<D, NX, NU>(&b2).unwrap(),
    );
    let robot = D::default();
    let mut rng = crate::rng::Rng::new(77);
    let mut seq = std::boxed::Box::new(SteerWork::<NX, NU>::new());
    let mut lock = std::boxed::Box::new(SteerScratch::<NX, NU>::new());
    let (mut compared, mut kept) = (0, 0);
    for q in 0..queries {
        let sample = |rng: &mut crate::rng::Rng| -> [Real; NX] {
            let b = robot.state_bounds();
            let mut x: [Real; NX] =
                core::array::from_fn(|i| rng.uniform(0.5 * b[i].0, 0.5 * b[i].1));
            normalize::<D, NX, NU>(&mut x);
            x
        };
        let (xa, xb) = (sample(&mut rng), sample(&mut rng));
        let settings = SteerSettings {
            steps: 60,
            mu: 0.6,
            retarget: (q % 3) as u8,
            symmetric: q % 4 != 3,
            reversed: q % 2 == 1,
            lookahead: if q % 5 == 0 { 0 } else { 20 },
            ..SteerSettings::default()
        };
        let steering = Steering {
            robot,
            prop: m1.header.propagator(),
            settings,
        };
        for fixed in [false, true] {
            let mut ps = [
                MlpPolicy::new(robot, &m1, fixed).unwrap(),
                MlpPolicy::new(robot, &m2, fixed).unwrap(),
            ];
            let members = 1 + q % 2;
            // An obstacle: half the plane beyond x = 1 (some rollouts end on it).
            let mut calls = [0usize; 2];
            let a = rollout_ensemble_in(
                &steering,
                ps[..members].iter_mut(),
                &xa,
                &xb,
                &mut |x| {
                    calls[0] += 1;
                    x[0] < 1.0
                },
                &mut seq,
            )
            .cloned();
            let b = steer_policies(
                &steering,
                None,
                ps[..members].iter_mut(),
                &xa,
                &xb,
                &mut |x| {
                    calls[1] += 1;
                    x[0] < 1.0
                },
                &mut lock,
            )
            .cloned();
            assert_eq!(calls[0], calls[1], "query {q}: valid() calls");
            match (&a, &b) {
                (Some(a), Some(b)) => {
                    assert!(
                        same_rollout(a, b),
                        "query {q} fixed {fixed}: {a:?}\nvs {b:?}"
                    );
                    kept += 1;
                }
                (None, None) => {}
                _ => panic!("query {q} fixed {fixed}: {a:?} vs {b:?}"),
            }
            compared += 1;
        }
    }
    assert!(kept * 2 > compared, "{kept} of {compared} steered");
}

#[test]
fn lockstep_rollouts_are_the_sequential_ones_bit_for_bit() {
    lockstep_is_sequential::<Dubins, 4, 2>(40);
    lockstep_is_sequential::<crate::robot::Trailer, 5, 2>(16);
    lockstep_is_sequential::<crate::robot::Quadrotor, 12, 4>(10);
}

/// A policy counting its calls (the steps a rollout took).
struct Counted<P> {
    inner: P,
    calls: usize,
}
impl<P: Policy<NX, NU>, const NX: usize, const NU: usize> Policy<NX, NU> for Counted<P> {
    fn control(&mut self, x: &[Real; NX], g: &[Real; NX]) -> [Real; NU] {
        self.calls += 1;
        self.inner.control(x, g)
    }
}

/// The early stop ([`may_improve`]) leaves every rollout's cut as rolling
/// out to the cap gives it, bit for bit: the reference rolls the policy
/// out for every step with [`policy_step`] and cuts with [`cut`]. Random
/// networks in both arithmetics, targets near and far, under the
/// planner's settings and a model's. Returns the steps the stopped and the
/// full rollouts took.
fn early_stop_is_exact<D: Dynamics<NX, NU> + Default, const NX: usize, const NU: usize>(
    queries: usize,
) -> (usize, usize) {
    use crate::policy::{load_model, MlpPolicy};
    let blob = random_blob::<D, NX, NU>(5);
    let m = load_model::<D, NX, NU>(&blob).unwrap();
    let robot = D::default();
    let mut rng = crate::rng::Rng::new(91);
    let (mut stopped, mut full) = (0, 0);
    for q in 0..queries {
        let b = robot.state_bounds();
        let mut xa: [Real; NX] = core::array::from_fn(|i| rng.uniform(0.5 * b[i].0, 0.5 * b[i].1));
        normalize::<D, NX, NU>(&mut xa);
        // Half the targets within a metre or so of the start.
        let spread = if q % 2 == 0 { 0.1 } else { 0.5 };
        let mut xb: [Real; NX] = core::array::from_fn(|i| {
            (xa[i] + rng.uniform(spread * b[i].0, spread * b[i].1)).clamp(b[i].0, b[i].1)
        });
        normalize::<D, NX, NU>(&mut xb);
        let model = SteerSettings {
            steps: 60,
            mu: 0.6,
            symmetric: false,
            ..SteerSettings::default()
        };
        let settings = if q % 3 == 0 {
            model
        } else {
            model.for_planner(0.25 + 0.1 * (q % 4) as Real, 80)
        };
        let steering = Steering {
            robot,
            prop: m.header.propagator(),
            settings,
        };
        for fixed in [false, true] {
            let mut p = Counted {
                inner: MlpPolicy::new(robot, &m, fixed).unwrap(),
                calls: 0,
            };
            let got = rollout(&steering, &mut p, &xa, &xb);
            stopped += p.calls;
            // The reference: every step to the cap, then the cut.
            let ds = distance(&robot, &xa, &xb);
            let (mut x, mut states, mut us) = (xa, std::vec::Vec::new(), std::vec::Vec::new());
            for _ in 0..settings.steps {
                let (y, u) = policy_step(&steering, &mut p.inner, &x, &xb);
                if y.iter().any(|v| !v.is_finite()) {
                    break;
                }
                x = y;
                states.push(y);
                us.push(u);
            }
            full += states.len();
            let c = cut(
                &settings,
                ds,
                steering.prop.tau,
                states.iter().map(|s| distance(&robot, s, &xb)),
            );
            let Some(r) = got else {
                assert!(
                    states.len() < settings.steps as usize,
                    "query {q}: no rollout"
                );
                continue;
            };
            let k = c.steps;
            assert_eq!(
                r.reward.to_bits(),
                c.reward.to_bits(),
                "query {q} fixed {fixed}"
            );
            assert_eq!(r.states.len(), k, "query {q} fixed {fixed}");
            let bits = |v: &[Real]| v.iter().map(|x| x.to_bits()).collect::<std::vec::Vec<_>>();
            assert!(r
                .states
                .iter()
                .zip(&states)
                .all(|(a, b)| bits(a) == bits(b)));
            let mut want = r.controls.clone();
            super::rollout::merge_steps_into(&us[..k], &mut want).unwrap();
            assert_eq!(r.controls, want, "query {q} fixed {fixed}");
        }
    }
    (stopped, full)
}

#[test]
fn early_stops_leave_every_cut_unchanged() {
    let (s, f) = early_stop_is_exact::<Dubins, 4, 2>(60);
    // The stop saves steps (the random networks mostly miss).
    assert!(s * 10 < f * 9, "dubins: {s} steps against {f}");
    let (s, f) = early_stop_is_exact::<crate::robot::Trailer, 5, 2>(30);
    assert!(s < f, "trailer: {s} steps against {f}");
    let (s, f) = early_stop_is_exact::<crate::robot::Quadrotor, 12, 4>(12);
    assert!(s <= f, "quadrotor: {s} steps against {f}");
}

/// A batch of steering calls ([`Steer::steer_batch`] over a
/// [`SteerScratch`]) gives each call's controls exactly as steering it
/// alone does: random networks in both arithmetics, queries near and far,
/// with and without images, an obstacle; settings it cannot batch are
/// refused, nothing steered.
fn batch_is_single<D: Dynamics<NX, NU> + Default, const NX: usize, const NU: usize>(
    batches: usize,
) {
    use crate::policy::{load_model, MlpPolicy};
    let blob = random_blob::<D, NX, NU>(3);
    let m = load_model::<D, NX, NU>(&blob).unwrap();
    let robot = D::default();
    let mut rng = crate::rng::Rng::new(19);
    let mut steered = 0;
    for q in 0..batches {
        let b = robot.state_bounds();
        let sample = |rng: &mut crate::rng::Rng, spread: Real| -> [Real; NX] {
            let mut x: [Real; NX] =
                core::array::from_fn(|i| rng.uniform(spread * b[i].0, spread * b[i].1));
            normalize::<D, NX, NU>(&mut x);
            x
        };
        let spread = if q % 2 == 0 { 0.1 } else { 0.5 };
        let to = sample(&mut rng, 0.5);
        let queries: std::vec::Vec<([Real; NX], [Real; NX])> = (0..1 + q % STEER_BATCH)
            .map(|_| {
                let mut from = sample(&mut rng, spread);
                for (f, t) in from.iter_mut().zip(&to) {
                    *f += *t;
                }
                normalize::<D, NX, NU>(&mut from);
                (from, to)
            })
            .collect();
        let settings = SteerSettings {
            steps: 60,
            mu: 0.6,
            symmetric: q % 4 != 3,
            ..SteerSettings::default()
        }
        .for_planner(0.4, 60);
        for fixed in [false, true] {
            let policy = || MlpPolicy::new(robot, &m, fixed).unwrap();
            let prop = m.header.propagator();
            let mut batch = PolicySteer::new(robot, policy(), prop, settings).unwrap();
            let mut single = PolicySteer::new(robot, policy(), prop, settings).unwrap();
            let mut valid = |x: &[Real; NX]| x[0] < 1.0;
            assert!(batch.steer_batch(&queries, &mut valid));
            for (i, (from, to)) in queries.iter().enumerate() {
                let (mut a, mut b) = (Controls::<NU>::new(), Controls::<NU>::new());
                let got = batch.take_batch(i, &mut a);
                assert_eq!(got, single.steer_valid(from, to, &mut b, &mut valid));
                assert_eq!(a, b, "batch {q} query {i} fixed {fixed}");
                steered += got as usize;
            }
            // Corrections are not batched: refused, nothing steered.
            let mut corrected = PolicySteer::new(
                robot,
                policy(),
                prop,
                SteerSettings {
                    retarget: 1,
                    ..settings
                },
            )
            .unwrap();
            assert!(!corrected.steer_batch(&queries, &mut valid));
            assert!(!corrected.take_batch(0, &mut Controls::<NU>::new()));
        }
    }
    assert!(steered > 0);
}

#[test]
fn batched_steer_calls_are_the_single_ones_bit_for_bit() {
    batch_is_single::<Dubins, 4, 2>(40);
    batch_is_single::<crate::robot::Trailer, 5, 2>(16);
    batch_is_single::<crate::robot::Quadrotor, 12, 4>(8);
}
