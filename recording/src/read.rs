//! Reading a recording back (the conventions are in [`super`]): every
//! message in file order, with our messages decoded and each stereo frame
//! rebuilt from its view and its two images.
//!
//! The file is streamed, never read whole: messages come record by record
//! (chunk by chunk) from `mcap::io::MessageReader`, and the attachments are
//! found through the summary's index at the end of the file. Memory is
//! bounded by the largest record ([`MAX_RECORD_BYTES`]) and the frames still
//! waiting for their images (one per stereo topic), not by the file.

use std::collections::HashMap;
use std::io::{BufReader, Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use base64::Engine as _;
use serde::Deserialize;
use sf_shared::wire::{
    CameraSettings, Command, ControllerState, RangeMethod, RobotStatus, StereoFrame, StereoImages,
    TargetEstimate, TrackState,
};

use crate::schema::{message_schema_name, COMPRESSED_IMAGE, TEMPLATE_MEDIA_TYPE};
use crate::truth::{TruthLine, TRUTH_SCHEMA};
use crate::{is_view_topic, RecordingError, REPLAY_CHUNK};

/// Largest record (a chunk, or an attachment) read into memory; a larger
/// one is an error (a hostile length field must not allocate gigabytes).
pub const MAX_RECORD_BYTES: usize = 64 * 1024 * 1024;

/// Most stereo topics with a frame waiting for its images at once; past
/// it the oldest waiting frame is dropped (counted as incomplete).
pub const MAX_PENDING_FRAMES: usize = 64;

/// A recording: a file streamed from disk at each read, or bytes (tests).
#[derive(Debug, Clone)]
pub struct Recording {
    source: Source,
}

#[derive(Debug, Clone)]
enum Source {
    File(PathBuf),
    Bytes(Arc<[u8]>),
}

/// Anything a recording is read from.
trait ReadSeek: Read + Seek + Send {}
impl<T: Read + Seek + Send> ReadSeek for T {}

/// A target estimate as recorded (JSON has no NaN: `None` where it was not
/// finite). The one type both reports read estimates as.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedEstimate {
    /// The robot.
    pub robot_id: String,
    /// Sequence of the frame it answers.
    pub frame_sequence: u64,
    /// Capture time of that frame, ns since the Unix epoch.
    pub capture_ns: u64,
    /// Tracker state.
    pub state: TrackState,
    /// Range along the optical axes, metres.
    pub range_m: Option<f64>,
    /// Bearing, radians, positive left.
    pub bearing_rad: Option<f64>,
    /// Similarity to the template.
    pub similarity: Option<f64>,
    /// Flagged ambiguous.
    pub ambiguous: bool,
    /// How the range was obtained.
    pub range_method: RangeMethod,
    /// Server receive to publish, milliseconds (`timings.total_ms`).
    pub server_total_ms: Option<f64>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl RecordedEstimate {
    /// The range when the target was measured in its frame (not predicted).
    pub fn measured_range_m(&self) -> Option<f64> {
        let measured =
            self.state == TrackState::Tracking && self.range_method != RangeMethod::Predicted;
        self.range_m
            .filter(|r| measured && r.is_finite() && *r > 0.0)
    }
}

impl From<&TargetEstimate> for RecordedEstimate {
    /// The estimate as a recording gives it back.
    fn from(e: &TargetEstimate) -> Self {
        Self {
            robot_id: e.robot_id.clone(),
            frame_sequence: e.frame_sequence,
            capture_ns: e.capture_ns,
            state: e.state,
            range_m: finite(e.range_m),
            bearing_rad: finite(e.bearing_rad),
            similarity: finite(e.similarity),
            ambiguous: e.ambiguous,
            range_method: e.range_method,
            server_total_ms: finite(f64::from(e.timings.total_ms)),
        }
    }
}

/// The parts of a robot status a report needs.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedStatus {
    /// The robot.
    pub robot_id: String,
    /// When it was assembled, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Commanded forward speed, m/s (`None` when not finite).
    pub commanded_m_per_s: Option<f64>,
    /// Commanded turn rate, rad/s (`None` when not finite).
    pub commanded_rad_per_s: Option<f64>,
    /// Follow controller state.
    pub controller: ControllerState,
}

impl From<&RobotStatus> for RecordedStatus {
    /// The status as a recording gives it back.
    fn from(s: &RobotStatus) -> Self {
        Self {
            robot_id: s.robot_id.clone(),
            stamp_ns: s.stamp_ns,
            commanded_m_per_s: finite(s.commanded.linear_m_per_s),
            commanded_rad_per_s: finite(s.commanded.angular_rad_per_s),
            controller: s.controller,
        }
    }
}

