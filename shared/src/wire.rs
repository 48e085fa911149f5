//! Wire messages and their envelope.
//!
//! Every payload on the bus is
//!
//! ```text
//!  0      4        6      7
//!  +------+--------+------+--------------------------+
//!  | SFLW | ver u16| kind | bincode 2 (standard cfg)  |
//!  +------+--------+------+--------------------------+
//!   magic   little   u8     the message body, nothing after it
//!           endian
//! ```
//!
//! The magic tells our payloads from foreign ones, the schema version lets a
//! node refuse a peer built from an incompatible revision, and the kind stops
//! a `RobotStatus` from being decoded as a `TargetEstimate`. Decoding never
//! panics: every failure is a [`WireError`] that says what was wrong.

use std::collections::BTreeMap;

use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// First four bytes of every stereo-follow payload.
pub const MAGIC: [u8; 4] = *b"SFLW";
/// Version of the message schema this build speaks. Bump it on any change to
/// a message's fields.
pub const SCHEMA_VERSION: u16 = 2;
/// Bytes before the bincode body.
pub const HEADER_LEN: usize = 7;
/// Largest body a decoder accepts; guards allocations against hostile length
/// prefixes (two 640x480 JPEGs are well under 1 MiB).
pub const MAX_BODY_BYTES: usize = 16 * 1024 * 1024;

/// A fresh run id for this process: random, never 0 (0 marks "no run" in
/// hand-written messages), so two starts of an agent are told apart even
/// when their sequence counters overlap.
pub fn new_run_id() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    // RandomState is seeded from the OS's randomness; mixing in the pid and
    // the time separates processes even if the seed repeated.
    let mut hasher = std::collections::hash_map::RandomState::new().build_hasher();
    hasher.write_u32(std::process::id());
    hasher.write_u64(crate::unix_time_ns());
    hasher.finish().max(1)
}

/// This process's run id: [`new_run_id`] drawn once, the same for every
/// message the process stamps.
pub fn process_run_id() -> u64 {
    static RUN_ID: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    *RUN_ID.get_or_init(new_run_id)
}

/// Which message an envelope carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum MessageKind {
    /// [`StereoFrame`]
    StereoFrame = 1,
    /// [`TargetEstimate`]
    TargetEstimate = 2,
    /// [`RobotStatus`]
    RobotStatus = 3,
    /// [`Command`]
    Command = 4,
    /// [`Telemetry`]
    Telemetry = 5,
}

impl MessageKind {
    /// Every kind, in tag order.
    pub const ALL: [MessageKind; 5] = [
        MessageKind::StereoFrame,
        MessageKind::TargetEstimate,
        MessageKind::RobotStatus,
        MessageKind::Command,
        MessageKind::Telemetry,
    ];

    /// The kind with this tag byte, if any.
    pub fn from_tag(tag: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u8 == tag)
    }

    /// The type name, as used in the zenoh encoding string.
    pub fn name(self) -> &'static str {
        match self {
            MessageKind::StereoFrame => "StereoFrame",
            MessageKind::TargetEstimate => "TargetEstimate",
            MessageKind::RobotStatus => "RobotStatus",
            MessageKind::Command => "Command",
            MessageKind::Telemetry => "Telemetry",
        }
    }

    /// The zenoh encoding this kind is published with, for example
    /// `application/x-bincode;StereoFrame/v2`.
    pub fn encoding(self) -> String {
        format!("{BINCODE_MIME};{}/v{SCHEMA_VERSION}", self.name())
    }
}

/// MIME type of our binary payloads; the schema suffix names kind and version.
pub const BINCODE_MIME: &str = "application/x-bincode";

