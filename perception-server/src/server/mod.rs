//! The perception service: stereo frames in over zenoh, target estimates out.
//!
//! [`config`] is the server's TOML file. [`detector`] is the seam around
//! the pose network (ONNX Runtime, or scripted detections in tests).
//! [`pipeline`] is what happens to one
//! frame of one robot (decode, detect both views as one batch, identify in
//! each view, correct skew, fuse, track), with no zenoh in it, so the
//! offline `locate` command and the tests run exactly the server's code.
//! [`service`] is the I/O shell: subscriptions, the newest-frame-per-robot
//! inbox, the worker thread, publishing, telemetry, liveliness and live
//! enrolment.

pub mod admission;
pub mod config;
pub mod detector;
pub mod jpeg_guard;
pub mod ownership;
pub mod people;
pub mod pipeline;
#[cfg(test)]
mod pipeline_tests;
pub mod service;

pub use config::{ServerConfig, ServerSection};
pub use detector::{OnnxPose, PoseDetector, ScriptedDetector};
pub use pipeline::{FrameError, Perception, RobotState};
