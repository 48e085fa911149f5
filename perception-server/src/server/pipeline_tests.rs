//! `Perception::process` with a scripted pose detector: no model file, and
//! the same answer on every run. Synthetic people ([`StandingPerson`]) at
//! known ranges are drawn into both views (a shirt and trousers over the
//! regions identification describes) and their projected keypoints are
//! what the detector reports for those images.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::time::Instant;

use opencv::core::{Mat, Point, Scalar, Vec3b, Vector, CV_8UC1, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;
use sf_shared::geometry::PinholeRig;
use sf_shared::wire::{CameraSettings, StereoFrame, StereoImages, TrackState};

use super::config::{PipelineMethod, ServerConfig};
use super::detector::{Request, ScriptedDetector};
use super::people::{swatch_rgb, ShownFrame, SHOWN_FRAMES};
use super::pipeline::{
    decode_jpeg, FullLook, PairPass, PairStrategy, Perception, RightView, RobotState,
};
use crate::fastpath::FastPathConfig;
use crate::fusion::synthetic::{Detected, StandingPerson};
use crate::fusion::View;
use crate::ident::{self, DescriptorKind, PartIndices, PersonChoice};
use crate::pose::Person;
use crate::preview::encode_jpeg;
use crate::track::TrackConfig;

const FRAME_NS: u64 = 100_000_000;
/// When the tests' templates are made (any fixed time).
const ENROLLED_UNIX_NS: u64 = 1_765_915_200_000_000_000;
const RED: [f64; 3] = [40.0, 40.0, 200.0];
const BLUE: [f64; 3] = [200.0, 60.0, 30.0];
const GREEN: [f64; 3] = [40.0, 170.0, 40.0];
/// Brown trousers on everyone (identification describes the thighs too,
/// and needs colour there).
const TROUSERS: [f64; 3] = [30.0, 70.0, 120.0];

/// One person of a scene: where, and the shirt's BGR colour.
#[derive(Debug, Clone, Copy)]
struct Body {
    at: StandingPerson,
    shirt: [f64; 3],
}

fn body(rig: &PinholeRig, z_m: f64, bearing_rad: f64, shirt: [f64; 3]) -> Body {
    Body {
        at: StandingPerson::at_bearing(rig, z_m, bearing_rad),
        shirt,
    }
}

/// A textured backdrop spanning most of each channel's range (the clothes
/// are then never the brightest thing around, which identification's
/// equalisation would push past its value band).
fn backdrop(rig: &PinholeRig) -> Mat {
    let (w, h) = (rig.width_px as i32, rig.height_px as i32);
    let mut image =
        Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::all(0.0)).expect("backdrop");
    for y in 0..h {
        for x in 0..w {
            let p = image.at_2d_mut::<Vec3b>(y, x).expect("pixel");
            *p = Vec3b::from([
                (20 + (x * 7 + y * 3) % 220) as u8,
                (20 + (x * 5 + y * 11) % 220) as u8,
                (20 + (x * 13 + y * 2) % 220) as u8,
            ]);
        }
    }
    image
}

/// Paints the polygon of `parts` in `colour` with a woven texture (a flat
/// colour would be all JPEG noise after identification's equalisation).
fn fill(image: &mut Mat, person: &Person, parts: [usize; 4], colour: [f64; 3]) {
    let points: Vector<Point> = parts
        .iter()
        .filter_map(|&i| person.keypoints[i])
        .map(|k| Point::new(k.x.round() as i32, k.y.round() as i32))
        .collect();
    let mut mask =
        Mat::new_rows_cols_with_default(image.rows(), image.cols(), CV_8UC1, Scalar::all(0.0))
            .expect("mask");
    imgproc::fill_convex_poly(&mut mask, &points, Scalar::all(255.0), imgproc::LINE_8, 0)
        .expect("fill");
    for y in 0..image.rows() {
        for x in 0..image.cols() {
            if *mask.at_2d::<u8>(y, x).expect("mask pixel") == 0 {
                continue;
            }
            let weave = f64::from(((x * 3 + y * 5) % 31) - 15);
            let p = image.at_2d_mut::<Vec3b>(y, x).expect("pixel");
            *p = Vec3b::from(colour.map(|c| (c + weave).clamp(0.0, 255.0) as u8));
        }
    }
}

