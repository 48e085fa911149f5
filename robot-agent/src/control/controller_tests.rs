//! Unit tests of the follow controller, including a closed loop against a
//! kinematic robot and a delayed, noisy perception stand-in.

use super::*;
use proptest::prelude::*;
use sf_shared::wire::{RangeMethod, StageTimings};

const MS: u64 = 1_000_000;
const T0: u64 = 1_700_000_000_000_000_000;

fn estimate(sequence: u64, capture_ns: u64, range_m: f64, bearing_rad: f64) -> TargetEstimate {
    TargetEstimate {
        robot_id: "r1".into(),
        run_id: 1,
        frame_sequence: sequence,
        capture_ns,
        state: TrackState::Tracking,
        range_m,
        bearing_rad,
        sigma_range_m: 0.05,
        sigma_bearing_rad: 0.01,
        similarity: 0.9,
        ambiguous: false,
        range_method: RangeMethod::Centre,
        timings: StageTimings::default(),
    }
}

fn feedback(stamp_ns: u64, pose: Pose2D) -> BaseFeedback {
    BaseFeedback {
        stamp_ns,
        pose,
        motors_enabled: true,
        battery_v: 12.5,
        ..BaseFeedback::default()
    }
}

/// A controller that is following: link up, server alive, started.
fn engaged(cfg: FollowConfig) -> FollowController {
    let mut c = FollowController::new(cfg);
    c.on_feedback(&feedback(T0, Pose2D::default()));
    c.on_server_liveliness(true);
    assert_eq!(
        c.on_command(&CommandAction::StartFollowing, T0),
        CommandOutcome::Applied
    );
    c
}

/// Feeds the same static estimate (fresh each tick) for `ticks` ticks of 50 ms.
fn run_static(
    c: &mut FollowController,
    start_ns: u64,
    ticks: u64,
    range_m: f64,
    bearing_rad: f64,
) -> ControlOutput {
    let mut out = c.step(start_ns);
    for i in 1..=ticks {
        let now = start_ns + i * 50 * MS;
        c.on_feedback(&feedback(now, Pose2D::default()));
        c.on_estimate(estimate((now - T0) / MS, now, range_m, bearing_rad), now)
            .expect("valid estimate");
        out = c.step(now);
    }
    out
}

#[test]
fn starts_idle_and_holds_still() {
    let mut c = FollowController::new(FollowConfig::default());
    let out = c.step(T0);
    assert_eq!(out.state, ControllerState::Idle);
    assert_eq!(out.command, Twist2D::default());
}

#[test]
fn drives_forward_towards_a_far_target_within_limits() {
    let cfg = FollowConfig::default();
    let mut c = engaged(cfg.clone());
    let mut previous = 0.0;
    for i in 1..=60u64 {
        let now = T0 + i * 50 * MS;
        c.on_feedback(&feedback(now, Pose2D::default()));
        c.on_estimate(estimate(i, now, 5.0, 0.0), now)
            .expect("valid");
        let out = c.step(now);
        assert_eq!(out.state, ControllerState::Following);
        let v = out.command.linear_m_per_s;
        assert!(
            v >= previous - 1e-12,
            "speed fell while far: {v} < {previous}"
        );
        assert!(
            v - previous <= cfg.linear_accel_m_per_s2 * 0.05 + 1e-9,
            "acceleration limit broken: {previous} -> {v}"
        );
        assert!(v <= cfg.max_linear_m_per_s + 1e-12);
        previous = v;
    }
    assert!(
        (previous - cfg.max_linear_m_per_s).abs() < 1e-9,
        "{previous}"
    );
}

#[test]
fn never_moves_forward_while_the_person_is_closer() {
    let mut c = engaged(FollowConfig::default());
    let out = run_static(&mut c, T0, 40, 1.5, 0.0);
    assert_eq!(out.state, ControllerState::Following);
    assert_eq!(out.command.linear_m_per_s, 0.0);
}

#[test]
fn backs_away_only_when_allowed() {
    let cfg = FollowConfig {
        allow_reverse: true,
        ..FollowConfig::default()
    };
    let mut c = engaged(cfg.clone());
    let out = run_static(&mut c, T0, 40, 1.2, 0.0);
    assert!(out.command.linear_m_per_s < 0.0);
    assert!(out.command.linear_m_per_s >= -cfg.max_reverse_m_per_s);
}

#[test]
fn dead_band_holds_still_near_the_target_distance() {
    let mut c = engaged(FollowConfig::default());
    let out = run_static(&mut c, T0, 40, 2.08, 0.0);
    assert_eq!(out.command.linear_m_per_s, 0.0);
    assert_eq!(out.command.angular_rad_per_s, 0.0);
}

#[test]
fn large_bearing_turns_in_place_towards_the_target() {
    let mut c = engaged(FollowConfig::default());
    let out = run_static(&mut c, T0, 40, 4.0, 0.6);
    assert_eq!(out.command.linear_m_per_s, 0.0);
    assert!(out.command.angular_rad_per_s > 0.3, "{:?}", out.command);
    let mut c = engaged(FollowConfig::default());
    let out = run_static(&mut c, T0, 40, 4.0, -0.6);
    assert!(out.command.angular_rad_per_s < -0.3, "{:?}", out.command);
}

