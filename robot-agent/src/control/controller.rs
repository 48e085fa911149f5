//! The follow controller: a state machine over operator intent and safety
//! conditions, and the two PID loops that turn a target into a velocity.
//!
//! ```text
//!            StartFollowing                 (any state) EStop
//!   Idle ───────────────────► engaged ────────────────────────► EStopped
//!    ▲   ◄─────────────────── │   │                               │
//!    │      StopFollowing     │   │                               │ ClearEStop
//!    └────────────────────────┼───┼───────────────────────────────┘
//!                             ▼   ▼
//!   engaged is shown as one of, checked in this order each tick:
//!     SafetyStop(LinkLost)        serial link to the base is down      zero at once
//!     SafetyStop(SipSilence)      no SIP for max_sip_silence_s         zero at once
//!     SafetyStop(EstopHardware)   the robot's e-stop button was pressed zero at once;
//!                                 latched until the next StartFollowing
//!     SafetyStop(Stall|Bumper)    on two SIPs in a row; latched until  zero at once
//!                                 the next StartFollowing
//!     SafetyStop(ClockBackwards)  time went back in an input; until a  zero at once
//!                                 measurement captured after it
//!     SafetyStop(ServerLost)      perception server's token gone       zero at once
//!     SafetyStop(NoFreshEstimate) no estimate for estimate_timeout_s   zero (after the ramp)
//!     SafetyStop(MeasurementTooOld) estimates arrive, but only coasting zero at once
//!                                 ones since max_measurement_age_s
//!     Searching                   the tracker reports the target lost  decelerate, optional turn
//!     Following                   PID on range and bearing
//! ```
//!
//! The speed limit ramps down with the age of the newest estimate (full
//! until `estimate_slowdown_after_s`, zero at `estimate_timeout_s`), so the
//! robot is already slowing when the perception results falter and is
//! commanded to zero by the time they count as stale. That cap, and the
//! configured maxima, are applied last, after the acceleration limits: they
//! are never exceeded. A coasting estimate (the tracker's prediction, not a
//! measurement) may steer but never raises the forward speed.
//!
//! All times are control time (monotonic, see `agent::clock`): the agent
//! converts the wall-clock capture stamps of estimates before handing them
//! over. Sequence numbers are ordered per run id (the capturing agent
//! process's); a new run id starts a new order. An operator e-stop is
//! cleared only by a ClearEStop issued after it ([`FollowController::on_command_at`]).

use serde::Serialize;
use sf_shared::wire::{
    CommandAction, ControllerState, Pose2D, RangeMethod, TargetEstimate, TrackState, Twist2D,
};

use super::config::FollowConfig;
use super::limits::slew;
use super::odometry::PoseHistory;
use super::pid::Pid;
use super::pursuit::{EstimateFlags, Pursuit, PursuitOutput, PursuitParams};
use super::target_motion::MotionTuning;

const NS_PER_S: f64 = 1e9;
/// Odometry kept for latency compensation.
const HISTORY_SPAN_NS: u64 = 5_000_000_000;
/// Longest extrapolation of the newest odometry sample to "now".
const MAX_EXTRAPOLATION_S: f64 = 0.3;
/// Longest step the loops integrate over (a stalled caller must not produce one huge step).
const MAX_STEP_S: f64 = 0.25;
/// Leave turn-in-place once |bearing| falls below this fraction of the threshold.
const TURN_IN_PLACE_EXIT: f64 = 0.7;
/// Estimates stamped further than this in the future are refused (clock trouble).
const MAX_FUTURE_CAPTURE_NS: u64 = 500_000_000;

/// What the base reports: odometry and safety flags, stamped on arrival.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BaseFeedback {
    /// When the status arrived, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Odometry pose.
    pub pose: Pose2D,
    /// Measured velocity.
    pub velocity: Twist2D,
    /// Left wheels stalled.
    pub stall_left: bool,
    /// Right wheels stalled.
    pub stall_right: bool,
    /// Bumper bits (front in the low byte, rear in the high byte), 0 = none pressed.
    pub bumpers: u16,
    /// Motors enabled on the microcontroller.
    pub motors_enabled: bool,
    /// The robot's own e-stop is pressed.
    pub hardware_estop: bool,
    /// Battery voltage, volts.
    pub battery_v: f64,
}

/// Why the controller is not following: the wire's enum, so the status
/// carries exactly what the controller distinguishes.
pub use sf_shared::wire::StopReason;

/// Why an estimate was not used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateRejected {
    /// Range or bearing is not a finite, positive measurement.
    #[error("estimate {sequence}: range {range_m} m / bearing {bearing_rad} rad is not a usable measurement")]
    Invalid {
        /// Frame sequence.
        sequence: u64,
        /// Range.
        range_m: f64,
        /// Bearing.
        bearing_rad: f64,
    },
    /// Captured too long ago to act on.
    #[error("estimate {sequence}: frame captured {latency_s:.3} s ago, limit {limit_s} s")]
    TooOld {
        /// Frame sequence.
        sequence: u64,
        /// Capture-to-now delay.
        latency_s: f64,
        /// The configured limit.
        limit_s: f64,
    },
    /// Capture time ahead of this clock.
    #[error("estimate {sequence}: capture time {ahead_s:.3} s in the future (clock skew?)")]
    FromTheFuture {
        /// Frame sequence.
        sequence: u64,
        /// How far ahead.
        ahead_s: f64,
    },
    /// Older than an estimate already used.
    #[error("estimate {sequence}: older than frame {newest} already used")]
    OutOfOrder {
        /// Frame sequence.
        sequence: u64,
        /// The newest sequence used.
        newest: u64,
    },
    /// A later frame of the same run captured before the one already used:
    /// the clock went back.
    #[error("estimate {sequence}: captured {behind_s:.3} s before frame {newest}, which it follows (clock stepped back?)")]
    TimeWentBack {
        /// Frame sequence.
        sequence: u64,
        /// The newest sequence used.
        newest: u64,
        /// How far back.
        behind_s: f64,
    },
    /// From an agent run that a newer run replaced (an old process's last frames).
    #[error("estimate {sequence}: from run {run_id:#x}, which a newer run replaced")]
    RetiredRun {
        /// Frame sequence.
        sequence: u64,
        /// Its run id.
        run_id: u64,
    },
}

