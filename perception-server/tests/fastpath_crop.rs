//! The fast path's crop: geometry (the band holds the right-view target for
//! every range in the limits, stays inside the image, snaps to the input
//! step at the full frame's scale) and, with the model installed, that the
//! crop finds the same person at the same place as the full frame.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

mod common_scene;

use std::time::Instant;

use perception_server::fastpath::{
    epipolar_band, plan_crop, shift_people, CropDetector, FastPathConfig,
};
use perception_server::fusion::{fuse_pair, FusionConfig, View};
use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use perception_server::pose::{Keypoint, Person};
use perception_server::server::pipeline::{PairPass, PairStrategy};
use perception_server::server::RobotState;
use perception_server::track::TrackConfig;
use sf_shared::geometry::PinholeRig;
use sf_shared::wire::TrackState;
use sf_test_kit::stereo::Placement;

use common_scene::{
    crops, decode_pair, default_perception, expected_column_px, pair_frame, person_near,
    render_jpeg, scene,
};

/// When the tests' templates are made (any fixed time).
const ENROLLED_UNIX_NS: u64 = 1_765_915_200_000_000_000;

const FULL_INPUT: (u32, u32) = (432, 368);

#[test]
fn the_band_contains_the_right_view_box_for_every_range_in_the_limits() {
    let rig = PinholeRig::paper();
    let config = FastPathConfig::default();
    // A person box in the left view, 80 px wide and 300 px tall.
    let left = [300.0_f32, 100.0, 80.0, 300.0];
    let band = epipolar_band(&rig, &config, left).expect("band");
    for z in [0.5, 0.7, 1.0, 2.0, 5.0, 10.0] {
        let d = rig.disparity_px_at(z);
        let (x0, x1) = (f64::from(left[0]) - d, f64::from(left[0] + left[2]) - d);
        assert!(
            band[0] <= x0 && x1 <= band[2],
            "Z {z}: {x0}..{x1} outside {band:?}"
        );
    }
    assert!(band[1] <= 100.0 - config.margin_px && band[3] >= 400.0 + config.margin_px);
    // Columns: exactly d_max and d_min plus the margins.
    let m_h = config.margin_px + config.column_margin_fraction * 300.0;
    assert!((band[0] - (300.0 - rig.disparity_px_at(0.5) - m_h)).abs() < 1e-9);
    assert!((band[2] - (380.0 - rig.disparity_px_at(10.0) + m_h)).abs() < 1e-9);
}

#[test]
fn plans_stay_inside_the_image_and_snap_to_the_step_at_full_frame_scale() {
    let rig = PinholeRig::paper();
    let config = FastPathConfig::default();
    for left in [
        [0.0_f32, 0.0, 40.0, 120.0],
        [600.0, 300.0, 40.0, 170.0],
        [300.0, 150.0, 60.0, 200.0],
        [20.0, 200.0, 30.0, 100.0],
    ] {
        let plan = plan_crop(&rig, &config, FULL_INPUT, left).expect("plan");
        let [x, y, w, h] = plan.rect_px;
        assert!(x >= 0 && y >= 0 && w > 0 && h > 0, "{plan:?}");
        assert!(x + w <= 640 && y + h <= 480, "{plan:?}");
        assert_eq!(plan.input_px.0 % config.size_step_px, 0);
        assert_eq!(plan.input_px.1 % config.size_step_px, 0);
        // The crop fills its input at the full frame's scale (to a pixel).
        let sx = f64::from(plan.input_px.0) / f64::from(w);
        let sy = f64::from(plan.input_px.1) / f64::from(h);
        assert!((sx - 432.0 / 640.0).abs() < 0.01, "{plan:?} x scale {sx}");
        assert!((sy - 368.0 / 480.0).abs() < 0.01, "{plan:?} y scale {sy}");
        // And it covers the band.
        let band = epipolar_band(&rig, &config, left).expect("band");
        assert!(f64::from(x) <= band[0] + 1.0 && f64::from(x + w) >= band[2] - 1.0);
        assert!(f64::from(y) <= band[1] + 1.0 && f64::from(y + h) >= band[3] - 1.0);
    }
}

