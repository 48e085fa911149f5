//! `perception-server run --config server.toml`: serve robots over zenoh.
//!
//! Subscribes to `follow/*/stereo`, answers each processed frame with a
//! `TargetEstimate` on `follow/<robot>/target`, publishes telemetry and a
//! liveliness token per robot, and enrols targets live (`EnrollTarget`
//! commands on `follow/<robot>/cmd`, or a query on `follow/<robot>/enroll`).
//! Runs until SIGINT or SIGTERM.

use std::path::PathBuf;

use anyhow::Context as _;

use crate::server::{service, ServerConfig};

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The server's TOML config (deploy/config/server.toml is an example);
    /// without it every setting is its default.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also listen on this zenoh endpoint (e.g. `tcp/127.0.0.1:7447`).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Also connect to this zenoh endpoint.
    #[arg(long)]
    pub connect: Vec<String>,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut config = match &args.config {
        Some(path) => ServerConfig::load(path)
            .with_context(|| format!("loading the server config {}", path.display()))?,
        None => ServerConfig::default(),
    };
    config.zenoh.listen.extend(args.listen);
    config.zenoh.connect.extend(args.connect);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("perception-io")
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let result = runtime.block_on(async move {
        service::serve(config, shutdown_signal())
            .await
            .context("perception server")
    });
    // A stuck worker thread is never joined; nothing else may hold the exit.
    runtime.shutdown_timeout(std::time::Duration::from_secs(2));
    result
}

/// Completes on SIGINT or SIGTERM (every long-running command stops on it).
pub(crate) async fn shutdown_signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut terminate) => {
                tokio::select! {
                    _ = interrupt => {}
                    _ = terminate.recv() => {}
                }
            }
            Err(_) => {
                let _ = interrupt.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = interrupt.await;
    }
}
