//! The Pioneer 3-AT serial driver.
//!
//! * [`link`]: the byte transport ([`RobotLink`]): the real serial port, or
//!   the master side of a pseudo-terminal for the simulator.
//! * [`driver`]: [`Pioneer`], the ARCOS client (handshake, left-open
//!   recovery, state reflection with keepalive, SIP decoding, reconnect,
//!   shutdown), blocking and poll-driven.
//! * [`handle`]: [`PioneerHandle`], the driver on its own thread for tokio
//!   programs.
//! * [`config`] and [`status`]: its settings and what it reports.
//!
//! The protocol itself (framing, commands, SIP layout) is in [`crate::arcos`].

pub mod config;
pub mod driver;
pub mod handle;
pub mod link;
pub mod status;

pub use config::PioneerConfig;
pub use driver::{Pioneer, PioneerError};
pub use handle::PioneerHandle;
pub use link::{open_pty, LinkOpener, PtyMaster, RobotLink, SerialLink, SerialOpener};
pub use status::PioneerStatus;
