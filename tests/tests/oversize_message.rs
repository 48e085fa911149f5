//! Issue 17, item 9: zenoh reassembles messages up to 1 GiB unless told
//! otherwise. The real `perception-server run` process, with the code's
//! default session (`sf_shared::session`, no config file), must drop a
//! message larger than `MAX_MESSAGE_BYTES` and keep serving the robot.
//!
//! The server counts every payload that reaches it on a robot's stereo key
//! (`payloads_received`, before any decoding), so the test sends a known
//! number of ordinary payloads (a small garbage one, then real 640x480
//! stereo pairs from opencv-doc) with one oversize message among them, and
//! checks that the count is exactly the ordinary ones and that the pairs
//! after the oversize one are processed. With zenoh's 1 GiB default the
//! oversize message is delivered and counted, and the test fails.
//!
//! Needs `bash deploy/setup.sh` (model, ONNX Runtime, opencv-doc) and the
//! workspace binaries.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::time::{Duration, Instant};

use e2e_tests::{loopback_endpoint, server_binary, wait_for_tokens, ServerFixture, OPENCV_SAMPLES};
use sf_shared::config::ZenohSettings;
use sf_shared::session::MAX_MESSAGE_BYTES;
use sf_shared::wire::{self, CameraSettings, StereoFrame, StereoImages, Telemetry};

const ROBOT: &str = "r-oversize";

fn frame(sequence: u64, left_jpeg: &[u8], right_jpeg: &[u8]) -> StereoFrame {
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
            jpeg_quality: 90,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg: left_jpeg.to_vec(),
            right_jpeg: right_jpeg.to_vec(),
        },
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_oversize_message_is_dropped_and_the_server_keeps_serving() {
    let Some(server_bin) = server_binary("oversize_message") else {
        return;
    };
    let read = |name: &str| {
        std::fs::read(std::path::Path::new(OPENCV_SAMPLES).join(name))
            .unwrap_or_else(|e| panic!("{name}: {e} (opencv-doc, bash deploy/setup.sh)"))
    };
    let (left, right) = (read("left01.jpg"), read("right01.jpg"));

    let dir = tempfile::tempdir().expect("temp dir");
    let endpoint = loopback_endpoint();
    let server = ServerFixture::start(
        &server_bin,
        dir.path(),
        "server",
        &format!("[server]\nrobots = [\"{ROBOT}\"]\ntelemetry_period_s = 0.5\n\n[zenoh]\nlisten = [\"{endpoint}\"]\n"),
        &[],
        &[],
    );
    let server_log = server.log_reader();

    let session = sf_shared::session::open(&ZenohSettings::connecting(&endpoint))
        .await
        .expect("zenoh session");
    let telemetry = session
        .declare_subscriber(format!("follow/{ROBOT}/telemetry/perception-server"))
        .await
        .expect("telemetry subscriber");
    wait_for_tokens(
        &session,
        &format!("follow/{ROBOT}/alive/perception-server"),
        1,
        Duration::from_secs(120),
        &server_log,
    )
    .await;

    let stereo = format!("follow/{ROBOT}/stereo");
    // Blocking congestion control: the sender never drops these itself.
    let put = |payload: Vec<u8>| {
        let session = session.clone();
        let key = stereo.clone();
        async move {
            session
                .put(key, payload)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .expect("put");
        }
    };
    put(b"not a frame".to_vec()).await;
    let mut ordinary = 1u64;
    // A real frame whose left JPEG is padded past the bound.
    let mut huge_left = left.clone();
    huge_left.resize(MAX_MESSAGE_BYTES + 64 * 1024, 0);
    let oversize = wire::encode(&frame(1, &huge_left, &right));
    assert!(oversize.len() > MAX_MESSAGE_BYTES);
    put(oversize).await;

    // Real pairs until the server has processed some after the oversize one.
    let latest = |counters: &std::collections::BTreeMap<String, u64>, name: &str| {
        counters.get(name).copied().unwrap_or(0)
    };
    let mut last = std::collections::BTreeMap::new();
    let mut sequence = 1;
    let deadline = Instant::now() + Duration::from_secs(120);
    while latest(&last, "frames_processed") < 2 {
        assert!(
            Instant::now() < deadline,
            "the server stopped serving after the oversize message (telemetry {last:?}):\n{}",
            server_log()
        );
        sequence += 1;
        put(wire::encode(&frame(sequence, &left, &right))).await;
        ordinary += 1;
        let until = Instant::now() + Duration::from_millis(500);
        while let Ok(Ok(sample)) = tokio::time::timeout(
            until.saturating_duration_since(Instant::now()),
            telemetry.recv_async(),
        )
        .await
        {
            if let Ok(t) = wire::decode::<Telemetry>(&sample.payload().to_bytes()) {
                last = t.counters;
            }
        }
    }
    // Every ordinary payload counted, and then no more.
    let deadline = Instant::now() + Duration::from_secs(30);
    while latest(&last, "payloads_received") < ordinary {
        assert!(
            Instant::now() < deadline,
            "the server never counted {ordinary} payloads: {last:?}"
        );
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_secs(2), telemetry.recv_async()).await
        {
            if let Ok(t) = wire::decode::<Telemetry>(&sample.payload().to_bytes()) {
                last = t.counters;
            }
        }
    }
    // Two more telemetry periods, for a late oversize delivery to show.
    tokio::time::sleep(Duration::from_millis(1200)).await;
    while let Ok(Some(sample)) = telemetry.try_recv() {
        if let Ok(t) = wire::decode::<Telemetry>(&sample.payload().to_bytes()) {
            last = t.counters;
        }
    }
    eprintln!(
        "oversize: {ordinary} ordinary payloads sent and 1 of {} bytes; server counted {} received, {} corrupt, {} processed",
        MAX_MESSAGE_BYTES + 64 * 1024,
        latest(&last, "payloads_received"),
        latest(&last, "payloads_corrupt"),
        latest(&last, "frames_processed"),
    );
    assert_eq!(
        latest(&last, "payloads_received"),
        ordinary,
        "the oversize message reached the server (zenoh reassembled it)"
    );
    session.close().await.expect("close");
}