/// Why a payload was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum WireError {
    /// Shorter than the envelope header.
    #[error("payload truncated: {len} bytes, the envelope header alone is {HEADER_LEN}")]
    TooShortForHeader {
        /// Bytes received.
        len: usize,
    },
    /// Not one of ours.
    #[error("foreign payload: magic {found:02x?}, expected {MAGIC:02x?} (\"SFLW\")")]
    BadMagic {
        /// The first four bytes.
        found: [u8; 4],
    },
    /// A peer built from another schema revision.
    #[error("schema version mismatch: payload is v{found}, this build speaks v{SCHEMA_VERSION}")]
    UnsupportedVersion {
        /// Version in the payload.
        found: u16,
    },
    /// A kind tag no build ever assigned.
    #[error("unknown message kind tag {tag}")]
    UnknownKind {
        /// The tag byte.
        tag: u8,
    },
    /// A valid envelope holding another message.
    #[error("wrong message kind: expected {expected:?}, payload holds {found:?}")]
    WrongKind {
        /// The kind the caller asked for.
        expected: MessageKind,
        /// The kind in the envelope.
        found: MessageKind,
    },
    /// The body ends before the message does.
    #[error("{kind:?} body truncated: {detail}")]
    Truncated {
        /// The kind being decoded.
        kind: MessageKind,
        /// What the decoder was reading.
        detail: String,
    },
    /// The message decoded but bytes are left over.
    #[error("{kind:?} has {extra} trailing bytes after the message")]
    TrailingBytes {
        /// The kind being decoded.
        kind: MessageKind,
        /// Bytes left over.
        extra: usize,
    },
    /// The body is not a valid encoding of the message.
    #[error("{kind:?} body malformed: {detail}")]
    Malformed {
        /// The kind being decoded.
        kind: MessageKind,
        /// The decoder's complaint.
        detail: String,
    },
    /// A message to encode whose body exceeds what every decoder accepts.
    #[error("{kind:?} body of {body_bytes} bytes exceeds the {MAX_BODY_BYTES}-byte limit")]
    TooLarge {
        /// The kind being encoded.
        kind: MessageKind,
        /// Its body's size.
        body_bytes: usize,
    },
    /// The encoder refused the message.
    #[error("{kind:?} does not encode: {detail}")]
    Unencodable {
        /// The kind being encoded.
        kind: MessageKind,
        /// The encoder's complaint.
        detail: String,
    },
}

/// A message that travels on the bus inside the envelope.
pub trait WireMessage: Serialize + DeserializeOwned {
    /// The envelope kind tag of this type.
    const KIND: MessageKind;
}

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_BODY_BYTES>()
}

/// Encodes a message with its envelope; a body over [`MAX_BODY_BYTES`]
/// (which no decoder would accept) is a typed error, never a panic.
pub fn try_encode<M: WireMessage>(message: &M) -> Result<Vec<u8>, WireError> {
    let mut out = Vec::with_capacity(256);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
    out.push(M::KIND as u8);
    let kind = M::KIND;
    bincode::serde::encode_into_std_write(message, &mut out, bincode_config()).map_err(|err| {
        WireError::Unencodable {
            kind,
            detail: err.to_string(),
        }
    })?;
    let body_bytes = out.len() - HEADER_LEN;
    if body_bytes > MAX_BODY_BYTES {
        return Err(WireError::TooLarge { kind, body_bytes });
    }
    Ok(out)
}

/// [`try_encode`] for messages that are small by construction (commands,
/// statuses, estimates, telemetry, test frames). A message that does not
/// encode comes out as the bare envelope header, which every decoder
/// refuses as truncated: a lost message, never a panic. Publishers of
/// frames use [`try_encode`] and count the refusal.
pub fn encode<M: WireMessage>(message: &M) -> Vec<u8> {
    try_encode(message).unwrap_or_else(|_| {
        let mut header = Vec::with_capacity(HEADER_LEN);
        header.extend_from_slice(&MAGIC);
        header.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
        header.push(M::KIND as u8);
        header
    })
}

