//! The loop with SST (random propagation: no model needed) on small maps:
//! planning then closed-loop arrival, a replan after a push, a missed
//! deadline and a full tree reported without stopping the mission, and
//! the faults.

use super::*;
use crate::plant::{Disturbance, Plant, SimPlant};
use crate::replan::Rebuild;
use s3f_core::integrate::Propagator;
use s3f_core::map::{Grid, FULL};
use s3f_core::planner::{Planner, Problem, Sst, SstSettings};
use s3f_core::robot::Dubins;
use s3f_core::space::GoalRegion;
use s3f_core::Error;

type Car<'a, const C: usize> = Sst<'a, Dubins, 4, 2, C, C>;

fn sst<const C: usize>(pr: Problem<'_, Dubins, 4, 2>, seed: u64) -> Result<Car<'_, C>, Error> {
    Sst::new(
        pr,
        SstSettings {
            seed,
            ..SstSettings::default()
        },
    )
}

/// Tick until the mission ends or `max` ticks; the reports.
fn run<F: FnMut(&TickReport)>(
    mut tick: impl FnMut() -> TickReport,
    max: usize,
    mut each: F,
) -> TickReport {
    let mut last = TickReport::default();
    for _ in 0..max {
        last = tick();
        each(&last);
        if matches!(last.phase, Phase::Arrived | Phase::Failed(_)) {
            break;
        }
    }
    last
}

fn problem(g: &Grid<900>, start: [f32; 4], goal: [f32; 4]) -> Problem<'_, Dubins, 4, 2> {
    Problem::new(
        Dubins::default(),
        g.view(),
        start,
        GoalRegion::new(goal),
        Propagator::default(),
    )
    .unwrap()
}

/// An undisturbed plant on `pr`'s map, at its start.
fn quiet_plant<'m>(pr: &Problem<'m, Dubins, 4, 2>) -> SimPlant<'m, Dubins, 4, 2> {
    SimPlant::new(pr.robot, pr.prop, pr.map, pr.start, Disturbance::default()).unwrap()
}

#[test]
fn plans_then_tracks_to_the_goal() {
    let g = Grid::<900>::new(30).unwrap();
    let pr = problem(&g, [-1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]);
    let rebuild = Rebuild::new(|p, n| sst::<8000>(p, n));
    let mut fw = Firmware::new(pr, rebuild, FirmwareSettings::default()).unwrap();
    let mut plant = quiet_plant(&pr);
    let clock = MockClock::new(1000);
    let mut planning = 0;
    let last = run(
        || {
            let r = fw.tick(&mut plant, &clock);
            // The task's share before the tick: a planner step of four
            // iterations, or the trajectory, or a request, or nothing.
            assert!(matches!(fw.last_step().iterations, 0 | 4));
            r
        },
        5000,
        |r| {
            if r.phase == Phase::Planning {
                planning += 1;
                assert!(!r.overrun, "{r:?}");
            }
        },
    );
    assert_eq!(last.phase, Phase::Arrived, "{:?}", fw.stats());
    assert!(pr.goal.contains::<Dubins, 2>(&plant.state()));
    let s = fw.stats();
    // Undisturbed, the tracker has nothing to correct.
    assert!(s.max_tracking_error < 1e-3, "{s:?}");
    assert_eq!((s.replans(), s.overruns, s.plans), (0, 0, 1), "{s:?}");
    let plan_steps = fw.planner().best().unwrap().total_steps();
    // The arrival is judged on the state measured after the last step.
    assert_eq!(s.ticks, planning + plan_steps + 1);
    assert!(planning > 20 && !plant.collided());
}

