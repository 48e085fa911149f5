//! Streaming through the whole agent: real image-folder pairs are encoded
//! and published as StereoFrames over zenoh only while someone subscribes.

mod agent_util;

use std::path::{Path, PathBuf};
use std::time::Duration;

use agent_util::*;
use opencv::core::Vector;
use opencv::imgcodecs;
use opencv::prelude::*;
use robot_agent::capture::sources::ImageFolderPair;
use robot_agent::capture::SourceKind;
use sf_shared::wire::{self, StereoFrame, StereoImages, Telemetry};

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pairs_are_streamed_only_to_subscribers() {
    if !sf_shared::test_support::require_inputs(
        "pairs_are_streamed_only_to_subscribers",
        &sf_shared::test_support::missing_files([Path::new(DATA).join("left01.jpg")]),
        sf_shared::test_support::SETUP,
    ) {
        return;
    }
    let rig = Rig::start_with_source(
        "agent-stream",
        |cfg| {
            cfg.camera.source = SourceKind::ImageFolders;
            cfg.camera.left = Some(PathBuf::from(DATA));
            cfg.camera.right = Some(PathBuf::from(DATA));
            cfg.camera.left_prefix = "left".into();
            cfg.camera.right_prefix = "right".into();
            cfg.camera.jpeg_quality = 70;
            cfg.agent.telemetry_period_s = 0.3;
        },
        |cfg| {
            Some(
                Box::new(ImageFolderPair::open(&cfg.camera).expect("opencv sample pairs"))
                    as Box<dyn robot_agent::capture::StereoSource>,
            )
        },
    )
    .await;

    // Nobody subscribes yet: pairs are captured but not encoded.
    let telemetry = rig
        .operator
        .declare_subscriber(rig.keys.telemetry("robot-agent").expect("key"))
        .await
        .expect("telemetry subscriber");
    let skipping = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            let sample = telemetry.recv_async().await.expect("telemetry");
            let t: Telemetry = wire::decode(&sample.payload().to_bytes()).expect("decodes");
            let skipped = t
                .counters
                .get("capture_skipped_no_subscriber")
                .copied()
                .unwrap_or(0);
            if skipped >= 5 {
                return t;
            }
        }
    })
    .await
    .expect("telemetry shows skipped pairs");
    assert_eq!(skipping.counters.get("capture_published"), Some(&0));

    // A subscriber appears: frames arrive, decodable, in sequence order.
    let frames = rig
        .operator
        .declare_subscriber(rig.keys.stereo())
        .await
        .expect("stereo subscriber");
    let mut sequences = Vec::new();
    while sequences.len() < 5 {
        let sample = tokio::time::timeout(Duration::from_secs(10), frames.recv_async())
            .await
            .expect("a frame within 10 s")
            .expect("sample");
        let frame: StereoFrame = wire::decode(&sample.payload().to_bytes()).expect("decodes");
        assert_eq!(frame.robot_id, "agent-stream");
        assert_eq!(frame.camera.jpeg_quality, 70);
        assert!(frame.right_capture_ns >= frame.left_capture_ns);
        let StereoImages::Pair {
            left_jpeg,
            right_jpeg,
        } = &frame.images
        else {
            panic!("expected both images in one frame: {:?}", frame.images);
        };
        for jpeg in [left_jpeg, right_jpeg] {
            let image = imgcodecs::imdecode(&Vector::from_slice(jpeg), imgcodecs::IMREAD_COLOR)
                .expect("JPEG decodes");
            assert_eq!((image.cols(), image.rows()), (640, 480));
        }
        sequences.push(frame.sequence);
    }
    assert!(sequences.windows(2).all(|w| w[1] > w[0]), "{sequences:?}");
    drop(frames);
    let summary = rig.stop().await;
    let capture = summary.capture.expect("capture ran");
    eprintln!(
        "pairs {} published {} skipped {} max skew {:.2} ms",
        capture.pairs,
        capture.published,
        capture.skipped_no_subscriber,
        capture.max_abs_skew_ns as f64 / 1e6
    );
    assert!(capture.published >= 5 && capture.skipped_no_subscriber >= 5);
}