#[test]
fn a_band_covering_most_of_the_frame_is_refused_and_bad_boxes_give_none() {
    let rig = PinholeRig::paper();
    let config = FastPathConfig::default();
    // A person at 0.6 m fills the frame: nothing to gain.
    assert!(plan_crop(&rig, &config, FULL_INPUT, [150.0, 0.0, 350.0, 480.0]).is_none());
    assert!(epipolar_band(&rig, &config, [f32::NAN, 0.0, 10.0, 10.0]).is_none());
    assert!(epipolar_band(&rig, &config, [10.0, 10.0, -5.0, 10.0]).is_none());
    // Entirely left of the image once shifted by the smallest disparity.
    let far_left = [-400.0_f32, 100.0, 10.0, 100.0];
    assert!(epipolar_band(&rig, &config, far_left).is_none());
}

#[test]
fn shifted_keypoints_move_by_the_crop_origin() {
    let mut people = vec![Person {
        keypoints: vec![
            Some(Keypoint {
                x: 1.5,
                y: 2.5,
                score: 0.9,
            }),
            None,
        ],
        score: 1.0,
    }];
    shift_people(&mut people, 100.0, 40.0);
    let k = people[0].keypoints[0].expect("kept");
    assert_eq!((k.x, k.y, k.score), (101.5, 42.5, 0.9));
    assert!(people[0].keypoints[1].is_none());
}

#[test]
fn invalid_settings_are_refused() {
    for config in [
        FastPathConfig {
            min_range_m: 0.0,
            ..FastPathConfig::default()
        },
        FastPathConfig {
            min_range_m: 12.0,
            ..FastPathConfig::default()
        },
        FastPathConfig {
            size_step_px: 12,
            ..FastPathConfig::default()
        },
    ] {
        assert!(CropDetector::new(&PoseConfig::default(), config).is_err());
    }
}

