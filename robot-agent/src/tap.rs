//! `robot-agent tap`: a zenoh tap that understands our binary messages.
//!
//! It subscribes to a key expression and prints one JSON line per sample:
//! the key, encoding, size and, for our envelopes, the decoded message (JPEG
//! bytes shown by size only) or the typed decode error. It never stops on a
//! bad payload: a tap exists to look at bad payloads.

use serde_json::{json, Value};
use sf_shared::wire::{AnyMessage, StereoImages};

/// A JSON summary of one payload.
pub fn describe_payload(key: &str, encoding: &str, payload: &[u8]) -> Value {
    let mut line = json!({ "key": key, "encoding": encoding, "bytes": payload.len() });
    if encoding.starts_with(sf_shared::wire::BINCODE_MIME)
        || payload.starts_with(&sf_shared::wire::MAGIC)
    {
        match AnyMessage::decode(payload) {
            Ok(message) => line["message"] = message_json(&message),
            Err(err) => line["error"] = Value::String(err.to_string()),
        }
    } else if encoding.starts_with("application/json") {
        line["message"] = serde_json::from_slice(payload).unwrap_or(Value::Null);
    }
    line
}

fn message_json(message: &AnyMessage) -> Value {
    match message {
        AnyMessage::StereoFrame(frame) => {
            let (left, right) = match &frame.images {
                StereoImages::Pair {
                    left_jpeg,
                    right_jpeg,
                } => (Some(left_jpeg), Some(right_jpeg)),
                StereoImages::Left(jpeg) => (Some(jpeg), None),
                StereoImages::Right(jpeg) => (None, Some(jpeg)),
            };
            json!({
                "kind": "StereoFrame",
                "robot_id": frame.robot_id,
                "sequence": frame.sequence,
                "left_capture_ns": frame.left_capture_ns,
                "right_capture_ns": frame.right_capture_ns,
                "capture_skew_ns": frame.capture_skew_ns(),
                "camera": frame.camera,
                "left_jpeg_bytes": left.map(Vec::len),
                "right_jpeg_bytes": right.map(Vec::len),
                "left_jpeg_fnv1a": left.map(|j| format!("{:016x}", fnv1a(j))),
                "right_jpeg_fnv1a": right.map(|j| format!("{:016x}", fnv1a(j))),
            })
        }
        other => serde_json::to_value(other).unwrap_or(Value::Null),
    }
}

/// FNV-1a 64 of a byte string: a cheap fingerprint so a tap line proves that
/// an image arrived intact without printing it.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |hash, b| {
        (hash ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_reference_vectors() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn garbage_with_our_encoding_reports_the_error() {
        let line = describe_payload(
            "follow/r/stereo",
            "application/x-bincode;StereoFrame/v1",
            b"junk",
        );
        assert!(
            line["error"].as_str().unwrap().contains("truncated"),
            "{line}"
        );
    }
}