#[test]
fn uncertain_range_softens_the_forward_command() {
    let speed_with_sigma = |sigma: f64| {
        let mut c = engaged(FollowConfig::default());
        c.step(T0);
        let now = T0 + 50 * MS;
        c.on_feedback(&feedback(now, Pose2D::default()));
        let mut e = estimate(1, now, 2.5, 0.0);
        e.sigma_range_m = sigma;
        c.on_estimate(e, now).expect("valid");
        // The first step has dt = 50 ms: the PID output is what the slew allows.
        let cfg = FollowConfig {
            linear_accel_m_per_s2: 100.0,
            ..FollowConfig::default()
        };
        let mut c2 = engaged(cfg);
        c2.step(T0);
        c2.on_feedback(&feedback(now, Pose2D::default()));
        let mut e = estimate(1, now, 2.5, 0.0);
        e.sigma_range_m = sigma;
        c2.on_estimate(e, now).expect("valid");
        c2.step(now).command.linear_m_per_s
    };
    let sure = speed_with_sigma(0.02);
    let unsure = speed_with_sigma(0.6);
    assert!(sure > 0.0);
    assert!(unsure < sure * 0.5, "sure {sure}, unsure {unsure}");
    assert!(
        unsure > 0.0,
        "a real but uncertain target is still followed"
    );
}

#[test]
fn odometry_since_capture_moves_the_target() {
    let mut c = engaged(FollowConfig::default());
    c.step(T0);
    // Capture at T0 (pose 0); the robot then drove 0.5 m and turned 0.2 rad.
    let now = T0 + 300 * MS;
    c.on_feedback(&feedback(
        now,
        Pose2D {
            x_m: 0.5,
            y_m: 0.0,
            theta_rad: 0.2,
        },
    ));
    c.on_estimate(estimate(1, T0, 3.0, 0.0), now)
        .expect("valid");
    let out = c.step(now);
    let target = out.target.expect("following");
    assert!(target.compensated);
    assert!((target.measured_range_m - 3.0).abs() < 1e-12);
    assert!((target.range_m - 2.5).abs() < 0.01, "{target:?}");
    assert!((target.bearing_rad + 0.2).abs() < 0.01, "{target:?}");
    assert!((target.latency_s - 0.3).abs() < 1e-9);
}

#[test]
fn compensation_can_be_turned_off() {
    let cfg = FollowConfig {
        latency_compensation: false,
        ..FollowConfig::default()
    };
    let mut c = engaged(cfg);
    let now = T0 + 300 * MS;
    c.on_feedback(&feedback(
        now,
        Pose2D {
            x_m: 0.5,
            ..Pose2D::default()
        },
    ));
    c.on_estimate(estimate(1, T0, 3.0, 0.0), now)
        .expect("valid");
    let target = c.step(now).target.expect("following");
    assert!(!target.compensated);
    assert!((target.range_m - 3.0).abs() < 1e-12);
}

#[test]
fn stale_estimates_ramp_the_speed_down_and_stop() {
    let cfg = FollowConfig::default();
    let mut c = engaged(cfg.clone());
    let out = run_static(&mut c, T0, 60, 5.0, 0.0);
    assert!(out.command.linear_m_per_s > 0.5);
    let last = T0 + 60 * 50 * MS;
    let mut caps = Vec::new();
    let mut t = last;
    let mut stopped_at = None;
    while t < last + 1_000 * MS {
        t += 20 * MS;
        c.on_feedback(&feedback(t, Pose2D::default()));
        let out = c.step(t);
        caps.push(out.speed_cap_m_per_s);
        assert!(out.command.linear_m_per_s <= cfg.max_linear_m_per_s);
        if out.state == ControllerState::SafetyStop {
            assert_eq!(out.reason, Some(StopReason::NoFreshEstimate));
            assert_eq!(out.command, Twist2D::default());
            stopped_at.get_or_insert(t);
        }
    }
    let stopped_at = stopped_at.expect("a safety stop");
    let timeout_ns = (cfg.estimate_timeout_s * 1e9) as u64;
    assert!(stopped_at - last <= timeout_ns + 20 * MS);
    assert!(stopped_at - last >= timeout_ns);
    // The cap fell while the estimate aged, before the timeout.
    assert!(caps.windows(2).all(|w| w[1] <= w[0] + 1e-12));
    assert!(caps.iter().any(|c| *c > 0.0 && *c < cfg.max_linear_m_per_s));
}

#[test]
fn fresh_estimates_resume_following_after_a_stale_stop() {
    let mut c = engaged(FollowConfig::default());
    run_static(&mut c, T0, 10, 4.0, 0.0);
    let later = T0 + 2_000 * MS;
    c.on_feedback(&feedback(later, Pose2D::default()));
    assert_eq!(c.step(later).state, ControllerState::SafetyStop);
    let out = run_static(&mut c, later, 0, 4.0, 0.0);
    assert_eq!(out.state, ControllerState::SafetyStop);
    let now = later + 50 * MS;
    c.on_feedback(&feedback(now, Pose2D::default()));
    c.on_estimate(estimate((now - T0) / MS, now, 4.0, 0.0), now)
        .expect("valid");
    assert_eq!(c.step(now).state, ControllerState::Following);
}