/// The crop finds the same person as the full frame: keypoints within a
/// few pixels (median under 6 px, two steps of the upsampled output grid,
/// which is 2.96 image px: the crop changes the context the network sees
/// and the grid's phase), fused range within 5 %, at 2, 3 and 5 m.
#[test]
fn the_crop_finds_the_same_person_as_the_full_frame() {
    if common_scene::skip("fastpath_crop") {
        return;
    }
    let scene = scene();
    let rig = scene.rig;
    let (target, _) = crops();
    let mut pose = PosePipeline::new(&PoseConfig::default()).expect("pose");
    let mut crops = CropDetector::new(&PoseConfig::default(), FastPathConfig::default())
        .expect("crop detector");
    for (z, bearing) in [(2.0, 0.0), (5.0, 0.09), (3.0, -0.12)] {
        let at = Placement::at_bearing(&rig, z, bearing);
        let (left, right) = decode_pair(&render_jpeg(&scene, &[(&target, at)]));
        let (left_det, right_det) = pose.detect_pair(&left, &right).expect("detect");
        let l = person_near(
            &left_det.people,
            expected_column_px(&rig, at, View::Left),
            4,
        )
        .expect("left target");
        let full = person_near(
            &right_det.people,
            expected_column_px(&rig, at, View::Right),
            4,
        )
        .expect("right target, full frame");
        let plan = crops.plan(&rig, l.bbox().expect("box")).expect("plan");
        let crop_det = crops.detect(&mut pose, &right, &plan).expect("crop detect");
        assert_eq!((crop_det.width, crop_det.height), (640, 480));
        let cropped = person_near(
            &crop_det.people,
            expected_column_px(&rig, at, View::Right),
            4,
        )
        .unwrap_or_else(|| panic!("Z {z}: the crop {plan:?} lost the target"));
        let mut moves: Vec<f32> = full
            .keypoints
            .iter()
            .zip(&cropped.keypoints)
            .filter_map(|(a, b)| {
                let (a, b) = ((*a)?, (*b)?);
                Some(((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt())
            })
            .collect();
        moves.sort_by(f32::total_cmp);
        let common = moves.len();
        let median = moves.get(common / 2).copied().unwrap_or(f32::NAN);
        assert!(
            median < 6.0,
            "Z {z}: median keypoint move {median:.2} px ({moves:?})"
        );
        assert!(moves.iter().all(|d| *d < 15.0), "Z {z}: {moves:?}");
        let fusion = FusionConfig::default();
        let r_full = fuse_pair(&rig, &fusion, l, full)
            .expect("fuse full")
            .range_m;
        let r_crop = fuse_pair(&rig, &fusion, l, cropped)
            .expect("fuse crop")
            .range_m;
        assert!(
            ((r_crop - r_full) / r_full).abs() < 0.05,
            "Z {z}: crop range {r_crop:.3} m, full {r_full:.3} m"
        );
        assert!(common >= 8, "Z {z}: only {common} keypoints in common");
    }
}

/// The server's per-pair path with crops (`[server] fast_path`) on a
/// target walking away from 2 m to ~3.2 m: once tracked, most pairs run on
/// tracking crops (smaller network inputs than the full frame's at 2 m),
/// a full-frame look comes at the interval, and the tracked range stays
/// within 3 % of the truth on every tracked pair.
#[test]
fn tracking_crops_follow_a_walking_target_with_full_frame_looks_between() {
    if common_scene::skip("fastpath_crop tracking") {
        return;
    }
    let scene = scene();
    let rig = scene.rig;
    let (target, _) = crops();
    let mut perception = default_perception(rig).with_crops(
        CropDetector::new(&PoseConfig::default(), FastPathConfig::default()).expect("crops"),
        PairStrategy::default(),
    );
    let mut robot = RobotState::new("r1", None, &TrackConfig::default());
    let at = |i: u64| Placement::at_bearing(&rig, 2.0 + 0.06 * i as f64, 0.03);
    let frame = |i: u64| pair_frame(i, render_jpeg(&scene, &[(&target, at(i))]), 0);
    perception
        .process(&mut robot, &frame(0), Instant::now())
        .expect("frame 0");
    assert!(perception.enrol(&mut robot, None, ENROLLED_UNIX_NS).ok);
    let mut crop_inputs = Vec::new();
    for i in 1..=20 {
        let estimate = perception
            .process(&mut robot, &frame(i), Instant::now())
            .expect("frame");
        if let Some(PairPass::Tracking { left, right }) = robot.last_pass {
            assert_eq!(left.input_px, right.input_px);
            crop_inputs.push(left.input_px.0 * left.input_px.1);
        }
        if estimate.state == TrackState::Tracking {
            let truth = at(i).z_m;
            assert!(
                ((estimate.range_m - truth) / truth).abs() < 0.03,
                "frame {i}: {:.3} m, truth {truth:.3} m, pass {:?}",
                estimate.range_m,
                robot.last_pass
            );
        }
    }
    let count = |name: &str| robot.counters.get(name).copied().unwrap_or(0);
    assert!(count("pairs_tracking_crops") >= 10, "{:?}", robot.counters);
    assert!(count("full_look_interval") >= 2, "{:?}", robot.counters);
    assert!(
        crop_inputs.iter().all(|&px| px < 432 * 368),
        "{crop_inputs:?}"
    );
}

/// A target standing near the robot (1.5 and 2 m), where the tracking
/// crops run at 0.4-0.5 of the full frame's scale and the keypoints lie on
/// a grid twice as coarse: refinement searches by the pass's scale, so the
/// tracked range on crops stays within 1.5 % of the truth (a fixed 5 px
/// search left these 6-11 % off: docs/performance.md).
#[test]
fn tracking_crops_range_a_near_target_as_well_as_the_full_frame() {
    if common_scene::skip("fastpath_crop near range") {
        return;
    }
    let scene = scene();
    let rig = scene.rig;
    let (target, _) = crops();
    for range_m in [1.5, 2.0] {
        let mut perception = default_perception(rig).with_crops(
            CropDetector::new(&PoseConfig::default(), FastPathConfig::default()).expect("crops"),
            PairStrategy::default(),
        );
        let mut robot = RobotState::new("r1", None, &TrackConfig::default());
        let place = Placement::at_bearing(&rig, range_m, 0.03);
        let frame = |i: u64| pair_frame(i, render_jpeg(&scene, &[(&target, place)]), 0);
        perception
            .process(&mut robot, &frame(0), Instant::now())
            .expect("frame 0");
        assert!(
            perception.enrol(&mut robot, None, ENROLLED_UNIX_NS).ok,
            "{range_m} m"
        );
        let mut on_crops = 0;
        for i in 1..=12 {
            let estimate = perception
                .process(&mut robot, &frame(i), Instant::now())
                .expect("frame");
            if !matches!(robot.last_pass, Some(PairPass::Tracking { .. })) {
                continue;
            }
            on_crops += 1;
            assert_eq!(
                estimate.state,
                TrackState::Tracking,
                "{range_m} m frame {i}"
            );
            assert!(
                ((estimate.range_m - place.z_m) / place.z_m).abs() < 0.015,
                "{range_m} m frame {i}: {:.3} m on crops {:?}",
                estimate.range_m,
                robot.last_pass
            );
        }
        assert!(
            on_crops >= 6,
            "{range_m} m: {on_crops} pairs on crops, {:?}",
            robot.counters
        );
    }
}
