//! Every stream is readable through the zenoh REST plugin's event stream, a
//! tap nobody here wrote: `GET /follow/**` with `Accept: text/event-stream`
//! (server-sent events) on a real router that runs `zenoh-plugin-rest`
//! 1.10.2, while real publishers (`sf_shared::publish::StreamPublisher`)
//! put every kind of message through it.
//!
//! The router is `tools/rest-router` (zenoh 1.10.2 with the plugin linked
//! in statically; zenohd 1.10.2 itself only loads it as a shared library built
//! by the same rustc), a workspace member that `cargo build --workspace --bins`
//! builds; without it the test fails in CI and prints SKIP for a developer who
//! opts out. `SF_REST_ROUTER_BIN` names another binary.
//!
//! Each JSON mirror must arrive as JSON (`"encoding":"application/json"`,
//! `value` the message's JSON view, frames as sizes), each binary stream as
//! its bincode encoding with the payload in base64 (starting with the `SFLW`
//! magic), exactly as docs/taps.md says. The HTTP client is a few lines of
//! HTTP/1.1 over a TCP socket, chunked transfer decoding included, so the test
//! needs no curl.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use e2e_tests::{tap_samples, KillOnDrop};
use serde_json::Value;
use sf_shared::config::ZenohSettings;

const ROBOT: &str = "rest-r1";
/// How long the router may take to start and the stream to deliver.
const DEADLINE: Duration = Duration::from_secs(60);
/// base64 of the envelope magic `SFLW` followed by any byte.
const MAGIC_BASE64_PREFIX: &str = "U0ZMV";

/// The router binary, or `None` (and a loud SKIP) when it is not built.
fn rest_router() -> Option<PathBuf> {
    let path = std::env::var_os("SF_REST_ROUTER_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| e2e_tests::workspace_binary("sf-rest-router"));
    e2e_tests::require_file(
        "rest_tap",
        path,
        "cargo build --workspace --bins (deploy/test.sh does), or cargo build -p sf-rest-router",
    )
}

/// Starts the router and waits for its `ready` line.
fn start_router(binary: &PathBuf, zenoh_port: u16, http: &str) -> KillOnDrop {
    let mut child = KillOnDrop(
        Command::new(binary)
            .args(["--listen", &format!("tcp/127.0.0.1:{zenoh_port}")])
            .args(["--rest-http-port", http])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("start {}: {e}", binary.display())),
    );
    let stdout = child.0.stdout.take().expect("router stdout");
    let (tx, rx) = mpsc::sync_channel(1);
    std::thread::Builder::new()
        .name("router-ready".into())
        .spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        })
        .expect("spawn router reader");
    let line = rx
        .recv_timeout(DEADLINE)
        .unwrap_or_else(|_| panic!("the router did not say ready within {DEADLINE:?}"));
    assert_eq!(line.trim(), format!("ready {http}"), "router's first line");
    child
}

/// What came over the event stream.
#[derive(Debug)]
enum Event {
    /// The response's status line and headers (lower-cased names).
    Head(String, BTreeMap<String, String>),
    /// One server-sent event: its `event:` and parsed `data:`.
    Sample(String, Value),
}

