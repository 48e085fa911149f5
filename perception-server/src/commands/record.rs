//! `perception-server record`: record zenoh keys to an MCAP file that opens
//! in Foxglove (conventions: [`crate::recording`]).
//!
//! ```text
//! perception-server record --connect tcp/ROBOT:7447 --out run.mcap            # follow/**, until Ctrl-C
//! perception-server record -k 'follow/p3at-1/**' --out run.mcap --duration 60 --template t.json
//! ```
//!
//! Beside the bus keys it writes the Foxglove view topics of one robot
//! (`--view-robot`, default the first recorded) exactly as `operator-console`
//! serves them live, so the recording opens with deploy/foxglove/layout.json.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{anyhow, Context as _};
use sf_shared::config::ZenohSettings;

use crate::ident::Template;
use crate::recording::write::SampleOutcome;
use crate::recording::McapWriter;

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Key expressions to record (repeatable); `json/` mirrors are skipped.
    #[arg(short = 'k', long = "key", default_value = "follow/**")]
    pub keys: Vec<String>,
    /// The MCAP file to write.
    #[arg(short = 'o', long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Stop after recording this many samples.
    #[arg(long)]
    pub count: Option<u64>,
    /// Attach the template a robot is served with, so `replay` needs no
    /// `--template` (`ROBOT=FILE.json`, or a file named `<robot>.json`; repeatable).
    #[arg(long, value_name = "[ROBOT=]FILE.json")]
    pub template: Vec<String>,
    /// zenoh JSON5 config file (e.g. deploy/zenoh/secure/operator.json5).
    #[arg(short = 'c', long = "zenoh-config")]
    pub zenoh_config: Option<PathBuf>,
    /// Connect to this zenoh endpoint (repeatable), e.g. `tcp/ROBOT:7447`.
    #[arg(short = 'e', long)]
    pub connect: Vec<String>,
    /// Listen on this zenoh endpoint (repeatable).
    #[arg(short = 'l', long)]
    pub listen: Vec<String>,
    /// Robot whose Foxglove view topics (`/camera/left/image`, `/scene`,
    /// ... as `operator-console` serves them live) are written too
    /// (default: the first robot recorded).
    #[arg(long, value_name = "ROBOT")]
    pub view_robot: Option<String>,
    /// Camera images on the view topics at most this often per camera, as
    /// the live server's `--image-hz` (the bus topics keep every frame; 0: none).
    #[arg(long, default_value_t = 5.0)]
    pub image_hz: f64,
    /// Follow distance drawn in the view's 3-D scene, metres.
    #[arg(long, default_value_t = 2.0)]
    pub follow_distance_m: f64,
}

/// Liveliness tokens of every robot's nodes (`follow/<r>/alive/<node>`).
const ALIVE_KEYS: &str = "follow/*/alive/*";

/// `ROBOT=FILE` or `FILE` named `<robot>.json`: the robot and the file.
fn template_arg(arg: &str) -> anyhow::Result<(String, PathBuf)> {
    if let Some((robot, file)) = arg.split_once('=') {
        return Ok((robot.to_string(), PathBuf::from(file)));
    }
    let path = PathBuf::from(arg);
    let robot = path
        .file_stem()
        .and_then(|s| s.to_str())
        .ok_or_else(|| anyhow!("--template {arg}: name the robot as ROBOT=FILE.json"))?
        .to_string();
    Ok((robot, path))
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("record-io")
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    runtime.block_on(record(args))
}

