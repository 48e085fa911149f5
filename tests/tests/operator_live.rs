//! The operator's view against the running simulated demo: the real
//! `perception-server run` (no template yet), the real agent in simulation
//! (`sf-sim run`, real time, not following) and the real
//! `operator-console`, over zenoh on loopback.
//!
//! 1. A Foxglove WebSocket client written here from the protocol (it offers
//!    `foxglove.sdk.v1`, the subprotocol the SDK's server negotiates)
//!    subscribes to every advertised channel and decodes a message of each:
//!    protobuf ones against the schema the server advertised (the SDK's
//!    `foxglove.*` FileDescriptorSets, decoded with prost-reflect), JSON ones
//!    against the properties their JSON schema names.
//! 2. Debian's chromium, headless, driven over the DevTools protocol, loads
//!    the console, sees the numbered people, clicks the target (the server
//!    enrols them from that frame), presses Follow, waits for the robot to
//!    move, presses E-STOP and the robot's commanded speed on the bus must be
//!    zero within 0.5 s, latched.
//!
//! Skips loudly without the model, the binaries or chromium.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use base64::Engine as _;
use e2e_tests::{workspace_binary, workspace_root, KillOnDrop};
use futures_util::{SinkExt, StreamExt};
use prost_reflect::{DescriptorPool, DynamicMessage, ReflectMessage, Value as PValue};
use serde_json::{json, Value};
use sf_shared::config::ZenohSettings;
use sf_shared::wire::{self, ControllerState, RobotStatus};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

const ROBOT: &str = "console";
const CHROMIUM: &str = "/usr/bin/chromium";

/// The demo's first scenario, slowed down: the target stands 3 m ahead for
/// 20 s (time to enrol), then walks away at 0.3 m/s; a grey bystander
/// stands 5 m ahead off to the right (at the demo's 9 m the network misses
/// him until the target is enrolled).
const SCENARIO: &str = r#"
name = "console"
description = "target stands 20 s at 3 m, then walks away slowly; a grey bystander"
duration_s = 150.0
frame_rate_hz = 10.0
seed = 1

[background]
image = "building.jpg"

[[person]]
name = "target"
role = "target"
appearance = "bus-beige-coat"
waypoints = [
    { t_s = 0.0, x_m = 3.0, y_m = 0.0 },
    { t_s = 20.0, x_m = 3.0, y_m = 0.0 },
    { t_s = 150.0, x_m = 42.0, y_m = 0.0 },
]

[[person]]
name = "bystander"
role = "bystander"
appearance = "basketball-grey"
waypoints = [{ t_s = 0.0, x_m = 5.0, y_m = -1.6 }]
"#;

fn free_endpoint() -> String {
    let port = sf_shared::session::free_loopback_port().expect("a free port");
    format!("tcp/127.0.0.1:{port}")
}

fn log_file(dir: &Path, name: &str) -> Stdio {
    Stdio::from(std::fs::File::create(dir.join(name)).expect("log file"))
}

/// Statuses as the test's own zenoh session receives them.
type Statuses = Arc<Mutex<Vec<(Instant, RobotStatus)>>>;

fn newest_status(statuses: &Statuses) -> Option<(Instant, RobotStatus)> {
    statuses.lock().expect("lock").last().cloned()
}

/// What the Foxglove client saw, per topic.
#[derive(Debug, Default)]
struct FoxgloveSeen {
    subprotocol: Option<String>,
    server_info: Option<Value>,
    /// topic -> (schema name, encoding)
    advertised: BTreeMap<String, (String, String)>,
    /// topic -> messages decoded against the schema
    decoded: BTreeMap<String, usize>,
    /// topic -> first message that did not decode against its schema
    decode_errors: BTreeMap<String, String>,
    /// topic -> first message that decoded but did not carry what it should
    /// (an empty frame before anyone is seen; fine once another one does)
    unexpected: BTreeMap<String, String>,
}

struct ChannelInfo {
    topic: String,
    schema_name: String,
    kind: Decoder,
}

enum Decoder {
    Protobuf(prost_reflect::MessageDescriptor),
    Json(Vec<String>),
}

