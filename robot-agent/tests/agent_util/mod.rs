//! Helpers of the `agent_*` tests: the whole agent in-process against the
//! simulated Pioneer on a real pty (real ARCOS driver) and a real zenoh
//! session on loopback; a scripted perception server that computes the
//! target's range and bearing from the simulator's true pose.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]
#![allow(dead_code)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use robot_agent::agent::{
    run_agent_with, AgentConfig, AgentOptions, AgentSummary, SharedClock, SystemClock, WallStep,
};
use robot_agent::capture::StereoSource;
use robot_agent::pioneer::{LinkOpener, PioneerConfig, PioneerHandle, SerialOpener};
use sf_shared::config::ZenohSettings;
use sf_shared::keys::RobotKeys;
use sf_shared::se2::angle_between_rad;
use sf_shared::session::{free_loopback_port, open};
use sf_shared::unix_time_ns;
use sf_shared::wire::{
    self, Command, CommandAction, ControllerState, RangeMethod, RobotStatus, StageTimings,
    TargetEstimate, TrackState,
};
use sf_sim_pioneer::{PtySim, SimConfig, SimSnapshot};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// Where the scripted person stands at `t_s` seconds after the script starts
/// (world frame = the simulator's frame, robot starts at the origin facing +x).
pub type PersonPath = Arc<dyn Fn(f64) -> (f64, f64) + Send + Sync>;

/// The agent, the simulated robot and the zenoh sessions around them.
pub struct Rig {
    pub sim: PtySim,
    pub keys: RobotKeys,
    pub endpoint: String,
    pub operator: zenoh::Session,
    pub statuses: Arc<Mutex<Vec<RobotStatus>>>,
    /// The agent's injected wall clock, when the test steps it (the fake
    /// server stamps captures with it, as the agent's cameras would).
    pub wall: Option<WallStep>,
    stop_agent: Option<oneshot::Sender<()>>,
    agent: Option<JoinHandle<Result<AgentSummary, robot_agent::agent::AgentError>>>,
    _status_sub: zenoh::pubsub::Subscriber<()>,
}

/// The driver settings of the tests: short waits, brisk accelerations.
pub fn pioneer_config(sim: &PtySim) -> PioneerConfig {
    PioneerConfig {
        port: sim.slave_path().to_path_buf(),
        sync_timeout_ms: 500,
        config_timeout_ms: 500,
        reconnect_interval_ms: 200,
        link_timeout_ms: 1000,
        trans_accel_mm_per_s2: Some(800),
        trans_decel_mm_per_s2: Some(1500),
        rot_accel_deg_per_s2: Some(200),
        rot_decel_deg_per_s2: Some(300),
        ..PioneerConfig::default()
    }
}

impl Rig {
    /// Starts the simulator, the driver, and the agent (no cameras).
    pub async fn start(test: &str, tweak: impl FnOnce(&mut AgentConfig)) -> Rig {
        Self::start_with_source(test, tweak, |_| None).await
    }

    /// Starts with a camera source built from the final config.
    pub async fn start_with_source(
        test: &str,
        tweak: impl FnOnce(&mut AgentConfig),
        source: impl FnOnce(&AgentConfig) -> Option<Box<dyn StereoSource>>,
    ) -> Rig {
        Self::start_with(test, tweak, source, RigExtras::default()).await
    }

