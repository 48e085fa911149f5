//! `perception-server`: thin command-line wiring over the `perception_server` library.

use std::io::Write;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use perception_server::commands;
use perception_server::detect::{self, DetectArgs};

#[derive(Debug, Parser)]
#[command(
    name = "perception-server",
    version,
    about = "stereo-follow's offboard perception: pose, identification, stereo fusion"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Find people in one image or video frame (`VIDEO:FRAME_INDEX`).
    Detect(DetectArgs),
    /// Make a target template from one person in an image.
    Enroll(commands::enroll::Args),
    /// Compare every person in an image with a template.
    Identify(commands::identify::Args),
    /// Range and bearing of the target in one stereo pair.
    Locate(commands::locate::Args),
    /// Stereo calibration from chessboard pairs.
    Calibrate(commands::calibrate::Args),
    /// Serve robots over zenoh: stereo frames in, target estimates out.
    Run(commands::run::Args),
    /// Per-stage benchmark against the peer pipeline.
    Bench(commands::bench::Args),
    /// Record zenoh keys to an MCAP file (opens in Foxglove).
    Record(commands::record::Args),
    /// Feed a recorded run's stereo frames through the pipeline again.
    Replay(commands::replay::Args),
    /// Draw the distance-time plot of a recorded run.
    Report(commands::report::Args),
}

fn main() -> ExitCode {
    sf_shared::cli::init_logging();
    let cli = Cli::parse();
    let (name, result) = match cli.command {
        Command::Detect(args) => (
            "detect",
            detect::run(&args)
                .map_err(anyhow::Error::from)
                .and_then(print_line),
        ),
        Command::Enroll(args) => ("enroll", commands::enroll::run(args)),
        Command::Identify(args) => ("identify", commands::identify::run(args)),
        Command::Locate(args) => ("locate", commands::locate::run(args)),
        Command::Calibrate(args) => ("calibrate", commands::calibrate::run(args)),
        Command::Run(args) => ("run", commands::run::run(args)),
        Command::Bench(args) => ("bench", commands::bench::run(args)),
        Command::Record(args) => ("record", commands::record::run(args)),
        Command::Replay(args) => ("replay", commands::replay::run(args)),
        Command::Report(args) => ("report", commands::report::run(args)),
    };
    sf_shared::cli::exit_code(&format!("perception-server {name}"), result)
}

/// Prints a command's result; a reader that stops early (`| head`) is not an error.
fn print_line(text: String) -> anyhow::Result<()> {
    match writeln!(std::io::stdout(), "{text}") {
        Err(err) if err.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::from(err).context("cannot write the result"))
        }
        _ => Ok(()),
    }
}