/// Reads and checks the envelope header, returning the kind and the body.
pub fn open_envelope(bytes: &[u8]) -> Result<(MessageKind, &[u8]), WireError> {
    if bytes.len() < HEADER_LEN {
        return Err(WireError::TooShortForHeader { len: bytes.len() });
    }
    let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if magic != MAGIC {
        return Err(WireError::BadMagic { found: magic });
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != SCHEMA_VERSION {
        return Err(WireError::UnsupportedVersion { found: version });
    }
    let kind = MessageKind::from_tag(bytes[6]).ok_or(WireError::UnknownKind { tag: bytes[6] })?;
    Ok((kind, &bytes[HEADER_LEN..]))
}

/// Decodes a message of type `M`, checking the whole envelope and that the
/// body is consumed exactly.
pub fn decode<M: WireMessage>(bytes: &[u8]) -> Result<M, WireError> {
    let (found, body) = open_envelope(bytes)?;
    if found != M::KIND {
        return Err(WireError::WrongKind {
            expected: M::KIND,
            found,
        });
    }
    let kind = M::KIND;
    match bincode::serde::decode_from_slice::<M, _>(body, bincode_config()) {
        Ok((message, used)) if used == body.len() => Ok(message),
        Ok((_, used)) => Err(WireError::TrailingBytes {
            kind,
            extra: body.len() - used,
        }),
        Err(bincode::error::DecodeError::UnexpectedEnd { additional }) => {
            Err(WireError::Truncated {
                kind,
                detail: format!("needs at least {additional} more bytes"),
            })
        }
        Err(err) => Err(WireError::Malformed {
            kind,
            detail: err.to_string(),
        }),
    }
}

/// Any message, for taps and recorders that handle every kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "message")]
pub enum AnyMessage {
    /// A stereo pair or half.
    StereoFrame(StereoFrame),
    /// A target estimate.
    TargetEstimate(TargetEstimate),
    /// Robot status.
    RobotStatus(RobotStatus),
    /// Operator command.
    Command(Command),
    /// Node telemetry.
    Telemetry(Telemetry),
}

impl AnyMessage {
    /// Decodes whatever kind the envelope says.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let (kind, _) = open_envelope(bytes)?;
        Ok(match kind {
            MessageKind::StereoFrame => AnyMessage::StereoFrame(decode(bytes)?),
            MessageKind::TargetEstimate => AnyMessage::TargetEstimate(decode(bytes)?),
            MessageKind::RobotStatus => AnyMessage::RobotStatus(decode(bytes)?),
            MessageKind::Command => AnyMessage::Command(decode(bytes)?),
            MessageKind::Telemetry => AnyMessage::Telemetry(decode(bytes)?),
        })
    }
}

// ---------------------------------------------------------------- messages

/// Settings the two cameras were running with when the frame was taken.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraSettings {
    /// Image width in pixels (both cameras).
    pub width_px: u32,
    /// Image height in pixels.
    pub height_px: u32,
    /// Nominal capture rate.
    pub frame_rate_hz: f32,
    /// JPEG quality the agent encoded with (1-100).
    pub jpeg_quality: u8,
    /// Manual exposure if set, else automatic.
    pub exposure: Option<f32>,
}

/// The images a [`StereoFrame`] carries: both, or one half of a pair sent as
/// two messages (large pairs are split so no message is fragmented by zenoh;
/// the server pairs halves by sequence number).
#[derive(Clone, PartialEq, Serialize, Deserialize)]
pub enum StereoImages {
    /// Both JPEGs in one message.
    Pair {
        /// Left camera JPEG.
        #[serde(with = "serde_bytes")]
        left_jpeg: Vec<u8>,
        /// Right camera JPEG.
        #[serde(with = "serde_bytes")]
        right_jpeg: Vec<u8>,
    },
    /// Only the left JPEG; the right comes in another message.
    Left(#[serde(with = "serde_bytes")] Vec<u8>),
    /// Only the right JPEG; the left comes in another message.
    Right(#[serde(with = "serde_bytes")] Vec<u8>),
}

impl std::fmt::Debug for StereoImages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // JPEG bytes are noise in logs; show their sizes.
        match self {
            StereoImages::Pair {
                left_jpeg,
                right_jpeg,
            } => write!(
                f,
                "Pair {{ left: {} B, right: {} B }}",
                left_jpeg.len(),
                right_jpeg.len()
            ),
            StereoImages::Left(jpeg) => write!(f, "Left({} B)", jpeg.len()),
            StereoImages::Right(jpeg) => write!(f, "Right({} B)", jpeg.len()),
        }
    }
}

impl StereoImages {
    /// The left and the right JPEG, each `None` when this message does not
    /// carry that view.
    pub fn views(&self) -> (Option<&[u8]>, Option<&[u8]>) {
        match self {
            StereoImages::Pair {
                left_jpeg,
                right_jpeg,
            } => (Some(left_jpeg), Some(right_jpeg)),
            StereoImages::Left(jpeg) => (Some(jpeg), None),
            StereoImages::Right(jpeg) => (None, Some(jpeg)),
        }
    }