    /// Starts with a camera source and the extras (a steppable wall clock,
    /// a wrapped serial link).
    pub async fn start_with(
        test: &str,
        tweak: impl FnOnce(&mut AgentConfig),
        source: impl FnOnce(&AgentConfig) -> Option<Box<dyn StereoSource>>,
        extras: RigExtras,
    ) -> Rig {
        let sim = PtySim::spawn(SimConfig::default(), None).expect("pty simulator");
        let port = free_loopback_port().expect("free port");
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut cfg = AgentConfig {
            robot_id: test.to_string(),
            zenoh: ZenohSettings::listening(&endpoint),
            pioneer: pioneer_config(&sim),
            ..AgentConfig::default()
        };
        cfg.camera.source = robot_agent::capture::SourceKind::None;
        tweak(&mut cfg);
        let keys = RobotKeys::new(test).expect("robot id");
        let opener: Box<dyn LinkOpener> = Box::new(SerialOpener {
            path: sim.slave_path().to_path_buf(),
        });
        let opener = match extras.wrap_link {
            Some(wrap) => wrap(opener),
            None => opener,
        };
        let handle = PioneerHandle::spawn(opener, &cfg.pioneer).expect("driver thread");
        handle
            .wait_for_link(Duration::from_secs(15))
            .await
            .expect("driver connects to the simulated Pioneer");
        let session = open(&cfg.zenoh).await.expect("agent session");
        let source = source(&cfg);
        let (stop_tx, stop_rx) = oneshot::channel::<()>();
        let options = AgentOptions {
            clock: match extras.wall.clone() {
                Some(step) => Arc::new(step) as SharedClock,
                None => Arc::new(SystemClock),
            },
            ..AgentOptions::default()
        };
        let agent = tokio::spawn(run_agent_with(
            cfg,
            session,
            Box::new(handle),
            source,
            async {
                let _ = stop_rx.await;
            },
            options,
        ));
        let operator = open(&ZenohSettings::connecting(&endpoint))
            .await
            .expect("operator session");
        let statuses = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&statuses);
        let status_sub = operator
            .declare_subscriber(keys.status())
            .callback(move |sample| {
                if let Ok(status) = wire::decode::<RobotStatus>(&sample.payload().to_bytes()) {
                    if let Ok(mut v) = sink.lock() {
                        v.push(status);
                    }
                }
            })
            .await
            .expect("status subscriber");
        let rig = Rig {
            sim,
            keys,
            endpoint,
            operator,
            statuses,
            wall: extras.wall,
            stop_agent: Some(stop_tx),
            agent: Some(agent),
            _status_sub: status_sub,
        };
        assert!(
            rig.wait_status(Duration::from_secs(10), |s| s.link_up)
                .await
                .is_some(),
            "no RobotStatus with link_up from the agent"
        );
        rig
    }

    /// Sends an operator command (retrying the first until the agent's
    /// subscriber is matched is not needed: the session is connected and the
    /// agent subscribed before `start` returned a status).
    pub async fn command(&self, action: CommandAction) {
        let command = Command {
            robot_id: self.keys.robot_id().to_string(),
            operator: "test".into(),
            issued_ns: unix_time_ns(),
            action,
        };
        self.operator
            .put(self.keys.cmd(), wire::encode(&command))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("put command");
    }

    /// Puts `payload` on the command key as a generic tool does: no
    /// encoding, just the bytes (`zenoh put -k follow/<r>/cmd -v '{...}'`).
    pub async fn put_raw_command(&self, payload: &str) {
        self.operator
            .put(self.keys.cmd(), payload.to_string())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("put raw command");
    }

    /// The simulator's ground truth now.
    pub fn truth(&self) -> SimSnapshot {
        self.sim.handle().snapshot()
    }

    /// The newest status received.
    pub fn last_status(&self) -> Option<RobotStatus> {
        self.statuses.lock().ok().and_then(|v| v.last().cloned())
    }

    /// Waits for a status satisfying `done`.
    pub async fn wait_status(
        &self,
        limit: Duration,
        done: impl Fn(&RobotStatus) -> bool,
    ) -> Option<RobotStatus> {
        let end = Instant::now() + limit;
        let mut seen = 0;
        while Instant::now() < end {
            if let Ok(v) = self.statuses.lock() {
                if let Some(s) = v[seen.min(v.len())..].iter().find(|s| done(s)) {
                    return Some(s.clone());
                }
                seen = v.len();
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        None
    }

    /// Waits until the simulator satisfies `done`; returns the snapshot.
    pub async fn wait_truth(
        &self,
        limit: Duration,
        done: impl Fn(&SimSnapshot) -> bool,
    ) -> Option<SimSnapshot> {
        let end = Instant::now() + limit;
        while Instant::now() < end {
            let s = self.truth();
            if done(&s) {
                return Some(s);
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        None
    }

    /// Waits for the agent to end on its own (within `limit`) and returns
    /// how it ended.
    pub async fn wait_agent_end(
        &mut self,
        limit: Duration,
    ) -> Option<Result<AgentSummary, robot_agent::agent::AgentError>> {
        let agent = self.agent.as_mut()?;
        let ended = tokio::time::timeout(limit, agent).await.ok()?;
        self.agent = None;
        Some(ended.expect("agent task"))
    }

    /// The wall time the agent stamps with.
    pub fn wall_ns(&self) -> u64 {
        self.wall
            .as_ref()
            .map_or_else(unix_time_ns, WallStep::now_ns)
    }

    /// Stops the agent and returns its summary.
    pub async fn stop(mut self) -> AgentSummary {
        if let Some(tx) = self.stop_agent.take() {
            let _ = tx.send(());
        }
        let agent = self.agent.take().expect("agent task");
        tokio::time::timeout(Duration::from_secs(10), agent)
            .await
            .expect("agent stops within 10 s")
            .expect("agent task")
            .expect("agent ran")
    }
}

/// Wraps the driver's link opener (fault injection).
pub type LinkWrapper = Box<dyn FnOnce(Box<dyn LinkOpener>) -> Box<dyn LinkOpener>>;

/// What [`Rig::start_with`] adds to a plain rig.
#[derive(Default)]
pub struct RigExtras {
    /// Give the agent this steppable wall clock.
    pub wall: Option<WallStep>,
    /// Wraps the serial link opener of the driver (fault injection).
    pub wrap_link: Option<LinkWrapper>,
}

/// A scripted perception server: its own zenoh session with the server's
/// liveliness token, publishing a TargetEstimate every `period` for the
/// person at `path`, measured from the simulator's true pose at "capture"
/// and published `latency` later, as a real server would.
pub struct FakeServer {
    /// When the script's clock started (t = 0 of the person's path).
    pub started: Instant,
    session: Option<zenoh::Session>,
    publishing: Arc<AtomicBool>,
    task: Option<JoinHandle<()>>,
}

impl FakeServer {
    pub async fn start(rig: &Rig, path: PersonPath, latency: Duration) -> FakeServer {
        let session = open(&ZenohSettings::connecting(&rig.endpoint))
            .await
            .expect("server session");
        let token = session
            .liveliness()
            .declare_token(rig.keys.alive("perception-server").expect("key"))
            .await
            .expect("token");
        let publisher = session
            .declare_publisher(rig.keys.target())
            .await
            .expect("target publisher");
        let publishing = Arc::new(AtomicBool::new(true));
        let flag = Arc::clone(&publishing);
        let sim = rig.sim.handle().clone();
        let robot_id = rig.keys.robot_id().to_string();
        let wall = rig.wall.clone();
        let started = Instant::now();
        let task = tokio::spawn(async move {
            let _token = token;
            let start = started;
            let mut pending: std::collections::VecDeque<(Instant, TargetEstimate)> =
                Default::default();
            let mut sequence = 0;
            let mut tick = tokio::time::interval(Duration::from_millis(100));
            loop {
                tick.tick().await;
                let now = Instant::now();
                let truth = sim.snapshot().true_pose;
                let (px, py) = path(now.duration_since(start).as_secs_f64());
                let (x, y) = truth.inverse_transform_point(px, py);
                sequence += 1;
                pending.push_back((
                    now + latency,
                    TargetEstimate {
                        robot_id: robot_id.clone(),
                        run_id: 1,
                        frame_sequence: sequence,
                        capture_ns: wall.as_ref().map_or_else(unix_time_ns, WallStep::now_ns),
                        state: if x > 0.2 {
                            TrackState::Tracking
                        } else {
                            TrackState::Lost
                        },
                        range_m: x,
                        bearing_rad: (y / x).atan(),
                        sigma_range_m: 0.05,
                        sigma_bearing_rad: 0.01,
                        similarity: 0.9,
                        ambiguous: false,
                        range_method: RangeMethod::Centre,
                        timings: StageTimings::default(),
                    },
                ));
                while pending.front().is_some_and(|(due, _)| *due <= now) {
                    if let Some((_, e)) = pending.pop_front() {
                        if flag.load(Ordering::SeqCst) {
                            let _ = publisher.put(wire::encode(&e)).await;
                        }
                    }
                }
            }
        });
        FakeServer {
            started,
            session: Some(session),
            publishing,
            task: Some(task),
        }
    }

    /// Stops publishing estimates but stays alive (a stalled pipeline).
    pub fn pause(&self) {
        self.publishing.store(false, Ordering::SeqCst);
    }

    /// Resumes publishing.
    pub fn resume(&self) {
        self.publishing.store(true, Ordering::SeqCst);
    }

    /// The server process dies: its task ends and its session closes, so
    /// its liveliness token disappears.
    pub async fn kill(mut self) {
        if let Some(task) = self.task.take() {
            task.abort();
            let _ = task.await;
        }
        if let Some(session) = self.session.take() {
            let _ = session.close().await;
        }
    }
}

impl Drop for FakeServer {
    fn drop(&mut self) {
        if let Some(task) = self.task.take() {
            task.abort();
        }
    }
}

/// A person standing still at `(x, y)`.
pub fn standing(x: f64, y: f64) -> PersonPath {
    Arc::new(move |_| (x, y))
}

/// Speed of the simulated robot, m/s.
pub fn speed_m_per_s(s: &SimSnapshot) -> f64 {
    s.speed_mm_per_s.abs() / 1000.0
}

/// Distance and bearing from the simulated robot's true pose to `(x, y)`.
pub fn range_bearing_to(s: &SimSnapshot, x: f64, y: f64) -> (f64, f64) {
    let p = s.true_pose;
    let (dx, dy) = (x - p.x_m, y - p.y_m);
    (dx.hypot(dy), angle_between_rad(p.theta_rad, dy.atan2(dx)))
}

/// Starts following and waits until the robot drives faster than `speed`.
pub async fn follow_until_moving(rig: &Rig, speed: f64) {
    rig.command(CommandAction::StartFollowing).await;
    assert!(
        rig.wait_status(Duration::from_secs(10), |s| s.controller
            == ControllerState::Following)
            .await
            .is_some(),
        "the controller never reported Following"
    );
    assert!(
        rig.wait_truth(Duration::from_secs(15), |s| speed_m_per_s(s) > speed)
            .await
            .is_some(),
        "the robot never reached {speed} m/s; sim: {:?}",
        rig.truth()
    );
}