#[test]
fn waits_for_the_first_estimate_then_stops() {
    let mut c = engaged(FollowConfig::default());
    assert_eq!(c.step(T0 + 100 * MS).state, ControllerState::Searching);
    c.on_feedback(&feedback(T0 + 600 * MS, Pose2D::default()));
    let out = c.step(T0 + 600 * MS);
    assert_eq!(out.state, ControllerState::SafetyStop);
    assert_eq!(out.reason, Some(StopReason::NoFreshEstimate));
}

#[test]
fn losing_the_server_stops_at_once_and_recovers() {
    let mut c = engaged(FollowConfig::default());
    let out = run_static(&mut c, T0, 40, 5.0, 0.1);
    assert!(out.command.linear_m_per_s > 0.3);
    c.on_server_liveliness(false);
    let now = T0 + 41 * 50 * MS;
    c.on_estimate(estimate((now - T0) / MS, now, 5.0, 0.1), now)
        .expect("valid");
    let out = c.step(now);
    assert_eq!(out.state, ControllerState::SafetyStop);
    assert_eq!(out.reason, Some(StopReason::ServerLost));
    assert_eq!(out.command, Twist2D::default());
    c.on_server_liveliness(true);
    let now = now + 50 * MS;
    c.on_estimate(estimate((now - T0) / MS, now, 5.0, 0.1), now)
        .expect("valid");
    assert_eq!(c.step(now).state, ControllerState::Following);
}

#[test]
fn e_stop_latches_until_cleared_and_restarted() {
    let mut c = engaged(FollowConfig::default());
    run_static(&mut c, T0, 40, 5.0, 0.0);
    let now = T0 + 41 * 50 * MS;
    assert_eq!(
        c.on_command(&CommandAction::EStop, now),
        CommandOutcome::Applied
    );
    c.on_estimate(estimate((now - T0) / MS, now, 5.0, 0.0), now)
        .expect("valid");
    let out = c.step(now);
    assert_eq!(out.state, ControllerState::EStopped);
    assert_eq!(out.command, Twist2D::default());
    // Start is refused while latched; fresh estimates do not release it.
    assert!(matches!(
        c.on_command(&CommandAction::StartFollowing, now),
        CommandOutcome::Refused(_)
    ));
    let out = run_static(&mut c, now, 20, 5.0, 0.0);
    assert_eq!(out.state, ControllerState::EStopped);
    assert_eq!(out.command, Twist2D::default());
    // Clearing returns to idle, not to following.
    let now = now + 2_000 * MS;
    assert_eq!(
        c.on_command(&CommandAction::ClearEStop, now),
        CommandOutcome::Applied
    );
    assert_eq!(c.step(now).state, ControllerState::Idle);
    c.on_command(&CommandAction::StartFollowing, now);
    let out = run_static(&mut c, now, 5, 5.0, 0.0);
    assert_eq!(out.state, ControllerState::Following);
}

#[test]
fn stall_and_bumper_stop_and_latch_until_restart() {
    for (stall, bumpers, reason) in [
        (true, 0, StopReason::Stall),
        (false, 0x0002, StopReason::Bumper),
    ] {
        let mut c = engaged(FollowConfig::default());
        run_static(&mut c, T0, 20, 5.0, 0.0);
        let now = T0 + 21 * 50 * MS;
        for i in 0..CONTACT_CONFIRM_SAMPLES {
            c.on_feedback(&BaseFeedback {
                stall_left: stall,
                bumpers,
                ..feedback(now + u64::from(i) * MS, Pose2D::default())
            });
        }
        c.on_estimate(estimate((now - T0) / MS, now, 5.0, 0.0), now)
            .expect("valid");
        let out = c.step(now);
        assert_eq!(out.state, ControllerState::SafetyStop);
        assert_eq!(out.reason, Some(reason));
        assert_eq!(out.command, Twist2D::default());
        // Cleared flags do not release the latch on their own.
        let out = run_static(&mut c, now, 5, 5.0, 0.0);
        assert_eq!(out.reason, Some(reason));
        let now = now + 6 * 50 * MS;
        c.on_command(&CommandAction::StartFollowing, now);
        let out = run_static(&mut c, now, 5, 5.0, 0.0);
        assert_eq!(out.state, ControllerState::Following);
    }
}

