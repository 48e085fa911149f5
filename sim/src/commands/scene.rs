//! The simulated world's tools (`sf-sim check|render|report|send|run`).
//!
//! - `check`: parse, validate and load scenarios (their photos and backdrop);
//! - `render`: write what the cameras see at one time from one pose, with
//!   the truth, for looking at and for `perception-server detect`;
//! - `report`: turn a run's recording (its truth, estimates and statuses)
//!   into `report.json`,
//!   `range.png`, `trajectory.png` and `summary.txt`;
//! - `send`: send one operator command to a robot (start/stop following,
//!   enrol, e-stop);
//! - `run`: the real agent loop in simulation: a simulated Pioneer on a pty
//!   behind the real serial driver, the scenario's cameras following its true
//!   pose, the truth of every frame and the estimates and statuses it sees
//!   recorded as MCAP (`--record`, `perception-server record`'s format); `--lock-step` makes
//!   each frame wait for the previous frame's estimate, on a virtual clock
//!   shared by the simulated Pioneer, the agent and the cameras (the run
//!   does not depend on the CPU's speed); fault injection: damaged frames
//!   (`--corrupt-frames`) and serial noise (`--serial-noise`).

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use opencv::core::{Mat, Vector};
use sf_shared::config::ZenohSettings;
use sf_shared::keys::RobotKeys;
use sf_shared::unix_time_ns;
use sf_shared::wire::{self, Command, CommandAction, MessageKind, TargetEstimate};

use crate::report::build::{assemble, read_run, write_outputs};
use crate::report::DEFAULT_GOAL_M;
use crate::scene::source::{frame_record, RobotTruth};
use crate::scene::truth::RunRecorder;
use crate::scene::{Scenario, World};
use sf_test_kit::appearance::default_asset_dirs;
use sf_test_kit::geometry::RobotPose;

/// Arguments of the scene tools.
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
    /// Send one operator command to a robot.
    Send {
        /// Robot id.
        #[arg(long)]
        robot: String,
        /// Endpoint to connect to (repeatable).
        #[arg(short = 'e', long = "connect")]
        connect: Vec<String>,
        /// What to ask for.
        #[arg(value_enum)]
        action: SendAction,
        /// For `enroll`: the person index as `detect` numbers them.
        #[arg(long)]
        person: Option<u32>,
    },
    /// The agent in simulation: sim Pioneer, sim cameras, the run recorded.
    Run(SimRunArgs),
    /// Build a run's report from its recording.
    Report {
        /// The run's scenario file.
        #[arg(long)]
        scenario: PathBuf,
        /// The recording `sf-sim run --record` wrote (MCAP).
        #[arg(long)]
        recording: PathBuf,
        /// Follow distance goal, metres.
        #[arg(long, default_value_t = DEFAULT_GOAL_M)]
        goal_m: f64,
        /// The camera rate the run used, if not the scenario's.
        #[arg(long)]
        frame_rate_hz: Option<f64>,
        /// A part that ran for real, for the report (repeatable).
        #[arg(long = "component")]
        components: Vec<String>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
}

/// `--virtual-latency-ms`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LatencyArg {
    /// The server's measured per-pair time.
    Measured,
    /// A fixed latency, milliseconds.
    FixedMs(f64),
}

fn parse_latency(text: &str) -> Result<LatencyArg, String> {
    use crate::scene::source::MAX_VIRTUAL_LATENCY_MS;
    if text.trim() == "measured" {
        return Ok(LatencyArg::Measured);
    }
    let ms: f64 = text
        .trim()
        .parse()
        .map_err(|e| format!("{text:?}: expected `measured` or milliseconds: {e}"))?;
    if !(0.0..=MAX_VIRTUAL_LATENCY_MS).contains(&ms) {
        return Err(format!(
            "{text:?}: the latency must be within 0-{MAX_VIRTUAL_LATENCY_MS} ms"
        ));
    }
    Ok(LatencyArg::FixedMs(ms))
}

/// Serial noise for part of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SerialNoise {
    /// Scenario time it starts, seconds.
    pub start_s: f64,
    /// Scenario time it ends, seconds.
    pub end_s: f64,
    /// Probability that a byte is corrupted.
    pub prob: f64,
}