/// Draws `people` (already projected into this view) in their colours.
fn draw(rig: &PinholeRig, people: &[(Person, [f64; 3])]) -> Mat {
    let mut image = backdrop(rig);
    for (person, shirt) in people {
        // COCO-18: shoulders 2 and 5, hips 8 and 11, knees 9 and 12.
        fill(&mut image, person, [2, 5, 11, 8], *shirt);
        fill(&mut image, person, [8, 11, 12, 9], TROUSERS);
    }
    image
}

/// Renders a stereo pair of `bodies`, teaches `detector` what is in each
/// (the left view's people in the order given, the right view's reversed,
/// so identity never comes from list position), and returns the frame.
fn frame(
    rig: &PinholeRig,
    detector: &mut ScriptedDetector,
    sequence: u64,
    bodies: &[Body],
) -> StereoFrame {
    frame_with(rig, detector, sequence, bodies, &Right::same(bodies))
}

/// What the right camera sees, when it is not exactly the left's scene.
struct Right<'a> {
    /// The people where they are at the right camera's capture.
    bodies: &'a [Body],
    /// Rows added to every right-view keypoint (a rig out of rectification).
    dy_px: f32,
    /// Right minus left capture time.
    skew_ns: u64,
}

impl<'a> Right<'a> {
    fn same(bodies: &'a [Body]) -> Self {
        Self {
            bodies,
            dy_px: 0.0,
            skew_ns: 0,
        }
    }
}

/// [`frame`] with the right view's people from `right` (shifted rows, a
/// later capture).
fn frame_with(
    rig: &PinholeRig,
    detector: &mut ScriptedDetector,
    sequence: u64,
    bodies: &[Body],
    right_view: &Right<'_>,
) -> StereoFrame {
    let left: Vec<(Person, [f64; 3])> = bodies.iter().map(|b| (b.at.left(rig), b.shirt)).collect();
    let mut right: Vec<(Person, [f64; 3])> = right_view
        .bodies
        .iter()
        .map(|b| {
            let mut person = b.at.right(rig);
            for k in person.keypoints.iter_mut().flatten() {
                k.y += right_view.dy_px;
            }
            (person, b.shirt)
        })
        .collect();
    right.reverse();
    let mut jpeg = |view: View, people: &[(Person, [f64; 3])]| {
        let bytes = encode_jpeg(&draw(rig, people), 95).expect("jpeg");
        // The detector sees the decoded image, as the pipeline decodes it.
        let decoded = decode_jpeg(&bytes, view, sequence).expect("decode");
        detector.insert(&decoded, people.iter().map(|(p, _)| p.clone()).collect());
        bytes
    };
    let (left_jpeg, right_jpeg) = (jpeg(View::Left, &left), jpeg(View::Right, &right));
    let left_capture_ns = 1_700_000_000_000_000_000 + sequence * FRAME_NS;
    StereoFrame {
        robot_id: "r1".into(),
        run_id: 1,
        sequence,
        left_capture_ns,
        right_capture_ns: left_capture_ns + right_view.skew_ns,
        camera: CameraSettings {
            width_px: rig.width_px,
            height_px: rig.height_px,
            frame_rate_hz: 10.0,
            jpeg_quality: 95,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg,
            right_jpeg,
        },
    }
}

/// A robot whose template is the person in `shirt` of `bodies`.
fn enrolled(rig: &PinholeRig, bodies: &[Body], shirt: [f64; 3]) -> RobotState {
    enrolled_with(rig, bodies, shirt, &ServerConfig::default())
}

