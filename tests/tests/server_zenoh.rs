//! End to end over zenoh on loopback: the real `perception-server run`
//! process serves two robots at once. This test is their robots: it streams
//! composited stereo frames of a known scene for each (real people from
//! bus.jpg pasted at exact pinhole geometry over a real background), enrols
//! each robot's target live through the `follow/<robot>/enroll` queryable,
//! slips a corrupt payload in, and checks that the server answers with
//! `TargetEstimate`s whose ranges match the scene (3 % of Z at 2 m, 6 % at
//! 5 m), that each robot keeps its own target, and that the corrupt payload
//! is counted in telemetry while estimates keep coming. The server also
//! publishes an annotated preview of each robot (`follow/<robot>/preview`,
//! `[server] preview_hz`): the test decodes the JPEG and checks that the
//! target's highlight lies on the target, not on the bystander.
//!
//! Needs `bash deploy/setup.sh` (model, ONNX Runtime, images) and the
//! workspace binaries (`cargo build --workspace --bins`).
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use e2e_tests::{
    loopback_endpoint, server_binary, wait_for_tokens, workspace_root, ServerFixture, BACKGROUND,
};
use opencv::prelude::*;
use sf_shared::config::ZenohSettings;
use sf_shared::geometry::PinholeRig;
use sf_shared::keys::RobotKeys;
use sf_shared::wire::{
    self, CameraSettings, RangeMethod, StereoFrame, StereoImages, TargetEstimate, Telemetry,
    TrackState,
};
use sf_test_kit::stereo::{
    encode_jpeg, PersonCrop, Placement, Scene, BUS_BEIGE_COAT, BUS_BLACK_COAT,
};

/// One simulated robot: its scene and where its target truly is.
struct Robot {
    id: &'static str,
    target_z_m: f64,
    target_bearing_rad: f64,
    bound: f64,
    jpegs: (Vec<u8>, Vec<u8>),
    /// Centre lines of the target and the bystander in the left image, px.
    left_columns_px: (f64, f64),
}

/// Where a placement's centre line falls in the left image.
fn left_column_px(rig: &PinholeRig, at: Placement) -> f64 {
    rig.cx_px + rig.focal_px * at.x_m / at.z_m
}

fn read(path: &Path) -> opencv::core::Mat {
    let image = opencv::imgcodecs::imread(path, opencv::imgcodecs::IMREAD_COLOR).expect("imread");
    assert!(image.cols() > 0, "{} did not decode", path.display());
    image
}

fn robots() -> Vec<Robot> {
    let photo = read(&workspace_root().join("test-data/bus.jpg"));
    let cut = |(_, rect, height_m, bottom_m): (&str, [i32; 4], f64, f64)| {
        PersonCrop::cut(&photo, rect, height_m, bottom_m).expect("crop")
    };
    let (target, other) = (cut(BUS_BEIGE_COAT), cut(BUS_BLACK_COAT));
    let rig = PinholeRig::paper();
    let scene = Scene::new(rig, 1.0, &read(Path::new(BACKGROUND))).expect("scene");
    // Each robot sees its target (beige coat) and a bystander (black coat)
    // farther away and off to the side, so the live enrolment's "largest,
    // most central" choice is the target and identity has a real choice.
    let render = |target_at: Placement, other_at: Placement| {
        let (left, right) = scene
            .render(&[(&target, target_at), (&other, other_at)])
            .expect("render");
        (
            encode_jpeg(&left, 90).expect("jpeg"),
            encode_jpeg(&right, 90).expect("jpeg"),
        )
    };
    let robot = |id, bound, (z, bearing): (f64, f64), other: (f64, f64)| {
        let (target_at, other_at) = (
            Placement::at_bearing(&rig, z, bearing),
            Placement::at_bearing(&rig, other.0, other.1),
        );
        Robot {
            id,
            target_z_m: z,
            target_bearing_rad: bearing,
            bound,
            jpegs: render(target_at, other_at),
            left_columns_px: (
                left_column_px(&rig, target_at),
                left_column_px(&rig, other_at),
            ),
        }
    };
    vec![
        robot("r-near", 0.03, (2.0, 0.05), (4.0, -0.3)),
        robot("r-far", 0.06, (5.0, -0.04), (6.5, 0.3)),
    ]
}

