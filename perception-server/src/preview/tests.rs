use opencv::core::{Mat, Scalar, Vec3b, CV_8UC3};
use opencv::prelude::*;
use sf_shared::wire::{RangeMethod, StageTimings, TargetEstimate, TrackState};

use super::*;
use crate::pose::layout::BodyLayout;
use crate::pose::Keypoint;

/// A standing stick figure, COCO-18, centred on column `x`, feet at row
/// `y + 300`.
fn figure(x: f32, y: f32) -> Person {
    let parts: [(f32, f32); 18] = [
        (0.0, 0.0),     // nose
        (0.0, 40.0),    // neck
        (-30.0, 40.0),  // r_shoulder
        (-40.0, 100.0), // r_elbow
        (-45.0, 150.0), // r_wrist
        (30.0, 40.0),   // l_shoulder
        (40.0, 100.0),  // l_elbow
        (45.0, 150.0),  // l_wrist
        (-20.0, 150.0), // r_hip
        (-22.0, 225.0), // r_knee
        (-24.0, 300.0), // r_ankle
        (20.0, 150.0),  // l_hip
        (22.0, 225.0),  // l_knee
        (24.0, 300.0),  // l_ankle
        (-6.0, -6.0),   // r_eye
        (6.0, -6.0),    // l_eye
        (-12.0, -2.0),  // r_ear
        (12.0, -2.0),   // l_ear
    ];
    Person {
        keypoints: parts
            .iter()
            .map(|(dx, dy)| {
                Some(Keypoint {
                    x: x + dx,
                    y: y + dy,
                    score: 0.9,
                })
            })
            .collect(),
        score: 1.0,
    }
}

fn estimate(state: TrackState, ambiguous: bool) -> TargetEstimate {
    TargetEstimate {
        robot_id: "r1".into(),
        run_id: 1,
        frame_sequence: 7,
        capture_ns: 1,
        state,
        range_m: 2.0,
        bearing_rad: 0.05,
        sigma_range_m: 0.04,
        sigma_bearing_rad: 0.01,
        similarity: 0.9,
        ambiguous,
        range_method: RangeMethod::Keypoints,
        timings: StageTimings::default(),
    }
}

fn grey() -> Mat {
    Mat::new_rows_cols_with_default(480, 640, CV_8UC3, Scalar::all(128.0)).expect("mat")
}

fn pixel(image: &Mat, x: i32, y: i32) -> [u8; 3] {
    let p = image.at_2d::<Vec3b>(y, x).expect("pixel");
    [p[0], p[1], p[2]]
}

/// Target-coloured pixels inside and outside `bbox` `[x, y, w, h]`.
fn target_pixels(image: &Mat, bbox: Option<[i32; 4]>) -> (usize, usize) {
    let (mut inside, mut outside) = (0, 0);
    for y in 0..image.rows() {
        for x in 0..image.cols() {
            if !is_target_colour(pixel(image, x, y)) {
                continue;
            }
            let within = bbox
                .is_some_and(|[bx, by, bw, bh]| x >= bx && x < bx + bw && y >= by && y < by + bh);
            if within {
                inside += 1;
            } else {
                outside += 1;
            }
        }
    }
    (inside, outside)
}

fn orange_pixels_near(image: &Mat, column: i32) -> usize {
    let mut n = 0;
    for y in BANNER_PX..image.rows() {
        for x in (column - 60).max(0)..(column + 60).min(image.cols()) {
            if pixel(image, x, y) == PERSON_BGR {
                n += 1;
            }
        }
    }
    n
}

#[test]
fn the_target_is_highlighted_inside_its_box_and_nowhere_else() {
    let people = [figure(200.0, 120.0), figure(470.0, 140.0)];
    let e = estimate(TrackState::Tracking, false);
    let scene = PreviewScene {
        robot_id: "r1",
        frame_sequence: 7,
        people: &people,
        target: Some(1),
        estimate: &e,
    };
    let drawn = draw(&grey(), &BodyLayout::coco18().pairs, &scene).expect("draw");
    assert_eq!((drawn.cols(), drawn.rows()), (640, 480));
    let bbox = target_box(&people[1], 640, 480);
    let (inside, outside) = target_pixels(&drawn, bbox);
    assert!(inside > 1000, "only {inside} target pixels in its box");
    assert_eq!(outside, 0, "target colour outside {bbox:?}");
    // The other person is drawn, in the other colour, where they are.
    assert!(orange_pixels_near(&drawn, 200) > 300);
    assert_eq!(orange_pixels_near(&drawn, 470), 0);
    // The box outline itself is there: its left edge, halfway down.
    let [x, y, _, h] = bbox.expect("box");
    assert!(is_target_colour(pixel(&drawn, x + 1, y + h / 2)));
    // The banner is black with some white text.
    assert_eq!(pixel(&drawn, 630, 2), [0, 0, 0]);
    let white = (0..BANNER_PX)
        .flat_map(|y| (0..320).map(move |x| (x, y)))
        .filter(|(x, y)| pixel(&drawn, *x, *y) == [255, 255, 255])
        .count();
    assert!(white > 50, "no caption text ({white} white pixels)");
}