fn check_protobuf(topic: &str, message: &DynamicMessage) -> Result<(), String> {
    let name = message.descriptor().full_name().to_string();
    let field = |f: &str| message.get_field_by_name(f).map(|v| v.into_owned());
    match name.as_str() {
        "foxglove.CompressedImage" => {
            let format = field("format").and_then(|v| v.as_str().map(str::to_string));
            let data = field("data").and_then(|v| v.as_bytes().cloned());
            match (format.as_deref(), data) {
                (Some("jpeg"), Some(d)) if d.starts_with(&[0xFF, 0xD8]) => Ok(()),
                (f, _) => Err(format!("{topic}: not a JPEG image (format {f:?})")),
            }
        }
        "foxglove.ImageAnnotations" => match field("texts") {
            Some(PValue::List(texts)) if !texts.is_empty() => Ok(()),
            _ => Err(format!("{topic}: no numbers on the people")),
        },
        "foxglove.SceneUpdate" => match field("entities") {
            Some(PValue::List(entities)) => {
                let ids: Vec<String> = entities
                    .iter()
                    .filter_map(|e| e.as_message())
                    .filter_map(|m| m.get_field_by_name("id"))
                    .filter_map(|v| v.as_str().map(str::to_string))
                    .collect();
                if ["robot", "target", "follow_ring", "camera_frustums"]
                    .iter()
                    .all(|want| ids.iter().any(|id| id == want))
                {
                    Ok(())
                } else {
                    Err(format!("{topic}: entities {ids:?}"))
                }
            }
            _ => Err(format!("{topic}: no entities")),
        },
        "foxglove.FrameTransforms" => match field("transforms") {
            Some(PValue::List(t)) if !t.is_empty() => {
                let parent = t[0]
                    .as_message()
                    .and_then(|m| m.get_field_by_name("parent_frame_id"))
                    .and_then(|v| v.as_str().map(str::to_string));
                if parent.as_deref() == Some("odom") {
                    Ok(())
                } else {
                    Err(format!("{topic}: first transform from {parent:?}"))
                }
            }
            _ => Err(format!("{topic}: no transforms")),
        },
        other => Err(format!("{topic}: unexpected schema {other}")),
    }
}

