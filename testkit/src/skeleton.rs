//! Synthetic people at known 3-D positions, projected into both views.
//!
//! Tests of fusion and tracking need detections whose true range and bearing
//! are known exactly. [`StandingPerson`] is a COCO-18 skeleton of an upright
//! adult seen from behind (the follow view: their right side on the image's
//! right), placed in the rig's left-camera frame and projected with the
//! pinhole model. The keypoints are plain numbers in COCO-18 order, so this
//! crate does not depend on the pose decoder's types; the perception server's
//! tests turn them into its detections. Real-image accuracy is measured
//! separately, on composited photographs.

use sf_shared::geometry::PinholeRig;

/// Number of parts in the COCO-18 layout.
pub const COCO18_PARTS: usize = 18;

/// Height above the floor and offset to the person's right, metres, of each
/// COCO-18 part of a 1.75 m adult standing upright, in keypoint order.
const BODY_M: [(f64, f64); COCO18_PARTS] = [
    (1.62, 0.0),    // nose
    (1.46, 0.0),    // neck
    (1.43, 0.19),   // right shoulder
    (1.13, 0.24),   // right elbow
    (0.86, 0.26),   // right wrist
    (1.43, -0.19),  // left shoulder
    (1.13, -0.24),  // left elbow
    (0.86, -0.26),  // left wrist
    (0.94, 0.10),   // right hip
    (0.52, 0.10),   // right knee
    (0.09, 0.10),   // right ankle
    (0.94, -0.10),  // left hip
    (0.52, -0.10),  // left knee
    (0.09, -0.10),  // left ankle
    (1.66, 0.035),  // right eye
    (1.66, -0.035), // left eye
    (1.64, 0.075),  // right ear
    (1.64, -0.075), // left ear
];

/// One projected keypoint: continuous image coordinates and the heatmap
/// score a detector would give it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageKeypoint {
    /// Column, pixels.
    pub x_px: f32,
    /// Row, pixels.
    pub y_px: f32,
    /// Heatmap score.
    pub score: f32,
}

/// An upright person seen from behind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StandingPerson {
    /// Lateral position of the body's centre line in the left-camera frame,
    /// metres, positive to the right.
    pub x_m: f64,
    /// Distance along the optical axis, metres.
    pub z_m: f64,
    /// Camera height above the floor, metres.
    pub camera_height_m: f64,
    /// Size relative to the 1.75 m model.
    pub scale: f64,
    /// Heatmap score given to every keypoint.
    pub score: f32,
}

impl StandingPerson {
    /// A person `z_m` ahead, centred between the cameras, seen by a rig
    /// 0.9 m above the floor.
    pub fn ahead(rig: &PinholeRig, z_m: f64) -> Self {
        Self {
            x_m: rig.baseline_m / 2.0,
            z_m,
            camera_height_m: 0.9,
            scale: 1.0,
            score: 0.8,
        }
    }

    /// The same person moved to a bearing (radians, positive left) from the
    /// rig's midpoint.
    pub fn at_bearing(rig: &PinholeRig, z_m: f64, bearing_rad: f64) -> Self {
        Self {
            x_m: rig.baseline_m / 2.0 - z_m * bearing_rad.tan(),
            ..Self::ahead(rig, z_m)
        }
    }

    /// Bearing of the body's centre line from the rig's midpoint, radians.
    pub fn bearing_rad(&self, rig: &PinholeRig) -> f64 {
        -((self.x_m - rig.baseline_m / 2.0) / self.z_m).atan()
    }

    /// The COCO-18 keypoints in the left view.
    pub fn left_keypoints(&self, rig: &PinholeRig) -> [ImageKeypoint; COCO18_PARTS] {
        self.project(rig, false)
    }

    /// The COCO-18 keypoints in the right view.
    pub fn right_keypoints(&self, rig: &PinholeRig) -> [ImageKeypoint; COCO18_PARTS] {
        self.project(rig, true)
    }

    fn project(&self, rig: &PinholeRig, right: bool) -> [ImageKeypoint; COCO18_PARTS] {
        BODY_M.map(|(height_m, right_m)| {
            let x = self.x_m + right_m * self.scale;
            let y = self.camera_height_m - height_m * self.scale;
            let (u, v) = if right {
                rig.project_right(x, y, self.z_m)
            } else {
                rig.project_left(x, y, self.z_m)
            };
            ImageKeypoint {
                x_px: u as f32,
                y_px: v as f32,
                score: self.score,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_views_differ_by_the_disparity_of_the_persons_range() {
        let rig = PinholeRig::paper();
        let person = StandingPerson::at_bearing(&rig, 2.5, 0.1);
        let expected_px = rig.disparity_px_at(2.5);
        for (left, right) in person
            .left_keypoints(&rig)
            .iter()
            .zip(person.right_keypoints(&rig).iter())
        {
            assert!(((left.x_px - right.x_px) as f64 - expected_px).abs() < 1e-3);
            assert_eq!(left.y_px, right.y_px);
        }
        assert!((person.bearing_rad(&rig) - 0.1).abs() < 1e-9);
    }

    #[test]
    fn the_neck_is_above_the_hips_and_the_right_shoulder_on_the_right() {
        let rig = PinholeRig::paper();
        let keypoints = StandingPerson::ahead(&rig, 3.0).left_keypoints(&rig);
        let (neck, right_hip) = (keypoints[1], keypoints[8]);
        let (right_shoulder, left_shoulder) = (keypoints[2], keypoints[5]);
        assert!(neck.y_px < right_hip.y_px);
        assert!(right_shoulder.x_px > left_shoulder.x_px);
    }
}
