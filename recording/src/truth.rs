//! The truth a simulated run records: per rendered frame, where every person
//! and the robot really were ([`FrameRecord`]), one [`TruthLine`] per frame
//! on the recording's truth topic ([`crate::truth_topic`], schema
//! [`TRUTH_SCHEMA`]).
//!
//! The simulation's scene produces them and its report reads them; they are
//! defined here, with the format, so that the writer and the one reader
//! agree on them (`sf_sim::scene::truth` re-exports them).

use serde::{Deserialize, Serialize};

/// One person in one frame, as the world had them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PersonFrame {
    /// Index into the scenario's people (the report's list of people).
    pub person: usize,
    /// World floor position, metres.
    pub x_m: f64,
    /// World floor position, metres.
    pub y_m: f64,
    /// Depth along the optical axes, metres.
    pub range_m: f64,
    /// Left of the robot's centre, metres.
    pub left_m: f64,
    /// Floor distance from the robot's centre, metres.
    pub distance_m: f64,
    /// Visible enough in both eyes to be detected.
    pub visible: bool,
    /// Walking at this time.
    pub walking: bool,
}

/// The truth at one captured frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    /// Frame sequence number (as on the wire).
    pub sequence: u64,
    /// Scenario time of the left capture, seconds.
    pub t_s: f64,
    /// Robot's true pose: x, metres.
    pub robot_x_m: f64,
    /// Robot's true pose: y, metres.
    pub robot_y_m: f64,
    /// Robot's true heading, radians.
    pub robot_heading_rad: f64,
    /// Robot's true forward speed, m/s.
    pub robot_speed_mps: f64,
    /// Every person.
    pub people: Vec<PersonFrame>,
}

/// The schema name of the truth topic.
pub const TRUTH_SCHEMA: &str = "sf.Truth";

/// The truth of one rendered frame: one message on the truth topic (and,
/// before recordings, one line of the truth file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthLine {
    /// Capture time of the left image, ns since the Unix epoch, on the
    /// run's clock (lock-step: the virtual clock), as the server echoes it.
    pub capture_ns: u64,
    /// Wall-clock time the frame was taken, ns since the Unix epoch: the
    /// start of the capture-to-estimate latency, which is wall time in both
    /// clocks (absent in older files: then `capture_ns`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_ns: Option<u64>,
    /// Lock-step with a virtual latency: the virtual time from this frame's
    /// capture to its estimate reaching the controller, milliseconds (the
    /// report's latency then; absent in real time and in older files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub virtual_latency_ms: Option<f64>,
    /// The truth of that frame.
    pub frame: FrameRecord,
}
