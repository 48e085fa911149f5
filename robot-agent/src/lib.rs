//! The robot agent: everything that runs on the robot's own computer.
//!
//! It stays light: it captures and compresses the stereo pair, streams it to
//! the perception server, and turns the returned range and bearing into
//! Pioneer motion. Pure logic (control) lives in modules without I/O, the
//! ARCOS protocol in its own crate (`sf_arcos`); the serial port, cameras and
//! zenoh sit at the edges. Nothing of the simulation is linked in: the
//! simulator (`sf_sim`) depends on this crate, never the other way round.

pub mod agent;
pub mod capture;
pub mod clock;
pub mod commands;
pub mod control;
pub mod pioneer;
pub mod tap;
