//! Writing a recording (the conventions are in [`super`]).

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use base64::Engine as _;
use serde_json::{json, Value};
use sf_foxglove_view::{Sink, View, ViewOptions};
use sf_shared::wire::{AnyMessage, StereoFrame, TargetEstimate, BINCODE_MIME, MAGIC};

use crate::schema::{
    compressed_image_schema, is_mirror, message_schema_name, schema_from_view, stamp_of,
    COMPRESSED_IMAGE, MESSAGE_ENCODING, SCHEMA_ENCODING, TEMPLATE_MEDIA_TYPE,
};
use crate::truth::{TruthLine, TRUTH_SCHEMA};
use crate::{image_topic, template_attachment, truth_topic, RecordingError};

/// Last key chunk of a robot's people (`follow/<r>/people`).
const PEOPLE_CHUNK: &str = "people";
/// Last key chunk of a robot's commands (`follow/<r>/cmd`).
const CMD_CHUNK: &str = "cmd";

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
    schemas: HashMap<(String, String, Vec<u8>), u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
    messages: u64,
    view: Option<RobotView>,
}

/// The Foxglove view topics of one robot, written beside the bus topics
/// by the same code the live server uses ([`sf_foxglove_view`]).
#[derive(Debug)]
struct RobotView {
    /// The robot it follows: set, or the first one recorded.
    robot: Option<String>,
    view: View,
}

/// The robot of a bus key `follow/<robot>/...`.
fn robot_of(key: &str) -> Option<&str> {
    let mut chunks = key.split('/');
    (chunks.next() == Some("follow"))
        .then(|| chunks.next())
        .flatten()
}

/// [`McapWriter`] as the view's sink: every message logged at `log_ns`.
struct ViewSink<'a, W: Write + Seek> {
    writer: &'a mut McapWriter<W>,
    log_ns: u64,
}

