//! Soak (issue 17, item 17): two simulated robots stream stereo frames at
//! 15 Hz through the real `perception-server run` and the real agents
//! (`sf-sim run`, real time: simulated Pioneers over ptys behind
//! the real ARCOS driver, simulated cameras), with corrupt frames, serial
//! noise and one server restart (SIGKILL, then started again 2 s later),
//! while the RSS of every process is sampled once a second. An observer
//! session beside the agents (they connect to it and to the server, as to a
//! second peer on the robot's side) records every estimate and telemetry
//! message.
//!
//! Checked, robot by robot:
//! - **no estimate lost outside the restart window.** The server puts one
//!   estimate for every frame it processed (`frames_processed`; a failed put
//!   is counted in `estimates_unpublished`), and its telemetry, published by
//!   the same worker after those puts, says how many. For each server
//!   process, every estimate counted in its last telemetry message arrived
//!   at the observer (server-1: by the arrival of that message, before the
//!   kill; server-2: by the end), in order, none repeated; the agent's
//!   controller got all the observer got but at most
//!   `AGENT_TAIL_ESTIMATES`, those answering the last frames in flight when
//!   the agent stops listening. The *restart window* runs from the SIGKILL to
//!   the new server's first estimate: frames sent in it are processed by
//!   nobody, and server-1's estimates after its last telemetry message (one
//!   telemetry period, 1 s, plus a frame's processing) are counted by
//!   nothing; all other loss fails the test;
//! - estimates never stop for longer than `MAX_GAP_S` outside the restart
//!   window, and come back within `RESTART_WINDOW_S` of the kill;
//! - each process's RSS grows by at most `RSS_GROWTH_BOUND` (relative) or
//!   `RSS_GROWTH_FLOOR_KB`, whichever is larger, from the end of the warm-up
//!   to the end of the run (median of the first and last fifth);
//! - the agents damaged the frames and switched the serial noise on, never
//!   lost their serial link, and exited cleanly.
//!
//! An earlier version compared a per-robot published count of 88 with 57
//! received: its observer merged each telemetry message into the previous
//! counters, so after the restart the new server's messages, which carry no
//! `frames_processed` until its first frame, kept the old server's value and
//! were taken for another restart, adding the old server's count again. The
//! whole message is kept now.
//!
//! `SF_SOAK_S` sets the run's length (default 150 s, the CI run, about 3
//! minutes with setup); the documented long run is `SF_SOAK_S=1800`
//! (docs/deploy.md, "Soak"). Skips loudly without the model or the binaries.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use e2e_tests::{workspace_binary, workspace_root, KillOnDrop};
use sf_shared::config::ZenohSettings;
use sf_shared::wire::{self, TargetEstimate, Telemetry};

const ROBOTS: [&str; 2] = ["soak-a", "soak-b"];
const FRAME_RATE_HZ: f64 = 15.0;
/// Default run length, seconds of scenario (= wall) time.
const DEFAULT_SOAK_S: u64 = 150;
/// The longest silence of a robot's estimates outside the restart window, s.
/// A quiet 2-core machine answers each of two robots about once a second;
/// with other builds beside it, 20 s silences were measured (docs/deploy.md).
const MAX_GAP_S: f64 = 30.0;
/// From the kill to the first estimate of the new server, per robot, s
/// (2 s before the restart, the model's load, three frames to confirm).
const RESTART_WINDOW_S: f64 = 75.0;
/// Estimates that may reach the observer but not the agent: those answering
/// the frames in flight when the agent stops listening at the end (the
/// server keeps only the newest frame per robot, so one, and one more being
/// processed).
const AGENT_TAIL_ESTIMATES: u64 = 2;
/// RSS growth allowed after the warm-up: this fraction ...
const RSS_GROWTH_BOUND: f64 = 0.25;
/// ... or this many KiB, whichever is larger.
const RSS_GROWTH_FLOOR_KB: u64 = 48 * 1024;

fn log_file(dir: &Path, name: &str) -> Stdio {
    Stdio::from(std::fs::File::create(dir.join(name)).expect("log file"))
}

