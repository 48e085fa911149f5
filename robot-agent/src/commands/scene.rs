//! `robot-agent scene`: the simulated world's tools.
//!
//! - `check`: parse, validate and load scenarios (their photos and backdrop);
//! - `render`: write what the cameras see at one time from one pose, with
//!   the truth, for looking at and for `perception-server detect`;
//! - `record`: write every target estimate and robot status of one robot
//!   seen on zenoh as JSON lines with their arrival time (the report's input);
//! - `report`: turn a run's truth and recorded events into `report.json`,
//!   `range.png`, `trajectory.png` and `summary.txt`.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use opencv::core::{Mat, Vector};
use sf_shared::config::ZenohSettings;
use sf_shared::keys::RobotKeys;
use sf_shared::unix_time_ns;
use sf_shared::wire::{self, RobotStatus, TargetEstimate};

use crate::report::build::{assemble, read_json_lines, write_outputs, Event, EventLine, TruthLine};
use crate::report::DEFAULT_GOAL_M;
use crate::scene::source::{frame_record, RobotTruth};
use crate::scene::{default_asset_dirs, RobotPose, Scenario, World};

/// Arguments of `robot-agent scene`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// What to do.
    #[command(subcommand)]
    pub action: Action,
}

/// The scene tools.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Action {
    /// Parse, validate and load scenario files.
    Check {
        /// Scenario TOML files.
        #[arg(required = true)]
        scenarios: Vec<PathBuf>,
    },
    /// Render the stereo pair at one time from one robot pose.
    Render {
        /// Scenario TOML file.
        scenario: PathBuf,
        /// Scenario time, seconds.
        #[arg(long, default_value_t = 0.0)]
        at_s: f64,
        /// Robot x, metres (default: `--behind-m` behind the target).
        #[arg(long)]
        x_m: Option<f64>,
        /// Robot y, metres.
        #[arg(long, default_value_t = 0.0)]
        y_m: f64,
        /// Robot heading, degrees.
        #[arg(long, default_value_t = 0.0)]
        heading_deg: f64,
        /// Without `--x-m`: put the robot this far straight behind the target.
        #[arg(long, default_value_t = 2.0)]
        behind_m: f64,
        /// Output folder: left.png, right.png, truth.json.
        #[arg(long)]
        out: PathBuf,
    },
    /// Record a robot's estimates and status from zenoh as JSON lines.
    Record {
        /// Robot id.
        #[arg(long)]
        robot: String,
        /// Endpoint to connect to (repeatable).
        #[arg(short = 'e', long = "connect")]
        connect: Vec<String>,
        /// Endpoint to listen on (repeatable).
        #[arg(short = 'l', long = "listen")]
        listen: Vec<String>,
        /// Output file (JSON lines).
        #[arg(long)]
        out: PathBuf,
    },
    /// Build a run's report from its truth and recorded events.
    Report {
        /// The run's scenario file.
        #[arg(long)]
        scenario: PathBuf,
        /// Truth file the simulated cameras wrote.
        #[arg(long)]
        truth: PathBuf,
        /// Events file `scene record` wrote (missing: a run without estimates).
        #[arg(long)]
        events: Option<PathBuf>,
        /// Follow distance goal, metres.
        #[arg(long, default_value_t = DEFAULT_GOAL_M)]
        goal_m: f64,
        /// A part that ran for real, for the report (repeatable).
        #[arg(long = "component")]
        components: Vec<String>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs the command.
pub async fn run(args: Args) -> anyhow::Result<()> {
    match args.action {
        Action::Check { scenarios } => check(&scenarios),
        Action::Render {
            scenario,
            at_s,
            x_m,
            y_m,
            heading_deg,
            behind_m,
            out,
        } => render(&scenario, at_s, x_m, y_m, heading_deg, behind_m, &out),
        Action::Record {
            robot,
            connect,
            listen,
            out,
        } => record(&robot, connect, listen, &out).await,
        Action::Report {
            scenario,
            truth,
            events,
            goal_m,
            components,
            out,
        } => report(
            &scenario,
            &truth,
            events.as_deref(),
            goal_m,
            components,
            &out,
        ),
    }
}

/// The folder holding `test-data/` (the workspace root this was built in,
/// or the current directory when that is gone).
fn asset_root() -> PathBuf {
    let built = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf);
    match built {
        Some(root) if root.join("test-data").is_dir() => root,
        _ => PathBuf::from("."),
    }
}

fn load_world(path: &Path) -> anyhow::Result<World> {
    let scenario = Scenario::load(path)?;
    World::load(scenario, &default_asset_dirs(&asset_root()))
        .with_context(|| format!("loading the world of {}", path.display()))
}

fn check(paths: &[PathBuf]) -> anyhow::Result<()> {
    for path in paths {
        let world = load_world(path)?;
        let s = world.scenario();
        println!(
            "{}: ok: {} ({:.0} s, {} frames at {} Hz, {} people, {} lighting keys)",
            path.display(),
            s.name,
            s.duration_s,
            s.frame_count(),
            s.frame_rate_hz,
            s.people.len(),
            s.lighting.len()
        );
    }
    Ok(())
}

