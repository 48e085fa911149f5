//! `perception-server`: thin command-line wiring over the `perception_server` library.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "perception-server",
    version,
    about = "stereo-follow's offboard perception"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the build's wire schema version.
    Version,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Version => {
            println!(
                "perception-server {} (wire schema v{})",
                env!("CARGO_PKG_VERSION"),
                sf_shared::wire::SCHEMA_VERSION
            );
            ExitCode::SUCCESS
        }
    }
}
