//! The pursuit in a closed loop: the real [`FollowController`] against a
//! unicycle robot whose wheels follow the command within the firmware's
//! acceleration limits, and a perception stand-in that answers a frame
//! every 200 ms, 150 ms late (the lock-step tests' rate and latency), with
//! a little range noise.

use sf_shared::wire::{
    CommandAction, Pose2D, RangeMethod, StageTimings, TargetEstimate, TrackState, Twist2D,
};

use crate::control::controller::{BaseFeedback, FollowController};
use crate::control::FollowConfig;

const MS: u64 = 1_000_000;
const T0: u64 = 1_700_000_000_000_000_000;

/// What one run gives: per tick `(t_s, true distance, person walking)`.
struct Trace(Vec<(f64, f64, bool)>);

impl Trace {
    fn walking_rmse(&self) -> f64 {
        let errors: Vec<f64> = self
            .0
            .iter()
            .filter(|(_, _, w)| *w)
            .map(|(_, d, _)| (d - 2.0).powi(2))
            .collect();
        (errors.iter().sum::<f64>() / errors.len() as f64).sqrt()
    }

    fn closest_after(&self, t_s: f64) -> f64 {
        self.0
            .iter()
            .filter(|(t, _, _)| *t >= t_s)
            .map(|(_, d, _)| *d)
            .fold(f64::INFINITY, f64::min)
    }

    fn last(&self) -> f64 {
        self.0.last().map_or(f64::NAN, |(_, d, _)| *d)
    }
}

/// Deterministic noise in [-1, 1].
fn noise(i: u64) -> f64 {
    let x = (i.wrapping_mul(2_654_435_761) % 10_007) as f64 / 10_007.0;
    2.0 * x - 1.0
}

/// Runs `end_s` seconds; the person at `person(t)` (and whether walking).
fn run(cfg: FollowConfig, end_s: f64, person: impl Fn(f64) -> ((f64, f64), bool)) -> Trace {
    // The base: the P3-AT's top speed, the rates the controller plans with.
    let (accel, decel) = (cfg.linear_accel_m_per_s2, cfg.linear_decel_m_per_s2);
    let mut c = FollowController::new(cfg);
    c.on_feedback(&BaseFeedback {
        stamp_ns: T0,
        motors_enabled: true,
        ..BaseFeedback::default()
    });
    c.on_server_liveliness(true);
    c.on_command(&CommandAction::StartFollowing, T0);
    let mut robot = Pose2D {
        x_m: 0.5,
        ..Pose2D::default()
    };
    let mut velocity = Twist2D::default();
    let mut pending: std::collections::VecDeque<(u64, TargetEstimate)> = Default::default();
    let mut trace = Vec::new();
    let dt_ms = 10u64;
    let mut sequence = 0;
    for tick in 0..(end_s * 1000.0) as u64 / dt_ms {
        let t_ms = tick * dt_ms;
        let now = T0 + t_ms * MS;
        let t_s = t_ms as f64 / 1000.0;
        let ((px, py), walking) = person(t_s);
        if t_ms.is_multiple_of(200) {
            let (dx, dy) = (px - robot.x_m, py - robot.y_m);
            let (s, co) = robot.theta_rad.sin_cos();
            let (x, y) = (co * dx + s * dy, -s * dx + co * dy);
            sequence += 1;
            let range = x * (1.0 + 0.005 * noise(sequence));
            pending.push_back((
                now + 150 * MS,
                TargetEstimate {
                    robot_id: "r1".into(),
                    run_id: 1,
                    frame_sequence: sequence,
                    capture_ns: now,
                    state: TrackState::Tracking,
                    range_m: range,
                    bearing_rad: y.atan2(x),
                    sigma_range_m: 0.03,
                    sigma_bearing_rad: 0.005,
                    similarity: 0.9,
                    ambiguous: false,
                    range_method: RangeMethod::Keypoints,
                    timings: StageTimings::default(),
                },
            ));
        }
        while pending.front().is_some_and(|(due, _)| *due <= now) {
            if let Some((_, e)) = pending.pop_front() {
                let _ = c.on_estimate(e, now);
            }
        }
        // SIPs every 100 ms.
        if t_ms.is_multiple_of(100) {
            c.on_feedback(&BaseFeedback {
                stamp_ns: now,
                pose: robot,
                velocity,
                motors_enabled: true,
                ..BaseFeedback::default()
            });
        }
        let cmd = if t_ms.is_multiple_of(50) {
            Some(c.step(now).command)
        } else {
            None
        };
        let dt = dt_ms as f64 / 1000.0;
        let target = cmd.unwrap_or(c.command());
        // The wheels: the firmware's acceleration limits, no faster than 0.7 m/s.
        let dv = target.linear_m_per_s.min(0.7) - velocity.linear_m_per_s;
        let limit = if dv > 0.0 { accel * dt } else { decel * dt };
        velocity.linear_m_per_s += dv.clamp(-limit, limit);
        let dw = target.angular_rad_per_s - velocity.angular_rad_per_s;
        velocity.angular_rad_per_s += dw.clamp(-2.0 * dt, 2.0 * dt);
        robot = robot.compose(&Pose2D {
            x_m: velocity.linear_m_per_s * dt,
            y_m: 0.0,
            theta_rad: velocity.angular_rad_per_s * dt,
        });
        trace.push((t_s, (px - robot.x_m).hypot(py - robot.y_m), walking));
    }
    Trace(trace)
}

