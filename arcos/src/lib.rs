//! The ARCOS client-server protocol of Pioneer robots, as pure logic.
//!
//! No I/O here: [`packet`] frames and deframes bytes, [`command`] builds and
//! reads client commands, [`sip`] decodes the robot's server information
//! packets and unwraps odometry, [`info`] handles the SYNC2 identity and the
//! CONFIG packet. The robot agent's driver (`robot_agent::pioneer`), the
//! simulated Pioneer (`sf_sim_pioneer`) and the fuzz target
//! (`robot-agent/fuzz`) all build on this crate, so they cannot disagree on
//! a byte. It depends on nothing but `thiserror`.

pub mod command;
pub mod info;
pub mod packet;
pub mod sip;

pub use command::{Argument, ClientCommand, Command};
pub use info::{RobotConfigPacket, RobotIdentity};
pub use packet::{checksum, encode_frame, DecodeStats, Decoder, Packet};
pub use sip::{ConvFactors, OdomPose, OdometryTracker, Sip, SonarReading};
