//! `operator-console`: the operator's view of one robot, a zenoh node that
//! needs nothing on the robot (docs/operator.md).
//!
//! - a Foxglove WebSocket server (the official SDK's, default
//!   127.0.0.1:8765): both cameras, people annotations, a 3-D scene and the
//!   JSON views of every stream;
//! - the browser console (default 127.0.0.1:8080): the left view with each
//!   person outlined and numbered (click one to enrol them), Follow / Stop,
//!   a latched E-STOP, the robot's state and a distance-time chart.
//!
//! Commands go out as ordinary `Command`s on `follow/<robot>/cmd`, signed
//! `operator-console` (or `--operator`), like any other operator's.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context as _;
use clap::Parser;
use sf_shared::config::{RigConfig, ZenohSettings};
use sf_shared::keys::RobotKeys;
use sf_shared::publish::{declare_alive, StreamPublisher};
use sf_shared::wire::{Command, Telemetry};

mod http;
mod live;
mod state;

use live::{Channels, LiveOptions, Shared, NODE};
use state::ConsoleState;

/// The operator's Foxglove server and browser console for one robot.
#[derive(Debug, Parser)]
#[command(name = "operator-console", version)]
struct Args {
    /// Robot id to watch and command.
    #[arg(long)]
    robot: String,
    /// Endpoint to connect to (repeatable), e.g. tcp/ROBOT:7447.
    #[arg(short = 'e', long = "connect")]
    connect: Vec<String>,
    /// Endpoint to listen on (repeatable).
    #[arg(short = 'l', long = "listen")]
    listen: Vec<String>,
    /// A zenoh JSON5 config (the secure layout's operator-console.json5).
    #[arg(short = 'c', long = "zenoh-config")]
    zenoh_config: Option<PathBuf>,
    /// zenoh mode (`peer` or `client`).
    #[arg(long)]
    mode: Option<String>,
    /// Foxglove WebSocket server address (Foxglove's default port; port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:8765")]
    foxglove: SocketAddr,
    /// Browser console address (0.0.0.0:8080 opens it to the LAN: anyone
    /// who reaches it can drive and stop the robot).
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// Camera images to Foxglove at most this often per camera (0: none).
    #[arg(long, default_value_t = 5.0)]
    image_hz: f64,
    /// Follow distance drawn in the 3-D scene, metres.
    #[arg(long, default_value_t = 2.0)]
    follow_distance_m: f64,
    /// Name written into the commands it sends.
    #[arg(long, default_value = NODE)]
    operator: String,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
                tracing_subscriber::EnvFilter::new("warn,operator_console=info")
            }),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    anyhow::ensure!(
        args.image_hz.is_finite() && args.image_hz >= 0.0,
        "--image-hz must be 0 or more, got {}",
        args.image_hz
    );
    let keys = RobotKeys::new(&args.robot)?;
    let settings = ZenohSettings {
        config_file: args.zenoh_config.clone(),
        mode: args.mode.clone(),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        ..ZenohSettings::default()
    };
    let session = sf_shared::session::open(&settings)
        .await
        .context("opening the zenoh session")?;
    let _alive = declare_alive(&session, &keys, NODE)
        .await
        .context("declaring the liveliness token")?;
    let commands = StreamPublisher::<Command>::declare(&session, &keys.cmd())
        .await
        .with_context(|| format!("declaring the command publisher on {}", keys.cmd()))?;
    let telemetry_key = keys.telemetry(NODE)?;
    let mut telemetry = StreamPublisher::<Telemetry>::declare(&session, &telemetry_key)
        .await
        .with_context(|| format!("declaring {telemetry_key}"))?;
    let shared = Shared {
        state: Arc::new(Mutex::new(ConsoleState::new(
            &args.robot,
            sf_shared::monotonic_now(),
        ))),
        commands: Arc::new(tokio::sync::Mutex::new(commands)),
        keys: keys.clone(),
        operator: args.operator.clone(),
    };

    let ctx = foxglove::Context::new();
    let channels = Channels::declare(&ctx)?;
    let foxglove_server = foxglove::WebSocketServer::new()
        .name(format!("stereo-follow {}", args.robot))
        .bind(args.foxglove.ip().to_string(), args.foxglove.port())
        .context(&ctx)
        .start()
        .await
        .with_context(|| format!("starting the Foxglove server on {}", args.foxglove))?;
    let foxglove_addr = SocketAddr::new(args.foxglove.ip(), foxglove_server.port());

    let listener = tokio::net::TcpListener::bind(args.http)
        .await
        .with_context(|| format!("binding the console on {}", args.http))?;
    let http_addr = listener.local_addr()?;
    let app = http::router(shared.clone());
    let http_task = tokio::spawn(async move { axum::serve(listener, app).await });

    let rig = RigConfig::default().pinhole();
    let options = LiveOptions {
        view: sf_foxglove_view::ViewOptions {
            image_hz: args.image_hz,
            follow_distance_m: args.follow_distance_m,
            rig,
        },
    };
    let live_session = session.clone();
    let live_shared = shared.clone();
    let live_task =
        tokio::spawn(async move { live::run(&live_session, live_shared, channels, options).await });

    // The line scripts and tests wait for (ports may have been 0).
    println!(
        "operator-console ready: console http://{http_addr}/ foxglove ws://{foxglove_addr} robot {}",
        args.robot
    );

    let mut tick = tokio::time::interval(Duration::from_secs(1));
    let shutdown = tokio::signal::ctrl_c();
    tokio::pin!(shutdown);
    let mut terminate = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the SIGTERM handler")?;
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = terminate.recv() => break,
            _ = tick.tick() => {
                let counters = shared
                    .lock()
                    .commands_sent()
                    .iter()
                    .map(|(action, n)| (format!("commands_sent_{action}"), *n))
                    .collect();
                let gauges = [("foxglove_clients".to_string(), foxglove_server.client_count() as f64)]
                    .into_iter()
                    .collect();
                let message = Telemetry {
                    node: NODE.to_string(),
                    robot_id: args.robot.clone(),
                    stamp_ns: sf_shared::unix_time_ns(),
                    counters,
                    gauges,
                };
                if let Err(err) = telemetry.put(&message).await {
                    tracing::debug!("telemetry: {err}");
                }
            }
        }
        if live_task.is_finished() || http_task.is_finished() {
            break;
        }
    }
    http_task.abort();
    live_task.abort();
    let _ = foxglove_server.stop();
    let _ = session.close().await;
    Ok(())
}