/// One message of the recording.
#[derive(Debug)]
pub struct Entry {
    /// The message as stored (for copying).
    pub message: mcap::Message<'static>,
    /// What it is.
    pub decoded: Decoded,
}

/// What a message is, as far as replay and report care.
#[derive(Debug)]
pub enum Decoded {
    /// The last piece of a stereo frame arrived: the frame, rebuilt.
    Frame {
        /// The stereo key it was recorded on.
        key: String,
        /// The frame exactly as it was on the wire.
        frame: Box<StereoFrame>,
    },
    /// A target estimate, as served (`replayed` false) or from a replay.
    Estimate {
        /// Made by `perception-server replay` (on a `.../replay` topic).
        replayed: bool,
        /// The estimate.
        estimate: RecordedEstimate,
    },
    /// A robot status.
    Status(RecordedStatus),
    /// The truth of one frame of a simulated run (its own topic).
    Truth(Box<TruthLine>),
    /// An operator command.
    Command(Command),
    /// Anything else (telemetry, a frame's view or an image not yet complete, previews).
    Other,
}

/// A stereo frame's view: every field of the wire message but the images.
#[derive(Debug, Deserialize)]
struct FrameView {
    robot_id: String,
    /// Absent in recordings made before schema v2.
    #[serde(default)]
    run_id: u64,
    sequence: u64,
    left_capture_ns: u64,
    right_capture_ns: u64,
    camera: CameraView,
    images: String,
}

/// Camera settings as JSON carries them (a NaN frame rate is `null`).
#[derive(Debug, Deserialize)]
struct CameraView {
    width_px: u32,
    height_px: u32,
    frame_rate_hz: Option<f32>,
    jpeg_quality: u8,
    exposure: Option<f32>,
}

#[derive(Debug, Deserialize)]
struct ImageView {
    data: String,
}

/// A target estimate's view (the reader does not insist on `timings`).
#[derive(Debug, Deserialize)]
struct EstimateView {
    robot_id: String,
    frame_sequence: u64,
    capture_ns: u64,
    state: TrackState,
    range_m: Option<f64>,
    bearing_rad: Option<f64>,
    similarity: Option<f64>,
    ambiguous: bool,
    range_method: RangeMethod,
    #[serde(default)]
    timings: Option<TimingsView>,
}

#[derive(Debug, Deserialize)]
struct TimingsView {
    total_ms: Option<f64>,
}

impl From<EstimateView> for RecordedEstimate {
    fn from(v: EstimateView) -> Self {
        Self {
            robot_id: v.robot_id,
            frame_sequence: v.frame_sequence,
            capture_ns: v.capture_ns,
            state: v.state,
            range_m: v.range_m,
            bearing_rad: v.bearing_rad,
            similarity: v.similarity,
            ambiguous: v.ambiguous,
            range_method: v.range_method,
            server_total_ms: v.timings.and_then(|t| t.total_ms),
        }
    }
}

#[derive(Debug, Deserialize)]
struct StatusView {
    robot_id: String,
    stamp_ns: u64,
    commanded: TwistView,
    controller: ControllerState,
}

#[derive(Debug, Deserialize)]
struct TwistView {
    linear_m_per_s: Option<f64>,
    angular_rad_per_s: Option<f64>,
}

/// A frame whose view has been read, waiting for its images.
#[derive(Debug)]
struct PendingFrame {
    view: FrameView,
    left: Option<Vec<u8>>,
    right: Option<Vec<u8>>,
}

impl PendingFrame {
    fn wants(&self, left: bool) -> bool {
        match self.view.images.as_str() {
            "pair" => true,
            "left" => left,
            _ => !left,
        }
    }

    /// The frame, once every image it carries is here.
    fn complete(&mut self) -> Option<StereoFrame> {
        let images = match self.view.images.as_str() {
            "pair" => {
                if self.left.is_none() || self.right.is_none() {
                    return None;
                }
                StereoImages::Pair {
                    left_jpeg: self.left.take()?,
                    right_jpeg: self.right.take()?,
                }
            }
            "left" => StereoImages::Left(self.left.take()?),
            _ => StereoImages::Right(self.right.take()?),
        };
        let view = &self.view;
        Some(StereoFrame {
            robot_id: view.robot_id.clone(),
            run_id: view.run_id,
            sequence: view.sequence,
            left_capture_ns: view.left_capture_ns,
            right_capture_ns: view.right_capture_ns,
            camera: CameraSettings {
                width_px: view.camera.width_px,
                height_px: view.camera.height_px,
                frame_rate_hz: view.camera.frame_rate_hz.unwrap_or(f32::NAN),
                jpeg_quality: view.camera.jpeg_quality,
                exposure: view.camera.exposure,
            },
            images,
        })
    }
}

