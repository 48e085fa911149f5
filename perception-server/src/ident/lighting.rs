//! Synthetic appearance changes for measuring identification: lighting
//! (gamma, gain, colour temperature) and look-alikes (a hue shift).
//!
//! Used by the real-image tests and the `ident_sweep` bench, so both apply
//! exactly the same changes. Every function takes and returns an 8-bit BGR
//! image and saturates at 0 and 255 as a camera would.

use opencv::core::{self, Mat, Vector, CV_8UC1};
use opencv::imgproc;
use opencv::prelude::*;
use serde::Serialize;

use super::IdentError;

/// One appearance change.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Change {
    /// Unchanged.
    Identity,
    /// `255 * (v / 255)^gamma` per channel (above 1 darkens).
    Gamma(f64),
    /// Every channel times this factor (exposure, light level).
    Gain(f64),
    /// Channel gains `[b, g, r]`: a colour cast such as warm or cool light.
    ChannelGains([f64; 3]),
    /// Hue moved by this many OpenCV hue units (2 degrees each), modulo 180.
    HueShift(i32),
}

/// Warm light (tungsten-like): blue down, red up.
pub const WARM: [f64; 3] = [0.7, 0.95, 1.2];
/// Cool light (overcast, shade): blue up, red down.
pub const COOL: [f64; 3] = [1.25, 1.0, 0.75];

impl Change {
    /// A short label for tables.
    pub fn label(&self) -> String {
        match self {
            Change::Identity => "identity".into(),
            Change::Gamma(g) => format!("gamma {g}"),
            Change::Gain(k) => format!("gain {k}x"),
            Change::ChannelGains(g) if *g == WARM => "warm cast".into(),
            Change::ChannelGains(g) if *g == COOL => "cool cast".into(),
            Change::ChannelGains([b, g, r]) => format!("gains b{b} g{g} r{r}"),
            Change::HueShift(h) => format!("hue {:+} deg", 2 * h),
        }
    }

    /// The lighting sweep of the issue: gamma 0.4 to 2.5, gain 0.3x to 2x,
    /// warm and cool colour casts.
    pub fn lighting_sweep() -> Vec<Change> {
        vec![
            Change::Gamma(0.4),
            Change::Gamma(0.6),
            Change::Gamma(1.5),
            Change::Gamma(2.5),
            Change::Gain(0.3),
            Change::Gain(0.5),
            Change::Gain(1.5),
            Change::Gain(2.0),
            Change::ChannelGains(WARM),
            Change::ChannelGains(COOL),
        ]
    }

    /// Applies the change to an 8-bit BGR image.
    pub fn apply(&self, image_bgr: &Mat) -> Result<Mat, IdentError> {
        match *self {
            Change::Identity => image_bgr.try_clone().map_err(cv("copying the image")),
            Change::Gamma(gamma) => {
                let table: Vec<u8> = (0..256)
                    .map(|v| {
                        (255.0 * (f64::from(v) / 255.0).powf(gamma))
                            .round()
                            .clamp(0.0, 255.0) as u8
                    })
                    .collect();
                let table = Mat::from_slice(&table).map_err(cv("building the gamma table"))?;
                let mut out = Mat::default();
                core::lut(image_bgr, &table, &mut out).map_err(cv("applying gamma"))?;
                Ok(out)
            }
            Change::Gain(gain) => {
                let mut out = Mat::default();
                image_bgr
                    .convert_to(&mut out, -1, gain, 0.0)
                    .map_err(cv("applying gain"))?;
                Ok(out)
            }
            Change::ChannelGains(gains) => {
                let mut channels: Vector<Mat> = Vector::new();
                core::split(image_bgr, &mut channels).map_err(cv("splitting channels"))?;
                let mut scaled: Vector<Mat> = Vector::new();
                for (channel, gain) in channels.iter().zip(gains) {
                    let mut out = Mat::default();
                    channel
                        .convert_to(&mut out, -1, gain, 0.0)
                        .map_err(cv("scaling a channel"))?;
                    scaled.push(out);
                }
                let mut out = Mat::default();
                core::merge(&scaled, &mut out).map_err(cv("merging channels"))?;
                Ok(out)
            }
            Change::HueShift(shift) => {
                let mut hsv = Mat::default();
                imgproc::cvt_color_def(image_bgr, &mut hsv, imgproc::COLOR_BGR2HSV)
                    .map_err(cv("converting to HSV"))?;
                let mut channels: Vector<Mat> = Vector::new();
                core::split(&hsv, &mut channels).map_err(cv("splitting HSV"))?;
                let table: Vec<u8> = (0..256i32)
                    .map(|h| {
                        if h < 180 {
                            (h + shift).rem_euclid(180) as u8
                        } else {
                            h as u8
                        }
                    })
                    .collect();
                let table = Mat::from_slice(&table).map_err(cv("building the hue table"))?;
                let hue = channels.get(0).map_err(cv("reading the hue channel"))?;
                let mut shifted = Mat::default();
                core::lut(&hue, &table, &mut shifted).map_err(cv("shifting hue"))?;
                debug_assert_eq!(shifted.typ(), CV_8UC1);
                channels
                    .set(0, shifted)
                    .map_err(cv("replacing the hue channel"))?;
                let mut merged = Mat::default();
                core::merge(&channels, &mut merged).map_err(cv("merging HSV"))?;
                let mut out = Mat::default();
                imgproc::cvt_color_def(&merged, &mut out, imgproc::COLOR_HSV2BGR)
                    .map_err(cv("converting back to BGR"))?;
                Ok(out)
            }
        }
    }
}

