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
//!
//! The one way back is for commands: an operator with a generic tool puts
//! the JSON view of a [`Command`] on the command key itself
//! (`zenoh put -k follow/<r>/cmd -v '{...}'`), and [`decode_command`] reads
//! either form there ([`command_from_json`] for the JSON one).

use serde::{Deserialize, Serialize};
use serde_json::{json, Map, Value};

use crate::wire::{
    self, AnyMessage, Command, CommandAction, MessageKind, RobotStatus, StereoFrame, StereoImages,
    TargetEstimate, Telemetry, WireError, WireMessage, MAGIC, SCHEMA_VERSION,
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
            "run_id": self.run_id,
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

/// Why a command payload was refused.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub enum TapError {
    /// A binary payload (it starts with the `SFLW` magic) that does not decode.
    #[error("binary command refused: {0}")]
    Wire(#[from] WireError),
    /// Neither our envelope nor a JSON object.
    #[error(
        "command payload is neither the SFLW envelope nor a JSON object (first bytes {start:02x?}, encoding {encoding:?})"
    )]
    UnknownForm {
        /// The payload's first bytes (at most 8).
        start: Vec<u8>,
        /// The zenoh encoding it came with.
        encoding: String,
    },
    /// Not valid JSON (or not UTF-8).
    #[error("command JSON does not parse: {detail}")]
    NotJson {
        /// serde_json's message, with line and column.
        detail: String,
    },
    /// Valid JSON, but not an object.
    #[error("command JSON must be an object, got {found}")]
    NotAnObject {
        /// The JSON type found (`array`, `string`, ...).
        found: &'static str,
    },
    /// The view of another message.
    #[error("command JSON has \"kind\": {found}, expected \"Command\"")]
    WrongKind {
        /// The `kind` value found, as JSON.
        found: String,
    },
    /// Written for another schema revision.
    #[error("command JSON has \"schema_version\": {found}, this build reads {COMMAND_JSON_SINCE_VERSION} to {SCHEMA_VERSION}")]
    WrongSchemaVersion {
        /// The `schema_version` value found, as JSON.
        found: String,
    },
    /// A field is missing, unknown, or of the wrong type, or the action is not one we know.
    #[error("command JSON refused: {detail} (expected {COMMAND_JSON_SHAPE})")]
    BadCommand {
        /// What is wrong.
        detail: String,
    },
}

/// The shape [`command_from_json`] accepts, for error messages and docs.
pub const COMMAND_JSON_SHAPE: &str = r#"{"kind":"Command","schema_version":2,"robot_id":"<robot>","operator":"<who>","issued_ns":<ns since epoch>,"action":"start_following"|"stop_following"|"e_stop"|"clear_e_stop"|{"enroll_target":{"person_index":<n>|null}}|{"enroll_target_in_frame":{"person_index":<n>|null,"run_id":<run id>,"frame_sequence":<seq>}}} (kind and schema_version optional)"#;

/// Oldest schema version whose command JSON [`command_from_json`] still
/// accepts: the command's fields have not changed since.
pub const COMMAND_JSON_SINCE_VERSION: u64 = 1;

/// The fields of a command's JSON view, strictly: nothing unknown, nothing missing.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CommandJson {
    robot_id: String,
    operator: String,
    issued_ns: u64,
    action: Value,
}

/// The action's JSON, strictly. `CommandAction` itself tolerates unknown
/// fields inside `enroll_target` (and must keep its serde shape for bincode),
/// so the strict twin lives here.
#[derive(Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
enum ActionJson {
    StartFollowing,
    StopFollowing,
    EnrollTarget {
        #[serde(default)]
        person_index: Option<u32>,
    },
    EStop,
    ClearEStop,
    EnrollTargetInFrame {
        #[serde(default)]
        person_index: Option<u32>,
        run_id: u64,
        frame_sequence: u64,
    },
}

impl From<ActionJson> for CommandAction {
    fn from(action: ActionJson) -> Self {
        match action {
            ActionJson::StartFollowing => CommandAction::StartFollowing,
            ActionJson::StopFollowing => CommandAction::StopFollowing,
            ActionJson::EnrollTarget { person_index } => {
                CommandAction::EnrollTarget { person_index }
            }
            ActionJson::EStop => CommandAction::EStop,
            ActionJson::ClearEStop => CommandAction::ClearEStop,
            ActionJson::EnrollTargetInFrame {
                person_index,
                run_id,
                frame_sequence,
            } => CommandAction::EnrollTargetInFrame {
                person_index,
                run_id,
                frame_sequence,
            },
        }
    }
}