#[test]
fn a_push_is_corrected_or_replanned_and_the_car_still_arrives() {
    let g = Grid::<900>::new(30).unwrap();
    let pr = problem(&g, [-2.0, -1.0, 0.0, 0.0], [2.0, 1.0, 0.0, 0.0]);
    let rebuild = Rebuild::new(|p, n| sst::<8000>(p, 1 + n));
    let settings = FirmwareSettings {
        iterations_per_step: 50,
        restart_steps: 200,
        ..FirmwareSettings::default()
    };
    let mut fw = Firmware::new(pr, rebuild, settings).unwrap();
    let noise = Disturbance {
        seed: 5,
        process: 0.02,
        gain: 0.05,
        actuator: 0.01,
        push_probability: 0.002,
        push: 0.5,
    };
    let mut plant = SimPlant::new(pr.robot, pr.prop, g.view(), pr.start, noise).unwrap();
    let clock = MockClock::new(1000);
    let mut causes = [0; 6];
    let mut executing = 0;
    let last = run(
        || {
            let r = fw.tick(&mut plant, &clock);
            if r.phase == Phase::Executing {
                executing += 1;
                // Shoved hard once, a second into the first plan.
                if executing == 20 {
                    plant.push(1.5);
                }
            }
            r
        },
        20_000,
        |r| {
            if let Some(c) = r.replan {
                causes[c as usize] += 1;
            }
        },
    );
    let s = *fw.stats();
    assert_eq!(last.phase, Phase::Arrived, "{s:?}");
    assert!(pr.goal.contains::<Dubins, 2>(&plant.state()));
    assert!(!plant.collided() && plant.pushes() > 0);
    assert!(s.replans_tracking >= 1 && s.plans >= 2, "{s:?}");
    assert_eq!(causes[Cause::Tracking as usize], s.replans_tracking);
}

#[test]
fn a_missed_deadline_is_reported_not_fatal() {
    let g = Grid::<900>::new(30).unwrap();
    let pr = problem(&g, [-1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]);
    let rebuild = Rebuild::new(|p, n| sst::<8000>(p, n));
    let mut fw = Firmware::new(pr, rebuild, FirmwareSettings::default()).unwrap();
    let mut plant = quiet_plant(&pr);
    // Every read of the clock costs 45 ms: a tick reads it twice, so each
    // one takes 45 ms of work, over the 40 ms deadline.
    let clock = MockClock::new(45_000);
    let mut late = 0;
    let last = run(
        || fw.tick(&mut plant, &clock),
        5000,
        |r| {
            late += r.overrun as u32;
            assert!(r.overrun && r.work_us == 45_000, "{r:?}");
        },
    );
    assert_eq!(last.phase, Phase::Arrived);
    let s = fw.stats();
    assert_eq!(s.overruns, late);
    assert!(s.overruns == s.ticks && s.worst_work_us == 45_000, "{s:?}");
    // The same work as on time: the budget is iterations, not time.
    assert_eq!(s.plans, 1);
}

#[test]
fn a_full_tree_is_reported_and_the_planner_starts_over() {
    let mut g = Grid::<900>::new(30).unwrap();
    // A wall with a gap: a 64-node tree rarely gets through.
    for r in 0..30 {
        if !(13..=15).contains(&r) {
            g.set(15, r, FULL).unwrap();
        }
    }
    let pr = problem(&g, [-3.0, 0.0, 0.0, 0.0], [3.0, 0.0, 0.0, 0.0]);
    let rebuild = Rebuild::new(|p, n| sst::<64>(p, n));
    let settings = FirmwareSettings {
        max_plan_ticks: 400,
        max_replans: 1000,
        ..FirmwareSettings::default()
    };
    let mut fw = Firmware::new(pr, rebuild, settings).unwrap();
    let mut plant = quiet_plant(&pr);
    let clock = MockClock::new(1000);
    let (mut full, mut reported) = (0, 0);
    let last = run(
        || {
            let r = fw.tick(&mut plant, &clock);
            let step = fw.last_step();
            full += step.tree_full as u32;
            if step.tree_full {
                assert_eq!(step.restart, Some(Cause::TreeFull), "{step:?}");
            }
            r
        },
        300,
        |r| reported += (r.replan == Some(Cause::TreeFull)) as u32,
    );
    assert_eq!(last.phase, Phase::Planning, "not fatal");
    let s = fw.task_stats();
    assert!(
        full > 0 && s.full_steps == full && s.restarts_full == full,
        "{s:?}"
    );
    // Each restart reaches the tick's report (the last one may still be
    // in flight).
    assert!(
        reported + 1 >= full && reported <= full,
        "{reported} {full}"
    );
    // One restart at boot (the loop builds its first problem too), one per full tree.
    assert_eq!(fw.planner().builds(), 1 + full as u64);
}

