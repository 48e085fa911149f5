//! Connection: handshake, identity, motors off until asked, a robot left
//! open by a dead client, silence, a missing or lost port, unknown robots.
//! Each test runs the real serial driver against the simulator on a pty.

mod pioneer_util;

use std::time::Duration;

use pioneer_util::*;
use robot_agent::pioneer::{Pioneer, PioneerConfig, PioneerError, SerialOpener};
use sf_arcos::RobotIdentity;
use sf_sim_pioneer::{PtySim, SimConfig, SimLinkState};

#[test]
fn connects_reads_identity_and_keeps_motors_off_until_enabled() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    let s = driver.status().clone();
    assert!(s.link_up);
    let id = s.identity.expect("identity from SYNC2");
    assert_eq!(
        (id.class.as_str(), id.subclass.as_str()),
        ("Pioneer", "p3at")
    );
    assert_eq!(driver.conv().dist_mm_per_unit, 0.465);
    assert_eq!(s.robot_config.expect("CONFIG reply").watchdog_ms, 2000);
    assert_eq!(sim.handle().snapshot().state, SimLinkState::Open);

    // Motion without ENABLE: the setpoint arrives, the robot does not move.
    drive_for(&mut driver, Duration::from_millis(600), 300.0, 0.0);
    let snap = sim.handle().snapshot();
    assert!(
        !snap.motors_enabled && snap.speed_mm_per_s == 0.0,
        "{snap:?}"
    );
    assert!(!driver.status().motors_enabled);

    driver.enable_motors(true);
    let mut moving = false;
    for _ in 0..100 {
        drive_for(&mut driver, Duration::from_millis(50), 300.0, 0.0);
        if driver.status().motors_enabled && driver.status().vel_mm_per_s > 100.0 {
            moving = true;
            break;
        }
    }
    assert!(
        moving,
        "driver never saw the robot move: {:?}",
        driver.status()
    );
    assert!(sim.handle().snapshot().motors_enabled);
    driver.shutdown().expect("clean shutdown");
    let snap = wait_sim(&sim, Duration::from_secs(3), |s| {
        s.state == SimLinkState::Wait
    })
    .expect("CLOSE reached the robot");
    assert!(!snap.motors_enabled && snap.speed_mm_per_s == 0.0);
}

#[test]
fn p3at_sh_reports_positions_in_millimetres() {
    let sim = sim(SimConfig {
        identity: RobotIdentity {
            name: "Pioneer".into(),
            class: "Pioneer".into(),
            subclass: "p3at-sh".into(),
        },
        ..SimConfig::default()
    });
    let driver = connect(&sim, &test_config(sim.slave_path()));
    assert_eq!(driver.conv().dist_mm_per_unit, 1.0);
}

#[test]
fn recovers_a_robot_left_open_without_reviving_it() {
    // A client died while driving at 300 mm/s; the watchdog stopped the robot,
    // which would resume 300 mm/s on the next packet it receives.
    let sim = sim(SimConfig {
        watchdog: Duration::from_millis(500),
        ..SimConfig::default()
    });
    sim.handle().lock().leave_open(300, 0);
    let tripped = wait_sim(&sim, Duration::from_secs(10), |s| {
        s.watchdog_trips > 0 && s.speed_mm_per_s == 0.0
    })
    .expect("the left-open robot trips its watchdog");
    assert!(tripped.peak_speed_mm_per_s > 0.0, "it was moving before");
    sim.handle().lock().reset_peak();

    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    assert_eq!(driver.status().left_open_recoveries, 1);
    assert!(service_until(&mut driver, Duration::from_secs(1), |s| s
        .sips
        > 3));
    let snap = sim.handle().snapshot();
    assert_eq!(snap.revivals, 0, "the old motion was revived");
    assert_eq!(
        snap.peak_speed_mm_per_s, 0.0,
        "the robot moved during recovery"
    );
    assert_eq!((snap.sessions, snap.closes), (2, 1));
    assert_eq!(snap.state, SimLinkState::Open);
}

