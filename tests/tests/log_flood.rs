//! Warnings that a zenoh peer can trigger are rate-limited at their call
//! sites (issue 17, item 11; `sf_shared::log_limit`). A peer on loopback
//! floods the real processes for `FLOOD_S` seconds at about `RATE_HZ` per
//! kind, and the test counts each call site's warn lines in the process's
//! captured stderr: at most one per `log_limit::DEFAULT_INTERVAL` (plus
//! one), where an unlimited call site writes one per message (hundreds).
//! The process's own telemetry counters show that the flood arrived, so the
//! test cannot pass by the flood going nowhere.
//!
//! - `robot-agent run --camera none --sim`: undecodable commands, commands
//!   for another robot, stale commands (issued an hour ago), refused
//!   commands (ClearEStop with no e-stop) and undecodable estimates;
//! - `perception-server run`: EnrollTarget commands for a robot with no
//!   frame yet (each enrolment fails).
//!
//! The server's other limited warning (an estimate whose put failed) cannot
//! be triggered from outside. Needs the workspace binaries
//! (`cargo build --workspace --bins`); the server part also the model
//! (`bash deploy/setup.sh`).
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use e2e_tests::{missing_model_inputs, workspace_binary, KillOnDrop};
use sf_shared::config::ZenohSettings;
use sf_shared::log_limit::DEFAULT_INTERVAL;
use sf_shared::wire::{self, CommandAction, Telemetry};

/// How long each flood lasts, s.
const FLOOD_S: f64 = 8.0;
/// Messages of each kind per second.
const RATE_HZ: f64 = 100.0;

/// Warn lines one limited call site may write during the flood.
fn allowed_lines() -> usize {
    (FLOOD_S / DEFAULT_INTERVAL.as_secs_f64()).floor() as usize + 2
}

/// Messages of each kind the flood must have delivered (half of those sent).
fn delivered_at_least() -> u64 {
    (FLOOD_S * RATE_HZ / 2.0) as u64
}

/// A workspace binary, which must be built.
fn built(name: &str) -> PathBuf {
    let bin = workspace_binary(name);
    assert!(
        bin.is_file(),
        "{} missing: build the workspace binaries first (`cargo build --workspace --bins`)",
        bin.display()
    );
    bin
}

fn loopback_endpoint() -> String {
    format!(
        "tcp/127.0.0.1:{}",
        sf_shared::session::free_loopback_port().expect("free port")
    )
}

fn command(robot: &str, operator: &str, issued_ns: u64, action: CommandAction) -> Vec<u8> {
    wire::encode(&wire::Command {
        robot_id: robot.into(),
        operator: operator.into(),
        issued_ns,
        action,
    })
}

/// The newest telemetry counters of `key` (none before its first message).
type Latest = Arc<Mutex<Option<BTreeMap<String, u64>>>>;

/// Keeps the newest telemetry counters of `key`.
async fn watch_counters(
    session: &zenoh::Session,
    key: &str,
) -> (zenoh::pubsub::Subscriber<()>, Latest) {
    let latest: Latest = Arc::default();
    let sink = Arc::clone(&latest);
    let subscriber = session
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            if let Ok(t) = wire::decode::<Telemetry>(&sample.payload().to_bytes()) {
                *sink.lock().unwrap_or_else(|p| p.into_inner()) = Some(t.counters);
            }
        })
        .await
        .expect("telemetry subscriber");
    (subscriber, latest)
}