impl Change {
    /// Applies the change inside `rect` only (clipped to the image): a
    /// look-alike in the same scene, whose surroundings are unchanged.
    pub fn apply_in(&self, image_bgr: &Mat, rect: core::Rect) -> Result<Mat, IdentError> {
        let bounds = core::Rect::new(0, 0, image_bgr.cols(), image_bgr.rows());
        let rect = rect & bounds;
        let mut out = image_bgr.try_clone().map_err(cv("copying the image"))?;
        if rect.width <= 0 || rect.height <= 0 {
            return Ok(out);
        }
        let inside = Mat::roi(image_bgr, rect)
            .and_then(|m| m.try_clone())
            .map_err(cv("cropping"))?;
        let changed = self.apply(&inside)?;
        let mut target = Mat::roi_mut(&mut out, rect).map_err(cv("cropping"))?;
        changed
            .copy_to(&mut target)
            .map_err(cv("pasting the change"))?;
        Ok(out)
    }
}

fn cv(context: &'static str) -> impl Fn(opencv::Error) -> IdentError {
    move |err| IdentError::OpenCv {
        context,
        message: err.message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Scalar, Vec3b, CV_8UC3};

    fn pixel(image: &Mat) -> [u8; 3] {
        let p = image.at_2d::<Vec3b>(0, 0).expect("pixel");
        [p[0], p[1], p[2]]
    }

    fn solid(bgr: [f64; 3]) -> Mat {
        Mat::new_rows_cols_with_default(2, 2, CV_8UC3, Scalar::new(bgr[0], bgr[1], bgr[2], 0.0))
            .expect("image")
    }

    #[test]
    fn gamma_gain_and_gains_change_pixels_as_documented() {
        let image = solid([64.0, 128.0, 255.0]);
        assert_eq!(
            pixel(&Change::Identity.apply(&image).expect("id")),
            [64, 128, 255]
        );
        // (128/255)^2.5 * 255 = 45.5 -> 46; (64/255)^2.5 * 255 = 8.0
        assert_eq!(
            pixel(&Change::Gamma(2.5).apply(&image).expect("gamma")),
            [8, 46, 255]
        );
        assert_eq!(
            pixel(&Change::Gain(2.0).apply(&image).expect("gain")),
            [128, 255, 255]
        );
        assert_eq!(
            pixel(
                &Change::ChannelGains([0.5, 1.0, 0.5])
                    .apply(&image)
                    .expect("gains")
            ),
            [32, 128, 128]
        );
    }

    #[test]
    fn a_hue_shift_moves_hue_and_keeps_grey_grey() {
        // Pure red (hue 0) shifted by 60 units (120 degrees) is pure green.
        let red = solid([0.0, 0.0, 255.0]);
        assert_eq!(
            pixel(&Change::HueShift(60).apply(&red).expect("shift")),
            [0, 255, 0]
        );
        let grey = solid([100.0, 100.0, 100.0]);
        assert_eq!(
            pixel(&Change::HueShift(30).apply(&grey).expect("shift")),
            [100, 100, 100]
        );
    }

    #[test]
    fn a_change_inside_a_rectangle_leaves_the_rest_alone() {
        let image =
            Mat::new_rows_cols_with_default(4, 4, CV_8UC3, Scalar::new(10.0, 20.0, 30.0, 0.0))
                .expect("image");
        let out = Change::Gain(2.0)
            .apply_in(&image, core::Rect::new(2, 2, 10, 10))
            .expect("apply");
        assert_eq!(pixel(&out), [10, 20, 30]);
        let p = out.at_2d::<Vec3b>(3, 3).expect("pixel");
        assert_eq!([p[0], p[1], p[2]], [20, 40, 60]);
    }

    #[test]
    fn labels_name_the_change() {
        assert_eq!(Change::Gamma(0.4).label(), "gamma 0.4");
        assert_eq!(Change::ChannelGains(WARM).label(), "warm cast");
        assert_eq!(Change::HueShift(-3).label(), "hue -6 deg");
        assert_eq!(Change::lighting_sweep().len(), 10);
    }
}
