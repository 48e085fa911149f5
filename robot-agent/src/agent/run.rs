//! The agent's control loop.

use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::time::Duration;

use sf_shared::log_limit::{LogLimiter, DEFAULT_INTERVAL};
use sf_shared::publish::{declare_alive, PublishError, StreamPublisher};
use sf_shared::tap::{decode_command, CommandForm};
use sf_shared::wire::{
    self, Command, CommandAction, ControllerState, RobotStatus, TargetEstimate, Telemetry, Twist2D,
};
use zenoh::handlers::RingChannel;
use zenoh::sample::{Sample, SampleKind};

use super::base::MobileBase;
use super::config::{AgentConfig, NODE_NAME};
use crate::capture::stream::{FrameSink, Streamer, ZenohFrameSink};
use crate::capture::{CaptureStats, StereoSource};
use crate::clock::{
    control_tick, next_tick, ControlTime, SharedClock, SystemClock, WallOffset, WallStepSeen,
};
use crate::control::controller::{CommandOutcome, ControlOutput, ControllerStats};
use crate::control::FollowController;

/// Why the agent could not start (it never fails once running).
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] sf_shared::config::ConfigError),
    /// A key, publisher or token could not be declared.
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// A subscriber could not be declared.
    #[error("subscribing to {key}: {detail}")]
    Subscribe {
        /// The key expression.
        key: String,
        /// zenoh's message.
        detail: String,
    },
    /// The capture thread could not start.
    #[error("starting capture: {0}")]
    Capture(String),
    /// The base's driver died while running (its thread panicked): the
    /// agent stops, its liveliness token goes, and the process should exit
    /// non-zero so that its supervisor restarts it.
    #[error("the mobile base failed: {0}")]
    BaseDied(String),
}

/// What the agent did, returned when it stops.
#[derive(Debug, Clone, Default)]
pub struct AgentSummary {
    /// Controller counters.
    pub controller: ControllerStats,
    /// Capture counters (when a camera source ran).
    pub capture: Option<CaptureStats>,
    /// Counters of the loop itself.
    pub counters: BTreeMap<String, u64>,
    /// The controller state at the end.
    pub final_state: Option<ControllerState>,
}

/// Wraps the camera frames' sink (fault injection in simulation).
pub type SinkWrapper = Box<dyn FnOnce(Box<dyn FrameSink>) -> Box<dyn FrameSink> + Send>;

/// Told the capture time of each estimate once the controller has taken it.
pub type EstimateHook = Box<dyn FnMut(u64) + Send>;

/// How the agent runs beyond its configuration; the default is the robot's
/// (wall clock, nothing hooked in).
pub struct AgentOptions {
    /// Where `now` comes from.
    pub clock: SharedClock,
    /// Called after each control tick that took estimates, with the newest
    /// capture time among them: a lock-step simulation releases its next
    /// frame (and resumes its clock) here, so the estimate has acted on the
    /// controller before virtual time moves on. The control ticks are then
    /// re-phased to start one period after this point, so they fall at the
    /// same virtual times on every run.
    pub on_estimate_applied: Option<EstimateHook>,
    /// Follow as soon as the perception server answers with a template
    /// loaded (a StartFollowing applied in-process, as if an operator sent it).
    pub follow_when_answered: bool,
    /// Wraps the sink the camera frames go to.
    pub frame_sink: Option<SinkWrapper>,
    /// Publish frames with zenoh's blocking congestion control instead of
    /// dropping them when the link is busy (lock-step: every frame counts).
    pub lossless_frames: bool,
    /// Stop once a finite camera source has ended (a simulated scenario's
    /// last frame); otherwise only `shutdown` stops the agent.
    pub stop_when_capture_ends: bool,
}

impl Default for AgentOptions {
    fn default() -> Self {
        Self {
            clock: std::sync::Arc::new(SystemClock),
            on_estimate_applied: None,
            follow_when_answered: false,
            frame_sink: None,
            lossless_frames: false,
            stop_when_capture_ends: false,
        }
    }
}

