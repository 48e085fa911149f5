//! A calibration earns its keep: the same composited pair seen through a
//! barrel-distorting webcam lens (the test kit's `lens` model, OpenCV's
//! radial `k1`, `k2`) is ranged by the real server path twice, once with
//! the pinhole rig alone and once with a calibration file that carries the
//! lens. Off the optical axis the uncorrected range is several per cent
//! long (the lens shrinks the disparity); with the calibration it is back
//! within the fusion's bounds. The calibration is made the way a user makes
//! it: `calibrate` on chessboard pairs seen through the same lens (drawn by
//! the test kit), and it is checked against the lens it should find. Needs
//! `bash deploy/setup.sh`.

mod common_scene;

use perception_server::calib::{calibrate, Board, Intrinsics, StereoCalibration};
use perception_server::fusion::FusionConfig;
use perception_server::ident::IdentConfig;
use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use perception_server::server::{Perception, RobotState};
use perception_server::track::TrackConfig;
use sf_shared::geometry::PinholeRig;
use sf_shared::monotonic_now;
use sf_shared::wire::TrackState;
use sf_test_kit::chessboard::{render_chessboard, BoardPose, Chessboard};
use sf_test_kit::geometry::Eye;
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

/// The exact calibration of an ideal rig with this lens on both cameras:
/// OpenCV's camera matrices address pixel centres, hence the half pixel.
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

/// Chessboard pairs through `lens`, written as PNGs into `dir`, and what
/// `perception-server calibrate` makes of them.
fn calibrated_through(
    rig: &PinholeRig,
    lens: RadialDistortion,
    dir: &std::path::Path,
) -> StereoCalibration {
    let board = Chessboard {
        columns: 9,
        rows: 6,
        square_m: 0.035,
    };
    let mut pairs = Vec::new();
    // Poses that fill the corners of the image, where the lens bends most,
    // tilted both ways (a calibration needs views from several angles).
    for (index, (x, y, z)) in [
        (-0.12, -0.08, 0.75),
        (0.12, -0.08, 0.75),
        (-0.12, 0.08, 0.75),
        (0.12, 0.08, 0.75),
        (0.0, 0.0, 0.9),
        (-0.2, 0.0, 1.0),
        (0.2, 0.0, 1.0),
        (0.0, -0.12, 0.95),
        (0.0, 0.12, 0.95),
    ]
    .into_iter()
    .enumerate()
    {
        let tilt = 0.35 * if index % 2 == 0 { 1.0 } else { -1.0 };
        let pose = BoardPose {
            centre_m: [x + rig.baseline_m / 2.0, y, z],
            yaw_rad: tilt * if index % 3 == 0 { 1.0 } else { -0.5 },
            pitch_rad: tilt * if index % 4 < 2 { 0.6 } else { -0.6 },
        };
        let mut files = Vec::new();
        for eye in [Eye::Left, Eye::Right] {
            let mut image = render_chessboard(rig, eye, board, pose).expect("chessboard");
            distort_image(&mut image, rig, lens).expect("distort");
            let path = dir.join(format!("{index:02}-{eye:?}.png"));
            assert!(opencv::imgcodecs::imwrite(
                path.to_str().expect("utf-8 path"),
                &image,
                &opencv::core::Vector::new()
            )
            .expect("imwrite"));
            files.push(path);
        }
        pairs.push((files[0].clone(), files[1].clone()));
    }
    let (calibration, report) = calibrate(
        &pairs,
        Board {
            columns: board.columns as i32,
            rows: board.rows as i32,
            square_m: board.square_m,
        },
    )
    .expect("calibrate");
    println!(
        "calibrate: {} of {} pairs used, rms {:.3} px, baseline {:.4} m, left k1 {:.4} k2 {:.4}, focal {:.1} px",
        report.pairs_used,
        report.pairs_total,
        report.rms_px,
        report.baseline_m,
        calibration.left.distortion[0],
        calibration.left.distortion[1],
        calibration.left.camera_matrix[0][0]
    );
    assert!(report.pairs_used >= 7, "{report:?}");
    calibration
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
    let dir = tempfile::tempdir().expect("temp dir");
    let measured = calibrated_through(&rig, WEBCAM_LENS, dir.path());
    let exact = calibration_of(&rig, WEBCAM_LENS);
    // The chessboards found the lens and the rig.
    let found = &measured.left.distortion;
    assert!((found[0] - WEBCAM_LENS.k1).abs() < 0.03, "k1 {found:?}");
    assert!(
        (measured.baseline() - rig.baseline_m).abs() < 0.002,
        "baseline {}",
        measured.baseline()
    );
    for (range_m, bearing_rad) in [(2.5, 0.28), (3.0, -0.25)] {
        let place = Placement::at_bearing(&rig, range_m, bearing_rad);
        let pinhole = range_error(rig, place, RadialDistortion::NONE, None);
        let uncorrected = range_error(rig, place, WEBCAM_LENS, None);
        let with_exact = range_error(rig, place, WEBCAM_LENS, Some(&exact));
        let corrected = range_error(rig, place, WEBCAM_LENS, Some(&measured));
        println!(
            "lens k1 {} k2 {}, {range_m} m at {bearing_rad} rad: range error \
             pinhole {:+.2} %, lens uncorrected {:+.2} %, lens with the exact calibration {:+.2} %, \
             with the chessboard calibration {:+.2} %",
            WEBCAM_LENS.k1,
            WEBCAM_LENS.k2,
            pinhole * 100.0,
            uncorrected * 100.0,
            with_exact * 100.0,
            corrected * 100.0
        );
        assert!(
            with_exact.abs() < 0.015,
            "{range_m} m: with the exact calibration {:+.2} %",
            with_exact * 100.0
        );
        assert!(
            uncorrected > 0.03,
            "{range_m} m: the lens should make the uncorrected range long, got {:+.2} %",
            uncorrected * 100.0
        );
        assert!(
            corrected.abs() < 0.015,
            "{range_m} m: with the chessboard calibration {:+.2} %",
            corrected * 100.0
        );
    }
}
