//! Radial lens distortion: what a cheap webcam's lens does to the ideal
//! pinhole image, in the model OpenCV's calibration estimates
//! (`x_d = x_u (1 + k1 r^2 + k2 r^4)` in normalised coordinates, `r` the
//! undistorted radius), so that a calibration file with the same
//! coefficients undoes it exactly and the server's `calibration` key has
//! something to correct.
//!
//! The distorted image is made by pulling each output pixel from where the
//! pinhole model would have put it: the inverse of the model, solved per
//! pixel by fixed-point iteration. The maps depend only on the rig and the
//! coefficients, so one pair is kept and reused while those stay the same.

use std::sync::{Arc, Mutex};

use opencv::core::{self, Mat, Scalar};
use opencv::imgproc;
use opencv::prelude::*;
use sf_shared::geometry::PinholeRig;

use crate::KitError;

/// Radial distortion coefficients, OpenCV's `k1` and `k2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadialDistortion {
    /// `k1`: negative for barrel distortion (a wide webcam lens).
    pub k1: f64,
    /// `k2`.
    pub k2: f64,
}

impl RadialDistortion {
    /// No distortion.
    pub const NONE: Self = Self { k1: 0.0, k2: 0.0 };

    /// Whether the lens is a pinhole.
    pub fn is_none(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0
    }

    /// The distorted normalised point of an undistorted one.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let scale = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        (x * scale, y * scale)
    }

    /// The undistorted normalised point of a distorted one (the inverse of
    /// [`Self::distort`], by fixed-point iteration: converges for the
    /// distortions of real lenses inside their field of view).
    pub fn undistort(&self, x_d: f64, y_d: f64) -> (f64, f64) {
        let (mut x, mut y) = (x_d, y_d);
        for _ in 0..20 {
            let r2 = x * x + y * y;
            let scale = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
            if !(scale.is_finite() && scale > 0.1) {
                break;
            }
            (x, y) = (x_d / scale, y_d / scale);
        }
        (x, y)
    }

    /// Where the lens puts a pinhole image point of `rig`, continuous pixels.
    pub fn distort_px(&self, rig: &PinholeRig, u_px: f64, v_px: f64) -> (f64, f64) {
        let (x, y) = self.distort(
            (u_px - rig.cx_px) / rig.focal_px,
            (v_px - rig.cy_px) / rig.focal_px,
        );
        (rig.cx_px + x * rig.focal_px, rig.cy_px + y * rig.focal_px)
    }
}

/// The remap tables of one rig and lens.
#[derive(Debug)]
struct LensMaps {
    rig: PinholeRig,
    lens: RadialDistortion,
    map_x: Mat,
    map_y: Mat,
}

/// The last maps made: a run renders every frame with the same rig and lens.
static MAPS: Mutex<Option<Arc<LensMaps>>> = Mutex::new(None);

fn maps_for(rig: &PinholeRig, lens: RadialDistortion) -> Result<Arc<LensMaps>, KitError> {
    let mut held = MAPS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some(maps) = held.as_ref() {
        if maps.rig == *rig && maps.lens == lens {
            return Ok(Arc::clone(maps));
        }
    }
    let (w, h) = (rig.width_px as i32, rig.height_px as i32);
    let mut map_x = Mat::new_rows_cols_with_default(h, w, core::CV_32FC1, Scalar::all(0.0))
        .map_err(KitError::cv("allocating the lens map"))?;
    let mut map_y = map_x
        .try_clone()
        .map_err(KitError::cv("allocating the lens map"))?;
    for row in 0..h {
        for col in 0..w {
            // Pixel (col, row) covers [col, col + 1): its centre is + 0.5.
            let (x, y) = lens.undistort(
                (f64::from(col) + 0.5 - rig.cx_px) / rig.focal_px,
                (f64::from(row) + 0.5 - rig.cy_px) / rig.focal_px,
            );
            // OpenCV's remap addresses pixel centres.
            *map_x
                .at_2d_mut::<f32>(row, col)
                .map_err(KitError::cv("filling the lens map"))? =
                (rig.cx_px + x * rig.focal_px - 0.5) as f32;
            *map_y
                .at_2d_mut::<f32>(row, col)
                .map_err(KitError::cv("filling the lens map"))? =
                (rig.cy_px + y * rig.focal_px - 0.5) as f32;
        }
    }
    let maps = Arc::new(LensMaps {
        rig: *rig,
        lens,
        map_x,
        map_y,
    });
    *held = Some(Arc::clone(&maps));
    Ok(maps)
}