/// [`enrolled`] with `config`'s identification and tracker (as the server
/// builds them after `[server] method`).
fn enrolled_with(
    rig: &PinholeRig,
    bodies: &[Body],
    shirt: [f64; 3],
    config: &ServerConfig,
) -> RobotState {
    let people: Vec<(Person, [f64; 3])> =
        bodies.iter().map(|b| (b.at.left(rig), b.shirt)).collect();
    let index = bodies
        .iter()
        .position(|b| b.shirt == shirt)
        .expect("enrolled shirt");
    // Enrolled from the image as the server gets it: through JPEG.
    let jpeg = encode_jpeg(&draw(rig, &people), 95).expect("jpeg");
    let image = decode_jpeg(&jpeg, View::Left, 0).expect("decode");
    let plain: Vec<Person> = people.into_iter().map(|(p, _)| p).collect();
    let enrolment = ident::enroll(
        &image,
        &plain,
        &PartIndices::coco18(),
        PersonChoice::Index(index),
        &config.ident,
        "pipeline test",
        ENROLLED_UNIX_NS,
    )
    .expect("enrol");
    let mut robot = RobotState::new("r1", None, &config.track);
    robot.set_template(enrolment.template);
    robot
}

fn perception(detector: ScriptedDetector) -> Perception<ScriptedDetector> {
    perception_with(detector, &ServerConfig::default())
}

/// The pipeline `config` asks for (fusion and identification).
fn perception_with(
    detector: ScriptedDetector,
    config: &ServerConfig,
) -> Perception<ScriptedDetector> {
    Perception::with_detector(
        detector,
        PinholeRig::paper(),
        None,
        config.fusion.clone(),
        config.ident.clone(),
    )
}

/// `[server] method = "paper"`, applied.
fn paper() -> ServerConfig {
    let mut config = ServerConfig::default();
    config.server.method = PipelineMethod::Paper;
    config.with_method()
}

/// `bodies` for `frames` frames: every estimate.
fn run(
    perception: &mut Perception<ScriptedDetector>,
    robot: &mut RobotState,
    first: u64,
    frames: u64,
    bodies: &[Body],
) -> Vec<sf_shared::wire::TargetEstimate> {
    let rig = *perception.rig();
    (first..first + frames)
        .map(|sequence| {
            let frame = frame(&rig, perception.detector_mut(), sequence, bodies);
            perception
                .process(robot, &frame, Instant::now())
                .unwrap_or_else(|e| panic!("frame {sequence}: {e}"))
        })
        .collect()
}

fn count(robot: &RobotState, counter: &str) -> u64 {
    robot.counters.get(counter).copied().unwrap_or(0)
}

#[test]
fn the_target_is_picked_out_of_three_and_ranged_from_its_disparity() {
    let rig = PinholeRig::paper();
    let bodies = [
        body(&rig, 3.5, 0.25, BLUE),
        body(&rig, 2.5, 0.0, RED),
        body(&rig, 4.5, -0.2, GREEN),
    ];
    let mut robot = enrolled(&rig, &bodies, RED);
    let mut perception = perception(ScriptedDetector::new());
    let estimates = run(&mut perception, &mut robot, 1, 5, &bodies);
    let last = estimates.last().expect("estimates");
    assert_eq!(last.state, TrackState::Tracking, "{estimates:#?}");
    assert!(!last.ambiguous);
    // Exact keypoints: the range is b*f/d of the target's disparity.
    let target = bodies[1].at;
    let disparity_px = f64::from(target.left(&rig).keypoints[1].expect("neck").x)
        - f64::from(target.right(&rig).keypoints[1].expect("neck").x);
    let from_disparity = rig.baseline_m * rig.focal_px / disparity_px;
    assert!(
        (last.range_m - 2.5).abs() < 0.05 && (last.range_m - from_disparity).abs() < 0.05,
        "range {} m, disparity says {from_disparity} m",
        last.range_m
    );
    assert!(
        (last.bearing_rad - target.bearing_rad(&rig)).abs() < 0.02,
        "bearing {} vs {}",
        last.bearing_rad,
        target.bearing_rad(&rig)
    );
    assert!(last.similarity > 0.5, "similarity {}", last.similarity);
    // The tracker took the red shirt, listed second in the left view.
    assert_eq!(robot.last_target, Some(1));

    // Enrolled on the blue shirt instead, the same frames range the blue one.
    let mut robot = enrolled(&rig, &bodies, BLUE);
    let estimates = run(&mut perception, &mut robot, 1, 5, &bodies);
    let last = estimates.last().expect("estimates");
    assert_eq!(last.state, TrackState::Tracking);
    assert!((last.range_m - 3.5).abs() < 0.07, "range {}", last.range_m);
    assert_eq!(robot.last_target, Some(0));
}

