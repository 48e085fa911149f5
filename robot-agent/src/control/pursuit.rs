//! The pursuit law: keep the set distance behind a person who walks.
//!
//! A PID on the distance alone lags a walker by about `v / kp` (0.6 m at
//! 0.5 m/s). Pursuit feeds the person's own motion forward instead:
//!
//! - forward speed = the person's speed along the line of sight (from the
//!   [`TargetMotion`] filter in the odometry frame, so the robot's own motion
//!   is taken out) + the range loop's correction on the distance error;
//! - turn rate = the bearing loop + the person's speed across the line of
//!   sight divided by the range (the rate the line of sight turns at).
//!
//! The feed-forward is weighted by how much the velocity can be trusted:
//! full while the filter's velocity sigma is small and the newest fix is
//! young, fading to nothing when it is old, uncertain (a fresh track, or a
//! fix far from the prediction: a stop or a start reopens the variance),
//! coasting or ambiguous. With weight 0 the controller is the PID of before,
//! under the same safety rules.
//!
//! The stop plan: whatever the feed-forward says, the forward speed is
//! capped so that the robot can still stop `min_stop_distance_m` short of
//! the person if the person stopped right after the newest frame was taken:
//! the person's unseen travel over the measured latency is taken off the
//! gap, and the robot needs `v * reaction + v^2 / (2 * decel)` to stop,
//! with the controller's deceleration limit.
//!
//! Pure: every input carries its own time.

use super::target_motion::{MotionState, MotionTuning, TargetMotion};

/// Settings of the pursuit law (from [`super::FollowConfig`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PursuitParams {
    /// Gain on the person's speed (1 = match it).
    pub feed_forward_gain: f64,
    /// Closest the robot may come when the person stops, metres.
    pub min_stop_distance_m: f64,
    /// Deceleration the stop is planned with, m/s^2.
    pub decel_m_per_s2: f64,
    /// Time from a stop being visible in a frame to the robot braking,
    /// beyond the measured latency (the filter needs a fix or two; the base
    /// answers a SIP later), seconds.
    pub stop_reaction_s: f64,
    /// Velocity sigma up to which the feed-forward has full weight, m/s.
    pub sigma_full_m_per_s: f64,
    /// Velocity sigma from which it has none, m/s.
    pub sigma_zero_m_per_s: f64,
    /// Age of the newest fix (capture to now) up to which it has full weight, s.
    pub fade_after_s: f64,
    /// Age from which it has none, s.
    pub zero_after_s: f64,
    /// How far short of the set distance the robot may end after a sudden
    /// stop (it does not back up), metres: while the person walks the robot
    /// keeps the rest of its expected stopping travel as extra distance.
    pub stop_allowance_m: f64,
}

/// What the estimate says about itself, beyond its position.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EstimateFlags {
    /// The tracker predicts instead of measuring.
    pub coasting: bool,
    /// The best and the runner-up candidate were too close to tell apart.
    pub ambiguous: bool,
}

/// The pursuit terms of one control tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PursuitOutput {
    /// Weight of the feed-forward, 0..1.
    pub weight: f64,
    /// Forward speed fed forward, m/s (weighted).
    pub forward_m_per_s: f64,
    /// Turn rate fed forward, rad/s (weighted).
    pub turn_rad_per_s: f64,
    /// Highest forward speed from which the robot still stops in time, m/s.
    pub stop_cap_m_per_s: f64,
    /// Highest forward speed while closer than the set distance: never
    /// faster than the person walks away (0 without a trusted velocity).
    pub below_goal_max_m_per_s: f64,
    /// The person's speed along the line of sight (away positive), m/s,
    /// unweighted; 0 without a track.
    pub los_speed_m_per_s: f64,
    /// Extra distance to keep while the person walks, metres: what the robot
    /// would travel after a sudden stop (unseen for the latency and one
    /// frame interval, then braking), less the allowance.
    pub goal_offset_m: f64,
}

/// From this speed along the line of sight on, the person counts as walking
/// (for [`PursuitOutput::walking_weight`]), m/s.
pub const WALKING_SPEED_M_PER_S: f64 = 0.2;

impl PursuitOutput {
    /// The feed-forward weight times how surely the person walks (0 for one
    /// standing still, rising to the weight at [`WALKING_SPEED_M_PER_S`]).
    pub fn walking_weight(&self) -> f64 {
        self.weight * (self.los_speed_m_per_s.abs() / WALKING_SPEED_M_PER_S).min(1.0)
    }
}

