//! The ARCOS client-server protocol of Pioneer robots, as pure logic.
//!
//! No I/O here: [`packet`] frames and deframes bytes, [`command`] builds and
//! reads client commands, [`sip`] decodes the robot's server information
//! packets and unwraps odometry, [`info`] handles the SYNC2 identity and the
//! CONFIG packet. The driver ([`crate::pioneer`]) and the simulator
//! ([`crate::sim`]) both build on these, so they cannot disagree on a byte.

pub mod command;
pub mod info;
pub mod packet;
pub mod sip;

pub use command::{Argument, ClientCommand, Command};
pub use info::{RobotConfigPacket, RobotIdentity};
pub use packet::{checksum, encode_frame, DecodeStats, Decoder, Packet};
pub use sip::{ConvFactors, OdomPose, OdometryTracker, Sip, SonarReading};
