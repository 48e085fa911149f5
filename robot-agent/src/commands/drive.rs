//! `robot-agent drive`: a manual test tool. Connects to the robot, enables
//! the motors, holds one VEL/RVEL for a while and prints every SIP it
//! receives, one line each. Stops the robot (VEL 0, RVEL 0, ENABLE 0, CLOSE)
//! when the time is up, on SIGINT/SIGTERM, and on any error.

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;

use crate::pioneer::{Pioneer, PioneerConfig, PioneerStatus, SerialOpener};

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Serial device of the robot, or an `sf-sim pioneer --link` path.
    #[arg(long)]
    pub port: PathBuf,
    /// Forward speed, mm/s (+ forward).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub vel: f64,
    /// Turn rate, deg/s (+ counter-clockwise).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub rvel: f64,
    /// How long to drive, e.g. `2s`, `500ms`, `1m`.
    #[arg(long = "for", value_parser = parse_duration, default_value = "2s")]
    pub duration: Duration,
    /// Baud rate tried first.
    #[arg(long, default_value_t = 9600)]
    pub baud: u32,
    /// Leave the motors off (only read SIPs).
    #[arg(long)]
    pub no_enable: bool,
    /// A TOML file with the driver settings (the `[pioneer]` keys, at top level).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Parses `2s`, `500ms`, `1.5s`, `1m` or a bare number of seconds.
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    let (num, scale) = if let Some(v) = t.strip_suffix("ms") {
        (v, 0.001)
    } else if let Some(v) = t.strip_suffix('s') {
        (v, 1.0)
    } else if let Some(v) = t.strip_suffix('m') {
        (v, 60.0)
    } else {
        (t, 1.0)
    };
    let value: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a duration like 2s or 500ms"))?;
    if !value.is_finite() || value < 0.0 || value * scale > 1e7 {
        return Err(format!("`{text}` is out of range"));
    }
    Ok(Duration::from_secs_f64(value * scale))
}

/// One line per SIP: what the robot reports, in units.
pub fn sip_line(elapsed: Duration, s: &PioneerStatus) -> String {
    format!(
        "sip t={:.2}s x_mm={:.1} y_mm={:.1} th_deg={:.1} vel_mm_s={:.0} rvel_deg_s={:.1} \
         cmd={}/{} battery_v={:.1} motors={} estop={} stall={}{} bumpers={:02x}/{:02x}",
        elapsed.as_secs_f64(),
        s.pose.x_mm,
        s.pose.y_mm,
        s.pose.theta_rad.to_degrees(),
        s.vel_mm_per_s,
        s.rvel_deg_per_s,
        s.commanded_vel_mm_per_s,
        s.commanded_rvel_deg_per_s,
        s.battery_v,
        if s.motors_enabled { "on" } else { "off" },
        u8::from(s.estop),
        u8::from(s.stall_left),
        u8::from(s.stall_right),
        s.front_bumpers,
        s.rear_bumpers,
    )
}

/// Runs the command.
pub async fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = match &args.config {
        Some(path) => sf_shared::config::load_toml::<PioneerConfig>(path)?,
        None => PioneerConfig::default(),
    };
    cfg.port = args.port.clone();
    cfg.baud = args.baud;
    let stop = Arc::new(AtomicBool::new(false));
    let signals = spawn_signal_watch(Arc::clone(&stop))?;
    let result = tokio::task::spawn_blocking(move || drive(&args, &cfg, &stop))
        .await
        .context("drive thread")?;
    signals.abort();
    result
}

fn spawn_signal_watch(stop: Arc<AtomicBool>) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    Ok(tokio::spawn(async move {
        tokio::select! {
            _ = term.recv() => eprintln!("drive: SIGTERM, stopping the robot"),
            _ = int.recv() => eprintln!("drive: SIGINT, stopping the robot"),
        }
        stop.store(true, Ordering::SeqCst);
    }))
}

fn drive(args: &Args, cfg: &PioneerConfig, stop: &AtomicBool) -> anyhow::Result<()> {
    let opener = SerialOpener {
        path: cfg.port.clone(),
    };
    let mut robot = Pioneer::connect(Box::new(opener), cfg)
        .with_context(|| format!("connecting to the robot on {}", cfg.port.display()))?;
    let clock = std::sync::Arc::clone(robot.clock());
    let start = clock.now();
    {
        let s = robot.status();
        let id = s.identity.as_ref();
        eprintln!(
            "drive: connected to {} ({}) at {} baud; vel {} mm/s, rvel {} deg/s for {:?}",
            id.map_or("?", |i| i.name.as_str()),
            id.map_or("?", |i| i.subclass.as_str()),
            s.baud.unwrap_or(0),
            args.vel,
            args.rvel,
            args.duration
        );
    }
    if !args.no_enable {
        robot.enable_motors(true);
    }
    let mut printed = robot.status().sips;
    let mut stdout = std::io::stdout().lock();
    while !stop.load(Ordering::SeqCst)
        && clock.now().saturating_duration_since(start) < args.duration
    {
        robot.set_motion(args.vel, args.rvel);
        match robot.service(Duration::from_millis(20)) {
            Ok(s) => {
                if s.sips != printed {
                    printed = s.sips;
                    // A closed stdout (a pipe reader gone) must not stop the shutdown below.
                    let _ = writeln!(
                        stdout,
                        "{}",
                        sip_line(clock.now().saturating_duration_since(start), s)
                    );
                }
            }
            Err(err) => eprintln!("drive: {err}"),
        }
    }
    let final_status = robot.status().clone();
    robot.shutdown().context("stopping the robot")?;
    let _ = stdout.flush();
    eprintln!(
        "drive: stopped after {:.2}s: {} SIPs, pose x_mm={:.1} y_mm={:.1} th_deg={:.1}, \
         {} bad checksums, {} link losses",
        clock.now().saturating_duration_since(start).as_secs_f64(),
        final_status.sips,
        final_status.pose.x_mm,
        final_status.pose.y_mm,
        final_status.pose.theta_rad.to_degrees(),
        final_status.decode.bad_checksums,
        final_status.link_losses
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse() {
        assert_eq!(parse_duration("2s"), Ok(Duration::from_secs(2)));
        assert_eq!(parse_duration("500ms"), Ok(Duration::from_millis(500)));
        assert_eq!(parse_duration("1.5"), Ok(Duration::from_millis(1500)));
        assert_eq!(parse_duration("1m"), Ok(Duration::from_secs(60)));
        assert!(parse_duration("fast").is_err());
        assert!(parse_duration("-1s").is_err());
    }
}