#[test]
fn recovers_a_robot_left_open_and_still_driving() {
    let sim = sim(SimConfig::default());
    sim.handle().lock().leave_open(200, 10);
    wait_sim(&sim, Duration::from_secs(5), |s| s.speed_mm_per_s > 50.0).expect("moving");
    let driver = connect(&sim, &test_config(sim.slave_path()));
    assert_eq!(driver.status().left_open_recoveries, 1);
    let snap = sim.handle().snapshot();
    assert_eq!((snap.speed_mm_per_s, snap.setpoint_mm_per_s), (0.0, 0.0));
    assert!(!snap.motors_enabled);
}

#[test]
fn silent_robot_fails_after_every_baud_with_a_clear_error() {
    let sim = sim(SimConfig::default());
    sim.handle().lock().faults.silent = true;
    let cfg = PioneerConfig {
        sync_timeout_ms: 60,
        sync_tries_per_baud: 1,
        listen_ms: 0,
        ..test_config(sim.slave_path())
    };
    let opener = SerialOpener {
        path: sim.slave_path().to_path_buf(),
    };
    let err = Pioneer::connect(Box::new(opener), &cfg).expect_err("nobody answers");
    match &err {
        PioneerError::NoRobot { bauds, .. } => {
            assert_eq!(bauds, &vec![9600, 38400, 19200, 115200, 57600])
        }
        other => panic!("unexpected error {other}"),
    }
    let text = err.to_string();
    assert!(
        text.contains(&sim.slave_path().display().to_string()),
        "{text}"
    );
}

#[test]
fn missing_port_is_an_open_error() {
    let cfg = PioneerConfig::default();
    let opener = SerialOpener {
        path: "/nonexistent/ttyP3AT".into(),
    };
    let err = Pioneer::connect(Box::new(opener), &cfg).expect_err("no such port");
    assert!(matches!(err, PioneerError::Open { .. }), "{err}");
    assert!(err.to_string().contains("/nonexistent/ttyP3AT"), "{err}");
}

#[test]
fn unknown_subclass_needs_a_dist_override() {
    let p3dx = SimConfig {
        identity: RobotIdentity {
            name: "x".into(),
            class: "Pioneer".into(),
            subclass: "p3dx-sh".into(),
        },
        ..SimConfig::default()
    };
    let sim = sim(p3dx);
    let opener = SerialOpener {
        path: sim.slave_path().to_path_buf(),
    };
    let err = Pioneer::connect(Box::new(opener.clone()), &test_config(sim.slave_path()))
        .expect_err("unknown subclass");
    assert!(err.to_string().contains("dist_mm_per_unit"), "{err}");
    let cfg = PioneerConfig {
        dist_mm_per_unit: Some(1.0),
        ..test_config(sim.slave_path())
    };
    let driver = Pioneer::connect(Box::new(opener), &cfg).expect("override accepted");
    assert!(driver.status().link_up);
}

#[test]
fn lost_port_is_reported_and_retried() {
    let dir = tempfile::tempdir().expect("temp dir");
    let link = dir.path().join("pioneer.tty");
    let first = PtySim::spawn(SimConfig::default(), Some(&link)).expect("sim");
    let opener = SerialOpener { path: link.clone() };
    let mut driver =
        Pioneer::connect(Box::new(opener), &test_config(&link)).expect("connect through the link");
    driver.enable_motors(true);
    drive_for(&mut driver, Duration::from_millis(500), 100.0, 0.0);
    drop(first); // the robot's end of the cable goes away

    let mut lost = None;
    for _ in 0..300 {
        driver.set_motion(100.0, 0.0);
        if let Err(err) = driver.service(Duration::from_millis(20)) {
            lost = Some(err);
            break;
        }
    }
    let lost = lost.expect("the lost port is reported");
    assert!(matches!(lost, PioneerError::LinkLost { .. }), "{lost}");
    assert!(!driver.status().link_up);

    let second = PtySim::spawn(SimConfig::default(), Some(&link)).expect("sim again");
    assert!(
        service_until(&mut driver, Duration::from_secs(10), |s| s.link_up
            && s.sips > 2),
        "no reconnect: {:?}",
        driver.status().last_error
    );
    let s = driver.status();
    assert_eq!((s.sessions, s.link_losses), (2, 1));
    // Motors were asked for before the loss, so they come back on.
    assert!(service_until(&mut driver, Duration::from_secs(5), |s| s.motors_enabled));
    assert!(second.handle().snapshot().motors_enabled);
}
