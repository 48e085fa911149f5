//! Safety rules of issue 7, each against the whole agent: the simulated
//! Pioneer on a real pty behind the real ARCOS driver, real zenoh on loopback,
//! a scripted perception server.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

mod agent_util;

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use agent_util::*;
use robot_agent::agent::{AgentError, WallStep};
use robot_agent::pioneer::{LinkOpener, RobotLink};
use sf_shared::wire::{CommandAction, ControllerState, StopReason};

/// The robot's own deceleration in these tests (PioneerConfig SETA), m/s^2.
const ROBOT_DECEL: f64 = 1.5;
/// Slack for scheduling, SIP period (100 ms) and control period (50 ms) on a
/// loaded two-core machine.
const SLACK_S: f64 = 0.8;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stale_estimates_stop_the_robot_within_the_configured_time() {
    let rig = Rig::start("agent-stale", |_| {}).await;
    let timeout_s = 0.5; // FollowConfig::default().estimate_timeout_s
    let server = FakeServer::start(&rig, standing(8.0, 0.0), Duration::from_millis(150)).await;
    follow_until_moving(&rig, 0.35).await;
    server.pause();
    let paused = Instant::now();
    let speed_at_pause = speed_m_per_s(&rig.truth());
    let stopped = rig
        .wait_truth(Duration::from_secs(10), |s| speed_m_per_s(s) == 0.0)
        .await
        .expect("the robot stops without estimates");
    let took_s = paused.elapsed().as_secs_f64();
    let bound_s = timeout_s + speed_at_pause / ROBOT_DECEL + SLACK_S;
    eprintln!(
        "estimates paused at {speed_at_pause:.2} m/s: robot at rest after {took_s:.2} s \
         (bound {bound_s:.2} s), at x = {:.2} m",
        stopped.true_pose.x_m
    );
    assert!(took_s <= bound_s, "took {took_s:.2} s > {bound_s:.2} s");
    let status = rig
        .wait_status(Duration::from_secs(2), |s| {
            s.controller == ControllerState::SafetyStop
        })
        .await;
    assert!(
        status.is_some(),
        "no SafetyStop status: {:?}",
        rig.last_status()
    );
    // It stays stopped while nothing fresh arrives...
    tokio::time::sleep(Duration::from_millis(800)).await;
    assert_eq!(speed_m_per_s(&rig.truth()), 0.0);
    // ...and follows again once estimates resume.
    server.resume();
    assert!(rig
        .wait_truth(Duration::from_secs(10), |s| speed_m_per_s(s) > 0.1)
        .await
        .is_some());
    server.kill().await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killing_the_perception_server_stops_the_robot_at_once() {
    let rig = Rig::start("agent-kill", |_| {}).await;
    let server = FakeServer::start(&rig, standing(8.0, 0.0), Duration::from_millis(150)).await;
    // A second publisher without a token keeps estimates fresh, so only the
    // vanished token can be what stops the robot.
    let zombie = {
        let session =
            sf_shared::session::open(&sf_shared::config::ZenohSettings::connecting(&rig.endpoint))
                .await
                .expect("zombie session");
        let keys = rig.keys.clone();
        let sim = rig.sim.handle().clone();
        tokio::spawn(async move {
            let mut sequence = 1_000_000;
            loop {
                tokio::time::sleep(Duration::from_millis(100)).await;
                let p = sim.snapshot().true_pose;
                sequence += 1;
                let e = sf_shared::wire::TargetEstimate {
                    robot_id: keys.robot_id().to_string(),
                    run_id: 1,
                    frame_sequence: sequence,
                    capture_ns: sf_shared::unix_time_ns(),
                    state: sf_shared::wire::TrackState::Tracking,
                    range_m: 8.0 - p.x_m,
                    bearing_rad: 0.0,
                    sigma_range_m: 0.05,
                    sigma_bearing_rad: 0.01,
                    similarity: 0.9,
                    ambiguous: false,
                    range_method: sf_shared::wire::RangeMethod::Centre,
                    timings: Default::default(),
                };
                let _ = session
                    .put(keys.target(), sf_shared::wire::encode(&e))
                    .await;
            }
        })
    };
    follow_until_moving(&rig, 0.35).await;
    let speed_at_kill = speed_m_per_s(&rig.truth());
    let killed = Instant::now();
    server.kill().await;
    rig.wait_truth(Duration::from_secs(10), |s| speed_m_per_s(s) == 0.0)
        .await
        .expect("the robot stops when the server's token vanishes");
    let took_s = killed.elapsed().as_secs_f64();
    // No estimate timeout in this bound: the stop is the token's.
    let bound_s = speed_at_kill / ROBOT_DECEL + SLACK_S;
    eprintln!("server killed at {speed_at_kill:.2} m/s: at rest after {took_s:.2} s (bound {bound_s:.2} s)");
    assert!(took_s <= bound_s, "took {took_s:.2} s > {bound_s:.2} s");
    // Fresh estimates keep coming, yet it stays stopped.
    tokio::time::sleep(Duration::from_millis(1000)).await;
    assert_eq!(speed_m_per_s(&rig.truth()), 0.0);
    assert_eq!(
        rig.last_status().map(|s| s.controller),
        Some(ControllerState::SafetyStop)
    );
    zombie.abort();
    let summary = rig.stop().await;
    assert_eq!(
        summary.counters.get("server_losses"),
        Some(&1),
        "{summary:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_e_stop_latches_until_cleared() {
    let rig = Rig::start("agent-estop", |_| {}).await;
    let server = FakeServer::start(&rig, standing(9.0, 0.0), Duration::from_millis(150)).await;
    follow_until_moving(&rig, 0.35).await;
    let speed = speed_m_per_s(&rig.truth());
    let pressed = Instant::now();
    rig.command(CommandAction::EStop).await;
    rig.wait_truth(Duration::from_secs(10), |s| speed_m_per_s(s) == 0.0)
        .await
        .expect("e-stop stops the robot");
    let took_s = pressed.elapsed().as_secs_f64();
    eprintln!("e-stop at {speed:.2} m/s: at rest after {took_s:.2} s");
    assert!(
        took_s <= speed / ROBOT_DECEL + SLACK_S,
        "took {took_s:.2} s"
    );
    assert!(rig
        .wait_status(Duration::from_secs(2), |s| s.controller
            == ControllerState::EStopped)
        .await
        .is_some());
    // Start is refused while latched, with fresh estimates arriving.
    rig.command(CommandAction::StartFollowing).await;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    assert_eq!(speed_m_per_s(&rig.truth()), 0.0);
    assert_eq!(
        rig.last_status().map(|s| s.controller),
        Some(ControllerState::EStopped)
    );
    // Clearing goes to idle, still not moving.
    rig.command(CommandAction::ClearEStop).await;
    assert!(rig
        .wait_status(Duration::from_secs(3), |s| s.controller
            == ControllerState::Idle)
        .await
        .is_some());
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(speed_m_per_s(&rig.truth()), 0.0);
    // An explicit start follows again.
    follow_until_moving(&rig, 0.1).await;
    server.kill().await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bumper_hit_stops_and_latches_until_restart() {
    let rig = Rig::start("agent-bumper", |_| {}).await;
    let server = FakeServer::start(&rig, standing(9.0, 0.0), Duration::from_millis(150)).await;
    follow_until_moving(&rig, 0.35).await;
    rig.sim.handle().lock().faults.front_bumpers = 0b1;
    rig.wait_truth(Duration::from_secs(10), |s| speed_m_per_s(s) == 0.0)
        .await
        .expect("bumper stops the robot");
    rig.sim.handle().lock().faults.front_bumpers = 0;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    assert_eq!(
        speed_m_per_s(&rig.truth()),
        0.0,
        "released bumper restarted the robot"
    );
    assert_eq!(
        rig.last_status().map(|s| s.controller),
        Some(ControllerState::SafetyStop)
    );
    follow_until_moving(&rig, 0.1).await;
    server.kill().await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_serial_link_is_reported_and_retried_and_never_driven_blind() {
    let rig = Rig::start("agent-link", |_| {}).await;
    let server = FakeServer::start(&rig, standing(12.0, 0.0), Duration::from_millis(150)).await;
    follow_until_moving(&rig, 0.35).await;
    // The robot goes silent: the driver declares the link lost after 1 s.
    rig.sim.handle().lock().faults.silent = true;
    let down = rig
        .wait_status(Duration::from_secs(10), |s| !s.link_up)
        .await
        .expect("the status reports the link down");
    assert_eq!(down.controller, ControllerState::SafetyStop);
    // Not driven blind: the robot comes to rest (commanded zero, then its
    // own watchdog) while the link is down.
    rig.wait_truth(Duration::from_secs(10), |s| speed_m_per_s(s) == 0.0)
        .await
        .expect("robot at rest while the link is down");
    // The driver reconnects on its own, and following resumes.
    rig.sim.handle().lock().faults.silent = false;
    assert!(
        rig.wait_status(Duration::from_secs(20), |s| s.link_up
            && s.controller == ControllerState::Following)
            .await
            .is_some(),
        "no reconnection: {:?}",
        rig.last_status()
    );
    server.kill().await;
    let summary = rig.stop().await;
    assert!(
        summary.counters.get("link_losses").is_some_and(|n| *n >= 1),
        "{summary:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stall_stops_the_commands_and_latches_until_restart() {
    let rig = Rig::start("agent-stall", |_| {}).await;
    let server = FakeServer::start(&rig, standing(9.0, 0.0), Duration::from_millis(150)).await;
    follow_until_moving(&rig, 0.35).await;
    rig.sim.handle().lock().faults.stall = true;
    let stopped = rig
        .wait_status(Duration::from_secs(5), |s| {
            s.controller == ControllerState::SafetyStop
                && (s.stall_left || s.stall_right)
                && s.commanded.linear_m_per_s == 0.0
        })
        .await;
    assert!(
        stopped.is_some(),
        "no stop on stall: {:?}",
        rig.last_status()
    );
    rig.sim.handle().lock().faults.stall = false;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    assert_eq!(
        speed_m_per_s(&rig.truth()),
        0.0,
        "the stall released itself"
    );
    follow_until_moving(&rig, 0.1).await;
    server.kill().await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_e_stop_sent_as_json_by_a_generic_tool_stops_the_robot() {
    let rig = Rig::start("agent-json-cmd", |_| {}).await;
    let server = FakeServer::start(&rig, standing(9.0, 0.0), Duration::from_millis(150)).await;
    follow_until_moving(&rig, 0.35).await;
    // Garbage and a command for another robot first: both ignored.
    rig.put_raw_command("{\"action\": \"e_stop\"").await;
    rig.put_raw_command(&format!(
        r#"{{"robot_id":"someone-else","operator":"ops","issued_ns":{},"action":"e_stop"}}"#,
        sf_shared::unix_time_ns()
    ))
    .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(
        speed_m_per_s(&rig.truth()) > 0.1,
        "a refused command must not stop the robot"
    );
    rig.put_raw_command(&format!(
        r#"{{"robot_id":"{}","operator":"ops","issued_ns":{},"action":"e_stop"}}"#,
        rig.keys.robot_id(),
        sf_shared::unix_time_ns()
    ))
    .await;
    rig.wait_truth(Duration::from_secs(10), |s| speed_m_per_s(s) == 0.0)
        .await
        .expect("the JSON e-stop stops the robot");
    assert!(rig
        .wait_status(Duration::from_secs(2), |s| s.controller
            == ControllerState::EStopped)
        .await
        .is_some());
    server.kill().await;
    let summary = rig.stop().await;
    let count = |name: &str| summary.counters.get(name).copied().unwrap_or(0);
    assert_eq!(count("commands_json"), 2, "{summary:?}");
    assert_eq!(count("commands_undecodable"), 1, "{summary:?}");
    assert_eq!(count("commands_foreign"), 1, "{summary:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wall_clock_steps_of_5_s_forward_and_back_neither_freeze_nor_blind_the_controller() {
    let wall = WallStep::new();
    let extras = RigExtras {
        wall: Some(wall.clone()),
        ..RigExtras::default()
    };
    let rig = Rig::start_with("agent-clock-step", |_| {}, |_| None, extras).await;
    // A person walking away keeps the robot driving.
    let path: PersonPath = Arc::new(|t_s| (4.0 + 0.4 * t_s, 0.0));
    let server = FakeServer::start(&rig, path, Duration::from_millis(150)).await;
    follow_until_moving(&rig, 0.3).await;

    // Forward: the estimates in flight look 5 s old and are refused; the
    // ones stamped after the step are followed as before.
    wall.step_by(5_000_000_000);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let after_forward = rig.truth();
    assert!(
        speed_m_per_s(&after_forward) > 0.2,
        "the robot stopped after the forward step: {after_forward:?}"
    );
    assert_eq!(
        rig.last_status().map(|s| s.controller),
        Some(ControllerState::Following)
    );

    // Back, and the server stalls at the same moment. Were control on the
    // wall clock, the last estimate would look fresh for 5 s and the last
    // command would stay frozen; on control time the robot stops.
    server.pause();
    wall.step_by(-5_000_000_000);
    let stepped = Instant::now();
    let speed = speed_m_per_s(&rig.truth());
    rig.wait_truth(Duration::from_secs(6), |s| speed_m_per_s(s) == 0.0)
        .await
        .expect("the robot stops after the backward step");
    let took_s = stepped.elapsed().as_secs_f64();
    let bound_s = 0.5 + speed / ROBOT_DECEL + SLACK_S;
    eprintln!("wall clock 5 s back at {speed:.2} m/s, server stalled: at rest after {took_s:.2} s (bound {bound_s:.2} s)");
    assert!(took_s <= bound_s, "took {took_s:.2} s > {bound_s:.2} s");
    let stop = rig
        .wait_status(Duration::from_secs(2), |s| {
            s.controller == ControllerState::SafetyStop
        })
        .await
        .expect("a safety stop status");
    assert!(
        matches!(
            stop.stop_reason,
            Some(StopReason::ClockBackwards | StopReason::NoFreshEstimate)
        ),
        "{stop:?}"
    );

    // Estimates stamped after the step are followed again.
    server.resume();
    assert!(
        rig.wait_truth(Duration::from_secs(10), |s| speed_m_per_s(s) > 0.1)
            .await
            .is_some(),
        "no following after the step back: {:?}",
        rig.last_status()
    );
    server.kill().await;
    let summary = rig.stop().await;
    let count = |name: &str| summary.counters.get(name).copied().unwrap_or(0);
    assert_eq!(count("wall_clock_steps_forward"), 1, "{summary:?}");
    assert_eq!(count("wall_clock_steps_back"), 1, "{summary:?}");
}

/// A serial link whose next read panics once `trigger` is set: a bug in the
/// driver thread, injected.
struct PanickingLink {
    inner: Box<dyn RobotLink>,
    trigger: Arc<AtomicBool>,
}

impl RobotLink for PanickingLink {
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        // Once only: the driver's own shutdown while unwinding reads again.
        if self.trigger.swap(false, Ordering::SeqCst) {
            panic!("injected panic in the driver thread");
        }
        self.inner.read_timeout(buf, timeout)
    }
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.inner.write_all(bytes)
    }
    fn set_baud(&mut self, baud: u32) -> io::Result<()> {
        self.inner.set_baud(baud)
    }
    fn clear_input(&mut self) -> io::Result<()> {
        self.inner.clear_input()
    }
}

struct PanickingOpener {
    inner: Box<dyn LinkOpener>,
    trigger: Arc<AtomicBool>,
}

impl LinkOpener for PanickingOpener {
    fn open(&mut self, baud: u32) -> io::Result<Box<dyn RobotLink>> {
        let inner = self.inner.open(baud)?;
        Ok(Box::new(PanickingLink {
            inner,
            trigger: Arc::clone(&self.trigger),
        }))
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dead_driver_thread_ends_the_agent_and_takes_its_token_down() {
    let trigger = Arc::new(AtomicBool::new(false));
    let armed = Arc::clone(&trigger);
    let extras = RigExtras {
        wrap_link: Some(Box::new(move |inner| {
            Box::new(PanickingOpener {
                inner,
                trigger: armed,
            })
        })),
        ..RigExtras::default()
    };
    let mut rig = Rig::start_with("agent-dead-driver", |_| {}, |_| None, extras).await;
    let alive = Arc::new(std::sync::Mutex::new(Vec::new()));
    let seen = Arc::clone(&alive);
    let _tokens = rig
        .operator
        .liveliness()
        .declare_subscriber(rig.keys.alive("robot-agent").expect("key"))
        .history(true)
        .callback(move |sample| {
            if let Ok(mut v) = seen.lock() {
                v.push(sample.kind());
            }
        })
        .await
        .expect("liveliness subscriber");
    let token_is = |kind: zenoh::sample::SampleKind| {
        alive
            .lock()
            .map(|v| v.last() == Some(&kind))
            .unwrap_or(false)
    };
    let end = Instant::now() + Duration::from_secs(5);
    while !token_is(zenoh::sample::SampleKind::Put) && Instant::now() < end {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(token_is(zenoh::sample::SampleKind::Put), "no agent token");

    trigger.store(true, Ordering::SeqCst);
    let ended = rig
        .wait_agent_end(Duration::from_secs(10))
        .await
        .expect("the agent ends when its driver thread dies");
    assert!(
        matches!(ended, Err(AgentError::BaseDied(ref why)) if why.contains("injected panic")),
        "{ended:?}"
    );
    let end = Instant::now() + Duration::from_secs(5);
    while !token_is(zenoh::sample::SampleKind::Delete) && Instant::now() < end {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(
        token_is(zenoh::sample::SampleKind::Delete),
        "the agent's liveliness token outlived it"
    );
}