impl Recording {
    /// A recording file, streamed at each read; refuses what does not
    /// start as MCAP.
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        let recording = Self {
            source: Source::File(path.to_path_buf()),
        };
        recording.check_magic()?;
        Ok(recording)
    }

    /// A recording from its bytes; refuses what does not start as MCAP.
    pub fn from_bytes(bytes: Vec<u8>) -> Result<Self, RecordingError> {
        let recording = Self {
            source: Source::Bytes(bytes.into()),
        };
        recording.check_magic()?;
        Ok(recording)
    }

    fn reader(&self) -> Result<Box<dyn ReadSeek>, RecordingError> {
        Ok(match &self.source {
            Source::File(path) => {
                let file = std::fs::File::open(path).map_err(|cause| RecordingError::Io {
                    path: path.clone(),
                    cause,
                })?;
                Box::new(BufReader::with_capacity(1 << 20, file))
            }
            Source::Bytes(bytes) => Box::new(Cursor::new(bytes.clone())),
        })
    }

    fn check_magic(&self) -> Result<(), RecordingError> {
        // The reader only notices a wrong start when it is iterated.
        let mut start = [0u8; 8];
        let read = self.reader()?.read_exact(&mut start);
        if read.is_err() || start.as_slice() != mcap::MAGIC {
            return Err(RecordingError::Mcap {
                context: "the first 8 bytes".into(),
                cause: mcap::McapError::BadMagic,
            });
        }
        Ok(())
    }

    /// Every message in file order, streamed. A damaged file yields its
    /// readable messages, then one error naming where it broke; then the
    /// iterator ends.
    pub fn entries(&self) -> Result<Entries, RecordingError> {
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_record_length_limit(MAX_RECORD_BYTES);
        Ok(Entries {
            stream: mcap::io::MessageReader::new_with_options(self.reader()?, options),
            pending: HashMap::new(),
            index: 0,
            failed: false,
            dropped_frames: 0,
        })
    }

    /// Attachments named `template/<robot>.json`: robot and JSON text,
    /// found through the summary's index. A file without a summary (cut
    /// short) has none that can be found.
    pub fn templates(&self) -> Vec<(String, String)> {
        let Ok(mut reader) = self.reader() else {
            return Vec::new();
        };
        let Some(summary) = read_summary(&mut reader) else {
            return Vec::new();
        };
        summary
            .attachment_indexes
            .iter()
            .filter(|index| index.media_type == TEMPLATE_MEDIA_TYPE)
            .filter_map(|index| {
                let robot = index
                    .name
                    .strip_prefix("template/")?
                    .strip_suffix(".json")?
                    .to_string();
                let data = read_attachment(&mut reader, index)?;
                Some((robot, String::from_utf8(data).ok()?))
            })
            .collect()
    }
}

/// The summary section, read from the end of the file (seeks, no scan).
fn read_summary(reader: &mut Box<dyn ReadSeek>) -> Option<mcap::Summary> {
    use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    let size = reader.seek(SeekFrom::End(0)).ok()?;
    let mut summary = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(MAX_RECORD_BYTES),
    );
    while let Some(event) = summary.next_event() {
        match event.ok()? {
            SummaryReadEvent::ReadRequest(need) => {
                let read = reader.read(summary.insert(need)).ok()?;
                summary.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let at = reader.seek(to).ok()?;
                summary.notify_seeked(at);
            }
        }
    }
    summary.finish()
}

/// One attachment's data, read at its indexed place (at most
/// [`MAX_RECORD_BYTES`]).
fn read_attachment(
    reader: &mut Box<dyn ReadSeek>,
    index: &mcap::records::AttachmentIndex,
) -> Option<Vec<u8>> {
    let length = usize::try_from(index.length).ok()?;
    if length > MAX_RECORD_BYTES {
        return None;
    }
    reader.seek(SeekFrom::Start(index.offset)).ok()?;
    let mut record = vec![0u8; length];
    reader.read_exact(&mut record).ok()?;
    let local = mcap::records::AttachmentIndex {
        offset: 0,
        ..index.clone()
    };
    let attachment = mcap::read::attachment(&record, &local).ok()?;
    Some(attachment.data.into_owned())
}

