//! The int8 model is the default only if it agrees with the float model on
//! real images: decoded keypoints, PCK at 2 % of the image size, at least
//! 0.95 over all images (docs/pose.md). Both models run through the
//! server's own pipeline (resize, ONNX Runtime, PAF decoder) on the real
//! test images letterboxed to the cameras' 640x480, and on frames of
//! opencv-doc's vtest.avi that the quantization did not calibrate on.
//!
//! The int8 file is made by `SF_INT8=1 bash deploy/setup.sh` (its quantize
//! step). Measured: far below the bar, so the default is the float model;
//! without the file this checks exactly that, with it the agreement is
//! measured and printed, and must reach the bar whenever int8 is the
//! default.

mod common;

use opencv::core::{Mat, Scalar, Size};
use opencv::prelude::*;
use opencv::{imgproc, videoio};
use perception_server::pose::agreement::{agreement, pck_threshold_px, Agreement};
use perception_server::pose::model::{Precision, DEFAULT_PRECISION};
use perception_server::pose::pipeline::{PoseConfig, PosePipeline};

use common::{read_bgr, real_image, workspace_root, OPENCV_SAMPLES};

/// The bar the issue sets for keeping the int8 model.
const MIN_PCK: f64 = 0.95;

fn letterbox(image: &Mat) -> Mat {
    let (w, h) = (640, 480);
    let scale =
        (f64::from(w) / f64::from(image.cols())).min(f64::from(h) / f64::from(image.rows()));
    let (sw, sh) = (
        ((f64::from(image.cols()) * scale).round() as i32).clamp(1, w),
        ((f64::from(image.rows()) * scale).round() as i32).clamp(1, h),
    );
    let mut scaled = Mat::default();
    imgproc::resize(
        image,
        &mut scaled,
        Size::new(sw, sh),
        0.0,
        0.0,
        imgproc::INTER_AREA,
    )
    .expect("resize");
    let (left, top) = ((w - sw) / 2, (h - sh) / 2);
    let mut out = Mat::default();
    opencv::core::copy_make_border(
        &scaled,
        &mut out,
        top,
        h - sh - top,
        left,
        w - sw - left,
        opencv::core::BORDER_REPLICATE,
        Scalar::default(),
    )
    .expect("border");
    out
}

/// Frames of vtest.avi between the ones `quantize_pose.py` calibrates on
/// (it takes every 33rd of 795 from 0).
fn held_out_video_frames() -> Vec<(String, Mat)> {
    let path = format!("{OPENCV_SAMPLES}/vtest.avi");
    let mut capture = videoio::VideoCapture::from_file(&path, videoio::CAP_ANY).expect("vtest.avi");
    assert!(
        capture.is_opened().unwrap_or(false),
        "{path} does not open: run `bash deploy/setup.sh`"
    );
    let mut frames = Vec::new();
    for index in (17..795).step_by(97) {
        capture
            .set(videoio::CAP_PROP_POS_FRAMES, f64::from(index))
            .expect("seek");
        let mut frame = Mat::default();
        if capture.read(&mut frame).unwrap_or(false) && !frame.empty() {
            frames.push((format!("vtest.avi#{index}"), frame));
        }
    }
    assert!(frames.len() >= 5, "only {} frames of {path}", frames.len());
    frames
}

fn pipeline(precision: Precision, path: std::path::PathBuf) -> PosePipeline {
    let mut config = PoseConfig::default();
    config.model.precision = precision;
    config.model.path = Some(path);
    PosePipeline::new(&config).expect("pose pipeline")
}

#[test]
fn int8_is_the_default_only_if_its_keypoints_agree_with_float_on_real_images() {
    let models = workspace_root().join("models");
    let int8_path = models.join("openpose-mobilenet-thin-int8.onnx");
    if !int8_path.is_file() {
        eprintln!(
            "no {} (SF_INT8=1 bash deploy/setup.sh makes it): checking the default is float",
            int8_path.display()
        );
        assert_eq!(DEFAULT_PRECISION, Precision::Float);
        return;
    }
    let mut float = pipeline(
        Precision::Float,
        models.join("openpose-mobilenet-thin.onnx"),
    );
    let mut int8 = pipeline(Precision::Int8, int8_path);
    let mut images: Vec<(String, Mat)> = [
        "bus.jpg",
        "zidane.jpg",
        "messi5.jpg",
        "basketball1.png",
        "basketball2.png",
    ]
    .iter()
    .map(|name| (name.to_string(), read_bgr(&real_image(name))))
    .collect();
    images.extend(held_out_video_frames());

    let mut total = Agreement::default();
    for (name, image) in &images {
        let image = letterbox(image);
        let threshold = pck_threshold_px(image.cols() as usize, image.rows() as usize);
        let reference = float.detect(&image).expect("float").people;
        let candidate = int8.detect(&image).expect("int8").people;
        let got = agreement(&reference, &candidate, threshold);
        eprintln!(
            "{name}: {} people float, {} int8, PCK {:.3} ({}/{}), {} extra keypoints",
            reference.len(),
            candidate.len(),
            got.pck(),
            got.agreeing,
            got.reference,
            got.extra
        );
        total.add(got);
    }
    eprintln!(
        "all {} images: PCK {:.3} ({}/{}), {} extra keypoints",
        images.len(),
        total.pck(),
        total.agreeing,
        total.reference,
        total.extra
    );
    assert!(
        total.reference >= 100,
        "too few reference keypoints: {total:?}"
    );
    // A model that invents people is no better than one that misses them.
    let agrees =
        total.pck() >= MIN_PCK && (total.extra as f64) <= (1.0 - MIN_PCK) * total.reference as f64;
    assert!(
        agrees || DEFAULT_PRECISION == Precision::Float,
        "int8 is the default but disagrees with float: PCK {:.3} (bar {MIN_PCK}), {total:?}",
        total.pck()
    );
    eprintln!(
        "int8 {} the bar: the default is {DEFAULT_PRECISION:?}",
        if agrees { "meets" } else { "misses" }
    );
}
