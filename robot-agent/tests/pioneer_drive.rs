//! Motion: a closed-loop square read back from odometry, keepalive past the
//! watchdog, PULSE while idle, setpoint expiry, clamping, zero-first after a
//! silence, and the stall / bumper / e-stop bits. Real driver, simulator on
//! a real pty.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

mod pioneer_util;

use std::f64::consts::{FRAC_PI_2, PI};
use std::time::{Duration, Instant};

use pioneer_util::*;
use robot_agent::pioneer::{Pioneer, PioneerConfig};
use sf_arcos::command::num;
use sf_shared::se2::angle_between_rad;
use sf_sim_pioneer::{PtySim, SimConfig};

fn quick_accel(sim: &PtySim) -> PioneerConfig {
    PioneerConfig {
        trans_accel_mm_per_s2: Some(1000),
        trans_decel_mm_per_s2: Some(1000),
        rot_accel_deg_per_s2: Some(300),
        rot_decel_deg_per_s2: Some(300),
        ..test_config(sim.slave_path())
    }
}

/// Holds still until the driver sees the robot at rest.
fn settle(driver: &mut Pioneer) {
    let mut still = 0;
    service_until(driver, Duration::from_secs(5), |s| {
        still = if s.vel_mm_per_s == 0.0 && s.rvel_deg_per_s == 0.0 {
            still + 1
        } else {
            0
        };
        still > 10
    });
}

fn straight(driver: &mut Pioneer, side_mm: f64, heading_rad: f64) {
    let start = driver.status().pose;
    let end = Instant::now() + Duration::from_secs(20);
    while Instant::now() < end {
        let p = driver.status().pose;
        let along =
            (p.x_mm - start.x_mm) * heading_rad.cos() + (p.y_mm - start.y_mm) * heading_rad.sin();
        let remaining = side_mm - along;
        if remaining < 3.0 {
            break;
        }
        let v = (2.5 * remaining).clamp(40.0, 400.0);
        let heading_err = angle_between_rad(p.theta_rad, heading_rad).to_degrees();
        driver.set_motion(v, (2.0 * heading_err).clamp(-20.0, 20.0));
        let _ = driver.service(Duration::from_millis(20));
    }
    driver.stop();
    settle(driver);
}

fn turn_to(driver: &mut Pioneer, heading_rad: f64) {
    let end = Instant::now() + Duration::from_secs(20);
    while Instant::now() < end {
        let err = angle_between_rad(driver.status().pose.theta_rad, heading_rad).to_degrees();
        if err.abs() < 0.5 {
            break;
        }
        let w = (3.0 * err.abs()).clamp(8.0, 60.0) * err.signum();
        driver.set_motion(0.0, w);
        let _ = driver.service(Duration::from_millis(20));
    }
    driver.stop();
    settle(driver);
}

#[test]
fn drives_a_square_and_odometry_matches_the_robot_within_one_percent() {
    let sim = sim(SimConfig::default()); // p3at: 0.465 mm position units
    let mut driver = connect(&sim, &quick_accel(&sim));
    driver.enable_motors(true);
    assert!(service_until(&mut driver, Duration::from_secs(3), |s| s.motors_enabled));
    let side_mm = 500.0;
    let mut travelled_mm = 0.0;
    let mut turned_rad = 0.0;
    for corner in 0..4 {
        let heading = corner as f64 * FRAC_PI_2;
        straight(&mut driver, side_mm, heading);
        travelled_mm += side_mm;
        turn_to(&mut driver, heading + FRAC_PI_2);
        turned_rad += FRAC_PI_2;

        let mine = driver.status().pose;
        let truth = sim.handle().snapshot().true_pose;
        let pos_err = (mine.x_mm - truth.x_m * 1000.0).hypot(mine.y_mm - truth.y_m * 1000.0);
        let th_err = angle_between_rad(truth.theta_rad, mine.theta_rad).abs();
        println!(
            "corner {corner}: odometry ({:.1}, {:.1}) mm {:.2} deg, truth ({:.1}, {:.1}) mm {:.2} deg, \
             error {pos_err:.2} mm {:.3} deg",
            mine.x_mm,
            mine.y_mm,
            mine.theta_rad.to_degrees(),
            truth.x_m * 1000.0,
            truth.y_m * 1000.0,
            truth.theta_rad.to_degrees(),
            th_err.to_degrees()
        );
        assert!(
            pos_err <= 0.01 * travelled_mm,
            "corner {corner}: {pos_err} mm"
        );
        assert!(th_err <= 0.01 * turned_rad, "corner {corner}: {th_err} rad");
    }
    // The unwrapped heading counts the full turn; the square closes.
    let end = driver.status().pose;
    assert!((end.theta_unwrapped_rad - 2.0 * PI).abs() < 0.05, "{end:?}");
    let truth = sim.handle().snapshot().true_pose;
    assert!(
        truth.x_m.hypot(truth.y_m) < 0.05,
        "square did not close: {truth:?}"
    );
}