/// The iterator of [`Recording::entries`].
pub struct Entries {
    stream: mcap::io::MessageReader<Box<dyn ReadSeek>>,
    pending: HashMap<String, PendingFrame>,
    index: u64,
    failed: bool,
    dropped_frames: u64,
}

impl std::fmt::Debug for Entries {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Entries")
            .field("index", &self.index)
            .finish_non_exhaustive()
    }
}

impl Entries {
    /// Frames whose view was read but whose images never (all) came.
    pub fn dropped_frames(&self) -> u64 {
        self.dropped_frames + self.pending.len() as u64
    }

    fn decode(&mut self, message: &mcap::Message<'_>) -> Result<Decoded, RecordingError> {
        let topic = message.channel.topic.as_str();
        let schema = message
            .channel
            .schema
            .as_ref()
            .map_or("", |s| s.name.as_str());
        let bad = |reason: String| RecordingError::BadMessage {
            topic: topic.to_string(),
            index: self.index,
            reason,
        };
        let json = |data: &[u8]| -> Result<serde_json::Value, RecordingError> {
            serde_json::from_slice(data).map_err(|e| bad(format!("not JSON: {e}")))
        };
        if is_view_topic(topic) {
            // The Foxglove view of the run (`/camera/left/image`, `/target`,
            // ...): the same messages again, drawn; the bus topics are the record.
            return Ok(Decoded::Other);
        }
        if schema == message_schema_name("StereoFrame") {
            let view: FrameView = serde_json::from_value(json(&message.data)?)
                .map_err(|e| bad(format!("not a stereo frame view: {e}")))?;
            let pending = PendingFrame {
                view,
                left: None,
                right: None,
            };
            if self.pending.insert(topic.to_string(), pending).is_some() {
                self.dropped_frames += 1;
            }
            if self.pending.len() > MAX_PENDING_FRAMES {
                // A file with a frame view on every topic it can name:
                // memory stays bounded; the dropped frame counts.
                if let Some(any) = self.pending.keys().next().cloned() {
                    self.pending.remove(&any);
                    self.dropped_frames += 1;
                }
            }
            return Ok(Decoded::Other);
        }
        if schema == COMPRESSED_IMAGE {
            let (stereo_key, left) = match topic.rsplit_once('/') {
                Some((key, "left")) => (key, true),
                Some((key, "right")) => (key, false),
                _ => return Ok(Decoded::Other),
            };
            let Some(pending) = self.pending.get_mut(stereo_key) else {
                return Ok(Decoded::Other);
            };
            let stamp = if left {
                pending.view.left_capture_ns
            } else {
                pending.view.right_capture_ns
            };
            if !pending.wants(left) || message.publish_time != stamp {
                return Ok(Decoded::Other);
            }
            let image: ImageView = serde_json::from_slice(&message.data)
                .map_err(|e| bad(format!("not a CompressedImage: {e}")))?;
            let jpeg = base64::engine::general_purpose::STANDARD
                .decode(image.data.as_bytes())
                .map_err(|e| bad(format!("image data is not base64: {e}")))?;
            if left {
                pending.left = Some(jpeg);
            } else {
                pending.right = Some(jpeg);
            }
            let Some(frame) = pending.complete() else {
                return Ok(Decoded::Other);
            };
            let key = stereo_key.to_string();
            self.pending.remove(&key);
            return Ok(Decoded::Frame {
                key,
                frame: Box::new(frame),
            });
        }
        if schema == message_schema_name("TargetEstimate") {
            let estimate: EstimateView = serde_json::from_value(json(&message.data)?)
                .map_err(|e| bad(format!("not a target estimate view: {e}")))?;
            let estimate = RecordedEstimate::from(estimate);
            let replayed = topic.rsplit('/').next() == Some(REPLAY_CHUNK);
            return Ok(Decoded::Estimate { replayed, estimate });
        }
        if schema == message_schema_name("RobotStatus") {
            let status: StatusView = serde_json::from_value(json(&message.data)?)
                .map_err(|e| bad(format!("not a robot status view: {e}")))?;
            return Ok(Decoded::Status(RecordedStatus {
                robot_id: status.robot_id,
                stamp_ns: status.stamp_ns,
                commanded_m_per_s: status.commanded.linear_m_per_s,
                commanded_rad_per_s: status.commanded.angular_rad_per_s,
                controller: status.controller,
            }));
        }
        if schema == TRUTH_SCHEMA {
            let truth: TruthLine = serde_json::from_slice(&message.data)
                .map_err(|e| bad(format!("not a frame's truth: {e}")))?;
            return Ok(Decoded::Truth(Box::new(truth)));
        }
        if schema == message_schema_name("Command") {
            let command: Command = serde_json::from_value(json(&message.data)?)
                .map_err(|e| bad(format!("not a command view: {e}")))?;
            return Ok(Decoded::Command(command));
        }
        Ok(Decoded::Other)
    }
}

