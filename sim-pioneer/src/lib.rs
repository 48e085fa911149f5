//! A simulated Pioneer P3-AT that speaks ARCOS.
//!
//! [`robot`] is the model itself, pure and clocked by its caller (for the
//! closed-loop simulation, which reads the true pose); [`runner`] serves it on
//! the master side of a pseudo-terminal ([`pty`]) whose slave the real
//! driver opens exactly as it would open the robot's port, on a
//! [`clock::SimClock`] (the wall clock, or virtual time that lock-step runs
//! pause).
//!
//! This crate depends on the protocol crate (`sf_arcos`) and never on the
//! robot agent: the agent's driver tests run against it, and the simulation
//! crate (`sf_sim`) builds the closed loop on top of both.

pub mod clock;
pub mod pty;
pub mod robot;
pub mod runner;

pub use clock::{PauseLedger, SimClock};
pub use pty::{open_pty, PtyMaster};
pub use robot::{
    Faults, OdometryErrors, SimConfig, SimLinkState, SimRobot, SimSnapshot, SonarScene,
};
pub use runner::{PtySim, SimHandle, SimRunner};
