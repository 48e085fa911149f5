//! A dead or stuck perception worker ends the real `perception-server run`
//! process with a non-zero status, and its liveliness tokens go with it
//! (issue 17, item 15), so scale-out moves its robots and systemd restarts
//! it. The fault is injected through `SF_PERCEPTION_TEST_FAULT` on the
//! first frame: `panic` makes the worker thread panic, `stall` makes it
//! sleep as if stuck in inference while frames keep coming (the watchdog's
//! `[server] worker_stall_s` is 2 s here). Before the fix the panicked
//! server stayed up holding `follow/_servers/alive/<id>`, and the stuck one
//! held every token.
//!
//! Needs `bash deploy/setup.sh` (the server loads the model at start) and
//! the workspace binaries (`cargo build --workspace --bins`).
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::process::ExitStatus;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use e2e_tests::{live_tokens, loopback_endpoint, server_binary, ServerFixture};
use sf_shared::config::ZenohSettings;
use sf_shared::wire::{self, CameraSettings, StereoFrame, StereoImages};

const ROBOT: &str = "r-fault";
const SERVER_ID: &str = "fault-server";

fn frame(sequence: u64) -> StereoFrame {
    let now = sf_shared::unix_time_ns();
    StereoFrame {
        robot_id: ROBOT.into(),
        run_id: 1,
        sequence,
        left_capture_ns: now,
        right_capture_ns: now,
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 5.0,
            jpeg_quality: 80,
            exposure: None,
        },
        // Never decoded: the fault comes first.
        images: StereoImages::Pair {
            left_jpeg: vec![0xFF, 0xD8, 0xFF, 0xD9],
            right_jpeg: vec![0xFF, 0xD8, 0xFF, 0xD9],
        },
    }
}

async fn worker_fault_ends_the_server(fault: &str) {
    let Some(server_bin) = server_binary("server_worker_fault") else {
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let endpoint = loopback_endpoint();
    let mut server = ServerFixture::start(
        &server_bin,
        dir.path(),
        "server",
        &format!(
            "[server]\nid = \"{SERVER_ID}\"\nrobots = [\"{ROBOT}\"]\ntelemetry_period_s = 0.5\nworker_stall_s = 2.0\npreview_hz = 0.0\n\n[zenoh]\nlisten = [\"{endpoint}\"]\n"
        ),
        &[],
        &[("SF_PERCEPTION_TEST_FAULT", fault)],
    );
    let server_log = server.log_reader();
    let session = sf_shared::session::open(&ZenohSettings::connecting(&endpoint))
        .await
        .expect("zenoh session");
    let robot_token = format!("follow/{ROBOT}/alive/perception-server");
    let server_token = format!("follow/_servers/alive/{SERVER_ID}");

    // Both tokens, once the network has loaded.
    let deadline = Instant::now() + Duration::from_secs(120);
    while live_tokens(&session, &robot_token).await == 0
        || live_tokens(&session, &server_token).await == 0
    {
        assert!(
            Instant::now() < deadline,
            "no liveliness from the server in 120 s; its log:\n{}",
            server_log()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    // Frames keep coming, as a robot's would.
    let streaming = Arc::new(AtomicBool::new(true));
    let flag = streaming.clone();
    let publisher_session = session.clone();
    let publisher = tokio::spawn(async move {
        let mut sequence = 0;
        while flag.load(Ordering::Relaxed) {
            sequence += 1;
            let _ = publisher_session
                .put(
                    format!("follow/{ROBOT}/stereo"),
                    wire::encode(&frame(sequence)),
                )
                .await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });

    // The process ends on its own, with an error status.
    let deadline = Instant::now() + Duration::from_secs(60);
    let status: ExitStatus = loop {
        if let Some(status) = server.process.0.try_wait().expect("try_wait") {
            break status;
        }
        assert!(
            Instant::now() < deadline,
            "the server is still running 60 s after the {fault} fault; its log:\n{}",
            server_log()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let log = server_log();
    assert_eq!(
        status.code(),
        Some(2),
        "exit status {status:?}; log:\n{log}"
    );
    let why = if fault == "panic" {
        "panicked"
    } else {
        "stuck"
    };
    assert!(log.contains(why), "the log says the worker {why}:\n{log}");

    // And its tokens are gone.
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let robot = live_tokens(&session, &robot_token).await;
        let servers = live_tokens(&session, &server_token).await;
        if robot == 0 && servers == 0 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "tokens still live after the exit: robot {robot}, server {servers}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    streaming.store(false, Ordering::Relaxed);
    let _ = publisher.await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicked_worker_ends_the_server_with_an_error_and_its_tokens() {
    worker_fault_ends_the_server("panic").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stuck_worker_is_caught_by_the_watchdog_and_ends_the_server() {
    worker_fault_ends_the_server("stall").await;
}