impl std::fmt::Debug for AgentOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AgentOptions")
            .field("clock", &self.clock)
            .field("on_estimate_applied", &self.on_estimate_applied.is_some())
            .field("follow_when_answered", &self.follow_when_answered)
            .field("frame_sink", &self.frame_sink.is_some())
            .field("lossless_frames", &self.lossless_frames)
            .field("stop_when_capture_ends", &self.stop_when_capture_ends)
            .finish()
    }
}

fn subscribe_error(key: &str) -> impl Fn(zenoh::Error) -> AgentError + '_ {
    move |e| AgentError::Subscribe {
        key: key.to_string(),
        detail: e.to_string(),
    }
}

/// Counts by name, for telemetry.
#[derive(Debug, Default)]
struct Counters(BTreeMap<String, u64>);

impl Counters {
    fn bump(&mut self, name: &str) {
        *self.0.entry(name.to_string()).or_insert(0) += 1;
    }
}

/// Process CPU time (user + system), ns; the agent reports its own load.
fn process_cpu_ns() -> Option<u64> {
    use nix::sys::resource::{getrusage, UsageWho};
    let usage = getrusage(UsageWho::RUSAGE_SELF).ok()?;
    let ns = |tv: nix::sys::time::TimeVal| {
        u64::try_from(tv.tv_sec()).unwrap_or(0) * 1_000_000_000
            + u64::try_from(tv.tv_usec()).unwrap_or(0) * 1_000
    };
    Some(ns(usage.user_time()) + ns(usage.system_time()))
}

struct Loop<'a> {
    cfg: &'a AgentConfig,
    robot_id: String,
    controller: FollowController,
    base: Box<dyn MobileBase>,
    counters: Counters,
    servers_alive: BTreeSet<String>,
    base_link_up: Option<bool>,
    last_sample: u64,
    last_output: Option<ControlOutput>,
    clock: SharedClock,
    /// Wall time over control time, to bring capture stamps into control time.
    wall_offset: WallOffset,
    /// Why the base's driver died, once it did.
    base_death: Option<String>,
    follow_when_answered: bool,
}

// Warnings anyone who may publish can trigger: one line per 5 s each, with
// the count held back (`suppressed`); the counters count every one.
static COMMAND_UNDECODABLE_LOG: LogLimiter = LogLimiter::new(DEFAULT_INTERVAL);
static COMMAND_FOREIGN_LOG: LogLimiter = LogLimiter::new(DEFAULT_INTERVAL);
static COMMAND_STALE_LOG: LogLimiter = LogLimiter::new(DEFAULT_INTERVAL);
static COMMAND_REFUSED_LOG: LogLimiter = LogLimiter::new(DEFAULT_INTERVAL);
static ESTIMATE_UNDECODABLE_LOG: LogLimiter = LogLimiter::new(DEFAULT_INTERVAL);

