//! Writing a recording (the conventions are in [`super`]).

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use base64::Engine as _;
use serde_json::{json, Value};
use sf_shared::wire::{AnyMessage, StereoFrame, StereoImages, TargetEstimate, BINCODE_MIME, MAGIC};

use super::schema::{
    compressed_image_schema, is_mirror, message_schema_name, schema_from_view, stamp_of,
    COMPRESSED_IMAGE, MESSAGE_ENCODING, SCHEMA_ENCODING, TEMPLATE_MEDIA_TYPE,
};
use super::{image_topic, template_attachment, RecordingError};

/// What [`McapWriter::record_sample`] did with a zenoh sample.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SampleOutcome {
    /// Written (a frame counts once, however many channels it went to).
    Recorded,
    /// A JSON mirror key: not recorded.
    Mirror,
    /// Not ours or not decodable: why.
    Skipped(String),
}

/// An MCAP file being written: one channel per topic, one schema per name.
pub struct McapWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
    messages: u64,
}

impl<W: Write + Seek> std::fmt::Debug for McapWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapWriter")
            .field("channels", &self.channels.len())
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl McapWriter<BufWriter<File>> {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path) -> Result<Self, RecordingError> {
        let file = File::create(path).map_err(|cause| RecordingError::Io {
            path: path.to_path_buf(),
            cause,
        })?;
        Self::new(BufWriter::new(file))
    }
}

impl<W: Write + Seek> McapWriter<W> {
    /// Starts an MCAP file on `sink`: uncompressed chunks, with a summary
    /// (Foxglove needs it to seek).
    pub fn new(sink: W) -> Result<Self, RecordingError> {
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library("stereo-follow perception-server")
            .create(sink)
            .map_err(RecordingError::mcap("starting the file"))?;
        Ok(Self {
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            messages: 0,
        })
    }

