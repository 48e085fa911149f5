//! `sf-record`: records zenoh keys to an MCAP file that opens in Foxglove.
//!
//! Our binary messages are written as JSON (message encoding `json`) with a
//! JSON schema named `sf.<Kind>` derived from the first message's view
//! (`sf_shared::tap`). The JPEGs of a stereo frame additionally go to
//! `<key>/left` and `<key>/right` as `foxglove.CompressedImage`, and
//! `image/jpeg` samples (the server's preview) to their key, so Foxglove's
//! image panel shows them. The `json/` mirror keys are skipped (they repeat
//! the binary streams); other foreign payloads are counted and skipped.
//! Log time is the receive time, publish time the capture time where the
//! message has one. Chunks are uncompressed (JPEG does not compress).
//!
//! ```text
//! sf-record -e tcp/ROBOT:7447 -k 'follow/**' -o run.mcap [--count N] [--seconds S]
//! ```

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context as _};
use base64::Engine as _;
use clap::Parser;
use serde_json::{json, Value};
use sf_shared::config::ZenohSettings;
use sf_shared::keys::JSON_CHUNK;
use sf_shared::wire::{AnyMessage, StereoFrame, StereoImages, BINCODE_MIME};

#[derive(Debug, Parser)]
#[command(
    name = "sf-record",
    about = "Record stereo-follow keys to an MCAP file (Foxglove)"
)]
struct Args {
    /// Key expressions to record (repeatable).
    #[arg(short = 'k', long = "key", default_value = "follow/**")]
    keys: Vec<String>,
    /// Output file.
    #[arg(short = 'o', long)]
    output: PathBuf,
    /// Endpoint to connect to (repeatable).
    #[arg(short = 'e', long = "connect")]
    connect: Vec<String>,
    /// Endpoint to listen on (repeatable).
    #[arg(short = 'l', long = "listen")]
    listen: Vec<String>,
    /// zenoh JSON5 config file.
    #[arg(short = 'c', long = "config")]
    config: Option<PathBuf>,
    /// Stop after recording this many samples.
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    seconds: Option<f64>,
}

/// JSON schema of `foxglove.CompressedImage` (https://docs.foxglove.dev/docs/visualization/message-schemas/compressed-image).
fn compressed_image_schema() -> Value {
    json!({
        "title": "foxglove.CompressedImage",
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
fn schema_from_view(name: &str, view: &Value) -> Value {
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
                Value::Null => json!({}),
            };
            (field.clone(), kind)
        })
        .collect();
    json!({ "title": name, "type": "object", "properties": properties })
}

struct Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
}