impl Loop<'_> {
    fn on_command_sample(&mut self, sample: &Sample) {
        // Our tools send the bincode envelope; generic ones (`zenoh put`) JSON.
        let encoding = sample.encoding().to_string();
        let command: Command = match decode_command(&sample.payload().to_bytes(), &encoding) {
            Ok((command, form)) => {
                if form == CommandForm::Json {
                    self.counters.bump("commands_json");
                }
                command
            }
            Err(err) => {
                self.counters.bump("commands_undecodable");
                if let Some(suppressed) = COMMAND_UNDECODABLE_LOG.allow() {
                    tracing::warn!(
                        suppressed,
                        "ignoring a payload on {}: {err}",
                        sample.key_expr()
                    );
                }
                return;
            }
        };
        if command.robot_id != self.robot_id {
            self.counters.bump("commands_foreign");
            if let Some(suppressed) = COMMAND_FOREIGN_LOG.allow() {
                tracing::warn!(
                    suppressed,
                    "ignoring a command for robot {:?} (this is {:?})",
                    command.robot_id,
                    self.robot_id
                );
            }
            return;
        }
        let wall_ns = self.clock.command_wall_ns();
        if let Err(why) = command_fresh(
            &command.action,
            command.issued_ns,
            wall_ns,
            self.cfg.agent.max_command_age_s,
        ) {
            self.counters.bump("commands_stale");
            if let Some(suppressed) = COMMAND_STALE_LOG.allow() {
                tracing::warn!(
                    suppressed,
                    "{:?} from {:?}: refused: {why}",
                    command.action,
                    command.operator
                );
            }
            return;
        }
        self.apply_command_at(&command.action, &command.operator, Some(command.issued_ns));
    }

    fn apply_command(&mut self, action: &CommandAction, operator: &str) -> bool {
        self.apply_command_at(action, operator, None)
    }

    fn apply_command_at(
        &mut self,
        action: &CommandAction,
        operator: &str,
        issued_ns: Option<u64>,
    ) -> bool {
        let now = self.clock.control_ns();
        let outcome = self.controller.on_command_at(action, issued_ns, now);
        let applied = outcome == CommandOutcome::Applied;
        match &outcome {
            CommandOutcome::Applied => {
                self.counters.bump("commands_applied");
                tracing::info!("{action:?} from {operator:?}: applied");
            }
            CommandOutcome::Refused(why) => {
                self.counters.bump("commands_refused");
                if let Some(suppressed) = COMMAND_REFUSED_LOG.allow() {
                    tracing::warn!(suppressed, "{action:?} from {operator:?}: refused: {why}");
                }
            }
            CommandOutcome::NotForController => {}
        }
        match (action, outcome) {
            (CommandAction::EStop, _) => {
                // At once, not at the next tick.
                self.base.set_velocity(Twist2D::default());
                if self.cfg.agent.manage_motors {
                    self.base.enable_motors(false);
                }
            }
            (CommandAction::StopFollowing, _) => self.base.set_velocity(Twist2D::default()),
            (CommandAction::StartFollowing, CommandOutcome::Applied)
                if self.cfg.agent.manage_motors =>
            {
                self.base.enable_motors(true);
            }
            _ => {}
        }
        applied
    }

    fn on_liveliness_sample(&mut self, sample: &Sample) {
        let key = sample.key_expr().to_string();
        let was_alive = !self.servers_alive.is_empty();
        match sample.kind() {
            SampleKind::Put => {
                self.servers_alive.insert(key.clone());
            }
            SampleKind::Delete => {
                self.servers_alive.remove(&key);
            }
        }
        let alive = !self.servers_alive.is_empty();
        self.controller.on_server_liveliness(alive);
        if was_alive && !alive {
            self.counters.bump("server_losses");
            tracing::warn!("perception server gone ({key}): stopping");
            // At once: the controller would also say so at the next tick.
            self.base.set_velocity(Twist2D::default());
        } else if !was_alive && alive {
            tracing::info!("perception server up ({key})");
        }
    }

    /// Hands one estimate to the controller; its capture time when it was
    /// one of ours (taken or refused).
    fn on_target_sample(&mut self, sample: &Sample, now: u64) -> Option<u64> {
        self.counters.bump("estimates_received");
        let estimate: TargetEstimate = match wire::decode(&sample.payload().to_bytes()) {
            Ok(e) => e,
            Err(err) => {
                self.counters.bump("estimates_undecodable");
                if let Some(suppressed) = ESTIMATE_UNDECODABLE_LOG.allow() {
                    tracing::warn!(
                        suppressed,
                        "ignoring a payload on {}: {err}",
                        sample.key_expr()
                    );
                }
                return None;
            }
        };
        if estimate.robot_id != self.robot_id {
            self.counters.bump("estimates_foreign");
            return None;
        }
        if self.follow_when_answered && estimate.state != sf_shared::wire::TrackState::NoTemplate {
            // Before the estimate, so the first answer is already followed.
            if self.apply_command(
                &CommandAction::StartFollowing,
                "agent: follow when answered",
            ) {
                self.follow_when_answered = false;
            }
        }
        let capture_ns = estimate.capture_ns;
        // The capture stamp is wall time (our own, echoed by the server):
        // into control time through the measured offset.
        let Some(capture_control_ns) = self.wall_offset.to_control(capture_ns) else {
            return Some(capture_ns);
        };
        let estimate = TargetEstimate {
            capture_ns: capture_control_ns,
            ..estimate
        };
        if let Err(err) = self.controller.on_estimate(estimate, now) {
            tracing::debug!("estimate refused: {err}");
        }
        Some(capture_ns)
    }

    fn service_base(&mut self) {
        let report = self.base.report();
        if let Some(why) = report.dead {
            self.controller.on_link_lost();
            self.base_death.get_or_insert(why);
            return;
        }
        match (self.base_link_up, report.link_up) {
            (Some(true), false) => {
                self.counters.bump("link_losses");
                tracing::warn!(
                    "serial link to the robot lost ({}); the driver keeps reconnecting, motion held",
                    report.last_error.as_deref().unwrap_or("no detail")
                );
                self.controller.on_link_lost();
            }
            (None, false) => self.controller.on_link_lost(),
            (Some(false) | None, true) => tracing::info!("serial link to the robot up"),
            _ => {}
        }
        self.base_link_up = Some(report.link_up);
        if report.link_up && report.sample_count != self.last_sample {
            self.last_sample = report.sample_count;
            if let Some(feedback) = report.feedback {
                self.controller.on_feedback(&feedback);
            }
        }
    }

    /// Measures the wall clock against control time; a step back stops the
    /// controller until fresh measurements arrive.
    fn watch_wall_clock(&mut self, now: u64) {
        match self.wall_offset.observe(self.clock.wall_ns(), now) {
            WallStepSeen::None => {}
            WallStepSeen::Forward(ns) => {
                self.counters.bump("wall_clock_steps_forward");
                tracing::warn!("the wall clock stepped forward by {:.3} s", ns as f64 / 1e9);
            }
            WallStepSeen::Back(ns) => {
                self.counters.bump("wall_clock_steps_back");
                tracing::warn!(
                    "the wall clock stepped back by {:.3} s: stopping until fresh measurements",
                    ns as f64 / 1e9
                );
                self.controller.on_clock_backwards(now);
            }
        }
    }

    fn tick(&mut self, now: u64) -> ControlOutput {
        self.service_base();
        let out = self.controller.step(now);
        if self.last_output.map(|o| (o.state, o.reason)) != Some((out.state, out.reason)) {
            tracing::info!("controller: {:?} {:?}", out.state, out.reason);
        }
        self.base.set_velocity(out.command);
        self.last_output = Some(out);
        out
    }
}