fn free_endpoint() -> String {
    format!(
        "tcp/127.0.0.1:{}",
        sf_shared::session::free_loopback_port().expect("free port")
    )
}

/// VmRSS of `pid` in KiB, if it still runs.
fn rss_kb(pid: u32) -> Option<u64> {
    sf_shared::proc_memory::process_kib(Some(pid), sf_shared::proc_memory::RESIDENT)
}

/// A scenario of `duration_s`: the target sways left and right 3 m ahead of
/// the robot's start (it never walks off), a bystander stands aside.
fn scenario_text(duration_s: u64) -> String {
    let mut waypoints = vec!["    { t_s = 0.0, x_m = 3.0, y_m = 0.0 },".to_string()];
    let mut t = 10u64;
    let mut side = 1.0;
    while t < duration_s + 10 {
        waypoints.push(format!(
            "    {{ t_s = {t}.0, x_m = 3.0, y_m = {:.1} }},",
            0.4 * side
        ));
        side = -side;
        t += 10;
    }
    format!(
        r#"name = "soak"
description = "target sways 0.4 m left and right 3 m ahead; a grey bystander"
duration_s = {duration_s}.0
frame_rate_hz = {FRAME_RATE_HZ}
seed = 17

[background]
image = "building.jpg"

[[person]]
name = "target"
role = "target"
appearance = "bus-beige-coat"
waypoints = [
{}
]

[[person]]
name = "bystander"
role = "bystander"
appearance = "basketball-grey"
waypoints = [{{ t_s = 0.0, x_m = 9.0, y_m = -2.2 }}]
"#,
        waypoints.join("\n")
    )
}

/// One RSS sample.
#[derive(Debug, Clone)]
struct Sample {
    t_s: f64,
    rss_kb: u64,
}

/// Which processes to sample, by name; the sampler reads it every second.
type Watched = Arc<Mutex<BTreeMap<String, u32>>>;
type Samples = Arc<Mutex<BTreeMap<String, Vec<Sample>>>>;

/// One estimate the observer received.
#[derive(Debug, Clone, Copy)]
struct Got {
    /// Wall seconds since the start.
    t_s: f64,
    /// Run id of the agent's frames it answers.
    run_id: u64,
    /// Sequence number of the frame it answers.
    frame_sequence: u64,
}

/// What the observer saw.
#[derive(Debug, Default)]
struct Seen {
    /// Per robot: every estimate, in arrival order.
    estimates: BTreeMap<String, Vec<Got>>,
    /// Per robot: each server telemetry message's arrival time and the
    /// estimates its server process had published by then
    /// (`frames_processed - estimates_unpublished`: every processed frame's
    /// estimate is put once, and a failed put is counted).
    server_published: BTreeMap<String, Vec<(f64, u64)>>,
    /// Per robot: server telemetry messages without `frames_processed` (a
    /// server process before its first frame for the robot).
    server_unstarted: BTreeMap<String, Vec<f64>>,
    /// Per robot: the published count as the earlier version of this test
    /// computed it (see the module's doc), for the report.
    merged_count: BTreeMap<String, MergedCount>,
    /// Per robot and node: the newest telemetry counters, whole (a message
    /// carries all of its process's counters; a new server process starts
    /// again from none).
    counters: BTreeMap<(String, String), BTreeMap<String, u64>>,
}

/// The earlier version's count: each message merged into the previous
/// counters, a smaller `frames_processed` taken for a restart.
#[derive(Debug, Default, Clone, Copy)]
struct MergedCount {
    merged_processed: u64,
    before: u64,
}

impl MergedCount {
    fn on(&mut self, processed: Option<u64>) {
        if processed.unwrap_or(0) < self.merged_processed {
            self.before += self.merged_processed;
        }
        if let Some(p) = processed {
            self.merged_processed = p;
        }
    }

    fn total(&self) -> u64 {
        self.before + self.merged_processed
    }
}

