//! Synthetic people at known 3-D positions, projected into both views.
//!
//! Tests of fusion and tracking need detections whose true range and bearing
//! are known exactly. [`StandingPerson`] is a COCO-18 skeleton of an upright
//! adult seen from behind (the follow view: their right side on the image's
//! right), placed in the rig's left-camera frame and projected with the
//! pinhole model. Real-image accuracy is measured separately, on composited
//! photographs (perception-server/tests/fusion_accuracy.rs).

use sf_shared::geometry::PinholeRig;

use super::CocoPart;
use crate::pose::{Keypoint, Person};

/// Height above the floor and offset to the person's right, metres, of each
/// COCO-18 part of a 1.75 m adult standing upright, in keypoint order.
const BODY_M: [(f64, f64); 18] = [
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

    fn project(&self, rig: &PinholeRig, right: bool) -> Person {
        let keypoints = BODY_M
            .iter()
            .map(|&(height_m, right_m)| {
                let x = self.x_m + right_m * self.scale;
                let y = self.camera_height_m - height_m * self.scale;
                let (u, v) = if right {
                    rig.project_right(x, y, self.z_m)
                } else {
                    rig.project_left(x, y, self.z_m)
                };
                Some(Keypoint {
                    x: u as f32,
                    y: v as f32,
                    score: self.score,
                })
            })
            .collect();
        Person {
            keypoints,
            score: 10.0,
        }
    }

    /// The person as the left camera's detector would report it.
    pub fn left(&self, rig: &PinholeRig) -> Person {
        self.project(rig, false)
    }

    /// The person as the right camera's detector would report it.
    pub fn right(&self, rig: &PinholeRig) -> Person {
        self.project(rig, true)
    }
}

/// Removes a part from a detection (the detector missed it).
pub fn without(mut person: Person, part: CocoPart) -> Person {
    if let Some(slot) = person.keypoints.get_mut(part.index()) {
        *slot = None;
    }
    person
}

/// Moves one part of a detection by `(du_px, dv_px)` (a misplaced keypoint).
pub fn displaced(mut person: Person, part: CocoPart, du_px: f32, dv_px: f32) -> Person {
    if let Some(Some(k)) = person.keypoints.get_mut(part.index()) {
        k.x += du_px;
        k.y += dv_px;
    }
    person
}
