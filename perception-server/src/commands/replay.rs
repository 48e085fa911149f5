//! `perception-server replay FILE.mcap`: feed a recorded run's stereo
//! frames through the server's pipeline again ([`crate::recording::replay`])
//! and compare the new estimates with the recorded ones.
//!
//! ```text
//! perception-server replay run.mcap                              # writes run.replay.mcap
//! perception-server replay run.mcap --config fast.toml --out fast.mcap --speed recorded
//! perception-server replay run.mcap --template p3at-1=templates/p3at-1.json --json
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context as _;

use super::progress::Progress;
use crate::ident::Template;
use crate::recording::replay::{replay, ReplayOptions, ReplayProgress, Speed};
use crate::recording::{McapWriter, Recording};
use crate::server::ServerConfig;

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The recording.
    #[arg(value_name = "FILE.mcap")]
    pub file: PathBuf,
    /// Where to write the recording plus the new estimates (default:
    /// `FILE.replay.mcap` next to it).
    #[arg(short = 'o', long, value_name = "OUT.mcap")]
    pub out: Option<PathBuf>,
    /// The server's TOML config, as `run` takes it (fast_path, [fusion],
    /// [track], [pose], calibration, templates); zenoh settings are ignored.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The template to identify with (`ROBOT=FILE.json`, or `FILE.json` for
    /// every robot); over one attached to the recording (repeatable).
    #[arg(long, value_name = "[ROBOT=]FILE.json")]
    pub template: Vec<String>,
    /// `max`: as fast as the pipeline goes; `recorded`: at the recorded pace.
    #[arg(long, value_enum, default_value_t = Speed::Max)]
    pub speed: Speed,
    /// Print the summary as one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = match &args.config {
        Some(path) => ServerConfig::load(path)
            .with_context(|| format!("loading the server config {}", path.display()))?,
        None => ServerConfig::default(),
    };
    let mut templates = BTreeMap::new();
    let mut any_template = None;
    for arg in &args.template {
        match arg.split_once('=') {
            Some((robot, file)) => {
                templates.insert(robot.to_string(), Template::load(file.as_ref())?);
            }
            None => any_template = Some(Template::load(arg.as_ref())?),
        }
    }
    let input = Recording::open(&args.file)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.file.with_extension("replay.mcap"));
    anyhow::ensure!(
        out != args.file,
        "--out {} would overwrite the recording",
        out.display()
    );
    let mut progress = Progress::new("replay");
    progress.step("building the pipeline (loading the pose network)");
    let mut perception =
        crate::server::service::perception(&config).context("building the pipeline")?;
    progress.step(format!(
        "replaying {} at {:?} speed into {}",
        args.file.display(),
        args.speed,
        out.display()
    ));
    let mut output = McapWriter::create(&out)?;
    let options = ReplayOptions {
        config: &config,
        templates,
        any_template,
        speed: args.speed,
    };
    let mut on_progress = |p: ReplayProgress| {
        progress.tick(|| {
            format!(
                "{} pairs processed ({} frames, {} messages read)",
                p.pairs, p.frames, p.messages
            )
        })
    };
    let summary = match replay(
        &mut perception,
        &input,
        &mut output,
        &options,
        &mut on_progress,
    ) {
        Ok(summary) => summary,
        Err(err) => {
            // Half an output file is worse than none.
            drop(output);
            let _ = std::fs::remove_file(&out);
            return Err(err).with_context(|| format!("replaying {}", args.file.display()));
        }
    };
    progress.step(format!(
        "replayed {} pairs of {} messages; writing the summary of {}",
        summary.pairs,
        summary.messages,
        out.display()
    ));
    output.finish()?;
    progress.step("done");
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!("{}", summary.summary());
        println!("wrote {}", out.display());
    }
    Ok(())
}
