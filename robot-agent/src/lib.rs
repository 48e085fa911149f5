//! The robot agent: everything that runs on the robot's own computer.
//!
//! It stays light: it captures and compresses the stereo pair, streams it to
//! the perception server, and turns the returned range and bearing into
//! Pioneer motion. Pure logic (packets, control) lives in modules without I/O;
//! the serial port, cameras and zenoh sit at the edges.

pub mod agent;
pub mod arcos;
pub mod capture;
pub mod commands;
pub mod control;
pub mod pioneer;
pub mod report;
pub mod scene;
pub mod sim;
pub mod tap;