impl Seen {
    fn on_telemetry(&mut self, t: Telemetry, t_s: f64) {
        if t.node == "perception-server" {
            let get = |k: &str| t.counters.get(k).copied().unwrap_or(0);
            self.merged_count
                .entry(t.robot_id.clone())
                .or_default()
                .on(t.counters.get("frames_processed").copied());
            if !t.counters.contains_key("frames_processed") {
                self.server_unstarted
                    .entry(t.robot_id.clone())
                    .or_default()
                    .push(t_s);
            }
            let published = get("frames_processed").saturating_sub(get("estimates_unpublished"));
            self.server_published
                .entry(t.robot_id.clone())
                .or_default()
                .push((t_s, published));
        }
        self.counters.insert((t.robot_id, t.node), t.counters);
    }

    fn counter(&self, robot: &str, node: &str, name: &str) -> u64 {
        self.counters
            .get(&(robot.to_string(), node.to_string()))
            .and_then(|c| c.get(name))
            .copied()
            .unwrap_or(0)
    }
}

/// The agent's own count at exit (`scene run`'s last line: "estimates used
/// N, refused M"): every estimate of its robot that reached its controller.
fn agent_estimates(log: &str) -> Option<u64> {
    let tail = log.rsplit("estimates used ").next()?;
    let (used, rest) = tail.split_once(", refused ")?;
    let refused: String = rest.chars().take_while(char::is_ascii_digit).collect();
    Some(used.trim().parse::<u64>().ok()? + refused.parse::<u64>().ok()?)
}

fn median(values: &mut [u64]) -> u64 {
    values.sort_unstable();
    values.get(values.len() / 2).copied().unwrap_or(0)
}