#[test]
fn without_a_track_nobody_is_highlighted() {
    let people = [figure(200.0, 120.0), figure(470.0, 140.0)];
    for state in [
        TrackState::Searching,
        TrackState::Lost,
        TrackState::NoTemplate,
    ] {
        let e = estimate(state, false);
        // Even if a candidate index is given (the tracker was testing it).
        let scene = PreviewScene {
            robot_id: "r1",
            frame_sequence: 7,
            people: &people,
            target: Some(0),
            estimate: &e,
        };
        let drawn = draw(&grey(), &BodyLayout::coco18().pairs, &scene).expect("draw");
        assert_eq!(target_pixels(&drawn, None), (0, 0), "{state:?}");
        assert!(orange_pixels_near(&drawn, 200) > 300, "{state:?}");
        assert!(orange_pixels_near(&drawn, 470) > 300, "{state:?}");
    }
}

#[test]
fn a_target_index_past_the_people_is_ignored_not_a_panic() {
    let people = [figure(200.0, 120.0)];
    let e = estimate(TrackState::Tracking, false);
    let scene = PreviewScene {
        robot_id: "r1",
        frame_sequence: 7,
        people: &people,
        target: Some(5),
        estimate: &e,
    };
    let drawn = draw(&grey(), &BodyLayout::coco18().pairs, &scene).expect("draw");
    assert_eq!(target_pixels(&drawn, None), (0, 0));
}

#[test]
fn a_person_at_the_image_edge_is_clipped_not_an_error() {
    let people = [figure(630.0, 300.0)];
    let e = estimate(TrackState::Tracking, false);
    let scene = PreviewScene {
        robot_id: "r1",
        frame_sequence: 7,
        people: &people,
        target: Some(0),
        estimate: &e,
    };
    let drawn = draw(&grey(), &BodyLayout::coco18().pairs, &scene).expect("draw");
    let bbox = target_box(&people[0], 640, 480).expect("box");
    assert!(
        bbox[0] + bbox[2] <= 640 && bbox[1] + bbox[3] <= 480,
        "{bbox:?}"
    );
    let (inside, outside) = target_pixels(&drawn, Some(bbox));
    assert!(inside > 100);
    assert_eq!(outside, 0);
}

#[test]
fn the_caption_says_range_bearing_state_and_when_there_is_no_target() {
    let people = [figure(200.0, 120.0), figure(470.0, 140.0)];
    let caption_of = |state, ambiguous| {
        let e = estimate(state, ambiguous);
        caption(&PreviewScene {
            robot_id: "r1",
            frame_sequence: 7,
            people: &people,
            target: None,
            estimate: &e,
        })
    };
    let [first, second] = caption_of(TrackState::Tracking, false);
    assert_eq!(first, "TRACKING  2.00 m  +2.9 deg  sim 0.90");
    assert_eq!(second, "r1 #7  2 people");
    assert!(caption_of(TrackState::Coasting, false)[0].starts_with("COASTING (predicted)  2.00 m"));
    assert_eq!(
        caption_of(TrackState::Searching, false)[0],
        "NO TARGET (searching)"
    );
    assert_eq!(caption_of(TrackState::Lost, false)[0], "NO TARGET (lost)");
    assert_eq!(
        caption_of(TrackState::NoTemplate, false)[0],
        "NO TARGET (no template)"
    );
    assert_eq!(
        caption_of(TrackState::Searching, true)[0],
        "NO TARGET (searching)  AMBIGUOUS"
    );
}

#[test]
fn the_jpeg_keeps_the_highlight_findable_by_colour() {
    let people = [figure(200.0, 120.0), figure(470.0, 140.0)];
    let e = estimate(TrackState::Tracking, false);
    let scene = PreviewScene {
        robot_id: "r1",
        frame_sequence: 7,
        people: &people,
        target: Some(0),
        estimate: &e,
    };
    let jpeg = render_jpeg(&grey(), &BodyLayout::coco18().pairs, &scene).expect("jpeg");
    let back =
        crate::server::pipeline::decode_jpeg(&jpeg, crate::fusion::View::Left, 7).expect("decodes");
    assert_eq!((back.cols(), back.rows()), (640, 480));
    let bbox = target_box(&people[0], 640, 480);
    let (inside, outside) = target_pixels(&back, bbox);
    assert!(inside > 500, "{inside}");
    assert_eq!(outside, 0);
}

#[test]
fn a_grey_image_is_refused_with_a_typed_error() {
    let e = estimate(TrackState::Tracking, false);
    let scene = PreviewScene {
        robot_id: "r1",
        frame_sequence: 7,
        people: &[],
        target: None,
        estimate: &e,
    };
    let grey1 = Mat::new_rows_cols_with_default(48, 64, opencv::core::CV_8UC1, Scalar::all(9.0))
        .expect("mat");
    assert!(matches!(
        draw(&grey1, &BodyLayout::coco18().pairs, &scene),
        Err(PreviewError::NotBgr { .. })
    ));
}
