//! Gains, limits and timeouts of the follow controller (`[follow]` in
//! `agent.toml`). Every key has a default; [`Validate`] names the key of a
//! value out of range.

use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate};

/// Gains of one PID loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Proportional gain (output units per error unit).
    pub kp: f64,
    /// Integral gain (output units per error unit-second).
    pub ki: f64,
    /// Derivative gain (output units per error unit per second).
    pub kd: f64,
    /// Bound on the integrator, error unit-seconds (anti-windup).
    pub integral_limit: f64,
    /// Time constant of the derivative's low-pass filter, seconds (0 = none).
    #[serde(default)]
    pub derivative_filter_s: f64,
}

impl PidGains {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "kp", self.kp, 0.0, 100.0)?;
        check_range(prefix, "ki", self.ki, 0.0, 100.0)?;
        check_range(prefix, "kd", self.kd, 0.0, 100.0)?;
        check_range(prefix, "integral_limit", self.integral_limit, 0.0, 100.0)?;
        check_range(
            prefix,
            "derivative_filter_s",
            self.derivative_filter_s,
            0.0,
            10.0,
        )
    }
}

/// The follow controller's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FollowConfig {
    /// Distance to keep to the person, metres.
    pub target_distance_m: f64,
    /// Range errors within this band are treated as zero (no creeping), metres.
    pub range_dead_band_m: f64,
    /// Bearing errors within this band are treated as zero, radians.
    pub bearing_dead_band_rad: f64,
    /// Forward speed from range error (m/s per m).
    pub range_pid: PidGains,
    /// Turn rate from bearing (rad/s per rad).
    pub bearing_pid: PidGains,
    /// Forward speed limit, m/s. Never exceeded, whatever else happens.
    pub max_linear_m_per_s: f64,
    /// Turn rate limit, rad/s. Never exceeded.
    pub max_angular_rad_per_s: f64,
    /// Back away from a person who comes closer than the target distance
    /// (at most `max_reverse_m_per_s`); off by default: the robot only stops.
    pub allow_reverse: bool,
    /// Reverse speed limit when `allow_reverse`, m/s.
    pub max_reverse_m_per_s: f64,
    /// Forward acceleration limit, m/s^2.
    pub linear_accel_m_per_s2: f64,
    /// Forward deceleration limit in normal following, m/s^2.
    pub linear_decel_m_per_s2: f64,
    /// Turn-rate acceleration (and deceleration) limit, rad/s^2.
    pub angular_accel_rad_per_s2: f64,
    /// Above this |bearing| the robot stops advancing and turns in place, radians.
    pub turn_in_place_rad: f64,
    /// Range sigma at which the forward gain is halved, metres: the gain is
    /// scaled by `1 / (1 + (sigma / sigma_range_soft_m)^2)`.
    pub sigma_range_soft_m: f64,
    /// Floor of that scale, so an uncertain but real target is still followed.
    pub min_forward_gain_scale: f64,
    /// With no fresh estimate for this long, the robot is stopped (safety
    /// stop), seconds.
    pub estimate_timeout_s: f64,
    /// From this estimate age on the speed limit ramps down linearly, to zero
    /// at `estimate_timeout_s`, seconds.
    pub estimate_slowdown_after_s: f64,
    /// Estimates whose frame was captured longer ago than this are ignored, seconds.
    pub max_estimate_latency_s: f64,
    /// Move each estimate into the robot's current frame with the odometry
    /// between its capture and now.
    pub latency_compensation: bool,
    /// Also predict the person's own motion over the latency, from the
    /// velocity of their odometry-frame positions (low-pass filtered).
    pub predict_target_motion: bool,
    /// Time constant of that velocity filter, seconds.
    pub target_velocity_filter_s: f64,
    /// Longest prediction of the person's motion, seconds.
    pub max_prediction_s: f64,
    /// Gain on the person's speed fed forward into the forward command (and
    /// their lateral speed into the turn rate): 1 matches it, 0 = pure PID.
    /// With `pursuit` the speed comes from the target-motion filter, without
    /// it from the low-pass velocity (`predict_target_motion`).
    pub speed_feed_forward: f64,
    /// Pursuit (control/pursuit.rs): feed-forward from a Kalman filter of the
    /// person's motion in the odometry frame, weighted by its confidence, and
    /// a stop plan that keeps `min_stop_distance_m`.
    pub pursuit: bool,
    /// Closest the robot may come to a person who stops, metres (the stop
    /// plan caps the forward speed so that it can still brake in time).
    pub min_stop_distance_m: f64,
    /// Time from a stop being visible in a frame to the robot braking, on
    /// top of the measured latency, seconds.
    pub stop_reaction_s: f64,
    /// Spectral density of the person's acceleration in the motion filter,
    /// m^2/s^3.
    pub target_accel_noise_m2_per_s3: f64,
    /// Velocity sigma up to which the feed-forward has full weight, m/s.
    pub feed_forward_sigma_full_m_per_s: f64,
    /// Velocity sigma from which the feed-forward has no weight, m/s.
    pub feed_forward_sigma_zero_m_per_s: f64,
    /// Age of the newest measurement (capture to now) up to which the
    /// feed-forward has full weight, seconds.
    pub feed_forward_fade_after_s: f64,
    /// Age from which it has none, seconds.
    pub feed_forward_zero_after_s: f64,
    /// How far short of `target_distance_m` the robot may end when the person
    /// stops suddenly, metres (it does not back up): while the person walks
    /// the robot keeps the rest of its expected stopping travel (latency and
    /// one frame interval unseen, then braking) as extra distance.
    pub stop_allowance_m: f64,
    /// Forward offset of the camera rig from the robot's turning centre, metres.
    pub camera_forward_offset_m: f64,
    /// While searching, turn towards the side the target was last seen at this
    /// rate, rad/s (0 = hold still).
    pub search_turn_rad_per_s: f64,
    /// Drive only while the perception server's liveliness token is present.
    pub require_server_liveliness: bool,
    /// Oldest real measurement (a `tracking` estimate) a coasting estimate
    /// may still be followed on, seconds; beyond it a safety stop
    /// (`measurement_too_old`). The tracker coasts for up to 2 s, so the
    /// estimate timeout alone bounds only the message's age.
    pub max_measurement_age_s: f64,
    /// Longest gap between base statuses (SIPs) before a safety stop
    /// (`sip_silence`), seconds: two 100 ms SIP periods plus 50 ms of
    /// scheduling jitter. Without SIPs the stall, bumper and e-stop bits are
    /// unseen, even while other packets keep the link up.
    pub max_sip_silence_s: f64,
}

