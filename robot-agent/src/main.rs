//! `robot-agent`: thin command-line wiring over the `robot_agent` library.

use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use sf_shared::config::ZenohSettings;

#[derive(Debug, Parser)]
#[command(
    name = "robot-agent",
    version,
    about = "stereo-follow's process on the robot"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print every sample under a key expression as one JSON line (binary messages decoded).
    Tap {
        /// Key expression, e.g. 'follow/**'.
        #[arg(default_value = "follow/**")]
        key_expr: String,
        /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
        #[arg(short = 'e', long = "connect")]
        connect: Vec<String>,
        /// Endpoint to listen on (repeatable).
        #[arg(short = 'l', long = "listen")]
        listen: Vec<String>,
        /// zenoh JSON5 config file.
        #[arg(short = 'c', long = "config")]
        config: Option<std::path::PathBuf>,
        /// Stop after this many samples.
        #[arg(long)]
        count: Option<u64>,
        /// Also print liveliness tokens (nodes coming and going) under the key expression.
        #[arg(long)]
        liveliness: bool,
    },
    /// Manual test tool: drive the robot at a fixed speed for a while, printing SIPs.
    Drive(robot_agent::commands::drive::Args),
    /// The agent: capture, stream, follow.
    Run(robot_agent::commands::run::Args),
}

fn main() -> ExitCode {
    sf_shared::cli::init_logging();
    let cli = Cli::parse();
    sf_shared::cli::run_async("robot-agent", run(cli))
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Tap {
            key_expr,
            connect,
            listen,
            config,
            count,
            liveliness,
        } => {
            let settings = ZenohSettings {
                config_file: config,
                listen,
                connect,
                ..ZenohSettings::default()
            };
            let session = sf_shared::session::open(&settings).await?;
            let subscriber = session
                .declare_subscriber(key_expr.as_str())
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("subscribing to {key_expr}"))?;
            let alive = if liveliness {
                Some(
                    session
                        .liveliness()
                        .declare_subscriber(key_expr.as_str())
                        .history(true)
                        .await
                        .map_err(|e| anyhow::anyhow!("{e}"))
                        .with_context(|| format!("subscribing to liveliness {key_expr}"))?,
                )
            } else {
                None
            };
            eprintln!("robot-agent tap: subscribed to {key_expr}");
            let mut tap = robot_agent::tap::Tap::new();
            let mut seen = 0u64;
            loop {
                let line = tokio::select! {
                    sample = subscriber.recv_async() => {
                        let Ok(sample) = sample else { break };
                        let payload = sample.payload().to_bytes();
                        tap.line(
                            sample.key_expr().as_str(),
                            &sample.encoding().to_string(),
                            &payload,
                            sf_shared::monotonic_now(),
                        )
                    }
                    Some(Ok(token)) = async {
                        match &alive {
                            Some(alive) => Some(alive.recv_async().await),
                            None => None,
                        }
                    } => robot_agent::tap::liveliness_line(
                        token.key_expr().as_str(),
                        token.kind() == zenoh::sample::SampleKind::Put,
                    ),
                };
                println!("{line}");
                seen += 1;
                if count.is_some_and(|n| seen >= n) {
                    break;
                }
            }
            Ok(())
        }
        Command::Drive(args) => robot_agent::commands::drive::run(args).await,
        Command::Run(args) => robot_agent::commands::run::run(args).await,
    }
}
