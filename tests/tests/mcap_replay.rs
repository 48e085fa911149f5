//! Record, replay and report a real run, all real processes over zenoh on
//! loopback with the real network:
//!
//! 1. `perception-server enroll` makes the template from the left image of
//!    a composited scene (the beige-coat man of bus.jpg at 3 m, a bystander
//!    at 5 m, exact pinhole geometry over a real background);
//! 2. `perception-server run` serves the robot with that template while
//!    `perception-server record --template` records everything (frames,
//!    the server's estimates, the test's robot statuses) and attaches it;
//!    the test sends each pair after the estimate of the previous one, so
//!    the server answers every frame it got;
//! 3. `perception-server replay` (template from the recording) must give
//!    every served frame a measured range within 2 cm of the served one
//!    (the default: tracking crops), and both views whole on every pair
//!    (`--config` with `fast_path = false`) ranges within 4 % of the truth;
//! 4. `perception-server report` on the replay's output writes a 960x480
//!    PNG with both series drawn inside the plot area;
//! 5. a recording cut in half and a non-MCAP file are refused with an error
//!    that says so (exit status 2), never a panic.
//!
//! Needs `bash deploy/setup.sh` (model, ONNX Runtime, images) and the
//! workspace binaries (`cargo build --workspace --bins`).
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use e2e_tests::{
    loopback_endpoint, server_binary, tap_samples, wait_for_tokens, workspace_binary,
    workspace_root, KillOnDrop, ServerFixture, BACKGROUND,
};
use opencv::prelude::*;
use serde_json::Value;
use sf_shared::config::ZenohSettings;
use sf_shared::geometry::PinholeRig;
use sf_shared::keys::RobotKeys;
use sf_shared::publish::StreamPublisher;
use sf_shared::wire::{
    self, CameraSettings, RobotStatus, StereoFrame, StereoImages, TargetEstimate, Twist2D,
};
use sf_test_kit::stereo::{
    encode_jpeg, PersonCrop, Placement, Scene, BUS_BEIGE_COAT, BUS_BLACK_COAT,
};

const ROBOT: &str = "r-mcap";
const TARGET_Z_M: f64 = 3.0;
/// Pairs the server answers in the recording.
const PAIRS: u64 = 8;

fn read(path: &Path) -> opencv::core::Mat {
    let image = opencv::imgcodecs::imread(path, opencv::imgcodecs::IMREAD_COLOR).expect("imread");
    assert!(image.cols() > 0, "{} did not decode", path.display());
    image
}

/// Left and right images of the scene, and the left JPEG's PNG for enrolment.
fn scene(dir: &Path) -> (Vec<u8>, Vec<u8>, PathBuf) {
    let photo = read(&workspace_root().join("test-data/bus.jpg"));
    let cut = |(_, rect, height_m, bottom_m): (&str, [i32; 4], f64, f64)| {
        PersonCrop::cut(&photo, rect, height_m, bottom_m).expect("crop")
    };
    let (target, other) = (cut(BUS_BEIGE_COAT), cut(BUS_BLACK_COAT));
    let rig = PinholeRig::paper();
    let scene = Scene::new(rig, 1.0, &read(Path::new(BACKGROUND))).expect("scene");
    let (left, right) = scene
        .render(&[
            (&target, Placement::at_bearing(&rig, TARGET_Z_M, 0.05)),
            (&other, Placement::at_bearing(&rig, 5.0, -0.3)),
        ])
        .expect("render");
    let png = dir.join("left.png");
    opencv::imgcodecs::imwrite(&png, &left, &opencv::core::Vector::new()).expect("write png");
    (
        encode_jpeg(&left, 90).expect("jpeg"),
        encode_jpeg(&right, 90).expect("jpeg"),
        png,
    )
}

fn frame(jpegs: &(Vec<u8>, Vec<u8>), sequence: u64) -> StereoFrame {
    let left_capture_ns = sf_shared::unix_time_ns();
    StereoFrame {
        robot_id: ROBOT.into(),
        run_id: 1,
        sequence,
        left_capture_ns,
        right_capture_ns: left_capture_ns + 8_000_000,
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 5.0,
            jpeg_quality: 90,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg: jpegs.0.clone(),
            right_jpeg: jpegs.1.clone(),
        },
    }
}

