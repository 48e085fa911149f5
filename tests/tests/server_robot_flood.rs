//! `[server] max_robots` bounds the robots the real `perception-server run`
//! serves (issue 17, item 10). Over zenoh on loopback, this test floods the
//! server with stereo frames of 40 robot ids (max_robots 4, one of them the
//! configured robot); the server never holds more than 4 robots' liveliness
//! tokens, evicts the flood's robots once they are idle
//! (`robot_idle_s` = 1 s here: publishers, tokens, tracker and image go),
//! keeps the configured robot, and then serves a newcomer, whose telemetry
//! counts the refused payloads and the evictions. Before the fix every id
//! got its own publishers and tokens, never released.
//!
//! Needs `bash deploy/setup.sh` (the server loads the model at start) and
//! the workspace binaries (`cargo build --workspace --bins`).
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::time::{Duration, Instant};

use e2e_tests::{loopback_endpoint, server_binary, ServerFixture};
use sf_shared::config::ZenohSettings;
use sf_shared::wire::{self, CameraSettings, StereoFrame, StereoImages, Telemetry};

const MAX_ROBOTS: usize = 4;
const FLOOD: usize = 40;

fn frame(robot: &str, sequence: u64) -> StereoFrame {
    let now = sf_shared::unix_time_ns();
    StereoFrame {
        robot_id: robot.into(),
        run_id: 1,
        sequence,
        left_capture_ns: now,
        right_capture_ns: now,
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 15.0,
            jpeg_quality: 80,
            exposure: None,
        },
        // Refused at the header check: the worker stays fast.
        images: StereoImages::Pair {
            left_jpeg: b"flood".to_vec(),
            right_jpeg: b"flood".to_vec(),
        },
    }
}

async fn served_robots(session: &zenoh::Session) -> Vec<String> {
    let replies = session
        .liveliness()
        .get("follow/*/alive/perception-server")
        .timeout(Duration::from_secs(2))
        .await
        .expect("liveliness get");
    let mut robots = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            robots.push(sample.key_expr().as_str().to_string());
        }
    }
    robots.sort();
    robots
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_robot_ids_is_bounded_by_max_robots_and_idle_ones_are_evicted() {
    let Some(server_bin) = server_binary("server_robot_flood") else {
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let endpoint = loopback_endpoint();
    let server = ServerFixture::start(
        &server_bin,
        dir.path(),
        "server",
        &format!(
            "[server]\nrobots = [\"r-pinned\"]\nmax_robots = {MAX_ROBOTS}\nrobot_idle_s = 1.0\ntelemetry_period_s = 0.25\npreview_hz = 0.0\n\n[zenoh]\nlisten = [\"{endpoint}\"]\n"
        ),
        &[],
        &[],
    );
    let server_log = server.log_reader();
    let session = sf_shared::session::open(&ZenohSettings::connecting(&endpoint))
        .await
        .expect("zenoh session");
    let deadline = Instant::now() + Duration::from_secs(120);
    while served_robots(&session).await.is_empty() {
        assert!(
            Instant::now() < deadline,
            "no liveliness from the server in 120 s; its log:\n{}",
            server_log()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    // The flood: every id sends frames for ~2 s; the tokens are counted
    // while it runs.
    let mut most_served = 0;
    for round in 0..20u64 {
        for i in 0..FLOOD {
            let robot = format!("flood-{i}");
            let _ = session
                .put(
                    format!("follow/{robot}/stereo"),
                    wire::encode(&frame(&robot, round + 1)),
                )
                .await;
        }
        let served = served_robots(&session).await;
        most_served = most_served.max(served.len());
        assert!(
            served.len() <= MAX_ROBOTS,
            "round {round}: {} robots served, max_robots is {MAX_ROBOTS}: {served:?}",
            served.len()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(
        most_served > 1,
        "the flood was served up to the bound ({most_served}); log:\n{}",
        server_log()
    );

    // Idle now: the flood's robots are evicted, the configured one stays.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let served = served_robots(&session).await;
        if served == ["follow/r-pinned/alive/perception-server"] {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "idle robots not evicted after 20 s: {served:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    // A newcomer is served, and its telemetry counts what the flood cost.
    let telemetry = session
        .declare_subscriber("follow/r-late/telemetry/perception-server")
        .await
        .expect("telemetry subscriber");
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut sequence = 0;
    let counters = loop {
        sequence += 1;
        let _ = session
            .put(
                "follow/r-late/stereo",
                wire::encode(&frame("r-late", sequence)),
            )
            .await;
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(200), telemetry.recv_async()).await
        {
            let t: Telemetry = wire::decode(&sample.payload().to_bytes()).expect("telemetry");
            if t.counters.get("frames_bad_jpeg").copied().unwrap_or(0) > 0 {
                break t.counters;
            }
        }
        assert!(
            Instant::now() < deadline,
            "the newcomer was not served in 30 s; log:\n{}",
            server_log()
        );
    };
    let evicted = counters.get("robots_evicted").copied().unwrap_or(0);
    let refused = counters
        .get("payloads_over_robot_limit")
        .copied()
        .unwrap_or(0);
    println!("newcomer's counters: {counters:?}");
    assert!(evicted >= 3, "robots_evicted {evicted}");
    assert!(refused > 0, "payloads_over_robot_limit {refused}");
    assert!(served_robots(&session)
        .await
        .contains(&"follow/r-late/alive/perception-server".to_string()));
}
