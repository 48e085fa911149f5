//! `sf-sim`: thin command-line wiring over the `sf_sim` library.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "sf-sim",
    version,
    about = "stereo-follow's simulation: scenarios, simulated cameras and Pioneer, runs of the real agent, reports"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// A simulated Pioneer 3-AT speaking ARCOS on a pseudo-terminal.
    Pioneer(sf_sim::commands::pioneer::Args),
    /// Make the alpha masks of the built-in people (GrabCut seeded by the
    /// pose network's skeleton) into test-data/masks/; setup runs it.
    Masks(sf_sim::commands::masks::Args),
    /// The scene tools: check and render scenarios, run the agent in
    /// simulation (recording the run), build its report, send a command.
    #[command(flatten)]
    Scene(sf_sim::commands::scene::Action),
}

fn main() -> ExitCode {
    sf_shared::cli::init_logging();
    let cli = Cli::parse();
    sf_shared::cli::run_async("sf-sim", async {
        match cli.command {
            Command::Pioneer(args) => sf_sim::commands::pioneer::run(args).await,
            Command::Masks(args) => sf_sim::commands::masks::run(args),
            Command::Scene(action) => {
                sf_sim::commands::scene::run(sf_sim::commands::scene::Args { action }).await
            }
        }
    })
}