    /// Total JPEG bytes carried.
    pub fn jpeg_bytes(&self) -> usize {
        match self {
            StereoImages::Pair {
                left_jpeg,
                right_jpeg,
            } => left_jpeg.len() + right_jpeg.len(),
            StereoImages::Left(jpeg) | StereoImages::Right(jpeg) => jpeg.len(),
        }
    }
}

/// One stereo capture from a robot (or one half of it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StereoFrame {
    /// Robot that took it.
    pub robot_id: String,
    /// The capturing agent process's run id (random per start): sequence
    /// numbers are ordered only within one run id, so a restarted agent's
    /// counter starting again at 1 is not "older" than its predecessor's.
    pub run_id: u64,
    /// Pair sequence number, increasing by one per captured pair.
    pub sequence: u64,
    /// Left camera capture time, ns since the Unix epoch (robot clock).
    pub left_capture_ns: u64,
    /// Right camera capture time, ns since the Unix epoch (robot clock).
    pub right_capture_ns: u64,
    /// Camera settings in force.
    pub camera: CameraSettings,
    /// The JPEG images.
    pub images: StereoImages,
}

impl StereoFrame {
    /// Right minus left capture time: positive when the right camera fired later.
    pub fn capture_skew_ns(&self) -> i64 {
        let diff = i128::from(self.right_capture_ns) - i128::from(self.left_capture_ns);
        i64::try_from(diff).unwrap_or(if diff > 0 { i64::MAX } else { i64::MIN })
    }

    /// Capture time of the pair: the left camera's (the reference eye).
    pub fn capture_ns(&self) -> u64 {
        self.left_capture_ns
    }
}

impl WireMessage for StereoFrame {
    const KIND: MessageKind = MessageKind::StereoFrame;
}

/// What the tracker knows about the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackState {
    /// Seen and identified in this frame.
    Tracking,
    /// Not seen in this frame; the estimate is predicted (short occlusion).
    Coasting,
    /// Not seen for longer than the loss timeout.
    Lost,
    /// Looking for the target (after loss, or before first acquisition).
    Searching,
    /// No template enrolled for this robot.
    NoTemplate,
}

/// How the range was measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RangeMethod {
    /// The paper's method: disparity of the centres of the target's regions.
    Centre,
    /// Robust combination of per-keypoint disparities.
    Keypoints,
    /// No measurement in this frame (predicted by the tracker).
    Predicted,
}

/// Time spent in each stage of the perception pipeline for one frame.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimings {
    /// JPEG decoding of both images.
    pub jpeg_decode_ms: f32,
    /// Resize and tensor packing.
    pub preprocess_ms: f32,
    /// Network inference (both views).
    pub inference_ms: f32,
    /// Heatmap/PAF decoding into people.
    pub pose_decode_ms: f32,
    /// Target identification.
    pub identify_ms: f32,
    /// Stereo fusion.
    pub fusion_ms: f32,
    /// Tracking filter.
    pub tracking_ms: f32,
    /// Receive to publish.
    pub total_ms: f32,
}

/// The target's range and bearing for one processed frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetEstimate {
    /// Robot this estimate is for.
    pub robot_id: String,
    /// Run id of the [`StereoFrame`] it answers (echoed).
    pub run_id: u64,
    /// Sequence number of the [`StereoFrame`] it answers.
    pub frame_sequence: u64,
    /// Capture time of that frame, ns since the Unix epoch (robot clock).
    pub capture_ns: u64,
    /// Tracker state.
    pub state: TrackState,
    /// Range to the target along the optical axis, metres.
    pub range_m: f64,
    /// Bearing to the target, radians, positive to the left (robot heading convention).
    pub bearing_rad: f64,
    /// One standard deviation of `range_m`.
    pub sigma_range_m: f64,
    /// One standard deviation of `bearing_rad`.
    pub sigma_bearing_rad: f64,
    /// Similarity of the chosen person to the template (0..1, higher is closer).
    pub similarity: f64,
    /// Best and runner-up candidates were too close to tell apart.
    pub ambiguous: bool,
    /// How `range_m` was obtained.
    pub range_method: RangeMethod,
    /// Per-stage timings.
    pub timings: StageTimings,
}

impl WireMessage for TargetEstimate {
    const KIND: MessageKind = MessageKind::TargetEstimate;
}

