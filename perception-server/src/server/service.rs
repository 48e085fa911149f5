//! The I/O shell of the server: zenoh in, the worker thread, zenoh out.
//!
//! ```text
//!  follow/*/stereo ──callback──► Inbox: FramePairer ─► newest pair per robot
//!  follow/*/cmd    ──callback──►        enrolment requests (bounded)
//!  follow/*/enroll ──queryable─►        (with a reply channel)
//!                                   │ Condvar
//!                                   ▼
//!                     worker thread "perception": Perception::process
//!                                   │
//!  follow/<r>/target  ◄── TargetEstimate per processed frame
//!  follow/<r>/telemetry/<node> ◄── counters, gauges (per-stage ms, skew)
//!  follow/<r>/alive/<node>      liveliness token per robot served
//!  follow/<r>/preview           annotated left image, image/jpeg, `preview_hz`
//!  follow/<r>/people            the left view's people per processed frame (JSON, people.rs)
//!
//!  follow/_servers/alive/<id>   this server's token (scale-out)
//!  follow/_servers/alive/*  ──FleetWatch task──► Ownership (which robots are ours)
//!  follow/_servers/serving/<id>/<r>  token per robot served (who serves what)
//! ```
//!
//! With scale-out, frames, commands and enrolment queries of robots owned
//! by another live server are ignored, and a robot that another server
//! takes over is released: its publishers and both tokens are undeclared,
//! so its agent sees the `alive` token go and then the new owner's.
//!
//! The inbox holds at most one complete pair per robot: a newer pair
//! replaces the waiting one (counted as superseded), so a slow network or a
//! slow CPU costs frames, never latency or memory. Robots are served in
//! turn: the one that has waited longest first. Every payload that does not decode is
//! counted under its robot and skipped; nothing from outside stops the
//! server. Inference and OpenCV are synchronous, so they run on their own
//! named thread; zenoh's callbacks only move data.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use opencv::prelude::*;
use sf_shared::fleet::FleetWatch;
use sf_shared::keys::{self, RobotKeys};
use sf_shared::log_limit::{self, LogLimiter};
use sf_shared::pairing::{FramePairer, PairerConfig};
use sf_shared::publish::{declare_server_alive, PreviewPublisher, StreamPublisher};
use sf_shared::wire::{
    self, Command, CommandAction, StereoFrame, StereoImages, TargetEstimate, Telemetry,
};
use zenoh::bytes::Encoding;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use super::admission::{Admission, Admit};
use super::config::ServerConfig;
use super::ownership::Ownership;
use super::people::ShownFrame;
use super::pipeline::{EnrolReply, PairStrategy, Perception, RobotState};
use crate::calib::{CalibError, StereoCalibration};
use crate::fastpath::{CropDetector, FastPathConfig, FastPathError};
use crate::pose::pipeline::{PoseError, PosePipeline};
use crate::preview::{self, PreviewScene};