/// Wall time between paused ticks (a lock-step clock standing still): how
/// soon an estimate that arrives during the pause takes effect, and so lets
/// the clock run on.
const PAUSED_TICK: Duration = Duration::from_millis(10);

/// Runs the agent until `shutdown` resolves: capture (when `source` is
/// given), follow control on `base`, status and telemetry, all over
/// `session`. The robot is stopped and the motors turned off on exit.
pub async fn run_agent(
    cfg: AgentConfig,
    session: zenoh::Session,
    base: Box<dyn MobileBase>,
    source: Option<Box<dyn StereoSource>>,
    shutdown: impl Future<Output = ()>,
) -> Result<AgentSummary, AgentError> {
    run_agent_with(
        cfg,
        session,
        base,
        source,
        shutdown,
        AgentOptions::default(),
    )
    .await
}

/// [`run_agent`] with [`AgentOptions`] (simulation: virtual clock,
/// lock-step hook, fault injection).
pub async fn run_agent_with(
    cfg: AgentConfig,
    session: zenoh::Session,
    base: Box<dyn MobileBase>,
    source: Option<Box<dyn StereoSource>>,
    shutdown: impl Future<Output = ()>,
    options: AgentOptions,
) -> Result<AgentSummary, AgentError> {
    let AgentOptions {
        clock,
        mut on_estimate_applied,
        follow_when_answered,
        frame_sink,
        lossless_frames,
        stop_when_capture_ends,
    } = options;
    let keys = cfg.keys()?;
    let server_key = cfg.server_liveliness_key()?;
    let _token = declare_alive(&session, &keys, NODE_NAME).await?;

    let streamer = match source {
        Some(source) => {
            let sink: Box<dyn FrameSink> = Box::new(
                ZenohFrameSink::declare_with(
                    &session,
                    &keys,
                    if lossless_frames {
                        zenoh::qos::CongestionControl::Block
                    } else {
                        zenoh::qos::CongestionControl::Drop
                    },
                )
                .map_err(|e| AgentError::Capture(e.to_string()))?,
            );
            let sink = match frame_sink {
                Some(wrap) => wrap(sink),
                None => sink,
            };
            let streamer = Streamer::spawn_with_clock(
                &cfg.robot_id,
                cfg.camera.clone(),
                source,
                sink,
                std::sync::Arc::clone(&clock),
            )
            .map_err(|e| AgentError::Capture(e.to_string()))?;
            tracing::info!("capturing from {}", streamer.description());
            Some(streamer)
        }
        None => None,
    };

    let target_key = keys.target();
    let targets = session
        .declare_subscriber(target_key.clone())
        .with(RingChannel::new(16))
        .await
        .map_err(subscribe_error(&target_key))?;
    let cmd_key = keys.cmd();
    let commands = session
        .declare_subscriber(cmd_key.clone())
        .await
        .map_err(subscribe_error(&cmd_key))?;
    let servers = session
        .liveliness()
        .declare_subscriber(server_key.clone())
        .history(true)
        .await
        .map_err(subscribe_error(&server_key))?;
    let mut status_pub = StreamPublisher::<RobotStatus>::declare(&session, &keys.status()).await?;
    let mut telemetry_pub = StreamPublisher::<Telemetry>::declare(
        &session,
        &keys.telemetry(NODE_NAME).map_err(PublishError::from)?,
    )
    .await?;

    let mut state = Loop {
        cfg: &cfg,
        robot_id: cfg.robot_id.clone(),
        controller: FollowController::new(cfg.follow.clone()),
        base,
        counters: Counters::default(),
        servers_alive: BTreeSet::new(),
        base_link_up: None,
        last_sample: u64::MAX,
        last_output: None,
        clock,
        wall_offset: WallOffset::default(),
        base_death: None,
        follow_when_answered,
    };

    let control_period = Duration::from_secs_f64(1.0 / cfg.agent.control_rate_hz);
    let status_period = Duration::from_secs_f64(1.0 / cfg.agent.status_rate_hz);
    let telemetry_period = Duration::from_secs_f64(cfg.agent.telemetry_period_s);
    // The tick's period is control time: on a simulation's clock that runs
    // faster than the wall, the tick runs faster too, and pauses do not
    // shift its phase (`control_tick`). Status and telemetry are due in
    // control time as well. While a lock-step clock stands still, a paused
    // tick every PAUSED_TICK takes in the estimate that lets it run again.
    let tick_clock = state.clock.clone();
    let paused_tick = PAUSED_TICK.min(control_period);
    let mut tick_due = state.clock.now();
    let mut next_status = state.clock.now();
    let mut next_telemetry = state.clock.now() + telemetry_period;
    // CPU use is per second of the machine's time, whatever the clock.
    let mut cpu_mark = (sf_shared::monotonic_now(), process_cpu_ns());
    tracing::info!(
        "robot-agent {} up: watching {server_key} for the perception server",
        cfg.robot_id
    );

    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            sample = commands.recv_async() => match sample {
                Ok(sample) => state.on_command_sample(&sample),
                Err(_) => break, // session closed
            },
            sample = servers.recv_async() => {
                if let Ok(sample) = sample {
                    state.on_liveliness_sample(&sample);
                }
            },
            () = control_tick(&*tick_clock, tick_due, paused_tick) => {
                let now = state.clock.control_ns();
                // A paused tick (the clock stands still) leaves the schedule.
                if ControlTime::from_ns(now) >= tick_due {
                    tick_due = next_tick(tick_due, ControlTime::from_ns(now), control_period);
                }
                state.watch_wall_clock(now);
                let mut answered: Option<u64> = None;
                while let Ok(Some(sample)) = targets.try_recv() {
                    if let Some(capture_ns) = state.on_target_sample(&sample, now) {
                        answered = answered.max(Some(capture_ns));
                    }
                }
                let out = state.tick(now);
                if let Some(why) = &state.base_death {
                    tracing::error!("{why}: the agent stops");
                    break;
                }
                if let (Some(capture_ns), Some(hook)) = (answered, on_estimate_applied.as_mut()) {
                    hook(capture_ns);
                    // The next tick one period after the estimate took effect.
                    tick_due = ControlTime::from_ns(now) + control_period;
                }
                if stop_when_capture_ends && streamer.as_ref().is_some_and(Streamer::is_finished) {
                    tracing::info!("the camera source has ended: stopping");
                    break;
                }
                let due = state.clock.now();
                if due >= next_status {
                    next_status = due + status_period;
                    let stamp_ns = state.clock.wall_ns();
                    let mut status = state.base.robot_status(&state.robot_id, out.state, stamp_ns);
                    status.stop_reason = out.reason;
                    status.run_id = sf_shared::wire::process_run_id();
                    if let Err(err) = status_pub.put(&status).await {
                        state.counters.bump("status_put_errors");
                        tracing::debug!("{err}");
                    }
                }
                if due >= next_telemetry {
                    next_telemetry = due + telemetry_period;
                    let cpu_now = (sf_shared::monotonic_now(), process_cpu_ns());
                    let cpu_percent = match (cpu_mark.1, cpu_now.1) {
                        (Some(a), Some(b)) => {
                            let elapsed = cpu_now.0.duration_since(cpu_mark.0).as_nanos() as f64;
                            (elapsed > 0.0).then(|| 100.0 * b.saturating_sub(a) as f64 / elapsed)
                        }
                        _ => None,
                    };
                    cpu_mark = cpu_now;
                    let telemetry = telemetry_message(
                        &state,
                        &out,
                        streamer.as_ref().map(|s| s.stats()),
                        cpu_percent,
                    );
                    if let Err(err) = telemetry_pub.put(&telemetry).await {
                        tracing::debug!("{err}");
                    }
                }
            }
        }
    }

    // Stop the robot before anything else goes away.
    state.base.set_velocity(Twist2D::default());
    if cfg.agent.manage_motors {
        state.base.enable_motors(false);
    }
    let capture = streamer.map(|s| {
        let stats = s.stats();
        s.stop();
        stats
    });
    if let Some(why) = state.base_death {
        return Err(AgentError::BaseDied(why));
    }
    Ok(AgentSummary {
        controller: state.controller.stats(),
        capture,
        counters: state.counters.0,
        final_state: state.last_output.map(|o| o.state),
    })
}

