//! Range accuracy on composited stereo pairs of known geometry: a real
//! person (bus.jpg) pasted at the exact scale and disparity of each distance
//! from 1 m to 6 m over a real background, through JPEG, the real
//! `mobilenet_thin` network (both views as one batch) and fusion. The
//! default keypoint method must stay within 3 % of Z at 2 m and 6 % at 5 m;
//! the paper's centre method is measured beside it and printed in the same
//! table (docs/fusion.md). Needs `bash deploy/setup.sh`.

mod common_scene;

use perception_server::fusion::refine::refine_right;
use perception_server::fusion::{fuse_pair, FusionConfig, FusionMethod, View};
use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use sf_test_kit::stereo::Placement;

use common_scene::{crops, decode_pair, expected_column_px, person_near, render_jpeg, scene};

/// Bearings each distance is measured at: different sub-pixel phases of the
/// network's output grid, and both sides of the optical axis.
const BEARINGS_RAD: [f64; 3] = [-0.12, 0.0, 0.09];
const DISTANCES_M: [f64; 7] = [1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0];

#[derive(Debug, Default, Clone)]
struct Row {
    keypoints_errors: Vec<f64>,
    centre_errors: Vec<f64>,
    misses: usize,
}

fn summary(errors: &[f64]) -> (f64, f64) {
    if errors.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = errors.iter().map(|e| e.abs()).sum::<f64>() / errors.len() as f64;
    let max = errors.iter().fold(0.0_f64, |m, e| m.max(e.abs()));
    (mean, max)
}

#[test]
fn keypoint_ranges_meet_the_bounds_and_the_centre_method_is_measured_beside_them() {
    if common_scene::skip("fusion_accuracy") {
        return;
    }
    let scene = scene();
    let rig = scene.rig;
    let (target, _) = crops();
    let mut pose = PosePipeline::new(&PoseConfig::default()).expect("pose pipeline");
    let keypoints_cfg = FusionConfig::default();
    let centre_cfg = FusionConfig {
        method: FusionMethod::Centre,
        ..FusionConfig::default()
    };
    let mut rows = Vec::new();
    for z in DISTANCES_M {
        let mut row = Row::default();
        for bearing in BEARINGS_RAD {
            let at = Placement::at_bearing(&rig, z, bearing);
            let (left, right) = decode_pair(&render_jpeg(&scene, &[(&target, at)]));
            let (left_det, right_det) = pose.detect_pair(&left, &right).expect("detect");
            let l = person_near(
                &left_det.people,
                expected_column_px(&rig, at, View::Left),
                4,
            );
            let r = person_near(
                &right_det.people,
                expected_column_px(&rig, at, View::Right),
                4,
            );
            let (Some(l), Some(r)) = (l, r) else {
                row.misses += 1;
                continue;
            };
            let (refined, _) = refine_right(
                &left,
                &right,
                l,
                r,
                &keypoints_cfg.keypoints,
                &keypoints_cfg.refine,
            );
            match fuse_pair(&rig, &keypoints_cfg, l, &refined) {
                Ok(m) => row.keypoints_errors.push((m.range_m - z) / z),
                Err(_) => row.misses += 1,
            }
            if let Ok(m) = fuse_pair(&rig, &centre_cfg, l, r) {
                row.centre_errors.push((m.range_m - z) / z);
            }
        }
        rows.push((z, row));
    }

    println!("| Z (m) | keypoints mean abs err | keypoints max | centre mean abs err | centre max | pairs fused (kp/centre of {}) |", BEARINGS_RAD.len());
    println!("|---|---|---|---|---|---|");
    for (z, row) in &rows {
        let (k_mean, k_max) = summary(&row.keypoints_errors);
        let (c_mean, c_max) = summary(&row.centre_errors);
        println!(
            "| {z:.1} | {:.2} % | {:.2} % | {:.2} % | {:.2} % | {}/{} |",
            100.0 * k_mean,
            100.0 * k_max,
            100.0 * c_mean,
            100.0 * c_max,
            row.keypoints_errors.len(),
            row.centre_errors.len()
        );
    }

    for (z, bound) in [(2.0, 0.03), (5.0, 0.06)] {
        let (_, row) = rows
            .iter()
            .find(|(d, _)| (*d - z).abs() < 1e-9)
            .expect("distance measured");
        assert_eq!(
            row.keypoints_errors.len(),
            BEARINGS_RAD.len(),
            "at {z} m the target was not fused in every pair ({} misses)",
            row.misses
        );
        let (_, max) = summary(&row.keypoints_errors);
        assert!(
            max < bound,
            "keypoint range error at {z} m is {:.2} % (bound {:.0} %)",
            100.0 * max,
            100.0 * bound
        );
    }
}