/// Connects, subscribes to everything advertised and decodes until `stop`.
async fn foxglove_client(
    url: String,
    seen: Arc<Mutex<FoxgloveSeen>>,
    mut stop: tokio::sync::oneshot::Receiver<()>,
) {
    let mut request = url.into_client_request().expect("request");
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().expect("header"),
    );
    let (mut ws, response) = tokio_tungstenite::connect_async(request)
        .await
        .expect("the Foxglove server accepts foxglove.sdk.v1");
    seen.lock().expect("lock").subprotocol = response
        .headers()
        .get("sec-websocket-protocol")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let mut channels: BTreeMap<u64, ChannelInfo> = BTreeMap::new();
    let mut next_subscription = 1u64;
    let mut subscriptions: BTreeMap<u64, u64> = BTreeMap::new();
    loop {
        let message = tokio::select! {
            _ = &mut stop => break,
            m = ws.next() => m,
        };
        let Some(Ok(message)) = message else { break };
        match message {
            Message::Text(text) => {
                let v: Value = serde_json::from_str(&text).expect("server JSON");
                match v["op"].as_str() {
                    Some("serverInfo") => seen.lock().expect("lock").server_info = Some(v.clone()),
                    Some("advertise") => {
                        let mut subscribe = Vec::new();
                        for c in v["channels"].as_array().into_iter().flatten() {
                            let id = c["id"].as_u64().expect("channel id");
                            let topic = c["topic"].as_str().unwrap_or_default().to_string();
                            let schema_name =
                                c["schemaName"].as_str().unwrap_or_default().to_string();
                            let encoding = c["encoding"].as_str().unwrap_or_default().to_string();
                            let schema = c["schema"].as_str().unwrap_or_default();
                            let kind = match c["schemaEncoding"].as_str() {
                                Some("protobuf") => {
                                    let bytes = base64::engine::general_purpose::STANDARD
                                        .decode(schema)
                                        .expect("base64 FileDescriptorSet");
                                    let pool = DescriptorPool::decode(bytes.as_slice())
                                        .expect("a FileDescriptorSet");
                                    assert!(
                                        pool.files().any(|f| f.name()
                                            == format!(
                                                "foxglove/{}.proto",
                                                schema_name.trim_start_matches("foxglove.")
                                            )),
                                        "{topic}: {schema_name} does not come from the official foxglove/*.proto"
                                    );
                                    Decoder::Protobuf(
                                        pool.get_message_by_name(&schema_name)
                                            .expect("schema in its descriptor set"),
                                    )
                                }
                                Some("jsonschema") => {
                                    let schema: Value =
                                        serde_json::from_str(schema).expect("JSON schema");
                                    let fields = schema["properties"]
                                        .as_object()
                                        .map(|p| p.keys().cloned().collect())
                                        .unwrap_or_default();
                                    Decoder::Json(fields)
                                }
                                other => panic!("{topic}: schema encoding {other:?}"),
                            };
                            seen.lock()
                                .expect("lock")
                                .advertised
                                .insert(topic.clone(), (schema_name.clone(), encoding));
                            channels.insert(
                                id,
                                ChannelInfo {
                                    topic,
                                    schema_name,
                                    kind,
                                },
                            );
                            subscriptions.insert(next_subscription, id);
                            subscribe.push(json!({"id": next_subscription, "channelId": id}));
                            next_subscription += 1;
                        }
                        let request = json!({"op": "subscribe", "subscriptions": subscribe});
                        ws.send(Message::Text(request.to_string().into()))
                            .await
                            .expect("subscribe");
                    }
                    _ => {}
                }
            }
            Message::Binary(bytes) => {
                // opcode 1: message data (u32 subscription, u64 log time, payload)
                if bytes.first() != Some(&1) || bytes.len() < 13 {
                    continue;
                }
                let subscription =
                    u64::from(u32::from_le_bytes([bytes[1], bytes[2], bytes[3], bytes[4]]));
                let Some(info) = subscriptions
                    .get(&subscription)
                    .and_then(|id| channels.get(id))
                else {
                    continue;
                };
                let payload = &bytes[13..];
                let result = match &info.kind {
                    Decoder::Protobuf(descriptor) => {
                        match DynamicMessage::decode(descriptor.clone(), payload) {
                            Ok(m) => check_protobuf(&info.topic, &m),
                            Err(e) => {
                                seen.lock()
                                    .expect("lock")
                                    .decode_errors
                                    .entry(info.topic.clone())
                                    .or_insert(e.to_string());
                                continue;
                            }
                        }
                    }
                    Decoder::Json(fields) => match serde_json::from_slice::<Value>(payload) {
                        Ok(Value::Object(object)) => {
                            let missing: Vec<&String> =
                                fields.iter().filter(|f| !object.contains_key(*f)).collect();
                            if missing.is_empty() {
                                Ok(())
                            } else {
                                Err(format!(
                                    "{} ({}): fields {missing:?} missing",
                                    info.topic, info.schema_name
                                ))
                            }
                        }
                        other => {
                            seen.lock()
                                .expect("lock")
                                .decode_errors
                                .entry(info.topic.clone())
                                .or_insert(format!("not a JSON object: {other:?}"));
                            continue;
                        }
                    },
                };
                let mut seen = seen.lock().expect("lock");
                match result {
                    Ok(()) => *seen.decoded.entry(info.topic.clone()).or_insert(0) += 1,
                    Err(err) => {
                        seen.unexpected.entry(info.topic.clone()).or_insert(err);
                    }
                }
            }
            _ => {}
        }
    }
}

/// A minimal DevTools-protocol client on one page.
struct Page {
    ws: tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
    session_id: String,
    next_id: u64,
}