    /// Channels declared so far.
    pub fn channels(&self) -> usize {
        self.channels.len()
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    fn channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: impl FnOnce() -> Vec<u8>,
    ) -> Result<u16, RecordingError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema_id = match self.schemas.get(schema_name) {
            Some(id) => *id,
            None => {
                let id = self
                    .writer
                    .add_schema(schema_name, SCHEMA_ENCODING, &schema())
                    .map_err(RecordingError::mcap(format!("adding schema {schema_name}")))?;
                self.schemas.insert(schema_name.to_string(), id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, MESSAGE_ENCODING, &Default::default())
            .map_err(RecordingError::mcap(format!("adding channel {topic}")))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one JSON message on `topic`, declaring its channel (and the
    /// schema `schema` makes) the first time.
    pub fn write_json(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: impl FnOnce() -> Value,
        body: &[u8],
        log_ns: u64,
        publish_ns: u64,
    ) -> Result<(), RecordingError> {
        let channel_id = self.channel(topic, schema_name, || schema().to_string().into_bytes())?;
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time: log_ns,
                    publish_time: publish_ns,
                },
                body,
            )
            .map_err(RecordingError::mcap(format!("writing on {topic}")))?;
        self.messages += 1;
        Ok(())
    }

    /// Writes a JPEG as `foxglove.CompressedImage` stamped `stamp_ns`.
    pub fn write_jpeg(
        &mut self,
        topic: &str,
        frame_id: &str,
        jpeg: &[u8],
        stamp_ns: u64,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let message = json!({
            "timestamp": { "sec": stamp_ns / 1_000_000_000, "nsec": stamp_ns % 1_000_000_000 },
            "frame_id": frame_id,
            "data": base64::engine::general_purpose::STANDARD.encode(jpeg),
            "format": "jpeg",
        });
        self.write_json(
            topic,
            COMPRESSED_IMAGE,
            compressed_image_schema,
            message.to_string().as_bytes(),
            log_ns,
            stamp_ns,
        )
    }

    /// Writes one of our messages received on `key`: its JSON view, and a
    /// frame's JPEGs on the image topics.
    pub fn write_message(
        &mut self,
        key: &str,
        message: &AnyMessage,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let view = sf_shared::tap::json_view(message);
        let kind = view["kind"].as_str().unwrap_or("Unknown").to_string();
        let schema_name = message_schema_name(&kind);
        self.write_json(
            key,
            &schema_name,
            || schema_from_view(&schema_name, &view),
            view.to_string().as_bytes(),
            log_ns,
            stamp_of(message),
        )?;
        if let AnyMessage::StereoFrame(frame) = message {
            self.write_frame_images(key, frame, log_ns)?;
        }
        Ok(())
    }

    fn write_frame_images(
        &mut self,
        key: &str,
        frame: &StereoFrame,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let (left, right) = match &frame.images {
            StereoImages::Pair {
                left_jpeg,
                right_jpeg,
            } => (Some(left_jpeg), Some(right_jpeg)),
            StereoImages::Left(jpeg) => (Some(jpeg), None),
            StereoImages::Right(jpeg) => (None, Some(jpeg)),
        };
        if let Some(jpeg) = left {
            let topic = image_topic(key, true);
            self.write_jpeg(&topic, "left", jpeg, frame.left_capture_ns, log_ns)?;
        }
        if let Some(jpeg) = right {
            let topic = image_topic(key, false);
            self.write_jpeg(&topic, "right", jpeg, frame.right_capture_ns, log_ns)?;
        }
        Ok(())
    }

    /// Writes an estimate on `topic` (replay's own topic).
    pub fn write_estimate(
        &mut self,
        topic: &str,
        estimate: &TargetEstimate,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        self.write_message(topic, &AnyMessage::TargetEstimate(estimate.clone()), log_ns)
    }

    /// Records one zenoh sample as it arrived: our bincode messages as
    /// their views (and images), `image/jpeg` as an image, mirrors and
    /// anything else left out.
    pub fn record_sample(
        &mut self,
        key: &str,
        encoding: &str,
        payload: &[u8],
        log_ns: u64,
    ) -> Result<SampleOutcome, RecordingError> {
        if is_mirror(key) {
            return Ok(SampleOutcome::Mirror);
        }
        // Our envelope is unmistakable (magic `SFLW`), so a publisher that
        // forgot the encoding is still recorded.
        if encoding.starts_with(BINCODE_MIME) || payload.starts_with(&MAGIC) {
            return match AnyMessage::decode(payload) {
                Ok(message) => {
                    self.write_message(key, &message, log_ns)?;
                    Ok(SampleOutcome::Recorded)
                }
                Err(err) => Ok(SampleOutcome::Skipped(err.to_string())),
            };
        }
        if encoding.starts_with("image/jpeg") {
            self.write_jpeg(key, key, payload, log_ns, log_ns)?;
            return Ok(SampleOutcome::Recorded);
        }
        Ok(SampleOutcome::Skipped(format!("encoding {encoding:?}")))
    }

    /// Copies a message of another recording with its times and schema.
    pub fn copy(&mut self, message: &mcap::Message<'_>) -> Result<(), RecordingError> {
        let channel = &message.channel;
        let (schema_name, schema_data) = match &channel.schema {
            Some(schema) => (schema.name.clone(), schema.data.to_vec()),
            None => (String::new(), Vec::new()),
        };
        let channel_id = self.channel(&channel.topic, &schema_name, || schema_data)?;
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time: message.log_time,
                    publish_time: message.publish_time,
                },
                &message.data,
            )
            .map_err(RecordingError::mcap(format!("copying {}", channel.topic)))?;
        self.messages += 1;
        Ok(())
    }

    /// Attaches the template `robot` was served with (its JSON text).
    pub fn attach_template(
        &mut self,
        robot: &str,
        json_text: &str,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        self.attach(&template_attachment(robot), json_text.as_bytes(), log_ns)
    }

    /// Attaches a file (JSON) under `name`.
    pub fn attach(&mut self, name: &str, data: &[u8], log_ns: u64) -> Result<(), RecordingError> {
        self.writer
            .attach(&mcap::Attachment {
                log_time: log_ns,
                create_time: log_ns,
                name: name.to_string(),
                media_type: TEMPLATE_MEDIA_TYPE.to_string(),
                data: std::borrow::Cow::Borrowed(data),
            })
            .map_err(RecordingError::mcap(format!("attaching {name}")))
    }

    /// Writes the summary and the footer.
    pub fn finish(mut self) -> Result<W, RecordingError> {
        self.writer
            .finish()
            .map_err(RecordingError::mcap("finishing the file"))?;
        let mut sink = self.writer.into_inner();
        sink.flush().map_err(|e| RecordingError::Mcap {
            context: "flushing the file".into(),
            cause: mcap::McapError::Io(e),
        })?;
        Ok(sink)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::wire::{CameraSettings, StereoFrame};
    use std::io::Cursor;

    #[test]
    fn samples_are_recorded_by_envelope_mirrors_and_foreign_payloads_are_not() {
        let mut writer = McapWriter::new(Cursor::new(Vec::new())).expect("writer");
        let frame = StereoFrame {
            robot_id: "r1".into(),
            run_id: 1,
            sequence: 1,
            left_capture_ns: 10,
            right_capture_ns: 11,
            camera: CameraSettings {
                width_px: 640,
                height_px: 480,
                frame_rate_hz: 15.0,
                jpeg_quality: 80,
                exposure: None,
            },
            images: StereoImages::Left(vec![0xFF, 0xD8]),
        };
        let bytes = sf_shared::wire::encode(&frame);
        let record = |w: &mut McapWriter<_>, key: &str, encoding: &str, payload: &[u8]| {
            w.record_sample(key, encoding, payload, 5).expect("record")
        };
        let bincode = "application/x-bincode;StereoFrame/v2";
        assert_eq!(
            record(&mut writer, "follow/r1/stereo", bincode, &bytes),
            SampleOutcome::Recorded
        );
        // No encoding set: the envelope's magic says what it is.
        assert_eq!(
            record(&mut writer, "follow/r1/stereo", "zenoh/bytes", &bytes),
            SampleOutcome::Recorded
        );
        assert_eq!(
            record(
                &mut writer,
                "follow/r1/json/stereo",
                "application/json",
                b"{}"
            ),
            SampleOutcome::Mirror
        );
        assert!(matches!(
            record(
                &mut writer,
                "follow/r1/stereo",
                bincode,
                b"SFLW\x01\x00\x01garbage"
            ),
            SampleOutcome::Skipped(_)
        ));
        assert!(matches!(
            record(&mut writer, "other/key", "text/plain", b"hello"),
            SampleOutcome::Skipped(_)
        ));
        // Two frames: view + left image each.
        assert_eq!(writer.messages(), 4);
        assert_eq!(writer.channels(), 2);
    }
}
