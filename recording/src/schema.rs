//! Schemas and names of the recording's channels (pure).

use serde_json::{json, Value};
use sf_shared::keys::JSON_CHUNK;
use sf_shared::wire::AnyMessage;

/// Foxglove's image schema name.
pub const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";
/// Schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Media type of a template attachment.
pub const TEMPLATE_MEDIA_TYPE: &str = "application/json";

/// The schema name of one of our messages: `sf.<Kind>`.
pub fn message_schema_name(kind: &str) -> String {
    format!("sf.{kind}")
}

/// JSON schema of `foxglove.CompressedImage`
/// (<https://docs.foxglove.dev/docs/visualization/message-schemas/compressed-image>).
pub fn compressed_image_schema() -> Value {
    json!({
        "title": COMPRESSED_IMAGE,
        "description": "A compressed image",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": { "type": "integer", "minimum": 0 },
                    "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
                }
            },
            "frame_id": { "type": "string" },
            "data": { "type": "string", "contentEncoding": "base64" },
            "format": { "type": "string" }
        }
    })
}

/// A JSON schema listing the top-level fields of `view` with their JSON types.
pub fn schema_from_view(name: &str, view: &Value) -> Value {
    let properties: serde_json::Map<String, Value> = view
        .as_object()
        .into_iter()
        .flatten()
        .map(|(field, value)| {
            let kind = match value {
                Value::Bool(_) => json!({ "type": "boolean" }),
                Value::Number(n) if n.is_f64() => json!({ "type": "number" }),
                Value::Number(_) => json!({ "type": "integer" }),
                Value::String(_) => json!({ "type": "string" }),
                Value::Array(_) => json!({ "type": "array" }),
                Value::Object(_) => json!({ "type": "object" }),
                // A NaN in the first message: any type.
                Value::Null => json!({}),
            };
            (field.clone(), kind)
        })
        .collect();
    json!({ "title": name, "type": "object", "properties": properties })
}

/// Capture (or issue) time of a message: the MCAP publish time.
pub fn stamp_of(message: &AnyMessage) -> u64 {
    match message {
        AnyMessage::StereoFrame(m) => m.capture_ns(),
        AnyMessage::TargetEstimate(m) => m.capture_ns,
        AnyMessage::RobotStatus(m) => m.stamp_ns,
        AnyMessage::Command(m) => m.issued_ns,
        AnyMessage::Telemetry(m) => m.stamp_ns,
    }
}

/// Whether `key` is a JSON mirror (`follow/<r>/json/...`), which is never recorded.
pub fn is_mirror(key: &str) -> bool {
    key.split('/').nth(2) == Some(JSON_CHUNK)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirrors_are_recognised_by_their_third_chunk() {
        assert!(is_mirror("follow/r1/json/target"));
        assert!(is_mirror("follow/r1/json/telemetry/perception-server"));
        assert!(!is_mirror("follow/r1/target"));
        assert!(!is_mirror("follow/json"));
    }

    #[test]
    fn schemas_name_the_json_types_of_the_first_view() {
        let schema = schema_from_view("sf.X", &json!({"a": 1, "b": 1.5, "c": null, "d": "s"}));
        assert_eq!(schema["title"], "sf.X");
        assert_eq!(schema["properties"]["a"]["type"], "integer");
        assert_eq!(schema["properties"]["b"]["type"], "number");
        assert_eq!(schema["properties"]["c"], json!({}));
        assert_eq!(schema["properties"]["d"]["type"], "string");
    }
}
