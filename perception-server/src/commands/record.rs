//! `perception-server record`: record zenoh keys to an MCAP file that opens
//! in Foxglove (conventions: [`crate::recording`]).
//!
//! ```text
//! perception-server record --connect tcp/ROBOT:7447 --out run.mcap            # follow/**, until Ctrl-C
//! perception-server record -k 'follow/p3at-1/**' --out run.mcap --duration 60 --template t.json
//! ```

use std::path::PathBuf;
use std::time::{Duration, Instant};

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
}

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
    let mut writer = McapWriter::create(&args.out)?;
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
        .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let shutdown = super::run::shutdown_signal();
    tokio::pin!(shutdown);
    let (mut recorded, mut skipped) = (0u64, 0u64);
    loop {
        if args.count.is_some_and(|n| recorded >= n) {
            break;
        }
        let wait = deadline.map_or(Duration::from_secs(3600), |d| {
            d.saturating_duration_since(Instant::now())
        });
        let sample = tokio::select! {
            sample = rx.recv() => match sample { Some(s) => s, None => break },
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
    let channels = writer.channels();
    writer.finish()?;
    eprintln!(
        "perception-server record: {recorded} samples recorded, {skipped} skipped, {} dropped (queue full), {channels} channels",
        overflow.load(std::sync::atomic::Ordering::Relaxed)
    );
    session.close().await.map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