/// Run ids remembered as replaced, so an old process's stragglers cannot
/// take the order back.
const RETIRED_RUNS_KEPT: usize = 4;

/// What an operator command did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CommandOutcome {
    /// Applied.
    Applied,
    /// Refused, with the reason for the log.
    Refused(&'static str),
    /// Not a controller command (for example target enrolment).
    NotForController,
}

/// The target as the controller acts on it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TargetView {
    /// Distance now, metres.
    pub range_m: f64,
    /// Bearing now, radians, positive left.
    pub bearing_rad: f64,
    /// Range at capture time, metres (before compensation).
    pub measured_range_m: f64,
    /// Bearing at capture time, radians.
    pub measured_bearing_rad: f64,
    /// Capture to now, seconds.
    pub latency_s: f64,
    /// Whether odometry covered the capture time.
    pub compensated: bool,
    /// Whether the person's own motion was predicted over the latency.
    pub predicted: bool,
}

/// The result of one control tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ControlOutput {
    /// Velocity to command.
    pub command: Twist2D,
    /// Controller state to report.
    pub state: ControllerState,
    /// Why it is stopped, where it is.
    pub reason: Option<StopReason>,
    /// The target it acted on, while following.
    pub target: Option<TargetView>,
    /// Speed limit in force this tick (ramps down with estimate age), m/s.
    pub speed_cap_m_per_s: f64,
}

/// Counters for telemetry.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ControllerStats {
    /// Estimates used.
    pub estimates_accepted: u64,
    /// Estimates refused (any reason).
    pub estimates_rejected: u64,
    /// Control ticks.
    pub steps: u64,
    /// Safety stops entered (transitions into SafetyStop).
    pub safety_stops: u64,
    /// Stall or bump reports that ended before [`CONTACT_CONFIRM_SAMPLES`]
    /// statuses in a row, so they stopped nothing (corrupted SIPs, or a
    /// touch shorter than a SIP period).
    pub contacts_unconfirmed: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Engagement {
    Idle,
    Engaged,
    EStopped,
}

/// The person's position in the odometry frame and its filtered velocity.
#[derive(Debug, Clone, Copy)]
struct TargetTrack {
    capture_ns: u64,
    x_m: f64,
    y_m: f64,
    vx_m_per_s: f64,
    vy_m_per_s: f64,
    samples: u32,
}

/// Fastest plausible walking speed; faster apparent motion is clamped.
const MAX_TARGET_SPEED_M_PER_S: f64 = 2.5;
/// A gap longer than this between positions restarts the velocity estimate.
const TRACK_GAP_NS: u64 = 1_000_000_000;
/// Positions needed before the velocity is trusted for prediction.
const TRACK_MIN_SAMPLES: u32 = 3;

/// Consecutive base statuses (SIPs) that must report a stall or a bump before
/// it latches a stop. A SIP whose corrupted bytes cancel in ARCOS's 16-bit
/// checksum can carry false bits (docs/simulation.md); two such SIPs in a row
/// that both show contact are vanishingly rare, while a real contact lasts
/// longer than one SIP period (100 ms), so the stop comes at most one period
/// later.
pub const CONTACT_CONFIRM_SAMPLES: u32 = 2;

#[derive(Debug, Clone)]
struct Received {
    estimate: TargetEstimate,
    received_ns: u64,
}

/// The follow controller. Feed it inputs as they arrive, call [`step`](Self::step) every tick.
#[derive(Debug, Clone)]
pub struct FollowController {
    cfg: FollowConfig,
    engagement: Engagement,
    engaged_at_ns: u64,
    latched: Option<StopReason>,
    /// Consecutive statuses showing a stall or bump (see [`CONTACT_CONFIRM_SAMPLES`]).
    contact_samples: u32,
    link_up: bool,
    server_alive: bool,
    hardware_estop: bool,
    latest: Option<Received>,
    /// Runs replaced by a newer one (at most [`RETIRED_RUNS_KEPT`]).
    retired_runs: std::collections::VecDeque<u64>,
    /// Capture time of the newest real measurement (not a coasting prediction).
    last_measurement_ns: Option<u64>,
    /// Arrival of the newest base status (SIP).
    last_feedback_ns: Option<u64>,
    /// When time last went backwards in an input, and how many measurements
    /// had been taken then: stopped until a newer measurement captured
    /// after it.
    clock_fault: Option<(u64, u64)>,
    /// Real measurements taken.
    measurements: u64,
    /// Issue time (operator's wall clock) of the e-stop in force; `None`
    /// for an unstamped one. Only a newer ClearEStop clears it.
    estop_issued_ns: Option<u64>,
    track: Option<TargetTrack>,
    /// The person's motion (Kalman filter) and the measured latency.
    pursuit: Pursuit,
    history: PoseHistory,
    measured_velocity: Twist2D,
    range_pid: Pid,
    bearing_pid: Pid,
    command: Twist2D,
    last_step_ns: Option<u64>,
    turning_in_place: bool,
    last_bearing_sign: f64,
    last_state: ControllerState,
    stats: ControllerStats,
}

