//! Recordings of the bus as MCAP files that open in Foxglove, written and
//! read in one place (issues 9 and 14): `perception-server record` and
//! `replay`, and `sf-sim run`, write them with [`McapWriter`]; both
//! reports (`perception-server report`, `sf-sim report`) read them with
//! [`Recording`].
//!
//! Conventions, for every writer and reader of our recordings:
//!
//! | topic | schema (`jsonschema`) | message (`json`) |
//! |---|---|---|
//! | the zenoh key, e.g. `follow/<r>/target` | `sf.<Kind>` | the message's JSON view ([`sf_shared::tap`]) |
//! | `follow/<r>/stereo/left`, `.../right` | `foxglove.CompressedImage` | a stereo frame's JPEG, base64, byte for byte |
//! | an `image/jpeg` key (the preview) | `foxglove.CompressedImage` | the JPEG |
//! | `follow/<r>/target/replay` | `sf.TargetEstimate` | an estimate made by `perception-server replay` |
//! | `follow/<r>/people` | `sf.PeopleFrame` | the people JSON as published |
//! | `follow/<r>/truth` (a simulated run only) | `sf.Truth` | a [`TruthLine`]: where everyone really was at one rendered frame |
//! | the live view's topics (`/camera/left/image`, `/scene`, ...) | theirs ([`sf_foxglove_view::channels`]: protobuf `foxglove.*`, JSON `sf.*`) | what `operator-console` serves live |
//!
//! `record` writes the view topics of one robot (`--view-robot`, or the
//! first one recorded) through [`sf_foxglove_view::View`], the code the live
//! Foxglove server runs, so a recording opens in Foxglove with the same
//! layout (deploy/foxglove/layout.json) as the live run. They start with
//! `/`, bus keys never do; the reader skips them ([`is_view_topic`]).
//!
//! Log time is when the recorder received the sample; publish time is the
//! message's own stamp (capture time of a frame or an estimate). A stereo
//! frame's view carries every field but the images, and its images follow it
//! on the two image topics with the capture times as publish times, so
//! [`read`] rebuilds the exact [`StereoFrame`](sf_shared::wire::StereoFrame)
//! without storing its JPEGs twice. A template the run was served with may be
//! attached as `template/<robot>.json` (media type `application/json`).
//! Chunks are uncompressed: JPEGs do not compress and no C codec is built.
//! The `json/` mirror keys are never recorded: they repeat the binary streams.

pub mod read;
pub mod schema;
pub mod truth;
pub mod write;

pub use read::{Decoded, Entry, RecordedEstimate, RecordedStatus, Recording};
pub use truth::{FrameRecord, PersonFrame, TruthLine};
pub use write::{McapWriter, SampleOutcome};

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file could not be opened, created or read.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What the OS said.
        cause: std::io::Error,
    },
    /// The MCAP library refused the file (not MCAP, truncated, corrupt).
    #[error("not a readable MCAP file ({context}): {cause}")]
    Mcap {
        /// Where in the file, or what we were doing.
        context: String,
        /// The library's complaint.
        cause: mcap::McapError,
    },
    /// A message on one of our topics that does not read as what its schema says.
    #[error("message {index} on {topic}: {reason}")]
    BadMessage {
        /// Topic.
        topic: String,
        /// Index of the message in the file (0-based).
        index: u64,
        /// What is wrong.
        reason: String,
    },
}

impl RecordingError {
    /// An [`RecordingError::Mcap`] maker for `map_err`, saying what was being done.
    pub fn mcap(context: impl Into<String>) -> impl FnOnce(mcap::McapError) -> Self {
        let context = context.into();
        move |cause| RecordingError::Mcap { context, cause }
    }
}

/// Whether `topic` is one of the Foxglove view's (they start with `/`,
/// zenoh keys cannot).
pub fn is_view_topic(topic: &str) -> bool {
    topic.starts_with('/')
}

/// The topic of a stereo frame's image: `<stereo key>/left` or `/right`.
pub fn image_topic(stereo_key: &str, left: bool) -> String {
    format!("{stereo_key}/{}", if left { "left" } else { "right" })
}

/// Where `replay` writes its estimates: `<target key>/replay`.
pub fn replay_topic(target_key: &str) -> String {
    format!("{target_key}/{REPLAY_CHUNK}")
}

/// The last key chunk of a replayed estimate's topic.
pub const REPLAY_CHUNK: &str = "replay";

/// The last key chunk of a simulated run's truth (`follow/<r>/truth`).
pub const TRUTH_CHUNK: &str = "truth";

/// Where a simulated run writes its truth: `follow/<robot>/truth`.
pub fn truth_topic(robot: &str) -> String {
    format!("follow/{robot}/{TRUTH_CHUNK}")
}

/// The name of a template attachment: `template/<robot>.json`.
pub fn template_attachment(robot: &str) -> String {
    format!("template/{robot}.json")
}
