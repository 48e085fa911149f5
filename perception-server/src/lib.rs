//! The perception server: finds people in each camera image, identifies the
//! target, fuses the two views into range and bearing, and tracks it.

pub mod calib;
pub mod commands;
pub mod detect;
pub mod fastpath;
pub mod fusion;
pub mod ident;
pub mod pose;
pub mod preview;
pub mod recording;
pub mod server;
pub mod track;