#[test]
fn without_a_template_nobody_is_detected_or_tracked() {
    let rig = PinholeRig::paper();
    let bodies = [body(&rig, 2.5, 0.0, RED)];
    let mut perception = perception(ScriptedDetector::new());
    let mut robot = RobotState::new("r1", None, &TrackConfig::default());
    let estimates = run(&mut perception, &mut robot, 1, 2, &bodies);
    assert!(estimates.iter().all(|e| e.state == TrackState::NoTemplate));
    assert!(perception.detector().requests().is_empty());
    assert_eq!(robot.last_pass, None);
}

#[test]
fn look_alikes_are_ambiguous_and_a_target_that_leaves_is_lost() {
    let rig = PinholeRig::paper();
    let target = body(&rig, 2.5, 0.1, RED);
    let mut robot = enrolled(&rig, &[target], RED);
    let mut perception = perception(ScriptedDetector::new());
    let tracked = run(&mut perception, &mut robot, 1, 4, &[target]);
    assert_eq!(tracked.last().map(|e| e.state), Some(TrackState::Tracking));

    // A second red shirt next to the target at the same range.
    let twin = body(&rig, 2.5, -0.25, RED);
    let both = run(&mut perception, &mut robot, 5, 2, &[target, twin]);
    assert!(both.iter().all(|e| e.ambiguous), "{both:#?}");

    // Nobody in view: coasting on the prediction, then lost after
    // `lost_after_s` (2 s: 20 frames); every frame counted as not identified.
    let before = count(&robot, "fusion_not_identified_left");
    let gone = run(&mut perception, &mut robot, 7, 25, &[]);
    assert_eq!(gone[0].state, TrackState::Coasting);
    assert_eq!(gone.last().map(|e| e.state), Some(TrackState::Lost));
    assert_eq!(count(&robot, "fusion_not_identified_left") - before, 25);
    assert_eq!(robot.last_target, None);

    // Only a stranger (green): not the target, still lost.
    let stranger = run(
        &mut perception,
        &mut robot,
        32,
        3,
        &[body(&rig, 3.0, 0.0, GREEN)],
    );
    assert!(stranger.iter().all(|e| e.state == TrackState::Lost));
}

#[test]
fn the_right_view_runs_on_the_epipolar_band_only_when_the_strategy_says() {
    let rig = PinholeRig::paper();
    let bodies = [body(&rig, 2.5, 0.1, RED), body(&rig, 4.0, -0.3, BLUE)];
    let band_only = PairStrategy {
        right_view: RightView::EpipolarCrop,
        track_crops: false,
        ..PairStrategy::default()
    };

    // Full frame: both views whole, as one pair.
    let mut full = perception(ScriptedDetector::new());
    let mut robot = enrolled(&rig, &bodies, RED);
    full.set_strategy(band_only.clone());
    assert_eq!(
        full.strategy(),
        &PairStrategy::full_frame(),
        "no crops, no band"
    );
    run(&mut full, &mut robot, 1, 1, &bodies);
    assert_eq!(full.detector().requests(), &[Request::Full, Request::Full]);
    assert_eq!(
        robot.last_pass,
        Some(PairPass::FullLook {
            why: FullLook::Off,
            right: None
        })
    );

    // Epipolar crop: the left whole, the right on the band of the target
    // found there, which holds the target's right-view keypoints.
    let mut band =
        perception(ScriptedDetector::new()).with_crop_config(FastPathConfig::default(), band_only);
    let mut robot = enrolled(&rig, &bodies, RED);
    let estimates = run(&mut band, &mut robot, 1, 4, &bodies);
    let requests = band.detector().requests();
    assert_eq!(requests.len(), 8, "{requests:?}");
    let Some(PairPass::FullLook {
        why: FullLook::Off,
        right: Some(plan),
    }) = robot.last_pass
    else {
        panic!("{:?}", robot.last_pass);
    };
    assert_eq!(&requests[6..], &[Request::Full, Request::Crop(plan)]);
    let [x, y, w, h] = plan.rect_px.map(|v| v as f32);
    let right = bodies[0].at.right(&rig);
    assert!(right
        .keypoints
        .iter()
        .flatten()
        .all(|k| k.x >= x && k.x < x + w && k.y >= y && k.y < y + h));
    assert!(plan.area_fraction((rig.width_px, rig.height_px)) < 0.8);
    assert_eq!(count(&robot, "right_view_crop"), 4);
    let last = estimates.last().expect("estimates");
    assert_eq!(last.state, TrackState::Tracking);
    assert!((last.range_m - 2.5).abs() < 0.05, "range {}", last.range_m);

    // The target not in the left view: no band to crop, the right view whole.
    band.detector_mut().clear_requests();
    run(&mut band, &mut robot, 5, 1, &[bodies[1]]);
    assert_eq!(band.detector().requests(), &[Request::Full, Request::Full]);
    assert!(matches!(
        robot.last_pass,
        Some(PairPass::FullLook { right: None, .. })
    ));
    assert_eq!(count(&robot, "right_view_full"), 1);
}

