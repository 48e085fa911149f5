//! `robot-agent tap`: a zenoh tap that understands our binary messages.
//!
//! It subscribes to a key expression and prints one JSON line per sample:
//! the key, encoding, size and, for our envelopes, the decoded message in
//! the same JSON view the `json/` mirror keys carry (`sf_shared::tap`; JPEG
//! bytes shown by size and fingerprint only) or the typed decode error. Every
//! line also carries the key's recent arrival rate and byte rate, so frame
//! rates are visible at a glance. It never stops on a bad payload: a tap
//! exists to look at bad payloads.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use sf_shared::wire::AnyMessage;

/// Arrivals older than this are forgotten when rates are computed.
pub const RATE_WINDOW: Duration = Duration::from_secs(2);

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

/// Rates of one key over the last [`RATE_WINDOW`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyRate {
    /// Samples seen on the key since the tap started.
    pub count: u64,
    /// Samples per second over the window (`None` until two have arrived).
    pub rate_hz: Option<f64>,
    /// Payload bytes per second over the window (`None` until two have arrived).
    pub bytes_per_s: Option<f64>,
}

#[derive(Debug, Default)]
struct KeyHistory {
    count: u64,
    arrivals: VecDeque<(Instant, usize)>,
}

/// Per-key arrival rates; pure, so tests drive it with made-up instants.
#[derive(Debug, Default)]
pub struct RateMeter {
    keys: BTreeMap<String, KeyHistory>,
}

impl RateMeter {
    /// No key seen yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records a sample of `bytes` on `key` at `now` and returns the key's rates.
    pub fn observe(&mut self, key: &str, bytes: usize, now: Instant) -> KeyRate {
        let history = self.keys.entry(key.to_string()).or_default();
        history.count += 1;
        history.arrivals.push_back((now, bytes));
        while history
            .arrivals
            .front()
            .is_some_and(|(t, _)| now.saturating_duration_since(*t) > RATE_WINDOW)
        {
            history.arrivals.pop_front();
        }
        let (rate_hz, bytes_per_s) = match (history.arrivals.front(), history.arrivals.len()) {
            (Some((first, _)), n) if n >= 2 => {
                let span_s = now.saturating_duration_since(*first).as_secs_f64();
                if span_s > 0.0 {
                    // n arrivals span n-1 intervals; bytes after the first arrived in that span.
                    let bytes_after_first: usize =
                        history.arrivals.iter().skip(1).map(|(_, b)| b).sum();
                    (
                        Some((n - 1) as f64 / span_s),
                        Some(bytes_after_first as f64 / span_s),
                    )
                } else {
                    (None, None)
                }
            }
            _ => (None, None),
        };
        KeyRate {
            count: history.count,
            rate_hz,
            bytes_per_s,
        }
    }
}

/// The tap's state: per-key rates.
#[derive(Debug, Default)]
pub struct Tap {
    rates: RateMeter,
}

impl Tap {
    /// A fresh tap.
    pub fn new() -> Self {
        Self::default()
    }

    /// The JSON line for a sample received at `now`: [`describe_payload`]
    /// plus the key's `count`, `rate_hz` and `kbytes_per_s`.
    pub fn line(&mut self, key: &str, encoding: &str, payload: &[u8], now: Instant) -> Value {
        let mut line = describe_payload(key, encoding, payload);
        let rate = self.rates.observe(key, payload.len(), now);
        line["count"] = Value::from(rate.count);
        line["rate_hz"] = rate.rate_hz.map_or(Value::Null, |r| json!(round3(r)));
        line["kbytes_per_s"] = rate
            .bytes_per_s
            .map_or(Value::Null, |b| json!(round3(b / 1000.0)));
        line
    }
}

