//! `perception-server record` as a real process: it records a
//! real stereo pair, a target and a status published through
//! `sf_shared::publish` into an MCAP file, which the `mcap` crate reads back:
//! the JPEGs as `foxglove.CompressedImage` (base64 JSON, byte-identical), the
//! messages as JSON with `sf.<Kind>` JSON schemas, the JSON mirrors skipped,
//! and a summary section at the end (Foxglove needs it to seek).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use e2e_tests::{real_image, workspace_binary, KillOnDrop};
use serde_json::Value;
use sf_shared::config::ZenohSettings;
use sf_shared::keys::RobotKeys;
use sf_shared::publish::StreamPublisher;
use sf_shared::wire::{
    CameraSettings, ControllerState, Pose2D, RangeMethod, RobotStatus, StageTimings, StereoFrame,
    StereoImages, TargetEstimate, TrackState, Twist2D,
};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_holds_compressed_images_and_json_messages_with_schemas() {
    let left_jpeg = std::fs::read(real_image("left01.jpg")).expect("read left01.jpg");
    let right_jpeg = std::fs::read(real_image("right01.jpg")).expect("read right01.jpg");
    let dir = std::env::temp_dir().join(format!("sf-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let output = dir.join("run.mcap");
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");

    let server_bin = workspace_binary("perception-server");
    assert!(
        server_bin.is_file(),
        "{} missing: build the workspace binaries first (`cargo build --workspace --bins`; deploy/test.sh does)",
        server_bin.display()
    );
    let mut recorder = KillOnDrop(
        Command::new(&server_bin)
            .args([
                "record",
                "--listen",
                &endpoint,
                "-k",
                "follow/**",
                "--count",
                "3",
                "--out",
            ])
            .arg(&output)
            .stderr(Stdio::piped())
            .spawn()
            .expect("start perception-server record"),
    );
    let mut stderr = BufReader::new(recorder.0.stderr.take().expect("stderr"));
    let mut ready = String::new();
    stderr
        .read_line(&mut ready)
        .expect("read the recorder's stderr");
    assert!(ready.contains("recording"), "the recorder said: {ready}");

    // The recorder's subscription is declared before we connect, so open()
    // returns knowing it and the first puts reach it.
    let session = sf_shared::session::open(&ZenohSettings::connecting(&endpoint))
        .await
        .expect("open publisher session");
    let keys = RobotKeys::new("mcap-r1").expect("robot id");
    let frame = StereoFrame {
        robot_id: "mcap-r1".into(),
        run_id: 1,
        sequence: 1,
        left_capture_ns: 1_700_000_000_123_000_000,
        right_capture_ns: 1_700_000_000_123_400_000,
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 15.0,
            jpeg_quality: 80,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg: left_jpeg.clone(),
            right_jpeg: right_jpeg.clone(),
        },
    };
    StreamPublisher::<StereoFrame>::declare(&session, &keys.stereo())
        .await
        .expect("stereo stream")
        .put(&frame)
        .await
        .expect("put frame");
    StreamPublisher::<TargetEstimate>::declare(&session, &keys.target())
        .await
        .expect("target stream")
        .put(&TargetEstimate {
            robot_id: "mcap-r1".into(),
            run_id: 1,
            frame_sequence: 1,
            capture_ns: frame.left_capture_ns,
            state: TrackState::Tracking,
            range_m: 3.5,
            bearing_rad: 0.25,
            sigma_range_m: 0.1,
            sigma_bearing_rad: 0.01,
            similarity: 0.9,
            ambiguous: false,
            range_method: RangeMethod::Centre,
            timings: StageTimings::default(),
        })
        .await
        .expect("put target");
    StreamPublisher::<RobotStatus>::declare(&session, &keys.status())
        .await
        .expect("status stream")
        .put(&RobotStatus {
            robot_id: "mcap-r1".into(),
            run_id: 1,
            stamp_ns: 5,
            pose: Pose2D::default(),
            velocity: Twist2D::default(),
            commanded: Twist2D::default(),
            battery_v: 12.0,
            stall_left: false,
            stall_right: false,
            bumpers: 0,
            motors_enabled: true,
            hardware_estop: false,
            link_up: true,
            controller: ControllerState::Idle,
            stop_reason: None,
        })
        .await
        .expect("put status");

    let start = Instant::now();
    let status = loop {
        if let Some(status) = recorder.0.try_wait().expect("wait for the recorder") {
            break status;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the recorder did not finish after 3 samples within 30 s"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let rest: Vec<String> = stderr.lines().map_while(Result::ok).collect();
    assert!(status.success(), "the recorder failed: {rest:?}");
    session.close().await.expect("close");

    let bytes = std::fs::read(&output).expect("read the recording");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        mcap::Summary::read(&bytes).expect("summary").is_some(),
        "no summary section"
    );
    let mut by_topic = std::collections::BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).expect("mcap stream") {
        let message = message.expect("mcap message");
        let schema = message
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(message.channel.message_encoding, "json");
        assert_eq!(schema.encoding, "jsonschema");
        serde_json::from_slice::<Value>(&schema.data).expect("schema is JSON");
        let body: Value = serde_json::from_slice(&message.data).expect("message is JSON");
        by_topic.insert(
            message.channel.topic.clone(),
            (schema.name.clone(), body, message.publish_time),
        );
    }
    let topics: Vec<&str> = by_topic.keys().map(String::as_str).collect();
    assert_eq!(
        topics,
        [
            "follow/mcap-r1/status",
            "follow/mcap-r1/stereo",
            "follow/mcap-r1/stereo/left",
            "follow/mcap-r1/stereo/right",
            "follow/mcap-r1/target",
        ],
        "mirror keys must not be recorded"
    );
    let decode = |v: &Value| {
        base64::engine::general_purpose::STANDARD
            .decode(v.as_str().expect("data is a string"))
            .expect("data is base64")
    };
    let (schema, left, stamp) = &by_topic["follow/mcap-r1/stereo/left"];
    assert_eq!(schema, "foxglove.CompressedImage");
    assert_eq!(left["format"], "jpeg");
    assert_eq!(left["timestamp"]["sec"], 1_700_000_000u64);
    assert_eq!(left["timestamp"]["nsec"], 123_000_000u64);
    assert_eq!(*stamp, frame.left_capture_ns);
    assert_eq!(decode(&left["data"]), left_jpeg);
    assert_eq!(
        decode(&by_topic["follow/mcap-r1/stereo/right"].1["data"]),
        right_jpeg
    );
    let (schema, target, _) = &by_topic["follow/mcap-r1/target"];
    assert_eq!(schema, "sf.TargetEstimate");
    assert_eq!(target["range_m"], 3.5);
    let (schema, view, _) = &by_topic["follow/mcap-r1/stereo"];
    assert_eq!(schema, "sf.StereoFrame");
    assert_eq!(view["left_jpeg_bytes"], left_jpeg.len());
}