fn json_type(value: &Value) -> &'static str {
    match value {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// A [`Command`] from its JSON view (the inverse of [`JsonView::json_view`]).
///
/// Strict: `robot_id`, `operator`, `issued_ns` (ns since the Unix epoch, an
/// unsigned integer) and `action` must all be there and nothing else, except
/// `kind` (must be `"Command"`) and `schema_version` (1 or this build's: a
/// command's fields have not changed since v1),
/// which may be left out. `action` is named as the view prints it:
/// `"stop_following"`, `{"enroll_target":{"person_index":2}}`, ...
pub fn command_from_json(bytes: &[u8]) -> Result<Command, TapError> {
    let value: Value = serde_json::from_slice(bytes).map_err(|e| TapError::NotJson {
        detail: e.to_string(),
    })?;
    let Value::Object(mut object) = value else {
        return Err(TapError::NotAnObject {
            found: json_type(&value),
        });
    };
    if let Some(kind) = object.remove("kind") {
        if kind != Value::String(Command::KIND.name().into()) {
            return Err(TapError::WrongKind {
                found: kind.to_string(),
            });
        }
    }
    if let Some(version) = object.remove("schema_version") {
        // A command's fields are the same in v1 and v2 (v2 added run ids to
        // frames, estimates and statuses only), so an operator's v1 script
        // keeps working.
        if !version
            .as_u64()
            .is_some_and(|v| (COMMAND_JSON_SINCE_VERSION..=u64::from(SCHEMA_VERSION)).contains(&v))
        {
            return Err(TapError::WrongSchemaVersion {
                found: version.to_string(),
            });
        }
    }
    let fields: CommandJson =
        serde_json::from_value(Value::Object(object)).map_err(|e| TapError::BadCommand {
            detail: e.to_string(),
        })?;
    let action: ActionJson =
        serde_json::from_value(fields.action).map_err(|e| TapError::BadCommand {
            detail: format!("action: {e}"),
        })?;
    Ok(Command {
        robot_id: fields.robot_id,
        operator: fields.operator,
        issued_ns: fields.issued_ns,
        action: action.into(),
    })
}

/// Which form a command payload came in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandForm {
    /// bincode in the `SFLW` envelope (our nodes, `StreamPublisher`).
    Binary,
    /// The JSON view (an operator's generic tool).
    Json,
}