fn write_png(path: &Path, image: &Mat) -> anyhow::Result<()> {
    let written = opencv::imgcodecs::imwrite(path, image, &Vector::new())
        .with_context(|| format!("writing {}", path.display()))?;
    anyhow::ensure!(written, "OpenCV could not write {}", path.display());
    Ok(())
}

fn render(
    path: &Path,
    at_s: f64,
    x_m: Option<f64>,
    y_m: f64,
    heading_deg: f64,
    behind_m: f64,
    out: &Path,
) -> anyhow::Result<()> {
    let world = load_world(path)?;
    let pose = match x_m {
        Some(x_m) => RobotPose {
            x_m,
            y_m,
            heading_rad: heading_deg.to_radians(),
        },
        None => {
            let target = world.target_index().context("the scenario has no target")?;
            let (tx, ty) = world.people()[target].spec.position_at(at_s);
            RobotPose {
                x_m: tx - behind_m,
                y_m: ty,
                heading_rad: 0.0,
            }
        }
    };
    let frame = (at_s * world.scenario().frame_rate_hz).round().max(0.0) as u64;
    let pair = world.render(pose, at_s, frame)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_png(&out.join("left.png"), &pair.left)?;
    write_png(&out.join("right.png"), &pair.right)?;
    let record = frame_record(
        &world,
        frame,
        at_s,
        RobotTruth {
            pose,
            speed_mps: 0.0,
        },
        &pair.truth,
    );
    let truth_path = out.join("truth.json");
    std::fs::write(&truth_path, serde_json::to_string_pretty(&record)? + "\n")
        .with_context(|| format!("writing {}", truth_path.display()))?;
    for (p, t) in world.people().iter().zip(&pair.truth) {
        println!(
            "{}: range {:.2} m, bearing {:.1} deg, disparity {:.2} px, visible {:.0} % / {:.0} %",
            p.spec.name,
            t.range_m,
            t.bearing_rad.to_degrees(),
            t.disparity_px,
            100.0 * t.visible_left,
            100.0 * t.visible_right
        );
    }
    Ok(())
}

async fn record(
    robot: &str,
    connect: Vec<String>,
    listen: Vec<String>,
    out: &Path,
) -> anyhow::Result<()> {
    let keys = RobotKeys::new(robot)?;
    let settings = ZenohSettings {
        connect,
        listen,
        ..ZenohSettings::default()
    };
    let session = sf_shared::session::open(&settings).await?;
    let subscribe = |key: String| {
        let session = session.clone();
        async move {
            session
                .declare_subscriber(key.as_str())
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
        }
    };
    let targets = subscribe(keys.target()).await?;
    let statuses = subscribe(keys.status()).await?;
    let mut file = std::io::BufWriter::new(
        std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?,
    );
    eprintln!(
        "robot-agent scene record: subscribed to {} and {}",
        keys.target(),
        keys.status()
    );
    let mut stop = Box::pin(shutdown_signal());
    let mut undecodable = 0u64;
    loop {
        let event = tokio::select! {
            _ = &mut stop => break,
            sample = targets.recv_async() => {
                let Ok(sample) = sample else { break };
                wire::decode::<TargetEstimate>(&sample.payload().to_bytes()).map(Event::Estimate)
            }
            sample = statuses.recv_async() => {
                let Ok(sample) = sample else { break };
                wire::decode::<RobotStatus>(&sample.payload().to_bytes()).map(Event::Status)
            }
        };
        let recv_ns = unix_time_ns();
        match event {
            Ok(event) => {
                let line = serde_json::to_string(&EventLine { recv_ns, event })?;
                writeln!(file, "{line}").with_context(|| format!("writing {}", out.display()))?;
                file.flush()
                    .with_context(|| format!("writing {}", out.display()))?;
            }
            Err(err) => {
                undecodable += 1;
                tracing::warn!("skipping an undecodable sample: {err}");
            }
        }
    }
    eprintln!("robot-agent scene record: stopped ({undecodable} undecodable samples skipped)");
    Ok(())
}

/// Resolves at SIGINT or SIGTERM.
async fn shutdown_signal() {
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        () = terminate => {}
    }
}

fn report(
    scenario_path: &Path,
    truth_path: &Path,
    events_path: Option<&Path>,
    goal_m: f64,
    components: Vec<String>,
    out: &Path,
) -> anyhow::Result<()> {
    let scenario = Scenario::load(scenario_path)?;
    let truth: Vec<TruthLine> = read_json_lines(truth_path)?;
    let events: Vec<EventLine> = match events_path {
        Some(path) if path.exists() => read_json_lines(path)?,
        _ => Vec::new(),
    };
    let log = assemble(&scenario, goal_m, &truth, &events, components);
    let report = write_outputs(out, &log)?;
    println!("{}", report.summary());
    Ok(())
}