#[test]
fn one_status_with_contact_bits_does_not_stop_the_robot() {
    // A lone SIP with stall or bumper bits, as a checksum-cancelling
    // corruption produces, is not a contact; the next clean SIP resets the count.
    for (stall, bumpers) in [(true, 0), (false, 0x0100)] {
        let mut c = engaged(FollowConfig::default());
        let mut now = T0;
        for round in 0..3 {
            run_static(&mut c, now, 4, 5.0, 0.0);
            now += 5 * 50 * MS;
            c.on_feedback(&BaseFeedback {
                stall_left: stall,
                bumpers,
                ..feedback(now, Pose2D::default())
            });
            c.on_feedback(&feedback(now + MS, Pose2D::default()));
            c.on_estimate(estimate((now - T0) / MS, now, 5.0, 0.0), now)
                .expect("valid");
            let out = c.step(now);
            assert_eq!(out.state, ControllerState::Following, "round {round}");
            assert!(out.command.linear_m_per_s > 0.0);
        }
        // A link loss between two contact statuses also restarts the count.
        c.on_feedback(&BaseFeedback {
            stall_left: stall,
            bumpers,
            ..feedback(now + 2 * MS, Pose2D::default())
        });
        c.on_link_lost();
        c.on_feedback(&BaseFeedback {
            stall_left: stall,
            bumpers,
            ..feedback(now + 3 * MS, Pose2D::default())
        });
        c.on_estimate(estimate((now - T0) / MS + 3, now, 5.0, 0.0), now)
            .expect("valid");
        assert_eq!(c.step(now + 3 * MS).state, ControllerState::Following);
        assert_eq!(c.stats().contacts_unconfirmed, 3);
    }
}

#[test]
fn hardware_estop_and_link_loss_stop_the_robot() {
    let mut c = engaged(FollowConfig::default());
    run_static(&mut c, T0, 20, 5.0, 0.0);
    let now = T0 + 21 * 50 * MS;
    c.on_feedback(&BaseFeedback {
        hardware_estop: true,
        ..feedback(now, Pose2D::default())
    });
    c.on_estimate(estimate((now - T0) / MS, now, 5.0, 0.0), now)
        .expect("valid");
    assert_eq!(c.step(now).reason, Some(StopReason::EstopHardware));

    let mut c = engaged(FollowConfig::default());
    run_static(&mut c, T0, 20, 5.0, 0.0);
    c.on_link_lost();
    let now = T0 + 21 * 50 * MS;
    c.on_estimate(estimate((now - T0) / MS, now, 5.0, 0.0), now)
        .expect("valid");
    let out = c.step(now);
    assert_eq!(out.reason, Some(StopReason::LinkLost));
    assert_eq!(out.command, Twist2D::default());
}

#[test]
fn lost_target_means_searching_and_decelerating() {
    let cfg = FollowConfig::default();
    let mut c = engaged(cfg.clone());
    let out = run_static(&mut c, T0, 40, 5.0, 0.0);
    let mut speed = out.command.linear_m_per_s;
    assert!(speed > 0.3);
    for i in 41..=80u64 {
        let now = T0 + i * 50 * MS;
        c.on_feedback(&feedback(now, Pose2D::default()));
        let mut e = estimate((now - T0) / MS, now, f64::NAN, f64::NAN);
        e.state = TrackState::Lost;
        c.on_estimate(e, now)
            .expect("lost estimates need no position");
        let out = c.step(now);
        assert_eq!(out.state, ControllerState::Searching);
        let v = out.command.linear_m_per_s;
        assert!(v <= speed && speed - v <= cfg.linear_decel_m_per_s2 * 0.05 + 1e-9);
        speed = v;
    }
    assert_eq!(speed, 0.0);
}

#[test]
fn unusable_estimates_are_refused() {
    let mut c = engaged(FollowConfig::default());
    let now = T0 + 2_000 * MS;
    assert!(matches!(
        c.on_estimate(estimate(1, now, f64::NAN, 0.0), now),
        Err(EstimateRejected::Invalid { .. })
    ));
    assert!(matches!(
        c.on_estimate(estimate(1, now, -1.0, 0.0), now),
        Err(EstimateRejected::Invalid { .. })
    ));
    assert!(matches!(
        c.on_estimate(estimate(1, now - 1_600 * MS, 3.0, 0.0), now),
        Err(EstimateRejected::TooOld { .. })
    ));
    assert!(matches!(
        c.on_estimate(estimate(1, now + 1_000 * MS, 3.0, 0.0), now),
        Err(EstimateRejected::FromTheFuture { .. })
    ));
    c.on_estimate(estimate(5, now, 3.0, 0.0), now)
        .expect("valid");
    assert!(matches!(
        c.on_estimate(estimate(4, now, 3.0, 0.0), now),
        Err(EstimateRejected::OutOfOrder { .. })
    ));
    assert_eq!(c.stats().estimates_rejected, 5);
    assert_eq!(c.stats().estimates_accepted, 1);
}

// ------------------------------------------------------------ closed loop

/// A unicycle robot that tracks the command with first-order lag, a person
/// walking a path, and a perception stand-in that reports range and bearing
/// `latency` late at `period`.
struct World {
    robot: Pose2D,
    velocity: Twist2D,
    controller: FollowController,
    pending: std::collections::VecDeque<(u64, TargetEstimate)>,
    sequence: u64,
}

impl World {
    fn new(cfg: FollowConfig) -> Self {
        Self {
            robot: Pose2D::default(),
            velocity: Twist2D::default(),
            controller: engaged(cfg),
            pending: Default::default(),
            sequence: 0,
        }
    }