#[test]
fn a_certain_track_runs_on_tracking_crops_with_full_looks_at_the_interval() {
    let rig = PinholeRig::paper();
    let bodies = [body(&rig, 3.0, 0.05, RED), body(&rig, 4.0, -0.3, BLUE)];
    let strategy = PairStrategy::default();
    let every = strategy.full_look_every;
    let mut perception =
        perception(ScriptedDetector::new()).with_crop_config(FastPathConfig::default(), strategy);
    let mut robot = enrolled(&rig, &bodies, RED);
    let estimates = run(&mut perception, &mut robot, 1, 12, &bodies);
    let tracking = count(&robot, "pairs_tracking_crops");
    assert!(tracking >= 6, "{:?}", robot.counters);
    assert!(
        count(&robot, "full_look_interval") >= 1,
        "{:?}",
        robot.counters
    );
    assert!(count(&robot, "full_look_no_track") >= 1);
    // Never more than `every - 1` crop passes in a row.
    let requests = perception.detector().requests();
    let crops_in_a_row = requests
        .chunks(2)
        .fold((0u32, 0u32), |(run, worst), pair| match pair {
            [Request::Crop(_), Request::Crop(_)] => (run + 1, worst.max(run + 1)),
            _ => (0, worst),
        })
        .1;
    assert!(crops_in_a_row < every, "{requests:?}");
    for estimate in &estimates[4..] {
        assert_eq!(estimate.state, TrackState::Tracking);
        assert!(
            (estimate.range_m - 3.0).abs() < 0.06,
            "range {}",
            estimate.range_m
        );
    }
}

/// The left JPEG of `frame`, as the server keeps it once the frame's people
/// are published.
fn shown(frame: &StereoFrame) -> ShownFrame {
    let StereoImages::Pair { left_jpeg, .. } = &frame.images else {
        panic!("a pair");
    };
    ShownFrame {
        run_id: frame.run_id,
        sequence: frame.sequence,
        left_jpeg: left_jpeg.clone(),
    }
}

fn template_rgb(robot: &RobotState) -> [u8; 3] {
    swatch_rgb(&robot.template.as_ref().expect("a template").current)
}