/// Distorts an ideal pinhole image of `rig` through `lens` (nothing to do
/// for [`RadialDistortion::NONE`]). Outside the ideal image the border
/// pixels are repeated.
pub fn distort_image(
    frame: &mut Mat,
    rig: &PinholeRig,
    lens: RadialDistortion,
) -> Result<(), KitError> {
    if lens.is_none() {
        return Ok(());
    }
    let maps = maps_for(rig, lens)?;
    let mut out = Mat::default();
    imgproc::remap(
        &*frame,
        &mut out,
        &maps.map_x,
        &maps.map_y,
        imgproc::INTER_LINEAR,
        core::BORDER_REPLICATE,
        Scalar::default(),
    )
    .map_err(KitError::cv("distorting through the lens"))?;
    *frame = out;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const WEBCAM: RadialDistortion = RadialDistortion {
        k1: -0.25,
        k2: 0.08,
    };

    #[test]
    fn undistort_inverts_distort_across_the_field_of_view() {
        for &(x, y) in &[(0.0, 0.0), (0.5, 0.0), (-0.5, 0.37), (0.3, -0.2)] {
            let (xd, yd) = WEBCAM.distort(x, y);
            let (xu, yu) = WEBCAM.undistort(xd, yd);
            assert!((xu - x).abs() < 1e-9 && (yu - y).abs() < 1e-9, "{x},{y}");
        }
        // Barrel: points move towards the centre.
        assert!(WEBCAM.distort(0.5, 0.0).0 < 0.5);
    }

    #[test]
    fn a_bright_dot_lands_where_the_model_puts_it() {
        let rig = PinholeRig::paper();
        let (w, h) = (rig.width_px as i32, rig.height_px as i32);
        let mut frame =
            Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, Scalar::all(0.0)).expect("mat");
        // A 3x3 white dot near the right edge, where barrel distortion is large.
        let (col, row) = (600, 120);
        for dr in -1..=1 {
            for dc in -1..=1 {
                *frame
                    .at_2d_mut::<core::Vec3b>(row + dr, col + dc)
                    .expect("px") = core::Vec3b::from([255, 255, 255]);
            }
        }
        distort_image(&mut frame, &rig, WEBCAM).expect("distort");
        let (u, v) = WEBCAM.distort_px(&rig, f64::from(col) + 0.5, f64::from(row) + 0.5);
        // Brightness-weighted centre of the dot in the distorted image.
        let (mut sum, mut su, mut sv) = (0.0, 0.0, 0.0);
        for r in 0..h {
            for c in 0..w {
                let p = f64::from(frame.at_2d::<core::Vec3b>(r, c).expect("px")[0]);
                sum += p;
                su += p * (f64::from(c) + 0.5);
                sv += p * (f64::from(r) + 0.5);
            }
        }
        assert!(sum > 0.0);
        let (cu, cv) = (su / sum, sv / sum);
        assert!(
            (cu - u).abs() < 0.3 && (cv - v).abs() < 0.3,
            "{cu},{cv} vs {u},{v}"
        );
        // And it moved: the distortion is many pixels there.
        assert!(f64::from(col) + 0.5 - u > 10.0, "{u}");
    }

    #[test]
    fn no_distortion_leaves_the_pixels_alone() {
        let rig = PinholeRig::paper();
        let mut frame = Mat::new_rows_cols_with_default(
            rig.height_px as i32,
            rig.width_px as i32,
            core::CV_8UC3,
            Scalar::all(77.0),
        )
        .expect("mat");
        let before = frame.try_clone().expect("clone");
        distort_image(&mut frame, &rig, RadialDistortion::NONE).expect("none");
        let diff = core::norm2(&frame, &before, core::NORM_INF, &core::no_array()).expect("norm");
        assert_eq!(diff, 0.0);
    }
}