/// Why the server could not start or stopped.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The zenoh session.
    #[error(transparent)]
    Session(#[from] sf_shared::session::SessionError),
    /// A zenoh declaration.
    #[error("zenoh: declaring {what}: {detail}")]
    Declare {
        /// What was declared.
        what: String,
        /// zenoh's message.
        detail: String,
    },
    /// The pose network did not load.
    #[error(transparent)]
    Pose(#[from] PoseError),
    /// The fast path could not be set up.
    #[error(transparent)]
    FastPath(#[from] FastPathError),
    /// The calibration file.
    #[error("calibration: {0}")]
    Calibration(#[from] CalibError),
    /// The worker thread.
    #[error("worker thread: {0}")]
    Worker(String),
}

fn declare_error(what: impl Into<String>, err: impl std::fmt::Display) -> ServiceError {
    ServiceError::Declare {
        what: what.into(),
        detail: err.to_string(),
    }
}

/// A live enrolment request.
#[derive(Debug)]
struct EnrolRequest {
    robot: String,
    person_index: Option<u32>,
    /// `(run_id, sequence)` of the people frame named
    /// (`EnrollTargetInFrame`); `None`: the newest one (`EnrollTarget`).
    frame: Option<(u64, u64)>,
    reply: Option<tokio::sync::oneshot::Sender<EnrolReply>>,
}

/// What the subscriptions hand the worker.
#[derive(Debug)]
struct InboxState {
    pairer: FramePairer,
    /// Per robot: the newest complete pair, when it arrived, and since when
    /// the robot has had a pair waiting (kept when a newer pair supersedes
    /// the waiting one, so robots are served in turn).
    newest: BTreeMap<String, (StereoFrame, Instant, Instant)>,
    enrolments: VecDeque<EnrolRequest>,
    /// Per-robot counters kept by the callbacks.
    counters: BTreeMap<String, BTreeMap<&'static str, u64>>,
    /// Payloads on keys that name no valid robot.
    unattributed: u64,
    max_robots: usize,
    /// The robots served (at most `max_robots`) and their last activity.
    admission: Admission,
    /// Robots evicted from `admission`, for the worker to drop.
    evicted: Vec<String>,
    /// Payloads of new robots refused for want of room.
    payloads_over_robot_limit: u64,
    /// Idle robots evicted.
    robots_evicted: u64,
    /// Which robots are ours; replaced by the fleet task.
    ownership: Ownership,
    /// Bumped at every change of `ownership`.
    ownership_version: u64,
}

impl InboxState {
    /// Notes activity of `robot`; false when there is no room for it.
    fn admit(&mut self, robot: &str) -> bool {
        match self.admission.admit(robot, sf_shared::monotonic_now()) {
            Admit::Known | Admit::New => true,
            Admit::Replacing(idle) => {
                self.forget(idle);
                true
            }
            Admit::Refused => {
                self.payloads_over_robot_limit += 1;
                false
            }
        }
    }

    /// Drops what the inbox holds of an evicted robot; the worker drops
    /// its publishers, tokens, tracker and image.
    fn forget(&mut self, robot: String) {
        self.counters.remove(&robot);
        self.newest.remove(&robot);
        self.robots_evicted += 1;
        self.evicted.push(robot);
    }

    /// Evicts the robots idle `[server] robot_idle_s` or longer.
    fn sweep_idle(&mut self) {
        for robot in self.admission.sweep(sf_shared::monotonic_now()) {
            self.forget(robot);
        }
    }

    /// Since when the longest-waiting pair has waited, if one waits.
    fn oldest_waiting(&self) -> Option<Instant> {
        self.newest.values().map(|(_, _, since)| *since).min()
    }

    fn count(&mut self, robot: &str, counter: &'static str) {
        if !self.admit(robot) {
            self.unattributed += 1;
            return;
        }
        *self
            .counters
            .entry(robot.to_string())
            .or_default()
            .entry(counter)
            .or_insert(0) += 1;
    }
}

#[derive(Debug)]
struct Inbox {
    state: Mutex<InboxState>,
    ready: Condvar,
    stop: AtomicBool,
    /// Origin of `progress_ms`.
    epoch: Instant,
    /// When the worker last finished a unit of work (ms since `epoch`):
    /// the watchdog's view of it.
    progress_ms: AtomicU64,
}

impl Inbox {
    fn mark_progress(&self) {
        let ms = u64::try_from(self.epoch.elapsed().as_millis()).unwrap_or(u64::MAX);
        self.progress_ms.store(ms, Ordering::Relaxed);
    }

    /// `Some(how long)` when frames have waited `stall` or longer and the
    /// worker has finished nothing for as long: it is stuck.
    fn stalled(&self, stall: Duration) -> Option<Duration> {
        let oldest = self.lock().oldest_waiting()?;
        let progress = self.epoch + Duration::from_millis(self.progress_ms.load(Ordering::Relaxed));
        let now = sf_shared::monotonic_now();
        let idle = now.saturating_duration_since(progress);
        (now.saturating_duration_since(oldest) >= stall && idle >= stall).then_some(idle)
    }

    fn lock(&self) -> MutexGuard<'_, InboxState> {
        // A panic elsewhere while holding the lock leaves plain data behind;
        // keep serving rather than propagate it.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn on_stereo(&self, sample: &Sample) {
        let key = sample.key_expr().as_str();
        let Some(robot) = keys::robot_of(key).map(str::to_string) else {
            self.lock().unattributed += 1;
            return;
        };
        let mut state = self.lock();
        if !state.ownership.owns(&robot) {
            // Another live server's robot.
            return;
        }
        let bytes = sample.payload().to_bytes();
        state.count(&robot, "payloads_received");
        if !state.admission.contains(&robot) {
            // No room: refused and counted.
            return;
        }
        let frame = match wire::decode::<StereoFrame>(&bytes) {
            Ok(frame) => frame,
            Err(err) => {
                tracing::debug!(robot, "corrupt stereo payload: {err}");
                state.count(&robot, "payloads_corrupt");
                return;
            }
        };
        if frame.robot_id != robot {
            state.count(&robot, "frames_wrong_robot_id");
            return;
        }
        if !state.newest.contains_key(&robot) && state.newest.len() >= state.max_robots {
            state.count(&robot, "frames_over_robot_limit");
            return;
        }
        let Some(pair) = state.pairer.accept(frame) else {
            return;
        };
        let now = sf_shared::monotonic_now();
        let waiting_since = state.newest.get(&robot).map(|(_, _, since)| *since);
        if waiting_since.is_some() {
            state.count(&robot, "frames_superseded");
        }
        let waiting_since = waiting_since.unwrap_or(now);
        state
            .newest
            .insert(robot.clone(), (pair, now, waiting_since));
        drop(state);
        self.ready.notify_one();
    }

    fn on_command(&self, sample: &Sample) {
        let Some(robot) = keys::robot_of(sample.key_expr().as_str()).map(str::to_string) else {
            return;
        };
        let bytes = sample.payload().to_bytes();
        let mut state = self.lock();
        if !state.ownership.owns(&robot) {
            return;
        }
        let decoded = wire::decode::<Command>(&bytes).map(|command| {
            let enrolment = match command.action {
                CommandAction::EnrollTarget { person_index } => Some((person_index, None)),
                CommandAction::EnrollTargetInFrame {
                    person_index,
                    run_id,
                    frame_sequence,
                } => Some((person_index, Some((run_id, frame_sequence)))),
                _ => None,
            };
            (command.robot_id, enrolment)
        });
        match decoded {
            Ok((robot_id, Some((person_index, frame)))) if robot_id == robot => {
                state.count(&robot, "enrol_commands");
                if !state.admission.contains(&robot) {
                    return;
                }
                push_enrolment(
                    &mut state,
                    EnrolRequest {
                        robot,
                        person_index,
                        frame,
                        reply: None,
                    },
                );
                drop(state);
                self.ready.notify_one();
            }
            Ok(_) => {}
            Err(err) => {
                tracing::debug!(robot, "corrupt command payload: {err}");
                state.count(&robot, "commands_corrupt");
            }
        }
    }
}

/// Warnings that frames or commands from outside can trigger, rate-limited
/// (`suppressed` counts the lines held back; the counters count them all).
static ENROL_FAILED_LOG: LogLimiter = LogLimiter::new(log_limit::DEFAULT_INTERVAL);
static ESTIMATE_UNPUBLISHED_LOG: LogLimiter = LogLimiter::new(log_limit::DEFAULT_INTERVAL);

/// Enrolment requests waiting; more than this and the oldest is refused.
const MAX_PENDING_ENROLMENTS: usize = 8;

fn push_enrolment(state: &mut InboxState, request: EnrolRequest) {
    if state.enrolments.len() >= MAX_PENDING_ENROLMENTS {
        if let Some(old) = state.enrolments.pop_front() {
            if let Some(reply) = old.reply {
                let _ = reply.send(refused(&old.robot, "too many enrolment requests waiting"));
            }
        }
    }
    state.enrolments.push_back(request);
}

fn refused(robot: &str, why: &str) -> EnrolReply {
    EnrolReply {
        ok: false,
        robot: robot.to_string(),
        frame_sequence: None,
        person_index: None,
        bbox: None,
        saved_to: None,
        error: Some(why.to_string()),
    }
}

enum Work {
    Frame(String, Box<StereoFrame>, Instant),
    Enrol(EnrolRequest),
    Idle,
}

/// A robot's state and its zenoh handles; dropping it undeclares them.
struct ServedRobot {
    state: RobotState,
    target: StreamPublisher<TargetEstimate>,
    telemetry: StreamPublisher<Telemetry>,
    preview: Option<PreviewPublisher>,
    /// `follow/<r>/people` (JSON, docs/operator.md).
    people: Publisher<'static>,
    /// When people were last detected for a robot without a template.
    people_detected_at: Option<Instant>,
    _alive: LivelinessToken,
    _serving: Option<LivelinessToken>,
    processed_since_tick: u64,
    /// Draw + encode time of the last preview, ms.
    last_preview_ms: Option<f64>,
}

impl std::fmt::Debug for ServedRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServedRobot")
            .field("robot", &self.state.robot_id)
            .finish()
    }
}