#[test]
fn soak_two_robots_at_15_hz_with_faults_and_a_server_restart() {
    let root = workspace_root();
    let agent = workspace_binary("sf-sim");
    let server = workspace_binary("perception-server");
    for needed in [
        root.join("models/openpose-mobilenet-thin.onnx"),
        agent.clone(),
        server.clone(),
    ] {
        if !needed.is_file() {
            eprintln!(
                "SKIP soak: {} is missing (bash deploy/setup.sh; cargo build --workspace --bins)",
                needed.display()
            );
            return;
        }
    }
    let soak_s: u64 = std::env::var("SF_SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|s| (60..=24 * 3600).contains(s))
        .unwrap_or(DEFAULT_SOAK_S);
    let dir: PathBuf = std::env::temp_dir().join(format!("sf-soak-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("templates")).expect("run folder");
    eprintln!("soak: {soak_s} s, logs in {}", dir.display());
    let scenario = dir.join("soak.toml");
    std::fs::write(&scenario, scenario_text(soak_s)).expect("scenario");

    // Enrol the target once from the first view; both robots see the same scene.
    let status = Command::new(&agent)
        .args(["render"])
        .arg(&scenario)
        .args(["--at-s", "0", "--x-m", "0", "--out"])
        .arg(dir.join("first"))
        .stdout(log_file(&dir, "render.log"))
        .stderr(log_file(&dir, "render.err"))
        .status()
        .expect("sf-sim render");
    assert!(
        status.success(),
        "scene render failed; see {}",
        dir.display()
    );
    let template = dir.join("templates").join(format!("{}.json", ROBOTS[0]));
    let status = Command::new(&server)
        .args(["enroll", "--image"])
        .arg(dir.join("first/left.png"))
        .arg("--out")
        .arg(&template)
        .stdout(log_file(&dir, "enroll.log"))
        .stderr(log_file(&dir, "enroll.err"))
        .status()
        .expect("perception-server enroll");
    assert!(status.success(), "enroll failed; see {}", dir.display());
    for robot in &ROBOTS[1..] {
        std::fs::copy(
            &template,
            dir.join("templates").join(format!("{robot}.json")),
        )
        .expect("copy template");
    }
    std::fs::write(
        dir.join("server.toml"),
        format!(
            "[server]\nrobots = [{}]\ntemplate_dir = \"templates\"\ntelemetry_period_s = 1.0\npreview_hz = 1.0\n",
            ROBOTS.map(|r| format!("\"{r}\"")).join(", ")
        ),
    )
    .expect("server.toml");
    // Real time on a small CPU: estimates come about once a second.
    std::fs::write(
        dir.join("agent.toml"),
        "[follow]\nestimate_timeout_s = 2.5\nestimate_slowdown_after_s = 1.5\nmax_estimate_latency_s = 2.0\n",
    )
    .expect("agent.toml");

    let server_ep = free_endpoint();
    let observer_ep = free_endpoint();
    let start_server = |log: &str| {
        KillOnDrop(
            Command::new(&server)
                .arg("run")
                .arg("--config")
                .arg(dir.join("server.toml"))
                .args(["--listen", &server_ep])
                .env("RUST_LOG", "warn,perception_server=info")
                .stdout(log_file(&dir, &format!("{log}.log")))
                .stderr(log_file(&dir, &format!("{log}.err")))
                .spawn()
                .expect("perception-server run"),
        )
    };
    let started = Instant::now();
    let elapsed_s = move || started.elapsed().as_secs_f64();
    let mut server_process = start_server("server");

    // RSS of every process, once a second, on its own thread.
    let watched: Watched = Arc::default();
    let samples: Samples = Arc::default();
    watched
        .lock()
        .expect("watched")
        .insert("server-1".into(), server_process.0.id());
    let (stop_sampling, sampling_stopped) = std::sync::mpsc::sync_channel::<()>(1);
    let sampler = {
        let watched = Arc::clone(&watched);
        let samples = Arc::clone(&samples);
        std::thread::Builder::new()
            .name("rss-sampler".into())
            .spawn(move || loop {
                let now = watched.lock().map(|w| w.clone()).unwrap_or_default();
                for (name, pid) in now {
                    if let Some(rss_kb) = rss_kb(pid) {
                        let mut all = samples.lock().unwrap_or_else(|p| p.into_inner());
                        all.entry(name).or_default().push(Sample {
                            t_s: elapsed_s(),
                            rss_kb,
                        });
                    }
                }
                if sampling_stopped
                    .recv_timeout(Duration::from_secs(1))
                    .is_ok()
                {
                    break;
                }
            })
            .expect("sampler thread")
    };

    // The observer: listens where the agents connect, connects to the
    // server, counts every estimate and keeps the telemetry.
    let seen: Arc<Mutex<Seen>> = Arc::default();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("tokio runtime");
    let observer = runtime.block_on(async {
        let session = sf_shared::session::open(&ZenohSettings {
            listen: vec![observer_ep.clone()],
            connect: vec![server_ep.clone()],
            ..ZenohSettings::default()
        })
        .await
        .expect("observer session");
        let seen_targets = Arc::clone(&seen);
        let targets = session
            .declare_subscriber("follow/*/target")
            .callback(move |sample| {
                if let Ok(e) = wire::decode::<TargetEstimate>(&sample.payload().to_bytes()) {
                    let mut seen = seen_targets.lock().unwrap_or_else(|p| p.into_inner());
                    seen.estimates.entry(e.robot_id).or_default().push(Got {
                        t_s: elapsed_s(),
                        run_id: e.run_id,
                        frame_sequence: e.frame_sequence,
                    });
                }
            })
            .await
            .expect("target subscriber");
        let seen_telemetry = Arc::clone(&seen);
        let telemetry = session
            .declare_subscriber("follow/*/telemetry/*")
            .callback(move |sample| {
                if let Ok(t) = wire::decode::<Telemetry>(&sample.payload().to_bytes()) {
                    seen_telemetry
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .on_telemetry(t, elapsed_s());
                }
            })
            .await
            .expect("telemetry subscriber");
        (session, targets, telemetry)
    });

    // The agents: 15 Hz, four corrupt frames each ~15 s in, 2 % serial noise
    // from 20 s to 20 s before the end.
    let corrupt = format!(
        "{}..{}",
        (15.0 * FRAME_RATE_HZ) as u64,
        (15.0 * FRAME_RATE_HZ) as u64 + 4
    );
    let noise = format!("20..{}@0.02", soak_s.saturating_sub(20).max(21));
    let mut agents = Vec::new();
    for robot in ROBOTS {
        let process = KillOnDrop(
            Command::new(&agent)
                .args(["run", "--scenario"])
                .arg(&scenario)
                .args(["--robot-id", robot, "--config"])
                .arg(dir.join("agent.toml"))
                .args(["--connect", &server_ep, "--connect", &observer_ep])
                .args(["--follow", "--record"])
                .arg(dir.join(format!("run-{robot}.mcap")))
                .args(["--frame-rate-hz", &FRAME_RATE_HZ.to_string()])
                .args(["--corrupt-frames", &corrupt, "--serial-noise", &noise])
                .env("RUST_LOG", "warn,robot_agent=info")
                .stdout(log_file(&dir, &format!("agent-{robot}.out")))
                .stderr(log_file(&dir, &format!("agent-{robot}.log")))
                .spawn()
                .expect("sf-sim run"),
        );
        watched
            .lock()
            .expect("watched")
            .insert(format!("agent-{robot}"), process.0.id());
        agents.push((robot, process));
    }
    let agents_started_s = elapsed_s();

    // One server restart, half-way through.
    std::thread::sleep(Duration::from_secs_f64(soak_s as f64 / 2.0));
    let _ = server_process.0.kill();
    let _ = server_process.0.wait();
    let killed_s = elapsed_s();
    eprintln!("soak: server killed at {killed_s:.1} s");
    std::thread::sleep(Duration::from_secs(2));
    server_process = start_server("server-2");
    watched
        .lock()
        .expect("watched")
        .insert("server-2".into(), server_process.0.id());

    let mut statuses = Vec::new();
    for (robot, process) in &mut agents {
        statuses.push((*robot, process.0.wait().expect("wait for the agent")));
    }
    let agents_done_s = elapsed_s();
    // The last telemetry period out, then stop.
    std::thread::sleep(Duration::from_millis(2500));
    let _ = stop_sampling.send(());
    let _ = sampler.join();
    let _ = Command::new("kill")
        .args(["-INT", &server_process.0.id().to_string()])
        .status();
    let (session, targets, telemetry) = observer;
    runtime.block_on(async {
        drop(targets);
        drop(telemetry);
        let _ = session.close().await;
    });
    drop(server_process);

    for (robot, status) in &statuses {
        assert!(
            status.success(),
            "agent {robot} failed ({status}); see {}",
            dir.display()
        );
    }
    let seen = seen.lock().unwrap_or_else(|p| p.into_inner());
    let samples = samples.lock().unwrap_or_else(|p| p.into_inner()).clone();

    // Estimates, robot by robot: each server process's published count
    // against what the observer and the agent received, and their gaps.
    let mut report = Vec::new();
    // Estimates of the first server arrive before it is started again.
    let split_s = killed_s + 1.0;
    for robot in ROBOTS {
        let got = seen.estimates.get(robot).cloned().unwrap_or_default();
        assert!(
            !got.is_empty(),
            "no estimate for {robot}; see {}",
            dir.display()
        );
        let times: Vec<f64> = got.iter().map(|g| g.t_s).collect();
        let snapshots = seen
            .server_published
            .get(robot)
            .cloned()
            .unwrap_or_default();
        // Per server process: its last telemetry's count and when it came.
        let last_of = |before: bool| {
            snapshots
                .iter()
                .rev()
                .find(|(t, _)| (*t < split_s) == before)
                .copied()
        };
        let (server1_t_s, server1_published) = last_of(true).unwrap_or((0.0, 0));
        let (_, server2_published) = last_of(false).unwrap_or((0.0, 0));
        let unstarted_after_kill = seen
            .server_unstarted
            .get(robot)
            .map_or(0, |v| v.iter().filter(|t| **t >= split_s).count());
        let received1 = times.iter().filter(|t| **t < split_s).count() as u64;
        let received2 = times.len() as u64 - received1;
        // Before server-1's last telemetry: what it had counted by then.
        let received1_by_telemetry = times.iter().filter(|t| **t <= server1_t_s).count() as u64;
        // Each server process answers each frame once, in order.
        let mut out_of_order = 0u64;
        for pair in got.windows(2) {
            if pair[0].run_id == pair[1].run_id
                && pair[1].frame_sequence <= pair[0].frame_sequence
                && !(pair[0].t_s < split_s && pair[1].t_s >= split_s)
            {
                out_of_order += 1;
            }
        }
        let first_s = times[0];
        let first_after_restart = times.iter().copied().find(|t| *t > killed_s);
        let restart_gap_s = first_after_restart.map(|t| t - killed_s);
        let mut max_gap_s: f64 = 0.0;
        for pair in times.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let spans_restart = a <= killed_s && b >= killed_s;
            if !spans_restart {
                max_gap_s = max_gap_s.max(b - a);
            }
        }
        let tail_gap_s = agents_done_s - times.last().copied().unwrap_or(0.0);
        let frames = seen.counter(robot, "robot-agent", "capture_published");
        let log =
            std::fs::read_to_string(dir.join(format!("agent-{robot}.log"))).unwrap_or_default();
        let agent_got = agent_estimates(&log);
        let received = received1 + received2;
        let line_with = |needle: &str| {
            log.lines()
                .rfind(|l| l.contains(needle))
                .unwrap_or("(no line)")
                .trim_start_matches("sf-sim run: ")
                .to_string()
        };
        report.push(format!(
            "{robot}: {frames} frames published ({:.1} Hz); server-1 published {server1_published} estimates by its last telemetry ({:.1} s before the kill), the observer got {received1_by_telemetry} of them by then and {received1} before the restart; server-2 published {server2_published} ({unstarted_after_kill} of its telemetry messages before its first frame), the observer got {received2}; the agent's controller got {} of the observer's {received} (the earlier version's merged count: {}, see the doc); first estimate at {:.1} s, max gap {max_gap_s:.1} s outside the restart, {:.1} s from the kill to the next estimate; safety stops {}, link losses {}, server losses {}, corrupt payloads at the server {}\n  {}\n  {}",
            frames as f64 / (agents_done_s - agents_started_s),
            killed_s - server1_t_s,
            agent_got.map_or("?".to_string(), |n| n.to_string()),
            seen.merged_count.get(robot).map_or(0, MergedCount::total),
            first_s,
            restart_gap_s.unwrap_or(f64::NAN),
            seen.counter(robot, "robot-agent", "safety_stops"),
            seen.counter(robot, "robot-agent", "link_losses"),
            seen.counter(robot, "robot-agent", "server_losses"),
            seen.counter(robot, "perception-server", "payloads_corrupt")
                + seen.counter(robot, "perception-server", "frames_bad_jpeg"),
            line_with(" frames damaged"),
            line_with("simulated Pioneer: "),
        ));
        let context = || format!("{}\nlogs in {}", report.join("\n"), dir.display());
        // No estimate lost outside the restart window: everything each
        // server process had counted as published reached the observer.
        assert!(
            received1_by_telemetry >= server1_published,
            "{robot}: server-1 had published {server1_published} estimates, {received1_by_telemetry} arrived\n{}",
            context()
        );
        assert!(
            received2 >= server2_published,
            "{robot}: server-2 published {server2_published} estimates, {received2} arrived\n{}",
            context()
        );
        assert!(
            server1_published > 0 && server2_published > 0,
            "{robot}: a server process published nothing\n{}",
            context()
        );
        assert_eq!(
            out_of_order,
            0,
            "{robot}: estimates repeated or out of order\n{}",
            context()
        );
        // ... and reached the agent, except those answering the frames in
        // flight when it stopped listening at the end.
        let agent_got = agent_got.unwrap_or_else(|| {
            panic!(
                "{robot}: no 'estimates used N, refused M' line\n{}",
                context()
            )
        });
        assert!(
            agent_got <= received && agent_got + AGENT_TAIL_ESTIMATES >= received,
            "{robot}: the agent got {agent_got} estimates, the observer {received} (at most {AGENT_TAIL_ESTIMATES} may come after the agent stopped)\n{}",
            context()
        );
        assert!(
            max_gap_s <= MAX_GAP_S,
            "{robot}: estimates stopped for {max_gap_s:.1} s outside the restart window (bound {MAX_GAP_S} s)\n{}",
            context()
        );
        assert!(
            tail_gap_s <= MAX_GAP_S,
            "{robot}: no estimate in the last {tail_gap_s:.1} s"
        );
        assert!(
            restart_gap_s.is_some_and(|g| g <= RESTART_WINDOW_S),
            "{robot}: {restart_gap_s:?} s from the kill to the next estimate (bound {RESTART_WINDOW_S} s)"
        );
        assert_eq!(
            seen.counter(robot, "robot-agent", "link_losses"),
            0,
            "{robot}: the serial noise cost the agent its link"
        );
        assert!(
            log.contains("4 frames damaged") && log.contains("serial noise on"),
            "{robot}: the faults were not injected:\n{log}"
        );
    }
    eprintln!("{}", report.join("\n"));

    // RSS: after the warm-up (the first estimates; for the second server, its
    // own first 20 s), growth to the end is bounded.
    let warm_s = seen
        .estimates
        .values()
        .filter_map(|t| t.first().map(|g| g.t_s))
        .fold(0.0, f64::max)
        + 20.0;
    for (name, series) in &samples {
        let from_s = if name == "server-2" {
            killed_s + 2.0 + 20.0
        } else {
            warm_s
        };
        let to_s = if name == "server-1" {
            killed_s
        } else {
            agents_done_s
        };
        let steady: Vec<u64> = series
            .iter()
            .filter(|s| s.t_s >= from_s && s.t_s <= to_s)
            .map(|s| s.rss_kb)
            .collect();
        let max_kb = series.iter().map(|s| s.rss_kb).max().unwrap_or(0);
        // (0 when read between the fork and the exec.)
        let first_kb = series
            .iter()
            .map(|s| s.rss_kb)
            .find(|kb| *kb > 0)
            .unwrap_or(0);
        if steady.len() < 10 {
            report.push(format!(
                "{name}: {} samples, max {} MiB (too few after the warm-up to bound growth)",
                series.len(),
                max_kb / 1024
            ));
            continue;
        }
        let fifth = (steady.len() / 5).max(1);
        let early = median(&mut steady[..fifth].to_vec());
        let late = median(&mut steady[steady.len() - fifth..].to_vec());
        let growth_kb = late.saturating_sub(early);
        let allowed_kb = ((early as f64 * RSS_GROWTH_BOUND) as u64).max(RSS_GROWTH_FLOOR_KB);
        report.push(format!(
            "{name}: RSS {:.1} MiB at the first sample, {:.1} MiB after the warm-up -> {:.1} MiB at the end ({:+.1} MiB, {:+.1} %), max {:.1} MiB over {} samples",
            first_kb as f64 / 1024.0,
            early as f64 / 1024.0,
            late as f64 / 1024.0,
            (late as f64 - early as f64) / 1024.0,
            100.0 * (late as f64 - early as f64) / early.max(1) as f64,
            max_kb as f64 / 1024.0,
            series.len()
        ));
        assert!(
            growth_kb <= allowed_kb,
            "{name}: RSS grew {growth_kb} KiB after the warm-up (bound {allowed_kb} KiB)\n{}",
            report.join("\n")
        );
    }
    let summary = format!(
        "soak {soak_s} s (SF_SOAK_S), {} Hz, server killed at {:.1} s of {:.1} s:\n{}",
        FRAME_RATE_HZ,
        killed_s - agents_started_s,
        agents_done_s - agents_started_s,
        report.join("\n")
    );
    eprintln!("{summary}");
    let _ = std::fs::write(dir.join("summary.txt"), &summary);
    let _ = std::fs::remove_dir_all(&dir);
}