impl<W: Write + Seek> Recorder<W> {
    fn channel(&mut self, topic: &str, schema_name: &str, schema: &Value) -> anyhow::Result<u16> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema_id = match self.schemas.get(schema_name) {
            Some(id) => *id,
            None => {
                let id = self.writer.add_schema(
                    schema_name,
                    "jsonschema",
                    schema.to_string().as_bytes(),
                )?;
                self.schemas.insert(schema_name.to_string(), id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &Default::default())?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    fn write(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: impl FnOnce() -> Value,
        message: &Value,
        log_ns: u64,
        publish_ns: u64,
    ) -> anyhow::Result<()> {
        let channel_id = if let Some(id) = self.channels.get(topic) {
            *id
        } else {
            self.channel(topic, schema_name, &schema())?
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: log_ns,
                publish_time: publish_ns,
            },
            message.to_string().as_bytes(),
        )?;
        Ok(())
    }

    fn image(
        &mut self,
        topic: &str,
        frame_id: &str,
        jpeg: &[u8],
        stamp_ns: u64,
        log_ns: u64,
    ) -> anyhow::Result<()> {
        let message = json!({
            "timestamp": { "sec": stamp_ns / 1_000_000_000, "nsec": stamp_ns % 1_000_000_000 },
            "frame_id": frame_id,
            "data": base64::engine::general_purpose::STANDARD.encode(jpeg),
            "format": "jpeg",
        });
        self.write(
            topic,
            "foxglove.CompressedImage",
            compressed_image_schema,
            &message,
            log_ns,
            stamp_ns,
        )
    }

    fn frame(&mut self, key: &str, frame: &StereoFrame, log_ns: u64) -> anyhow::Result<()> {
        let (left, right) = match &frame.images {
            StereoImages::Pair {
                left_jpeg,
                right_jpeg,
            } => (Some(left_jpeg), Some(right_jpeg)),
            StereoImages::Left(jpeg) => (Some(jpeg), None),
            StereoImages::Right(jpeg) => (None, Some(jpeg)),
        };
        if let Some(jpeg) = left {
            self.image(
                &format!("{key}/left"),
                "left",
                jpeg,
                frame.left_capture_ns,
                log_ns,
            )?;
        }
        if let Some(jpeg) = right {
            self.image(
                &format!("{key}/right"),
                "right",
                jpeg,
                frame.right_capture_ns,
                log_ns,
            )?;
        }
        Ok(())
    }
}

/// Capture (or issue) time of a message, for the MCAP publish time.
fn stamp_of(message: &AnyMessage) -> Option<u64> {
    Some(match message {
        AnyMessage::StereoFrame(m) => m.capture_ns(),
        AnyMessage::TargetEstimate(m) => m.capture_ns,
        AnyMessage::RobotStatus(m) => m.stamp_ns,
        AnyMessage::Command(m) => m.issued_ns,
        AnyMessage::Telemetry(m) => m.stamp_ns,
    })
}

fn is_mirror(key: &str) -> bool {
    key.split('/').nth(2) == Some(JSON_CHUNK)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let settings = ZenohSettings {
        config_file: args.config.clone(),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        ..ZenohSettings::default()
    };
    let file = File::create(&args.output)
        .with_context(|| format!("creating {}", args.output.display()))?;
    let writer = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .create(BufWriter::new(file))
        .context("starting the MCAP file")?;
    let mut recorder = Recorder {
        writer,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        sequence: 0,
    };

    let session = sf_shared::session::open(&settings).await?;
    let (tx, rx) = flume_like_channel();
    let mut subscribers = Vec::new();
    for key in &args.keys {
        let tx = tx.clone();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                // Full queue: drop rather than stall zenoh's receive thread.
                let _ = tx.try_send(sample);
            })
            .await
            .map_err(|e| anyhow!("{e}"))
            .with_context(|| format!("subscribing to {key}"))?;
        subscribers.push(subscriber);
    }
    drop(tx);
    eprintln!(
        "sf-record: recording {:?} to {}",
        args.keys,
        args.output.display()
    );

    let deadline = args
        .seconds
        .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let mut recorded = 0u64;
    let mut skipped = 0u64;
    let mut rx = rx;
    loop {
        if args.count.is_some_and(|n| recorded >= n) {
            break;
        }
        let wait = deadline.map_or(Duration::from_secs(3600), |d| {
            d.saturating_duration_since(Instant::now())
        });
        let sample = tokio::select! {
            sample = rx.recv() => match sample { Some(s) => s, None => break },
            () = tokio::time::sleep(wait) => break,
            _ = tokio::signal::ctrl_c() => break,
        };
        let key = sample.key_expr().as_str().to_string();
        let encoding = sample.encoding().to_string();
        let payload = sample.payload().to_bytes();
        let log_ns = sf_shared::unix_time_ns();
        if is_mirror(&key) {
            continue;
        }
        if encoding.starts_with(BINCODE_MIME) {
            match AnyMessage::decode(&payload) {
                Ok(message) => {
                    let view = sf_shared::tap::json_view(&message);
                    let kind = view["kind"].as_str().unwrap_or("Unknown").to_string();
                    let schema_name = format!("sf.{kind}");
                    let publish_ns = stamp_of(&message).unwrap_or(log_ns);
                    recorder.write(
                        &key,
                        &schema_name,
                        || schema_from_view(&schema_name, &view),
                        &view,
                        log_ns,
                        publish_ns,
                    )?;
                    if let AnyMessage::StereoFrame(frame) = &message {
                        recorder.frame(&key, frame, log_ns)?;
                    }
                    recorded += 1;
                }
                Err(err) => {
                    eprintln!("sf-record: {key}: {err}, skipped");
                    skipped += 1;
                }
            }
        } else if encoding.starts_with("image/jpeg") {
            recorder.image(&key, &key, &payload, log_ns, log_ns)?;
            recorded += 1;
        } else {
            skipped += 1;
        }
    }
    drop(subscribers);
    recorder
        .writer
        .finish()
        .context("finishing the MCAP file")?;
    eprintln!(
        "sf-record: {recorded} samples recorded, {skipped} skipped, {} channels",
        recorder.channels.len()
    );
    session.close().await.map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// A bounded queue from zenoh's callback thread to the writer (512 samples).
fn flume_like_channel() -> (
    tokio::sync::mpsc::Sender<zenoh::sample::Sample>,
    tokio::sync::mpsc::Receiver<zenoh::sample::Sample>,
) {
    tokio::sync::mpsc::channel(512)
}