struct Worker {
    session: Session,
    /// For the few async-only declarations (the preview publisher); the
    /// worker is a plain thread, outside the runtime.
    runtime: tokio::runtime::Handle,
    config: ServerConfig,
    server_id: String,
    perception: Perception,
    inbox: Arc<Inbox>,
    robots: BTreeMap<String, ServedRobot>,
    /// The `ownership_version` last acted on.
    ownership_seen: Option<u64>,
    /// A fault to inject (tests only, [`TEST_FAULT_ENV`]).
    fault: Option<TestFault>,
}

/// The environment variable that makes the worker fail on its first frame,
/// for the tests of the server's fate (`panic` or `stall`); never set it in
/// a deployment.
pub const TEST_FAULT_ENV: &str = "SF_PERCEPTION_TEST_FAULT";

/// What [`TEST_FAULT_ENV`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TestFault {
    /// The worker thread panics.
    Panic,
    /// The worker thread sleeps (as if stuck in inference).
    Stall,
}

impl TestFault {
    fn from_env() -> Option<Self> {
        match std::env::var(TEST_FAULT_ENV).ok()?.as_str() {
            "panic" => Some(TestFault::Panic),
            "stall" => Some(TestFault::Stall),
            _ => None,
        }
    }

    fn inject(self) {
        tracing::error!("{TEST_FAULT_ENV}: injecting a worker {self:?}");
        match self {
            TestFault::Panic => panic!("{TEST_FAULT_ENV}=panic"),
            TestFault::Stall => loop {
                std::thread::sleep(Duration::from_secs(3600));
            },
        }
    }
}

impl Worker {
    /// Drops the robots the inbox evicted: publishers, tokens, tracker, image.
    fn drop_evicted(&mut self) {
        let gone = std::mem::take(&mut self.inbox.lock().evicted);
        for robot in gone {
            if self.robots.remove(&robot).is_some() {
                tracing::debug!(robot, "evicted an idle robot");
            }
        }
    }

