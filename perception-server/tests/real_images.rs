//! The whole pose pipeline (real `mobilenet_thin`, ONNX Runtime, the PAF
//! decoder) on real photos and video. Needs `bash deploy/setup.sh`; without
//! the model, library or images these tests fail saying so.

mod common;

use opencv::core::Mat;
use opencv::prelude::*;
use perception_server::detect::{load_frame, FrameSource};
use perception_server::pose::pipeline::{Detection, PoseConfig, PosePipeline};

fn pipeline() -> PosePipeline {
    PosePipeline::new(&PoseConfig::default()).unwrap_or_else(|err| panic!("{err}"))
}

fn detect(name: &str) -> (Mat, Detection) {
    let image = common::read_bgr(&common::real_image(name));
    let detection = pipeline().detect(&image).expect("detect");
    (image, detection)
}

fn keypoint_counts(detection: &Detection) -> Vec<usize> {
    detection
        .people
        .iter()
        .map(|p| p.keypoint_count())
        .collect()
}

/// Every keypoint lies inside the image it was found in.
fn assert_inside(detection: &Detection) {
    for person in &detection.people {
        assert_eq!(person.keypoints.len(), 18);
        for k in person.keypoints.iter().flatten() {
            assert!(
                (0.0..=detection.width as f32).contains(&k.x)
                    && (0.0..=detection.height as f32).contains(&k.y),
                "keypoint {k:?} outside {}x{}",
                detection.width,
                detection.height
            );
            assert!(k.score > 0.0);
        }
    }
}

#[test]
fn basketball1_finds_the_man_on_the_left() {
    let (image, detection) = detect("basketball1.png");
    assert_eq!(
        (detection.width, detection.height),
        (image.cols() as usize, image.rows() as usize)
    );
    assert_inside(&detection);
    let half = detection.width as f32 / 2.0;
    let left_man = detection
        .people
        .iter()
        .filter(|p| p.bbox().is_some_and(|[x, _, w, _]| x + w / 2.0 < half))
        .max_by_key(|p| p.keypoint_count())
        .unwrap_or_else(|| panic!("nobody on the left: {:?}", keypoint_counts(&detection)));
    assert!(
        left_man.keypoint_count() >= 15,
        "left man has {} keypoints",
        left_man.keypoint_count()
    );
    // He stands upright: his nose is above his neck, his neck above his hips.
    let k = &left_man.keypoints;
    if let (Some(nose), Some(neck), Some(hip)) = (k[0], k[1], k[8]) {
        assert!(nose.y < neck.y && neck.y < hip.y, "{k:?}");
    }
}

#[test]
fn bus_has_at_least_three_well_found_people() {
    let (_, detection) = detect("bus.jpg");
    assert_inside(&detection);
    let counts = keypoint_counts(&detection);
    let good = counts.iter().filter(|&&c| c >= 12).count();
    assert!(
        good >= 3,
        "people with >= 12 keypoints: {good} ({counts:?})"
    );
}

#[test]
fn messi5_has_at_least_two_people() {
    let (_, detection) = detect("messi5.jpg");
    assert_inside(&detection);
    assert!(
        detection.people.len() >= 2,
        "{:?}",
        keypoint_counts(&detection)
    );
}

#[test]
fn a_vtest_frame_has_several_people() {
    let source = FrameSource::VideoFrame {
        path: common::real_image("vtest.avi"),
        index: 200,
    };
    let frame = load_frame(&source).expect("frame 200");
    let detection = pipeline().detect(&frame).expect("detect");
    assert_inside(&detection);
    let counts = keypoint_counts(&detection);
    assert!(counts.len() >= 4, "{counts:?}");
    assert!(
        counts.iter().filter(|&&c| c >= 10).count() >= 3,
        "{counts:?}"
    );
}

#[test]
fn a_scene_without_people_gives_none() {
    let (_, detection) = detect("aloeL.jpg");
    assert!(
        detection.people.is_empty(),
        "{:?}",
        keypoint_counts(&detection)
    );
}

#[test]
fn a_stereo_pair_is_one_batch_with_the_same_people_as_single_images() {
    let left = common::read_bgr(&common::real_image("basketball1.png"));
    let right = common::read_bgr(&common::real_image("bus.jpg"));
    let mut pipeline = pipeline();
    let (pair_left, pair_right) = pipeline.detect_pair(&left, &right).expect("pair");
    assert_eq!(pipeline.net().batch_len(), 2);
    for (pair, image) in [(&pair_left, &left), (&pair_right, &right)] {
        let single = pipeline.detect(image).expect("single");
        assert_eq!(keypoint_counts(pair), keypoint_counts(&single));
        for (a, b) in pair.people.iter().zip(&single.people) {
            for (ka, kb) in a.keypoints.iter().zip(&b.keypoints) {
                if let (Some(ka), Some(kb)) = (ka, kb) {
                    assert!((ka.x - kb.x).abs() < 0.5 && (ka.y - kb.y).abs() < 0.5);
                }
            }
        }
    }
    assert_eq!((pair_right.width, pair_right.height), (810, 1080));
}

#[test]
fn keypoints_follow_the_image_when_it_is_rescaled() {
    // The same photo at twice the size: people land at twice the coordinates.
    // The network sees slightly different pixels, so a peak may move by a
    // cell of the upsampled grid; allow two.
    let image = common::read_bgr(&common::real_image("basketball1.png"));
    let mut big = Mat::default();
    opencv::imgproc::resize(
        &image,
        &mut big,
        opencv::core::Size::new(image.cols() * 2, image.rows() * 2),
        0.0,
        0.0,
        opencv::imgproc::INTER_CUBIC,
    )
    .expect("resize");
    let mut pipeline = pipeline();
    let small = pipeline.detect(&image).expect("small");
    let large = pipeline.detect(&big).expect("large");
    let best = |d: &Detection| {
        d.people
            .iter()
            .max_by_key(|p| p.keypoint_count())
            .cloned()
            .expect("someone")
    };
    let (s, l) = (best(&small), best(&large));
    let cell_px = 2.0 * image.cols() as f32 / 432.0 * 8.0 / 4.0;
    let tolerance_px = 2.0 * cell_px;
    for (ks, kl) in s.keypoints.iter().zip(&l.keypoints) {
        if let (Some(ks), Some(kl)) = (ks, kl) {
            assert!(
                (2.0 * ks.x - kl.x).abs() <= tolerance_px,
                "{ks:?} vs {kl:?}"
            );
            assert!(
                (2.0 * ks.y - kl.y).abs() <= tolerance_px,
                "{ks:?} vs {kl:?}"
            );
        }
    }
}