impl<W: Write + Seek> Sink for ViewSink<'_, W> {
    type Error = RecordingError;

    fn log(
        &mut self,
        topic: &'static str,
        data: &[u8],
        publish_ns: u64,
    ) -> Result<(), Self::Error> {
        self.writer.write_view(topic, data, self.log_ns, publish_ns)
    }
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
            .library("stereo-follow")
            .create(sink)
            .map_err(RecordingError::mcap("starting the file"))?;
        Ok(Self {
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            messages: 0,
            view: None,
        })
    }

    /// Also writes the Foxglove view topics (those the live server
    /// advertises) of `robot`, or of the first robot recorded when `None`.
    pub fn with_view(mut self, robot: Option<String>, options: ViewOptions) -> Self {
        self.view = Some(RobotView {
            robot,
            view: View::new(options),
        });
        self
    }

    /// The robot whose view topics are written, once known.
    pub fn view_robot(&self) -> Option<&str> {
        self.view.as_ref().and_then(|v| v.robot.as_deref())
    }

    /// Runs `f` on the view if `key` is of the view's robot (choosing the
    /// robot on the first key that names one).
    fn with_view_of<F>(&mut self, key: &str, log_ns: u64, f: F) -> Result<(), RecordingError>
    where
        F: FnOnce(&mut View, &mut ViewSink<'_, W>) -> Result<(), RecordingError>,
    {
        let Some(robot) = robot_of(key) else {
            return Ok(());
        };
        let Some(mut state) = self.view.take() else {
            return Ok(());
        };
        if state.robot.is_none() {
            state.robot = Some(robot.to_string());
        }
        let result = if state.robot.as_deref() == Some(robot) {
            let mut sink = ViewSink {
                writer: self,
                log_ns,
            };
            f(&mut state.view, &mut sink)
        } else {
            Ok(())
        };
        self.view = Some(state);
        result
    }

    /// A liveliness change of `follow/<robot>/alive/<node>`: `/nodes`.
    pub fn record_alive(
        &mut self,
        key: &str,
        alive: bool,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let Some(node) = key.rsplit('/').next().map(str::to_string) else {
            return Ok(());
        };
        self.with_view_of(key, log_ns, |view, sink| {
            view.on_alive(sink, &node, alive, log_ns)
        })
    }

    /// The live nodes again (once a second, as the live server does).
    pub fn record_nodes(&mut self, log_ns: u64) -> Result<(), RecordingError> {
        let Some(robot) = self.view_robot().map(str::to_string) else {
            return Ok(());
        };
        self.with_view_of(&format!("follow/{robot}"), log_ns, |view, sink| {
            view.publish_nodes(sink, log_ns)
        })
    }

    /// Writes one message of a view topic, declaring its channel from the
    /// topic's spec (the live server's) the first time.
    pub fn write_view(
        &mut self,
        topic: &'static str,
        data: &[u8],
        log_ns: u64,
        publish_ns: u64,
    ) -> Result<(), RecordingError> {
        let channel_id = match self.channels.get(topic) {
            Some(id) => *id,
            None => {
                let spec =
                    sf_foxglove_view::channel(topic).ok_or_else(|| RecordingError::BadMessage {
                        topic: topic.to_string(),
                        index: self.messages,
                        reason: "not a view topic".into(),
                    })?;
                self.channel(
                    topic,
                    &spec.message_encoding,
                    &spec.schema.name,
                    &spec.schema.encoding,
                    || spec.schema.data.to_vec(),
                )?
            }
        };
        self.write_on(channel_id, topic, data, log_ns, publish_ns)
    }

    fn write_on(
        &mut self,
        channel_id: u16,
        topic: &str,
        data: &[u8],
        log_ns: u64,
        publish_ns: u64,
    ) -> Result<(), RecordingError> {
        self.sequence = self.sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: self.sequence,
                    log_time: log_ns,
                    publish_time: publish_ns,
                },
                data,
            )
            .map_err(RecordingError::mcap(format!("writing on {topic}")))?;
        self.messages += 1;
        Ok(())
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
        message_encoding: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: impl FnOnce() -> Vec<u8>,
    ) -> Result<u16, RecordingError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        // One schema record per distinct schema: a bus topic and a view
        // topic may share a name (`foxglove.CompressedImage` as JSON and as
        // protobuf, `sf.TargetEstimate` with different field lists).
        let key = (
            schema_name.to_string(),
            schema_encoding.to_string(),
            schema(),
        );
        let schema_id = match self.schemas.get(&key) {
            Some(id) => *id,
            None => {
                let id = self
                    .writer
                    .add_schema(schema_name, schema_encoding, &key.2)
                    .map_err(RecordingError::mcap(format!("adding schema {schema_name}")))?;
                self.schemas.insert(key, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, message_encoding, &Default::default())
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
        let channel_id = self.channel(
            topic,
            MESSAGE_ENCODING,
            schema_name,
            SCHEMA_ENCODING,
            || schema().to_string().into_bytes(),
        )?;
        self.write_on(channel_id, topic, body, log_ns, publish_ns)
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
        self.with_view_of(key, log_ns, |view, sink| match message {
            AnyMessage::StereoFrame(m) => view.on_stereo(sink, m, log_ns),
            AnyMessage::TargetEstimate(m) => view.on_target(sink, m, log_ns),
            AnyMessage::RobotStatus(m) => view.on_status(sink, m, log_ns),
            AnyMessage::Command(m) => view.on_command(sink, m),
            AnyMessage::Telemetry(m) => view.on_telemetry(sink, m),
        })
    }

    fn write_frame_images(
        &mut self,
        key: &str,
        frame: &StereoFrame,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let (left, right) = frame.images.views();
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

    /// Writes the truth of one rendered frame of a simulated run on
    /// `follow/<robot>/truth` (schema `sf.Truth`), published at its capture time.
    pub fn write_truth(
        &mut self,
        robot: &str,
        truth: &TruthLine,
        log_ns: u64,
    ) -> Result<(), RecordingError> {
        let topic = truth_topic(robot);
        let body = serde_json::to_vec(truth).map_err(|e| RecordingError::BadMessage {
            topic: topic.clone(),
            index: self.messages,
            reason: format!("cannot serialise the truth: {e}"),
        })?;
        self.write_json(
            &topic,
            TRUTH_SCHEMA,
            || {
                let view = serde_json::to_value(truth).unwrap_or_default();
                schema_from_view(TRUTH_SCHEMA, &view)
            },
            &body,
            log_ns,
            truth.capture_ns,
        )
    }

    /// Ends the open chunk and flushes it to the file, so that a process
    /// killed later keeps what was written so far (each call costs a
    /// chunk: call it every second or so, not per message).
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        self.writer
            .flush()
            .map_err(RecordingError::mcap("flushing the file"))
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
        let last_chunk = key.rsplit('/').next();
        if last_chunk == Some(PEOPLE_CHUNK) {
            // The people of a frame are JSON on their key (docs/operator.md):
            // recorded as they came, after they read as a people frame.
            return match sf_shared::people::decode(payload) {
                Ok(frame) => {
                    let schema_name = message_schema_name("PeopleFrame");
                    self.write_json(
                        key,
                        &schema_name,
                        || {
                            let view = serde_json::to_value(&frame).unwrap_or_default();
                            schema_from_view(&schema_name, &view)
                        },
                        payload,
                        log_ns,
                        frame.capture_ns,
                    )?;
                    self.with_view_of(key, log_ns, |view, sink| view.on_people(sink, &frame))?;
                    Ok(SampleOutcome::Recorded)
                }
                Err(err) => Ok(SampleOutcome::Skipped(format!("people: {err}"))),
            };
        }
        if last_chunk == Some(CMD_CHUNK) {
            // A command typed as JSON (`zenoh put`) is recorded as one sent
            // in binary: the same decoder the agent uses.
            return match sf_shared::tap::decode_command(payload, encoding) {
                Ok((command, _)) => {
                    self.write_message(key, &AnyMessage::Command(command), log_ns)?;
                    Ok(SampleOutcome::Recorded)
                }
                Err(err) => Ok(SampleOutcome::Skipped(format!("command: {err}"))),
            };
        }
        Ok(SampleOutcome::Skipped(format!("encoding {encoding:?}")))
    }

    /// Copies a message of another recording with its times and schema.
    pub fn copy(&mut self, message: &mcap::Message<'_>) -> Result<(), RecordingError> {
        let channel = &message.channel;
        let (schema_name, schema_encoding, schema_data) = match &channel.schema {
            Some(schema) => (
                schema.name.clone(),
                schema.encoding.clone(),
                schema.data.to_vec(),
            ),
            None => (String::new(), String::new(), Vec::new()),
        };
        let channel_id = self.channel(
            &channel.topic,
            &channel.message_encoding,
            &schema_name,
            &schema_encoding,
            || schema_data,
        )?;
        self.write_on(
            channel_id,
            &channel.topic,
            &message.data,
            message.log_time,
            message.publish_time,
        )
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
    use sf_shared::wire::{CameraSettings, StereoFrame, StereoImages};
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