impl Iterator for Entries {
    type Item = Result<Entry, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let message = match self.stream.next()? {
            Ok(message) => message,
            Err(cause) => {
                self.failed = true;
                return Some(Err(RecordingError::Mcap {
                    context: format!("after {} messages", self.index),
                    cause,
                }));
            }
        };
        let decoded = self.decode(&message);
        self.index += 1;
        Some(match decoded {
            Ok(decoded) => Ok(Entry { message, decoded }),
            Err(err) => {
                self.failed = true;
                Err(err)
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::McapWriter;
    use sf_shared::wire::{AnyMessage, CommandAction, StageTimings, Twist2D};
    use std::io::Cursor;

    fn frame(sequence: u64, images: StereoImages) -> StereoFrame {
        StereoFrame {
            robot_id: "r1".into(),
            run_id: 1,
            sequence,
            left_capture_ns: 1_700_000_000_123_000_000 + sequence,
            right_capture_ns: 1_700_000_000_123_400_000 + sequence,
            camera: CameraSettings {
                width_px: 640,
                height_px: 480,
                frame_rate_hz: 15.0,
                jpeg_quality: 80,
                exposure: Some(0.1),
            },
            images,
        }
    }

    fn pair(sequence: u64) -> StereoFrame {
        frame(
            sequence,
            StereoImages::Pair {
                left_jpeg: vec![0xFF, 0xD8, 1, 2, 3, sequence as u8],
                right_jpeg: vec![0xFF, 0xD8, 9, 8, sequence as u8],
            },
        )
    }

    fn estimate(range_m: f64) -> TargetEstimate {
        TargetEstimate {
            robot_id: "r1".into(),
            run_id: 1,
            frame_sequence: 1,
            capture_ns: 42,
            state: TrackState::Tracking,
            range_m,
            bearing_rad: 0.1,
            sigma_range_m: 0.05,
            sigma_bearing_rad: 0.01,
            similarity: 0.9,
            ambiguous: false,
            range_method: RangeMethod::Keypoints,
            timings: StageTimings::default(),
        }
    }

    fn truth() -> TruthLine {
        TruthLine {
            capture_ns: 1_700_000_000_123_000_001,
            wall_ns: Some(1_700_000_000_500_000_000),
            virtual_latency_ms: None,
            frame: crate::truth::FrameRecord {
                sequence: 1,
                t_s: 0.0,
                robot_x_m: 0.0,
                robot_y_m: 0.0,
                robot_heading_rad: 0.0,
                robot_speed_mps: 0.0,
                people: vec![crate::truth::PersonFrame {
                    person: 0,
                    x_m: 2.0,
                    y_m: 0.5,
                    range_m: 2.0,
                    left_m: 0.5,
                    distance_m: 2.06,
                    visible: true,
                    walking: false,
                }],
            },
        }
    }

    /// Two pairs, a left half, an estimate, a NaN estimate, a status, a command, a template.
    fn recording() -> Vec<u8> {
        let mut writer = McapWriter::new(Cursor::new(Vec::new())).expect("writer");
        let messages = [
            AnyMessage::StereoFrame(pair(1)),
            AnyMessage::TargetEstimate(estimate(2.5)),
            AnyMessage::StereoFrame(pair(2)),
            AnyMessage::TargetEstimate(estimate(f64::NAN)),
            AnyMessage::StereoFrame(frame(3, StereoImages::Left(vec![0xFF, 0xD8, 7]))),
            AnyMessage::RobotStatus(RobotStatus {
                stamp_ns: 77,
                commanded: Twist2D {
                    linear_m_per_s: 0.4,
                    angular_rad_per_s: 0.0,
                },
                battery_v: 12.0,
                controller: ControllerState::Idle,
                ..sf_shared::test_support::robot_status("r1")
            }),
            AnyMessage::Command(Command {
                robot_id: "r1".into(),
                operator: "test".into(),
                issued_ns: 5,
                action: CommandAction::EnrollTarget {
                    person_index: Some(2),
                },
            }),
        ];
        for (i, message) in messages.iter().enumerate() {
            let key = match message {
                AnyMessage::StereoFrame(_) => "follow/r1/stereo",
                AnyMessage::TargetEstimate(_) => "follow/r1/target",
                AnyMessage::RobotStatus(_) => "follow/r1/status",
                _ => "follow/r1/cmd",
            };
            writer
                .write_message(key, message, 1000 + i as u64)
                .expect("write");
        }
        writer
            .write_estimate("follow/r1/target/replay", &estimate(2.4), 2000)
            .expect("replayed");
        writer.write_truth("r1", &truth(), 2500).expect("truth");
        writer
            .attach_template("r1", "{\"t\":1}", 3000)
            .expect("attach");
        writer.finish().expect("finish").into_inner()
    }

    #[test]
    fn frames_estimates_status_commands_and_templates_read_back_exactly() {
        let recording = Recording::from_bytes(recording()).expect("open");
        let mut frames = Vec::new();
        let mut estimates = Vec::new();
        let mut statuses = Vec::new();
        let mut commands = Vec::new();
        let mut truths = Vec::new();
        for entry in recording.entries().expect("entries") {
            match entry.expect("entry").decoded {
                Decoded::Frame { key, frame } => {
                    assert_eq!(key, "follow/r1/stereo");
                    frames.push(*frame);
                }
                Decoded::Estimate { replayed, estimate } => estimates.push((replayed, estimate)),
                Decoded::Status(s) => statuses.push(s),
                Decoded::Command(c) => commands.push(c),
                Decoded::Truth(t) => truths.push(*t),
                Decoded::Other => {}
            }
        }
        assert_eq!(truths, vec![truth()], "the truth reads back exactly");
        assert_eq!(
            frames,
            vec![
                pair(1),
                pair(2),
                frame(3, StereoImages::Left(vec![0xFF, 0xD8, 7]))
            ]
        );
        assert_eq!(estimates.len(), 3);
        assert_eq!(estimates[0].1.measured_range_m(), Some(2.5));
        assert_eq!(estimates[1].1.range_m, None);
        assert_eq!(estimates[1].1.measured_range_m(), None);
        assert!(!estimates[1].0);
        assert!(estimates[2].0, "the replay topic marks replayed estimates");
        assert_eq!(statuses[0].commanded_m_per_s, Some(0.4));
        assert_eq!(statuses[0].commanded_rad_per_s, Some(0.0));
        assert_eq!(statuses[0].controller, ControllerState::Idle);
        assert_eq!(
            estimates[0].1,
            RecordedEstimate::from(&estimate(2.5)),
            "an estimate reads back as the live one converts"
        );
        assert_eq!(
            commands[0].action,
            CommandAction::EnrollTarget {
                person_index: Some(2)
            }
        );
        assert_eq!(
            recording.templates(),
            vec![("r1".to_string(), "{\"t\":1}".to_string())]
        );
    }

    #[test]
    fn garbage_is_refused_at_open_with_a_clear_error() {
        for bytes in [
            Vec::new(),
            b"not an mcap file at all".to_vec(),
            vec![0x89; 40],
        ] {
            let err = Recording::from_bytes(bytes).unwrap_err().to_string();
            assert!(err.contains("not a readable MCAP file"), "{err}");
        }
    }

    #[test]
    fn a_truncated_or_corrupted_file_gives_its_messages_then_an_error_never_a_panic() {
        let whole = recording();
        let mut cut_errors = 0;
        for cut in (9..whole.len()).step_by(7) {
            let Ok(recording) = Recording::from_bytes(whole[..cut].to_vec()) else {
                continue;
            };
            let results: Vec<_> = recording.entries().expect("entries").collect();
            let errors = results.iter().filter(|r| r.is_err()).count();
            assert!(errors <= 1, "at most one error, then the end");
            if let Some(Err(err)) = results.last() {
                assert!(err.to_string().contains("MCAP"), "{err}");
                cut_errors += 1;
            }
            let _ = recording.templates();
        }
        assert!(cut_errors > 10, "cuts must be reported ({cut_errors})");
        // Flipped bytes anywhere: an error or fewer frames, never a panic.
        for at in (8..whole.len() - 8).step_by(13) {
            let mut bytes = whole.clone();
            bytes[at] ^= 0x5A;
            if let Ok(recording) = Recording::from_bytes(bytes) {
                let _ = recording.entries().map(|e| e.count());
                let _ = recording.templates();
            }
        }
    }
}
