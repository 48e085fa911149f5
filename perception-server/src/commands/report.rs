//! `perception-server report FILE.mcap`: the distance-time plot of a
//! recorded run (the paper's Fig. 11, `sf-plot`'s chart) and a short summary.
//!
//! ```text
//! perception-server report run.mcap                       # run.png, summary on stdout
//! perception-server report run.replay.mcap --robot p3at-1 --goal 2 --out fig11.png --json
//! ```

use std::path::PathBuf;

use anyhow::Context as _;

use crate::recording::report::runs;
use crate::recording::Recording;

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The recording (or a replay's output, whose replayed estimates are drawn too).
    #[arg(value_name = "FILE.mcap")]
    pub file: PathBuf,
    /// The PNG to write (default: `FILE.png` next to the recording).
    #[arg(short = 'o', long, value_name = "PLOT.png")]
    pub out: Option<PathBuf>,
    /// The robot to plot (default: the one with the most estimates).
    #[arg(long)]
    pub robot: Option<String>,
    /// Draw the follow distance goal, metres.
    #[arg(long)]
    pub goal: Option<f64>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let recording = Recording::open(&args.file)?;
    let runs = runs(&recording).with_context(|| format!("reading {}", args.file.display()))?;
    let robot = match &args.robot {
        Some(robot) => robot.clone(),
        None => runs
            .iter()
            .max_by_key(|(_, run)| (run.recorded.len() + run.replayed.len(), run.frames_ns.len()))
            .map(|(robot, _)| robot.clone())
            .with_context(|| {
                format!(
                    "{} holds no robot's frames, estimates or status",
                    args.file.display()
                )
            })?,
    };
    let run = runs.get(&robot).with_context(|| {
        format!(
            "{} holds nothing of robot {robot} (robots: {:?})",
            args.file.display(),
            runs.keys().collect::<Vec<_>>()
        )
    })?;
    let name = args
        .file
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let title = format!("{name} {robot}: target range (m) vs time (s)");
    let image = sf_plot::draw_range_chart(&run.chart(&title, args.goal))?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.file.with_extension("png"));
    sf_plot::write_png(&out, &image)?;
    let summary = run.summary(&robot);
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!("{}", summary.text());
        println!("wrote {}", out.display());
    }
    Ok(())
}
