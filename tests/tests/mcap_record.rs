//! `perception-server record` as a real process: it records a
//! real stereo pair, a target and a status published through
//! `sf_shared::publish` into an MCAP file, which the `mcap` crate reads back:
//! the JPEGs as `foxglove.CompressedImage` (base64 JSON, byte-identical), the
//! messages as JSON with `sf.<Kind>` JSON schemas, the JSON mirrors skipped,
//! and a summary section at the end (Foxglove needs it to seek).
//!
//! Beside them, the Foxglove view topics: the second test records one short
//! run with every kind of input and checks that the recording's view
//! channels are, topic for topic and schema for schema, the ones the live
//! server advertises (`sf_foxglove_view::channels`, the list
//! `operator-console` declares), and decodes a message of each schema
//! (protobuf against the FileDescriptorSet in the file, JSON against the
//! fields its schema names).
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{ChildStderr, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use e2e_tests::{real_image, tap_samples, workspace_binary, KillOnDrop};
use prost_reflect::{DescriptorPool, DynamicMessage, Value as PValue};
use serde_json::Value;
use sf_shared::config::ZenohSettings;
use sf_shared::keys::RobotKeys;
use sf_shared::people::{PeopleFrame, PersonView};
use sf_shared::publish::{declare_alive, StreamPublisher};
use sf_shared::wire::{
    CameraSettings, Pose2D, RangeMethod, RobotStatus, StageTimings, StereoFrame, StereoImages,
    TargetEstimate, Telemetry, TrackState, Twist2D,
};

/// Starts `perception-server record` listening on `endpoint`, stopping
/// after `count` samples; returns once it said it is recording.
fn start_recorder(
    endpoint: &str,
    count: u64,
    output: &Path,
) -> (KillOnDrop, BufReader<ChildStderr>) {
    let server_bin = workspace_binary("perception-server");
    assert!(
        server_bin.is_file(),
        "{} missing: build the workspace binaries first (`cargo build --workspace --bins`; deploy/test.sh does)",
        server_bin.display()
    );
    let mut recorder = KillOnDrop(
        Command::new(&server_bin)
            .args(["record", "--listen", endpoint, "-k", "follow/**", "--count"])
            .arg(count.to_string())
            .arg("--out")
            .arg(output)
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
    (recorder, stderr)
}

/// Waits (30 s at most) for the recorder to finish, successfully.
fn finish_recorder(recorder: &mut KillOnDrop, stderr: &mut BufReader<ChildStderr>) -> Vec<String> {
    let start = Instant::now();
    let status = loop {
        if let Some(status) = recorder.0.try_wait().expect("wait for the recorder") {
            break status;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the recorder did not finish its samples within 30 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let rest: Vec<String> = stderr.lines().map_while(Result::ok).collect();
    assert!(status.success(), "the recorder failed: {rest:?}");
    rest
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_holds_compressed_images_and_json_messages_with_schemas() {
    let left_jpeg = std::fs::read(real_image("left01.jpg")).expect("read left01.jpg");
    let right_jpeg = std::fs::read(real_image("right01.jpg")).expect("read right01.jpg");
    let dir = std::env::temp_dir().join(format!("sf-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let output = dir.join("run.mcap");
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");

    let (mut recorder, mut stderr) = start_recorder(&endpoint, 3, &output);
    // The recorder's subscription is declared before we connect, so open()
    // returns knowing it and the first puts reach it.
    let session = sf_shared::session::open(&ZenohSettings::connecting(&endpoint))
        .await
        .expect("open publisher session");
    let keys = RobotKeys::new("mcap-r1").expect("robot id");
    let frame = stereo_frame("mcap-r1", left_jpeg.clone(), right_jpeg.clone());
    StreamPublisher::<StereoFrame>::declare(&session, &keys.stereo())
        .await
        .expect("stereo stream")
        .put(&frame)
        .await
        .expect("put frame");
    StreamPublisher::<TargetEstimate>::declare(&session, &keys.target())
        .await
        .expect("target stream")
        .put(&target("mcap-r1", frame.left_capture_ns))
        .await
        .expect("put target");
    StreamPublisher::<RobotStatus>::declare(&session, &keys.status())
        .await
        .expect("status stream")
        .put(&status("mcap-r1", 5))
        .await
        .expect("put status");

    finish_recorder(&mut recorder, &mut stderr);
    session.close().await.expect("close");

    let bytes = std::fs::read(&output).expect("read the recording");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        mcap::Summary::read(&bytes).expect("summary").is_some(),
        "no summary section"
    );
    let mut by_topic = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).expect("mcap stream") {
        let message = message.expect("mcap message");
        if message.channel.topic.starts_with('/') {
            // The Foxglove view topics: the second test.
            continue;
        }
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

fn stereo_frame(robot: &str, left_jpeg: Vec<u8>, right_jpeg: Vec<u8>) -> StereoFrame {
    StereoFrame {
        robot_id: robot.into(),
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
            left_jpeg,
            right_jpeg,
        },
    }
}

fn target(robot: &str, capture_ns: u64) -> TargetEstimate {
    TargetEstimate {
        robot_id: robot.into(),
        run_id: 1,
        frame_sequence: 1,
        capture_ns,
        state: TrackState::Tracking,
        range_m: 3.5,
        bearing_rad: 0.25,
        sigma_range_m: 0.1,
        sigma_bearing_rad: 0.01,
        similarity: 0.9,
        ambiguous: false,
        range_method: RangeMethod::Centre,
        timings: StageTimings::default(),
    }
}

fn status(robot: &str, stamp_ns: u64) -> RobotStatus {
    RobotStatus {
        stamp_ns,
        pose: Pose2D {
            x_m: 1.0,
            y_m: 0.5,
            theta_rad: 0.1,
        },
        commanded: Twist2D {
            linear_m_per_s: 0.3,
            angular_rad_per_s: 0.0,
        },
        ..tap_samples::status(robot)
    }
}

/// What a decoded view message must carry, by schema (protobuf ones).
fn check_view_message(schema: &str, message: &DynamicMessage) -> Result<(), String> {
    let list_len = |f: &str| match message.get_field_by_name(f).map(|v| v.into_owned()) {
        Some(PValue::List(l)) => l.len(),
        _ => 0,
    };
    let ok = match schema {
        "foxglove.CompressedImage" => {
            let data = message
                .get_field_by_name("data")
                .and_then(|v| v.as_bytes().cloned())
                .unwrap_or_default();
            data.starts_with(&[0xFF, 0xD8])
        }
        "foxglove.ImageAnnotations" => list_len("texts") == 2,
        "foxglove.SceneUpdate" => list_len("entities") >= 4,
        "foxglove.FrameTransforms" => list_len("transforms") == 3,
        _ => false,
    };
    if ok {
        Ok(())
    } else {
        Err(format!("{schema}: unexpected content {message:?}"))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_carries_the_live_servers_foxglove_topics_and_schemas() {
    let left_jpeg = std::fs::read(real_image("left01.jpg")).expect("read left01.jpg");
    let right_jpeg = std::fs::read(real_image("right01.jpg")).expect("read right01.jpg");
    let dir = tempfile::tempdir().expect("temp dir");
    let output = dir.path().join("view.mcap");
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // stereo, people, target, status, telemetry, command, and a second
    // status after the recorder's 1 s `/nodes` tick.
    let (mut recorder, mut stderr) = start_recorder(&endpoint, 7, &output);

    let robot = "mcap-view";
    let session = sf_shared::session::open(&ZenohSettings::connecting(&endpoint))
        .await
        .expect("open publisher session");
    let keys = RobotKeys::new(robot).expect("robot id");
    let _alive = declare_alive(&session, &keys, "perception-server")
        .await
        .expect("liveliness token");
    let frame = stereo_frame(robot, left_jpeg, right_jpeg);
    StreamPublisher::<StereoFrame>::declare(&session, &keys.stereo())
        .await
        .expect("stereo stream")
        .put(&frame)
        .await
        .expect("put frame");
    let people = PeopleFrame {
        robot_id: robot.into(),
        run_id: 7,
        frame_sequence: 1,
        capture_ns: frame.left_capture_ns,
        image_width_px: 640,
        image_height_px: 480,
        people: vec![
            PersonView {
                index: 0,
                bbox_px: [100.0, 50.0, 80.0, 300.0],
                keypoints: vec![Some([140.0, 60.0, 0.9]), Some([140.0, 120.0, 0.8])],
                similarity: Some(0.9),
            },
            PersonView {
                index: 1,
                bbox_px: [400.0, 80.0, 60.0, 200.0],
                keypoints: vec![Some([430.0, 90.0, 0.9]), None],
                similarity: Some(0.4),
            },
        ],
        target_index: Some(0),
        limbs: vec![[0, 1]],
        template_rgb: Some([200, 190, 150]),
    };
    session
        .put(keys.people(), sf_shared::people::encode(&people))
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .await
        .expect("put people");
    StreamPublisher::<TargetEstimate>::declare(&session, &keys.target())
        .await
        .expect("target stream")
        .put(&target(robot, frame.left_capture_ns))
        .await
        .expect("put target");
    let mut statuses = StreamPublisher::<RobotStatus>::declare(&session, &keys.status())
        .await
        .expect("status stream");
    statuses
        .put(&status(robot, frame.left_capture_ns))
        .await
        .expect("put status");
    let telemetry_key = keys.telemetry("perception-server").expect("telemetry key");
    StreamPublisher::<Telemetry>::declare(&session, &telemetry_key)
        .await
        .expect("telemetry stream")
        .put(&Telemetry {
            node: "perception-server".into(),
            robot_id: robot.into(),
            stamp_ns: frame.left_capture_ns,
            counters: [("frames".to_string(), 1)].into_iter().collect(),
            gauges: Default::default(),
        })
        .await
        .expect("put telemetry");
    // A command typed as JSON, as `zenoh put` sends it.
    session
        .put(
            keys.cmd(),
            format!(
                r#"{{"robot_id":"{robot}","operator":"test","issued_ns":1700000000200000000,"action":"e_stop"}}"#
            ),
        )
        .await
        .expect("put command");
    tokio::time::sleep(Duration::from_millis(1500)).await;
    statuses
        .put(&status(robot, frame.left_capture_ns + 100_000_000))
        .await
        .expect("put status");
    let rest = finish_recorder(&mut recorder, &mut stderr);
    assert!(
        rest.iter()
            .any(|l| l.contains("7 samples recorded, 0 skipped")
                && l.contains(&format!("view of robot {robot}"))),
        "{rest:?}"
    );
    drop(_alive);
    session.close().await.expect("close");

    let bytes = std::fs::read(&output).expect("read the recording");
    let live: BTreeSet<(String, String, String)> = sf_foxglove_view::channels()
        .into_iter()
        .map(|c| (c.topic.to_string(), c.schema.name, c.message_encoding))
        .collect();
    let mut recorded = BTreeSet::new();
    let mut decoded: BTreeMap<String, String> = BTreeMap::new();
    let mut bus_topics = BTreeSet::new();
    let mut command_bus = None;
    for message in mcap::MessageStream::new(&bytes).expect("mcap stream") {
        let message = message.expect("mcap message");
        let channel = &message.channel;
        let schema = channel.schema.as_ref().expect("every channel has a schema");
        if !channel.topic.starts_with('/') {
            bus_topics.insert(channel.topic.clone());
            if channel.topic == keys.cmd() {
                command_bus = Some(serde_json::from_slice::<Value>(&message.data).expect("JSON"));
            }
            continue;
        }
        recorded.insert((
            channel.topic.clone(),
            schema.name.clone(),
            channel.message_encoding.clone(),
        ));
        if decoded.contains_key(&schema.name) {
            continue;
        }
        let result = match schema.encoding.as_str() {
            "protobuf" => {
                let pool = DescriptorPool::decode(&schema.data[..]).expect("a FileDescriptorSet");
                assert!(
                    pool.files().any(|f| f.name()
                        == format!(
                            "foxglove/{}.proto",
                            schema.name.trim_start_matches("foxglove.")
                        )),
                    "{}: not the SDK's foxglove/*.proto",
                    schema.name
                );
                let descriptor = pool
                    .get_message_by_name(&schema.name)
                    .expect("schema in its descriptor set");
                let message = DynamicMessage::decode(descriptor, &message.data[..])
                    .unwrap_or_else(|e| panic!("{}: does not decode: {e}", channel.topic));
                check_view_message(&schema.name, &message)
            }
            "jsonschema" => {
                let schema_json: Value = serde_json::from_slice(&schema.data).expect("JSON schema");
                let body: Value = serde_json::from_slice(&message.data).unwrap_or_else(|e| {
                    panic!(
                        "{}: not JSON ({e}): {:?}",
                        channel.topic,
                        String::from_utf8_lossy(&message.data[..message.data.len().min(80)])
                    )
                });
                let missing: Vec<&String> = schema_json["properties"]
                    .as_object()
                    .expect("properties")
                    .keys()
                    .filter(|f| body.get(f.as_str()).is_none())
                    .collect();
                if missing.is_empty() {
                    Ok(())
                } else {
                    Err(format!("{}: fields {missing:?} missing", channel.topic))
                }
            }
            other => panic!("{}: schema encoding {other}", channel.topic),
        };
        result.unwrap_or_else(|e| panic!("{e}"));
        decoded.insert(schema.name.clone(), channel.topic.clone());
    }
    assert_eq!(
        recorded, live,
        "recorded view channels vs the live server's"
    );
    let schemas: BTreeSet<String> = live.iter().map(|(_, s, _)| s.clone()).collect();
    assert_eq!(
        decoded.keys().cloned().collect::<BTreeSet<_>>(),
        schemas,
        "one message of each schema decoded"
    );
    // The bus topics are still there for replay and report, people and the
    // JSON-typed command included.
    for key in [
        keys.stereo(),
        keys.people(),
        keys.target(),
        keys.status(),
        keys.cmd(),
    ] {
        assert!(
            bus_topics.contains(&key),
            "{key} not recorded: {bus_topics:?}"
        );
    }
    let command = command_bus.expect("command recorded");
    assert_eq!(command["operator"], "test");

    // `replay` of this recording reports its steps on stderr with the
    // elapsed time (the pose network is needed to replay).
    let root = e2e_tests::workspace_root();
    let model = [
        root.join("models/openpose-mobilenet-thin.onnx"),
        root.join("models/onnxruntime.path"),
    ];
    if e2e_tests::require_inputs(
        "mcap_record replay progress check",
        &e2e_tests::missing_files(&model),
        e2e_tests::SETUP,
    ) {
        let out = dir.path().join("view.replay.mcap");
        let replay = Command::new(workspace_binary("perception-server"))
            .arg("replay")
            .arg(&output)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("run replay");
        let progress = String::from_utf8_lossy(&replay.stderr);
        assert!(replay.status.success(), "replay failed: {progress}");
        for step in [
            "] building the pipeline",
            "] replaying ",
            "] replayed 1 pairs",
            "] done",
        ] {
            assert!(
                progress
                    .lines()
                    .any(|l| l.starts_with("perception-server replay: [") && l.contains(step)),
                "no progress line {step:?} on stderr: {progress}"
            );
        }
    }
}
