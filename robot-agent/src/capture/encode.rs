//! JPEG encoding of a pair into one [`StereoFrame`].

use opencv::core::{Mat, Vector, CV_8UC3};
use opencv::imgcodecs;
use opencv::prelude::*;
use sf_shared::wire::{CameraSettings, StereoFrame, StereoImages};

use super::{cv, CaptureError, CapturedPair};

/// Reusable JPEG encoder (keeps its parameter and output buffers).
#[derive(Debug)]
pub struct JpegEncoder {
    quality: u8,
    params: Vector<i32>,
    buffer: Vector<u8>,
}

impl JpegEncoder {
    /// An encoder at `quality` (1-100, clamped).
    pub fn new(quality: u8) -> Self {
        let quality = quality.clamp(1, 100);
        let params = Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, i32::from(quality)]);
        Self {
            quality,
            params,
            buffer: Vector::new(),
        }
    }

    /// The quality in use.
    pub fn quality(&self) -> u8 {
        self.quality
    }

    /// Encodes one 8-bit BGR image.
    pub fn encode(&mut self, image: &Mat) -> Result<Vec<u8>, CaptureError> {
        if image.empty() {
            return Err(CaptureError::BadImage("empty image".into()));
        }
        let ok = imgcodecs::imencode(".jpg", image, &mut self.buffer, &self.params)
            .map_err(cv("imencode"))?;
        if !ok {
            return Err(CaptureError::Encode("imencode refused the image".into()));
        }
        Ok(self.buffer.to_vec())
    }

    /// Encodes both images of `pair` into a `StereoFrame` carrying both JPEGs.
    pub fn encode_pair(
        &mut self,
        robot_id: &str,
        sequence: u64,
        pair: &CapturedPair,
        camera: &CameraSettings,
    ) -> Result<StereoFrame, CaptureError> {
        check_pair(pair)?;
        let left_jpeg = self.encode(&pair.left)?;
        let right_jpeg = self.encode(&pair.right)?;
        Ok(StereoFrame {
            robot_id: robot_id.to_string(),
            run_id: sf_shared::wire::process_run_id(),
            sequence,
            left_capture_ns: pair.left_capture_ns,
            right_capture_ns: pair.right_capture_ns,
            camera: CameraSettings {
                jpeg_quality: self.quality,
                ..camera.clone()
            },
            images: StereoImages::Pair {
                left_jpeg,
                right_jpeg,
            },
        })
    }
}

/// Both images non-empty, 8-bit BGR and the same size.
pub fn check_pair(pair: &CapturedPair) -> Result<(), CaptureError> {
    for (side, image) in [("left", &pair.left), ("right", &pair.right)] {
        if image.empty() {
            return Err(CaptureError::BadImage(format!("{side} image is empty")));
        }
        if image.typ() != CV_8UC3 {
            return Err(CaptureError::BadImage(format!(
                "{side} image has OpenCV type {}, expected 8-bit BGR (CV_8UC3)",
                image.typ()
            )));
        }
    }
    if pair.left.size().map_err(cv("size"))? != pair.right.size().map_err(cv("size"))? {
        return Err(CaptureError::BadImage(format!(
            "left is {}x{}, right is {}x{}",
            pair.left.cols(),
            pair.left.rows(),
            pair.right.cols(),
            pair.right.rows()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Scalar, CV_8UC1};

    fn image(rows: i32, cols: i32, typ: i32) -> Mat {
        Mat::new_rows_cols_with_default(rows, cols, typ, Scalar::new(40.0, 120.0, 200.0, 0.0))
            .expect("allocate")
    }

    fn pair(left: Mat, right: Mat) -> CapturedPair {
        CapturedPair {
            left,
            right,
            left_capture_ns: 10,
            right_capture_ns: 25,
        }
    }

    fn camera() -> CameraSettings {
        CameraSettings {
            width_px: 64,
            height_px: 48,
            frame_rate_hz: 15.0,
            jpeg_quality: 0,
            exposure: None,
        }
    }

    #[test]
    fn a_pair_becomes_two_decodable_jpegs_with_its_stamps() {
        let mut enc = JpegEncoder::new(75);
        let p = pair(image(48, 64, CV_8UC3), image(48, 64, CV_8UC3));
        let frame = enc.encode_pair("r1", 7, &p, &camera()).expect("encode");
        assert_eq!(frame.sequence, 7);
        assert_eq!(frame.capture_skew_ns(), 15);
        assert_eq!(frame.camera.jpeg_quality, 75);
        let StereoImages::Pair {
            left_jpeg,
            right_jpeg,
        } = &frame.images
        else {
            panic!("expected a pair, got {:?}", frame.images);
        };
        for jpeg in [left_jpeg, right_jpeg] {
            assert_eq!(&jpeg[..2], &[0xFF, 0xD8], "JPEG SOI marker");
            let decoded = imgcodecs::imdecode(&Vector::from_slice(jpeg), imgcodecs::IMREAD_COLOR)
                .expect("decode");
            assert_eq!((decoded.cols(), decoded.rows()), (64, 48));
        }
    }

    #[test]
    fn higher_quality_gives_larger_files() {
        // A noisy image, so quality matters.
        let mut noisy = image(96, 128, CV_8UC3);
        opencv::core::randu(&mut noisy, &Scalar::all(0.0), &Scalar::all(255.0)).expect("randu");
        let low = JpegEncoder::new(20).encode(&noisy).expect("low").len();
        let high = JpegEncoder::new(95).encode(&noisy).expect("high").len();
        assert!(high > low, "q95 {high} B <= q20 {low} B");
    }

    #[test]
    fn mismatched_or_wrong_type_pairs_are_refused() {
        let mut enc = JpegEncoder::new(80);
        let p = pair(image(48, 64, CV_8UC3), image(24, 32, CV_8UC3));
        assert!(matches!(
            enc.encode_pair("r1", 1, &p, &camera()),
            Err(CaptureError::BadImage(_))
        ));
        let p = pair(image(48, 64, CV_8UC1), image(48, 64, CV_8UC1));
        assert!(matches!(
            enc.encode_pair("r1", 1, &p, &camera()),
            Err(CaptureError::BadImage(_))
        ));
        let p = pair(Mat::default(), image(48, 64, CV_8UC3));
        assert!(matches!(
            enc.encode_pair("r1", 1, &p, &camera()),
            Err(CaptureError::BadImage(_))
        ));
    }
}
