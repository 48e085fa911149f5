//! Every stream is readable with a tap nobody here wrote: the real `zenoh`
//! command of PyPI's zenoh-cli (installed into `.venv/` by deploy/setup.sh).
//!
//! A session publishes real messages through `sf_shared::publish`; the CLI,
//! as a client of that session on loopback, runs exactly the commands the
//! README documents:
//!
//! ```text
//! zenoh --mode client --connect tcp/HOST:7447 --cfg 'scouting/multicast/enabled:false' \
//!       subscribe -k 'follow/**' --decoder json --line '{key} {value}'
//! zenoh ... liveliness sub -k 'follow/**' --history
//! ```
//!
//! The JSON mirrors must print as JSON with the message's fields (frames as
//! sizes, never image bytes); the binary streams must not print at all (the
//! JSON decoder refuses them), and every node's liveliness token must show as
//! ALIVE, then DROPPED when the node goes.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use e2e_tests::{tap_samples, workspace_root, KillOnDrop};
use serde_json::Value;
use sf_shared::config::ZenohSettings;
use sf_shared::keys::RobotKeys;
use sf_shared::publish::{declare_alive, declare_server_alive};
use sf_shared::wire::{Command as RobotCommand, CommandAction};

const ROBOT: &str = "cli-r1";
/// How long the CLI may take to start and deliver (Python + zenoh start-up).
const DEADLINE: Duration = Duration::from_secs(60);

/// The zenoh-cli console script, or `None` (and a loud SKIP) when it is not installed.
fn zenoh_cli() -> Option<PathBuf> {
    let path = workspace_root().join(".venv/bin/zenoh");
    e2e_tests::require_file(
        "zenoh_cli_tap",
        path,
        "bash deploy/setup.sh installs zenoh-cli 0.7.0 from PyPI into .venv",
    )
}

/// Lines of a child's stream, readable with a timeout.
fn lines_of(stream: impl std::io::Read + Send + 'static) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::sync_channel(1024);
    std::thread::Builder::new()
        .name("cli-lines".into())
        .spawn(move || {
            for line in BufReader::new(stream).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        })
        .expect("spawn reader thread");
    rx
}

