//! Known optima and one test per status.

use super::*;
use s3f_core::robot::{Dubins, Quadrotor};

fn hover(z: f64) -> [f64; 12] {
    let mut s = [0.0; 12];
    s[2] = z;
    s
}

fn close(got: f64, want: f64, rel: f64) {
    assert!(
        (got - want).abs() <= rel * want,
        "tf {got:.4} s, expected {want:.4} s"
    );
}

#[test]
fn dubins_short_straight_is_bang_bang_4s() {
    let o = solve(
        &Dubins::default(),
        &[0.0, 0.0, 0.0, 0.0],
        &[4.0, 0.0, 0.0, 0.0],
        &Settings::default(),
    )
    .unwrap();
    close(o.traj.tf, 4.0, 0.01);
    assert!(
        o.traj.u[2][0] > 0.9 && o.traj.u[47][0] < -0.9,
        "accelerate, then brake"
    );
}

#[test]
fn dubins_long_straight_saturates_speed() {
    // d = 9.8 m: accelerate 3 s (4.5 m), cruise 1.7667 s, brake 3 s: d/3 + 3.
    let o = solve(
        &Dubins::default(),
        &[-4.9, 0.0, 0.0, 0.0],
        &[4.9, 0.0, 0.0, 0.0],
        &Settings::default(),
    )
    .unwrap();
    close(o.traj.tf, 9.8 / 3.0 + 3.0, 0.01);
}

#[test]
fn velocity_margin_tightens_the_speed_limit_inside() {
    // The same straight with the speed bound pulled in by 10 % of its half
    // range (3 -> 2.7 m/s): d / v + v at v = 2.7, every interior node at or
    // under 2.7 m/s; the boundary states keep the robot's bounds.
    let s = Settings {
        velocity_margin: 0.1,
        ..Settings::default()
    };
    let o = solve(
        &Dubins::default(),
        &[-4.9, 0.0, 0.0, 0.0],
        &[4.9, 0.0, 0.0, 0.0],
        &s,
    )
    .unwrap();
    close(o.traj.tf, 9.8 / 2.7 + 2.7, 0.01);
    assert!(o.traj.x.iter().all(|x| x[3].abs() <= 2.7 + 1e-6));
    let o = solve(
        &Dubins::default(),
        &[-4.9, 0.0, 0.0, 2.9],
        &[4.9, 0.0, 0.0, 0.0],
        &s,
    );
    assert!(
        o.is_ok(),
        "a start above the tightened bound stays posable: {o:?}"
    );
    for bad in [-0.1, 0.5, f64::NAN] {
        let e = solve(
            &Dubins::default(),
            &[0.0; 4],
            &[4.0, 0.0, 0.0, 0.0],
            &Settings {
                velocity_margin: bad,
                ..Settings::default()
            },
        )
        .unwrap_err();
        assert_eq!(e.status(), "invalid_input", "{e}");
    }
}

#[test]
fn dubins_quarter_turn_at_speed() {
    // From (0,0) heading 0 at 1 m/s to (1,1) heading pi/2 at 1 m/s: the
    // shortest curvature-bounded path is the unit-circle arc of length pi/2
    // (a Dubins "L" path), driven accelerating then braking at 1 m/s^2:
    // 2 t1 + t1^2 = pi/2, tf = 2 t1 = 2 (sqrt(1 + pi/2) - 1) = 1.2068 s.
    let o = solve(
        &Dubins::default(),
        &[0.0, 0.0, 0.0, 1.0],
        &[1.0, 1.0, PI / 2.0, 1.0],
        &Settings::default(),
    )
    .unwrap();
    close(o.traj.tf, 2.0 * ((1.0 + PI / 2.0).sqrt() - 1.0), 0.01);
}

#[test]
fn quadrotor_climbs_one_metre() {
    // Level climb: full thrust to zd = 1 (23.84 m/s^2), cruise, minimum
    // thrust to brake (3.163 m/s^2): 0.0420 + 0.8209 + 0.3162 = 1.1791 s.
    let q = Quadrotor::default();
    let o = solve(&q, &hover(1.0), &hover(2.0), &Settings::default()).unwrap();
    close(o.traj.tf, 1.1791, 0.01);
}

#[test]
fn quadrotor_yaw_turn_in_place_is_within_its_bounds() {
    // Holding hover thrust, the differential thrust gives yaw acceleration
    // 4 b 0.949 / (J + 4 w L^2) = 0.2129 rad/s^2: a quarter turn takes
    // 2 sqrt((pi/2) / 0.2129) = 5.432 s, which bounds the optimum above.
    // With every motor at its extreme the bound is 0.909 rad/s^2: 2.63 s below.
    let q = Quadrotor::default();
    let mut b = hover(2.0);
    b[8] = PI / 2.0;
    let o = solve(&q, &hover(2.0), &b, &Settings::default()).unwrap();
    assert!(
        o.traj.tf <= 5.432 * 1.01 && o.traj.tf >= 2.63,
        "tf {}",
        o.traj.tf
    );
}

#[test]
fn every_status_can_be_provoked() {
    let d = Dubins::default();
    let s = Settings::default();
    // Full speed at a wall: cannot brake inside the box.
    let e = solve(&d, &[4.9, 0.0, 0.0, 3.0], &[0.0, 0.0, 0.0, 0.0], &s).unwrap_err();
    assert_eq!(e.status(), "infeasible", "{e}");
    // One SCvx iteration cannot converge.
    let e = solve(
        &d,
        &[0.0; 4],
        &[4.0, 1.0, 0.0, 0.0],
        &Settings {
            max_iterations: 1,
            ..s.clone()
        },
    )
    .unwrap_err();
    assert_eq!(e.status(), "max_iterations", "{e}");
    // One interior-point iteration per subproblem: clarabel gives up.
    let e = solve(
        &d,
        &[0.0; 4],
        &[4.0, 1.0, 0.0, 0.0],
        &Settings {
            qp_max_iter: 1,
            ..s.clone()
        },
    )
    .unwrap_err();
    assert_eq!(e.status(), "numerical_error", "{e}");
    let e = solve(&d, &[f64::NAN, 0.0, 0.0, 0.0], &[4.0, 1.0, 0.0, 0.0], &s).unwrap_err();
    assert_eq!(e.status(), "invalid_input", "{e}");
    let e = solve(&d, &[0.0, 0.0, 0.0, 3.5], &[4.0, 1.0, 0.0, 0.0], &s).unwrap_err();
    assert_eq!(e.status(), "invalid_input", "{e}");
}

#[test]
fn angles_are_matched_modulo_two_pi() {
    let d = Dubins::default();
    let o = solve(
        &d,
        &[0.0, 0.0, 3.0, 0.0],
        &[0.0, 3.0, -3.0 + 4.0 * PI, 0.0],
        &Settings::default(),
    )
    .unwrap();
    let reached = o.reached[2];
    assert!(wrap_err(reached, -3.0) < 0.01, "{reached}");
}

fn wrap_err(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(2.0 * PI);
    d.min(2.0 * PI - d)
}