fn telemetry_message(
    state: &Loop<'_>,
    out: &ControlOutput,
    capture: Option<CaptureStats>,
    cpu_percent: Option<f64>,
) -> Telemetry {
    let mut counters = state.counters.0.clone();
    let c = state.controller.stats();
    counters.insert("estimates_accepted".into(), c.estimates_accepted);
    counters.insert("estimates_rejected".into(), c.estimates_rejected);
    counters.insert("safety_stops".into(), c.safety_stops);
    counters.insert("contacts_unconfirmed".into(), c.contacts_unconfirmed);
    counters.insert("control_steps".into(), c.steps);
    let mut gauges = BTreeMap::new();
    gauges.insert("command_linear_m_per_s".into(), out.command.linear_m_per_s);
    gauges.insert(
        "command_angular_rad_per_s".into(),
        out.command.angular_rad_per_s,
    );
    gauges.insert("speed_cap_m_per_s".into(), out.speed_cap_m_per_s);
    if let Some(t) = out.target {
        gauges.insert("target_range_m".into(), t.range_m);
        gauges.insert("target_bearing_rad".into(), t.bearing_rad);
        gauges.insert("estimate_latency_ms".into(), t.latency_s * 1e3);
    }
    if let Some(cpu) = cpu_percent {
        gauges.insert("cpu_percent".into(), cpu);
    }
    if let Some(s) = capture {
        counters.insert("capture_pairs".into(), s.pairs);
        counters.insert("capture_published".into(), s.published);
        counters.insert("capture_dropped".into(), s.dropped);
        counters.insert(
            "capture_skipped_no_subscriber".into(),
            s.skipped_no_subscriber,
        );
        counters.insert("capture_grab_errors".into(), s.grab_errors);
        gauges.insert("capture_skew_max_ms".into(), s.max_abs_skew_ns as f64 / 1e6);
        gauges.insert("capture_skew_mean_ms".into(), s.mean_abs_skew_ns() / 1e6);
        gauges.insert("capture_encode_ms".into(), s.last_encode_ns as f64 / 1e6);
        gauges.insert("capture_jpeg_kib".into(), s.last_jpeg_bytes as f64 / 1024.0);
    }
    Telemetry {
        node: NODE_NAME.into(),
        robot_id: state.robot_id.clone(),
        stamp_ns: state.clock.wall_ns(),
        counters,
        gauges,
    }
}

