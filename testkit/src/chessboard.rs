//! A printed chessboard seen by each eye of the pinhole rig: the input of
//! `perception-server calibrate`, made without a camera, so a test can
//! calibrate through a simulated lens ([`crate::lens`]) and check that the
//! calibration undoes it.
//!
//! Each pixel is traced to the board's plane (2x2 samples a pixel, so the
//! squares' edges are anti-aliased the way a real sensor averages them) and
//! takes the colour of the square it hits; a white margin of one square
//! surrounds the board, and a mid grey wall fills the rest.

use nalgebra::{Rotation3, Vector3};
use opencv::core::{self, Mat, Scalar};
use opencv::prelude::*;
use sf_shared::geometry::PinholeRig;

use crate::geometry::Eye;
use crate::KitError;

/// The board: inner corners and the side of a square (what `calibrate`'s
/// `--columns`, `--rows` and `--square-m` name).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chessboard {
    /// Inner corners along a row.
    pub columns: u32,
    /// Inner corners along a column.
    pub rows: u32,
    /// Side of a square, metres.
    pub square_m: f64,
}

/// Where the board is, in the left camera's frame (x right, y down, z ahead).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardPose {
    /// The board's centre, metres.
    pub centre_m: [f64; 3],
    /// Turn about the camera's vertical axis, radians.
    pub yaw_rad: f64,
    /// Tilt about the camera's horizontal axis, radians.
    pub pitch_rad: f64,
}

impl BoardPose {
    /// Rotation from the board's frame (its rows along x, columns along y,
    /// normal along z) to the camera's: yaw about y after pitch about x.
    fn rotation(&self) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vector3::y_axis(), self.yaw_rad)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), self.pitch_rad)
    }
}

/// One eye's pinhole image of `board` at `pose`, 8-bit BGR.
pub fn render_chessboard(
    rig: &PinholeRig,
    eye: Eye,
    board: Chessboard,
    pose: BoardPose,
) -> Result<Mat, KitError> {
    let (w, h) = (rig.width_px as i32, rig.height_px as i32);
    let mut image = Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, Scalar::all(128.0))
        .map_err(KitError::cv("allocating the chessboard image"))?;
    let r = pose.rotation();
    let (along_x, along_y, normal) = (r * Vector3::x(), r * Vector3::y(), r * Vector3::z());
    let sq = board.square_m;
    // The board's own origin is its first inner corner.
    let origin = Vector3::from(pose.centre_m)
        - along_x * (f64::from(board.columns - 1) * sq / 2.0)
        - along_y * (f64::from(board.rows - 1) * sq / 2.0);
    let eye_x_m = match eye {
        Eye::Left => 0.0,
        Eye::Right => rig.baseline_m,
    };
    let from_eye = origin - Vector3::new(eye_x_m, 0.0, 0.0);
    let plane = normal.dot(&from_eye);
    // Squares run from one before the first inner corner to one after the
    // last; the white margin is one square more.
    let (columns, rows) = (f64::from(board.columns), f64::from(board.rows));
    let shade = |u: f64, v: f64| -> f64 {
        let ray = Vector3::new(
            (u - rig.cx_px) / rig.focal_px,
            (v - rig.cy_px) / rig.focal_px,
            1.0,
        );
        let along = normal.dot(&ray);
        if along.abs() < 1e-9 || plane / along <= 0.0 {
            return 128.0;
        }
        // Where the ray meets the board's plane, from the board's origin.
        let hit = ray * (plane / along) - from_eye;
        let (p, q) = (along_x.dot(&hit) / sq, along_y.dot(&hit) / sq);
        if p < -2.0 || q < -2.0 || p > columns + 1.0 || q > rows + 1.0 {
            128.0
        } else if p < -1.0 || q < -1.0 || p > columns || q > rows {
            255.0
        } else if (p.floor() as i64 + q.floor() as i64).rem_euclid(2) == 0 {
            20.0
        } else {
            235.0
        }
    };
    for row in 0..h {
        for col in 0..w {
            let mut sum = 0.0;
            for (du, dv) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)] {
                sum += shade(f64::from(col) + du, f64::from(row) + dv);
            }
            let value = (sum / 4.0).round() as u8;
            *image
                .at_2d_mut::<core::Vec3b>(row, col)
                .map_err(KitError::cv("drawing the chessboard"))? =
                core::Vec3b::from([value, value, value]);
        }
    }
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_board_straight_ahead_is_centred_and_shifted_by_its_disparity() {
        let rig = PinholeRig::paper();
        let board = Chessboard {
            columns: 9,
            rows: 6,
            square_m: 0.04,
        };
        let pose = BoardPose {
            centre_m: [0.0, 0.0, 1.0],
            yaw_rad: 0.0,
            pitch_rad: 0.0,
        };
        let left = render_chessboard(&rig, Eye::Left, board, pose).expect("left");
        let right = render_chessboard(&rig, Eye::Right, board, pose).expect("right");
        // The middle row's dark-light pattern: the board spans about
        // f * 0.4 m / 1 m = 250 px around the centre in the left view,
        // and sits b * f / Z px further left in the right view.
        let row = rig.cy_px as i32;
        let span = |image: &Mat| -> (i32, i32) {
            let dark: Vec<i32> = (0..rig.width_px as i32)
                .filter(|&c| image.at_2d::<core::Vec3b>(row, c).expect("px")[0] < 60)
                .collect();
            (*dark.first().expect("dark"), *dark.last().expect("dark"))
        };
        let (l0, l1) = span(&left);
        let (r0, r1) = span(&right);
        let centre_l = f64::from(l0 + l1) / 2.0;
        assert!((centre_l - rig.cx_px).abs() < 30.0, "{l0}..{l1}");
        let disparity = f64::from(l0 + l1 - r0 - r1) / 2.0;
        assert!(
            (disparity - rig.disparity_px_at(1.0)).abs() < 3.0,
            "{disparity}"
        );
    }
}
