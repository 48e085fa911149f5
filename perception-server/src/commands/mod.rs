//! One module per subcommand: its clap arguments and its `run`. The binary
//! only dispatches; everything a command does is here or deeper in the library.

pub mod bench;
pub mod calibrate;
pub mod enroll;
pub mod identify;
pub mod locate;
pub mod progress;
pub mod record;
pub mod replay;
pub mod report;
pub mod run;
