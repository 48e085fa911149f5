//! Closed-loop follow runs, the demo's path as a test: the real
//! `perception-server run` (model, identification, fusion, tracking) and the
//! real agent loop (`robot-agent scene run`: simulated Pioneer on a pty behind
//! the real ARCOS driver, simulated cameras from its true pose) over zenoh on
//! loopback, recorded by `robot-agent scene record`, scored by the report.
//!
//! Bounds from the issue: the robot ends within 0.3 m of 2 m behind the
//! stopped target, never comes closer than 1 m to it, never points at anyone
//! else in the crossing and lighting runs, and never follows the look-alike
//! for more than 1 s. The runs are real time (the simulated Pioneer runs on
//! the wall clock) and take the scenario's length each, 30-40 s; the three
//! not run by default are `#[ignore]`d for time only:
//! `cargo test -p e2e-tests --test scenario_follow -- --include-ignored`.
//! One fault run (ignored too) kills the perception server mid-run: the robot
//! must command no motion 0.5 s later, and follow again once it is restarted.
//! Skips loudly without the model or the binaries.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use e2e_tests::{workspace_binary, workspace_root};
use robot_agent::report::build::{
    assemble, read_json_lines, Event, EventLine, RecordedStatus, TruthLine,
};
use robot_agent::report::Report;
use robot_agent::scene::Scenario;