    fn serve_robot(&mut self, robot_id: &str) -> Result<(), ServiceError> {
        if !self.robots.contains_key(robot_id) {
            self.drop_evicted();
            // Only admitted robots, so never more than `max_robots`.
            if !self.inbox.lock().admission.contains(robot_id) {
                return Err(declare_error(
                    format!("robot {robot_id}"),
                    "not admitted: the server serves its `max_robots` already",
                ));
            }
            let keys = RobotKeys::new(robot_id).map_err(|e| declare_error("robot keys", e))?;
            let node = &self.config.server.node_name;
            // Bincode on the stream's key and its JSON view on the mirror key
            // (docs/taps.md), so generic zenoh taps can read the estimates.
            let target =
                StreamPublisher::<TargetEstimate>::declare_blocking(&self.session, &keys.target())
                    .map_err(|e| declare_error(keys.target(), e))?;
            let telemetry_key = keys
                .telemetry(node)
                .map_err(|e| declare_error("telemetry key", e))?;
            let telemetry =
                StreamPublisher::<Telemetry>::declare_blocking(&self.session, &telemetry_key)
                    .map_err(|e| declare_error(telemetry_key, e))?;
            let alive_key = keys
                .alive(node)
                .map_err(|e| declare_error("alive key", e))?;
            let alive = self
                .session
                .liveliness()
                .declare_token(alive_key.clone())
                .wait()
                .map_err(|e| declare_error(alive_key, e))?;
            let serving = if self.config.server.scale_out {
                let key = keys::serving(&self.server_id, &keys)
                    .map_err(|e| declare_error("serving key", e))?;
                Some(
                    self.session
                        .liveliness()
                        .declare_token(key.clone())
                        .wait()
                        .map_err(|e| declare_error(key, e))?,
                )
            } else {
                None
            };
            let preview = if self.config.server.preview_hz > 0.0 {
                let interval = Duration::from_secs_f64(1.0 / self.config.server.preview_hz);
                Some(
                    self.runtime
                        .block_on(PreviewPublisher::declare(&self.session, &keys, interval))
                        .map_err(|e| declare_error(keys.preview(), e))?,
                )
            } else {
                None
            };
            let people = self
                .session
                .declare_publisher(keys.people())
                .encoding(Encoding::APPLICATION_JSON)
                .priority(Priority::DataLow)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(|e| declare_error(keys.people(), e))?;
            let state = RobotState::new(
                robot_id,
                self.config.template_path(robot_id),
                &self.config.track,
            );
            tracing::info!(
                robot = robot_id,
                template = state.template.is_some(),
                "serving robot"
            );
            self.robots.insert(
                robot_id.to_string(),
                ServedRobot {
                    state,
                    target,
                    telemetry,
                    preview,
                    people,
                    people_detected_at: None,
                    _alive: alive,
                    _serving: serving,
                    processed_since_tick: 0,
                    last_preview_ms: None,
                },
            );
        }
        Ok(())
    }

    fn next_work(&self, deadline: Instant) -> Work {
        let mut state = self.inbox.lock();
        loop {
            if self.inbox.stop.load(Ordering::Relaxed)
                || self.ownership_seen != Some(state.ownership_version)
            {
                return Work::Idle;
            }
            if let Some(request) = state.enrolments.pop_front() {
                return Work::Enrol(request);
            }
            let longest_waiting = state
                .newest
                .iter()
                .min_by_key(|(_, (_, _, since))| *since)
                .map(|(robot, _)| robot.clone());
            if let Some(robot) = longest_waiting {
                if let Some((frame, received, _)) = state.newest.remove(&robot) {
                    return Work::Frame(robot, Box::new(frame), received);
                }
            }
            let now = sf_shared::monotonic_now();
            if now >= deadline {
                return Work::Idle;
            }
            state = match self.inbox.ready.wait_timeout(state, deadline - now) {
                Ok((guard, _)) => guard,
                Err(poisoned) => poisoned.into_inner().0,
            };
        }
    }

    /// Acts on a change of ownership: releases the robots now another
    /// server's, serves the configured robots now ours (robots known only
    /// by their frames are served from their next frame).
    fn reconcile(&mut self) {
        let (ownership, version) = {
            let mut state = self.inbox.lock();
            if self.ownership_seen == Some(state.ownership_version) {
                return;
            }
            let ownership = state.ownership.clone();
            // Frames already waiting for robots that are no longer ours.
            state.newest.retain(|robot, _| ownership.owns(robot));
            (ownership, state.ownership_version)
        };
        self.ownership_seen = Some(version);
        let handover = ownership.handover(
            self.robots.keys().map(String::as_str),
            self.config.server.robots.iter().map(String::as_str),
        );
        for robot in handover.release {
            self.robots.remove(&robot);
            tracing::info!(
                robot,
                owner = ownership.owner_of(&robot).unwrap_or("?"),
                "released robot: another server owns it now"
            );
        }
        for robot in handover.take {
            if let Err(err) = self.serve_robot(&robot) {
                tracing::error!(robot, "{err}");
            }
        }
    }

    fn owns(&self, robot: &str) -> bool {
        self.inbox.lock().ownership.owns(robot)
    }

    fn run(mut self) {
        let period = Duration::from_secs_f64(self.config.server.telemetry_period_s);
        let mut next_tick = sf_shared::monotonic_now() + period;
        while !self.inbox.stop.load(Ordering::Relaxed) {
            self.inbox.mark_progress();
            self.reconcile();
            self.drop_evicted();
            match self.next_work(next_tick) {
                Work::Frame(robot, frame, received) => self.process(&robot, &frame, received),
                Work::Enrol(request) => self.enrol(request),
                Work::Idle => {}
            }
            if sf_shared::monotonic_now() >= next_tick {
                self.inbox.lock().sweep_idle();
                self.drop_evicted();
                self.publish_telemetry(period);
                next_tick = sf_shared::monotonic_now() + period;
            }
        }
    }

