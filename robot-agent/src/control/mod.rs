//! Follow control: pure logic, no I/O, clocked by its caller.
//!
//! The agent feeds the [`FollowController`] what it learns (operator
//! commands, target estimates, the perception server's liveliness, odometry
//! and safety flags from the base) and asks it, once per control tick, for
//! the velocity to command. Every input carries its own time in nanoseconds
//! since the Unix epoch, so tests drive the controller with a scripted clock.
//!
//! Layers, each with its own unit tests:
//! - [`pid`]: one PID loop with output limits and anti-windup;
//! - [`odometry`]: a short pose history; with `sf_shared::se2`'s rigid
//!   transforms it is what moves a target seen at capture time into the
//!   robot's frame now (latency compensation);
//! - [`limits`]: acceleration (slew) limiting;
//! - [`controller`]: the state machine (idle, following, searching, safety
//!   stop, e-stop) and the safety rules;
//! - [`target_motion`]: a constant-velocity Kalman filter of the person in
//!   the odometry frame; [`pursuit`]: the feed-forward and stop plan on it;
//! - [`config`]: gains, limits and timeouts, validated with the key named.

pub mod config;
pub mod controller;
pub mod limits;
pub mod odometry;
pub mod pid;
pub mod pursuit;
pub mod target_motion;

pub use config::{FollowConfig, PidGains};
pub use controller::{BaseFeedback, ControlOutput, FollowController, StopReason};
pub use odometry::PoseHistory;
pub use pid::Pid;