/// Reads an HTTP/1.1 response with chunked transfer encoding and yields its
/// server-sent events. Ends (drops `tx`) when the connection closes.
fn read_event_stream(stream: TcpStream, tx: mpsc::SyncSender<Event>) {
    let mut reader = BufReader::new(stream);
    let mut status = String::new();
    if reader.read_line(&mut status).is_err() {
        return;
    }
    let mut headers = BTreeMap::new();
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).unwrap_or(0) == 0 {
            return;
        }
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some((name, value)) = line.split_once(':') {
            headers.insert(name.trim().to_ascii_lowercase(), value.trim().to_string());
        }
    }
    let chunked = headers
        .get("transfer-encoding")
        .is_some_and(|v| v.eq_ignore_ascii_case("chunked"));
    if tx
        .send(Event::Head(status.trim_end().to_string(), headers))
        .is_err()
    {
        return;
    }
    // The body, de-chunked, split into events at blank lines.
    let mut body = Vec::new();
    let mut buffer = [0u8; 64 * 1024];
    loop {
        if chunked {
            let mut size_line = String::new();
            if reader.read_line(&mut size_line).unwrap_or(0) == 0 {
                return;
            }
            let size_hex = size_line.trim().split(';').next().unwrap_or_default();
            let Ok(size) = usize::from_str_radix(size_hex, 16) else {
                panic!("bad chunk size line {size_line:?}");
            };
            if size == 0 {
                return;
            }
            let mut chunk = vec![0u8; size + 2];
            if reader.read_exact(&mut chunk).is_err() {
                return;
            }
            assert_eq!(&chunk[size..], b"\r\n", "chunk not followed by CRLF");
            body.extend_from_slice(&chunk[..size]);
        } else {
            match reader.read(&mut buffer) {
                Ok(0) | Err(_) => return,
                Ok(n) => body.extend_from_slice(&buffer[..n]),
            }
        }
        while let Some(end) = body.windows(2).position(|w| w == b"\n\n") {
            let event: Vec<u8> = body.drain(..end + 2).collect();
            let text = String::from_utf8(event).expect("event stream is UTF-8");
            let mut name = String::new();
            let mut data = String::new();
            for line in text.lines() {
                if let Some(value) = line.strip_prefix("event:") {
                    name = value.trim().to_string();
                } else if let Some(value) = line.strip_prefix("data:") {
                    data.push_str(value.trim_start());
                }
            }
            if data.is_empty() {
                continue; // a keep-alive comment
            }
            let value: Value = serde_json::from_str(&data)
                .unwrap_or_else(|e| panic!("event data is not JSON ({e}): {data:.300}"));
            if tx.send(Event::Sample(name, value)).is_err() {
                return;
            }
        }
    }
}