/// State of the robot agent's follow controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerState {
    /// Not following; motors held at zero.
    Idle,
    /// Following the target.
    Following,
    /// Target lost; waiting for it to be re-acquired (not driving forward).
    Searching,
    /// Stopped by a safety rule (stale estimates, lost server, stall, bumper, serial link).
    SafetyStop,
    /// Operator e-stop, latched until cleared.
    EStopped,
}

/// Why the follow controller stopped the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// No target estimate received within the estimate timeout.
    NoFreshEstimate,
    /// Estimates arrive, but the last real measurement (not a coasting
    /// prediction) is older than the measurement age bound.
    MeasurementTooOld,
    /// The perception server's liveliness token disappeared.
    ServerLost,
    /// The serial link to the base is down (or its driver thread died).
    LinkLost,
    /// Packets arrive from the base but no SIP (status) for more than two SIP periods.
    SipSilence,
    /// A wheel stalled (latched until the next StartFollowing).
    Stall,
    /// A bumper was pressed (latched until the next StartFollowing).
    Bumper,
    /// An operator e-stop (latched until a newer ClearEStop).
    EstopOperator,
    /// The robot's own e-stop button is pressed (or was, and motion was not
    /// yet re-enabled by an operator's StartFollowing).
    EstopHardware,
    /// Time went backwards in an input (the wall clock stepped back, or an
    /// estimate's capture time is earlier than one already used).
    ClockBackwards,
}

/// Odometry pose in the robot's odometry frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2D {
    /// Metres.
    pub x_m: f64,
    /// Metres.
    pub y_m: f64,
    /// Heading, radians, counter-clockwise.
    pub theta_rad: f64,
}

/// Body velocity.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist2D {
    /// Forward speed, m/s.
    pub linear_m_per_s: f64,
    /// Turn rate, rad/s, counter-clockwise.
    pub angular_rad_per_s: f64,
}

/// The robot's state, published at 10 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotStatus {
    /// Robot id.
    pub robot_id: String,
    /// The agent process's run id (the same as in its frames); statuses are
    /// ordered by `stamp_ns` only within one run id.
    pub run_id: u64,
    /// When the status was assembled, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Odometry pose (unwrapped).
    pub pose: Pose2D,
    /// Measured velocity.
    pub velocity: Twist2D,
    /// Commanded velocity.
    pub commanded: Twist2D,
    /// Battery voltage, volts.
    pub battery_v: f64,
    /// Left wheels stalled.
    pub stall_left: bool,
    /// Right wheels stalled.
    pub stall_right: bool,
    /// Bumper bits as the robot reports them (front in the low byte, rear in the high byte).
    pub bumpers: u16,
    /// Motors enabled on the microcontroller.
    pub motors_enabled: bool,
    /// Hardware e-stop pressed (when the robot reports it).
    pub hardware_estop: bool,
    /// Serial link to the robot up.
    pub link_up: bool,
    /// Follow controller state.
    pub controller: ControllerState,
    /// Why the controller is in `SafetyStop` or `EStopped` (none otherwise).
    pub stop_reason: Option<StopReason>,
}

impl WireMessage for RobotStatus {
    const KIND: MessageKind = MessageKind::RobotStatus;
}

/// What an operator asks for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandAction {
    /// Begin following the enrolled target.
    StartFollowing,
    /// Stop following and hold still.
    StopFollowing,
    /// Take the target's template from the robot's current frame
    /// (the person with this index as `detect` numbers them, else the largest, most central one).
    EnrollTarget {
        /// Person index in the current frame.
        person_index: Option<u32>,
    },
    /// Stop at once and latch.
    EStop,
    /// Release a latched e-stop (the controller returns to idle).
    ClearEStop,
    /// Take the target's template from a named frame the server published
    /// people for (`follow/<r>/people`): the person with this index as that
    /// frame numbered them, else the largest, most central one. The server
    /// keeps its last few such frames; an older one is refused. Appended
    /// last so the binary form of the variants above is unchanged.
    EnrollTargetInFrame {
        /// Person index in that frame.
        person_index: Option<u32>,
        /// [`StereoFrame::run_id`] of the frame.
        run_id: u64,
        /// [`StereoFrame::sequence`] of the frame.
        frame_sequence: u64,
    },
}