impl FollowController {
    /// A controller at rest (idle), with the link assumed down until the
    /// first feedback and the server unseen.
    pub fn new(cfg: FollowConfig) -> Self {
        Self {
            range_pid: Pid::new(cfg.range_pid.clone()),
            bearing_pid: Pid::new(cfg.bearing_pid.clone()),
            pursuit: Pursuit::new(MotionTuning {
                accel_noise_m2_per_s3: cfg.target_accel_noise_m2_per_s3,
                ..MotionTuning::default()
            }),
            cfg,
            engagement: Engagement::Idle,
            engaged_at_ns: 0,
            latched: None,
            contact_samples: 0,
            link_up: false,
            server_alive: false,
            hardware_estop: false,
            latest: None,
            retired_runs: std::collections::VecDeque::new(),
            last_measurement_ns: None,
            last_feedback_ns: None,
            clock_fault: None,
            measurements: 0,
            estop_issued_ns: None,
            track: None,
            history: PoseHistory::new(HISTORY_SPAN_NS),
            measured_velocity: Twist2D::default(),
            command: Twist2D::default(),
            last_step_ns: None,
            turning_in_place: false,
            last_bearing_sign: 1.0,
            last_state: ControllerState::Idle,
            stats: ControllerStats::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &FollowConfig {
        &self.cfg
    }

    /// Counters.
    pub fn stats(&self) -> ControllerStats {
        self.stats
    }

    /// The last commanded velocity.
    pub fn command(&self) -> Twist2D {
        self.command
    }

    /// The state reported by the last step.
    pub fn state(&self) -> ControllerState {
        self.last_state
    }

    /// Applies an unstamped command (in-process, tests): as if issued after
    /// everything before it.
    pub fn on_command(&mut self, action: &CommandAction, now_ns: u64) -> CommandOutcome {
        self.on_command_at(action, None, now_ns)
    }

    /// Applies an operator command issued at `issued_ns` (the operator's
    /// wall clock; the agent has checked it is recent). An e-stop remembers
    /// its issue time; a ClearEStop issued no later than it is refused, so
    /// a delayed or replayed clear cannot cancel a newer e-stop.
    pub fn on_command_at(
        &mut self,
        action: &CommandAction,
        issued_ns: Option<u64>,
        now_ns: u64,
    ) -> CommandOutcome {
        match action {
            CommandAction::EStop => {
                self.estop_issued_ns = match (self.engagement, self.estop_issued_ns, issued_ns) {
                    // Already stopped: the newest e-stop is the one to beat.
                    (Engagement::EStopped, Some(held), Some(new)) => Some(held.max(new)),
                    (_, _, new) => new,
                };
                self.engagement = Engagement::EStopped;
                self.command = Twist2D::default();
                self.reset_loops();
                CommandOutcome::Applied
            }
            CommandAction::ClearEStop => {
                if self.engagement != Engagement::EStopped {
                    return CommandOutcome::Refused("no e-stop to clear");
                }
                if let (Some(estop), Some(clear)) = (self.estop_issued_ns, issued_ns) {
                    if clear <= estop {
                        return CommandOutcome::Refused(
                            "the clear was issued before the e-stop it would clear",
                        );
                    }
                }
                self.engagement = Engagement::Idle;
                self.estop_issued_ns = None;
                CommandOutcome::Applied
            }
            CommandAction::StartFollowing => {
                if self.engagement == Engagement::EStopped {
                    return CommandOutcome::Refused("e-stop is latched: clear it first");
                }
                self.engagement = Engagement::Engaged;
                self.engaged_at_ns = now_ns;
                // A fresh start acknowledges a stall or bump; if the condition
                // persists the next feedback latches it again.
                self.latched = None;
                self.reset_loops();
                CommandOutcome::Applied
            }
            CommandAction::StopFollowing => {
                if self.engagement == Engagement::Engaged {
                    self.engagement = Engagement::Idle;
                }
                self.reset_loops();
                CommandOutcome::Applied
            }
            CommandAction::EnrollTarget { .. } | CommandAction::EnrollTargetInFrame { .. } => {
                CommandOutcome::NotForController
            }
        }
    }

    /// Takes a target estimate received at `received_ns`.
    pub fn on_estimate(
        &mut self,
        estimate: TargetEstimate,
        received_ns: u64,
    ) -> Result<(), EstimateRejected> {
        let result = self.check_estimate(&estimate, received_ns);
        match result {
            Ok(()) => {
                self.stats.estimates_accepted += 1;
                if let Some(old) = self.latest.as_ref().map(|r| r.estimate.run_id) {
                    if old != estimate.run_id {
                        // A new agent run: its order starts here.
                        if self.retired_runs.len() >= RETIRED_RUNS_KEPT {
                            self.retired_runs.pop_front();
                        }
                        self.retired_runs.push_back(old);
                        self.track = None;
                    }
                }
                if is_measurement(&estimate) {
                    self.measurements += 1;
                    self.last_measurement_ns = Some(
                        self.last_measurement_ns
                            .map_or(estimate.capture_ns, |m| m.max(estimate.capture_ns)),
                    );
                }
                if has_position(estimate.state) && estimate.bearing_rad != 0.0 {
                    self.last_bearing_sign = estimate.bearing_rad.signum();
                }
                self.update_track(&estimate);
                self.feed_pursuit(&estimate, received_ns);
                self.latest = Some(Received {
                    estimate,
                    received_ns,
                });
            }
            Err(EstimateRejected::TimeWentBack { .. }) => {
                self.stats.estimates_rejected += 1;
                self.time_went_back(received_ns);
            }
            Err(_) => self.stats.estimates_rejected += 1,
        }
        result
    }

    /// The wall clock stepped back at `now_ns` (the agent saw its offset
    /// over control time drop): stamps from before the step cannot be
    /// trusted, so stop until a measurement captured after it arrives.
    pub fn on_clock_backwards(&mut self, now_ns: u64) {
        self.time_went_back(now_ns);
    }

    fn time_went_back(&mut self, at_ns: u64) {
        self.clock_fault = Some((at_ns, self.measurements));
    }

    /// Folds the estimate's odometry-frame position into the target track.
    fn update_track(&mut self, e: &TargetEstimate) {
        let position = has_position(e.state)
            .then(|| self.pose_at_capture(e.capture_ns))
            .flatten()
            .map(|then| {
                let (x, y) = self.capture_point(e);
                then.transform_point(x, y)
            });
        let Some((x_m, y_m)) = position else {
            self.track = None;
            return;
        };
        let fresh = TargetTrack {
            capture_ns: e.capture_ns,
            x_m,
            y_m,
            vx_m_per_s: 0.0,
            vy_m_per_s: 0.0,
            samples: 1,
        };
        self.track = Some(match self.track {
            Some(t)
                if e.capture_ns > t.capture_ns && e.capture_ns - t.capture_ns < TRACK_GAP_NS =>
            {
                let dt_s = (e.capture_ns - t.capture_ns) as f64 / NS_PER_S;
                let alpha = dt_s / (self.cfg.target_velocity_filter_s + dt_s);
                let mut vx = t.vx_m_per_s + alpha * ((x_m - t.x_m) / dt_s - t.vx_m_per_s);
                let mut vy = t.vy_m_per_s + alpha * ((y_m - t.y_m) / dt_s - t.vy_m_per_s);
                let speed = vx.hypot(vy);
                if speed > MAX_TARGET_SPEED_M_PER_S {
                    vx *= MAX_TARGET_SPEED_M_PER_S / speed;
                    vy *= MAX_TARGET_SPEED_M_PER_S / speed;
                }
                TargetTrack {
                    vx_m_per_s: vx,
                    vy_m_per_s: vy,
                    samples: t.samples.saturating_add(1),
                    ..fresh
                }
            }
            _ => fresh,
        });
    }

    /// The person's ground speed along the line of sight, positive away
    /// from the robot (0 without a trusted track or with prediction off).
    fn away_speed_m_per_s(&self, e: &TargetEstimate) -> f64 {
        if !self.cfg.predict_target_motion {
            return 0.0;
        }
        let Some(t) = self
            .track
            .filter(|t| t.capture_ns == e.capture_ns && t.samples >= TRACK_MIN_SAMPLES)
        else {
            return 0.0;
        };
        let Some((_, robot)) = self.history.latest() else {
            return 0.0;
        };
        let (dx, dy) = (t.x_m - robot.x_m, t.y_m - robot.y_m);
        let distance = dx.hypot(dy);
        if distance < 1e-6 {
            return 0.0;
        }
        ((t.vx_m_per_s * dx + t.vy_m_per_s * dy) / distance).max(0.0)
    }

    /// Folds an estimate into the pursuit: its latency always, its position
    /// when it is a measurement (not a prediction, not ambiguous).
    fn feed_pursuit(&mut self, e: &TargetEstimate, received_ns: u64) {
        self.pursuit.on_received(e.capture_ns, received_ns);
        if !has_position(e.state) {
            self.pursuit.reset();
            return;
        }
        let measured = e.state == TrackState::Tracking
            && e.range_method != sf_shared::wire::RangeMethod::Predicted
            && !e.ambiguous;
        let Some(then) = self.pose_at_capture(e.capture_ns).filter(|_| measured) else {
            return;
        };
        let (x, y) = self.capture_point(e);
        let (x_odom, y_odom) = then.transform_point(x, y);
        self.pursuit.on_fix(
            e.capture_ns,
            x_odom,
            y_odom,
            then.x_m,
            then.y_m,
            e.sigma_range_m,
            e.sigma_bearing_rad,
        );
    }

    /// The pursuit terms for this tick (`None` with `pursuit` off).
    fn pursuit_plan(
        &self,
        e: &TargetEstimate,
        target: &TargetView,
        now_ns: u64,
    ) -> Option<PursuitOutput> {
        if !self.cfg.pursuit {
            return None;
        }
        let heading_rad = self.history.latest().map_or(0.0, |(ns, pose)| {
            self.extrapolate(ns, pose, now_ns).theta_rad
        });
        let params = PursuitParams {
            feed_forward_gain: self.cfg.speed_feed_forward,
            min_stop_distance_m: self.cfg.min_stop_distance_m,
            decel_m_per_s2: self.cfg.linear_decel_m_per_s2,
            stop_reaction_s: self.cfg.stop_reaction_s,
            sigma_full_m_per_s: self.cfg.feed_forward_sigma_full_m_per_s,
            sigma_zero_m_per_s: self.cfg.feed_forward_sigma_zero_m_per_s,
            fade_after_s: self.cfg.feed_forward_fade_after_s,
            zero_after_s: self.cfg.feed_forward_zero_after_s,
            stop_allowance_m: self.cfg.stop_allowance_m,
        };
        let flags = EstimateFlags {
            coasting: is_coasting(e),
            ambiguous: e.ambiguous,
        };
        Some(self.pursuit.plan(
            &params,
            now_ns,
            target.range_m,
            target.bearing_rad,
            heading_rad,
            flags,
        ))
    }

    /// The target relative to the robot at capture time (camera offset applied).
    fn capture_point(&self, e: &TargetEstimate) -> (f64, f64) {
        (
            e.range_m + self.cfg.camera_forward_offset_m,
            e.range_m * e.bearing_rad.tan(),
        )
    }

    /// The odometry pose when a frame was captured, if the history knows it.
    fn pose_at_capture(&self, capture_ns: u64) -> Option<Pose2D> {
        let (latest_ns, latest_pose) = self.history.latest()?;
        match self.history.pose_at(capture_ns) {
            Some(pose) => Some(pose),
            // Captured after the newest odometry sample: no motion known since.
            None if capture_ns > latest_ns => Some(latest_pose),
            // Older than the history: cannot compensate honestly.
            None => None,
        }
    }

    fn check_estimate(&self, e: &TargetEstimate, received_ns: u64) -> Result<(), EstimateRejected> {
        let sequence = e.frame_sequence;
        if let Some(latest) = &self.latest {
            let newest = latest.estimate.frame_sequence;
            if e.run_id != latest.estimate.run_id {
                // Ordered within a run only; a run replaced earlier stays out.
                if self.retired_runs.contains(&e.run_id) {
                    return Err(EstimateRejected::RetiredRun {
                        sequence,
                        run_id: e.run_id,
                    });
                }
            } else if sequence < newest {
                return Err(EstimateRejected::OutOfOrder { sequence, newest });
            } else if sequence > newest && e.capture_ns < latest.estimate.capture_ns {
                return Err(EstimateRejected::TimeWentBack {
                    sequence,
                    newest,
                    behind_s: (latest.estimate.capture_ns - e.capture_ns) as f64 / NS_PER_S,
                });
            }
        }
        if e.capture_ns > received_ns.saturating_add(MAX_FUTURE_CAPTURE_NS) {
            return Err(EstimateRejected::FromTheFuture {
                sequence,
                ahead_s: (e.capture_ns - received_ns) as f64 / NS_PER_S,
            });
        }
        let latency_s = received_ns.saturating_sub(e.capture_ns) as f64 / NS_PER_S;
        if latency_s > self.cfg.max_estimate_latency_s {
            return Err(EstimateRejected::TooOld {
                sequence,
                latency_s,
                limit_s: self.cfg.max_estimate_latency_s,
            });
        }
        let usable = e.range_m.is_finite()
            && e.range_m > 0.0
            && e.bearing_rad.is_finite()
            && e.bearing_rad.abs() < std::f64::consts::FRAC_PI_2;
        if has_position(e.state) && !usable {
            return Err(EstimateRejected::Invalid {
                sequence,
                range_m: e.range_m,
                bearing_rad: e.bearing_rad,
            });
        }
        Ok(())
    }

    /// The perception server's liveliness token appeared (`true`) or vanished.
    pub fn on_server_liveliness(&mut self, alive: bool) {
        self.server_alive = alive;
    }

    /// Takes one new status from the base (once per SIP: contact is counted
    /// in statuses): odometry and safety flags.
    pub fn on_feedback(&mut self, feedback: &BaseFeedback) {
        self.link_up = true;
        if self
            .last_feedback_ns
            .is_some_and(|last| feedback.stamp_ns < last)
        {
            self.time_went_back(feedback.stamp_ns);
        }
        self.last_feedback_ns = Some(
            self.last_feedback_ns
                .map_or(feedback.stamp_ns, |last| last.max(feedback.stamp_ns)),
        );
        self.history.push(feedback.stamp_ns, feedback.pose);
        self.measured_velocity = feedback.velocity;
        self.hardware_estop = feedback.hardware_estop;
        let contact = if feedback.stall_left || feedback.stall_right {
            Some(StopReason::Stall)
        } else if feedback.bumpers != 0 {
            Some(StopReason::Bumper)
        } else {
            None
        };
        self.contact_samples = match contact {
            Some(_) => self.contact_samples.saturating_add(1),
            None => {
                if (1..CONTACT_CONFIRM_SAMPLES).contains(&self.contact_samples) {
                    self.stats.contacts_unconfirmed += 1;
                }
                0
            }
        };
        if self.engagement == Engagement::Engaged
            && self.latched.is_none()
            && self.contact_samples >= CONTACT_CONFIRM_SAMPLES
        {
            self.latched = contact;
        }
        if feedback.hardware_estop && self.engagement == Engagement::Engaged {
            // The button cut motor power; its release must not restart the
            // robot: latched until an operator's StartFollowing.
            self.latched = Some(StopReason::EstopHardware);
        }
    }

    /// The serial link to the base went down: odometry restarts after a
    /// reconnection, so the history is dropped.
    pub fn on_link_lost(&mut self) {
        self.link_up = false;
        self.last_feedback_ns = None;
        self.contact_samples = 0;
        self.history.clear();
        self.pursuit.reset();
    }

    fn reset_loops(&mut self) {
        self.range_pid.reset();
        self.bearing_pid.reset();
        self.turning_in_place = false;
    }

    fn stop_now(&mut self, state: ControllerState, reason: Option<StopReason>) -> ControlOutput {
        self.command = Twist2D::default();
        self.reset_loops();
        self.finish(state, reason, None, 0.0)
    }

    fn finish(
        &mut self,
        state: ControllerState,
        reason: Option<StopReason>,
        target: Option<TargetView>,
        speed_cap_m_per_s: f64,
    ) -> ControlOutput {
        if state == ControllerState::SafetyStop && self.last_state != ControllerState::SafetyStop {
            self.stats.safety_stops += 1;
        }
        self.last_state = state;
        ControlOutput {
            command: self.command,
            state,
            reason,
            target,
            speed_cap_m_per_s,
        }
    }

    /// One control tick at `now_ns`: the velocity to command and the state.
    pub fn step(&mut self, now_ns: u64) -> ControlOutput {
        self.stats.steps += 1;
        let dt_s = match self.last_step_ns {
            Some(last) if now_ns > last => ((now_ns - last) as f64 / NS_PER_S).min(MAX_STEP_S),
            Some(last) if now_ns < last => {
                // Control time went back: a stop, not a frozen command.
                self.time_went_back(now_ns);
                0.0
            }
            _ => 0.0,
        };
        self.last_step_ns = Some(now_ns);

        match self.engagement {
            Engagement::EStopped => {
                return self.stop_now(ControllerState::EStopped, Some(StopReason::EstopOperator))
            }
            Engagement::Idle => return self.stop_now(ControllerState::Idle, None),
            Engagement::Engaged => {}
        }
        if !self.link_up {
            return self.stop_now(ControllerState::SafetyStop, Some(StopReason::LinkLost));
        }
        let silence_ns = (self.cfg.max_sip_silence_s * NS_PER_S) as u64;
        if self
            .last_feedback_ns
            .is_some_and(|at| now_ns.saturating_sub(at) > silence_ns)
        {
            // Packets may still arrive (the link is up), but without SIPs the
            // stall, bumper and e-stop bits are unseen.
            return self.stop_now(ControllerState::SafetyStop, Some(StopReason::SipSilence));
        }
        if self.hardware_estop {
            return self.stop_now(ControllerState::SafetyStop, Some(StopReason::EstopHardware));
        }
        if let Some(reason) = self.latched {
            return self.stop_now(ControllerState::SafetyStop, Some(reason));
        }
        if let Some((at_ns, taken)) = self.clock_fault {
            // A measurement taken since, and captured after the moment
            // (stamps from before it may sit in the "future").
            if self.measurements > taken && self.last_measurement_ns.is_some_and(|m| m > at_ns) {
                self.clock_fault = None;
            } else {
                return self.stop_now(
                    ControllerState::SafetyStop,
                    Some(StopReason::ClockBackwards),
                );
            }
        }
        if self.cfg.require_server_liveliness && !self.server_alive {
            return self.stop_now(ControllerState::SafetyStop, Some(StopReason::ServerLost));
        }

        let timeout_ns = (self.cfg.estimate_timeout_s * NS_PER_S) as u64;
        let fresh = self
            .latest
            .as_ref()
            .filter(|r| now_ns.saturating_sub(r.received_ns) < timeout_ns)
            .cloned();
        let Some(received) = fresh else {
            // Nothing fresh. Right after a start that is "waiting for the
            // target"; later it is a safety stop.
            if now_ns.saturating_sub(self.engaged_at_ns) < timeout_ns {
                return self.stop_now(ControllerState::Searching, None);
            }
            return self.stop_now(
                ControllerState::SafetyStop,
                Some(StopReason::NoFreshEstimate),
            );
        };
        let age_s = now_ns.saturating_sub(received.received_ns) as f64 / NS_PER_S;
        let cap_scale = self.age_scale(age_s);
        let linear_cap = self.cfg.max_linear_m_per_s * cap_scale;
        let angular_cap = self.cfg.max_angular_rad_per_s * cap_scale;

        if !has_position(received.estimate.state) {
            // Searching: stop advancing, optionally turn towards where the target was last seen.
            self.range_pid.reset();
            self.bearing_pid.reset();
            let turn = self.cfg.search_turn_rad_per_s * self.last_bearing_sign;
            self.apply(0.0, turn, dt_s, linear_cap, 0.0, angular_cap);
            return self.finish(ControllerState::Searching, None, None, linear_cap);
        }

        // The tracker coasts for up to 2 s: bound the age of the last real
        // measurement, not only of the message.
        let prediction = !is_measurement(&received.estimate);
        let measurement_limit_ns = (self.cfg.max_measurement_age_s * NS_PER_S) as u64;
        if prediction
            && self
                .last_measurement_ns
                .is_none_or(|m| now_ns.saturating_sub(m) > measurement_limit_ns)
        {
            return self.stop_now(
                ControllerState::SafetyStop,
                Some(StopReason::MeasurementTooOld),
            );
        }

        let target = self.target_now(&received.estimate, now_ns);
        let closer_than_target = target.range_m < self.cfg.target_distance_m;

        // Turn in place with hysteresis when the bearing is large.
        let threshold = self.cfg.turn_in_place_rad;
        if target.bearing_rad.abs() > threshold {
            self.turning_in_place = true;
        } else if target.bearing_rad.abs() < threshold * TURN_IN_PLACE_EXIT {
            self.turning_in_place = false;
        }

        // Hard cap: never forward towards a person closer than the target
        // distance. Turning in place only sets the forward target to zero, so
        // the robot decelerates into the turn instead of braking hard.
        // Pursuit relaxes the first rule only as far as the person walks
        // away (never closing a gap below the target distance) and caps the
        // forward target by its stop plan.
        let plan = self.pursuit_plan(&received.estimate, &target, now_ns);
        let hard_forward_max = match (closer_than_target, plan) {
            (false, _) => linear_cap,
            (true, Some(p)) => p.below_goal_max_m_per_s.min(linear_cap),
            (true, None) => 0.0,
        };
        // A prediction may steer but not speed the robot up.
        let hard_forward_max = if prediction {
            hard_forward_max.min(self.command.linear_m_per_s.max(0.0))
        } else {
            hard_forward_max
        };
        let forward_max = if self.turning_in_place {
            0.0
        } else {
            plan.map_or(hard_forward_max, |p| {
                hard_forward_max.min(p.stop_cap_m_per_s)
            })
        };
        let reverse_max = if self.cfg.allow_reverse && !self.turning_in_place {
            self.cfg.max_reverse_m_per_s.min(linear_cap)
        } else {
            0.0
        };

        // While a walker is fed forward the dead band fades out: inside it
        // the robot would drift to its edge instead of holding the distance
        // (it stays for a person standing still: no creeping).
        let goal_offset_m = plan.map_or(0.0, |p| p.goal_offset_m);
        let band_m = self.cfg.range_dead_band_m * (1.0 - plan.map_or(0.0, |p| p.walking_weight()));
        let range_error = dead_band(
            target.range_m - self.cfg.target_distance_m - goal_offset_m,
            band_m,
        ) * self.forward_gain_scale(received.estimate.sigma_range_m);
        let linear_target = if forward_max == 0.0 && reverse_max == 0.0 {
            self.range_pid.reset();
            0.0
        } else {
            // Feed-forward of the person's speed away from the robot, so the
            // PID need not hold a range error to keep pace with a walker.
            let feed_forward = match plan {
                Some(p) => p.forward_m_per_s,
                None => self.away_speed_m_per_s(&received.estimate) * self.cfg.speed_feed_forward,
            };
            let pid = self.range_pid.update(
                range_error,
                dt_s,
                -reverse_max - feed_forward,
                forward_max - feed_forward,
            );
            (pid + feed_forward).clamp(-reverse_max, forward_max)
        };
        let bearing_error = dead_band(target.bearing_rad, self.cfg.bearing_dead_band_rad);
        let turn_feed = plan.map_or(0.0, |p| p.turn_rad_per_s);
        let angular_target = (self.bearing_pid.update(
            bearing_error,
            dt_s,
            -angular_cap - turn_feed,
            angular_cap - turn_feed,
        ) + turn_feed)
            .clamp(-angular_cap, angular_cap);

        self.apply(
            linear_target,
            angular_target,
            dt_s,
            hard_forward_max,
            reverse_max,
            angular_cap,
        );
        self.finish(ControllerState::Following, None, Some(target), linear_cap)
    }

    /// Slews towards the targets, then enforces the hard limits.
    fn apply(
        &mut self,
        linear_target: f64,
        angular_target: f64,
        dt_s: f64,
        forward_max: f64,
        reverse_max: f64,
        angular_cap: f64,
    ) {
        let linear = slew(
            self.command.linear_m_per_s,
            linear_target,
            self.cfg.linear_accel_m_per_s2,
            self.cfg.linear_decel_m_per_s2,
            dt_s,
        );
        let angular = slew(
            self.command.angular_rad_per_s,
            angular_target,
            self.cfg.angular_accel_rad_per_s2,
            self.cfg.angular_accel_rad_per_s2,
            dt_s,
        );
        // The hard limits win over the acceleration limits.
        let forward_max = forward_max.min(self.cfg.max_linear_m_per_s).max(0.0);
        let reverse_max = reverse_max.min(self.cfg.max_reverse_m_per_s).max(0.0);
        let angular_cap = angular_cap.min(self.cfg.max_angular_rad_per_s).max(0.0);
        self.command = Twist2D {
            linear_m_per_s: linear.clamp(-reverse_max, forward_max),
            angular_rad_per_s: angular.clamp(-angular_cap, angular_cap),
        };
    }

    /// 1 while the newest estimate is younger than the slowdown age, falling
    /// linearly to 0 at the timeout.
    fn age_scale(&self, age_s: f64) -> f64 {
        let start = self.cfg.estimate_slowdown_after_s;
        let end = self.cfg.estimate_timeout_s;
        if age_s <= start {
            1.0
        } else if age_s >= end || end <= start {
            0.0
        } else {
            1.0 - (age_s - start) / (end - start)
        }
    }

    /// Softer forward gain for an uncertain range.
    fn forward_gain_scale(&self, sigma_range_m: f64) -> f64 {
        let sigma = if sigma_range_m.is_finite() {
            sigma_range_m.abs()
        } else {
            f64::INFINITY
        };
        let ratio = sigma / self.cfg.sigma_range_soft_m;
        (1.0 / (1.0 + ratio * ratio)).max(self.cfg.min_forward_gain_scale)
    }

    /// The target in the robot's frame now.
    fn target_now(&self, e: &TargetEstimate, now_ns: u64) -> TargetView {
        let (x_capture, y_capture) = self.capture_point(e);
        let latency_s = now_ns.saturating_sub(e.capture_ns) as f64 / NS_PER_S;
        let measured = TargetView {
            range_m: x_capture.hypot(y_capture),
            bearing_rad: y_capture.atan2(x_capture),
            measured_range_m: e.range_m,
            measured_bearing_rad: e.bearing_rad,
            latency_s,
            compensated: false,
            predicted: false,
        };
        if !self.cfg.latency_compensation {
            return measured;
        }
        let (Some((latest_ns, latest_pose)), Some(then)) =
            (self.history.latest(), self.pose_at_capture(e.capture_ns))
        else {
            return measured;
        };
        let now = self.extrapolate(latest_ns, latest_pose, now_ns);
        if let Some((x_odom, y_odom)) = self.coasting_point(e, now_ns) {
            let (x, y) = now.inverse_transform_point(x_odom, y_odom);
            return TargetView {
                range_m: x.hypot(y),
                bearing_rad: y.atan2(x),
                compensated: true,
                predicted: true,
                ..measured
            };
        }
        let (mut x_odom, mut y_odom) = then.transform_point(x_capture, y_capture);
        let mut predicted = false;
        // With pursuit the motion filter's velocity (it sees a stop within a
        // fix or two), else the low-pass one.
        let filtered = self
            .pursuit
            .motion_at(now_ns)
            .filter(|m| self.cfg.pursuit && m.fixes >= TRACK_MIN_SAMPLES);
        if let (true, Some(m)) = (self.cfg.predict_target_motion, filtered) {
            let horizon_s = latency_s.min(self.cfg.max_prediction_s);
            x_odom += m.vx_m_per_s * horizon_s;
            y_odom += m.vy_m_per_s * horizon_s;
            predicted = true;
        } else if self.cfg.predict_target_motion {
            if let Some(t) = self
                .track
                .filter(|t| t.capture_ns == e.capture_ns && t.samples >= TRACK_MIN_SAMPLES)
            {
                let horizon_s = latency_s.min(self.cfg.max_prediction_s);
                x_odom += t.vx_m_per_s * horizon_s;
                y_odom += t.vy_m_per_s * horizon_s;
                predicted = true;
            }
        }
        let (x, y) = now.inverse_transform_point(x_odom, y_odom);
        TargetView {
            range_m: x.hypot(y),
            bearing_rad: y.atan2(x),
            compensated: true,
            predicted,
            ..measured
        }
    }

    /// Where to steer on a coasting estimate, in the odometry frame: the
    /// last real fix of the person moved on by their own filtered velocity
    /// for at most `max_prediction_s`, then held. The server's coasted
    /// position is a prediction in the robot frame that knows nothing of
    /// the robot's own turning: steering on it turned the cameras away from
    /// a person who had stepped out of view close in front, the prediction
    /// drifted with the turn, and the robot turned on (`close-stop`: 0.4 to
    /// 0.8 rad, the target lost for good). The odometry-frame point does not
    /// move when the robot does. `None` (steer on the server's prediction)
    /// for a measurement, or with no fix in the filter.
    fn coasting_point(&self, e: &TargetEstimate, now_ns: u64) -> Option<(f64, f64)> {
        if !is_coasting(e) {
            return None;
        }
        let last_fix_ns = self.pursuit.last_fix_ns()?;
        let horizon_ns = (self.cfg.max_prediction_s.max(0.0) * NS_PER_S) as u64;
        let at_ns = now_ns.min(last_fix_ns.saturating_add(horizon_ns));
        let m = self.pursuit.motion_at(at_ns)?;
        let velocity_known = self.cfg.predict_target_motion && m.fixes >= TRACK_MIN_SAMPLES;
        if velocity_known {
            Some((m.x_m, m.y_m))
        } else {
            self.pursuit.motion_at(last_fix_ns).map(|m| (m.x_m, m.y_m))
        }
    }

    /// The newest odometry pose moved on to `now_ns` with the measured velocity.
    fn extrapolate(&self, stamp_ns: u64, pose: Pose2D, now_ns: u64) -> Pose2D {
        let dt_s = (now_ns.saturating_sub(stamp_ns) as f64 / NS_PER_S).min(MAX_EXTRAPOLATION_S);
        let v = self.measured_velocity.linear_m_per_s;
        let w = self.measured_velocity.angular_rad_per_s;
        if dt_s <= 0.0 || !v.is_finite() || !w.is_finite() {
            return pose;
        }
        let half_turn = w * dt_s / 2.0;
        pose.compose(&Pose2D {
            x_m: v * dt_s * half_turn.cos(),
            y_m: v * dt_s * half_turn.sin(),
            theta_rad: w * dt_s,
        })
    }
}

/// A real measurement: seen in this frame and ranged, not predicted.
fn is_measurement(e: &TargetEstimate) -> bool {
    e.state == TrackState::Tracking && e.range_method != RangeMethod::Predicted
}

/// A prediction of the tracker's, not a measurement of this frame.
fn is_coasting(e: &TargetEstimate) -> bool {
    e.state == TrackState::Coasting || e.range_method == RangeMethod::Predicted
}

/// Whether a tracker state carries a position to follow.
fn has_position(state: TrackState) -> bool {
    matches!(state, TrackState::Tracking | TrackState::Coasting)
}

/// Zero inside `±band`, shifted by the band outside it (continuous).
fn dead_band(error: f64, band: f64) -> f64 {
    if error.abs() <= band {
        0.0
    } else {
        error - band * error.signum()
    }
}

#[cfg(test)]
#[path = "controller_tests.rs"]
mod tests;
