//! JSON views of the wire messages, for taps nobody here wrote.
//!
//! Our streams are bincode inside the `SFLW` envelope, which generic zenoh
//! tools cannot read. So every publisher also puts a JSON view of each
//! message, with the encoding `application/json`, on the stream's mirror key
//! ([`crate::keys::json_mirror`]: `follow/<robot>/json/<stream>`). The
//! zenohd REST plugin embeds `application/json` payloads as JSON and
//! zenoh-cli prints them with `--decoder json`.
//!
//! A view is a flat JSON object: `kind` and `schema_version` first, then the
//! message's own fields under their Rust names. A [`StereoFrame`] is
//! summarised (sequence, capture times, skew, camera settings, JPEG sizes):
//! the images stay on the binary stream, so a mirror line is a few hundred
//! bytes however large the frames are. Non-finite floats become `null`
//! (JSON has no NaN).

use serde::Serialize;
use serde_json::{json, Map, Value};

use crate::wire::{
    AnyMessage, Command, MessageKind, RobotStatus, StereoFrame, StereoImages, TargetEstimate,
    Telemetry, WireMessage, SCHEMA_VERSION,
};

/// A message that has a JSON view.
pub trait JsonView: WireMessage {
    /// The view: a JSON object with `kind`, `schema_version` and the fields.
    fn json_view(&self) -> Value;
}

/// The JSON view of any message.
pub fn json_view(message: &AnyMessage) -> Value {
    match message {
        AnyMessage::StereoFrame(m) => m.json_view(),
        AnyMessage::TargetEstimate(m) => m.json_view(),
        AnyMessage::RobotStatus(m) => m.json_view(),
        AnyMessage::Command(m) => m.json_view(),
        AnyMessage::Telemetry(m) => m.json_view(),
    }
}

/// The view's header fields, in the order they print.
fn header(kind: MessageKind) -> Map<String, Value> {
    let mut object = Map::new();
    object.insert("kind".into(), Value::String(kind.name().into()));
    object.insert("schema_version".into(), Value::from(SCHEMA_VERSION));
    object
}

/// Header plus every field of a plain struct message.
fn flat_view<M: Serialize>(kind: MessageKind, message: &M) -> Value {
    let mut object = header(kind);
    // serde_json turns non-finite floats into null instead of failing; a
    // serialisation error of plain data is impossible, keep the header then.
    if let Ok(Value::Object(fields)) = serde_json::to_value(message) {
        object.extend(fields);
    }
    Value::Object(object)
}

impl JsonView for StereoFrame {
    fn json_view(&self) -> Value {
        let (images, left, right) = match &self.images {
            StereoImages::Pair {
                left_jpeg,
                right_jpeg,
            } => ("pair", Some(left_jpeg.len()), Some(right_jpeg.len())),
            StereoImages::Left(jpeg) => ("left", Some(jpeg.len()), None),
            StereoImages::Right(jpeg) => ("right", None, Some(jpeg.len())),
        };
        let mut object = header(MessageKind::StereoFrame);
        let fields = json!({
            "robot_id": self.robot_id,
            "sequence": self.sequence,
            "left_capture_ns": self.left_capture_ns,
            "right_capture_ns": self.right_capture_ns,
            "capture_skew_ns": self.capture_skew_ns(),
            "camera": self.camera,
            "images": images,
            "left_jpeg_bytes": left,
            "right_jpeg_bytes": right,
            "jpeg_bytes": self.images.jpeg_bytes(),
        });
        if let Value::Object(fields) = fields {
            object.extend(fields);
        }
        Value::Object(object)
    }
}

impl JsonView for TargetEstimate {
    fn json_view(&self) -> Value {
        flat_view(Self::KIND, self)
    }
}

impl JsonView for RobotStatus {
    fn json_view(&self) -> Value {
        flat_view(Self::KIND, self)
    }
}

impl JsonView for Command {
    fn json_view(&self) -> Value {
        flat_view(Self::KIND, self)
    }
}

impl JsonView for Telemetry {
    fn json_view(&self) -> Value {
        flat_view(Self::KIND, self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{CameraSettings, CommandAction, RangeMethod, StageTimings, TrackState};

    fn frame(images: StereoImages) -> StereoFrame {
        StereoFrame {
            robot_id: "r1".into(),
            sequence: 7,
            left_capture_ns: 1_000,
            right_capture_ns: 1_400,
            camera: CameraSettings {
                width_px: 640,
                height_px: 480,
                frame_rate_hz: 15.0,
                jpeg_quality: 80,
                exposure: None,
            },
            images,
        }
    }

    #[test]
    fn a_frame_view_has_sizes_and_times_but_no_image_bytes() {
        let view = frame(StereoImages::Pair {
            left_jpeg: vec![0xAB; 30_000],
            right_jpeg: vec![0xCD; 29_000],
        })
        .json_view();
        assert_eq!(view["kind"], "StereoFrame");
        assert_eq!(view["schema_version"], SCHEMA_VERSION);
        assert_eq!(view["sequence"], 7);
        assert_eq!(view["capture_skew_ns"], 400);
        assert_eq!(view["left_jpeg_bytes"], 30_000);
        assert_eq!(view["right_jpeg_bytes"], 29_000);
        assert_eq!(view["jpeg_bytes"], 59_000);
        assert_eq!(view["images"], "pair");
        assert_eq!(view["camera"]["width_px"], 640);
        let text = view.to_string();
        assert!(text.len() < 600, "view is {} bytes: {text}", text.len());
    }

    #[test]
    fn a_half_frame_view_names_the_missing_side_null() {
        let view = frame(StereoImages::Right(vec![1, 2, 3])).json_view();
        assert_eq!(view["images"], "right");
        assert_eq!(view["left_jpeg_bytes"], Value::Null);
        assert_eq!(view["right_jpeg_bytes"], 3);
    }

    #[test]
    fn an_estimate_view_is_flat_and_nan_becomes_null() {
        let estimate = TargetEstimate {
            robot_id: "r1".into(),
            frame_sequence: 9,
            capture_ns: 5,
            state: TrackState::Tracking,
            range_m: 2.5,
            bearing_rad: f64::NAN,
            sigma_range_m: 0.1,
            sigma_bearing_rad: 0.01,
            similarity: 0.8,
            ambiguous: false,
            range_method: RangeMethod::Centre,
            timings: StageTimings::default(),
        };
        let view = json_view(&AnyMessage::TargetEstimate(estimate));
        assert_eq!(view["kind"], "TargetEstimate");
        assert_eq!(view["range_m"], 2.5);
        assert_eq!(view["state"], "tracking");
        assert_eq!(view["bearing_rad"], Value::Null);
        assert_eq!(view["timings"]["total_ms"], 0.0);
    }

    #[test]
    fn a_command_view_shows_the_action() {
        let view = Command {
            robot_id: "r1".into(),
            operator: "alice".into(),
            issued_ns: 1,
            action: CommandAction::EnrollTarget {
                person_index: Some(2),
            },
        }
        .json_view();
        assert_eq!(view["kind"], "Command");
        assert_eq!(view["action"]["enroll_target"]["person_index"], 2);
    }
}
