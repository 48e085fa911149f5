//! The real binaries: `robot-agent drive` against the simulator, killed with
//! SIGKILL (the robot's watchdog must stop it, and nothing may revive it),
//! stopped with SIGTERM (a clean VEL 0, RVEL 0, ENABLE 0, CLOSE), and run to
//! the end of `--for` against a simulated Pioneer behind a symlinked pty
//! (the `sf-sim pioneer --link` process itself is tested in `sim/tests`).
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

mod pioneer_util;

use std::io::Read as _;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use pioneer_util::*;
use sf_arcos::command::num;
use sf_sim_pioneer::{PtySim, SimConfig, SimLinkState};

fn agent() -> Command {
    Command::new(env!("CARGO_BIN_EXE_robot-agent"))
}

fn spawn_drive(port: &Path, duration: &str) -> Child {
    agent()
        .args(["drive", "--port"])
        .arg(port)
        .args(["--vel", "200", "--rvel", "0", "--for", duration])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn robot-agent drive")
}

/// Waits for the child to exit, killing it after `limit`.
fn wait_exit(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let end = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        if Instant::now() >= end {
            let _ = child.kill();
            panic!("robot-agent did not exit within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn output(child: &mut Child) -> (String, String) {
    let mut out = String::new();
    let mut err = String::new();
    if let Some(mut s) = child.stdout.take() {
        let _ = s.read_to_string(&mut out);
    }
    if let Some(mut s) = child.stderr.take() {
        let _ = s.read_to_string(&mut err);
    }
    (out, err)
}

#[test]
fn killed_agent_is_stopped_by_the_watchdog_and_never_revived() {
    let sim = sim(SimConfig::default());
    let mut child = spawn_drive(sim.slave_path(), "60s");
    let Some(moving) = wait_sim(&sim, Duration::from_secs(20), |s| s.speed_mm_per_s >= 190.0)
    else {
        let _ = child.kill();
        let (out, err) = output(&mut child);
        panic!("the robot never reached speed:\n{out}\n{err}");
    };
    assert_eq!(moving.state, SimLinkState::Open);
    child.kill().expect("SIGKILL the agent");
    let _ = child.wait();
    let (out, _) = output(&mut child);
    assert!(
        out.lines().filter(|l| l.starts_with("sip ")).count() > 3,
        "{out}"
    );

    let watchdog = SimConfig::default().watchdog;
    let stopped = wait_sim(&sim, Duration::from_secs(10), |s| {
        s.watchdog_trips == 1 && s.speed_mm_per_s == 0.0
    })
    .expect("the watchdog stops the robot");
    let last_packet = stopped.last_packet_at;
    let trip = stopped.last_trip_at.expect("trip time") - last_packet;
    let at_rest = stopped.last_stop_at.expect("stop time") - last_packet;
    // 200 mm/s at the default 300 mm/s² deceleration takes 0.67 s.
    let braking = Duration::from_secs_f64(200.0 / 300.0 + 0.05);
    println!("killed: watchdog tripped {trip:?} and the robot was at rest {at_rest:?} after the last packet");
    assert!(
        trip >= watchdog && trip <= watchdog + Duration::from_millis(50),
        "{trip:?}"
    );
    assert!(at_rest <= watchdog + braking, "{at_rest:?}");

    // Left alone it stays put; a new driver recovers it without a revival.
    sim.handle().lock().reset_peak();
    std::thread::sleep(Duration::from_millis(500));
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    assert_eq!(driver.status().left_open_recoveries, 1);
    service_until(&mut driver, Duration::from_millis(500), |_| false);
    let snap = sim.handle().snapshot();
    assert_eq!(snap.revivals, 0);
    assert_eq!(
        snap.peak_speed_mm_per_s, 0.0,
        "the robot moved after the kill"
    );
}

#[test]
fn sigterm_stops_the_robot_and_closes_the_session() {
    let sim = sim(SimConfig::default());
    let mut child = spawn_drive(sim.slave_path(), "60s");
    if wait_sim(&sim, Duration::from_secs(20), |s| s.speed_mm_per_s >= 150.0).is_none() {
        let _ = child.kill();
        panic!("the robot never moved: {:?}", output(&mut child));
    }
    let pid = Pid::from_raw(i32::try_from(child.id()).expect("pid fits"));
    kill(pid, Signal::SIGTERM).expect("SIGTERM the agent");
    let status = wait_exit(&mut child, Duration::from_secs(10));
    let (_, err) = output(&mut child);
    assert!(status.success(), "{status}: {err}");
    assert!(err.contains("SIGTERM"), "{err}");
    let snap = wait_sim(&sim, Duration::from_secs(3), |s| {
        s.state == SimLinkState::Wait
    })
    .expect("CLOSE arrived");
    assert_eq!(
        (snap.closes, snap.motors_enabled, snap.speed_mm_per_s),
        (1, false, 0.0)
    );
    let robot = sim.handle().lock();
    let tail: Vec<_> = robot.command_log().map(|(_, c)| (c.cmd, c.int())).collect();
    let tail = &tail[tail.len().saturating_sub(4)..];
    assert_eq!(
        tail,
        &[
            (num::VEL, Some(0)),
            (num::RVEL, Some(0)),
            (num::ENABLE, Some(0)),
            (num::CLOSE, Some(1))
        ]
    );
}

#[test]
fn drive_for_two_seconds_against_a_linked_pty_prints_sips() {
    let dir = tempfile::tempdir().expect("temp dir");
    let link = dir.path().join("pioneer.tty");
    let sim = PtySim::spawn(SimConfig::default(), Some(&link)).expect("sim on a linked pty");
    assert!(link.exists());

    let mut drive = spawn_drive(&link, "2s");
    let status = wait_exit(&mut drive, Duration::from_secs(30));
    let (out, err) = output(&mut drive);
    assert!(status.success(), "{status}: {err}");
    let sips: Vec<_> = out.lines().filter(|l| l.starts_with("sip ")).collect();
    println!(
        "drive printed {} SIP lines; last: {:?}",
        sips.len(),
        sips.last()
    );
    assert!(sips.len() >= 10, "{out}\n{err}");
    let last = sips.last().expect("a SIP line");
    let x_mm: f64 = last
        .split_whitespace()
        .find_map(|f| f.strip_prefix("x_mm="))
        .and_then(|v| v.parse().ok())
        .expect("x_mm field");
    assert!(x_mm > 100.0, "{last}");
    assert!(err.contains("stopped after"), "{err}");

    assert_eq!(sim.handle().snapshot().sessions, 1);
    drop(sim);
    assert!(!link.exists(), "the link was left behind");
}