impl Page {
    async fn call_on(&mut self, session: Option<&str>, method: &str, params: Value) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let mut request = json!({"id": id, "method": method, "params": params});
        if let Some(session) = session {
            request["sessionId"] = json!(session);
        }
        self.ws
            .send(Message::Text(request.to_string().into()))
            .await
            .expect("DevTools send");
        loop {
            let message = tokio::time::timeout(Duration::from_secs(30), self.ws.next())
                .await
                .expect("DevTools answers within 30 s")
                .expect("DevTools connection open")
                .expect("DevTools message");
            if let Message::Text(text) = message {
                let v: Value = serde_json::from_str(&text).expect("DevTools JSON");
                if v["id"].as_u64() == Some(id) {
                    assert!(v.get("error").is_none(), "{method}: {v}");
                    return v["result"].clone();
                }
            }
        }
    }

    async fn call(&mut self, method: &str, params: Value) -> Value {
        let session = self.session_id.clone();
        self.call_on(Some(&session), method, params).await
    }

    async fn eval(&mut self, expression: &str) -> Value {
        let result = self
            .call(
                "Runtime.evaluate",
                json!({"expression": expression, "returnByValue": true, "awaitPromise": true}),
            )
            .await;
        result["result"]["value"].clone()
    }

    /// A real mouse press and release at page coordinates.
    async fn click(&mut self, x: f64, y: f64) {
        for kind in ["mouseMoved", "mousePressed", "mouseReleased"] {
            self.call(
                "Input.dispatchMouseEvent",
                json!({"type": kind, "x": x, "y": y, "button": "left", "buttons": 1, "clickCount": 1}),
            )
            .await;
        }
    }

    async fn click_element(&mut self, selector: &str) {
        let centre = self
            .eval(&format!(
                "(() => {{ const r = document.querySelector('{selector}').getBoundingClientRect(); return [r.left + r.width / 2, r.top + r.height / 2]; }})()"
            ))
            .await;
        let (x, y) = (
            centre[0].as_f64().expect("x"),
            centre[1].as_f64().expect("y"),
        );
        self.click(x, y).await;
    }

    async fn screenshot(&mut self, path: &Path) {
        let shot = self
            .call("Page.captureScreenshot", json!({"format": "png"}))
            .await;
        let png = base64::engine::general_purpose::STANDARD
            .decode(shot["data"].as_str().expect("screenshot data"))
            .expect("PNG base64");
        std::fs::write(path, png).expect("screenshot file");
    }
}

async fn open_page(browser_ws: &str, url: &str) -> Page {
    let (ws, _) = tokio_tungstenite::connect_async(browser_ws)
        .await
        .expect("DevTools browser endpoint");
    let mut page = Page {
        ws,
        session_id: String::new(),
        next_id: 0,
    };
    let target = page
        .call_on(None, "Target.createTarget", json!({"url": "about:blank"}))
        .await;
    let target_id = target["targetId"].as_str().expect("targetId").to_string();
    let attached = page
        .call_on(
            None,
            "Target.attachToTarget",
            json!({"targetId": target_id, "flatten": true}),
        )
        .await;
    page.session_id = attached["sessionId"]
        .as_str()
        .expect("sessionId")
        .to_string();
    page.call(
        "Emulation.setDeviceMetricsOverride",
        json!({"width": 1280, "height": 900, "deviceScaleFactor": 1, "mobile": false}),
    )
    .await;
    page.call("Page.navigate", json!({"url": url})).await;
    page
}

