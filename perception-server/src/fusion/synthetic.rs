//! The test kit's synthetic people ([`StandingPerson`]) as this crate's
//! detections, and the detector faults the fusion tests inject.

use sf_shared::geometry::PinholeRig;
pub use sf_test_kit::skeleton::StandingPerson;
use sf_test_kit::skeleton::{ImageKeypoint, COCO18_PARTS};

use super::CocoPart;
use crate::pose::{Keypoint, Person};

/// A synthetic person as the pose detector of each view would report it.
pub trait Detected {
    /// The person as the left camera's detector would report it.
    fn left(&self, rig: &PinholeRig) -> Person;
    /// The person as the right camera's detector would report it.
    fn right(&self, rig: &PinholeRig) -> Person;
}

impl Detected for StandingPerson {
    fn left(&self, rig: &PinholeRig) -> Person {
        person(self.left_keypoints(rig))
    }

    fn right(&self, rig: &PinholeRig) -> Person {
        person(self.right_keypoints(rig))
    }
}

fn person(keypoints: [ImageKeypoint; COCO18_PARTS]) -> Person {
    Person {
        keypoints: keypoints
            .iter()
            .map(|k| {
                Some(Keypoint {
                    x: k.x_px,
                    y: k.y_px,
                    score: k.score,
                })
            })
            .collect(),
        score: 10.0,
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