fn frame(robot: &Robot, sequence: u64) -> StereoFrame {
    let left_capture_ns = sf_shared::unix_time_ns();
    StereoFrame {
        robot_id: robot.id.to_string(),
        run_id: 1,
        sequence,
        left_capture_ns,
        // Unsynchronised webcams: the right one fires 12 ms later.
        right_capture_ns: left_capture_ns + 12_000_000,
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 5.0,
            jpeg_quality: 90,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg: robot.jpegs.0.clone(),
            right_jpeg: robot.jpegs.1.clone(),
        },
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_process_answers_two_robots_with_ranges_that_match_their_scenes() {
    serve_two_robots("").await;
}

/// The same bounds with `[server] fast_path = false`: both views whole on
/// every pair, no crops.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_full_frame_server_answers_with_the_same_range_bounds() {
    serve_two_robots("fast_path = false\n").await;
}

/// `server_lines`: extra `[server]` lines (empty: the defaults, which
/// track on crops).
async fn serve_two_robots(server_lines: &str) {
    let Some(server_bin) = server_binary("server_zenoh") else {
        return;
    };
    let robots = Arc::new(robots());

    let dir = tempfile::tempdir().expect("temp dir");
    let endpoint = loopback_endpoint();
    let server = ServerFixture::start(
        &server_bin,
        dir.path(),
        "server",
        &format!(
            "[server]\nrobots = [\"r-near\", \"r-far\"]\ntemplate_dir = \"templates\"\ntelemetry_period_s = 0.5\n{server_lines}preview_hz = 2.0\n\n[zenoh]\nlisten = [\"{endpoint}\"]\n"
        ),
        &[],
        &[],
    );
    let server_log = server.log_reader();

    let session = sf_shared::session::open(&ZenohSettings::connecting(&endpoint))
        .await
        .expect("zenoh session");
    let targets = session
        .declare_subscriber("follow/*/target")
        .await
        .expect("target subscriber");
    let telemetry = session
        .declare_subscriber("follow/*/telemetry/perception-server")
        .await
        .expect("telemetry subscriber");
    let previews = session
        .declare_subscriber("follow/*/preview")
        .await
        .expect("preview subscriber");

    // The server declares its liveliness once the network has loaded.
    wait_for_tokens(
        &session,
        "follow/*/alive/perception-server",
        2,
        Duration::from_secs(120),
        &server_log,
    )
    .await;

    // The robots: 5 Hz each, until the test ends.
    let streaming = Arc::new(AtomicBool::new(true));
    let publisher_session = session.clone();
    let publisher_robots = robots.clone();
    let publisher_flag = streaming.clone();
    let publisher = tokio::spawn(async move {
        let mut sequence = 0u64;
        while publisher_flag.load(Ordering::Relaxed) {
            sequence += 1;
            for robot in publisher_robots.iter() {
                let keys = RobotKeys::new(robot.id).expect("robot id");
                let payload = wire::encode(&frame(robot, sequence));
                let _ = publisher_session.put(keys.stereo(), payload).await;
            }
            if sequence == 15 {
                // A corrupt payload: the server must count it and carry on.
                // Blocking, not the default drop: with both tests' servers
                // saturating the CPU a full transmit queue would drop this one
                // message and the test would wait for a count that never comes.
                let _ = publisher_session
                    .put("follow/r-near/stereo", b"SFLW\x01\x00\x01garbage".to_vec())
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .await;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    });

    // Live enrolment of each robot's target from its current frame.
    for robot in robots.iter() {
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            let replies = session
                .get(RobotKeys::new(robot.id).expect("robot id").enroll())
                .timeout(Duration::from_secs(60))
                .await
                .expect("enrol query");
            let mut answer = None;
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    let text = sample.payload().try_to_string().expect("utf-8").to_string();
                    answer = serde_json::from_str::<serde_json::Value>(&text).ok();
                }
            }
            if let Some(answer) = &answer {
                if answer["ok"] == serde_json::Value::Bool(true) {
                    assert!(
                        answer["saved_to"]
                            .as_str()
                            .is_some_and(|p| Path::new(p).is_file()),
                        "{answer}"
                    );
                    break;
                }
            }
            assert!(
                Instant::now() < deadline,
                "enrolment of {} never succeeded (last answer {answer:?}); server log:\n{}",
                robot.id,
                server_log()
            );
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
    }

    // Estimates: wait for five tracked ones per robot, after the corrupt
    // payload went out.
    let mut tracked: BTreeMap<String, Vec<TargetEstimate>> = BTreeMap::new();
    let mut states: BTreeMap<String, Vec<TrackState>> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(180);
    while tracked.len() < 2 || tracked.values().any(|v| v.len() < 5) {
        let remaining = deadline.saturating_duration_since(Instant::now());
        assert!(
            !remaining.is_zero(),
            "not enough tracked estimates in 180 s: {states:?}; server log:\n{}",
            server_log()
        );
        let Ok(Ok(sample)) = tokio::time::timeout(remaining, targets.recv_async()).await else {
            continue;
        };
        let estimate: TargetEstimate =
            wire::decode(&sample.payload().to_bytes()).expect("a valid TargetEstimate");
        assert!(
            sample.key_expr().as_str() == format!("follow/{}/target", estimate.robot_id),
            "estimate for {} on {}",
            estimate.robot_id,
            sample.key_expr()
        );
        states
            .entry(estimate.robot_id.clone())
            .or_default()
            .push(estimate.state);
        if estimate.state == TrackState::Tracking && estimate.frame_sequence > 15 {
            tracked
                .entry(estimate.robot_id.clone())
                .or_default()
                .push(estimate);
        }
    }
    for robot in robots.iter() {
        let estimates = &tracked[robot.id];
        for e in estimates {
            let error = (e.range_m - robot.target_z_m) / robot.target_z_m;
            println!(
                "{} frame {}: range {:.3} m (truth {:.1}, error {:+.2} %), bearing {:+.2} deg (truth {:+.2}), sigma {:.3} m, similarity {:.2}, total {:.0} ms",
                robot.id,
                e.frame_sequence,
                e.range_m,
                robot.target_z_m,
                100.0 * error,
                e.bearing_rad.to_degrees(),
                robot.target_bearing_rad.to_degrees(),
                e.sigma_range_m,
                e.similarity,
                e.timings.total_ms
            );
            assert!(
                error.abs() < robot.bound,
                "{}: range {:.3} m vs {} m is off by {:.2} % (bound {:.0} %)",
                robot.id,
                e.range_m,
                robot.target_z_m,
                100.0 * error,
                100.0 * robot.bound
            );
            // The target, not the bystander (who is 0.3 rad to the other side).
            assert!(
                (e.bearing_rad - robot.target_bearing_rad).abs() < 0.05,
                "{}: bearing {:.3} rad, target at {:.3}",
                robot.id,
                e.bearing_rad,
                robot.target_bearing_rad
            );
            assert_eq!(e.range_method, RangeMethod::Keypoints);
            assert!(e.sigma_range_m > 0.0 && e.sigma_range_m < 0.5);
            assert!(e.timings.inference_ms > 0.0 && e.timings.total_ms >= e.timings.inference_ms);
        }
    }

    // The corrupt payload is in r-near's telemetry.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let remaining = deadline.saturating_duration_since(Instant::now());
        assert!(
            !remaining.is_zero(),
            "no telemetry counting the corrupt payload; server log:\n{}",
            server_log()
        );
        let Ok(Ok(sample)) = tokio::time::timeout(remaining, telemetry.recv_async()).await else {
            continue;
        };
        let t: Telemetry = wire::decode(&sample.payload().to_bytes()).expect("telemetry");
        if t.robot_id == "r-near" && t.counters.get("payloads_corrupt").copied().unwrap_or(0) >= 1 {
            assert!(t.counters.get("frames_processed").copied().unwrap_or(0) > 0);
            assert!(t.gauges.contains_key("inference_ms"));
            assert!(t.gauges.contains_key("skew_mean_abs_ms"));
            assert!(
                (t.gauges["skew_last_ms"] - 12.0).abs() < 1e-6,
                "{:?}",
                t.gauges
            );
            break;
        }
    }

    // The previews: the newest of each robot once it is tracking shows the
    // target highlighted where the target is.
    let mut checked = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while checked.len() < robots.len() {
        let remaining = deadline.saturating_duration_since(Instant::now());
        assert!(
            !remaining.is_zero(),
            "no preview with the target highlighted for every robot in 60 s (have {checked:?}); server log:\n{}",
            server_log()
        );
        let Ok(Ok(sample)) = tokio::time::timeout(remaining, previews.recv_async()).await else {
            continue;
        };
        assert_eq!(sample.encoding(), &zenoh::bytes::Encoding::IMAGE_JPEG);
        let key = sample.key_expr().as_str().to_string();
        let robot = robots
            .iter()
            .find(|r| key == format!("follow/{}/preview", r.id))
            .unwrap_or_else(|| panic!("preview on an unknown key {key}"));
        let jpeg = sample.payload().to_bytes();
        let image = opencv::imgcodecs::imdecode(
            &opencv::core::Vector::<u8>::from_slice(&jpeg),
            opencv::imgcodecs::IMREAD_COLOR,
        )
        .expect("the preview is a JPEG");
        assert_eq!((image.cols(), image.rows()), (640, 480), "{key}");
        let highlight = highlight_columns(&image);
        if highlight.len() < 300 {
            continue; // not tracking yet in that frame
        }
        let mean = highlight.iter().sum::<f64>() / highlight.len() as f64;
        let (min, max) = highlight
            .iter()
            .fold((f64::MAX, f64::MIN), |(lo, hi), x| (lo.min(*x), hi.max(*x)));
        let (target_px, other_px) = robot.left_columns_px;
        println!(
            "{} preview: {} kB, {} highlight pixels in columns {min:.0}..{max:.0} (mean {mean:.0}); target at {target_px:.0}, bystander at {other_px:.0}",
            robot.id,
            jpeg.len() / 1024,
            highlight.len()
        );
        assert!(
            (mean - target_px).abs() < 40.0,
            "{}: highlight centred on column {mean:.0}, target at {target_px:.0}",
            robot.id
        );
        assert!(
            min <= target_px && target_px <= max && !(min..=max).contains(&other_px),
            "{}: highlight spans {min:.0}..{max:.0}; target {target_px:.0}, bystander {other_px:.0}",
            robot.id
        );
        checked.insert(robot.id, highlight.len());
    }
    streaming.store(false, Ordering::Relaxed);
    let _ = publisher.await;
}

/// Columns of the pixels in the preview's target colour.
fn highlight_columns(image: &opencv::core::Mat) -> Vec<f64> {
    let width = image.cols() as usize;
    let bytes = image.data_bytes().expect("continuous BGR image");
    bytes
        .chunks_exact(3)
        .enumerate()
        .filter(|(_, bgr)| perception_server::preview::is_target_colour([bgr[0], bgr[1], bgr[2]]))
        .map(|(i, _)| (i % width) as f64)
        .collect()
}