/// An operator command for one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Robot it is for.
    pub robot_id: String,
    /// Who sent it (free text, for logs).
    pub operator: String,
    /// When it was issued, ns since the Unix epoch.
    pub issued_ns: u64,
    /// What to do.
    pub action: CommandAction,
}

impl WireMessage for Command {
    const KIND: MessageKind = MessageKind::Command;
}

/// Counters and gauges of one node, published about once a second.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    /// Node name (`robot-agent`, `perception-server`, ...).
    pub node: String,
    /// Robot the node serves.
    pub robot_id: String,
    /// When it was assembled, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Monotonic counters (frames sent, frames dropped, corrupt payloads, ...).
    pub counters: BTreeMap<String, u64>,
    /// Instantaneous values (rates, latencies, CPU).
    pub gauges: BTreeMap<String, f64>,
}

impl WireMessage for Telemetry {
    const KIND: MessageKind = MessageKind::Telemetry;
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn frame() -> StereoFrame {
        StereoFrame {
            robot_id: "p3at-1".into(),
            run_id: 7,
            sequence: 42,
            left_capture_ns: 1_000,
            right_capture_ns: 1_750,
            camera: CameraSettings {
                width_px: 640,
                height_px: 480,
                frame_rate_hz: 15.0,
                jpeg_quality: 80,
                exposure: None,
            },
            images: StereoImages::Pair {
                left_jpeg: vec![0xFF, 0xD8, 1, 2, 3],
                right_jpeg: vec![0xFF, 0xD8, 4],
            },
        }
    }

    #[test]
    fn header_layout_is_magic_version_kind() {
        let bytes = encode(&frame());
        assert_eq!(&bytes[..4], b"SFLW");
        assert_eq!(u16::from_le_bytes([bytes[4], bytes[5]]), SCHEMA_VERSION);
        assert_eq!(bytes[6], MessageKind::StereoFrame as u8);
    }

    #[test]
    fn skew_is_right_minus_left() {
        assert_eq!(frame().capture_skew_ns(), 750);
    }

    #[test]
    fn encoding_string_names_kind_and_version() {
        assert_eq!(
            MessageKind::TargetEstimate.encoding(),
            "application/x-bincode;TargetEstimate/v2"
        );
    }

    #[test]
    fn too_short_payload_is_rejected_before_magic() {
        assert_eq!(
            decode::<StereoFrame>(b"SFL"),
            Err(WireError::TooShortForHeader { len: 3 })
        );
    }

    #[test]
    fn foreign_payload_is_rejected_by_magic() {
        let err = decode::<StereoFrame>(b"\xFF\xD8\xFF\xE0\x00\x10JFIF").unwrap_err();
        assert!(matches!(err, WireError::BadMagic { .. }), "{err}");
    }

    #[test]
    fn other_schema_version_is_rejected_with_both_versions() {
        let mut bytes = encode(&frame());
        bytes[4] = 9;
        let err = decode::<StereoFrame>(&bytes).unwrap_err();
        assert_eq!(err, WireError::UnsupportedVersion { found: 9 });
        assert!(err.to_string().contains("v9") && err.to_string().contains("v2"));
    }

    #[test]
    fn unknown_kind_tag_is_rejected() {
        let mut bytes = encode(&frame());
        bytes[6] = 200;
        assert_eq!(
            decode::<StereoFrame>(&bytes),
            Err(WireError::UnknownKind { tag: 200 })
        );
    }

    #[test]
    fn message_of_another_kind_is_rejected() {
        let bytes = encode(&frame());
        assert_eq!(
            decode::<TargetEstimate>(&bytes),
            Err(WireError::WrongKind {
                expected: MessageKind::TargetEstimate,
                found: MessageKind::StereoFrame
            })
        );
    }

    #[test]
    fn trailing_bytes_are_rejected() {
        let mut bytes = encode(&frame());
        bytes.extend_from_slice(&[0, 0, 0]);
        assert_eq!(
            decode::<StereoFrame>(&bytes),
            Err(WireError::TrailingBytes {
                kind: MessageKind::StereoFrame,
                extra: 3
            })
        );
    }