    fn process(&mut self, robot_id: &str, frame: &StereoFrame, received: Instant) {
        if !self.owns(robot_id) {
            return;
        }
        if let Err(err) = self.serve_robot(robot_id) {
            tracing::error!(robot = robot_id, "{err}");
            return;
        }
        if let Some(fault) = self.fault {
            fault.inject();
        }
        let Some(served) = self.robots.get_mut(robot_id) else {
            return;
        };
        match self.perception.process(&mut served.state, frame, received) {
            Ok(estimate) => {
                served.state.count("frames_processed");
                served.processed_since_tick += 1;
                if let Err(err) = served.target.put_blocking(&estimate) {
                    if let Some(suppressed) = ESTIMATE_UNPUBLISHED_LOG.allow() {
                        tracing::warn!(
                            robot = robot_id,
                            suppressed,
                            "publishing the estimate: {err}"
                        );
                    }
                    served.state.count("estimates_unpublished");
                }
                publish_people(&mut self.perception, served, frame);
                // Drawn only when one is due: off the preview interval it
                // costs one clock read.
                if let Some(publisher) = served.preview.as_mut() {
                    if publisher.due(sf_shared::monotonic_now()) {
                        let start = sf_shared::monotonic_now();
                        let jpeg = served.state.last_left.as_ref().map(|(sequence, image)| {
                            preview::render_jpeg(
                                image,
                                &self.perception.layout().pairs,
                                &PreviewScene {
                                    robot_id,
                                    frame_sequence: *sequence,
                                    people: &served.state.last_people,
                                    target: served.state.last_target,
                                    estimate: &estimate,
                                },
                            )
                        });
                        match jpeg {
                            Some(Ok(jpeg)) => {
                                served.last_preview_ms = Some(start.elapsed().as_secs_f64() * 1e3);
                                match self.runtime.block_on(publisher.offer(jpeg)) {
                                    Ok(true) => served.state.count("previews_published"),
                                    Ok(false) => {}
                                    Err(err) => {
                                        tracing::debug!(robot = robot_id, "preview: {err}");
                                        served.state.count("previews_unpublished");
                                    }
                                }
                            }
                            Some(Err(err)) => {
                                tracing::debug!(robot = robot_id, "preview: {err}");
                                served.state.count("previews_failed");
                            }
                            None => {}
                        }
                    }
                }
            }
            Err(err) => {
                tracing::debug!(robot = robot_id, "frame skipped: {err}");
                served.state.count(err.counter());
            }
        }
    }

    fn enrol(&mut self, request: EnrolRequest) {
        if !self.owns(&request.robot) {
            // Taken over while the request waited: the new owner answers a retry.
            if let Some(channel) = request.reply {
                let _ = channel.send(refused(&request.robot, "served by another server now"));
            }
            return;
        }
        let reply = match self.serve_robot(&request.robot) {
            Err(err) => refused(&request.robot, &err.to_string()),
            Ok(()) => match self.robots.get_mut(&request.robot) {
                // Enrol from a frame whose people were published (the named
                // one, else the newest), so the index means the person the
                // console numbered.
                Some(served) => {
                    let now_unix_ns = sf_shared::unix_time_ns();
                    match request.frame {
                        Some((run_id, sequence)) => self.perception.enrol_in_frame(
                            &mut served.state,
                            run_id,
                            sequence,
                            request.person_index,
                            now_unix_ns,
                        ),
                        None => self.perception.enrol_latest_shown(
                            &mut served.state,
                            request.person_index,
                            now_unix_ns,
                        ),
                    }
                }
                None => refused(&request.robot, "robot not served"),
            },
        };
        if reply.ok {
            tracing::info!(robot = request.robot, person = ?reply.person_index, "enrolled");
        } else if let Some(suppressed) = ENROL_FAILED_LOG.allow() {
            // Anyone who may publish a command can ask for enrolments.
            tracing::warn!(
                robot = request.robot,
                suppressed,
                "enrolment failed: {:?}",
                reply.error
            );
        }
        if let Some(channel) = request.reply {
            let _ = channel.send(reply);
        }
    }