    /// Runs until `end_ms`; returns the robot-person distances each tick.
    fn run(
        &mut self,
        end_ms: u64,
        latency_ms: u64,
        person: impl Fn(f64) -> (f64, f64),
    ) -> Vec<(f64, f64)> {
        let dt_ms = 20;
        let mut log = Vec::new();
        for tick in 0..end_ms / dt_ms {
            let t_ms = tick * dt_ms;
            let now = T0 + t_ms * MS;
            let t_s = t_ms as f64 / 1000.0;
            // Perception: a frame every 100 ms, answered `latency_ms` later.
            if t_ms % 100 == 0 {
                let (px, py) = person(t_s);
                let (dx, dy) = (px - self.robot.x_m, py - self.robot.y_m);
                let (s, c) = self.robot.theta_rad.sin_cos();
                let (x, y) = (c * dx + s * dy, -s * dx + c * dy);
                self.sequence += 1;
                let mut e = estimate(self.sequence, now, x, (y / x).atan());
                if x <= 0.0 {
                    e.state = TrackState::Lost;
                }
                self.pending.push_back((now + latency_ms * MS, e));
            }
            while self.pending.front().is_some_and(|(due, _)| *due <= now) {
                if let Some((_, e)) = self.pending.pop_front() {
                    let _ = self.controller.on_estimate(e, now);
                }
            }
            self.controller.on_feedback(&BaseFeedback {
                velocity: self.velocity,
                ..feedback(now, self.robot)
            });
            let cmd = self.controller.step(now).command;
            // The base follows the command with its own lag.
            let dt = dt_ms as f64 / 1000.0;
            let a = dt / 0.1;
            self.velocity.linear_m_per_s += a * (cmd.linear_m_per_s - self.velocity.linear_m_per_s);
            self.velocity.angular_rad_per_s +=
                a * (cmd.angular_rad_per_s - self.velocity.angular_rad_per_s);
            self.robot = self.robot.compose(&Pose2D {
                x_m: self.velocity.linear_m_per_s * dt,
                y_m: 0.0,
                theta_rad: self.velocity.angular_rad_per_s * dt,
            });
            let (px, py) = person(t_s);
            log.push((t_s, (px - self.robot.x_m).hypot(py - self.robot.y_m)));
        }
        log
    }
}

/// A person who walks ahead at 0.4 m/s, curving left, then stops at 12 s.
fn walker(t_s: f64) -> (f64, f64) {
    let t = t_s.min(12.0);
    let x = 3.0 + 0.4 * t;
    let y = 0.02 * t * t;
    (x, y)
}

#[test]
fn closed_loop_follows_a_walking_person_at_two_metres() {
    let mut world = World::new(FollowConfig::default());
    let log = world.run(25_000, 300, walker);
    let (_, final_distance) = *log.last().expect("ticks");
    assert!(
        (final_distance - 2.0).abs() < 0.25,
        "ended {final_distance:.2} m from the person"
    );
    // While walking, it stays behind the person at a sensible distance.
    let walking: Vec<f64> = log
        .iter()
        .filter(|(t, _)| *t > 6.0 && *t < 12.0)
        .map(|(_, d)| *d)
        .collect();
    assert!(walking.iter().all(|d| *d > 1.5 && *d < 3.5), "{walking:?}");
}

#[test]
fn latency_compensation_reduces_the_overshoot_when_the_person_stops() {
    let closest = |compensate: bool| {
        let cfg = FollowConfig {
            latency_compensation: compensate,
            predict_target_motion: false,
            ..FollowConfig::default()
        };
        let mut world = World::new(cfg);
        // A long delay makes the effect plain.
        let log = world.run(25_000, 600, walker);
        log.iter()
            .filter(|(t, _)| *t > 12.0)
            .map(|(_, d)| *d)
            .fold(f64::INFINITY, f64::min)
    };
    let with = closest(true);
    let without = closest(false);
    eprintln!("closest approach after the stop, 600 ms latency: compensated {with:.3} m, uncompensated {without:.3} m");
    assert!(
        with > without,
        "closest approach with compensation {with:.3} m, without {without:.3} m"
    );
    assert!(with > 2.0 - 0.15, "compensated run came to {with:.3} m");
}

proptest! {
    #[test]
    fn commands_never_exceed_the_configured_limits(
        inputs in proptest::collection::vec((0.0f64..15.0, -1.5f64..1.5, 0.0f64..2.0, 0u8..6), 1..80)
    ) {
        let cfg = FollowConfig { allow_reverse: true, ..FollowConfig::default() };
        let mut c = engaged(cfg.clone());
        let mut now = T0;
        for (i, (range_m, bearing_rad, sigma, event)) in inputs.into_iter().enumerate() {
            now += 40 * MS;
            c.on_feedback(&feedback(now, Pose2D { x_m: i as f64 * 0.01, ..Pose2D::default() }));
            let mut e = estimate(i as u64, now - 100 * MS, range_m, bearing_rad);
            e.sigma_range_m = sigma;
            let _ = c.on_estimate(e, now);
            match event {
                0 => c.on_server_liveliness(false),
                1 => c.on_server_liveliness(true),
                2 => { c.on_command(&CommandAction::StartFollowing, now); }
                _ => {}
            }
            let out = c.step(now);
            prop_assert!(out.command.linear_m_per_s <= cfg.max_linear_m_per_s + 1e-12);
            prop_assert!(out.command.linear_m_per_s >= -cfg.max_reverse_m_per_s - 1e-12);
            prop_assert!(out.command.angular_rad_per_s.abs() <= cfg.max_angular_rad_per_s + 1e-12);
            if out.state != ControllerState::Following && out.state != ControllerState::Searching {
                prop_assert_eq!(out.command, Twist2D::default());
            }
            if out.target.is_some_and(|t| t.range_m < cfg.target_distance_m) {
                prop_assert!(out.command.linear_m_per_s <= 0.0);
            }
        }
    }
}