/// Opens `GET path` with `Accept: text/event-stream` on `http`.
fn subscribe_sse(http: &str, path: &str) -> mpsc::Receiver<Event> {
    let mut stream = TcpStream::connect(http).unwrap_or_else(|e| panic!("connect {http}: {e}"));
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {http}\r\nAccept: text/event-stream\r\nCache-Control: no-cache\r\n\r\n"
    )
    .expect("send the request");
    let (tx, rx) = mpsc::sync_channel(4096);
    std::thread::Builder::new()
        .name("sse-reader".into())
        .spawn(move || read_event_stream(stream, tx))
        .expect("spawn reader thread");
    rx
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_rest_plugins_event_stream_carries_every_mirror_as_json() {
    let Some(binary) = rest_router() else { return };
    let zenoh_port = sf_shared::session::free_loopback_port().expect("free zenoh port");
    let http_port = sf_shared::session::free_loopback_port().expect("free http port");
    let http = format!("127.0.0.1:{http_port}");
    let _router = start_router(&binary, zenoh_port, &http);

    // The publishers are a client of the router, as nodes are in the router layout.
    let session = sf_shared::session::open(&ZenohSettings {
        mode: Some("client".into()),
        ..ZenohSettings::connecting(&format!("tcp/127.0.0.1:{zenoh_port}"))
    })
    .await
    .expect("open the publishing session");
    let mut streams = tap_samples::RobotStreams::declare(&session, ROBOT, "rest-test")
        .await
        .expect("declare the robot's streams");

    let events = subscribe_sse(&http, "/follow/**");
    match events.recv_timeout(DEADLINE) {
        Ok(Event::Head(status, headers)) => {
            assert!(status.starts_with("HTTP/1.1 200"), "{status}");
            assert!(
                headers
                    .get("content-type")
                    .is_some_and(|t| t.starts_with("text/event-stream")),
                "not an event stream: {headers:?}"
            );
        }
        other => panic!("no HTTP response head within {DEADLINE:?}: {other:?}"),
    }

    let mirrors = [
        "follow/rest-r1/json/stereo",
        "follow/rest-r1/json/target",
        "follow/rest-r1/json/status",
        "follow/rest-r1/json/cmd",
        "follow/rest-r1/json/telemetry/robot-agent",
    ];
    let binaries = [
        ("follow/rest-r1/stereo", "StereoFrame"),
        ("follow/rest-r1/target", "TargetEstimate"),
        ("follow/rest-r1/status", "RobotStatus"),
        ("follow/rest-r1/cmd", "Command"),
        ("follow/rest-r1/telemetry/robot-agent", "Telemetry"),
    ];
    // key -> (event name, the sample object)
    let mut seen: BTreeMap<String, (String, Value)> = BTreeMap::new();
    let deadline = Instant::now() + DEADLINE;
    let mut sequence = 0u64;
    while seen.len() < mirrors.len() + binaries.len() {
        assert!(
            Instant::now() < deadline,
            "the event stream carried only {:?} within {DEADLINE:?}",
            seen.keys().collect::<Vec<_>>()
        );
        // The plugin subscribes once the request arrives; keep publishing
        // until every key has come through once.
        sequence += 1;
        streams
            .publish_round(sequence, 3_000, 2_000)
            .await
            .expect("publish a round");
        while let Ok(event) = events.recv_timeout(Duration::from_millis(250)) {
            let Event::Sample(name, sample) = event else {
                panic!("a second response head: {event:?}")
            };
            let key = sample["key"]
                .as_str()
                .unwrap_or_else(|| panic!("event without a key: {sample}"))
                .to_string();
            seen.insert(key, (name, sample));
        }
    }

    for key in mirrors {
        let (name, sample) = &seen[key];
        assert_eq!(name, "PUT", "{key}");
        assert_eq!(sample["encoding"], "application/json", "{key}");
        assert!(
            sample["value"].is_object(),
            "{key}: the mirror is not embedded as JSON: {sample}"
        );
        assert!(
            sample.to_string().len() < 1_000,
            "{key}: {} byte event (image bytes leaked?)",
            sample.to_string().len()
        );
    }
    let view = |key: &str| &seen[key].1["value"];
    let frame_view = view("follow/rest-r1/json/stereo");
    assert_eq!(frame_view["kind"], "StereoFrame");
    assert_eq!(frame_view["robot_id"], ROBOT);
    assert_eq!(frame_view["left_jpeg_bytes"], 3_000);
    assert_eq!(frame_view["right_jpeg_bytes"], 2_000);
    assert_eq!(frame_view["capture_skew_ns"], 400_000);
    let target_view = view("follow/rest-r1/json/target");
    assert_eq!(target_view["kind"], "TargetEstimate");
    assert_eq!(target_view["range_m"], 2.25);
    assert_eq!(target_view["bearing_rad"], -0.125);
    assert_eq!(target_view["state"], "tracking");
    assert_eq!(view("follow/rest-r1/json/status")["battery_v"], 12.5);
    assert_eq!(view("follow/rest-r1/json/cmd")["action"], "start_following");
    assert_eq!(
        view("follow/rest-r1/json/telemetry/robot-agent")["gauges"]["frame_rate_hz"],
        15.0
    );
    // The binary streams come through too, as base64 of the envelope.
    for (key, kind) in binaries {
        let sample = &seen[key].1;
        assert_eq!(
            sample["encoding"],
            format!(
                "application/x-bincode;{kind}/v{}",
                sf_shared::wire::SCHEMA_VERSION
            ),
            "{key}"
        );
        let payload = sample["value"]
            .as_str()
            .unwrap_or_else(|| panic!("{key}: a binary payload is not a base64 string"));
        assert!(
            payload.starts_with(MAGIC_BASE64_PREFIX),
            "{key}: payload does not start with SFLW: {payload:.40}"
        );
    }
    eprintln!(
        "rest tap: {} keys through the plugin's event stream after {sequence} rounds",
        seen.len()
    );
    session.close().await.expect("close");
}