    #[test]
    fn every_truncation_is_rejected_as_truncated() {
        let bytes = encode(&frame());
        for cut in HEADER_LEN..bytes.len() {
            let err = decode::<StereoFrame>(&bytes[..cut]).unwrap_err();
            assert!(
                matches!(err, WireError::Truncated { .. }),
                "cut at {cut}: {err}"
            );
        }
    }

    #[test]
    fn a_message_over_16_mib_is_a_typed_error_not_a_panic() {
        let mut big = frame();
        big.images = StereoImages::Left(vec![7; MAX_BODY_BYTES + 1]);
        let err = try_encode(&big).unwrap_err();
        assert!(
            matches!(
                err,
                WireError::TooLarge {
                    kind: MessageKind::StereoFrame,
                    body_bytes
                } if body_bytes > MAX_BODY_BYTES
            ),
            "{err}"
        );
        // The infallible form gives a payload every decoder refuses.
        let bytes = encode(&big);
        assert_eq!(bytes.len(), HEADER_LEN);
        assert!(matches!(
            decode::<StereoFrame>(&bytes),
            Err(WireError::Truncated { .. })
        ));
        // Just under the limit still encodes and decodes.
        let mut fits = frame();
        fits.images = StereoImages::Left(vec![7; MAX_BODY_BYTES - 1024]);
        let bytes = try_encode(&fits).expect("fits");
        assert_eq!(decode::<StereoFrame>(&bytes).expect("decodes"), fits);
    }

    #[test]
    fn hostile_length_prefix_does_not_allocate() {
        // robot_id length prefix claims ~2^64 bytes.
        let mut bytes = encode(&frame())[..HEADER_LEN].to_vec();
        bytes.extend_from_slice(&[0xFF; 9]);
        assert!(decode::<StereoFrame>(&bytes).is_err());
    }

    fn arb_images() -> impl Strategy<Value = StereoImages> {
        let jpeg = proptest::collection::vec(any::<u8>(), 0..256);
        prop_oneof![
            (jpeg.clone(), jpeg.clone()).prop_map(|(left_jpeg, right_jpeg)| StereoImages::Pair {
                left_jpeg,
                right_jpeg
            }),
            jpeg.clone().prop_map(StereoImages::Left),
            jpeg.prop_map(StereoImages::Right),
        ]
    }

    prop_compose! {
        fn arb_frame()(robot_id in "[a-z0-9-]{1,12}", run_id: u64, sequence: u64, left_capture_ns: u64,
                       right_capture_ns: u64, width_px: u32, height_px: u32, frame_rate_hz: f32,
                       jpeg_quality: u8, exposure: Option<f32>, images in arb_images()) -> StereoFrame {
            StereoFrame { robot_id, run_id, sequence, left_capture_ns, right_capture_ns,
                camera: CameraSettings { width_px, height_px, frame_rate_hz, jpeg_quality, exposure }, images }
        }
    }

    fn arb_state() -> impl Strategy<Value = TrackState> {
        prop_oneof![
            Just(TrackState::Tracking),
            Just(TrackState::Coasting),
            Just(TrackState::Lost),
            Just(TrackState::Searching),
            Just(TrackState::NoTemplate)
        ]
    }

    prop_compose! {
        fn arb_estimate()(robot_id in "[a-z0-9-]{1,12}", run_id: u64, frame_sequence: u64, capture_ns: u64,
                          state in arb_state(), range_m: f64, bearing_rad: f64, sigma_range_m: f64,
                          sigma_bearing_rad: f64, similarity: f64, ambiguous: bool,
                          method in prop_oneof![Just(RangeMethod::Centre), Just(RangeMethod::Keypoints), Just(RangeMethod::Predicted)],
                          t in proptest::array::uniform8(any::<f32>())) -> TargetEstimate {
            TargetEstimate { robot_id, run_id, frame_sequence, capture_ns, state, range_m, bearing_rad,
                sigma_range_m, sigma_bearing_rad, similarity, ambiguous, range_method: method,
                timings: StageTimings { jpeg_decode_ms: t[0], preprocess_ms: t[1], inference_ms: t[2],
                    pose_decode_ms: t[3], identify_ms: t[4], fusion_ms: t[5], tracking_ms: t[6], total_ms: t[7] } }
        }
    }

