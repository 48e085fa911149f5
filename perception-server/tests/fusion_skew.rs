//! Capture skew through the server's per-frame pipeline: the target walks
//! across the view at 1 m/s, 3 m ahead, and the right camera fires 40 ms
//! after the left one, so the right image shows the target 4 cm further
//! along: a false disparity of about 8 px against a true 19.7 px. With the
//! skew carried in the frames the server moves the right view back to the
//! left capture time and the range stays within 3 %; the same frames with
//! the skew hidden (equal stamps) measure the walk as range. Needs
//! `bash deploy/setup.sh`.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

mod common_scene;

use std::time::Instant;

use perception_server::server::RobotState;
use perception_server::track::TrackConfig;
use sf_shared::wire::{RangeMethod, TrackState};
use sf_test_kit::stereo::{encode_jpeg, Placement};

use common_scene::{crops, default_perception, pair_frame, render_jpeg, scene, FRAME_NS};

/// When the tests' templates are made (any fixed time).
const ENROLLED_UNIX_NS: u64 = 1_765_915_200_000_000_000;

const SKEW_NS: u64 = 40_000_000;
const SPEED_M_PER_S: f64 = 1.0;

#[test]
fn a_known_skew_is_corrected_for_a_walking_target() {
    if common_scene::skip("fusion_skew") {
        return;
    }
    let scene = scene();
    let rig = scene.rig;
    let (target, _) = crops();
    let mut perception = default_perception(rig);
    let start = Placement::at_bearing(&rig, 3.0, 0.12);
    // Template from a still frame.
    let mut told = RobotState::new("r1", None, &TrackConfig::default());
    let still = pair_frame(0, render_jpeg(&scene, &[(&target, start)]), 0);
    perception
        .process(&mut told, &still, Instant::now())
        .expect("frame 0");
    let reply = perception.enrol(&mut told, None, ENROLLED_UNIX_NS);
    assert!(reply.ok, "{reply:?}");
    let template = told.template.clone().expect("template");
    let mut hidden = RobotState::new("r1", None, &TrackConfig::default());
    hidden.set_template(template);

    let (mut told_errors, mut hidden_errors) = (Vec::new(), Vec::new());
    for sequence in 1..=10u64 {
        let t_s = sequence as f64 * FRAME_NS as f64 * 1e-9;
        // Walking to the robot's right (image right): x grows.
        let at = |extra_s: f64| Placement {
            x_m: start.x_m + SPEED_M_PER_S * (t_s + extra_s),
            z_m: 3.0,
        };
        let (left, right) = scene
            .render_views(
                &[(&target, at(0.0))],
                &[(&target, at(SKEW_NS as f64 * 1e-9))],
            )
            .expect("render");
        let jpegs = (
            encode_jpeg(&left, 90).expect("jpeg"),
            encode_jpeg(&right, 90).expect("jpeg"),
        );
        for (state, skew_ns, errors) in [
            (&mut told, SKEW_NS, &mut told_errors),
            (&mut hidden, 0, &mut hidden_errors),
        ] {
            let estimate = perception
                .process(
                    state,
                    &pair_frame(sequence, jpegs.clone(), skew_ns),
                    Instant::now(),
                )
                .unwrap_or_else(|e| panic!("frame {sequence}: {e}"));
            println!(
                "frame {sequence:2} skew {:2} ms: {:?} range {:.3} m ({:?})",
                skew_ns / 1_000_000,
                estimate.state,
                estimate.range_m,
                estimate.range_method
            );
            // From frame 4 the target's image velocity is known (two
            // positions) and the track is confirmed.
            if sequence >= 4
                && estimate.state == TrackState::Tracking
                && estimate.range_method == RangeMethod::Keypoints
            {
                errors.push((estimate.range_m - 3.0) / 3.0);
            }
        }
    }
    let worst = |e: &[f64]| e.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
    println!(
        "worst range error from frame 4: skew known {:.2} %, skew hidden {:.2} %",
        100.0 * worst(&told_errors),
        100.0 * worst(&hidden_errors)
    );
    assert!(
        told_errors.len() >= 5,
        "tracked in {} frames",
        told_errors.len()
    );
    assert!(
        worst(&told_errors) < 0.03,
        "with the skew known: {told_errors:?}"
    );
    // The uncorrected pair sees the walk as disparity (the tracker's gate
    // may even refuse it); either way it is worse.
    assert!(
        hidden_errors.is_empty() || worst(&hidden_errors) > 2.0 * worst(&told_errors),
        "hiding the skew should hurt: {hidden_errors:?} vs {told_errors:?}"
    );
}
