//! A calibration earns its keep: the same composited pair seen through a
//! barrel-distorting webcam lens (the test kit's `lens` model, OpenCV's
//! radial `k1`, `k2`) is ranged by the real server path twice, once with
//! the pinhole rig alone and once with a calibration file that carries the
//! lens. Off the optical axis the uncorrected range is several per cent
//! long (the lens shrinks the disparity); with the calibration it is back
//! within the fusion's bounds. Needs `bash deploy/setup.sh`.

mod common_scene;

use perception_server::calib::{Intrinsics, StereoCalibration};
use perception_server::fusion::FusionConfig;
use perception_server::ident::IdentConfig;
use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use perception_server::server::{Perception, RobotState};
use perception_server::track::TrackConfig;
use sf_shared::geometry::PinholeRig;
use sf_shared::monotonic_now;
use sf_shared::wire::TrackState;
use sf_test_kit::lens::{distort_image, RadialDistortion};
use sf_test_kit::stereo::{encode_jpeg, Placement};

use common_scene::{crops, pair_frame, scene};

/// When the test's template is made (any fixed time).
const ENROLLED_UNIX_NS: u64 = 1_765_915_200_000_000_000;

/// A wide, cheap webcam lens (barrel).
const WEBCAM_LENS: RadialDistortion = RadialDistortion {
    k1: -0.25,
    k2: 0.08,
};

/// What `perception-server calibrate` would write for an ideal rig with
/// this lens on both cameras: OpenCV's camera matrices address pixel
/// centres, hence the half pixel.
fn calibration_of(rig: &PinholeRig, lens: RadialDistortion) -> StereoCalibration {
    let intrinsics = Intrinsics {
        camera_matrix: [
            [rig.focal_px, 0.0, rig.cx_px - 0.5],
            [0.0, rig.focal_px, rig.cy_px - 0.5],
            [0.0, 0.0, 1.0],
        ],
        distortion: vec![lens.k1, lens.k2, 0.0, 0.0],
    };
    StereoCalibration {
        image_width_px: rig.width_px,
        image_height_px: rig.height_px,
        left: intrinsics.clone(),
        right: intrinsics,
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation_m: [-rig.baseline_m, 0.0, 0.0],
        rms_px: 0.0,
    }
}

/// Mean relative range error of the tracked estimates over a few frames of
/// a target standing at `place`, seen through `lens`.
fn range_error(
    rig: PinholeRig,
    place: Placement,
    lens: RadialDistortion,
    calibration: Option<&StereoCalibration>,
) -> f64 {
    let scene = scene();
    let (target, _) = crops();
    let (mut left, mut right) = scene.render(&[(&target, place)]).expect("render");
    distort_image(&mut left, &rig, lens).expect("distort left");
    distort_image(&mut right, &rig, lens).expect("distort right");
    let jpegs = (
        encode_jpeg(&left, 90).expect("jpeg"),
        encode_jpeg(&right, 90).expect("jpeg"),
    );
    // As the server does (`server::service::perception`): with a
    // calibration it measures on the rectified rig.
    let rectification = calibration.map(|c| c.rectification().expect("rectification"));
    let measuring_rig = rectification.as_ref().map_or(rig, |r| r.rig);
    let mut perception = Perception::new(
        PosePipeline::new(&PoseConfig::default()).expect("pose pipeline"),
        measuring_rig,
        rectification,
        FusionConfig::default(),
        IdentConfig::default(),
    );
    let mut robot = RobotState::new("r1", None, &TrackConfig::default());
    let frame = |i: u64| pair_frame(i, jpegs.clone(), 0);
    perception
        .process(&mut robot, &frame(0), monotonic_now())
        .expect("frame 0");
    assert!(perception.enrol(&mut robot, None, ENROLLED_UNIX_NS).ok);
    // The tracker confirms a new track over a few frames; the tracked
    // estimates after that are the ones compared.
    let mut errors = Vec::new();
    for i in 1..=8 {
        let estimate = perception
            .process(&mut robot, &frame(i), monotonic_now())
            .expect("frame");
        if estimate.state == TrackState::Tracking {
            errors.push((estimate.range_m - place.z_m) / place.z_m);
        }
    }
    assert!(
        errors.len() >= 4,
        "tracked in only {} of 8 frames ({:?})",
        errors.len(),
        robot.counters
    );
    errors.iter().sum::<f64>() / errors.len() as f64
}

#[test]
fn a_calibration_with_the_lens_undoes_its_range_error_off_the_axis() {
    if common_scene::skip("lens_calibration") {
        return;
    }
    let rig = scene().rig;
    let calibration = calibration_of(&rig, WEBCAM_LENS);
    for (range_m, bearing_rad) in [(2.5, 0.28), (3.0, -0.25)] {
        let place = Placement::at_bearing(&rig, range_m, bearing_rad);
        let pinhole = range_error(rig, place, RadialDistortion::NONE, None);
        let uncorrected = range_error(rig, place, WEBCAM_LENS, None);
        let corrected = range_error(rig, place, WEBCAM_LENS, Some(&calibration));
        println!(
            "lens k1 {} k2 {}, {range_m} m at {bearing_rad} rad: range error \
             pinhole {:+.2} %, lens uncorrected {:+.2} %, lens with calibration {:+.2} %",
            WEBCAM_LENS.k1,
            WEBCAM_LENS.k2,
            pinhole * 100.0,
            uncorrected * 100.0,
            corrected * 100.0
        );
        assert!(
            uncorrected > 0.03,
            "{range_m} m: the lens should make the uncorrected range long, got {:+.2} %",
            uncorrected * 100.0
        );
        assert!(
            corrected.abs() < 0.015,
            "{range_m} m: with the calibration {:+.2} %",
            corrected * 100.0
        );
    }
}
