//! The perception service: stereo frames in over zenoh, target estimates out.
//!
//! [`config`] is the server's TOML file. [`pipeline`] is what happens to one
//! frame of one robot (decode, detect both views as one batch, identify in
//! each view, correct skew, fuse, track), with no zenoh in it, so the
//! offline `locate` command and the tests run exactly the server's code.
//! [`service`] is the I/O shell: subscriptions, the newest-frame-per-robot
//! inbox, the worker thread, publishing, telemetry, liveliness and live
//! enrolment.

pub mod admission;
pub mod config;
pub mod jpeg_guard;
pub mod ownership;
pub mod people;
pub mod pipeline;
pub mod service;

pub use config::{ServerConfig, ServerSection};
pub use pipeline::{FrameError, Perception, RobotState};
