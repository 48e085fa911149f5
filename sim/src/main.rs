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
    /// simulation, record a run, build its report, send a command.
    #[command(flatten)]
    Scene(sf_sim::commands::scene::Action),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
            Command::Masks(args) => sf_sim::commands::masks::run(args),
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(err) => {
            eprintln!("sf-sim: cannot start the async runtime: {err}");
            return ExitCode::from(2);
        }
    };
    let result = runtime.block_on(async {
        match cli.command {
            Command::Pioneer(args) => sf_sim::commands::pioneer::run(args).await,
            Command::Scene(action) => {
                sf_sim::commands::scene::run(sf_sim::commands::scene::Args { action }).await
            }
        }
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("sf-sim: {err:#}");
            ExitCode::from(2)
        }
    }
}
