//! The simulation of stereo-follow: everything that stands in for the world,
//! the robot's body and its cameras, around the real robot agent and the
//! real perception server.
//!
//! * [`scene`]: scenarios, real-photo people, the stereo renderer, and the
//!   rendered pair as the agent's camera; [`scene::truth`] is what each
//!   frame really showed.
//! * [`report`]: a run's truth and recorded events turned into numbers and
//!   plots (`report.json`, `range.png`, `trajectory.png`). It reads the
//!   scene's truth types; the scene never reads the report.
//! * [`clock`]: the lock-step virtual clock as the agent's
//!   [`robot_agent::agent::Clock`].
//! * [`frame_faults`]: damaged camera frames for fault runs.
//! * [`commands`]: the `sf-sim` subcommands, among them the closed loop
//!   (`sf-sim run`: the real agent against the simulated Pioneer of
//!   `sf_sim_pioneer` and the rendered cameras).
//!
//! This crate depends on the robot agent, never the other way round: the
//! robot's binary links none of it.

pub mod clock;
pub mod commands;
pub mod frame_faults;
pub mod report;
pub mod scene;

pub use frame_faults::{CorruptFrames, FrameDamage};