    fn publish_telemetry(&mut self, period: Duration) {
        let inbox_counters = {
            let state = self.inbox.lock();
            let mut counters = state.counters.clone();
            // Robots another server owns now report there.
            counters.retain(|robot, _| state.ownership.owns(robot));
            let stats = state.pairer.stats();
            let limits = [
                ("payloads_over_robot_limit", state.payloads_over_robot_limit),
                ("robots_evicted", state.robots_evicted),
            ];
            drop(state);
            // The pairer's counters are global; report them with every robot.
            for counters in counters.values_mut() {
                counters.insert("pairer_dropped_messages", stats.dropped_messages());
                counters.extend(limits);
            }
            counters
        };
        for robot in inbox_counters.keys() {
            if let Err(err) = self.serve_robot(robot) {
                tracing::error!(robot, "{err}");
            }
        }
        let node = self.config.server.node_name.clone();
        for (robot_id, served) in &mut self.robots {
            let state = &served.state;
            let mut counters: BTreeMap<String, u64> = state.counters.clone();
            if let Some(inbox) = inbox_counters.get(robot_id) {
                for (name, value) in inbox {
                    counters.insert((*name).to_string(), *value);
                }
            }
            let t = &state.last_timings;
            let mut gauges: BTreeMap<String, f64> = [
                ("jpeg_decode_ms", t.jpeg_decode_ms),
                ("preprocess_ms", t.preprocess_ms),
                ("inference_ms", t.inference_ms),
                ("pose_decode_ms", t.pose_decode_ms),
                ("identify_ms", t.identify_ms),
                ("fusion_ms", t.fusion_ms),
                ("tracking_ms", t.tracking_ms),
                ("total_ms", t.total_ms),
            ]
            .into_iter()
            .map(|(k, v)| (k.to_string(), f64::from(v)))
            .collect();
            gauges.insert("skew_last_ms".into(), state.skew.last_ms);
            gauges.insert("skew_mean_abs_ms".into(), state.skew.mean_abs_ms());
            gauges.insert("skew_max_abs_ms".into(), state.skew.max_abs_ms);
            gauges.insert(
                "processed_hz".into(),
                served.processed_since_tick as f64 / period.as_secs_f64(),
            );
            gauges.insert(
                "template_enrolled".into(),
                f64::from(u8::from(state.template.is_some())),
            );
            if let Some(estimate) = &state.last_estimate {
                gauges.insert("range_m".into(), estimate.range_m);
                gauges.insert("bearing_rad".into(), estimate.bearing_rad);
            }
            if let Some(ms) = served.last_preview_ms {
                gauges.insert("preview_ms".into(), ms);
            }
            served.processed_since_tick = 0;
            let telemetry = Telemetry {
                node: node.clone(),
                robot_id: robot_id.clone(),
                stamp_ns: sf_shared::unix_time_ns(),
                counters,
                gauges,
            };
            if let Err(err) = served.telemetry.put_blocking(&telemetry) {
                tracing::debug!(robot = robot_id, "publishing telemetry: {err}");
            }
        }
    }
}

/// Without a template the server runs no network on its frames; people are
/// then detected on the left view at most this often, for the console.
const NO_TEMPLATE_PEOPLE_PERIOD: Duration = Duration::from_millis(500);

/// Publishes the people of the robot's last processed frame
/// (`follow/<r>/people`): its left view's detections with their similarity
/// to the template, or, without a template, a left-view detection of its own
/// (rate-limited) so an operator can pick whom to enrol.
fn publish_people(perception: &mut Perception, served: &mut ServedRobot, shown: &StereoFrame) {
    let state = &served.state;
    let Some((sequence, image)) = state.last_left.as_ref() else {
        return;
    };
    let detected;
    let people: &[crate::pose::Person] = match state.template.as_ref() {
        Some(_) => &state.last_people,
        None => {
            let now = sf_shared::monotonic_now();
            if served
                .people_detected_at
                .is_some_and(|at| now.duration_since(at) < NO_TEMPLATE_PEOPLE_PERIOD)
            {
                return;
            }
            served.people_detected_at = Some(now);
            match perception.pose_mut().detect(image) {
                Ok(detection) => {
                    detected = detection.people;
                    &detected
                }
                Err(err) => {
                    tracing::debug!(robot = state.robot_id, "people detection: {err}");
                    served.state.count("people_detect_failed");
                    return;
                }
            }
        }
    };
    let similarities: Vec<Option<f64>> = match state.template.as_ref() {
        Some(template) if !people.is_empty() => {
            super::pipeline::identify_view(template, image, people.to_vec())
                .decision
                .similarities
        }
        _ => vec![None; people.len()],
    };
    let capture_ns = state.last_estimate.as_ref().map_or(0, |e| e.capture_ns);
    let frame = super::people::people_frame(&super::people::PeopleScene {
        robot_id: &state.robot_id,
        run_id: shown.run_id,
        frame_sequence: *sequence,
        capture_ns,
        image_size_px: [
            u32::try_from(image.cols()).unwrap_or(0),
            u32::try_from(image.rows()).unwrap_or(0),
        ],
        people,
        similarities: &similarities,
        target: state.last_target,
        limbs: &perception.layout().pairs,
        template: state.template.as_ref(),
    });
    // The left JPEG as it came (the decoded view is 20-odd times larger).
    let held = match &shown.images {
        StereoImages::Pair { left_jpeg, .. } if shown.sequence == *sequence => Some(ShownFrame {
            run_id: shown.run_id,
            sequence: *sequence,
            left_jpeg: left_jpeg.clone(),
        }),
        _ => None,
    };
    match served.people.put(sf_shared::people::encode(&frame)).wait() {
        Ok(()) => {
            if let Some(held) = held {
                served.state.shown.push(held);
            }
            served.state.count("people_published");
        }
        Err(err) => {
            tracing::debug!(robot = served.state.robot_id, "people: {err}");
            served.state.count("people_unpublished");
        }
    }
}