/// Polls `expression` until it is truthy; returns its value.
async fn wait_js(page: &mut Page, expression: &str, timeout: Duration, what: &str) -> Value {
    let start = Instant::now();
    loop {
        let v = page.eval(expression).await;
        if !(v.is_null() || v == json!(false) || v == json!(0)) {
            return v;
        }
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

async fn wait_status(
    statuses: &Statuses,
    timeout: Duration,
    what: &str,
    ok: impl Fn(&RobotStatus) -> bool,
) -> RobotStatus {
    let start = Instant::now();
    loop {
        if let Some((_, s)) = newest_status(statuses) {
            if ok(&s) {
                return s;
            }
        }
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn ready_line(dir: &Path) -> Option<(String, String)> {
    let log = std::fs::read_to_string(dir.join("console.out")).ok()?;
    let line = log
        .lines()
        .find(|l| l.starts_with("operator-console ready"))?;
    let mut words = line.split_whitespace();
    let http = words.find(|w| w.starts_with("http://"))?.to_string();
    let foxglove = words.find(|w| w.starts_with("ws://"))?.to_string();
    Some((http, foxglove))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn foxglove_client_and_browser_console_against_the_live_demo() {
    let root = workspace_root();
    let model = root.join("models/openpose-mobilenet-thin.onnx");
    let binaries = ["perception-server", "sf-sim", "operator-console"].map(workspace_binary);
    let missing = e2e_tests::missing_files(std::iter::once(&model).chain(binaries.iter()));
    if !e2e_tests::require_inputs(
        "operator_live",
        &missing,
        "bash deploy/setup.sh; cargo build --workspace --bins",
    ) {
        return;
    }
    let [server_bin, sim_bin, console_bin] = binaries;
    let chromium = Path::new(CHROMIUM).is_file();
    let dir: PathBuf =
        std::env::temp_dir().join(format!("sf-operator-live-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("templates")).expect("run folder");
    eprintln!("operator_live: logs in {}", dir.display());
    std::fs::write(dir.join("console.toml"), SCENARIO).expect("scenario");
    std::fs::write(
        dir.join("server.toml"),
        format!("[server]\nrobots = [\"{ROBOT}\"]\ntemplate_dir = \"templates\"\n"),
    )
    .expect("server.toml");
    // Real time on a small CPU: estimates come about once a second (the demo's settings).
    std::fs::write(
        dir.join("agent.toml"),
        "[follow]\nestimate_timeout_s = 2.5\nestimate_slowdown_after_s = 1.5\nmax_estimate_latency_s = 2.0\n",
    )
    .expect("agent.toml");

    let server_ep = free_endpoint();
    let console_ep = free_endpoint();
    let test_ep = free_endpoint();
    let _server = KillOnDrop(
        Command::new(&server_bin)
            .arg("run")
            .arg("--config")
            .arg(dir.join("server.toml"))
            .args(["--listen", &server_ep])
            .stdout(log_file(&dir, "server.log"))
            .stderr(log_file(&dir, "server.err"))
            .spawn()
            .expect("perception-server run"),
    );
    let _console = KillOnDrop(
        Command::new(&console_bin)
            .args([
                "--robot",
                ROBOT,
                "--listen",
                &console_ep,
                "--connect",
                &server_ep,
            ])
            .args(["--foxglove", "127.0.0.1:0", "--http", "127.0.0.1:0"])
            .stdout(log_file(&dir, "console.out"))
            .stderr(log_file(&dir, "console.err"))
            .spawn()
            .expect("operator-console"),
    );
    let start = Instant::now();
    let (http, foxglove) = loop {
        if let Some(found) = ready_line(&dir) {
            break found;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "operator-console never printed its ready line; see {}",
            dir.display()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };

    // The test's own view of the robot: statuses as they arrive.
    let session = sf_shared::session::open(&ZenohSettings {
        listen: vec![test_ep.clone()],
        connect: vec![server_ep.clone()],
        ..ZenohSettings::default()
    })
    .await
    .expect("test session");
    let statuses: Statuses = Arc::new(Mutex::new(Vec::new()));
    let subscriber = session
        .declare_subscriber(format!("follow/{ROBOT}/status"))
        .await
        .expect("status subscriber");
    let status_sink = statuses.clone();
    let status_task = tokio::spawn(async move {
        while let Ok(sample) = subscriber.recv_async().await {
            if let Ok(s) = wire::decode::<RobotStatus>(&sample.payload().to_bytes()) {
                status_sink.lock().expect("lock").push((Instant::now(), s));
            }
        }
    });

    let seen = Arc::new(Mutex::new(FoxgloveSeen::default()));
    let (stop_foxglove, stopped) = tokio::sync::oneshot::channel();
    let foxglove_task = tokio::spawn(foxglove_client(foxglove.clone(), seen.clone(), stopped));

    let _agent = KillOnDrop(
        Command::new(&sim_bin)
            .args(["run", "--scenario"])
            .arg(dir.join("console.toml"))
            .args(["--robot-id", ROBOT, "--config"])
            .arg(dir.join("agent.toml"))
            .args(["--connect", &server_ep, "--connect", &console_ep])
            .args(["--connect", &test_ep, "--record"])
            .arg(dir.join("run.mcap"))
            .env("RUST_LOG", "warn,robot_agent=info")
            .stderr(log_file(&dir, "agent.log"))
            .spawn()
            .expect("sf-sim run"),
    );
    wait_status(
        &statuses,
        Duration::from_secs(60),
        "the first robot status",
        |s| s.controller == ControllerState::Idle,
    )
    .await;

    if chromium {
        let profile = dir.join("chromium-profile");
        std::fs::create_dir_all(&profile).expect("profile dir");
        let _browser = KillOnDrop(
            Command::new(CHROMIUM)
                .args([
                    "--headless",
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-quic",
                    "--no-first-run",
                    "--disable-background-networking",
                    "--disable-component-update",
                    "--disable-sync",
                    "--remote-debugging-port=0",
                    "--window-size=1280,900",
                ])
                .arg(format!("--user-data-dir={}", profile.display()))
                .arg("about:blank")
                .stdout(log_file(&dir, "chromium.out"))
                .stderr(log_file(&dir, "chromium.err"))
                .spawn()
                .expect("chromium"),
        );
        let port_file = profile.join("DevToolsActivePort");
        let start = Instant::now();
        let browser_ws = loop {
            let text = std::fs::read_to_string(&port_file).unwrap_or_default();
            let mut lines = text.lines();
            if let (Some(port), Some(path)) = (lines.next(), lines.next()) {
                break format!("ws://127.0.0.1:{port}{path}");
            }
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "chromium did not start its DevTools endpoint; see {}",
                dir.display()
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        let mut page = open_page(&browser_ws, &http).await;

        // Numbered people, drawn on their own frame.
        let count = wait_js(
            &mut page,
            "(() => { const s = window.sfConsole && sfConsole.state(); return s && s.people && s.people.matches_image && document.querySelectorAll('#people li').length >= 2 && document.querySelectorAll('#people li').length; })()",
            Duration::from_secs(180),
            "two numbered people in the console",
        )
        .await;
        eprintln!("operator_live: console shows {count} people");
        page.screenshot(&dir.join("console-people.png")).await;

        // Click the target: the largest box (the bystander is farther).
        let start = Instant::now();
        loop {
            let centre = page
                .eval(
                    "(() => { const p = sfConsole.state().people.frame; let best = null; for (const q of p.people) if (!best || q.bbox_px[2] * q.bbox_px[3] > best.bbox_px[2] * best.bbox_px[3]) best = q; const c = sfConsole.personCenter(best.index); return c && [c.x, c.y, best.index]; })()",
                )
                .await;
            assert!(
                start.elapsed() < Duration::from_secs(120),
                "clicking the target never enrolled it; see {}",
                dir.display()
            );
            let Some(c) = centre.as_array() else {
                // The newest people are not on the image shown yet.
                tokio::time::sleep(Duration::from_millis(200)).await;
                continue;
            };
            page.click(c[0].as_f64().unwrap_or(0.0), c[1].as_f64().unwrap_or(0.0))
                .await;
            let enrolled = wait_js(
                &mut page,
                "(() => { const s = sfConsole.state(); const p = s.people && s.people.frame; return p && p.template_rgb !== null && p.target_index !== null; })()",
                Duration::from_secs(60),
                "the click to enrol a template (people with a template colour)",
            );
            // A click on a frame that moved on is refused (409); click again.
            match tokio::time::timeout(Duration::from_secs(20), enrolled).await {
                Ok(_) => break,
                Err(_) => {
                    let message = page
                        .eval("document.getElementById('message').textContent")
                        .await;
                    eprintln!("operator_live: not enrolled yet ({message}); clicking again");
                }
            }
        }
        let target = page
            .eval("(() => { const p = sfConsole.state().people.frame; return [p.target_index, p.template_rgb, p.people.map(q => q.similarity)]; })()")
            .await;
        eprintln!("operator_live: enrolled; target index, template colour, similarities: {target}");

        // Follow: the robot drives toward the target (3 m ahead, then walking away).
        page.click_element("#follow").await;
        let moving = wait_status(
            &statuses,
            Duration::from_secs(90),
            "the robot following with a commanded speed above 0.05 m/s",
            |s| s.controller == ControllerState::Following && s.commanded.linear_m_per_s > 0.05,
        )
        .await;
        eprintln!(
            "operator_live: following at {:.2} m/s commanded",
            moving.commanded.linear_m_per_s
        );
        page.screenshot(&dir.join("console-following.png")).await;
        if let Ok(path) = std::env::var("SF_CONSOLE_SCREENSHOT") {
            page.screenshot(Path::new(&path)).await;
        }

        // E-STOP while it moves: the e-stopped status, commanded speed and
        // turn zero, on the bus within 0.5 s.
        wait_status(
            &statuses,
            Duration::from_secs(30),
            "the robot moving",
            |s| s.controller == ControllerState::Following && s.commanded.linear_m_per_s > 0.05,
        )
        .await;
        let pressed = Instant::now();
        page.click_element("#estop").await;
        let stopped_at = loop {
            let found = statuses.lock().expect("lock").iter().find_map(|(at, s)| {
                (*at >= pressed
                    && s.controller == ControllerState::EStopped
                    && s.commanded.linear_m_per_s == 0.0
                    && s.commanded.angular_rad_per_s == 0.0)
                    .then_some(*at)
            });
            if let Some(at) = found {
                break at;
            }
            assert!(
                pressed.elapsed() < Duration::from_secs(5),
                "E-STOP: the commanded speed never went to zero"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        };
        let delay = stopped_at.duration_since(pressed);
        eprintln!(
            "operator_live: E-STOP pressed, commanded speed zero on the bus {:.0} ms later",
            delay.as_secs_f64() * 1e3
        );
        assert!(
            delay <= Duration::from_millis(500),
            "E-STOP took {delay:?} to zero the commanded speed"
        );
        let latched = wait_status(&statuses, Duration::from_secs(2), "e_stopped", |s| {
            s.controller == ControllerState::EStopped
        })
        .await;
        assert_eq!(latched.commanded.linear_m_per_s, 0.0);
        // Latched: Follow does not move it while the e-stop holds.
        page.click_element("#follow").await;
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let still = newest_status(&statuses).expect("status").1;
        assert_eq!(
            still.controller,
            ControllerState::EStopped,
            "e-stop not latched"
        );
        assert_eq!(still.commanded.linear_m_per_s, 0.0);
        wait_js(
            &mut page,
            "document.getElementById('estop').textContent.includes('latched')",
            Duration::from_secs(3),
            "the console to show the latched e-stop",
        )
        .await;
        page.screenshot(&dir.join("console-estopped.png")).await;
    } else {
        e2e_tests::require_inputs(
            "operator_live browser part",
            &[CHROMIUM.to_string()],
            "bash deploy/setup.sh installs it",
        );
        // Commands still reach /cmd through the console's HTTP API.
        let _ = Command::new("curl")
            .args(["-s", "-X", "POST", "-H", "content-type: application/json"])
            .args(["-d", r#"{"action":"stop_following"}"#])
            .arg(format!("{http}api/command"))
            .status();
    }

    // The Foxglove client has been subscribed to everything all along.
    let start = Instant::now();
    loop {
        {
            let seen = seen.lock().expect("lock");
            let all = !seen.advertised.is_empty()
                && seen.advertised.keys().all(|t| seen.decoded.contains_key(t));
            if all || start.elapsed() > Duration::from_secs(30) {
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let _ = stop_foxglove.send(());
    let _ = foxglove_task.await;
    status_task.abort();
    let seen = seen.lock().expect("lock");
    eprintln!(
        "operator_live: Foxglove subprotocol {:?}, channels {:?}, decoded {:?}",
        seen.subprotocol, seen.advertised, seen.decoded
    );
    assert_eq!(seen.subprotocol.as_deref(), Some("foxglove.sdk.v1"));
    assert!(seen.server_info.is_some(), "no serverInfo");
    assert!(
        seen.decode_errors.is_empty(),
        "messages that do not decode against their schema: {:?}",
        seen.decode_errors
    );
    // Exactly the view's channel list (the one recordings are checked against too).
    let expected: BTreeMap<String, (String, String)> = sf_foxglove_view::channels()
        .into_iter()
        .map(|c| (c.topic.to_string(), (c.schema.name, c.message_encoding)))
        .collect();
    assert_eq!(seen.advertised, expected, "advertised channels");
    for (topic, schema) in [
        ("/camera/left/image", "foxglove.CompressedImage"),
        ("/camera/left/annotations", "foxglove.ImageAnnotations"),
        ("/scene", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransforms"),
    ] {
        assert_eq!(
            seen.advertised.get(topic).map(|(s, _)| s.as_str()),
            Some(schema),
            "{topic} not advertised as {schema}"
        );
    }
    let silent: Vec<&String> = seen
        .advertised
        .keys()
        .filter(|t| !seen.decoded.contains_key(*t))
        .collect();
    assert!(
        silent.is_empty(),
        "no good message on {silent:?} (first unexpected ones: {:?})",
        seen.unexpected
    );
}
