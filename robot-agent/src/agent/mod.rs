//! The agent: capture and streaming, the follow controller, the base, and
//! zenoh, wired together.
//!
//! One control loop (tokio, `agent.control_rate_hz`) does, every tick:
//! drain operator commands, perception-server liveliness events and target
//! estimates into the [`FollowController`](crate::control::FollowController);
//! read the base's latest odometry and flags; step the controller; command
//! the base. Status goes out at `agent.status_rate_hz`, telemetry about once
//! a second. Capture runs on its own thread ([`crate::capture::stream`]).
//!
//! Nothing from outside can stop the loop: a payload that does not decode, a
//! command for another robot, an estimate that makes no sense are counted,
//! logged and dropped. The base's own driver thread reconnects a lost serial
//! link; until it is back the controller holds a safety stop.
//!
//! Time comes from a [`Clock`]: control runs on a monotonic clock, and wall
//! stamps (frames, the estimates that echo them) come back into it through
//! a measured offset ([`WallOffset`]); in lock-step simulation both are the
//! simulation's virtual clock ([`run_agent_with`]).
//!
//! A dead base driver thread ends the loop with [`AgentError::BaseDied`]:
//! the agent's liveliness token goes with it and the process exits non-zero,
//! so systemd restarts it.

pub mod base;
/// The clock lives at the crate root (the driver and capture take it too).
pub use crate::clock;
pub mod config;
pub mod run;

pub use crate::clock::{
    Clock, ControlTime, ManualClock, SharedClock, SystemClock, WallOffset, WallStep,
};
pub use base::{BaseReport, MobileBase};
pub use config::{AgentConfig, AgentSettings};
pub use run::{run_agent, run_agent_with, AgentError, AgentOptions, AgentSummary};