/// `line` without its ANSI colour sequences (tracing colours a file too).
fn plain(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Warn lines of `log` that contain `needle`.
fn count_lines(log: &str, needle: &str) -> usize {
    log.lines()
        .map(plain)
        .filter(|l| l.contains(" WARN ") && l.contains(needle))
        .count()
}

/// Waits for the first telemetry message.
async fn wait_for_telemetry(counters: &Latest, within: Duration, log: &Path) {
    let deadline = Instant::now() + within;
    while counters.lock().unwrap_or_else(|p| p.into_inner()).is_none() {
        assert!(
            Instant::now() < deadline,
            "no telemetry in {within:?}; log:\n{}",
            std::fs::read_to_string(log).unwrap_or_default()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Puts what `messages` makes, `RATE_HZ` times a second for `FLOOD_S`;
/// then, once the last telemetry is out, the counters and the log.
async fn flood(
    session: &zenoh::Session,
    counters: &Latest,
    log: &Path,
    mut messages: impl FnMut() -> Vec<(String, Vec<u8>)>,
) -> (BTreeMap<String, u64>, String) {
    let started = Instant::now();
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let mut next = Instant::now();
    while started.elapsed().as_secs_f64() < FLOOD_S {
        for (key, payload) in messages() {
            let _ = session.put(key, payload).await;
        }
        next += period;
        tokio::time::sleep_until(next.into()).await;
    }
    // The last counters out (telemetry comes once a second at most).
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let counters = counters
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone()
        .unwrap_or_default();
    (counters, std::fs::read_to_string(log).unwrap_or_default())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_bad_commands_and_estimates_writes_few_agent_warnings() {
    let agent_bin = built("robot-agent");
    let sim_bin = built("sf-sim");
    let dir = tempfile::tempdir().expect("temp dir");
    let endpoint = loopback_endpoint();
    let robot = "flood-agent";
    // The robot: a simulated Pioneer on a pty.
    let pty = dir.path().join("pioneer");
    let _pioneer = KillOnDrop(
        Command::new(&sim_bin)
            .arg("pioneer")
            .arg("--link")
            .arg(&pty)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.path().join("pioneer.log")).expect("log file"))
            .spawn()
            .expect("start sf-sim pioneer"),
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    while !pty.exists() {
        assert!(
            Instant::now() < deadline,
            "no pty from sf-sim pioneer in 30 s"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let log_path = dir.path().join("agent.log");
    let _agent = KillOnDrop(
        Command::new(&agent_bin)
            .args(["run", "--camera", "none", "--robot-id", robot, "--port"])
            .arg(&pty)
            .args(["--listen", &endpoint, "--for", "60s"])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log_path).expect("log file"))
            .spawn()
            .expect("start robot-agent"),
    );
    let session = sf_shared::session::open(&ZenohSettings::connecting(&endpoint))
        .await
        .expect("zenoh session");
    let (_telemetry, counters) =
        watch_counters(&session, &format!("follow/{robot}/telemetry/robot-agent")).await;
    wait_for_telemetry(&counters, Duration::from_secs(60), &log_path).await;

    let cmd_key = format!("follow/{robot}/cmd");
    let target_key = format!("follow/{robot}/target");
    let (counters, log) = flood(&session, &counters, &log_path, || {
        let now_ns = sf_shared::unix_time_ns();
        let an_hour_ago = now_ns.saturating_sub(3_600_000_000_000);
        vec![
            (cmd_key.clone(), b"not a command".to_vec()),
            (
                cmd_key.clone(),
                command(
                    "someone-else",
                    "flood-foreign",
                    now_ns,
                    CommandAction::StopFollowing,
                ),
            ),
            (
                cmd_key.clone(),
                command(
                    robot,
                    "flood-stale",
                    an_hour_ago,
                    CommandAction::StartFollowing,
                ),
            ),
            (
                cmd_key.clone(),
                command(robot, "flood-refused", now_ns, CommandAction::ClearEStop),
            ),
            (target_key.clone(), b"not an estimate".to_vec()),
        ]
    })
    .await;
    let sites = [
        (
            "commands_undecodable",
            "ignoring a payload on follow/flood-agent/cmd",
        ),
        (
            "commands_foreign",
            "ignoring a command for robot \"someone-else\"",
        ),
        ("commands_stale", "from \"flood-stale\": refused"),
        ("commands_refused", "from \"flood-refused\": refused"),
        (
            "estimates_undecodable",
            "ignoring a payload on follow/flood-agent/target",
        ),
    ];
    let mut report = Vec::new();
    for (counter, needle) in sites {
        let delivered = counters.get(counter).copied().unwrap_or(0);
        let lines = count_lines(&log, needle);
        report.push(format!(
            "{counter}: {delivered} delivered, {lines} warn lines"
        ));
    }
    let report = report.join("\n");
    println!("agent flood over {FLOOD_S} s at {RATE_HZ} Hz per kind:\n{report}");
    for (counter, needle) in sites {
        let delivered = counters.get(counter).copied().unwrap_or(0);
        assert!(
            delivered >= delivered_at_least(),
            "{counter}: only {delivered} of the flood arrived (want {})\n{report}",
            delivered_at_least()
        );
        let lines = count_lines(&log, needle);
        assert!(
            (1..=allowed_lines()).contains(&lines),
            "{counter}: {lines} warn lines for {delivered} messages (want 1..={})\n{report}",
            allowed_lines()
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_failing_enrolments_writes_few_server_warnings() {
    let missing = missing_model_inputs();
    if !missing.is_empty() {
        eprintln!("SKIP log_flood (server): missing {missing:?} (run `bash deploy/setup.sh`)");
        return;
    }
    let server_bin = built("perception-server");
    let dir = tempfile::tempdir().expect("temp dir");
    let endpoint = loopback_endpoint();
    let robot = "flood-server";
    let config_path = dir.path().join("server.toml");
    std::fs::write(
        &config_path,
        format!("[server]\nrobots = [\"{robot}\"]\ntelemetry_period_s = 0.5\npreview_hz = 0.0\n"),
    )
    .expect("write config");
    let log_path = dir.path().join("server.log");
    let _server = KillOnDrop(
        Command::new(&server_bin)
            .args(["run", "--config"])
            .arg(&config_path)
            .args(["--listen", &endpoint])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log_path).expect("log file"))
            .spawn()
            .expect("start perception-server"),
    );
    let session = sf_shared::session::open(&ZenohSettings::connecting(&endpoint))
        .await
        .expect("zenoh session");
    let (_telemetry, counters) = watch_counters(
        &session,
        &format!("follow/{robot}/telemetry/perception-server"),
    )
    .await;
    // Telemetry once the worker runs (the model loads first).
    wait_for_telemetry(&counters, Duration::from_secs(120), &log_path).await;

    let cmd_key = format!("follow/{robot}/cmd");
    let (counters, log) = flood(&session, &counters, &log_path, || {
        vec![(
            cmd_key.clone(),
            command(
                robot,
                "flood-enrol",
                sf_shared::unix_time_ns(),
                CommandAction::EnrollTarget { person_index: None },
            ),
        )]
    })
    .await;
    let delivered = counters.get("enrol_commands").copied().unwrap_or(0);
    let lines = count_lines(&log, "enrolment failed");
    println!("server flood over {FLOOD_S} s at {RATE_HZ} Hz: enrol_commands {delivered}, {lines} warn lines");
    assert!(
        delivered >= delivered_at_least(),
        "only {delivered} enrolment commands arrived (want {})",
        delivered_at_least()
    );
    assert!(
        (1..=allowed_lines()).contains(&lines),
        "{lines} 'enrolment failed' warn lines for {delivered} commands (want 1..={}); log:\n{}",
        allowed_lines(),
        log.lines().take(40).collect::<Vec<_>>().join("\n")
    );
}