#[test]
fn enrolment_takes_the_named_frame_and_refuses_one_no_longer_held() {
    let rig = PinholeRig::paper();
    let mut perception = perception(ScriptedDetector::new());
    let mut robot = RobotState::new("r1", None, &TrackConfig::default());
    // The same person, red in frame 1 and blue in frame 2 (the newest).
    for (sequence, shirt) in [(1, RED), (2, BLUE)] {
        let frame = frame(
            &rig,
            perception.detector_mut(),
            sequence,
            &[body(&rig, 2.5, 0.0, shirt)],
        );
        perception
            .process(&mut robot, &frame, Instant::now())
            .expect("frame");
        robot.shown.push(shown(&frame));
    }
    assert_eq!(robot.last_left.as_ref().map(|(s, _)| *s), Some(2));

    // Named frame 1: the red template, though frame 2 is the latest.
    let reply = perception.enrol_in_frame(&mut robot, 1, 1, Some(0), ENROLLED_UNIX_NS);
    assert!(reply.ok, "{reply:?}");
    assert_eq!(reply.frame_sequence, Some(1));
    let [r, g, b] = template_rgb(&robot);
    assert!(
        r > 150 && b < 120 && g < 120,
        "red expected, got {:?}",
        [r, g, b]
    );

    // `EnrollTarget` (no frame named) keeps taking the newest: blue.
    let reply = perception.enrol_latest_shown(&mut robot, Some(0), ENROLLED_UNIX_NS);
    assert_eq!(reply.frame_sequence, Some(2));
    let [r, g, b] = template_rgb(&robot);
    assert!(b > 150 && r < 120, "blue expected, got {:?}", [r, g, b]);

    // Another run's frame 1 is not this one.
    let reply = perception.enrol_in_frame(&mut robot, 2, 1, Some(0), ENROLLED_UNIX_NS);
    assert!(!reply.ok);

    // SHOWN_FRAMES newer frames later, frame 1 is gone: refused, counted,
    // and the template stays.
    for sequence in 3..3 + SHOWN_FRAMES as u64 {
        let frame = frame(
            &rig,
            perception.detector_mut(),
            sequence,
            &[body(&rig, 2.5, 0.0, GREEN)],
        );
        robot.shown.push(shown(&frame));
    }
    assert_eq!(robot.shown.len(), SHOWN_FRAMES);
    let before = template_rgb(&robot);
    let reply = perception.enrol_in_frame(&mut robot, 1, 1, Some(0), ENROLLED_UNIX_NS);
    assert!(!reply.ok);
    let error = reply.error.unwrap_or_default();
    assert!(error.contains("no longer held"), "{error}");
    assert_eq!(count(&robot, "enrol_frame_not_held"), 2);
    assert_eq!(template_rgb(&robot), before);
    // The oldest still held is enrolled from.
    let reply = perception.enrol_in_frame(&mut robot, 1, 3, Some(0), ENROLLED_UNIX_NS);
    assert!(reply.ok, "{reply:?}");
}

/// Range of a tracking estimate, for messages.
fn ranges(estimates: &[sf_shared::wire::TargetEstimate]) -> Vec<(TrackState, f64)> {
    estimates.iter().map(|e| (e.state, e.range_m)).collect()
}

#[test]
fn a_pair_whose_rows_disagree_is_refused_by_ours_and_ranged_by_the_paper() {
    let rig = PinholeRig::paper();
    let bodies = [body(&rig, 2.5, 0.05, RED), body(&rig, 4.0, -0.3, BLUE)];
    // The right camera 15 px lower than rectification says: every matched
    // keypoint outside the 6 px epipolar tolerance.
    let right = Right {
        dy_px: 15.0,
        ..Right::same(&bodies)
    };
    let run_shifted = |config: &ServerConfig| {
        let mut perception = perception_with(ScriptedDetector::new(), config);
        let mut robot = enrolled_with(&rig, &bodies, RED, config);
        let estimates: Vec<_> = (1..=5)
            .map(|sequence| {
                let frame = frame_with(&rig, perception.detector_mut(), sequence, &bodies, &right);
                perception
                    .process(&mut robot, &frame, Instant::now())
                    .expect("frame")
            })
            .collect();
        (estimates, robot)
    };

    let (ours, robot) = run_shifted(&ServerConfig::default());
    assert!(
        ours.iter().all(|e| e.state == TrackState::Searching),
        "{:?}",
        ranges(&ours)
    );
    assert_eq!(count(&robot, "fusion_rows_inconsistent"), 5);

    let (paper_estimates, robot) = run_shifted(&paper());
    assert_eq!(count(&robot, "fusion_rows_inconsistent"), 0);
    for e in &paper_estimates {
        assert_eq!(
            e.state,
            TrackState::Tracking,
            "{:?}",
            ranges(&paper_estimates)
        );
        assert_eq!(e.range_method, sf_shared::wire::RangeMethod::Centre);
        // Centre-point disparity of a body at one depth: the true range.
        assert!((e.range_m - 2.5).abs() < 0.05, "range {}", e.range_m);
    }
}

