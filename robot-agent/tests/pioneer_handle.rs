//! `PioneerHandle`: the driver on its own thread, used from tokio the way the
//! agent's follow loop uses it. Real driver, simulator on a real pty.

mod pioneer_util;

use std::time::Duration;

use pioneer_util::*;
use robot_agent::pioneer::{PioneerHandle, SerialOpener};
use sf_sim_pioneer::{SimConfig, SimLinkState};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn handle_connects_drives_reports_and_shuts_down() {
    let sim = sim(SimConfig::default());
    let opener = SerialOpener {
        path: sim.slave_path().to_path_buf(),
    };
    let handle =
        PioneerHandle::spawn(Box::new(opener), &test_config(sim.slave_path())).expect("spawn");
    let first = handle
        .wait_for_link(Duration::from_secs(10))
        .await
        .expect("link comes up");
    assert_eq!(first.identity.expect("identity").subclass, "p3at");
    handle.enable_motors(true);

    // A 20 Hz control loop, as the follower runs it.
    let mut status = handle.subscribe();
    let mut ticker = tokio::time::interval(Duration::from_millis(50));
    let mut moving = false;
    for _ in 0..100 {
        ticker.tick().await;
        handle.set_motion(250.0, 15.0);
        let s = status.borrow_and_update().clone();
        if s.motors_enabled && s.vel_mm_per_s > 200.0 && s.rvel_deg_per_s > 10.0 {
            moving = true;
            break;
        }
    }
    assert!(moving, "{:?}", handle.status());
    let s = handle.status();
    assert!(s.pose.x_mm > 0.0 && s.pose.theta_rad > 0.0, "{:?}", s.pose);

    let last = handle.shutdown_async().await;
    assert!(!last.link_up);
    let snap = wait_sim(&sim, Duration::from_secs(3), |s| {
        s.state == SimLinkState::Wait
    })
    .expect("CLOSE reached the robot");
    assert_eq!((snap.closes, snap.motors_enabled), (1, false));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dropping_the_handle_stops_the_robot() {
    let sim = sim(SimConfig::default());
    let opener = SerialOpener {
        path: sim.slave_path().to_path_buf(),
    };
    {
        let handle =
            PioneerHandle::spawn(Box::new(opener), &test_config(sim.slave_path())).expect("spawn");
        handle
            .wait_for_link(Duration::from_secs(10))
            .await
            .expect("link");
        handle.enable_motors(true);
        for _ in 0..20 {
            handle.set_motion(200.0, 0.0);
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    let snap = wait_sim(&sim, Duration::from_secs(3), |s| {
        s.state == SimLinkState::Wait
    })
    .expect("dropping the handle closed the session");
    assert_eq!(snap.speed_mm_per_s, 0.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn handle_reports_a_missing_port_and_keeps_trying() {
    let opener = SerialOpener {
        path: "/nonexistent/ttyP3AT".into(),
    };
    let cfg = test_config("/nonexistent/ttyP3AT".as_ref());
    let handle = PioneerHandle::spawn(Box::new(opener), &cfg).expect("spawn");
    let err = handle
        .wait_for_link(Duration::from_millis(600))
        .await
        .expect_err("no port");
    assert!(err.to_string().contains("/nonexistent/ttyP3AT"), "{err}");
    handle.set_motion(100.0, 0.0); // harmless while down
    let last = handle.shutdown_async().await;
    assert!(!last.link_up && last.last_error.is_some());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_cuts_short_the_probing_for_an_absent_robot() {
    let sim = sim(SimConfig::default());
    sim.handle().lock().faults.silent = true;
    let opener = SerialOpener {
        path: sim.slave_path().to_path_buf(),
    };
    // Defaults: 5 bauds x 3 tries x (250 ms listen + 1 s SYNC0 wait) = about 19 s of probing.
    let cfg = robot_agent::pioneer::PioneerConfig {
        port: sim.slave_path().to_path_buf(),
        ..Default::default()
    };
    let handle = PioneerHandle::spawn(Box::new(opener), &cfg).expect("spawn");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let last = tokio::time::timeout(Duration::from_secs(10), handle.shutdown_async())
        .await
        .expect("shutdown waited for the whole baud probe");
    assert!(!last.link_up);
}
