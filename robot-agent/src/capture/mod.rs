//! Stereo capture: where image pairs come from, how they are stamped,
//! compressed and streamed.
//!
//! Every source implements [`StereoSource`]: real webcams through OpenCV's
//! V4L2 backend ([`sources::V4l2Stereo`]), a pair of video files
//! ([`sources::VideoFilePair`]), a pair of image folders
//! ([`sources::ImageFolderPair`]) and the simulated scene (`crate::scene`).
//! A source hands back both images as 8-bit BGR [`Mat`]s with the time each
//! was captured. Live cameras are *grabbed* one after the other before
//! either frame is decoded (*retrieved*), so the two exposures are as close
//! in time as two unsynchronised USB cameras allow; [`stats`] measures the
//! resulting skew and the frames a camera dropped.
//!
//! [`encode`] turns a pair into one [`sf_shared::wire::StereoFrame`] of two
//! JPEGs; [`stream`] runs the capture loop on its own thread and publishes
//! with congestion control `Drop` (a slow link drops old frames instead of
//! queueing them), skipping the JPEG work entirely while no subscriber
//! matches the key.

pub mod config;
pub mod encode;
pub mod sources;
pub mod stats;
pub mod stream;

use opencv::core::Mat;

pub use config::{CaptureConfig, SourceKind};
pub use encode::JpegEncoder;
pub use stats::CaptureStats;

/// One stereo capture: both images, 8-bit BGR, same size, each with its
/// capture time in ns since the Unix epoch (this machine's clock).
#[derive(Debug)]
pub struct CapturedPair {
    /// Left camera image (the reference eye).
    pub left: Mat,
    /// Right camera image.
    pub right: Mat,
    /// When the left frame was captured.
    pub left_capture_ns: u64,
    /// When the right frame was captured.
    pub right_capture_ns: u64,
}

/// Why a pair could not be produced.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// A device, file or folder could not be opened.
    #[error("cannot open {what}: {detail}")]
    Open {
        /// The device, file or folder.
        what: String,
        /// Why.
        detail: String,
    },
    /// A finite source (files, folders) has no more pairs.
    #[error("end of input: {0}")]
    EndOfStream(String),
    /// A camera returned no frame (unplugged, timed out).
    #[error("{what}: no frame: {detail}")]
    Grab {
        /// Which camera or file.
        what: String,
        /// What failed.
        detail: String,
    },
    /// The two images differ in size, or are not 8-bit BGR.
    #[error("bad image pair: {0}")]
    BadImage(String),
    /// JPEG encoding failed.
    #[error("JPEG encoding failed: {0}")]
    Encode(String),
    /// Any other OpenCV failure.
    #[error("OpenCV: {context}: {detail}")]
    OpenCv {
        /// What was being done.
        context: &'static str,
        /// OpenCV's message.
        detail: String,
    },
}

/// Maps an OpenCV error into a [`CaptureError`] with context.
pub(crate) fn cv(context: &'static str) -> impl Fn(opencv::Error) -> CaptureError {
    move |err| CaptureError::OpenCv {
        context,
        detail: err.message,
    }
}

/// A source of stereo pairs.
///
/// Contract: `next_pair` blocks until a pair is available (a live camera
/// paces itself; a file source returns immediately and the caller paces it),
/// returns both images at the configured size, and stamps each with the time
/// its frame was taken as closely as the source knows it. A source that
/// needs outside state (the simulated scene needs the robot's true pose)
/// takes a shared handle to it when constructed.
pub trait StereoSource: Send {
    /// The next pair.
    fn next_pair(&mut self) -> Result<CapturedPair, CaptureError>;

    /// What this is, for logs (`v4l2 /dev/video0 + /dev/video2`, ...).
    fn describe(&self) -> String;

    /// True when `next_pair` waits for the hardware's own frame clock; false
    /// when the caller must pace it to the configured rate.
    fn is_live(&self) -> bool {
        false
    }
}