    prop_compose! {
        fn arb_status()(robot_id in "[a-z0-9-]{1,12}", run_id: u64, stamp_ns: u64, p in proptest::array::uniform3(any::<f64>()),
                        v in proptest::array::uniform4(any::<f64>()), battery_v: f64, flags in proptest::array::uniform5(any::<bool>()),
                        bumpers: u16, controller in prop_oneof![Just(ControllerState::Idle), Just(ControllerState::Following),
                            Just(ControllerState::Searching), Just(ControllerState::SafetyStop), Just(ControllerState::EStopped)],
                        stop_reason in proptest::option::of(prop_oneof![Just(StopReason::NoFreshEstimate), Just(StopReason::ClockBackwards),
                            Just(StopReason::SipSilence), Just(StopReason::EstopOperator)])) -> RobotStatus {
            RobotStatus { robot_id, run_id, stamp_ns, pose: Pose2D { x_m: p[0], y_m: p[1], theta_rad: p[2] },
                velocity: Twist2D { linear_m_per_s: v[0], angular_rad_per_s: v[1] },
                commanded: Twist2D { linear_m_per_s: v[2], angular_rad_per_s: v[3] },
                battery_v, stall_left: flags[0], stall_right: flags[1], bumpers, motors_enabled: flags[2],
                hardware_estop: flags[3], link_up: flags[4], controller, stop_reason }
        }
    }

    prop_compose! {
        fn arb_command()(robot_id in "[a-z0-9-]{1,12}", operator in ".{0,16}", issued_ns: u64,
                         action in prop_oneof![Just(CommandAction::StartFollowing), Just(CommandAction::StopFollowing),
                            any::<Option<u32>>().prop_map(|person_index| CommandAction::EnrollTarget { person_index }),
                            (any::<Option<u32>>(), any::<u64>(), any::<u64>()).prop_map(|(person_index, run_id, frame_sequence)| CommandAction::EnrollTargetInFrame { person_index, run_id, frame_sequence }),
                            Just(CommandAction::EStop), Just(CommandAction::ClearEStop)]) -> Command {
            Command { robot_id, operator, issued_ns, action }
        }
    }

    prop_compose! {
        fn arb_telemetry()(node in "[a-z-]{1,16}", robot_id in "[a-z0-9-]{1,12}", stamp_ns: u64,
                           counters in proptest::collection::btree_map("[a-z_]{1,8}", any::<u64>(), 0..6),
                           gauges in proptest::collection::btree_map("[a-z_]{1,8}", any::<f64>(), 0..6)) -> Telemetry {
            Telemetry { node, robot_id, stamp_ns, counters, gauges }
        }
    }

    /// Float fields may hold NaN, which is never equal to itself; compare the
    /// re-encoded bytes instead, which is exactly "survives the wire intact".
    fn assert_round_trip<M: WireMessage + std::fmt::Debug>(m: &M) {
        let bytes = encode(m);
        let back: M = decode(&bytes).unwrap();
        assert_eq!(encode(&back), bytes);
        assert!(AnyMessage::decode(&bytes).is_ok());
    }

    proptest! {
        #[test]
        fn stereo_frames_round_trip(m in arb_frame()) { assert_round_trip(&m); }
        #[test]
        fn estimates_round_trip(m in arb_estimate()) { assert_round_trip(&m); }
        #[test]
        fn statuses_round_trip(m in arb_status()) { assert_round_trip(&m); }
        #[test]
        fn commands_round_trip(m in arb_command()) { assert_round_trip(&m); }
        #[test]
        fn telemetry_round_trips(m in arb_telemetry()) { assert_round_trip(&m); }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            let _ = AnyMessage::decode(&bytes);
        }

        #[test]
        fn random_bodies_behind_a_valid_header_never_panic(tag in 1u8..=5, body in proptest::collection::vec(any::<u8>(), 0..512)) {
            let mut bytes = MAGIC.to_vec();
            bytes.extend_from_slice(&SCHEMA_VERSION.to_le_bytes());
            bytes.push(tag);
            bytes.extend_from_slice(&body);
            let _ = AnyMessage::decode(&bytes);
        }

        #[test]
        fn flipped_bytes_never_panic(m in arb_frame(), index: usize, value: u8) {
            let mut bytes = encode(&m);
            let i = index % bytes.len();
            bytes[i] = value;
            let _ = AnyMessage::decode(&bytes);
        }
    }
}
