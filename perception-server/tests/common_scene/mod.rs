//! Composited stereo scenes for the fusion, tracking and server tests: real
//! people from the photos setup installs, pasted at exact pinhole geometry
//! over a real background (see `sf_test_kit::stereo`).

#![allow(dead_code)] // each test binary uses a different subset

use std::path::{Path, PathBuf};

use opencv::core::Mat;
use opencv::prelude::*;
use perception_server::fusion::View;
use perception_server::pose::Person;
use perception_server::server::pipeline::decode_jpeg;
use sf_shared::geometry::PinholeRig;
use sf_test_kit::stereo::{
    encode_jpeg, PersonCrop, Placement, Scene, BUS_BEIGE_COAT, BUS_BLACK_COAT,
};

/// Camera height of the composited rig, metres (a webcam bracket on a
/// Pioneer 3-AT).
pub const CAMERA_HEIGHT_M: f64 = 1.0;

use sf_shared::test_support::{missing_files, require_inputs, workspace_root, SETUP};

/// The model, runtime and images these tests need.
fn needed() -> [PathBuf; 4] {
    let root = workspace_root();
    [
        root.join("models/openpose-mobilenet-thin.onnx"),
        root.join("models/onnxruntime.path"),
        root.join("test-data/bus.jpg"),
        PathBuf::from("/usr/share/doc/opencv-doc/examples/data/building.jpg"),
    ]
}

/// True when `test` must return: an input is missing and a developer opted
/// out (a loud SKIP line); in CI and under `deploy/test.sh` a missing
/// input panics naming it (`sf_shared::test_support::require_inputs`).
pub fn skip(test: &str) -> bool {
    !require_inputs(test, &missing_files(needed()), SETUP)
}

fn read(path: &Path) -> Mat {
    let image = opencv::imgcodecs::imread(path, opencv::imgcodecs::IMREAD_COLOR).expect("imread");
    assert!(image.cols() > 0, "{} did not decode", path.display());
    image
}

/// Both people of bus.jpg: the beige coat (the target) and the black coat.
pub fn crops() -> (PersonCrop, PersonCrop) {
    let photo = read(&workspace_root().join("test-data/bus.jpg"));
    let cut = |(_, rect, height_m, bottom_m): (&str, [i32; 4], f64, f64)| {
        PersonCrop::cut(&photo, rect, height_m, bottom_m).expect("crop")
    };
    (cut(BUS_BEIGE_COAT), cut(BUS_BLACK_COAT))
}

/// The paper's rig over opencv-doc's building.jpg.
pub fn scene() -> Scene {
    let background = read(Path::new(
        "/usr/share/doc/opencv-doc/examples/data/building.jpg",
    ));
    Scene::new(PinholeRig::paper(), CAMERA_HEIGHT_M, &background).expect("scene")
}

/// Renders a pair and passes it through JPEG as the robot would send it.
pub fn render_jpeg(scene: &Scene, people: &[(&PersonCrop, Placement)]) -> (Vec<u8>, Vec<u8>) {
    let (left, right) = scene.render(people).expect("render");
    (
        encode_jpeg(&left, 90).expect("jpeg"),
        encode_jpeg(&right, 90).expect("jpeg"),
    )
}

/// Decodes a rendered JPEG pair.
pub fn decode_pair(jpegs: &(Vec<u8>, Vec<u8>)) -> (Mat, Mat) {
    (
        decode_jpeg(&jpegs.0, View::Left, 0).expect("left"),
        decode_jpeg(&jpegs.1, View::Right, 0).expect("right"),
    )
}

/// Column where a placement's centre line lands in a view, pixels.
pub fn expected_column_px(rig: &PinholeRig, at: Placement, view: View) -> f64 {
    let eye_m = match view {
        View::Left => 0.0,
        View::Right => rig.baseline_m,
    };
    rig.cx_px + rig.focal_px * (at.x_m - eye_m) / at.z_m
}

/// The detected person whose keypoint box centre is nearest `column_px`,
/// among those with at least `min_keypoints`.
pub fn person_near(people: &[Person], column_px: f64, min_keypoints: usize) -> Option<&Person> {
    people
        .iter()
        .filter(|p| p.keypoint_count() >= min_keypoints)
        .filter_map(|p| {
            let [x, _, w, _] = p.bbox()?;
            Some((p, (f64::from(x + w / 2.0) - column_px).abs()))
        })
        .filter(|(_, distance)| *distance < 80.0)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(p, _)| p)
}

/// The frame period of the walking sequences, ns (10 Hz).
pub const FRAME_NS: u64 = 100_000_000;

/// Frame `sequence` of a 10 Hz run of robot `r1` with `jpegs` as its pair,
/// the right view taken `skew_ns` after the left.
pub fn pair_frame(
    sequence: u64,
    jpegs: (Vec<u8>, Vec<u8>),
    skew_ns: u64,
) -> sf_shared::wire::StereoFrame {
    use sf_shared::wire::{CameraSettings, StereoFrame, StereoImages};
    let left_capture_ns = 1_700_000_000_000_000_000 + sequence * FRAME_NS;
    StereoFrame {
        robot_id: "r1".into(),
        run_id: 1,
        sequence,
        left_capture_ns,
        right_capture_ns: left_capture_ns + skew_ns,
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 10.0,
            jpeg_quality: 90,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg: jpegs.0,
            right_jpeg: jpegs.1,
        },
    }
}

/// The server's per-pair path on `rig` with the default pose, fusion and
/// identification settings (full frames; add crops with `with_crops`).
pub fn default_perception(
    rig: PinholeRig,
) -> perception_server::server::Perception<perception_server::server::OnnxPose> {
    use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
    perception_server::server::Perception::new(
        PosePipeline::new(&PoseConfig::default()).expect("pose pipeline"),
        rig,
        None,
        perception_server::fusion::FusionConfig::default(),
        perception_server::ident::IdentConfig::default(),
    )
}