async fn record(args: Args) -> anyhow::Result<()> {
    let settings = ZenohSettings {
        config_file: args.zenoh_config.clone(),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        ..ZenohSettings::default()
    };
    anyhow::ensure!(
        args.image_hz.is_finite() && args.image_hz >= 0.0,
        "--image-hz must be 0 or more, got {}",
        args.image_hz
    );
    let view = sf_foxglove_view::ViewOptions {
        image_hz: args.image_hz,
        follow_distance_m: args.follow_distance_m,
        rig: sf_shared::config::RigConfig::default().pinhole(),
    };
    let mut writer = McapWriter::create(&args.out)?.with_view(args.view_robot.clone(), view);
    for arg in &args.template {
        let (robot, path) = template_arg(arg)?;
        // Loading checks it is a template before it goes into the file.
        let template = Template::load(&path)?;
        writer.attach_template(&robot, &template.to_json(), sf_shared::unix_time_ns())?;
    }
    let session = sf_shared::session::open(&settings).await?;
    // A bounded queue from zenoh's receive threads to the writer: when the
    // disk falls behind, samples are dropped (and counted), zenoh never stalls.
    let (tx, mut rx) = tokio::sync::mpsc::channel::<zenoh::sample::Sample>(512);
    // Liveliness of every robot's nodes, for the view's `/nodes`.
    let (alive_tx, mut alive_rx) = tokio::sync::mpsc::channel::<zenoh::sample::Sample>(64);
    let alive_overflow = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let alive_subscriber = {
        let overflow = alive_overflow.clone();
        session
            .liveliness()
            .declare_subscriber(ALIVE_KEYS)
            .history(true)
            .callback(move |sample| {
                if alive_tx.try_send(sample).is_err() {
                    overflow.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow!("{e}"))
            .with_context(|| format!("liveliness subscriber {ALIVE_KEYS}"))?
    };
    let overflow = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut subscribers = Vec::new();
    for key in &args.keys {
        let tx = tx.clone();
        let overflow = overflow.clone();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                if tx.try_send(sample).is_err() {
                    overflow.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow!("{e}"))
            .with_context(|| format!("subscribing to {key}"))?;
        subscribers.push(subscriber);
    }
    drop(tx);
    eprintln!(
        "perception-server record: recording {:?} to {}",
        args.keys,
        args.out.display()
    );

    let deadline = args
        .duration
        .map(|s| sf_shared::monotonic_now() + Duration::from_secs_f64(s.max(0.0)));
    let shutdown = super::run::shutdown_signal();
    tokio::pin!(shutdown);
    let (mut recorded, mut skipped) = (0u64, 0u64);
    let mut nodes_tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        if args.count.is_some_and(|n| recorded >= n) {
            break;
        }
        let wait = deadline.map_or(Duration::from_secs(3600), |d| {
            d.saturating_duration_since(sf_shared::monotonic_now())
        });
        let sample = tokio::select! {
            sample = rx.recv() => match sample { Some(s) => s, None => break },
            Some(sample) = alive_rx.recv() => {
                let alive = sample.kind() == zenoh::sample::SampleKind::Put;
                writer.record_alive(sample.key_expr().as_str(), alive, sf_shared::unix_time_ns())?;
                continue;
            }
            _ = nodes_tick.tick() => {
                writer.record_nodes(sf_shared::unix_time_ns())?;
                continue;
            }
            () = tokio::time::sleep(wait) => {
                if deadline.is_some() { break } else { continue }
            }
            () = &mut shutdown => break,
        };
        let key = sample.key_expr().as_str().to_string();
        let encoding = sample.encoding().to_string();
        let payload = sample.payload().to_bytes();
        match writer.record_sample(&key, &encoding, &payload, sf_shared::unix_time_ns())? {
            SampleOutcome::Recorded => recorded += 1,
            SampleOutcome::Mirror => {}
            SampleOutcome::Skipped(why) => {
                tracing::debug!(key, "not recorded: {why}");
                skipped += 1;
            }
        }
    }
    drop(subscribers);
    drop(alive_subscriber);
    let view_robot = writer.view_robot().unwrap_or("none").to_string();
    let channels = writer.channels();
    writer.finish()?;
    eprintln!(
        "perception-server record: {recorded} samples recorded, {skipped} skipped, {} dropped (queue full), {channels} channels (Foxglove view of robot {view_robot})",
        overflow.load(std::sync::atomic::Ordering::Relaxed)
            + alive_overflow.load(std::sync::atomic::Ordering::Relaxed)
    );
    session.close().await.map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
