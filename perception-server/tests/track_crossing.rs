//! The paper's Fig. 10 through the server's whole per-frame pipeline (JPEG,
//! the real network on both views as one batch, clothes identification,
//! skew correction, refinement, fusion, tracker): the target stands 3 m
//! ahead; a second person *in the same clothes* walks across 1.5 m ahead,
//! hiding the target. Identity cannot tell them apart, so position must:
//! the estimate coasts while the target is hidden, the state says so, no
//! tracked estimate ever jumps to the crossing person, and the track comes
//! back to the target. Needs `bash deploy/setup.sh`.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

mod common_scene;

use std::time::Instant;

use perception_server::fastpath::{CropDetector, FastPathConfig};
use perception_server::pose::pipeline::PoseConfig;
use perception_server::server::pipeline::PairStrategy;
use perception_server::server::RobotState;
use perception_server::track::TrackConfig;
use sf_shared::wire::TrackState;
use sf_test_kit::stereo::Placement;

use common_scene::{crops, default_perception, pair_frame, render_jpeg, scene};

/// When the tests' templates are made (any fixed time).
const ENROLLED_UNIX_NS: u64 = 1_765_915_200_000_000_000;

#[test]
fn a_look_alike_crossing_in_front_is_coasted_through_and_the_track_returns_to_the_target() {
    crossing(false);
}

/// The same with the server's crops (`[server] fast_path`): tracking crops
/// between full-frame looks, a look whenever the estimate is ambiguous or
/// not tracked, so the crosser is seen.
#[test]
fn the_same_crossing_with_tracking_crops() {
    let Some(robot) = crossing(true) else {
        return;
    };
    let count = |name: &str| robot.counters.get(name).copied().unwrap_or(0);
    assert!(count("pairs_tracking_crops") > 0, "{:?}", robot.counters);
    assert!(count("pairs_full_look") > 0, "{:?}", robot.counters);
}

fn crossing(with_crops: bool) -> Option<RobotState> {
    if common_scene::skip("track_crossing") {
        return None;
    }
    let mut robot = RobotState::new("r1", None, &TrackConfig::default());
    let scene = scene();
    let rig = scene.rig;
    let (target, _) = crops();
    let mut perception = default_perception(rig);
    if with_crops {
        let crops = CropDetector::new(&PoseConfig::default(), FastPathConfig::default())
            .expect("crop planner");
        perception = perception.with_crops(crops, PairStrategy::default());
    }
    let target_at = Placement::at_bearing(&rig, 3.0, 0.04);

    // Enrol from the first frame, with the target alone in view.
    let first = pair_frame(0, render_jpeg(&scene, &[(&target, target_at)]), 5_000_000);
    let estimate = perception
        .process(&mut robot, &first, Instant::now())
        .expect("frame 0");
    assert_eq!(estimate.state, TrackState::NoTemplate);
    let reply = perception.enrol(&mut robot, None, ENROLLED_UNIX_NS);
    assert!(reply.ok, "{reply:?}");

    // 5 frames alone, 17 with the crosser walking right to left at 1.5 m
    // and 1.5 m/s, 5 alone again.
    let crosser_x = |k: u64| 1.2 - 0.15 * k as f64;
    let mut log = Vec::new();
    for sequence in 1..=27u64 {
        let crossing = (6..=22).contains(&sequence);
        let jpegs = if crossing {
            let k = sequence - 6;
            let crosser_at = Placement {
                x_m: crosser_x(k),
                z_m: 1.5,
            };
            render_jpeg(&scene, &[(&target, target_at), (&target, crosser_at)])
        } else {
            render_jpeg(&scene, &[(&target, target_at)])
        };
        let estimate = perception
            .process(
                &mut robot,
                &pair_frame(sequence, jpegs, 5_000_000),
                Instant::now(),
            )
            .unwrap_or_else(|e| panic!("frame {sequence}: {e}"));
        println!(
            "frame {sequence:2} crossing={crossing:5} {:?} range {:.3} m bearing {:+.2} deg ambiguous={} method {:?}",
            estimate.state,
            estimate.range_m,
            estimate.bearing_rad.to_degrees(),
            estimate.ambiguous,
            estimate.range_method
        );
        log.push((sequence, crossing, estimate));
    }
    println!("counters: {:?}", robot.counters);

    // Acquired before the crossing.
    let before: Vec<_> = log.iter().filter(|(s, _, _)| *s <= 5).collect();
    assert!(
        before
            .iter()
            .any(|(_, _, e)| e.state == TrackState::Tracking),
        "never acquired before the crossing"
    );
    // Hidden for a while: the estimate coasts and says so.
    let coasted: Vec<_> = log
        .iter()
        .filter(|(_, crossing, e)| *crossing && e.state == TrackState::Coasting)
        .collect();
    assert!(
        !coasted.is_empty(),
        "the track never coasted during the crossing"
    );
    // Whatever it reports, a tracked or coasted estimate stays on the target.
    for (sequence, _, e) in &log {
        if matches!(e.state, TrackState::Tracking | TrackState::Coasting) {
            assert!(
                (e.range_m - 3.0).abs() < 0.3,
                "frame {sequence}: {:?} at {:.3} m: followed the crossing person",
                e.state,
                e.range_m
            );
        }
    }
    // And it comes back to the target.
    let (_, _, last) = log.last().expect("frames");
    assert_eq!(last.state, TrackState::Tracking);
    assert!((last.range_m - 3.0).abs() / 3.0 < 0.03, "{}", last.range_m);
    assert!(
        (last.bearing_rad - 0.04).abs() < 0.03,
        "{}",
        last.bearing_rad
    );
    Some(robot)
}