fn parse_frame_range(text: &str) -> Result<std::ops::Range<u64>, String> {
    let (a, b) = text
        .split_once("..")
        .ok_or_else(|| format!("{text:?}: expected FIRST..END"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<u64>()
            .map_err(|e| format!("{text:?}: {v:?}: {e}"))
    };
    let range = parse(a)?..parse(b)?;
    if range.is_empty() {
        return Err(format!("{text:?}: an empty range"));
    }
    Ok(range)
}

fn parse_serial_noise(text: &str) -> Result<SerialNoise, String> {
    let (span, prob) = text
        .split_once('@')
        .ok_or_else(|| format!("{text:?}: expected START_S..END_S@PROB"))?;
    let (a, b) = span
        .split_once("..")
        .ok_or_else(|| format!("{text:?}: expected START_S..END_S@PROB"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|e| format!("{text:?}: {v:?}: {e}"))
    };
    let noise = SerialNoise {
        start_s: parse(a)?,
        end_s: parse(b)?,
        prob: parse(prob)?,
    };
    if !(noise.start_s.is_finite() && noise.end_s > noise.start_s) {
        return Err(format!("{text:?}: the span must be START_S < END_S"));
    }
    if !(0.0..=1.0).contains(&noise.prob) {
        return Err(format!("{text:?}: PROB must be within 0..1"));
    }
    Ok(noise)
}

/// Operator commands `send` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SendAction {
    /// Begin following the enrolled target.
    Start,
    /// Stop following.
    Stop,
    /// Enrol the target from the robot's current frame.
    Enroll,
    /// Stop at once and latch.
    Estop,
    /// Release a latched e-stop.
    ClearEstop,
}

impl SendAction {
    fn to_wire(self, person: Option<u32>) -> CommandAction {
        match self {
            SendAction::Start => CommandAction::StartFollowing,
            SendAction::Stop => CommandAction::StopFollowing,
            SendAction::Enroll => CommandAction::EnrollTarget {
                person_index: person,
            },
            SendAction::Estop => CommandAction::EStop,
            SendAction::ClearEstop => CommandAction::ClearEStop,
        }
    }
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
        Action::Send {
            robot,
            connect,
            action,
            person,
        } => send(&robot, connect, action.to_wire(person)).await,
        Action::Run(args) => sim_run(args).await,
        Action::Report {
            scenario,
            recording,
            goal_m,
            frame_rate_hz,
            components,
            out,
        } => report(
            &scenario,
            frame_rate_hz,
            &recording,
            goal_m,
            components,
            &out,
        ),
    }
}

/// The folder holding `test-data/` (the workspace root this was built in,
/// or the current directory when that is gone).
pub(crate) fn asset_root() -> PathBuf {
    let built = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf);
    match built {
        Some(root) if root.join("test-data").is_dir() => root,
        _ => PathBuf::from("."),
    }
}

/// Loads a scenario, at `frame_rate_hz` instead of its own rate if given.
fn load_scenario(path: &Path, frame_rate_hz: Option<f64>) -> anyhow::Result<Scenario> {
    let mut scenario = Scenario::load(path)?;
    if let Some(rate) = frame_rate_hz {
        anyhow::ensure!(
            rate.is_finite() && (0.5..=60.0).contains(&rate),
            "--frame-rate-hz must be within 0.5-60, got {rate}"
        );
        scenario.frame_rate_hz = rate;
    }
    Ok(scenario)
}

fn load_world(path: &Path) -> anyhow::Result<World> {
    load_world_at(path, None)
}