#[test]
fn the_paper_publishes_each_measurement_raw_and_takes_a_look_alike_elsewhere() {
    let rig = PinholeRig::paper();
    let target = body(&rig, 2.5, 0.05, RED);
    let lookalike = body(&rig, 4.5, -0.25, RED);
    let config = paper();
    let mut perception = perception_with(ScriptedDetector::new(), &config);
    let mut robot = enrolled_with(&rig, &[target], RED, &config);
    // Template: the paper's hue-only histogram.
    let template = robot.template.as_ref().expect("template");
    assert_eq!(template.config.descriptor, DescriptorKind::Hue);
    assert_eq!(template.config, ident::IdentConfig::paper());

    // No Kalman tracker: the first pair is already the published target
    // (ours waits for `reacquire_frames` agreeing pairs).
    let first = run(&mut perception, &mut robot, 1, 1, &[target]);
    assert_eq!(first[0].state, TrackState::Tracking);
    let mut ours = self::perception(ScriptedDetector::new());
    let mut ours_robot = enrolled(&rig, &[target], RED);
    let ours_first = run(&mut ours, &mut ours_robot, 1, 3, &[target]);
    assert_eq!(ours_first[0].state, TrackState::Searching);
    assert_eq!(ours_first[2].state, TrackState::Tracking);

    // The target hidden, a look-alike 2 m further: the paper jumps to it,
    // ours coasts on the target's prediction (the gate refuses the jump).
    let paper_jump = run(&mut perception, &mut robot, 2, 1, &[lookalike]);
    assert_eq!(paper_jump[0].state, TrackState::Tracking);
    assert!(
        (paper_jump[0].range_m - 4.5).abs() < 0.1,
        "{:?}",
        ranges(&paper_jump)
    );
    let ours_jump = run(&mut ours, &mut ours_robot, 4, 1, &[lookalike]);
    assert_eq!(
        ours_jump[0].state,
        TrackState::Coasting,
        "{:?}",
        ranges(&ours_jump)
    );
    assert!((ours_jump[0].range_m - 2.5).abs() < 0.1);

    // Nobody: no coasting, lost at once.
    let gone = run(&mut perception, &mut robot, 3, 1, &[]);
    assert_eq!(gone[0].state, TrackState::Lost);
}

#[test]
fn a_late_right_capture_of_a_walking_person_is_corrected_by_ours_not_by_the_paper() {
    let rig = PinholeRig::paper();
    // 0.3 m/s to the right at 2.5 m; the right camera fires 50 ms late.
    let speed_m_per_s = 0.3;
    let skew_ns = 50_000_000;
    let at = |sequence: u64, extra_s: f64| {
        let t = sequence as f64 * FRAME_NS as f64 * 1e-9 + extra_s;
        let mut b = body(&rig, 2.5, 0.2, RED);
        b.at.x_m += speed_m_per_s * (t - 0.1);
        b
    };
    let last_range = |config: &ServerConfig| {
        let mut perception = perception_with(ScriptedDetector::new(), config);
        let mut robot = enrolled_with(&rig, &[at(1, 0.0)], RED, config);
        let mut last = None;
        for sequence in 1..=12 {
            let left = [at(sequence, 0.0)];
            let right = [at(sequence, skew_ns as f64 * 1e-9)];
            let right = Right {
                skew_ns,
                ..Right::same(&right)
            };
            let frame = frame_with(&rig, perception.detector_mut(), sequence, &left, &right);
            let e = perception
                .process(&mut robot, &frame, Instant::now())
                .expect("frame");
            last = Some(e);
        }
        last.expect("estimates")
    };
    let ours = last_range(&ServerConfig::default());
    assert_eq!(ours.state, TrackState::Tracking);
    assert!((ours.range_m - 2.5).abs() < 0.1, "ours {}", ours.range_m);
    // Uncorrected, the right view's 1.5 cm of walking reads as ~3.8 px
    // less disparity: about 3 m.
    let paper = last_range(&paper());
    assert_eq!(paper.state, TrackState::Tracking);
    assert!(paper.range_m - 2.5 > 0.3, "paper {}", paper.range_m);
}