/// A command payload from the command key in either form.
///
/// The form is decided by the bytes, not by `encoding` (used only in the
/// error): a payload starting with the `SFLW` magic is our envelope and
/// decodes strictly as one (a wrong kind or version is refused, never
/// retried as JSON); one whose first non-blank byte is `{` is JSON. Generic
/// tools rarely set an encoding (zenoh-cli 0.7's `put` sends `zenoh/bytes`),
/// so the encoding cannot decide.
pub fn decode_command(payload: &[u8], encoding: &str) -> Result<(Command, CommandForm), TapError> {
    if payload.starts_with(&MAGIC) {
        return Ok((wire::decode::<Command>(payload)?, CommandForm::Binary));
    }
    let first = payload.iter().find(|b| !b.is_ascii_whitespace());
    if first == Some(&b'{') {
        return Ok((command_from_json(payload)?, CommandForm::Json));
    }
    Err(TapError::UnknownForm {
        start: payload.iter().take(8).copied().collect(),
        encoding: encoding.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{CameraSettings, RangeMethod, StageTimings, TrackState};

    fn frame(images: StereoImages) -> StereoFrame {
        StereoFrame {
            robot_id: "r1".into(),
            run_id: 3,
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
            run_id: 3,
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

    fn every_command() -> Vec<Command> {
        [
            CommandAction::StartFollowing,
            CommandAction::StopFollowing,
            CommandAction::EnrollTarget { person_index: None },
            CommandAction::EnrollTarget {
                person_index: Some(3),
            },
            CommandAction::EStop,
            CommandAction::ClearEStop,
            CommandAction::EnrollTargetInFrame {
                person_index: Some(1),
                run_id: u64::MAX - 3,
                frame_sequence: 42,
            },
        ]
        .into_iter()
        .enumerate()
        .map(|(i, action)| Command {
            robot_id: "p3at-1".into(),
            operator: "alice".into(),
            issued_ns: 1_700_000_000_000_000_000 + i as u64,
            action,
        })
        .collect()
    }

    #[test]
    fn every_command_view_parses_back_to_the_command() {
        for command in every_command() {
            let text = command.json_view().to_string();
            assert_eq!(
                command_from_json(text.as_bytes()).as_ref(),
                Ok(&command),
                "{text}"
            );
            assert_eq!(
                decode_command(text.as_bytes(), "zenoh/bytes"),
                Ok((command.clone(), CommandForm::Json))
            );
            assert_eq!(
                decode_command(&wire::encode(&command), "application/x-bincode;Command/v2"),
                Ok((command, CommandForm::Binary))
            );
        }
    }

    #[test]
    fn an_operators_hand_written_command_parses_without_kind_and_version() {
        let text =
            br#"  {"robot_id":"p3at-1","operator":"bob","issued_ns":5,"action":"stop_following"}"#;
        let (command, form) = decode_command(text, "text/plain").expect("parses");
        assert_eq!(form, CommandForm::Json);
        assert_eq!(command.action, CommandAction::StopFollowing);
        assert_eq!(command.operator, "bob");
        let enrol =
            br#"{"robot_id":"r","operator":"o","issued_ns":1,"action":{"enroll_target":{}}}"#;
        assert_eq!(
            command_from_json(enrol).map(|c| c.action),
            Ok(CommandAction::EnrollTarget { person_index: None })
        );
    }

    fn refusal(text: &str) -> TapError {
        command_from_json(text.as_bytes()).expect_err(text)
    }

    #[test]
    fn missing_unknown_and_mistyped_fields_are_refused_with_their_name() {
        let cases = [
            (
                r#"{"operator":"o","issued_ns":1,"action":"e_stop"}"#,
                "robot_id",
            ),
            (
                r#"{"robot_id":"r","operator":"o","action":"e_stop"}"#,
                "issued_ns",
            ),
            (r#"{"robot_id":"r","operator":"o","issued_ns":1}"#, "action"),
            (
                r#"{"robot_id":"r","operator":"o","issued_ns":1,"action":"e_stop","speed":2}"#,
                "speed",
            ),
            (
                r#"{"robot_id":"r","operator":"o","issued_ns":-1,"action":"e_stop"}"#,
                "-1",
            ),
            (
                r#"{"robot_id":"r","operator":"o","issued_ns":1.5,"action":"e_stop"}"#,
                "1.5",
            ),
            (
                r#"{"robot_id":7,"operator":"o","issued_ns":1,"action":"e_stop"}"#,
                "7",
            ),
            (
                r#"{"robot_id":"r","operator":"o","issued_ns":1,"action":"StopFollowing"}"#,
                "StopFollowing",
            ),
            (
                r#"{"robot_id":"r","operator":"o","issued_ns":1,"action":"self_destruct"}"#,
                "self_destruct",
            ),
            (
                r#"{"robot_id":"r","operator":"o","issued_ns":1,"action":{"enroll_target":{"person":2}}}"#,
                "person",
            ),
            (
                r#"{"robot_id":"r","operator":"o","issued_ns":1,"action":{"enroll_target":{"person_index":-2}}}"#,
                "-2",
            ),
            (
                r#"{"robot_id":"r","operator":"o","issued_ns":1,"action":{"e_stop":null,"start_following":null}}"#,
                "action",
            ),
        ];
        for (text, named) in cases {
            let err = refusal(text);
            assert!(
                matches!(err, TapError::BadCommand { .. }),
                "{text}: {err:?}"
            );
            let message = err.to_string();
            assert!(
                message.contains(named),
                "{text}: {message} does not name {named}"
            );
        }
    }

    #[test]
    fn a_foreign_kind_or_version_is_refused() {
        let view = |kind: &str, version: &str| {
            format!(
                r#"{{"kind":{kind},"schema_version":{version},"robot_id":"r","operator":"o","issued_ns":1,"action":"e_stop"}}"#
            )
        };
        assert!(matches!(
            refusal(&view(r#""TargetEstimate""#, "1")),
            TapError::WrongKind { found } if found == r#""TargetEstimate""#
        ));
        assert!(matches!(
            refusal(&view("null", "1")),
            TapError::WrongKind { .. }
        ));
        assert!(matches!(
            refusal(&view(r#""Command""#, "99")),
            TapError::WrongSchemaVersion { found } if found == "99"
        ));
        assert!(matches!(
            refusal(&view(r#""Command""#, r#""1""#)),
            TapError::WrongSchemaVersion { .. }
        ));
        assert!(matches!(
            refusal(&view(r#""Command""#, "0")),
            TapError::WrongSchemaVersion { .. }
        ));
    }

    #[test]
    fn a_v1_command_json_is_still_read_since_its_fields_did_not_change() {
        for version in ["1", "2"] {
            let text = format!(
                r#"{{"kind":"Command","schema_version":{version},"robot_id":"r","operator":"o","issued_ns":1,"action":"e_stop"}}"#
            );
            let command = command_from_json(text.as_bytes()).expect(&text);
            assert_eq!(command.action, CommandAction::EStop);
        }
    }

    #[test]
    fn garbage_is_refused_not_panicked_on() {
        assert!(matches!(refusal(""), TapError::NotJson { .. }));
        assert!(matches!(refusal("{"), TapError::NotJson { .. }));
        assert!(matches!(
            refusal(r#"{"robot_id":"r"} trailing"#),
            TapError::NotJson { .. }
        ));
        assert!(matches!(
            command_from_json(&[0xFF, 0xFE, b'{']),
            Err(TapError::NotJson { .. })
        ));
        assert_eq!(
            refusal("[1,2]"),
            TapError::NotAnObject { found: "an array" }
        );
        assert_eq!(
            refusal(r#""stop""#),
            TapError::NotAnObject { found: "a string" }
        );
        assert_eq!(refusal("null"), TapError::NotAnObject { found: "null" });
        assert!(matches!(
            decode_command(b"stop please", "text/plain"),
            Err(TapError::UnknownForm { start, encoding }) if start == b"stop ple" && encoding == "text/plain"
        ));
        assert!(matches!(
            decode_command(b"", "zenoh/bytes"),
            Err(TapError::UnknownForm { .. })
        ));
        let deep = "[".repeat(100_000);
        assert!(matches!(refusal(&deep), TapError::NotJson { .. }));
    }

    #[test]
    fn a_bad_envelope_stays_a_wire_error() {
        let command = &every_command()[0];
        let mut bytes = wire::encode(command);
        bytes.truncate(bytes.len() - 1);
        assert!(matches!(
            decode_command(&bytes, "application/x-bincode;Command/v2"),
            Err(TapError::Wire(WireError::Truncated { .. }))
        ));
        let status_bytes = wire::encode(&Telemetry::default());
        assert!(matches!(
            decode_command(&status_bytes, "application/x-bincode;Telemetry/v2"),
            Err(TapError::Wire(WireError::WrongKind { .. }))
        ));
        // The magic alone decides: an envelope never falls back to JSON.
        let mut envelope_then_json = MAGIC.to_vec();
        envelope_then_json.extend_from_slice(br#"{"robot_id":"r"}"#);
        assert!(matches!(
            decode_command(&envelope_then_json, "application/json"),
            Err(TapError::Wire(_))
        ));
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..256)) {
            let _ = decode_command(&bytes, "zenoh/bytes");
            let _ = command_from_json(&bytes);
        }
    }
}

#[cfg(test)]
mod enrol_in_frame_compat {
    use super::*;

    fn command(action: CommandAction) -> Command {
        Command {
            robot_id: "r1".into(),
            operator: "op".into(),
            issued_ns: 5,
            action,
        }
    }

    /// Commands as builds before `EnrollTargetInFrame` encoded them (bytes
    /// pinned): they still decode to the same command, and encode the same.
    #[test]
    fn commands_of_older_builds_still_decode() {
        let old: [(&[u8], CommandAction); 2] = [
            (
                &[83, 70, 76, 87, 2, 0, 4, 2, 114, 49, 2, 111, 112, 5, 2, 1, 2],
                CommandAction::EnrollTarget {
                    person_index: Some(2),
                },
            ),
            (
                &[83, 70, 76, 87, 2, 0, 4, 2, 114, 49, 2, 111, 112, 5, 4],
                CommandAction::ClearEStop,
            ),
        ];
        for (bytes, action) in old {
            let expected = command(action);
            assert_eq!(
                wire::decode::<Command>(bytes).ok().as_ref(),
                Some(&expected)
            );
            assert_eq!(wire::encode(&expected), bytes);
        }
        let json = br#"{"robot_id":"r1","operator":"op","issued_ns":5,"action":{"enroll_target":{"person_index":2}}}"#;
        assert_eq!(
            command_from_json(json),
            Ok(command(CommandAction::EnrollTarget {
                person_index: Some(2)
            }))
        );
    }

    #[test]
    fn a_command_naming_its_frame_round_trips_in_both_forms() {
        let expected = command(CommandAction::EnrollTargetInFrame {
            person_index: Some(1),
            run_id: 0xDEAD_BEEF_0123_4567,
            frame_sequence: 42,
        });
        let bytes = wire::encode(&expected);
        // The variant after the five older ones.
        assert_eq!(bytes[14], 5);
        assert_eq!(
            wire::decode::<Command>(&bytes).ok().as_ref(),
            Some(&expected)
        );
        let json = br#"{"robot_id":"r1","operator":"op","issued_ns":5,"action":{"enroll_target_in_frame":{"person_index":1,"run_id":16045690981116495207,"frame_sequence":42}}}"#;
        assert_eq!(command_from_json(json).as_ref(), Ok(&expected));
        assert_eq!(
            expected.json_view()["action"]["enroll_target_in_frame"]["run_id"],
            0xDEAD_BEEF_0123_4567_u64
        );
        // Without the frame's identity it is refused, not guessed.
        let missing = br#"{"robot_id":"r1","operator":"op","issued_ns":5,"action":{"enroll_target_in_frame":{"person_index":1,"frame_sequence":42}}}"#;
        assert!(command_from_json(missing).is_err());
    }
}