fn load_world_at(path: &Path, frame_rate_hz: Option<f64>) -> anyhow::Result<World> {
    let scenario = load_scenario(path, frame_rate_hz)?;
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

fn report(
    scenario_path: &Path,
    frame_rate_hz: Option<f64>,
    recording: &Path,
    goal_m: f64,
    components: Vec<String>,
    out: &Path,
) -> anyhow::Result<()> {
    let scenario = load_scenario(scenario_path, frame_rate_hz)?;
    let run = read_run(recording)?;
    if let Some(cut) = &run.cut_short {
        eprintln!(
            "sf-sim report: {} ends early ({cut}); reporting the {} frames before that",
            recording.display(),
            run.truth.len()
        );
    }
    let log = assemble(&scenario, goal_m, &run.truth, &run.events, components);
    let report = write_outputs(out, &log)?;
    println!("{}", report.summary());
    Ok(())
}

async fn send(robot: &str, connect: Vec<String>, action: CommandAction) -> anyhow::Result<()> {
    let keys = RobotKeys::new(robot)?;
    let settings = ZenohSettings {
        connect,
        ..ZenohSettings::default()
    };
    let session = sf_shared::session::open(&settings).await?;
    let command = Command {
        robot_id: robot.to_string(),
        operator: "sf-sim send".into(),
        issued_ns: unix_time_ns(),
        action,
    };
    session
        .put(keys.cmd(), wire::encode(&command))
        .encoding(zenoh::bytes::Encoding::from(
            MessageKind::Command.encoding(),
        ))
        .await
        .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", keys.cmd()))?;
    // Let the sample leave before the session closes.
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
    eprintln!("sf-sim send: {:?} sent to {}", command.action, keys.cmd());
    Ok(())
}

/// The options of `sf-sim run`.
#[derive(Debug, Clone, clap::Args)]
pub struct SimRunArgs {
    /// Scenario file.
    #[arg(long)]
    scenario: PathBuf,
    /// Agent config (TOML); defaults apply to every key it leaves out.
    #[arg(short = 'c', long)]
    config: Option<PathBuf>,
    /// Robot id (overrides `robot_id`).
    #[arg(long)]
    robot_id: Option<String>,
    /// Endpoint to connect to (repeatable).
    #[arg(short = 'e', long = "connect")]
    connect: Vec<String>,
    /// Endpoint to listen on (repeatable).
    #[arg(short = 'l', long = "listen")]
    listen: Vec<String>,
    /// Where to record the run (MCAP, `perception-server record`'s format):
    /// the truth of every frame, and the robot's estimates and statuses as
    /// they arrive; `sf-sim report` reads it.
    #[arg(long)]
    record: PathBuf,
    /// Each frame waits for the previous frame's estimate (at most this
    /// many seconds of wall time) on a virtual clock that stands still
    /// while it waits, instead of running on the wall clock.
    #[arg(long, value_name = "TIMEOUT_S")]
    lock_step: Option<f64>,
    /// Lock-step: virtual time runs this many times faster than the wall
    /// between frames (the whole closed loop, simulated Pioneer, driver,
    /// agent tick and cameras, runs on it; pauses are unchanged). 1: wall
    /// pace between frames.
    #[arg(long, default_value_t = 1.0, value_name = "N")]
    time_scale: f64,
    /// Camera rate instead of the scenario's (lock-step runs take one
    /// server answer per frame, so fewer frames make shorter runs).
    #[arg(long)]
    frame_rate_hz: Option<f64>,
    /// Lock-step: wall time added to every frame's pause (a slower
    /// machine; the run must come out the same).
    #[arg(long, default_value_t = 0, value_name = "MS")]
    extra_pause_ms: u64,
    /// Damage the published frames numbered FIRST..END (from 0, END
    /// excluded): alternately wiped JPEG headers and cut messages.
    #[arg(long, value_name = "FIRST..END", value_parser = parse_frame_range)]
    corrupt_frames: Option<std::ops::Range<u64>>,
    /// Corrupt each serial byte (both ways) with probability PROB while
    /// scenario time is in START_S..END_S.
    #[arg(long, value_name = "START_S..END_S@PROB", value_parser = parse_serial_noise)]
    serial_noise: Option<SerialNoise>,
    /// Follow once the perception server answers with a template loaded.
    #[arg(long)]
    follow: bool,
    /// Lock-step: virtual perception latency, `measured` (the server's
    /// newest per-pair time, `TargetEstimate.timings.total_ms`) or a
    /// fixed number of milliseconds (0: none).
    #[arg(long, value_name = "MS|measured", default_value = "measured", value_parser = parse_latency)]
    virtual_latency_ms: LatencyArg,
}

async fn sim_run(args: SimRunArgs) -> anyhow::Result<()> {
    use sf_shared::config::Validate as _;
    use std::sync::Arc;
    use std::time::Duration;

    use crate::clock::LockStepClock;
    use crate::frame_faults::CorruptFrames;
    use crate::scene::{LockStepGate, MeasuredLatency, Pacing, SimStereoSource, VirtualLatency};
    use robot_agent::agent::{run_agent_with, AgentConfig, AgentOptions, SharedClock, SystemClock};
    use robot_agent::capture::StereoSource;
    use robot_agent::pioneer::{PioneerHandle, SerialOpener};
    use sf_sim_pioneer::{OdometryErrors, PtySim, SimClock, SimConfig};

    let mut cfg: AgentConfig = match &args.config {
        Some(path) => sf_shared::config::load_toml(path)?,
        None => AgentConfig::default(),
    };
    if let Some(id) = &args.robot_id {
        cfg.robot_id = id.clone();
    }
    if !args.connect.is_empty() {
        cfg.zenoh.connect = args.connect.clone();
    }
    if !args.listen.is_empty() {
        cfg.zenoh.listen = args.listen.clone();
    }
    let world = Arc::new(load_world_at(&args.scenario, args.frame_rate_hz)?);
    cfg.camera.frame_rate_hz = world.scenario().frame_rate_hz;
    // The wheels brake and accelerate as the controller plans (its stop plan
    // counts on its deceleration): where the config leaves the firmware's
    // rates unset (300 mm/s^2, slower than the plan), they are set from the
    // follow config, as deploy/config/agent.toml does for the real robot.
    let rate_mm = |m_per_s2: f64| Some((m_per_s2 * 1000.0).round().clamp(1.0, 1000.0) as u16);
    if cfg.pioneer.trans_decel_mm_per_s2.is_none() {
        cfg.pioneer.trans_decel_mm_per_s2 = rate_mm(cfg.follow.linear_decel_m_per_s2);
    }
    if cfg.pioneer.trans_accel_mm_per_s2.is_none() {
        cfg.pioneer.trans_accel_mm_per_s2 = rate_mm(cfg.follow.linear_accel_m_per_s2);
    }
    cfg.validate("")
        .context("the configuration after command-line overrides")?;
    let keys = cfg.keys()?;
    let run_s = world.scenario().duration_s;
    let lock_step_timeout = match args.lock_step {
        Some(timeout_s) => {
            anyhow::ensure!(
                timeout_s > 0.0 && timeout_s.is_finite(),
                "--lock-step needs a positive timeout, got {timeout_s}"
            );
            Some(Duration::from_secs_f64(timeout_s))
        }
        None => None,
    };
    anyhow::ensure!(
        args.extra_pause_ms == 0 || lock_step_timeout.is_some(),
        "--extra-pause-ms needs --lock-step"
    );
    anyhow::ensure!(
        args.time_scale.is_finite() && (1.0..=100.0).contains(&args.time_scale),
        "--time-scale must be between 1 and 100, got {}",
        args.time_scale
    );
    anyhow::ensure!(
        args.time_scale == 1.0 || lock_step_timeout.is_some(),
        "--time-scale needs --lock-step (real time is the wall clock)"
    );

    // One clock for the simulated Pioneer, the agent and the cameras; only
    // lock-step pauses it (real time: the wall clock, as on a robot).
    // Lock-step: the agent (its tick, its driver, its capture pacing) runs
    // on that clock too, at its time scale; real time: the robot's clock.
    let started = sf_shared::monotonic_now();
    let clock = SimClock::with_time_scale(args.time_scale);
    let agent_clock: SharedClock = match lock_step_timeout {
        Some(_) => Arc::new(LockStepClock(clock.clone())),
        None => Arc::new(SystemClock),
    };
    // A skid-steer's odometry: slip in turns, heading drift (seeded).
    let sim_config = SimConfig {
        odometry: OdometryErrors::pioneer_3at(world.scenario().seed),
        ..SimConfig::default()
    };
    let sim = PtySim::spawn_with_clock(sim_config, None, clock.clone())
        .context("starting the simulated Pioneer on a pty")?;
    cfg.pioneer.port = sim.slave_path().to_path_buf();
    let handle = PioneerHandle::spawn_with_clock(
        Box::new(SerialOpener {
            path: cfg.pioneer.port.clone(),
        }),
        &cfg.pioneer,
        Arc::clone(&agent_clock),
    )
    .with_context(|| {
        format!(
            "starting the Pioneer driver on {}",
            cfg.pioneer.port.display()
        )
    })?;
    handle
        .wait_for_link(Duration::from_secs(10))
        .await
        .map_err(|e| anyhow::anyhow!("the simulated Pioneer did not answer: {e}"))?;

    let session = sf_shared::session::open(&cfg.zenoh)
        .await
        .context("opening the zenoh session")?;
    let recorder = RunRecorder::create(&args.record, &cfg.robot_id)
        .with_context(|| format!("creating the recording {}", args.record.display()))?;
    for key in [keys.target(), keys.status()] {
        record_key(&session, &key, recorder.clone()).await?;
    }
    if lock_step_timeout.is_some() {
        // A frame nobody subscribes to is not sent (the streamer skips it),
        // and in lock-step it would cost a timeout: start once the server's
        // subscriber is there.
        wait_for_frame_subscriber(&session, &keys.stereo(), Duration::from_secs(60)).await?;
    }
    let mut options = AgentOptions {
        follow_when_answered: args.follow,
        ..AgentOptions::default()
    };
    let latency = match (lock_step_timeout, args.virtual_latency_ms) {
        (None, _) => VirtualLatency::Zero,
        (Some(_), LatencyArg::FixedMs(ms)) if ms > 0.0 => {
            VirtualLatency::Fixed(Duration::from_secs_f64(ms / 1e3))
        }
        (Some(_), LatencyArg::FixedMs(_)) => VirtualLatency::Zero,
        (Some(_), LatencyArg::Measured) => {
            let measured = MeasuredLatency::default();
            watch_server_time(
                &session,
                &keys.target(),
                cfg.robot_id.clone(),
                measured.clone(),
            )
            .await?;
            VirtualLatency::Measured(measured)
        }
    };
    let latency_label = match (&latency, args.virtual_latency_ms) {
        (VirtualLatency::Measured(_), _) => {
            "virtual latency: the server's measured time".to_string()
        }
        (VirtualLatency::Fixed(_), LatencyArg::FixedMs(ms)) => format!("virtual latency {ms} ms"),
        _ => "no virtual latency".to_string(),
    };
    let pacing = match lock_step_timeout {
        Some(timeout) => {
            let gate = LockStepGate::new(timeout).with_clock(clock.clone());
            // The agent answers the gate once the estimate has reached its
            // controller: virtual latency is zero and the control ticks
            // restart from there.
            let answer = gate.clone();
            options.on_estimate_applied = Some(Box::new(move |capture_ns| {
                answer.answered(capture_ns);
            }));
            options.clock = Arc::clone(&agent_clock);
            options.stop_when_capture_ends = true;
            options.lossless_frames = true;
            Pacing::LockStep(gate)
        }
        None => Pacing::RealTime,
    };
    let corrupt = args.corrupt_frames.clone().map(|frames| {
        let plan = CorruptFrames::new(frames);
        match &pacing {
            Pacing::LockStep(gate) => plan.with_gate(gate.clone()),
            Pacing::RealTime => plan,
        }
    });
    if let Some(plan) = &corrupt {
        let plan = plan.clone();
        options.frame_sink = Some(Box::new(move |sink| plan.wrap(sink)));
    }
    let source = SimStereoSource::new(Arc::clone(&world), Box::new(sim.handle().clone()), pacing)
        .with_extra_pause(Duration::from_millis(args.extra_pause_ms))
        .with_virtual_latency(latency)
        .with_recorder(recorder.clone());
    let truth_log = source.truth_log();
    let source: Box<dyn StereoSource> = Box::new(source);
    let noise_task = args.serial_noise.map(|noise| {
        // Switched by scenario time (the newest frame's), not wall time.
        let sim = sim.handle().clone();
        let truth_log = truth_log.clone();
        tokio::spawn(async move {
            let mut on = false;
            loop {
                let t_s = truth_log.latest_t_s().unwrap_or(0.0);
                let want = (noise.start_s..noise.end_s).contains(&t_s);
                if want != on {
                    on = want;
                    sim.lock().faults.corrupt_byte_prob = if on { noise.prob } else { 0.0 };
                    eprintln!(
                        "sf-sim run: serial noise {} at t = {t_s:.1} s",
                        if on {
                            format!("on ({:.1} % of bytes)", noise.prob * 100.0)
                        } else {
                            "off".into()
                        }
                    );
                }
                if t_s >= noise.end_s {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
    });
    // The sonar hears the scenario's walls and its people where they are at
    // the newest frame: the agent gets only the SIP's ranges, as on a robot.
    let sonar_task = {
        let sim = sim.handle().clone();
        let truth_log = truth_log.clone();
        let world = Arc::clone(&world);
        tokio::spawn(async move {
            loop {
                let t_s = truth_log.latest_t_s().unwrap_or(0.0);
                let scene = world.scenario().sonar_scene(t_s);
                sim.lock().set_sonar_scene(Some(scene));
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
    };
    eprintln!(
        "sf-sim run: {} on a simulated Pioneer ({}), {:.0} s at {} Hz, {}; recording {}",
        world.scenario().name,
        sim.slave_path().display(),
        run_s,
        world.scenario().frame_rate_hz,
        if lock_step_timeout.is_some() {
            format!(
                "lock-step at time scale {}, {latency_label}",
                args.time_scale
            )
        } else {
            "real time".to_string()
        },
        args.record.display()
    );
    // Lock-step: the agent stops after the source's last frame; the timer
    // is a backstop for stalls. Real time: the scenario's length and a bit.
    let backstop = match lock_step_timeout {
        Some(timeout) => {
            Duration::from_secs_f64(run_s) + timeout * (world.scenario().frame_count() as u32 + 1)
        }
        None => Duration::from_secs_f64(run_s + 5.0),
    };
    let summary = run_agent_with(
        cfg,
        session,
        Box::new(handle),
        Some(source),
        // Ctrl-C or SIGTERM ends the run as the backstop does: the robot is
        // stopped and the recording finished.
        robot_agent::commands::run::shutdown_signal(Some(backstop)),
        options,
    )
    .await?;
    if let Some(task) = noise_task {
        task.abort();
    }
    sonar_task.abort();
    let counter = |name: &str| summary.counters.get(name).copied().unwrap_or(0);
    eprintln!(
        "sf-sim run: {} frames in {:.1} s wall, {:.1} s virtual ({} lock-step timeouts, {} frames damaged, link losses {}, server losses {})",
        truth_log.len(),
        started.elapsed().as_secs_f64(),
        clock.elapsed().as_secs_f64(),
        truth_log.lockstep_timeouts(),
        corrupt.as_ref().map_or(0, CorruptFrames::damaged),
        counter("link_losses"),
        counter("server_losses"),
    );
    let sim_state = sim.handle().snapshot();
    eprintln!(
        "sf-sim run: simulated Pioneer: {} packets received, {} with bad checksums, {} SIPs sent, {} sessions",
        sim_state.packets_received, sim_state.bad_checksums, sim_state.sips_sent, sim_state.sessions,
    );
    eprintln!(
        "sf-sim run: stopped in {:?}; estimates used {}, refused {}",
        summary.final_state,
        summary.controller.estimates_accepted,
        summary.controller.estimates_rejected,
    );
    drop(sim);
    recorder
        .finish()
        .with_context(|| format!("finishing the recording {}", args.record.display()))?;
    Ok(())
}

/// Records every sample on `key` in `recorder`, stamped with its arrival,
/// for as long as the session lives.
async fn record_key(
    session: &zenoh::Session,
    key: &str,
    recorder: RunRecorder,
) -> anyhow::Result<()> {
    session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            let encoding = sample.encoding().to_string();
            let payload = sample.payload().to_bytes();
            recorder.sample(
                sample.key_expr().as_str(),
                &encoding,
                &payload,
                unix_time_ns(),
            );
        })
        .background()
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
}

/// Keeps `measured` at the server's newest per-pair time
/// (`TargetEstimate.timings.total_ms` on `key`, this robot's only) for as
/// long as the session lives.
async fn watch_server_time(
    session: &zenoh::Session,
    key: &str,
    robot_id: String,
    measured: crate::scene::MeasuredLatency,
) -> anyhow::Result<()> {
    session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            if let Ok(e) = wire::decode::<TargetEstimate>(&sample.payload().to_bytes()) {
                if e.robot_id == robot_id {
                    measured.record_ms(f64::from(e.timings.total_ms));
                }
            }
        })
        .background()
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
}

/// Waits until something subscribes to `key` (the perception server to the
/// stereo frames), at most `limit`.
async fn wait_for_frame_subscriber(
    session: &zenoh::Session,
    key: &str,
    limit: std::time::Duration,
) -> anyhow::Result<()> {
    let publisher = session
        .declare_publisher(key.to_string())
        .await
        .map_err(|e| anyhow::anyhow!("declaring a publisher on {key}: {e}"))?;
    let started = sf_shared::monotonic_now();
    loop {
        let matching = publisher
            .matching_status()
            .await
            .map_err(|e| anyhow::anyhow!("matching status of {key}: {e}"))?
            .matching();
        if matching {
            eprintln!(
                "sf-sim run: the perception server subscribes to {key} (after {:.1} s)",
                started.elapsed().as_secs_f64()
            );
            return Ok(());
        }
        anyhow::ensure!(
            started.elapsed() < limit,
            "nobody subscribed to {key} within {:.0} s: is the perception server running?",
            limit.as_secs_f64()
        );
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
}
