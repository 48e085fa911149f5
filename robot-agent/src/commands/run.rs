//! `robot-agent run`: the agent on the robot.
//!
//! Loads `agent.toml` (every key optional), applies the command-line
//! overrides, opens zenoh, starts the Pioneer driver on the serial port (a
//! robot's, or the pseudo-terminal of `sf-sim pioneer --link PATH`), the
//! camera source, and the control loop, until SIGINT/SIGTERM or `--for` runs
//! out. The simulated cameras (`camera.source = "sim"`) exist only in the
//! simulator: `sf-sim run` runs this same agent loop against them.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context as _;

use super::drive::parse_duration;
use crate::agent::{run_agent, AgentConfig};
use crate::capture::sources::open_configured;
use crate::capture::{SourceKind, StereoSource};
use crate::pioneer::{PioneerHandle, SerialOpener};

/// Camera sources on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CameraArg {
    /// Two V4L2 webcams (`--left/--right` are device paths).
    V4l2,
    /// Two video files.
    VideoFiles,
    /// Two image folders (or one, with `--left-prefix/--right-prefix`).
    ImageFolders,
    /// No cameras.
    None,
}

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Agent config (TOML); defaults apply to every key it leaves out.
    #[arg(short = 'c', long)]
    pub config: Option<PathBuf>,
    /// Robot id (overrides `robot_id`).
    #[arg(long)]
    pub robot_id: Option<String>,
    /// Camera source (overrides `camera.source`).
    #[arg(long, value_enum)]
    pub camera: Option<CameraArg>,
    /// Left camera device, video file or folder (overrides `camera.left`).
    #[arg(long)]
    pub left: Option<PathBuf>,
    /// Right camera device, video file or folder (overrides `camera.right`).
    #[arg(long)]
    pub right: Option<PathBuf>,
    /// Image folders: left file-name prefix.
    #[arg(long)]
    pub left_prefix: Option<String>,
    /// Image folders: right file-name prefix.
    #[arg(long)]
    pub right_prefix: Option<String>,
    /// Serial port of the robot (overrides `pioneer.port`).
    #[arg(long)]
    pub port: Option<PathBuf>,
    /// zenoh endpoint to connect to (repeatable; overrides `zenoh.connect`).
    #[arg(short = 'e', long = "connect")]
    pub connect: Vec<String>,
    /// zenoh endpoint to listen on (repeatable; overrides `zenoh.listen`).
    #[arg(short = 'l', long = "listen")]
    pub listen: Vec<String>,
    /// zenoh JSON5 config file (overrides `zenoh.config_file`).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Stop after this long (e.g. `30s`); default: until SIGINT/SIGTERM.
    #[arg(long = "for", value_parser = parse_duration)]
    pub run_for: Option<Duration>,
}

fn load_config(args: &Args) -> anyhow::Result<AgentConfig> {
    use sf_shared::config::Validate as _;
    let mut cfg: AgentConfig = match &args.config {
        Some(path) => sf_shared::config::load_toml(path)?,
        None => AgentConfig::default(),
    };
    if let Some(id) = &args.robot_id {
        cfg.robot_id = id.clone();
    }
    if let Some(camera) = args.camera {
        cfg.camera.source = match camera {
            CameraArg::V4l2 => SourceKind::V4l2,
            CameraArg::VideoFiles => SourceKind::VideoFiles,
            CameraArg::ImageFolders => SourceKind::ImageFolders,
            CameraArg::None => SourceKind::None,
        };
    }
    if let Some(left) = &args.left {
        cfg.camera.left = Some(left.clone());
    }
    if let Some(right) = &args.right {
        cfg.camera.right = Some(right.clone());
    }
    if let Some(prefix) = &args.left_prefix {
        cfg.camera.left_prefix = prefix.clone();
    }
    if let Some(prefix) = &args.right_prefix {
        cfg.camera.right_prefix = prefix.clone();
    }
    if let Some(port) = &args.port {
        cfg.pioneer.port = port.clone();
    }
    if !args.connect.is_empty() {
        cfg.zenoh.connect = args.connect.clone();
    }
    if !args.listen.is_empty() {
        cfg.zenoh.listen = args.listen.clone();
    }
    if let Some(file) = &args.zenoh_config {
        cfg.zenoh.config_file = Some(file.clone());
    }
    cfg.validate("")
        .context("the configuration after command-line overrides")?;
    Ok(cfg)
}

fn open_source(cfg: &AgentConfig) -> anyhow::Result<Option<Box<dyn StereoSource>>> {
    match cfg.camera.source {
        SourceKind::None => Ok(None),
        SourceKind::Sim => anyhow::bail!(
            "camera.source = \"sim\" is the simulator's camera: run the agent in simulation with `sf-sim run`"
        ),
        _ => Ok(Some(
            open_configured(&cfg.camera).context("opening the cameras")?,
        )),
    }
}

/// Resolves on Ctrl-C (SIGINT), SIGTERM, or after `run_for`: how a node's
/// run ends (the simulator's `sf-sim run` uses it too).
pub async fn shutdown_signal(run_for: Option<Duration>) {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).ok();
    let term_wait = async {
        match term.as_mut() {
            Some(t) => {
                t.recv().await;
            }
            None => std::future::pending::<()>().await,
        }
    };
    let timer = async {
        match run_for {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        () = term_wait => {}
        () = timer => {}
    }
}

/// Runs the command.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let cfg = load_config(&args)?;
    let handle = PioneerHandle::spawn(
        Box::new(SerialOpener {
            path: cfg.pioneer.port.clone(),
        }),
        &cfg.pioneer,
    )
    .with_context(|| {
        format!(
            "starting the Pioneer driver on {}",
            cfg.pioneer.port.display()
        )
    })?;
    // Not fatal: the driver keeps trying, and the agent holds the robot
    // still (and says so in its status) until the link is up.
    if let Err(err) = handle.wait_for_link(Duration::from_secs(10)).await {
        eprintln!("robot-agent: {err}; continuing, the driver keeps retrying");
    }
    let source = open_source(&cfg)?;
    let session = sf_shared::session::open(&cfg.zenoh)
        .await
        .context("opening the zenoh session")?;
    eprintln!(
        "robot-agent {}: running (camera {:?}); Ctrl-C stops",
        cfg.robot_id, cfg.camera.source
    );
    let summary = run_agent(
        cfg,
        session,
        Box::new(handle),
        source,
        shutdown_signal(args.run_for),
    )
    .await?;
    eprintln!(
        "robot-agent: stopped in {:?}; estimates used {}, refused {}, safety stops {}{}",
        summary.final_state,
        summary.controller.estimates_accepted,
        summary.controller.estimates_rejected,
        summary.controller.safety_stops,
        summary
            .capture
            .map(|c| format!(
                "; pairs {} published {} dropped {} max skew {:.1} ms",
                c.pairs,
                c.published,
                c.dropped,
                c.max_abs_skew_ns as f64 / 1e6
            ))
            .unwrap_or_default()
    );
    Ok(())
}