fn spawn_cli(cli: &PathBuf, endpoint: &str, args: &[&str]) -> KillOnDrop {
    KillOnDrop(
        Command::new(cli)
            .args([
                "--mode",
                "client",
                "--connect",
                endpoint,
                "--cfg",
                "scouting/multicast/enabled:false",
            ])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("start {}: {e}", cli.display())),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zenoh_cli_json_decoder_reads_every_stream_through_its_json_mirror() {
    let Some(cli) = zenoh_cli() else { return };
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = sf_shared::session::open(&ZenohSettings::listening(&endpoint))
        .await
        .expect("open the publishing session");
    let mut streams = tap_samples::RobotStreams::declare(&session, ROBOT, "cli-test")
        .await
        .expect("declare the robot's streams");

    let mut tap = spawn_cli(
        &cli,
        &endpoint,
        &[
            "subscribe",
            "-k",
            "follow/**",
            "--decoder",
            "json",
            "--line",
            "{key} {value}",
        ],
    );
    let stdout = lines_of(tap.0.stdout.take().expect("cli stdout"));
    let stderr = lines_of(tap.0.stderr.take().expect("cli stderr"));

    let expected_mirrors = [
        "follow/cli-r1/json/stereo",
        "follow/cli-r1/json/target",
        "follow/cli-r1/json/status",
        "follow/cli-r1/json/cmd",
        "follow/cli-r1/json/telemetry/robot-agent",
    ];
    let mut seen: BTreeMap<String, Value> = BTreeMap::new();
    let mut printed_keys = Vec::new();
    let deadline = Instant::now() + DEADLINE;
    let mut sequence = 0u64;
    while seen.len() < expected_mirrors.len() {
        assert!(
            Instant::now() < deadline,
            "zenoh-cli printed only {:?} within {DEADLINE:?}; its stderr:\n{}",
            seen.keys().collect::<Vec<_>>(),
            stderr.try_iter().collect::<Vec<_>>().join("\n")
        );
        // The CLI subscribes a moment after it starts; keep publishing until
        // every mirror has been printed once.
        sequence += 1;
        streams
            .publish_round(sequence, 30_000, 28_000)
            .await
            .expect("publish a round");
        while let Ok(line) = stdout.recv_timeout(Duration::from_millis(250)) {
            let (key, json) = line
                .split_once(' ')
                .unwrap_or_else(|| panic!("line without a value: {line}"));
            let value: Value = serde_json::from_str(json)
                .unwrap_or_else(|e| panic!("zenoh-cli printed non-JSON {json:?}: {e}"));
            assert!(
                json.len() < 1_000,
                "{key}: {} byte line (image bytes leaked?)",
                json.len()
            );
            printed_keys.push(key.to_string());
            seen.insert(key.to_string(), value);
        }
    }

    // Only mirrors print: the JSON decoder refuses the bincode streams.
    for key in &printed_keys {
        assert!(
            expected_mirrors.contains(&key.as_str()),
            "zenoh-cli printed a non-mirror key {key}"
        );
    }
    let frame_view = &seen["follow/cli-r1/json/stereo"];
    assert_eq!(frame_view["kind"], "StereoFrame");
    assert_eq!(frame_view["robot_id"], ROBOT);
    assert_eq!(frame_view["left_jpeg_bytes"], 30_000);
    assert_eq!(frame_view["right_jpeg_bytes"], 28_000);
    assert_eq!(frame_view["capture_skew_ns"], 400_000);
    assert!(frame_view["sequence"].as_u64().is_some_and(|s| s >= 1));
    let target_view = &seen["follow/cli-r1/json/target"];
    assert_eq!(target_view["kind"], "TargetEstimate");
    assert_eq!(target_view["range_m"], 2.25);
    assert_eq!(target_view["bearing_rad"], -0.125);
    assert_eq!(target_view["state"], "tracking");
    assert_eq!(seen["follow/cli-r1/json/status"]["battery_v"], 12.5);
    assert_eq!(seen["follow/cli-r1/json/status"]["controller"], "following");
    assert_eq!(seen["follow/cli-r1/json/cmd"]["action"], "start_following");
    assert_eq!(
        seen["follow/cli-r1/json/telemetry/robot-agent"]["gauges"]["frame_rate_hz"],
        15.0
    );
    drop(tap);
    session.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zenoh_cli_liveliness_sub_sees_nodes_come_and_go() {
    let Some(cli) = zenoh_cli() else { return };
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = sf_shared::session::open(&ZenohSettings::listening(&endpoint))
        .await
        .expect("open the node session");
    let keys = RobotKeys::new(ROBOT).expect("robot id");
    let agent = declare_alive(&session, &keys, "robot-agent")
        .await
        .expect("agent token");
    let server = declare_server_alive(&session, "ws-a")
        .await
        .expect("server token");

    let mut tap = spawn_cli(
        &cli,
        &endpoint,
        &["liveliness", "sub", "-k", "follow/**", "--history"],
    );
    let stdout = lines_of(tap.0.stdout.take().expect("cli stdout"));
    let stderr = lines_of(tap.0.stderr.take().expect("cli stderr"));
    let next_event = |what: &str| -> (String, String) {
        let line = stdout.recv_timeout(DEADLINE).unwrap_or_else(|_| {
            panic!(
                "zenoh-cli printed no liveliness event ({what}) within {DEADLINE:?}; stderr:\n{}",
                stderr.try_iter().collect::<Vec<_>>().join("\n")
            )
        });
        let value: Value = serde_json::from_str(&line)
            .unwrap_or_else(|e| panic!("liveliness line is not JSON {line:?}: {e}"));
        (
            value["key"].as_str().unwrap_or_default().to_string(),
            value["status"].as_str().unwrap_or_default().to_string(),
        )
    };

    let mut alive: Vec<String> = (0..2)
        .map(|_| next_event("history"))
        .map(|(key, status)| {
            assert_eq!(status, "ALIVE", "{key}");
            key
        })
        .collect();
    alive.sort();
    assert_eq!(
        alive,
        [
            "follow/_servers/alive/ws-a",
            "follow/cli-r1/alive/robot-agent"
        ]
    );

    drop(agent);
    assert_eq!(
        next_event("agent drop"),
        (
            "follow/cli-r1/alive/robot-agent".to_string(),
            "DROPPED".to_string()
        )
    );
    drop(server);
    assert_eq!(
        next_event("server drop"),
        (
            "follow/_servers/alive/ws-a".to_string(),
            "DROPPED".to_string()
        )
    );
    drop(tap);
    session.close().await.expect("close");
}

/// An operator's command from the generic tool (`zenoh put` of the JSON
/// documented in docs/taps.md) arrives on the command key as bytes the
/// agent's decoder (`sf_shared::tap::decode_command`) turns into the command
/// meant; the agent side is `robot-agent/tests/agent_safety.rs`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zenoh_cli_put_sends_a_json_command_the_agent_decodes() {
    let Some(cli) = zenoh_cli() else { return };
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = sf_shared::session::open(&ZenohSettings::listening(&endpoint))
        .await
        .expect("open the agent-side session");
    let keys = RobotKeys::new(ROBOT).expect("robot id");
    let commands = session
        .declare_subscriber(keys.cmd())
        .await
        .expect("subscribe to commands");
    let issued_ns = sf_shared::unix_time_ns();
    let json = format!(
        r#"{{"robot_id":"{ROBOT}","operator":"alice","issued_ns":{issued_ns},"action":{{"enroll_target":{{"person_index":2}}}}}}"#
    );
    // zenoh-cli exits after one put; repeat until one lands (the first may
    // go out before the two sessions have exchanged subscriptions).
    let deadline = Instant::now() + DEADLINE;
    let sample = loop {
        let mut put = spawn_cli(&cli, &endpoint, &["put", "-k", &keys.cmd(), "-v", &json]);
        let _ = put.0.wait();
        if let Ok(Some(sample)) = commands.recv_timeout(Duration::from_secs(2)) {
            break sample;
        }
        assert!(
            Instant::now() < deadline,
            "no command from zenoh-cli put within {DEADLINE:?}"
        );
    };
    let (command, form) = sf_shared::tap::decode_command(
        &sample.payload().to_bytes(),
        &sample.encoding().to_string(),
    )
    .expect("the agent's decoder reads zenoh-cli's put");
    assert_eq!(form, sf_shared::tap::CommandForm::Json);
    assert_eq!(
        command,
        RobotCommand {
            robot_id: ROBOT.into(),
            operator: "alice".into(),
            issued_ns,
            action: CommandAction::EnrollTarget {
                person_index: Some(2)
            },
        }
    );
}
