//! One module per `sf-sim` subcommand: its clap arguments and its `run`. The
//! binary only dispatches.

pub mod masks;
pub mod pioneer;
pub mod scene;