#[test]
fn faults_end_the_mission() {
    let mut g = Grid::<900>::new(30).unwrap();
    for r in 0..30 {
        g.set(15, r, FULL).unwrap();
    }
    let pr = problem(&g, [-2.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]);
    let rebuild = Rebuild::new(|p, n| sst::<2000>(p, n));
    let settings = FirmwareSettings {
        max_plan_ticks: 50,
        ..FirmwareSettings::default()
    };
    let mut fw = Firmware::new(pr, rebuild, settings).unwrap();
    let mut plant = quiet_plant(&pr);
    let clock = MockClock::new(1000);
    let last = run(|| fw.tick(&mut plant, &clock), 60, |_| {});
    assert_eq!(last.phase, Phase::Failed(Fault::NoPlan));
    // Ended: further ticks do nothing.
    let n = fw.stats().ticks;
    assert_eq!(
        fw.tick(&mut plant, &clock).phase,
        Phase::Failed(Fault::NoPlan)
    );
    assert_eq!(fw.stats().ticks, n);

    // A plant that is somewhere else than the loop believes safe: the
    // monitor sees the obstacle.
    let free = Grid::<900>::new(30).unwrap();
    let pr = problem(&free, [-2.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]);
    let rebuild = Rebuild::new(|p, n| sst::<2000>(p, n));
    let mut fw = Firmware::new(pr, rebuild, FirmwareSettings::default()).unwrap();
    fw.post_map(g.view());
    let mut inside = SimPlant::new(
        pr.robot,
        pr.prop,
        g.view(),
        [0.1, 0.0, 0.0, 0.0],
        Disturbance::default(),
    )
    .unwrap();
    assert_eq!(
        fw.tick(&mut inside, &clock).phase,
        Phase::Failed(Fault::Unsafe)
    );

    assert!(Firmware::new(
        pr,
        Rebuild::new(|p, n| sst::<2000>(p, n)),
        FirmwareSettings {
            iterations_per_step: 0,
            ..FirmwareSettings::default()
        }
    )
    .is_err());
}

#[test]
fn an_obstacle_inside_the_stopping_distance_leaves_no_clear_stop() {
    let g = Grid::<900>::new(30).unwrap();
    let pr = problem(&g, [-2.0, -1.0, 0.0, 0.0], [2.0, 1.0, 0.0, 0.0]);
    let rebuild = Rebuild::new(|p, n| sst::<8000>(p, 1 + n));
    let settings = FirmwareSettings {
        iterations_per_step: 50,
        restart_steps: 200,
        ..FirmwareSettings::default()
    };
    let mut fw = Firmware::new(pr, rebuild, settings).unwrap();
    let mut plant = quiet_plant(&pr);
    let clock = MockClock::new(1000);
    let mut executing = 0;
    for _ in 0..5000 {
        if fw.tick(&mut plant, &clock).phase == Phase::Executing {
            executing += 1;
        }
        if executing == 20 || fw.done() {
            break;
        }
    }
    assert_eq!(fw.phase(), Phase::Executing, "{:?}", fw.stats());
    // The map with one cell full at `p`.
    let with_cell = |p: [f32; 4]| {
        let mut m = Grid::<900>::from_cells(30, g.cells()).unwrap();
        let (c, r) = g.view().cell_of(p[0], p[1]);
        m.set(c as usize, r as usize, FULL).unwrap();
        m
    };
    // A cell on the plan three steps ahead: the robot cannot stop short.
    let near = with_cell(fw.nominal_ahead(3).unwrap());
    assert!(!fw.stop_clear(0, &near.view()));
    // A corner cell far from every state of the plan and its stop.
    let far = with_cell([-4.8, 4.8, 0.0, 0.0]);
    assert!(fw.stop_clear(0, &far.view()));
    assert!(fw.stop_clear(10, &far.view()));
}