fn status(commanded_m_per_s: f64) -> RobotStatus {
    RobotStatus {
        stamp_ns: sf_shared::unix_time_ns(),
        commanded: Twist2D {
            linear_m_per_s: commanded_m_per_s,
            angular_rad_per_s: 0.0,
        },
        ..tap_samples::status(ROBOT)
    }
}

fn run_server(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(workspace_binary("perception-server"))
        .args(args)
        .output()
        .expect("run perception-server")
}

fn text(output: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

fn json_of(output: &Output) -> Value {
    assert!(output.status.success(), "{}", text(output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {}", text(output)))
}

/// Served estimates as the mcap crate reads them from a file: (sequence, range).
fn ranges_on(file: &Path, topic: &str) -> Vec<(u64, Option<f64>)> {
    let bytes = std::fs::read(file).expect("read recording");
    mcap::MessageStream::new(&bytes)
        .expect("mcap")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic == topic)
        .map(|m| {
            let v: Value = serde_json::from_slice(&m.data).expect("json");
            let tracking = v["state"] == "tracking" && v["range_method"] != "predicted";
            (
                v["frame_sequence"].as_u64().expect("sequence"),
                v["range_m"].as_f64().filter(|_| tracking),
            )
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_run_replays_to_the_same_ranges_and_reports_a_plot() {
    let Some(server_bin) = server_binary("mcap_replay") else {
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let (left_jpeg, right_jpeg, left_png) = scene(dir.path());
    let jpegs = (left_jpeg, right_jpeg);

    // 1. The template, from the left image.
    let template = dir.path().join(format!("{ROBOT}.json"));
    let enrolled = run_server(&[
        "enroll".as_ref(),
        "--image".as_ref(),
        left_png.as_os_str(),
        "--out".as_ref(),
        template.as_os_str(),
    ]);
    assert!(enrolled.status.success(), "enroll: {}", text(&enrolled));

    // 2. Server and recorder. zenoh peers do not forward for each other, so
    // the recorder listens for the test's session and dials the server.
    let (server_endpoint, recorder_endpoint) = (loopback_endpoint(), loopback_endpoint());
    let server = ServerFixture::start(
        &server_bin,
        dir.path(),
        "server",
        &format!("[server]\nrobots = [\"{ROBOT}\"]\ntemplate_dir = \".\"\n"),
        &["--listen", &server_endpoint],
        &[],
    );
    let recording = dir.path().join("run.mcap");
    let recorder_log = dir.path().join("recorder.log");
    let mut recorder = KillOnDrop(
        Command::new(&server_bin)
            .args(["record", "--listen", &recorder_endpoint])
            .args(["--connect", &server_endpoint, "--template"])
            .arg(&template)
            .arg("--out")
            .arg(&recording)
            .stderr(std::fs::File::create(&recorder_log).expect("log"))
            .spawn()
            .expect("start the recorder"),
    );
    let log = |path: &Path| std::fs::read_to_string(path).unwrap_or_default();
    let start = Instant::now();
    while !log(&recorder_log).contains("recording") {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the recorder did not start: {}",
            log(&recorder_log)
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut settings = ZenohSettings::connecting(&server_endpoint);
    settings.connect.push(recorder_endpoint.clone());
    let session = sf_shared::session::open(&settings).await.expect("session");
    let targets = session
        .declare_subscriber(format!("follow/{ROBOT}/target"))
        .await
        .expect("target subscriber");
    wait_for_tokens(
        &session,
        &format!("follow/{ROBOT}/alive/perception-server"),
        1,
        Duration::from_secs(120),
        server.log_reader(),
    )
    .await;

    // One pair at a time: the next after the estimate of the last. A pair
    // sent before the server subscribed goes unanswered; send another.
    // Published as the agent does: bincode with its encoding, JSON mirrors.
    let keys = RobotKeys::new(ROBOT).expect("robot id");
    let mut stereo = StreamPublisher::<StereoFrame>::declare(&session, &keys.stereo())
        .await
        .expect("stereo stream");
    let mut statuses = StreamPublisher::<RobotStatus>::declare(&session, &keys.status())
        .await
        .expect("status stream");
    let mut served: Vec<TargetEstimate> = Vec::new();
    let mut sequence = 0;
    let deadline = Instant::now() + Duration::from_secs(300);
    while (served.len() as u64) < PAIRS {
        sequence += 1;
        stereo
            .put(&frame(&jpegs, sequence))
            .await
            .expect("put frame");
        statuses
            .put(&status(0.1 * served.len() as f64))
            .await
            .expect("put status");
        let wait_until =
            Instant::now() + Duration::from_secs(if served.is_empty() { 5 } else { 60 });
        while Instant::now() < wait_until {
            let Ok(Ok(sample)) = tokio::time::timeout(
                wait_until.saturating_duration_since(Instant::now()),
                targets.recv_async(),
            )
            .await
            else {
                break;
            };
            let estimate: TargetEstimate =
                wire::decode(&sample.payload().to_bytes()).expect("estimate");
            if estimate.frame_sequence == sequence {
                served.push(estimate);
                break;
            }
        }
        assert!(
            Instant::now() < deadline,
            "{} estimates in 300 s; server log:\n{}",
            served.len(),
            server.log()
        );
    }
    // Let the last estimate reach the recorder, then stop it as Ctrl-C would.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let interrupted = Command::new("kill")
        .args(["-INT", &recorder.0.id().to_string()])
        .status()
        .expect("kill -INT");
    assert!(interrupted.success());
    let finish = Instant::now();
    let exit = loop {
        if let Some(exit) = recorder.0.try_wait().expect("wait") {
            break exit;
        }
        assert!(
            finish.elapsed() < Duration::from_secs(30),
            "the recorder did not stop on SIGINT"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(exit.success(), "recorder: {}", log(&recorder_log));
    session.close().await.expect("close");
    let recorded = ranges_on(&recording, &format!("follow/{ROBOT}/target"));
    assert!(
        recorded.len() as u64 >= PAIRS,
        "{} estimates recorded: {}",
        recorded.len(),
        log(&recorder_log)
    );

    // 3. Replay, the template taken from the recording.
    let replayed_file = dir.path().join("run.replay.mcap");
    let summary = json_of(&run_server(&[
        "replay".as_ref(),
        recording.as_os_str(),
        "--json".as_ref(),
    ]));
    eprintln!("replay summary: {summary}");
    let robot = &summary["robots"][ROBOT];
    assert_eq!(robot["template"], "recording", "{summary}");
    let comparison = &robot["comparison"];
    assert!(
        comparison["common"].as_u64() >= Some(PAIRS),
        "every served frame replayed: {summary}"
    );
    let both = comparison["both_measured"].as_u64().unwrap_or(0);
    assert!(both >= PAIRS / 2, "{summary}");
    assert_eq!(comparison["recorded_only"], 0, "{summary}");
    let max_diff = comparison["range_max_abs_diff_m"]
        .as_f64()
        .expect("max diff");
    assert!(
        max_diff <= 0.02,
        "replayed ranges {max_diff} m off the served ones: {summary}"
    );
    // The output holds the recording and the replayed estimates; check them
    // with the mcap crate against the truth.
    let replayed = ranges_on(&replayed_file, &format!("follow/{ROBOT}/target/replay"));
    assert_eq!(
        replayed.len() as u64,
        summary["pairs"].as_u64().expect("pairs")
    );
    assert_eq!(
        ranges_on(&replayed_file, &format!("follow/{ROBOT}/target")),
        recorded,
        "the recorded estimates are copied unchanged"
    );
    let measured: Vec<f64> = replayed.iter().filter_map(|(_, r)| *r).collect();
    assert!(measured.len() as u64 >= PAIRS / 2, "{replayed:?}");
    for range in &measured {
        assert!(
            (range - TARGET_Z_M).abs() <= 0.04 * TARGET_Z_M,
            "replayed range {range} m, truth {TARGET_Z_M} m"
        );
    }

    // Both views whole offline: the same recording, another method.
    let fast_config = dir.path().join("full-frame.toml");
    std::fs::write(&fast_config, "[server]\nfast_path = false\n").expect("full-frame config");
    let fast_file = dir.path().join("fast.mcap");
    let fast = json_of(&run_server(&[
        "replay".as_ref(),
        recording.as_os_str(),
        "--config".as_ref(),
        fast_config.as_os_str(),
        "--out".as_ref(),
        fast_file.as_os_str(),
        "--json".as_ref(),
    ]));
    eprintln!("full-frame replay summary: {fast}");
    let fast_ranges: Vec<f64> = ranges_on(&fast_file, &format!("follow/{ROBOT}/target/replay"))
        .into_iter()
        .filter_map(|(_, r)| r)
        .collect();
    assert!(fast_ranges.len() as u64 >= PAIRS / 2, "{fast}");
    for range in &fast_ranges {
        assert!(
            (range - TARGET_Z_M).abs() <= 0.04 * TARGET_Z_M,
            "full-frame range {range} m, truth {TARGET_Z_M} m"
        );
    }

    // 4. The report of the replay's output.
    let png = dir.path().join("range.png");
    let report = json_of(&run_server(&[
        "report".as_ref(),
        replayed_file.as_os_str(),
        "--out".as_ref(),
        png.as_os_str(),
        "--goal".as_ref(),
        "2".as_ref(),
        "--json".as_ref(),
    ]));
    eprintln!("report summary: {report}");
    assert_eq!(report["robot"], ROBOT);
    assert_eq!(report["estimates"].as_u64(), Some(recorded.len() as u64));
    assert!(report["replay"].is_object(), "{report}");
    assert_eq!(
        report["max_commanded_m_per_s"].as_f64().map(|v| v > 0.0),
        Some(true)
    );
    let image = read(&png);
    assert_eq!((image.cols(), image.rows()), (960, 480));
    // Inside the plot area (margins 70/70/50/50) a blank chart is white and
    // grid grey: the series' colours there are the run's points.
    let (mut green, mut blue, mut orange) = (0, 0, 0);
    for y in 50..430 {
        for x in 71..890 {
            let p = image.at_2d::<opencv::core::Vec3b>(y, x).expect("pixel");
            match [p[0], p[1], p[2]] {
                [40, 160, 40] => green += 1,
                [200, 90, 20] => blue += 1,
                // The speed line is anti-aliased: orange blended with white.
                [b, g, r] if b < 150 && (100..210).contains(&g) && r > 200 => orange += 1,
                _ => {}
            }
        }
    }
    assert!(
        green > 20 && blue > 20 && orange > 5,
        "plot pixels: recorded {green}, replayed {blue}, speed {orange}"
    );

    // To look at the files: SF_KEEP_MCAP_DIR=/some/dir keeps copies.
    if let Some(keep) = std::env::var_os("SF_KEEP_MCAP_DIR") {
        let keep = PathBuf::from(keep);
        std::fs::create_dir_all(&keep).expect("keep dir");
        for file in [&recording, &replayed_file, &fast_file, &png] {
            if let Some(name) = file.file_name() {
                std::fs::copy(file, keep.join(name)).expect("keep a copy");
            }
        }
    }

    // 5. Damaged files: a clear error, exit status 2, no panic.
    let bytes = std::fs::read(&recording).expect("read");
    let half = dir.path().join("half.mcap");
    std::fs::write(&half, &bytes[..bytes.len() / 2]).expect("write half");
    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(&garbage, b"this is not an MCAP file").expect("write garbage");
    for (file, command) in [(&half, "replay"), (&half, "report"), (&garbage, "report")] {
        let output = run_server(&[command.as_ref(), file.as_os_str()]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(
            output.status.code(),
            Some(2),
            "{command}: {}",
            text(&output)
        );
        assert!(
            stderr.contains("MCAP") && !stderr.contains("panicked"),
            "{command} {}: {stderr}",
            file.display()
        );
    }
    assert!(
        !dir.path().join("half.replay.mcap").exists(),
        "a failed replay leaves no half-written output"
    );
}
