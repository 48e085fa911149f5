//! A simulated Pioneer P3-AT that speaks ARCOS.
//!
//! [`robot`] is the model itself, pure and clocked by its caller (for the
//! closed-loop simulation, which reads the true pose); [`runner`] serves it on
//! a byte link, normally a pseudo-terminal that the real serial driver opens
//! exactly as it would open the robot's port, on a [`clock::SimClock`] (the
//! wall clock, or virtual time that lock-step runs pause); [`frame_faults`]
//! damages camera frames on their way to the perception server.

pub mod clock;
pub mod frame_faults;
pub mod robot;
pub mod runner;

pub use clock::{PauseLedger, SimClock};
pub use frame_faults::{CorruptFrames, FrameDamage};
pub use robot::{Faults, SimConfig, SimLinkState, SimPose, SimRobot, SimSnapshot};
pub use runner::{PtySim, SimHandle, SimRunner};