#[test]
fn predicting_the_persons_motion_keeps_the_distance_while_walking() {
    let run = |predict: bool| {
        let cfg = FollowConfig {
            predict_target_motion: predict,
            ..FollowConfig::default()
        };
        let mut world = World::new(cfg);
        let log = world.run(25_000, 600, walker);
        let walking: Vec<f64> = log
            .iter()
            .filter(|(t, _)| *t > 6.0 && *t < 12.0)
            .map(|(_, d)| (d - 2.0).abs())
            .collect();
        let mean_error = walking.iter().sum::<f64>() / walking.len() as f64;
        let closest = log
            .iter()
            .filter(|(t, _)| *t > 12.0)
            .map(|(_, d)| *d)
            .fold(f64::INFINITY, f64::min);
        (mean_error, closest)
    };
    let (error_with, closest_with) = run(true);
    let (error_without, closest_without) = run(false);
    eprintln!(
        "600 ms latency, walking 0.4 m/s: mean |distance - 2 m| {error_with:.3} m with prediction, \
         {error_without:.3} m without; closest after the stop {closest_with:.3} / {closest_without:.3} m"
    );
    assert!(error_with < error_without);
    assert!(
        closest_with > 1.8,
        "prediction overshot to {closest_with:.3} m"
    );
}

#[test]
fn speed_feed_forward_trades_walking_lag_for_some_overshoot() {
    let run = |feed_forward: f64| {
        let cfg = FollowConfig {
            speed_feed_forward: feed_forward,
            ..FollowConfig::default()
        };
        let mut world = World::new(cfg);
        let log = world.run(25_000, 600, walker);
        let walking: Vec<f64> = log
            .iter()
            .filter(|(t, _)| *t > 6.0 && *t < 12.0)
            .map(|(_, d)| (d - 2.0).abs())
            .collect();
        let closest = log
            .iter()
            .filter(|(t, _)| *t > 12.0)
            .map(|(_, d)| *d)
            .fold(f64::INFINITY, f64::min);
        (walking.iter().sum::<f64>() / walking.len() as f64, closest)
    };
    let (lag_off, closest_off) = run(0.0);
    let (lag_half, closest_half) = run(0.5);
    eprintln!(
        "600 ms latency: feed-forward 0: walking error {lag_off:.3} m, closest {closest_off:.3} m; \
         0.5: walking error {lag_half:.3} m, closest {closest_half:.3} m"
    );
    assert!(lag_half < lag_off);
    assert!(closest_off > 1.9 && closest_half > 1.8);
}

// ---- issue 17: motion safety

fn coasting(sequence: u64, capture_ns: u64, range_m: f64) -> TargetEstimate {
    TargetEstimate {
        state: TrackState::Coasting,
        range_method: RangeMethod::Predicted,
        ..estimate(sequence, capture_ns, range_m, 0.0)
    }
}

#[test]
fn time_going_back_is_a_safety_stop_until_a_newer_measurement() {
    let mut c = engaged(FollowConfig::default());
    let out = run_static(&mut c, T0, 40, 5.0, 0.0);
    assert!(out.command.linear_m_per_s > 0.3);
    // The control clock itself going back: a stop, not a frozen command.
    let back = T0 + 40 * 50 * MS - 200 * MS;
    c.on_feedback(&feedback(back, Pose2D::default()));
    let out = c.step(back);
    assert_eq!(out.reason, Some(StopReason::ClockBackwards));
    assert_eq!(out.command, Twist2D::default());
    // The agent saw the wall clock step back: same stop, until a
    // measurement captured after it.
    let mut c = engaged(FollowConfig::default());
    run_static(&mut c, T0, 40, 5.0, 0.0);
    let now = T0 + 41 * 50 * MS;
    c.on_clock_backwards(now);
    c.on_feedback(&feedback(now, Pose2D::default()));
    assert_eq!(c.step(now).reason, Some(StopReason::ClockBackwards));
    let later = now + 50 * MS;
    c.on_feedback(&feedback(later, Pose2D::default()));
    c.on_estimate(estimate(100_000, later, 5.0, 0.0), later)
        .expect("valid");
    assert_eq!(c.step(later).state, ControllerState::Following);
}

