//! The people of one processed frame, for operator consoles and viewers.
//!
//! `perception-server run` publishes one [`PeopleFrame`] per processed frame
//! on `follow/<robot>/people` ([`crate::keys::RobotKeys::people`]) as
//! `application/json`: every person detected in the left view (box,
//! keypoints, similarity to the template), which one is the target, and the
//! template's colour. It is JSON on the stream key itself (no bincode, no
//! mirror) because only viewers read it, every generic tool can, and it is a
//! few kB at most at the server's frame rate. The numbering is the one
//! `CommandAction::EnrollTarget { person_index }` takes, and `run_id` with
//! `frame_sequence` name the frame for `CommandAction::EnrollTargetInFrame`.

use serde::{Deserialize, Serialize};

/// Largest payload [`decode`] accepts (a frame with [`MAX_PEOPLE`] people is
/// well under it).
pub const MAX_PEOPLE_BYTES: usize = 256 * 1024;

/// Most people a frame may list; more are refused by [`decode`].
pub const MAX_PEOPLE: usize = 64;

/// One detected person of the left view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersonView {
    /// Index in the frame, as `EnrollTarget { person_index }` numbers people.
    pub index: u32,
    /// `[x, y, w, h]` around the found keypoints, left-image pixels.
    pub bbox_px: [f32; 4],
    /// One entry per body part (COCO-18 order): `[x_px, y_px, score]`, or
    /// `null` where the part was not found.
    pub keypoints: Vec<Option<[f32; 3]>>,
    /// Similarity to the robot's template (0..1), `null` without a template
    /// or where the person could not be described.
    pub similarity: Option<f64>,
}

/// The people of one processed frame of one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PeopleFrame {
    /// Robot the frame came from.
    pub robot_id: String,
    /// Run id of the [`crate::wire::StereoFrame`] the people were found in
    /// (with `frame_sequence` it names the frame for
    /// `CommandAction::EnrollTargetInFrame`); 0 from builds before it.
    #[serde(default)]
    pub run_id: u64,
    /// Sequence of the [`crate::wire::StereoFrame`] the people were found in.
    pub frame_sequence: u64,
    /// Its capture time, ns since the Unix epoch (robot clock).
    pub capture_ns: u64,
    /// Left image size, pixels.
    pub image_width_px: u32,
    /// Left image height, pixels.
    pub image_height_px: u32,
    /// The people, numbered from 0.
    pub people: Vec<PersonView>,
    /// Which of them the tracker took as the target.
    pub target_index: Option<u32>,
    /// Pairs of keypoint indices to draw as limbs.
    pub limbs: Vec<[u8; 2]>,
    /// Dominant colour of the template's torso histogram, `[r, g, b]`;
    /// `null` when no template is enrolled.
    pub template_rgb: Option<[u8; 3]>,
}

/// Why a payload on the people key was refused.
#[derive(Debug, thiserror::Error)]
pub enum PeopleError {
    /// Larger than [`MAX_PEOPLE_BYTES`].
    #[error("people payload of {len} bytes is over the {MAX_PEOPLE_BYTES}-byte limit")]
    TooLarge {
        /// Bytes received.
        len: usize,
    },
    /// Not the JSON of a [`PeopleFrame`].
    #[error("people payload is not a PeopleFrame: {0}")]
    Malformed(#[from] serde_json::Error),
    /// More than [`MAX_PEOPLE`] people.
    #[error("people payload lists {count} people, more than {MAX_PEOPLE}")]
    TooManyPeople {
        /// People listed.
        count: usize,
    },
}

/// Encodes a frame as the JSON published on the people key.
pub fn encode(frame: &PeopleFrame) -> Vec<u8> {
    // Plain data with finite-or-null floats: serde_json cannot fail here;
    // an empty payload would be refused by every reader.
    serde_json::to_vec(frame).unwrap_or_default()
}

/// Decodes a payload from the people key, bounded in size before parsing.
pub fn decode(bytes: &[u8]) -> Result<PeopleFrame, PeopleError> {
    if bytes.len() > MAX_PEOPLE_BYTES {
        return Err(PeopleError::TooLarge { len: bytes.len() });
    }
    let frame: PeopleFrame = serde_json::from_slice(bytes)?;
    if frame.people.len() > MAX_PEOPLE {
        return Err(PeopleError::TooManyPeople {
            count: frame.people.len(),
        });
    }
    Ok(frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> PeopleFrame {
        PeopleFrame {
            robot_id: "r1".into(),
            run_id: 7,
            frame_sequence: 7,
            capture_ns: 1_000,
            image_width_px: 640,
            image_height_px: 480,
            people: vec![PersonView {
                index: 0,
                bbox_px: [10.0, 20.0, 30.0, 90.0],
                keypoints: vec![Some([12.0, 22.0, 0.9]), None],
                similarity: Some(0.8),
            }],
            target_index: Some(0),
            limbs: vec![[0, 1]],
            template_rgb: Some([200, 180, 150]),
        }
    }

    #[test]
    fn frames_round_trip_through_json() {
        let bytes = encode(&frame());
        assert_eq!(decode(&bytes).unwrap(), frame());
        let text = String::from_utf8(bytes).unwrap();
        assert!(text.contains("\"target_index\":0"), "{text}");
    }

    #[test]
    fn oversized_and_foreign_payloads_are_refused() {
        let big = vec![b' '; MAX_PEOPLE_BYTES + 1];
        assert!(matches!(decode(&big), Err(PeopleError::TooLarge { .. })));
        assert!(matches!(
            decode(b"{\"robot_id\":1}"),
            Err(PeopleError::Malformed(_))
        ));
        let mut crowd = frame();
        crowd.people = vec![crowd.people[0].clone(); MAX_PEOPLE + 1];
        assert!(matches!(
            decode(&encode(&crowd)),
            Err(PeopleError::TooManyPeople { .. })
        ));
    }
}