/// Smoothing of the measured latency and frame interval (fraction of each
/// new sample).
const LATENCY_SMOOTHING: f64 = 0.2;
/// Longest fix interval that counts (a gap is not a frame rate), seconds.
const MAX_INTERVAL_S: f64 = 1.0;

/// The pursuit state: the person's motion and the measured latency.
#[derive(Debug, Clone, PartialEq)]
pub struct Pursuit {
    motion: TargetMotion,
    latency_s: Option<f64>,
    /// Smoothed interval between fixes, seconds.
    interval_s: Option<f64>,
}

impl Pursuit {
    /// Nothing known yet.
    pub fn new(tuning: MotionTuning) -> Self {
        Self {
            motion: TargetMotion::new(tuning),
            latency_s: None,
            interval_s: None,
        }
    }

    /// Forgets the person's motion (lost target, odometry restarted); the
    /// latency is kept.
    pub fn reset(&mut self) {
        self.motion.reset();
    }

    /// The measured capture-to-receive latency (smoothed), seconds.
    pub fn latency_s(&self) -> Option<f64> {
        self.latency_s
    }

    /// An estimate arrived: its capture-to-receive latency counts.
    pub fn on_received(&mut self, capture_ns: u64, received_ns: u64) {
        let sample = received_ns.saturating_sub(capture_ns) as f64 / 1e9;
        self.latency_s = Some(match self.latency_s {
            Some(l) => l + LATENCY_SMOOTHING * (sample - l),
            None => sample,
        });
    }

    /// A measured position of the person in the odometry frame at
    /// `capture_ns`, seen from the robot at `(robot_x_m, robot_y_m)`, with
    /// the fix's range and bearing sigmas.
    #[allow(clippy::too_many_arguments)]
    pub fn on_fix(
        &mut self,
        capture_ns: u64,
        x_m: f64,
        y_m: f64,
        robot_x_m: f64,
        robot_y_m: f64,
        sigma_range_m: f64,
        sigma_bearing_rad: f64,
    ) {
        if let Some(last) = self.motion.last_fix_ns().filter(|t| capture_ns > *t) {
            let sample = ((capture_ns - last) as f64 / 1e9).min(MAX_INTERVAL_S);
            self.interval_s = Some(match self.interval_s {
                Some(i) => i + LATENCY_SMOOTHING * (sample - i),
                None => sample,
            });
        }
        let (dx, dy) = (x_m - robot_x_m, y_m - robot_y_m);
        let range = dx.hypot(dy);
        let los = dy.atan2(dx);
        self.motion.update(
            capture_ns,
            x_m,
            y_m,
            sigma_range_m,
            sigma_bearing_rad * range,
            los,
        );
    }

    /// Capture time of the newest fix, if the filter has one.
    pub fn last_fix_ns(&self) -> Option<u64> {
        self.motion.last_fix_ns()
    }

    /// The filtered motion at `now_ns`.
    pub fn motion_at(&self, now_ns: u64) -> Option<MotionState> {
        self.motion.state_at(now_ns)
    }