/// Loads what the worker needs: the network, and the rig or calibration.
/// The per-pair pipeline a server with `config` runs (pose network,
/// rig or calibration, fast path); `replay` builds the same one.
pub fn perception(config: &ServerConfig) -> Result<Perception, ServiceError> {
    let pose = PosePipeline::new(&config.pose)?;
    let (rig, rectification) = match &config.server.calibration {
        Some(path) => {
            let rectification = StereoCalibration::load(path)?.rectification()?;
            (rectification.rig, Some(rectification))
        }
        None => (config.rig.pinhole(), None),
    };
    let perception = Perception::new(
        pose,
        rig,
        rectification,
        config.fusion.clone(),
        config.ident.clone(),
    );
    if !config.server.fast_path {
        return Ok(perception);
    }
    // Crops: the right view on its band, and (`tracking_crops`) both on
    // tracking crops while the target is tracked (docs/performance.md).
    let crop = FastPathConfig {
        min_range_m: config.fusion.min_range_m,
        max_range_m: config.fusion.max_range_m,
        ..FastPathConfig::default()
    };
    let crops = CropDetector::new(&config.pose, crop)?;
    let strategy = PairStrategy {
        track_crops: config.server.tracking_crops,
        ..PairStrategy::default()
    };
    Ok(perception.with_crops(crops, strategy))
}

