//! Soak (issue 17, item 17): two simulated robots stream stereo frames at
//! 15 Hz through the real `perception-server run` and the real agents
//! (`sf-sim run`, real time: simulated Pioneers over ptys behind
//! the real ARCOS driver, simulated cameras), with corrupt frames, serial
//! noise and one server restart (SIGKILL, then started again), while the RSS
//! of every process is sampled once a second.
//!
//! Checked:
//! - every estimate the server published reached the robot's side (an
//!   observer session beside the agents counts them; the server's
//!   `frames_processed - estimates_unpublished`, summed over both server
//!   processes, is what was published), except those in flight at the kill;
//! - estimates never stop for longer than `MAX_GAP_S` outside the restart
//!   window, and come back within `RESTART_WINDOW_S` of the kill;
//! - each process's RSS grows by at most `RSS_GROWTH_BOUND` (relative) or
//!   `RSS_GROWTH_FLOOR_KB`, whichever is larger, from the end of the warm-up
//!   to the end of the run (median of the first and last fifth);
//! - the agents count the corrupt frames and the noisy serial bytes, never
//!   lose their serial link, and exit cleanly.
//!
//! `SF_SOAK_S` sets the run's length (default 150 s, the CI run, about 3
//! minutes with setup); the documented long run is `SF_SOAK_S=1800`
//! (docs/deploy.md, "Soak"). Skips loudly without the model or the binaries.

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
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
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

/// What the observer saw.
#[derive(Debug, Default)]
struct Seen {
    /// Per robot: wall seconds (since the start) of each estimate.
    estimates: BTreeMap<String, Vec<f64>>,
    /// Per robot and node: the newest counters (`perception-server` counters
    /// restart from 0 with the new process; see `server_published`).
    counters: BTreeMap<(String, String), BTreeMap<String, u64>>,
    /// Per robot: server estimates published by finished server processes.
    published_before: BTreeMap<String, u64>,
}

impl Seen {
    fn published_now(counters: &BTreeMap<String, u64>) -> u64 {
        let get = |k: &str| counters.get(k).copied().unwrap_or(0);
        get("frames_processed").saturating_sub(get("estimates_unpublished"))
    }

    fn on_telemetry(&mut self, t: Telemetry) {
        let key = (t.robot_id.clone(), t.node.clone());
        if t.node == "perception-server" {
            if let Some(old) = self.counters.get(&key) {
                // A new server process: its counters start again.
                if t.counters.get("frames_processed").copied().unwrap_or(0)
                    < old.get("frames_processed").copied().unwrap_or(0)
                {
                    *self.published_before.entry(t.robot_id.clone()).or_default() +=
                        Self::published_now(old);
                }
            }
        }
        let entry = self.counters.entry(key).or_default();
        for (name, value) in t.counters {
            entry.insert(name, value);
        }
    }

    fn counter(&self, robot: &str, node: &str, name: &str) -> u64 {
        self.counters
            .get(&(robot.to_string(), node.to_string()))
            .and_then(|c| c.get(name))
            .copied()
            .unwrap_or(0)
    }

    fn server_published(&self, robot: &str) -> u64 {
        let now = self
            .counters
            .get(&(robot.to_string(), "perception-server".to_string()))
            .map(Self::published_now)
            .unwrap_or(0);
        self.published_before.get(robot).copied().unwrap_or(0) + now
    }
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
                    seen.estimates
                        .entry(e.robot_id)
                        .or_default()
                        .push(elapsed_s());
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
                        .on_telemetry(t);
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
                .args(["--follow", "--truth"])
                .arg(dir.join(format!("truth-{robot}.jsonl")))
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

    // Estimates: counted against what the server published, and their gaps.
    let mut report = Vec::new();
    // The server's counters cover all its robots (each robot's telemetry
    // key carries the same totals): (published, received by the observer).
    let mut totals = (0u64, 0u64);
    for robot in ROBOTS {
        let times = seen.estimates.get(robot).cloned().unwrap_or_default();
        assert!(
            !times.is_empty(),
            "no estimate for {robot}; see {}",
            dir.display()
        );
        let published = seen.server_published(robot);
        let received = times.len() as u64;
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
        let agent_estimates = seen.counter(robot, "robot-agent", "estimates_accepted")
            + seen.counter(robot, "robot-agent", "estimates_rejected");
        report.push(format!(
            "{robot}: {frames} frames published ({:.1} Hz), {published} estimates published by the server, {received} received by the observer, {agent_estimates} by the agent; first at {:.1} s, max gap {max_gap_s:.1} s outside the restart, {:.1} s from the kill to the next estimate; safety stops {}, link losses {}, server losses {}, corrupt payloads at the server {}",
            frames as f64 / (agents_done_s - agents_started_s),
            first_s,
            restart_gap_s.unwrap_or(f64::NAN),
            seen.counter(robot, "robot-agent", "safety_stops"),
            seen.counter(robot, "robot-agent", "link_losses"),
            seen.counter(robot, "robot-agent", "server_losses"),
            seen.counter(robot, "perception-server", "payloads_corrupt")
                + seen.counter(robot, "perception-server", "frames_bad_jpeg"),
        ));
        totals.0 = totals.0.max(published);
        totals.1 += received;
        assert!(
            max_gap_s <= MAX_GAP_S,
            "{robot}: estimates stopped for {max_gap_s:.1} s outside the restart window (bound {MAX_GAP_S} s)\n{}",
            report.join("\n")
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
        let log =
            std::fs::read_to_string(dir.join(format!("agent-{robot}.log"))).unwrap_or_default();
        assert!(
            log.contains("4 frames damaged") && log.contains("serial noise on"),
            "{robot}: the faults were not injected:\n{log}"
        );
    }

    eprintln!("{}", report.join("\n"));
    // At most the estimates in flight when the server died are lost.
    assert!(
        totals.1 + 3 >= totals.0,
        "the server published {} estimates, the robots' side got {}",
        totals.0,
        totals.1
    );
    report.push(format!(
        "estimates: {} published by the two server processes, {} received",
        totals.0, totals.1
    ));

    // RSS: after the warm-up (the first estimates; for the second server, its
    // own first 20 s), growth to the end is bounded.
    let warm_s = seen
        .estimates
        .values()
        .filter_map(|t| t.first().copied())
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
            "{name}: RSS {:.1} MiB after the warm-up -> {:.1} MiB at the end ({:+.1} MiB, {:+.1} %), max {:.1} MiB over {} samples",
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
