//! One module per subcommand: its clap arguments and its `run`. The binary
//! only dispatches; everything a command does is here or deeper in the library.

pub mod drive;
pub mod run;
