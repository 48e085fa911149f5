//! Stereo rig geometry: pinhole intrinsics of the paper's parallel rig and the
//! range/bearing relations.
//!
//! The paper writes range as `Z = b*f / (delta*(u_l - u_r))` with `f` the focal
//! length and `delta` the pixel pitch; `f/delta` is the focal length in pixels,
//! which is what we carry. Bearing is positive to the left, the robot's
//! counter-clockwise heading convention, so a target right of the optical
//! axis (larger `u`) has a negative bearing.

use serde::{Deserialize, Serialize};

/// A parallel stereo rig of two identical pinhole cameras.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PinholeRig {
    /// Focal length in pixels (`f / delta`).
    pub focal_px: f64,
    /// Principal point, x, pixels.
    pub cx_px: f64,
    /// Principal point, y, pixels.
    pub cy_px: f64,
    /// Distance between the optical centres, metres.
    pub baseline_m: f64,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
}

impl PinholeRig {
    /// A rig from image size, horizontal field of view and baseline, with the
    /// principal point at the image centre.
    pub fn from_fov(width_px: u32, height_px: u32, hfov_deg: f64, baseline_m: f64) -> Self {
        Self {
            focal_px: focal_px_from_hfov(width_px, hfov_deg),
            cx_px: f64::from(width_px) / 2.0,
            cy_px: f64::from(height_px) / 2.0,
            baseline_m,
            width_px,
            height_px,
        }
    }

    /// The paper's rig: 640x480, 54 deg horizontal FOV, 94 mm baseline.
    pub fn paper() -> Self {
        Self::from_fov(640, 480, 54.0, 0.094)
    }

    /// Range (metres) from a horizontal disparity `u_l - u_r` in pixels;
    /// `None` for a disparity that is not positive.
    pub fn range_from_disparity_m(&self, disparity_px: f64) -> Option<f64> {
        (disparity_px > 0.0 && disparity_px.is_finite())
            .then(|| self.baseline_m * self.focal_px / disparity_px)
    }

    /// Disparity (pixels) a point at `range_m` produces.
    pub fn disparity_px_at(&self, range_m: f64) -> f64 {
        self.baseline_m * self.focal_px / range_m
    }

    /// Bearing (radians, positive left) of a left-camera column.
    pub fn bearing_rad(&self, u_px: f64) -> f64 {
        -((u_px - self.cx_px) / self.focal_px).atan()
    }

    /// One standard deviation of range from one of disparity:
    /// `sigma_Z = Z^2 * sigma_d / (b*f)`.
    pub fn sigma_range_m(&self, range_m: f64, sigma_disparity_px: f64) -> f64 {
        range_m * range_m * sigma_disparity_px / (self.baseline_m * self.focal_px)
    }

    /// Projects a point in the left camera frame (x right, y down, z forward,
    /// metres) to left-image pixels.
    pub fn project_left(&self, x_m: f64, y_m: f64, z_m: f64) -> (f64, f64) {
        (
            self.cx_px + self.focal_px * x_m / z_m,
            self.cy_px + self.focal_px * y_m / z_m,
        )
    }

    /// Projects the same point into the right image (the right camera sits
    /// `baseline_m` to the right of the left one).
    pub fn project_right(&self, x_m: f64, y_m: f64, z_m: f64) -> (f64, f64) {
        self.project_left(x_m - self.baseline_m, y_m, z_m)
    }
}

/// Focal length in pixels of a camera `width_px` wide with horizontal field
/// of view `hfov_deg`.
pub fn focal_px_from_hfov(width_px: u32, hfov_deg: f64) -> f64 {
    (f64::from(width_px) / 2.0) / (hfov_deg.to_radians() / 2.0).tan()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn paper_rig_focal_length_is_628_px() {
        // 320 / tan(27 deg) = 628.04
        assert!(close(PinholeRig::paper().focal_px, 628.04, 0.01));
    }

    #[test]
    fn range_and_disparity_are_inverse() {
        let rig = PinholeRig::paper();
        for z in [0.5, 1.0, 2.0, 5.0, 10.0] {
            let d = rig.disparity_px_at(z);
            assert!(close(rig.range_from_disparity_m(d).unwrap(), z, 1e-12));
        }
        // At 2 m the paper's rig sees ~29.5 px of disparity.
        assert!(close(rig.disparity_px_at(2.0), 29.52, 0.01));
    }

    #[test]
    fn non_positive_disparity_has_no_range() {
        let rig = PinholeRig::paper();
        assert_eq!(rig.range_from_disparity_m(0.0), None);
        assert_eq!(rig.range_from_disparity_m(-3.0), None);
        assert_eq!(rig.range_from_disparity_m(f64::NAN), None);
    }

    #[test]
    fn bearing_is_positive_left_and_zero_on_axis() {
        let rig = PinholeRig::paper();
        assert_eq!(rig.bearing_rad(320.0), 0.0);
        assert!(rig.bearing_rad(100.0) > 0.0);
        assert!(rig.bearing_rad(600.0) < 0.0);
        // The image edge is at half the FOV.
        assert!(close(rig.bearing_rad(0.0).to_degrees(), 27.0, 1e-9));
    }

    #[test]
    fn projection_reproduces_disparity() {
        let rig = PinholeRig::paper();
        let (ul, vl) = rig.project_left(0.3, 0.1, 3.0);
        let (ur, vr) = rig.project_right(0.3, 0.1, 3.0);
        assert!(close(vl, vr, 1e-12));
        assert!(close(ul - ur, rig.disparity_px_at(3.0), 1e-9));
    }

    #[test]
    fn sigma_range_grows_with_square_of_range() {
        let rig = PinholeRig::paper();
        let s2 = rig.sigma_range_m(2.0, 1.0);
        let s4 = rig.sigma_range_m(4.0, 1.0);
        assert!(close(s4 / s2, 4.0, 1e-12));
    }
}