/// The JSON line for a liveliness event.
pub fn liveliness_line(key: &str, alive: bool) -> Value {
    json!({ "key": key, "liveliness": if alive { "alive" } else { "dropped" } })
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

fn message_json(message: &AnyMessage) -> Value {
    let mut view = sf_shared::tap::json_view(message);
    if let AnyMessage::StereoFrame(frame) = message {
        let (left, right) = frame.images.views();
        view["left_jpeg_fnv1a"] = json!(left.map(|j| format!("{:016x}", sf_shared::fnv1a(j))));
        view["right_jpeg_fnv1a"] = json!(right.map(|j| format!("{:016x}", sf_shared::fnv1a(j))));
    }
    view
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::wire::StereoImages;

    #[test]
    fn rates_need_two_arrivals_and_count_intervals() {
        let start = sf_shared::monotonic_now();
        let mut meter = RateMeter::new();
        let first = meter.observe("k", 30_000, start);
        assert_eq!((first.count, first.rate_hz), (1, None));
        // 15 Hz for one second: 16 arrivals span 15 intervals.
        let mut rate = first;
        for i in 1..=15u64 {
            rate = meter.observe("k", 30_000, start + Duration::from_micros(i * 66_667));
        }
        assert_eq!(rate.count, 16);
        let hz = rate.rate_hz.unwrap();
        assert!((hz - 15.0).abs() < 0.01, "{hz}");
        let bps = rate.bytes_per_s.unwrap();
        assert!((bps - 450_000.0).abs() < 500.0, "{bps}");
        // Another key is counted on its own.
        assert_eq!(meter.observe("other", 1, start).count, 1);
    }

    #[test]
    fn arrivals_older_than_the_window_are_forgotten() {
        let start = sf_shared::monotonic_now();
        let mut meter = RateMeter::new();
        for i in 0..10u64 {
            meter.observe("k", 1, start + Duration::from_millis(i * 10));
        }
        // After a long silence, two arrivals 0.5 s apart: 2 Hz, not the old burst.
        meter.observe("k", 1, start + Duration::from_secs(10));
        let rate = meter.observe("k", 1, start + Duration::from_millis(10_500));
        assert!((rate.rate_hz.unwrap() - 2.0).abs() < 1e-9, "{rate:?}");
        assert_eq!(rate.count, 12);
    }

    #[test]
    fn a_tap_line_has_the_view_and_the_rates() {
        let frame = sf_shared::wire::StereoFrame {
            robot_id: "r".into(),
            run_id: 1,
            sequence: 3,
            left_capture_ns: 10,
            right_capture_ns: 30,
            camera: sf_shared::wire::CameraSettings {
                width_px: 640,
                height_px: 480,
                frame_rate_hz: 15.0,
                jpeg_quality: 80,
                exposure: None,
            },
            images: StereoImages::Left(vec![1, 2, 3]),
        };
        let payload = sf_shared::wire::encode(&frame);
        let mut tap = Tap::new();
        let now = sf_shared::monotonic_now();
        let encoding = sf_shared::wire::MessageKind::StereoFrame.encoding();
        tap.line("follow/r/stereo", &encoding, &payload, now);
        let line = tap.line(
            "follow/r/stereo",
            &encoding,
            &payload,
            now + Duration::from_millis(100),
        );
        assert_eq!(line["message"]["kind"], "StereoFrame");
        assert_eq!(line["message"]["sequence"], 3);
        assert_eq!(line["message"]["left_jpeg_bytes"], 3);
        assert_eq!(line["message"]["right_jpeg_fnv1a"], Value::Null);
        assert_eq!(line["count"], 2);
        assert_eq!(line["rate_hz"], 10.0);
        assert_eq!(line["bytes"], payload.len());
    }

    #[test]
    fn garbage_with_our_encoding_reports_the_error() {
        let line = describe_payload(
            "follow/r/stereo",
            "application/x-bincode;StereoFrame/v2",
            b"junk",
        );
        assert!(
            line["error"].as_str().unwrap().contains("truncated"),
            "{line}"
        );
    }
}