/// Stands at 2.5 m for 3 s, walks at `speed` until `stop_s`, stands.
fn straight(speed: f64, stop_s: f64) -> impl Fn(f64) -> ((f64, f64), bool) {
    move |t| {
        let walked = (t.min(stop_s) - 3.0).max(0.0);
        ((2.5 + speed * walked, 0.0), t > 3.0 && t < stop_s)
    }
}

#[test]
fn pursuit_keeps_two_metres_at_walking_pace_and_stops_short() {
    let pursuit = run(FollowConfig::default(), 22.0, straight(0.5, 15.0));
    let pid = run(
        FollowConfig {
            pursuit: false,
            speed_feed_forward: 0.0,
            ..FollowConfig::default()
        },
        22.0,
        straight(0.5, 15.0),
    );
    eprintln!(
        "0.5 m/s walk, 5 Hz, 150 ms late: pursuit rmse {:.3} m, closest after the stop {:.3} m, final {:.3} m; \
         PID alone rmse {:.3} m, closest {:.3} m",
        pursuit.walking_rmse(),
        pursuit.closest_after(15.0),
        pursuit.last(),
        pid.walking_rmse(),
        pid.closest_after(15.0),
    );
    assert!(pursuit.walking_rmse() <= 0.25, "{}", pursuit.walking_rmse());
    assert!(pursuit.walking_rmse() < pid.walking_rmse());
    assert!(pursuit.closest_after(15.0) >= 1.6);
    assert!((pursuit.last() - 2.0).abs() <= 0.15, "{}", pursuit.last());
}

#[test]
fn a_person_faster_than_the_robot_is_caught_without_overshoot() {
    let trace = run(FollowConfig::default(), 24.0, straight(1.0, 11.0));
    let widest = trace.0.iter().map(|(_, d, _)| *d).fold(0.0, f64::max);
    eprintln!(
        "1.0 m/s walk: widest gap {widest:.2} m, closest after the stop {:.3} m, final {:.3} m",
        trace.closest_after(11.0),
        trace.last()
    );
    assert!(widest > 4.0, "the robot kept up with 1 m/s?");
    assert!(trace.closest_after(11.0) >= 1.6);
    assert!((trace.last() - 2.0).abs() <= 0.15, "{}", trace.last());
}

#[test]
fn a_person_turning_at_a_brisk_pace_is_followed() {
    // 0.65 m/s: 4 m straight, then a quarter circle of radius 3 m to the left.
    let person = |t: f64| {
        let walked = (t.min(17.0) - 3.0).max(0.0) * 0.65;
        let pos = if walked <= 4.0 {
            (2.5 + walked, 0.0)
        } else {
            let a = ((walked - 4.0) / 3.0).min(std::f64::consts::FRAC_PI_2);
            let extra = (walked - 4.0 - 3.0 * a).max(0.0);
            (6.5 + 3.0 * a.sin(), 3.0 - 3.0 * a.cos() + extra)
        };
        (pos, t > 3.0 && t < 17.0)
    };
    let trace = run(FollowConfig::default(), 24.0, person);
    eprintln!(
        "0.65 m/s with a turn: rmse {:.3} m, closest after the stop {:.3} m, final {:.3} m",
        trace.walking_rmse(),
        trace.closest_after(17.0),
        trace.last()
    );
    assert!(trace.walking_rmse() <= 0.4, "{}", trace.walking_rmse());
    assert!(trace.closest_after(17.0) >= 1.6);
}
