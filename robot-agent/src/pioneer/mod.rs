//! The Pioneer 3-AT serial driver.
//!
//! * [`link`]: the byte transport ([`RobotLink`]): the real serial port, or
//!   a pseudo-terminal that the simulated Pioneer serves (`sf_sim_pioneer`).
//! * [`driver`]: [`Pioneer`], the ARCOS client (handshake, left-open
//!   recovery, state reflection with keepalive, SIP decoding, reconnect,
//!   shutdown), blocking and poll-driven.
//! * [`handle`]: [`PioneerHandle`], the driver on its own thread for tokio
//!   programs.
//! * [`config`] and [`status`]: its settings and what it reports.
//!
//! The protocol itself (framing, commands, SIP layout) is in the `sf_arcos` crate.

pub mod config;
pub mod driver;
pub mod handle;
pub mod link;
pub mod status;

pub use config::PioneerConfig;
pub use driver::{Pioneer, PioneerError};
pub use handle::PioneerHandle;
pub use link::{LinkOpener, RobotLink, SerialLink, SerialOpener};
pub use status::PioneerStatus;