    /// The pursuit terms at `now_ns` for a target at `range_m`/`bearing_rad`
    /// in the robot's frame now, the robot heading `heading_rad` in the
    /// odometry frame.
    pub fn plan(
        &self,
        params: &PursuitParams,
        now_ns: u64,
        range_m: f64,
        bearing_rad: f64,
        heading_rad: f64,
        flags: EstimateFlags,
    ) -> PursuitOutput {
        let motion = self.motion.state_at(now_ns);
        let latency_s = self.latency_s.unwrap_or(0.0);
        let (los_speed, lateral_speed) = match motion {
            Some(m) => {
                // The person's velocity in the robot's frame, split along and
                // across the line of sight.
                let direction = heading_rad + bearing_rad;
                let (s, c) = direction.sin_cos();
                (
                    m.vx_m_per_s * c + m.vy_m_per_s * s,
                    -m.vx_m_per_s * s + m.vy_m_per_s * c,
                )
            }
            None => (0.0, 0.0),
        };
        let weight = match motion {
            Some(m) if !flags.coasting && !flags.ambiguous => {
                ramp_down(
                    m.sigma_v_m_per_s,
                    params.sigma_full_m_per_s,
                    params.sigma_zero_m_per_s,
                ) * ramp_down(m.age_s, params.fade_after_s, params.zero_after_s)
            }
            _ => 0.0,
        };
        let gain = params.feed_forward_gain;
        let forward = weight * gain * los_speed;
        let turn = if range_m > 0.1 {
            weight * gain * lateral_speed / range_m
        } else {
            0.0
        };
        // Unseen travel: the person may have stopped just after the newest
        // frame, so they may be up to their speed times the age of that
        // frame behind where the prediction puts them.
        let unseen_s = motion.map_or(latency_s, |m| m.age_s.max(latency_s));
        let gap_m = range_m - params.min_stop_distance_m - los_speed.max(0.0) * unseen_s;
        // A sudden stop is seen a latency and up to one frame interval
        // late; then the robot brakes.
        let v = (weight * los_speed).max(0.0);
        let unseen_travel_s = latency_s + self.interval_s.unwrap_or(0.0);
        let stopping_m = if params.decel_m_per_s2 > 0.0 {
            v * unseen_travel_s + v * v / (2.0 * params.decel_m_per_s2)
        } else {
            0.0
        };
        PursuitOutput {
            goal_offset_m: (stopping_m - params.stop_allowance_m).max(0.0),
            weight,
            forward_m_per_s: forward,
            turn_rad_per_s: turn,
            stop_cap_m_per_s: stopping_speed(gap_m, params.decel_m_per_s2, params.stop_reaction_s),
            below_goal_max_m_per_s: forward.max(0.0),
            los_speed_m_per_s: los_speed,
        }
    }
}

/// 1 up to `full`, 0 from `zero`, linear between (0 for a non-finite value).
fn ramp_down(value: f64, full: f64, zero: f64) -> f64 {
    if !value.is_finite() {
        0.0
    } else if value <= full {
        1.0
    } else if value >= zero || zero <= full {
        0.0
    } else {
        (zero - value) / (zero - full)
    }
}