impl Default for FollowConfig {
    fn default() -> Self {
        Self {
            target_distance_m: 2.0,
            range_dead_band_m: 0.1,
            bearing_dead_band_rad: 0.02,
            range_pid: PidGains {
                kp: 0.8,
                ki: 0.05,
                kd: 0.0,
                integral_limit: 1.0,
                derivative_filter_s: 0.2,
            },
            bearing_pid: PidGains {
                kp: 1.5,
                ki: 0.0,
                kd: 0.05,
                integral_limit: 0.5,
                derivative_filter_s: 0.2,
            },
            // The P3-AT's published top speed (ARIA's p3at.p TransVelMax
            // 700 mm/s; its absolute cap, 1200 mm/s, is for other loads):
            // a walker at 0.5-0.65 m/s is matched with room to close a gap.
            max_linear_m_per_s: 0.7,
            max_angular_rad_per_s: 1.0,
            allow_reverse: false,
            max_reverse_m_per_s: 0.2,
            // Above the firmware's default 300 mm/s^2 (slow to re-close a
            // gap after a restart), inside its TransAccelTop of 1000 mm/s^2.
            // The wheels must be set to match (`[pioneer]` SETA rates;
            // `scene run` does it for the simulated robot when unset).
            linear_accel_m_per_s2: 0.5,
            // TransAccelTop, the firmware's firmest braking: the pursuit's
            // stop plan counts on it (deploy/config/agent.toml sets
            // trans_decel_mm_per_s2 = 1000 on the robot).
            linear_decel_m_per_s2: 1.0,
            angular_accel_rad_per_s2: 2.0,
            turn_in_place_rad: 0.35,
            sigma_range_soft_m: 0.3,
            min_forward_gain_scale: 0.25,
            estimate_timeout_s: 0.5,
            estimate_slowdown_after_s: 0.25,
            max_estimate_latency_s: 1.5,
            latency_compensation: true,
            predict_target_motion: true,
            target_velocity_filter_s: 0.5,
            max_prediction_s: 0.5,
            speed_feed_forward: 1.0,
            pursuit: true,
            min_stop_distance_m: 1.6,
            stop_reaction_s: 0.3,
            target_accel_noise_m2_per_s3: 0.1,
            feed_forward_sigma_full_m_per_s: 0.25,
            feed_forward_sigma_zero_m_per_s: 0.5,
            feed_forward_fade_after_s: 0.6,
            feed_forward_zero_after_s: 1.2,
            stop_allowance_m: 0.08,
            camera_forward_offset_m: 0.0,
            search_turn_rad_per_s: 0.0,
            require_server_liveliness: true,
            max_measurement_age_s: 1.5,
            max_sip_silence_s: 0.25,
        }
    }
}

