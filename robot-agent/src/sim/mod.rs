//! A simulated Pioneer P3-AT that speaks ARCOS.
//!
//! [`robot`] is the model itself, pure and clocked by its caller (for the
//! closed-loop simulation, which reads the true pose); [`runner`] serves it on
//! a byte link in real time, normally a pseudo-terminal that the real serial
//! driver opens exactly as it would open the robot's port.

pub mod robot;
pub mod runner;

pub use robot::{Faults, SimConfig, SimLinkState, SimPose, SimRobot, SimSnapshot};
pub use runner::{PtySim, SimHandle, SimRunner};