/// The highest speed from which the robot stops within `gap_m`: reacting
/// for `reaction_s` at that speed, then braking at `decel`:
/// `v * t + v^2 / (2 a) = gap`.
pub fn stopping_speed(gap_m: f64, decel_m_per_s2: f64, reaction_s: f64) -> f64 {
    if gap_m.is_nan() || gap_m <= 0.0 || decel_m_per_s2.is_nan() || decel_m_per_s2 <= 0.0 {
        return 0.0;
    }
    let t = reaction_s.max(0.0);
    let a = decel_m_per_s2;
    a * (-t + (t * t + 2.0 * gap_m / a).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;
    const T0: u64 = 1_700_000_000 * S;

    fn params() -> PursuitParams {
        PursuitParams {
            feed_forward_gain: 1.0,
            min_stop_distance_m: 1.6,
            decel_m_per_s2: 1.0,
            stop_reaction_s: 0.3,
            sigma_full_m_per_s: 0.25,
            sigma_zero_m_per_s: 0.5,
            fade_after_s: 0.6,
            zero_after_s: 1.2,
            stop_allowance_m: 0.08,
        }
    }

    /// A person walking away along x at 0.5 m/s, fixes at 5 Hz, 0.15 s late,
    /// the robot keeping 2 m behind.
    fn walking(until_s: f64) -> Pursuit {
        let mut p = Pursuit::new(MotionTuning::default());
        let mut t = 0.0;
        while t <= until_s + 1e-9 {
            let capture = T0 + (t * 1e9) as u64;
            let x = 2.0 + 0.5 * t;
            p.on_received(capture, capture + 150_000_000);
            p.on_fix(capture, x, 0.0, x - 2.0, 0.0, 0.03, 0.005);
            t += 0.2;
        }
        p
    }

    #[test]
    fn stopping_speed_solves_the_stop() {
        let v = stopping_speed(0.4, 1.0, 0.3);
        assert!((v * 0.3 + v * v / 2.0 - 0.4).abs() < 1e-9, "{v}");
        assert_eq!(stopping_speed(-0.1, 1.0, 0.3), 0.0);
        assert_eq!(stopping_speed(0.5, 0.0, 0.3), 0.0);
        assert_eq!(stopping_speed(f64::NAN, 1.0, 0.3), 0.0);
        // No reaction time: v^2 = 2 a d.
        assert!((stopping_speed(0.5, 1.0, 0.0) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_steady_walker_is_fed_forward_at_its_speed() {
        let p = walking(6.0);
        let now = T0 + (6.15 * 1e9) as u64;
        let out = p.plan(&params(), now, 2.0, 0.0, 0.0, EstimateFlags::default());
        assert!(out.weight > 0.95, "{out:?}");
        assert!((out.forward_m_per_s - 0.5).abs() < 0.05, "{out:?}");
        assert!(out.turn_rad_per_s.abs() < 0.02, "{out:?}");
        // At 2 m the robot may still keep pace and stop short of 1.6 m.
        assert!(out.stop_cap_m_per_s > 0.5, "{out:?}");
        assert!(out.below_goal_max_m_per_s > 0.45, "{out:?}");
        assert!((p.latency_s().expect("measured") - 0.15).abs() < 1e-9);
    }

    #[test]
    fn the_feed_forward_fades_when_coasting_ambiguous_or_old() {
        let p = walking(6.0);
        let now = T0 + (6.15 * 1e9) as u64;
        for flags in [
            EstimateFlags {
                coasting: true,
                ..EstimateFlags::default()
            },
            EstimateFlags {
                ambiguous: true,
                ..EstimateFlags::default()
            },
        ] {
            let out = p.plan(&params(), now, 2.0, 0.0, 0.0, flags);
            assert_eq!(out.weight, 0.0, "{flags:?}");
            assert_eq!(out.forward_m_per_s, 0.0);
            assert_eq!(out.below_goal_max_m_per_s, 0.0);
        }
        let old = p.plan(
            &params(),
            now + 2 * S,
            2.0,
            0.0,
            0.0,
            EstimateFlags::default(),
        );
        assert_eq!(old.weight, 0.0, "{old:?}");
        // A person walking away unseen for 2 s may be that much closer
        // than predicted: the stop plan leaves no room to drive.
        assert_eq!(old.stop_cap_m_per_s, 0.0, "{old:?}");
        let fresh = Pursuit::new(MotionTuning::default());
        let none = fresh.plan(&params(), now, 3.0, 0.0, 0.0, EstimateFlags::default());
        assert_eq!(none.weight, 0.0);
        assert!(none.stop_cap_m_per_s > 0.5);
    }

    #[test]
    fn a_stop_drops_the_feed_forward_within_a_few_fixes() {
        let mut p = walking(6.0);
        // The person stops at 6 s: fixes stay at x = 5 m.
        let mut weights = Vec::new();
        for i in 1..=4u64 {
            let capture = T0 + 6 * S + i * 200_000_000;
            p.on_fix(capture, 5.0, 0.0, 3.0, 0.0, 0.03, 0.005);
            let out = p.plan(
                &params(),
                capture + 150_000_000,
                2.0,
                0.0,
                0.0,
                EstimateFlags::default(),
            );
            weights.push(out.forward_m_per_s);
        }
        eprintln!("feed-forward at the fixes after a stop from 0.5 m/s: {weights:.3?} m/s");
        assert!(weights[1] < 0.25, "{weights:?}");
        assert!(weights[3] < 0.1, "{weights:?}");
    }

    #[test]
    fn a_sideways_walker_turns_the_robot() {
        let mut p = Pursuit::new(MotionTuning::default());
        for i in 0..30u64 {
            let t = i as f64 * 0.2;
            let capture = T0 + i * 200_000_000;
            p.on_fix(capture, 3.0, 0.4 * t, 0.0, 0.0, 0.03, 0.005);
        }
        let now = T0 + 29 * 200_000_000;
        let range = 3.0_f64.hypot(0.4 * 5.8);
        let bearing = (0.4 * 5.8_f64).atan2(3.0);
        let out = p.plan(
            &params(),
            now,
            range,
            bearing,
            0.0,
            EstimateFlags::default(),
        );
        // Across the line of sight: 0.4 m/s * cos(bearing) / range.
        let expected = 0.4 * bearing.cos() / range;
        assert!(
            (out.turn_rad_per_s - expected).abs() < 0.03,
            "{out:?} vs {expected}"
        );
        assert!(out.turn_rad_per_s > 0.0);
    }

    #[test]
    fn ramp_is_continuous() {
        assert_eq!(ramp_down(0.05, 0.1, 0.3), 1.0);
        assert!((ramp_down(0.2, 0.1, 0.3) - 0.5).abs() < 1e-12);
        assert_eq!(ramp_down(0.3, 0.1, 0.3), 0.0);
        assert_eq!(ramp_down(f64::NAN, 0.1, 0.3), 0.0);
    }
}

#[cfg(test)]
#[path = "pursuit_loop_tests.rs"]
mod loop_tests;
