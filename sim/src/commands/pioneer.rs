//! `sf-sim pioneer`: a simulated Pioneer 3-AT on a pseudo-terminal.
//!
//! Opens a pty, prints its slave path (and points `--link` at it), and
//! speaks ARCOS there like the robot's serial port would, until SIGINT,
//! SIGTERM or `--for` runs out. Faults can be switched on for tests.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context as _;

use robot_agent::commands::drive::parse_duration;
use sf_arcos::RobotIdentity;
use sf_sim_pioneer::{Faults, PtySim, SimConfig, SimSnapshot};

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Make this path a symlink to the pty (replacing a stale symlink).
    #[arg(long)]
    pub link: Option<PathBuf>,
    /// Subclass reported in the SYNC2 reply: `p3at` (0.465 mm units) or `p3at-sh` (mm).
    #[arg(long, default_value = "p3at")]
    pub subclass: String,
    /// Robot name reported in the SYNC2 reply.
    #[arg(long, default_value = "sf-sim")]
    pub name: String,
    /// Watchdog, ms.
    #[arg(long, default_value_t = 2000)]
    pub watchdog_ms: u64,
    /// Start as a robot left open by a crashed client (SIPs streaming).
    #[arg(long)]
    pub left_open: bool,
    /// With --left-open: the speed the dead client last commanded, mm/s.
    #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
    pub left_open_vel: i16,
    /// Probability that each byte the robot sends is lost.
    #[arg(long, default_value_t = 0.0)]
    pub drop_bytes: f64,
    /// Probability that each byte, either way, is corrupted.
    #[arg(long, default_value_t = 0.0)]
    pub corrupt_bytes: f64,
    /// Probability that each frame the robot sends has a bad checksum.
    #[arg(long, default_value_t = 0.0)]
    pub corrupt_checksums: f64,
    /// Wheels stalled.
    #[arg(long)]
    pub stall: bool,
    /// Front bumper segments pressed (bit mask).
    #[arg(long, default_value_t = 0)]
    pub front_bumpers: u8,
    /// Red e-stop button pressed.
    #[arg(long)]
    pub estop: bool,
    /// Send nothing at all.
    #[arg(long)]
    pub silent: bool,
    /// Print a status line this often (`0s`: never).
    #[arg(long, value_parser = parse_duration, default_value = "1s")]
    pub status_every: Duration,
    /// Exit after this long (default: run until SIGINT/SIGTERM).
    #[arg(long = "for", value_parser = parse_duration)]
    pub duration: Option<Duration>,
}

fn check_probability(name: &str, p: f64) -> anyhow::Result<()> {
    anyhow::ensure!(
        (0.0..=1.0).contains(&p),
        "--{name} must be a probability between 0 and 1, got {p}"
    );
    Ok(())
}

/// One status line.
pub fn status_line(s: &SimSnapshot) -> String {
    format!(
        "sim t={:.1}s state={:?} true x_m={:.3} y_m={:.3} th_deg={:.1} speed_mm_s={:.0} \
         turn_deg_s={:.1} motors={} tripped={} sessions={} sips={} bad_rx={}",
        s.now.as_secs_f64(),
        s.state,
        s.true_pose.x_m,
        s.true_pose.y_m,
        s.true_pose.theta_rad.to_degrees(),
        s.speed_mm_per_s,
        s.turn_deg_per_s,
        u8::from(s.motors_enabled),
        u8::from(s.watchdog_tripped),
        s.sessions,
        s.sips_sent,
        s.bad_checksums
    )
}

/// Runs the command.
pub async fn run(args: Args) -> anyhow::Result<()> {
    check_probability("drop-bytes", args.drop_bytes)?;
    check_probability("corrupt-bytes", args.corrupt_bytes)?;
    check_probability("corrupt-checksums", args.corrupt_checksums)?;
    let cfg = SimConfig {
        identity: RobotIdentity {
            name: args.name.clone(),
            class: "Pioneer".into(),
            subclass: args.subclass.clone(),
        },
        watchdog: Duration::from_millis(args.watchdog_ms),
        ..SimConfig::default()
    };
    let sim = PtySim::spawn(cfg, args.link.as_deref()).context("starting the simulated Pioneer")?;
    {
        let mut robot = sim.handle().lock();
        robot.faults = Faults {
            drop_byte_prob: args.drop_bytes,
            corrupt_byte_prob: args.corrupt_bytes,
            corrupt_checksum_prob: args.corrupt_checksums,
            stall: args.stall,
            front_bumpers: args.front_bumpers,
            rear_bumpers: 0,
            estop_button: args.estop,
            silent: args.silent,
        };
        if args.left_open {
            robot.leave_open(args.left_open_vel, 0);
        }
    }
    let mut out = std::io::stdout();
    let linked = match &args.link {
        Some(link) => format!(" (link {})", link.display()),
        None => String::new(),
    };
    writeln!(
        out,
        "sf-sim pioneer: {} ({}) on {}{linked}",
        args.name,
        args.subclass,
        sim.slave_path().display()
    )
    .and_then(|()| out.flush())
    .context("writing to stdout")?;

    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let start = sf_shared::monotonic_now();
    let tick = if args.status_every.is_zero() {
        Duration::from_secs(3600)
    } else {
        args.status_every
    };
    let mut ticker = tokio::time::interval(tick);
    ticker.tick().await;
    loop {
        let remaining = args
            .duration
            .map(|d| d.saturating_sub(start.elapsed()))
            .unwrap_or(Duration::from_secs(3600));
        tokio::select! {
            _ = term.recv() => break,
            _ = int.recv() => break,
            _ = tokio::time::sleep(remaining), if args.duration.is_some() => break,
            _ = ticker.tick() => {
                if !args.status_every.is_zero() {
                    let _ = writeln!(out, "{}", status_line(&sim.handle().snapshot()));
                }
            }
        }
    }
    let last = sim.handle().snapshot();
    let _ = writeln!(out, "sf-sim pioneer: exiting; {}", status_line(&last));
    drop(sim);
    Ok(())
}
