//! The perception server: finds people in each camera image, identifies the
//! target, fuses the two views into range and bearing, and tracks it.

pub mod detect;
pub mod fusion;
pub mod pose;
pub mod track;