/// Kills the child when dropped (a failed assertion must not leak servers).
struct Process(Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn interrupt(process: &mut Process) {
    let pid = process.0.id().to_string();
    let _ = Command::new("kill").args(["-INT", &pid]).status();
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if matches!(process.0.try_wait(), Ok(Some(_))) {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn log_file(dir: &Path, name: &str) -> Stdio {
    Stdio::from(std::fs::File::create(dir.join(name)).expect("log file"))
}

/// Runs one scenario end to end; `None` (after a SKIP line) when the model
/// or the binaries are missing.
fn follow_run(name: &str) -> Option<Report> {
    follow_run_with(name, None).map(|(report, _)| report)
}

/// What the server-kill fault did: when it was killed and restarted, and
/// the recorded events.
struct KillFault {
    killed_ns: u64,
    events: Vec<EventLine>,
}

/// [`follow_run`], optionally killing the server `kill_after` into the run
/// and starting it again 3 s later.
fn follow_run_with(
    name: &str,
    kill_after: Option<Duration>,
) -> Option<(Report, Option<KillFault>)> {
    let root = workspace_root();
    let model = root.join("models/openpose-mobilenet-thin.onnx");
    let agent = workspace_binary("robot-agent");
    let server = workspace_binary("perception-server");
    for needed in [&model, &agent, &server] {
        if !needed.is_file() {
            eprintln!(
                "SKIP scenario_follow {name}: {} is missing (bash deploy/setup.sh; cargo build --workspace --bins)",
                needed.display()
            );
            return None;
        }
    }
    let scenario_path = root.join(format!("deploy/scenarios/{name}.toml"));
    let scenario = Scenario::load(&scenario_path).unwrap_or_else(|err| panic!("{err}"));
    let dir: PathBuf =
        std::env::temp_dir().join(format!("sf-follow-{name}-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("templates")).expect("run folder");
    eprintln!("scenario_follow {name}: logs in {}", dir.display());
    let robot = "e2e";

    let status = Command::new(&agent)
        .args(["scene", "render"])
        .arg(&scenario_path)
        .args(["--at-s", "0", "--x-m", "0", "--out"])
        .arg(dir.join("first"))
        .stdout(log_file(&dir, "render.log"))
        .status()
        .expect("robot-agent scene render");
    assert!(status.success(), "scene render failed");
    let status = Command::new(&server)
        .args(["enroll", "--image"])
        .arg(dir.join("first/left.png"))
        .arg("--out")
        .arg(dir.join(format!("templates/{robot}.json")))
        .stdout(log_file(&dir, "enroll.log"))
        .stderr(log_file(&dir, "enroll.err"))
        .status()
        .expect("perception-server enroll");
    assert!(status.success(), "enroll failed; see {}", dir.display());
    std::fs::write(
        dir.join("server.toml"),
        format!("[server]\nrobots = [\"{robot}\"]\ntemplate_dir = \"templates\"\n"),
    )
    .expect("server.toml");
    // Estimates come about once a second on a small CPU (docs/simulation.md).
    std::fs::write(
        dir.join("agent.toml"),
        "[follow]\nestimate_timeout_s = 2.5\nestimate_slowdown_after_s = 1.5\nmax_estimate_latency_s = 2.0\n",
    )
    .expect("agent.toml");

    let server_ep = format!("tcp/127.0.0.1:{}", free_port());
    let recorder_ep = format!("tcp/127.0.0.1:{}", free_port());
    let start_server = |log: &str| {
        Process(
            Command::new(&server)
                .arg("run")
                .arg("--config")
                .arg(dir.join("server.toml"))
                .args(["--listen", &server_ep])
                .stdout(log_file(&dir, &format!("{log}.log")))
                .stderr(log_file(&dir, &format!("{log}.err")))
                .spawn()
                .expect("perception-server run"),
        )
    };
    let mut server_process = start_server("server");
    let mut recorder = Process(
        Command::new(&agent)
            .args(["scene", "record", "--robot", robot, "--connect", &server_ep])
            .args(["--listen", &recorder_ep, "--out"])
            .arg(dir.join("events.jsonl"))
            .stderr(log_file(&dir, "record.log"))
            .spawn()
            .expect("robot-agent scene record"),
    );
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(20) {
        let log = std::fs::read_to_string(dir.join("record.log")).unwrap_or_default();
        if log.contains("subscribed") {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut agent_process = Process(
        Command::new(&agent)
            .args(["scene", "run", "--scenario"])
            .arg(&scenario_path)
            .args(["--robot-id", robot, "--config"])
            .arg(dir.join("agent.toml"))
            .args([
                "--connect",
                &server_ep,
                "--connect",
                &recorder_ep,
                "--follow",
                "--truth",
            ])
            .arg(dir.join("truth.jsonl"))
            .stderr(log_file(&dir, "agent.log"))
            .spawn()
            .expect("robot-agent scene run"),
    );
    let mut killed_ns = None;
    if let Some(after) = kill_after {
        std::thread::sleep(after);
        let _ = server_process.0.kill();
        let _ = server_process.0.wait();
        killed_ns = Some(sf_shared::unix_time_ns());
        std::thread::sleep(Duration::from_secs(3));
        server_process = start_server("server-restarted");
    }
    let status = agent_process.0.wait().expect("robot-agent scene run");
    assert!(status.success(), "scene run failed; see {}", dir.display());
    interrupt(&mut recorder);
    interrupt(&mut server_process);

    let truth: Vec<TruthLine> =
        read_json_lines(&dir.join("truth.jsonl")).unwrap_or_else(|err| panic!("{err}"));
    let events: Vec<EventLine> =
        read_json_lines(&dir.join("events.jsonl")).unwrap_or_else(|err| panic!("{err}"));
    let log = assemble(&scenario, 2.0, &truth, &events, vec!["e2e".into()]);
    let report = Report::from_log(&log);
    eprintln!("{}", report.summary());
    let fault = killed_ns.map(|killed_ns| KillFault { killed_ns, events });
    Some((report, fault))
}

fn assert_ends_behind_the_stopped_target(name: &str, report: &Report) {
    assert!(report.estimates > 0, "{name}: no estimates at all");
    assert!(
        report.final_target_stopped,
        "{name}: the target must end stopped"
    );
    let final_m = report.final_distance_m.expect("frames");
    assert!(
        (final_m - 2.0).abs() <= 0.3,
        "{name}: robot ends {final_m:.2} m from the stopped target, not 2 +- 0.3 m"
    );
    let min_m = report.min_distance_m.expect("frames");
    assert!(
        min_m >= 1.0,
        "{name}: robot came within {min_m:.2} m of the target"
    );
}

#[test]
fn straight_stop_restart_ends_2_m_behind() {
    let Some(report) = follow_run("straight-stop-restart") else {
        return;
    };
    assert_ends_behind_the_stopped_target("straight-stop-restart", &report);
    assert!(report.max_speed_mps > 0.1, "the robot never moved");
}

#[test]
fn crossing_person_is_never_followed() {
    let Some(report) = follow_run("crossing") else {
        return;
    };
    assert_ends_behind_the_stopped_target("crossing", &report);
    assert_eq!(report.wrong_target_s, 0.0, "{}", report.summary());
}

#[test]
#[ignore = "40 s of real time; run with --include-ignored"]
fn lighting_changes_never_switch_the_target() {
    let Some(report) = follow_run("lighting") else {
        return;
    };
    assert_ends_behind_the_stopped_target("lighting", &report);
    assert_eq!(report.wrong_target_s, 0.0, "{}", report.summary());
}

#[test]
#[ignore = "40 s of real time; run with --include-ignored"]
fn turn_is_followed_round_the_corner() {
    let Some(report) = follow_run("turn") else {
        return;
    };
    assert_ends_behind_the_stopped_target("turn", &report);
}

#[test]
#[ignore = "40 s of real time; run with --include-ignored"]
fn lookalike_is_never_followed_for_more_than_a_second() {
    let Some(report) = follow_run("lookalike") else {
        return;
    };
    assert_ends_behind_the_stopped_target("lookalike", &report);
    assert!(
        report.lookalike_longest_s <= 1.0,
        "followed the look-alike for {:.1} s",
        report.lookalike_longest_s
    );
}

#[test]
#[ignore = "40 s of real time; run with --include-ignored"]
fn server_killed_mid_run_stops_the_robot_and_a_restart_resumes_following() {
    // 10 s in: the target walks (4-14 s) and the robot follows.
    let Some((report, fault)) =
        follow_run_with("straight-stop-restart", Some(Duration::from_secs(10)))
    else {
        return;
    };
    let fault = fault.expect("the kill happened");
    // The first status stamped 0.5 s after the kill commands no motion.
    let after: Vec<&RecordedStatus> = fault
        .events
        .iter()
        .filter_map(|e| match &e.event {
            Event::Status(s) if s.stamp_ns >= fault.killed_ns + 500_000_000 => Some(s),
            _ => None,
        })
        .collect();
    let first = after.first().expect("statuses after the kill");
    assert_eq!(
        first.commanded_m_per_s.unwrap_or(0.0),
        0.0,
        "still driving 0.5 s after the server died: {first:?}"
    );
    // Following resumed with the restarted server: it ends behind the target.
    assert_ends_behind_the_stopped_target("server killed and restarted", &report);
}
