//! Done-when of issue 7: a scripted stream of target estimates drives the
//! simulated Pioneer (real ARCOS driver on a pty, real zenoh on loopback) to
//! 2 m behind a moving point.

mod agent_util;

use std::sync::Arc;
use std::time::Duration;

use agent_util::*;
use sf_shared::wire::ControllerState;

/// Walks ahead at 0.35 m/s, drifting left, then stops after 9 s.
fn walker(t_s: f64) -> (f64, f64) {
    let t = t_s.min(9.0);
    (3.0 + 0.35 * t, 0.015 * t * t)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn follows_a_moving_point_to_two_metres_behind_it() {
    let rig = Rig::start("agent-follow", |_| {}).await;
    let server = FakeServer::start(&rig, Arc::new(walker), Duration::from_millis(200)).await;
    follow_until_moving(&rig, 0.1).await;

    // While the point walks, the robot keeps behind it, never closer than
    // the target distance minus a margin.
    let mut closest = f64::INFINITY;
    while server.started.elapsed() < Duration::from_secs(9) {
        tokio::time::sleep(Duration::from_millis(50)).await;
        let (px, py) = walker(server.started.elapsed().as_secs_f64());
        let (range, _) = range_bearing_to(&rig.truth(), px, py);
        closest = closest.min(range);
    }
    assert!(
        closest > 1.6,
        "came within {closest:.2} m of the walking point"
    );
    // Then it settles behind the stopped point.
    let (px, py) = walker(9.0);
    let settled = rig
        .wait_truth(Duration::from_secs(20), |s| {
            let (range, bearing) = range_bearing_to(s, px, py);
            speed_m_per_s(s) < 0.01 && (range - 2.0).abs() < 0.3 && bearing.abs() < 0.15
        })
        .await;
    let s = rig.truth();
    let (range, bearing) = range_bearing_to(&s, px, py);
    eprintln!(
        "closest while walking {closest:.3} m; settled at {range:.3} m, bearing {:.1} deg, robot at ({:.2}, {:.2}); peak speed {:.0} mm/s",
        bearing.to_degrees(),
        s.true_pose.x_m,
        s.true_pose.y_m,
        s.peak_speed_mm_per_s
    );
    assert!(
        settled.is_some(),
        "not settled 2 m behind the point: {range:.3} m, bearing {bearing:.3} rad"
    );
    // It never went faster than the configured limit (0.7 m/s, the P3-AT's
    // published top speed) or the driver's.
    assert!(
        s.peak_speed_mm_per_s <= 700.0 + 5.0,
        "peak {} mm/s",
        s.peak_speed_mm_per_s
    );
    let status = rig.last_status().expect("statuses");
    assert_eq!(status.controller, ControllerState::Following);
    server.kill().await;
    let summary = rig.stop().await;
    assert!(summary.controller.estimates_accepted > 50, "{summary:?}");
}