/// Whether a command issued at `issued_ns` (the operator's wall clock) may
/// act at `wall_ns` (ours): within `max_age_s` either way. Stopping is never
/// stale: EStop and StopFollowing always pass.
pub fn command_fresh(
    action: &CommandAction,
    issued_ns: u64,
    wall_ns: u64,
    max_age_s: f64,
) -> Result<(), String> {
    if matches!(action, CommandAction::EStop | CommandAction::StopFollowing) {
        return Ok(());
    }
    let limit_ns = (max_age_s * 1e9) as u64;
    let off_ns = issued_ns.abs_diff(wall_ns);
    if off_ns <= limit_ns {
        return Ok(());
    }
    Err(format!(
        "issued {:.1} s {} this robot's clock (limit {max_age_s} s)",
        off_ns as f64 / 1e9,
        if issued_ns < wall_ns {
            "before"
        } else {
            "after"
        }
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 1_700_000_000_000_000_000;

    #[test]
    fn only_recent_commands_act_but_stopping_always_does() {
        let s = 1_000_000_000;
        assert!(command_fresh(&CommandAction::StartFollowing, NOW - 2 * s, NOW, 10.0).is_ok());
        assert!(command_fresh(&CommandAction::StartFollowing, NOW - 11 * s, NOW, 10.0).is_err());
        assert!(command_fresh(&CommandAction::ClearEStop, NOW + 11 * s, NOW, 10.0).is_err());
        assert!(command_fresh(&CommandAction::ClearEStop, 1, NOW, 10.0).is_err());
        assert!(command_fresh(&CommandAction::EStop, 1, NOW, 10.0).is_ok());
        assert!(command_fresh(&CommandAction::StopFollowing, 1, NOW, 10.0).is_ok());
    }
}