#[test]
fn keepalive_holds_speed_past_the_watchdog() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    driver.enable_motors(true);
    let start = sim.handle().snapshot().now;
    drive_for(&mut driver, Duration::from_millis(3500), 250.0, 5.0);
    let snap = sim.handle().snapshot();
    assert_eq!(snap.watchdog_trips, 0);
    assert_eq!(snap.setpoint_mm_per_s, 250.0);
    assert!(snap.speed_mm_per_s > 240.0, "{snap:?}");
    let robot = sim.handle().lock();
    let vels: Vec<_> = robot
        .command_log()
        .filter(|(t, c)| *t >= start && c.cmd == num::VEL && c.int() == Some(250))
        .collect();
    // Unchanged, yet re-sent every 500 ms: 3.5 s gives about 7.
    assert!(vels.len() >= 5, "VEL 250 sent {} times", vels.len());
}

#[test]
fn idle_driver_pulses_and_the_watchdog_never_trips() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    let start = sim.handle().snapshot().now;
    service_until(&mut driver, Duration::from_millis(2600), |_| false);
    let snap = sim.handle().snapshot();
    assert_eq!(snap.watchdog_trips, 0);
    let robot = sim.handle().lock();
    let pulses = robot
        .command_log()
        .filter(|(t, c)| *t > start && c.cmd == num::PULSE)
        .count();
    assert!(pulses >= 3, "{pulses} PULSEs in 2.6 s");
}

#[test]
fn a_request_not_renewed_decays_to_zero() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    driver.enable_motors(true);
    driver.set_motion(300.0, 0.0);
    assert!(service_until(&mut driver, Duration::from_secs(2), |s| s
        .commanded_vel_mm_per_s
        == 300));
    // Nobody renews it: after setpoint_timeout_ms (1 s) it is withdrawn.
    assert!(service_until(&mut driver, Duration::from_secs(3), |s| s
        .commanded_vel_mm_per_s
        == 0));
    let snap = wait_sim(&sim, Duration::from_secs(3), |s| s.speed_mm_per_s == 0.0).expect("stops");
    assert_eq!(snap.setpoint_mm_per_s, 0.0);
}

#[test]
fn requests_are_clamped_to_the_configured_limits() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    driver.enable_motors(true);
    drive_for(&mut driver, Duration::from_millis(300), 5000.0, -1000.0);
    let s = driver.status();
    assert_eq!(
        (s.commanded_vel_mm_per_s, s.commanded_rvel_deg_per_s),
        (700, -90)
    );
    drive_for(
        &mut driver,
        Duration::from_millis(300),
        f64::NAN,
        f64::INFINITY,
    );
    let s = driver.status();
    assert_eq!(
        (s.commanded_vel_mm_per_s, s.commanded_rvel_deg_per_s),
        (0, 0)
    );
    let snap = sim.handle().snapshot();
    assert_eq!(
        (snap.setpoint_mm_per_s, snap.setpoint_deg_per_s),
        (0.0, 0.0)
    );
}

#[test]
fn after_a_silence_the_first_packets_zero_the_motion() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    driver.enable_motors(true);
    drive_for(&mut driver, Duration::from_millis(800), 200.0, 10.0);
    // The caller hangs for longer than the robot's watchdog.
    std::thread::sleep(Duration::from_millis(2600));
    let tripped = sim.handle().snapshot();
    assert_eq!(tripped.watchdog_trips, 1);
    let resume_at = tripped.now;
    drive_for(&mut driver, Duration::from_millis(800), 200.0, 10.0);
    let snap = sim.handle().snapshot();
    assert_eq!(snap.revivals, 0, "the stale motion was revived");
    assert!(driver.status().watchdog_guards >= 1);
    let robot = sim.handle().lock();
    let first: Vec<_> = robot
        .command_log()
        .filter(|(t, _)| *t >= resume_at)
        .take(2)
        .map(|(_, c)| (c.cmd, c.int()))
        .collect();
    assert_eq!(first, vec![(num::VEL, Some(0)), (num::RVEL, Some(0))]);
    assert!(snap.speed_mm_per_s > 0.0, "a fresh request drives again");
}

#[test]
fn stall_bumpers_and_estop_reach_the_status() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    driver.enable_motors(true);
    assert!(service_until(&mut driver, Duration::from_secs(3), |s| s.motors_enabled));
    {
        let mut robot = sim.handle().lock();
        robot.faults.stall = true;
        robot.faults.front_bumpers = 0b0001_0010;
        robot.faults.rear_bumpers = 0b1;
    }
    assert!(
        service_until(&mut driver, Duration::from_secs(2), |s| s.stall_left
            && s.stall_right),
        "{:?}",
        driver.status()
    );
    let s = driver.status().clone();
    assert_eq!((s.front_bumpers, s.rear_bumpers), (0b0001_0010, 0b1));
    let wire = s.to_robot_status("r", 0, sf_shared::wire::ControllerState::Idle);
    assert_eq!(wire.bumpers, 0x0112);
    assert!(s.battery_v > 12.0 && s.battery_v < 14.0);

    {
        let mut robot = sim.handle().lock();
        robot.faults = Default::default();
        robot.faults.estop_button = true;
    }
    // The e-stop drops the motors; the driver reports it, and a new ENABLE
    // is refused while the button is in.
    assert!(service_until(&mut driver, Duration::from_secs(2), |s| s
        .estop
        && !s.motors_enabled));
    driver.enable_motors(true);
    service_until(&mut driver, Duration::from_millis(1500), |_| false);
    assert!(!driver.status().motors_enabled && !sim.handle().snapshot().motors_enabled);
}