/// Runs the server until `shutdown` completes. Must be called inside a
/// multi-threaded tokio runtime (zenoh's requirement).
pub async fn serve(
    config: ServerConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), ServiceError> {
    let session = sf_shared::session::open(&config.zenoh).await?;
    let server_id = config.server_id();
    // Declared before the network loads, so the other servers' tokens have
    // arrived by the time the first frame is taken.
    let (_server_token, fleet) = if config.server.scale_out {
        let token = declare_server_alive(&session, &server_id)
            .await
            .map_err(|e| declare_error("server token", e))?;
        let watch = FleetWatch::declare(&session)
            .await
            .map_err(|e| declare_error("server liveliness subscriber", e))?;
        tracing::info!(
            server = server_id,
            "scale-out: sharing robots with the live servers"
        );
        (Some(token), Some(watch))
    } else {
        (None, None)
    };
    let ownership = if config.server.scale_out {
        Ownership::Shared {
            me: server_id.clone(),
            live: fleet.as_ref().map(|w| w.live().clone()).unwrap_or_default(),
        }
    } else {
        Ownership::All
    };
    let inbox = Arc::new(Inbox {
        state: Mutex::new(InboxState {
            pairer: FramePairer::new(PairerConfig {
                max_robots: config.server.max_robots,
                ..PairerConfig::default()
            }),
            newest: BTreeMap::new(),
            enrolments: VecDeque::new(),
            counters: BTreeMap::new(),
            unattributed: 0,
            max_robots: config.server.max_robots,
            admission: Admission::new(
                config.server.max_robots,
                Duration::from_secs_f64(config.server.robot_idle_s),
                config.server.robots.iter().cloned(),
                sf_shared::monotonic_now(),
            ),
            evicted: Vec::new(),
            payloads_over_robot_limit: 0,
            robots_evicted: 0,
            ownership,
            ownership_version: 0,
        }),
        ready: Condvar::new(),
        stop: AtomicBool::new(false),
        epoch: sf_shared::monotonic_now(),
        progress_ms: AtomicU64::new(0),
    });

    // The network loads on the worker thread (it owns it); wait for the
    // verdict before subscribing, so a missing model fails the start.
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel::<Result<(), ServiceError>>();
    let worker_config = config.clone();
    let worker_session = session.clone();
    let worker_inbox = inbox.clone();
    let worker_runtime = tokio::runtime::Handle::current();
    let worker_id = server_id.clone();
    // Completes when the worker thread ends, by return or by panic.
    let (finished_tx, finished_rx) = tokio::sync::oneshot::channel::<()>();
    let worker = std::thread::Builder::new()
        .name("perception".into())
        .spawn(move || {
            let _finished = Finished(Some(finished_tx));
            let perception = match perception(&worker_config) {
                Ok(p) => p,
                Err(err) => {
                    let _ = ready_tx.send(Err(err));
                    return;
                }
            };
            let _ = ready_tx.send(Ok(()));
            Worker {
                session: worker_session,
                runtime: worker_runtime,
                config: worker_config,
                server_id: worker_id,
                perception,
                inbox: worker_inbox,
                robots: BTreeMap::new(),
                ownership_seen: None,
                fault: TestFault::from_env(),
            }
            .run();
        })
        .map_err(|e| ServiceError::Worker(e.to_string()))?;
    match ready_rx.await {
        Ok(Ok(())) => {}
        Ok(Err(err)) => return Err(err),
        Err(_) => return Err(ServiceError::Worker("exited while loading".into())),
    }

    // The live set, from liveliness events to the inbox (and the worker).
    let fleet_task = fleet.map(|mut watch| {
        let fleet_inbox = inbox.clone();
        let me = server_id.clone();
        tokio::spawn(async move {
            while let Some(live) = watch.changed().await {
                tracing::info!(servers = ?live.ids(), "live servers changed");
                let mut state = fleet_inbox.lock();
                state.ownership = Ownership::Shared {
                    me: me.clone(),
                    live: live.clone(),
                };
                state.ownership_version += 1;
                drop(state);
                fleet_inbox.ready.notify_all();
            }
        })
    });

    let stereo_inbox = inbox.clone();
    let _stereo = session
        .declare_subscriber(keys::all_stereo())
        .callback(move |sample| stereo_inbox.on_stereo(&sample))
        .await
        .map_err(|e| declare_error(keys::all_stereo(), e))?;
    let cmd_inbox = inbox.clone();
    let _commands = session
        .declare_subscriber(keys::all_cmd())
        .callback(move |sample| cmd_inbox.on_command(&sample))
        .await
        .map_err(|e| declare_error(keys::all_cmd(), e))?;
    let queryable = session
        .declare_queryable(keys::all_enroll())
        .await
        .map_err(|e| declare_error(keys::all_enroll(), e))?;
    tracing::info!("serving {} and {}", keys::all_stereo(), keys::all_enroll());

    let query_inbox = inbox.clone();
    let queries = async move {
        while let Ok(query) = queryable.recv_async().await {
            let key = query.key_expr().clone();
            let Some(robot) = keys::robot_of(key.as_str()).map(str::to_string) else {
                let _ = query
                    .reply_err("query one robot: follow/<robot>/enroll[?person=N]")
                    .await;
                continue;
            };
            if !query_inbox.lock().ownership.owns(&robot) {
                // Another server's robot: it answers; this one stays silent.
                continue;
            }
            if !query_inbox.lock().admit(&robot) {
                let _ = query
                    .reply_err("the server serves its `max_robots` already")
                    .await;
                continue;
            }
            let person_index = query
                .parameters()
                .get("person")
                .and_then(|p| p.parse::<u32>().ok());
            let (tx, rx) = tokio::sync::oneshot::channel();
            {
                let mut state = query_inbox.lock();
                push_enrolment(
                    &mut state,
                    EnrolRequest {
                        robot: robot.clone(),
                        person_index,
                        frame: None,
                        reply: Some(tx),
                    },
                );
            }
            query_inbox.ready.notify_one();
            tokio::spawn(async move {
                let reply = tokio::time::timeout(Duration::from_secs(30), rx)
                    .await
                    .ok()
                    .and_then(Result::ok)
                    .unwrap_or_else(|| refused(&robot, "the worker did not answer in 30 s"));
                let json = serde_json::to_string(&reply).unwrap_or_else(|_| "{}".into());
                let _ = query
                    .reply(key, json)
                    .encoding(Encoding::APPLICATION_JSON)
                    .await;
            });
        }
    };
    let stall = Duration::from_secs_f64(config.server.worker_stall_s);
    let watchdog_inbox = inbox.clone();
    let watchdog = async move {
        let mut tick = tokio::time::interval(Duration::from_millis(250));
        loop {
            tick.tick().await;
            if let Some(idle) = watchdog_inbox.stalled(stall) {
                return idle;
            }
        }
    };
    // A dead or stuck worker ends the server with an error: its tokens go
    // with the session, scale-out moves its robots, and systemd restarts
    // it (docs/deploy.md).
    let fate = tokio::select! {
        () = shutdown => Fate::Shutdown,
        () = queries => Fate::Shutdown,
        _ = finished_rx => Fate::WorkerEnded,
        idle = watchdog => Fate::Stuck(idle),
    };
    if let Some(task) = fleet_task {
        task.abort();
    }
    inbox.stop.store(true, Ordering::Relaxed);
    inbox.ready.notify_all();
    let result = match fate {
        Fate::Stuck(idle) => {
            // Never joined: the thread may not come back.
            tracing::error!("worker stuck: no pair finished for {idle:?} while frames waited");
            Err(ServiceError::Worker(format!(
                "stuck: no pair finished for {:.1} s while frames waited (worker_stall_s {})",
                idle.as_secs_f64(),
                config.server.worker_stall_s
            )))
        }
        Fate::Shutdown | Fate::WorkerEnded => {
            match tokio::task::spawn_blocking(move || worker.join()).await {
                Ok(Ok(())) if fate == Fate::Shutdown => Ok(()),
                Ok(Ok(())) => Err(ServiceError::Worker("ended".into())),
                Ok(Err(panic)) => Err(ServiceError::Worker(format!(
                    "panicked: {}",
                    panic_message(panic.as_ref())
                ))),
                Err(err) => Err(ServiceError::Worker(format!("joining: {err}"))),
            }
        }
    };
    drop(_server_token);
    if tokio::time::timeout(Duration::from_secs(5), session.close())
        .await
        .is_err()
    {
        tracing::warn!("closing the zenoh session took over 5 s");
    }
    result
}

/// How [`serve`] ended.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fate {
    Shutdown,
    WorkerEnded,
    Stuck(Duration),
}

/// Completes the worker's `finished` channel when dropped: on return and
/// while a panic unwinds.
struct Finished(Option<tokio::sync::oneshot::Sender<()>>);

impl Drop for Finished {
    fn drop(&mut self) {
        if let Some(tx) = self.0.take() {
            let _ = tx.send(());
        }
    }
}

fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown payload".into())
}