#[test]
fn a_later_frame_captured_earlier_is_refused_and_stops() {
    let mut c = engaged(FollowConfig::default());
    run_static(&mut c, T0, 20, 5.0, 0.0);
    let now = T0 + 21 * 50 * MS;
    // Sequence goes on, capture time jumps 1 s back: the capturing clock stepped.
    let err = c
        .on_estimate(estimate(1_000_000, now - 1_000 * MS, 5.0, 0.0), now)
        .expect_err("time went back");
    assert!(
        matches!(err, EstimateRejected::TimeWentBack { .. }),
        "{err}"
    );
    c.on_feedback(&feedback(now, Pose2D::default()));
    assert_eq!(c.step(now).reason, Some(StopReason::ClockBackwards));
}

#[test]
fn a_coasting_estimate_steers_but_never_speeds_up() {
    let mut c = engaged(FollowConfig::default());
    let out = run_static(&mut c, T0, 6, 5.0, 0.0);
    let speed = out.command.linear_m_per_s;
    assert!(speed > 0.0 && speed < 0.4, "{speed}");
    // The tracker coasts, claiming the person is far away: a measurement
    // would accelerate the robot, a prediction must not.
    let mut t = T0 + 6 * 50 * MS;
    for i in 0..10 {
        t += 50 * MS;
        c.on_feedback(&feedback(t, Pose2D::default()));
        c.on_estimate(coasting(10_000 + i, t, 9.0), t)
            .expect("valid coasting estimate");
        let out = c.step(t);
        assert_eq!(out.state, ControllerState::Following);
        assert!(
            out.command.linear_m_per_s <= speed + 1e-9,
            "coasting sped up: {} > {speed}",
            out.command.linear_m_per_s
        );
    }
}

#[test]
fn coasting_estimates_do_not_stand_in_for_measurements_for_long() {
    let cfg = FollowConfig::default();
    let mut c = engaged(cfg.clone());
    run_static(&mut c, T0, 20, 5.0, 0.0);
    let last_measurement = T0 + 20 * 50 * MS;
    let mut t = last_measurement;
    let mut stopped_at = None;
    // Fresh messages every 50 ms, all predictions.
    while t < last_measurement + 3_000 * MS {
        t += 50 * MS;
        c.on_feedback(&feedback(t, Pose2D::default()));
        c.on_estimate(coasting((t - T0) / MS, t, 5.0), t)
            .expect("valid");
        let out = c.step(t);
        if out.state == ControllerState::SafetyStop {
            assert_eq!(out.reason, Some(StopReason::MeasurementTooOld));
            assert_eq!(out.command, Twist2D::default());
            stopped_at.get_or_insert(t);
        }
    }
    let stopped_at = stopped_at.expect("a stop on the measurement's age");
    let limit_ns = (cfg.max_measurement_age_s * 1e9) as u64;
    assert!(stopped_at - last_measurement > limit_ns);
    assert!(stopped_at - last_measurement <= limit_ns + 50 * MS);
}

#[test]
fn a_new_run_id_resets_the_order_and_the_old_run_stays_out() {
    let mut c = engaged(FollowConfig::default());
    run_static(&mut c, T0, 4, 5.0, 0.0);
    let now = T0 + 5 * 50 * MS;
    // An old process after a quick restart: one very high sequence number.
    c.on_estimate(estimate(9_000_000, now, 5.0, 0.0), now)
        .expect("valid");
    // The new run counts from 1 again: followed at once.
    let now = now + 50 * MS;
    let fresh = TargetEstimate {
        run_id: 2,
        ..estimate(1, now, 5.0, 0.0)
    };
    c.on_estimate(fresh, now)
        .expect("a new run id starts a new order");
    c.on_feedback(&feedback(now, Pose2D::default()));
    assert_eq!(c.step(now).state, ControllerState::Following);
    // The old run's stragglers cannot take the order back.
    let now = now + 50 * MS;
    let err = c
        .on_estimate(estimate(9_000_001, now, 5.0, 0.0), now)
        .expect_err("retired run");
    assert!(matches!(err, EstimateRejected::RetiredRun { .. }), "{err}");
    // Within the new run, order still holds.
    let err = c
        .on_estimate(
            TargetEstimate {
                run_id: 2,
                ..estimate(0, now, 5.0, 0.0)
            },
            now,
        )
        .expect_err("out of order");
    assert!(matches!(err, EstimateRejected::OutOfOrder { .. }), "{err}");
}

#[test]
fn sip_silence_beyond_two_periods_is_a_safety_stop() {
    let cfg = FollowConfig::default();
    let mut c = engaged(cfg.clone());
    run_static(&mut c, T0, 20, 5.0, 0.0);
    let last_sip = T0 + 20 * 50 * MS;
    // Estimates keep coming; SIPs do not (the link itself is still up).
    let mut t = last_sip;
    let mut stopped_at = None;
    while t < last_sip + 1_000 * MS {
        t += 20 * MS;
        c.on_estimate(estimate((t - T0) / MS, t, 5.0, 0.0), t)
            .expect("valid");
        let out = c.step(t);
        if out.state == ControllerState::SafetyStop {
            assert_eq!(out.reason, Some(StopReason::SipSilence));
            assert_eq!(out.command, Twist2D::default());
            stopped_at.get_or_insert(t);
        }
    }
    let stopped_at = stopped_at.expect("a stop on SIP silence");
    let limit_ns = (cfg.max_sip_silence_s * 1e9) as u64;
    assert!(stopped_at - last_sip > limit_ns && stopped_at - last_sip <= limit_ns + 20 * MS);
    // SIPs back: following resumes.
    t += 20 * MS;
    c.on_feedback(&feedback(t, Pose2D::default()));
    c.on_estimate(estimate((t - T0) / MS, t, 5.0, 0.0), t)
        .expect("valid");
    assert_eq!(c.step(t).state, ControllerState::Following);
}

