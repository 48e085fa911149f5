//! Issue 17, items 2 and 7: turning the motors off while moving (what an
//! operator e-stop does) brakes first and cuts power only at rest; the
//! firmware gets the speed caps at connect; a released hardware e-stop does
//! not bring the motors back without a new request. Real driver, simulated
//! Pioneer (unpowered motors coast) on a real pty.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

mod pioneer_util;

use std::time::{Duration, Instant};

use pioneer_util::*;
use robot_agent::pioneer::PioneerConfig;
use sf_arcos::command::num;
use sf_sim_pioneer::{PtySim, SimConfig};

/// The braking deceleration the driver commands (PioneerConfig default), m/s².
const BRAKE_M_PER_S2: f64 = 1.0;

fn config(sim: &PtySim) -> PioneerConfig {
    PioneerConfig {
        max_vel_mm_per_s: 1200.0,
        max_rvel_deg_per_s: 120.0,
        trans_accel_mm_per_s2: Some(1000),
        // Normal driving decelerates gently; the brake must not use it.
        trans_decel_mm_per_s2: Some(300),
        link_timeout_ms: 600,
        ..test_config(sim.slave_path())
    }
}

/// Drives straight at `v_mm_per_s`, then turns the motors off as the agent
/// does at an e-stop (zero velocity, motors off); returns the distance and
/// time from that call to rest, from the simulator's true pose.
fn e_stop_from(v_mm_per_s: f64) -> (f64, f64) {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &config(&sim));
    driver.enable_motors(true);
    assert!(service_until(&mut driver, Duration::from_secs(3), |s| s.motors_enabled));
    let end = Instant::now() + Duration::from_secs(6);
    while sim.handle().snapshot().speed_mm_per_s < v_mm_per_s - 1.0 && Instant::now() < end {
        drive_for(&mut driver, Duration::from_millis(40), v_mm_per_s, 0.0);
    }
    let before = sim.handle().snapshot();
    assert!(
        before.speed_mm_per_s >= v_mm_per_s - 1.0,
        "never reached {v_mm_per_s} mm/s: {before:?}"
    );
    driver.stop();
    driver.enable_motors(false);
    assert!(
        service_until(&mut driver, Duration::from_secs(5), |s| !s.motors_enabled
            && s.vel_mm_per_s == 0.0),
        "{:?}",
        driver.status()
    );
    let after = wait_sim(&sim, Duration::from_secs(2), |s| {
        s.speed_mm_per_s == 0.0 && !s.motors_enabled
    })
    .expect("at rest with the motors off");
    let distance_m = after.true_pose.x_m - before.true_pose.x_m;
    let stopped_at = after.last_stop_at.expect("a stop time");
    let took_s = stopped_at.saturating_sub(before.now).as_secs_f64();
    // Power went off only once the robot was at rest: the first ENABLE 0
    // after the request arrived no earlier than the stop, and after VEL 0.
    let robot = sim.handle().lock();
    let log: Vec<_> = robot
        .command_log()
        .filter(|(at, _)| *at >= before.now)
        .cloned()
        .collect();
    let vel0 = log
        .iter()
        .position(|(_, c)| c.cmd == num::VEL && c.int() == Some(0))
        .expect("VEL 0 sent");
    let enable0 = log
        .iter()
        .position(|(_, c)| c.cmd == num::ENABLE && c.int() == Some(0))
        .expect("ENABLE 0 sent");
    let brake = log
        .iter()
        .position(|(_, c)| c.cmd == num::SETA && c.int() == Some(-1000))
        .expect("SETA with the braking deceleration sent");
    assert!(brake < vel0 && vel0 < enable0, "order: {log:?}");
    assert!(
        log[enable0].0 >= stopped_at,
        "ENABLE 0 before the robot was at rest: {log:?}"
    );
    (distance_m, took_s)
}

#[test]
fn an_e_stop_brakes_to_rest_before_the_motors_go_off() {
    for v_m_per_s in [0.6, 1.2] {
        let (distance_m, took_s) = e_stop_from(v_m_per_s * 1000.0);
        let braked_m = v_m_per_s * v_m_per_s / (2.0 * BRAKE_M_PER_S2);
        // One service slice plus the bytes at 9600 baud before the brake acts.
        let bound_m = braked_m + v_m_per_s * 0.1 + 0.02;
        eprintln!(
            "e-stop from {v_m_per_s} m/s: stopped in {distance_m:.3} m, {took_s:.2} s \
             (braking at {BRAKE_M_PER_S2} m/s²: {braked_m:.3} m; bound {bound_m:.3} m)"
        );
        assert!(
            distance_m > 0.5 * braked_m,
            "{distance_m} m: no braking ramp at all?"
        );
        assert!(
            distance_m <= bound_m,
            "{distance_m:.3} m from {v_m_per_s} m/s > {bound_m:.3} m"
        );
    }
}

#[test]
fn the_firmware_gets_the_speed_caps_at_connect() {
    let sim = sim(SimConfig::default());
    let cfg = PioneerConfig {
        max_vel_mm_per_s: 450.0,
        max_rvel_deg_per_s: 60.0,
        ..config(&sim)
    };
    let mut driver = connect(&sim, &cfg);
    service_until(&mut driver, Duration::from_millis(300), |_| false);
    let robot = sim.handle().lock();
    let sent = |cmd: u8| {
        robot
            .command_log()
            .filter(|(_, c)| c.cmd == cmd)
            .filter_map(|(_, c)| c.int())
            .last()
    };
    assert_eq!(sent(num::SETV), Some(450));
    assert_eq!(sent(num::SETRV), Some(60));
}

#[test]
fn a_released_hardware_e_stop_leaves_the_motors_off_even_across_a_reconnect() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &config(&sim));
    driver.enable_motors(true);
    assert!(service_until(&mut driver, Duration::from_secs(3), |s| s.motors_enabled));
    sim.handle().lock().faults.estop_button = true;
    assert!(service_until(&mut driver, Duration::from_secs(2), |s| s
        .estop
        && !s.motors_enabled));
    sim.handle().lock().faults.estop_button = false;
    // A lost link and a new session: the driver used to re-enable the
    // motors it had been asked for before the button.
    sim.handle().lock().faults.silent = true;
    assert!(service_until(&mut driver, Duration::from_secs(3), |s| !s.link_up));
    sim.handle().lock().faults.silent = false;
    assert!(service_until(&mut driver, Duration::from_secs(10), |s| s.link_up));
    service_until(&mut driver, Duration::from_millis(2500), |_| false);
    assert!(
        !sim.handle().snapshot().motors_enabled,
        "the motors came back on without a request"
    );
    assert_eq!(driver.status().hardware_estops, 1);
    // An explicit request powers them again.
    driver.enable_motors(true);
    assert!(service_until(&mut driver, Duration::from_secs(3), |s| s.motors_enabled));
}