impl Validate for FollowConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(
            prefix,
            "target_distance_m",
            self.target_distance_m,
            0.3,
            10.0,
        )?;
        check_range(
            prefix,
            "range_dead_band_m",
            self.range_dead_band_m,
            0.0,
            2.0,
        )?;
        check_range(
            prefix,
            "bearing_dead_band_rad",
            self.bearing_dead_band_rad,
            0.0,
            0.5,
        )?;
        self.range_pid.validate(&key_path(prefix, "range_pid"))?;
        self.bearing_pid
            .validate(&key_path(prefix, "bearing_pid"))?;
        // The P3-AT tops out near 1.2 m/s and 300 deg/s.
        check_range(
            prefix,
            "max_linear_m_per_s",
            self.max_linear_m_per_s,
            0.0,
            1.2,
        )?;
        check_range(
            prefix,
            "max_angular_rad_per_s",
            self.max_angular_rad_per_s,
            0.0,
            5.0,
        )?;
        check_range(
            prefix,
            "max_reverse_m_per_s",
            self.max_reverse_m_per_s,
            0.0,
            self.max_linear_m_per_s.max(0.0),
        )?;
        check_range(
            prefix,
            "linear_accel_m_per_s2",
            self.linear_accel_m_per_s2,
            0.01,
            5.0,
        )?;
        check_range(
            prefix,
            "linear_decel_m_per_s2",
            self.linear_decel_m_per_s2,
            0.01,
            10.0,
        )?;
        check_range(
            prefix,
            "angular_accel_rad_per_s2",
            self.angular_accel_rad_per_s2,
            0.01,
            20.0,
        )?;
        check_range(
            prefix,
            "turn_in_place_rad",
            self.turn_in_place_rad,
            0.05,
            3.2,
        )?;
        check_range(
            prefix,
            "sigma_range_soft_m",
            self.sigma_range_soft_m,
            0.01,
            10.0,
        )?;
        check_range(
            prefix,
            "min_forward_gain_scale",
            self.min_forward_gain_scale,
            0.0,
            1.0,
        )?;
        check_range(
            prefix,
            "estimate_timeout_s",
            self.estimate_timeout_s,
            0.05,
            10.0,
        )?;
        check_range(
            prefix,
            "estimate_slowdown_after_s",
            self.estimate_slowdown_after_s,
            0.0,
            self.estimate_timeout_s,
        )?;
        check_range(
            prefix,
            "max_estimate_latency_s",
            self.max_estimate_latency_s,
            0.01,
            30.0,
        )?;
        check_range(
            prefix,
            "target_velocity_filter_s",
            self.target_velocity_filter_s,
            0.0,
            10.0,
        )?;
        check_range(prefix, "max_prediction_s", self.max_prediction_s, 0.0, 2.0)?;
        check_range(
            prefix,
            "speed_feed_forward",
            self.speed_feed_forward,
            0.0,
            1.5,
        )?;
        check_range(
            prefix,
            "min_stop_distance_m",
            self.min_stop_distance_m,
            0.3,
            self.target_distance_m,
        )?;
        check_range(prefix, "stop_reaction_s", self.stop_reaction_s, 0.0, 2.0)?;
        check_range(
            prefix,
            "target_accel_noise_m2_per_s3",
            self.target_accel_noise_m2_per_s3,
            0.001,
            100.0,
        )?;
        check_range(
            prefix,
            "feed_forward_sigma_full_m_per_s",
            self.feed_forward_sigma_full_m_per_s,
            0.0,
            5.0,
        )?;
        check_range(
            prefix,
            "feed_forward_sigma_zero_m_per_s",
            self.feed_forward_sigma_zero_m_per_s,
            self.feed_forward_sigma_full_m_per_s,
            5.0,
        )?;
        check_range(
            prefix,
            "feed_forward_fade_after_s",
            self.feed_forward_fade_after_s,
            0.0,
            10.0,
        )?;
        check_range(prefix, "stop_allowance_m", self.stop_allowance_m, 0.0, 2.0)?;
        check_range(
            prefix,
            "feed_forward_zero_after_s",
            self.feed_forward_zero_after_s,
            self.feed_forward_fade_after_s,
            10.0,
        )?;
        check_range(
            prefix,
            "camera_forward_offset_m",
            self.camera_forward_offset_m,
            -1.0,
            1.0,
        )?;
        check_range(
            prefix,
            "search_turn_rad_per_s",
            self.search_turn_rad_per_s,
            0.0,
            self.max_angular_rad_per_s.max(0.0),
        )?;
        check_range(
            prefix,
            "max_measurement_age_s",
            self.max_measurement_age_s,
            0.05,
            10.0,
        )?;
        check_range(
            prefix,
            "max_sip_silence_s",
            self.max_sip_silence_s,
            0.05,
            10.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::config::from_toml_str;

    #[test]
    fn defaults_are_valid_and_keep_two_metres() {
        let cfg: FollowConfig = from_toml_str("", "test").expect("defaults");
        assert_eq!(cfg.target_distance_m, 2.0);
        assert_eq!(cfg.estimate_timeout_s, 0.5);
        assert!(!cfg.allow_reverse);
    }

    #[test]
    fn out_of_range_names_the_nested_key() {
        let err = from_toml_str::<FollowConfig>(
            "[range_pid]\nkp = -1.0\nki = 0.0\nkd = 0.0\nintegral_limit = 1.0\n",
            "test",
        )
        .expect_err("negative gain");
        assert!(err.to_string().contains("range_pid.kp"), "{err}");
    }

    #[test]
    fn slowdown_after_the_timeout_is_refused() {
        let err = from_toml_str::<FollowConfig>(
            "estimate_timeout_s = 0.5\nestimate_slowdown_after_s = 0.8\n",
            "test",
        )
        .expect_err("slowdown after timeout");
        assert!(
            err.to_string().contains("estimate_slowdown_after_s"),
            "{err}"
        );
    }

    #[test]
    fn speed_above_the_platform_is_refused() {
        let err = from_toml_str::<FollowConfig>("max_linear_m_per_s = 3.0\n", "test")
            .expect_err("too fast");
        assert!(err.to_string().contains("max_linear_m_per_s"), "{err}");
    }

    #[test]
    fn unknown_key_is_refused() {
        assert!(from_toml_str::<FollowConfig>("target_distance = 2.0\n", "test").is_err());
    }
}