#[test]
fn only_a_clear_issued_after_the_e_stop_clears_it() {
    let mut c = engaged(FollowConfig::default());
    let issued = 1_700_000_000_000_000_000u64;
    assert_eq!(
        c.on_command_at(&CommandAction::EStop, Some(issued), T0),
        CommandOutcome::Applied
    );
    // A clear from before the e-stop (delayed on the network, or replayed).
    assert!(matches!(
        c.on_command_at(&CommandAction::ClearEStop, Some(issued - 1), T0),
        CommandOutcome::Refused(_)
    ));
    assert!(matches!(
        c.on_command_at(&CommandAction::ClearEStop, Some(issued), T0),
        CommandOutcome::Refused(_)
    ));
    assert_eq!(c.step(T0).state, ControllerState::EStopped);
    // A second e-stop raises the bar.
    c.on_command_at(&CommandAction::EStop, Some(issued + 10), T0);
    assert!(matches!(
        c.on_command_at(&CommandAction::ClearEStop, Some(issued + 5), T0),
        CommandOutcome::Refused(_)
    ));
    assert_eq!(
        c.on_command_at(&CommandAction::ClearEStop, Some(issued + 11), T0),
        CommandOutcome::Applied
    );
    assert_eq!(c.step(T0).state, ControllerState::Idle);
}

#[test]
fn a_released_hardware_e_stop_needs_a_new_start() {
    let mut c = engaged(FollowConfig::default());
    run_static(&mut c, T0, 20, 5.0, 0.0);
    let mut t = T0 + 21 * 50 * MS;
    c.on_feedback(&BaseFeedback {
        hardware_estop: true,
        motors_enabled: false,
        ..feedback(t, Pose2D::default())
    });
    assert_eq!(c.step(t).reason, Some(StopReason::EstopHardware));
    // Released: still stopped, with fresh estimates arriving.
    for _ in 0..10 {
        t += 50 * MS;
        c.on_feedback(&feedback(t, Pose2D::default()));
        c.on_estimate(estimate((t - T0) / MS, t, 5.0, 0.0), t)
            .expect("valid");
        let out = c.step(t);
        assert_eq!(out.reason, Some(StopReason::EstopHardware));
        assert_eq!(out.command, Twist2D::default());
    }
    assert_eq!(
        c.on_command(&CommandAction::StartFollowing, t),
        CommandOutcome::Applied
    );
    t += 50 * MS;
    c.on_feedback(&feedback(t, Pose2D::default()));
    c.on_estimate(estimate((t - T0) / MS, t, 5.0, 0.0), t)
        .expect("valid");
    assert_eq!(c.step(t).state, ControllerState::Following);
}

#[test]
fn a_coasting_estimate_steers_on_the_odometry_frame_not_on_the_servers_drift() {
    let mut c = engaged(FollowConfig::default());
    // Five fixes of a person standing 1.2 m straight ahead.
    let mut now = T0;
    for i in 0..5 {
        now = T0 + i * 200 * MS;
        c.on_feedback(&feedback(now, Pose2D::default()));
        c.on_estimate(estimate(i, now, 1.2, 0.0), now)
            .expect("valid");
        c.step(now);
    }
    // The person steps out of view close in front; meanwhile the robot has
    // turned 0.3 rad to the right. The server's tracker, blind to the
    // turn, coasts the person on to the right of its last fixes.
    let capture = now + 200 * MS;
    let t = capture + 150 * MS;
    c.on_feedback(&feedback(
        t,
        Pose2D {
            x_m: 0.0,
            y_m: 0.0,
            theta_rad: -0.3,
        },
    ));
    let mut drifted = coasting(5, capture, 1.1);
    drifted.bearing_rad = -0.25;
    c.on_estimate(drifted, t).expect("valid");
    let out = c.step(t);
    let target = out.target.expect("still following on the coast");
    // The person stands where they were last seen: 0.3 rad to the left now.
    assert!(target.predicted && target.compensated, "{target:?}");
    assert!((target.bearing_rad - 0.3).abs() < 0.02, "{target:?}");
    assert!((target.range_m - 1.2).abs() < 0.02, "{target:?}");
    assert!((target.measured_bearing_rad + 0.25).abs() < 1e-12);
    // So the robot turns back towards them, not further away.
    assert!(out.command.angular_rad_per_s > 0.0, "{out:?}");
    assert_eq!(out.command.linear_m_per_s, 0.0, "{out:?}");
}
