//! What the report could not see before: how smoothly the robot moved
//! (its speed and turn-rate profile, acceleration and jerk) and whether,
//! and for how long, the target was out of the cameras' view.
//!
//! Pure functions over plain slices of samples, so they serve whichever
//! recording the samples come from: [`MotionSample`] per frame from the
//! truth (time, true speed, true heading) and `(t_s, visible)` per frame for
//! the target.

use serde::{Deserialize, Serialize};
use sf_shared::se2::angle_between_rad;

/// The robot's true motion at one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionSample {
    /// Scenario time, seconds.
    pub t_s: f64,
    /// Forward speed, m/s.
    pub speed_mps: f64,
    /// Heading, radians (any branch: differences are unwrapped).
    pub heading_rad: f64,
}

/// Largest absolute value and root mean square of one signal.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Largest absolute value.
    pub max: f64,
    /// Root mean square.
    pub rms: f64,
}

impl Spread {
    /// Of `values` (zero when there are none).
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let max = values.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let rms = (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt();
        Self { max, rms }
    }
}

/// The robot's motion profile over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MotionProfile {
    /// Forward speed, m/s.
    pub speed_mps: Spread,
    /// Forward acceleration, m/s^2.
    pub accel_mps2: Spread,
    /// Forward jerk, d(accel)/dt, m/s^3.
    pub jerk_mps3: Spread,
    /// Turn rate, rad/s.
    pub turn_rad_per_s: Spread,
    /// Turn acceleration, rad/s^2.
    pub turn_accel_rad_per_s2: Spread,
    /// Turn jerk, rad/s^3.
    pub turn_jerk_rad_per_s3: Spread,
}

/// Finite-difference derivative of `(t, value)` samples: one value per
/// consecutive pair, at the pair's mid-time. Pairs with no time between
/// them are skipped.
pub fn derivative(samples: &[(f64, f64)]) -> Vec<(f64, f64)> {
    samples
        .windows(2)
        .filter_map(|w| {
            let dt = w[1].0 - w[0].0;
            (dt > 1e-9).then(|| ((w[0].0 + w[1].0) / 2.0, (w[1].1 - w[0].1) / dt))
        })
        .collect()
}

/// Turn rate between consecutive samples, rad/s, at the mid-times.
pub fn turn_rates(samples: &[MotionSample]) -> Vec<(f64, f64)> {
    samples
        .windows(2)
        .filter_map(|w| {
            let dt = w[1].t_s - w[0].t_s;
            (dt > 1e-9).then(|| {
                (
                    (w[0].t_s + w[1].t_s) / 2.0,
                    angle_between_rad(w[0].heading_rad, w[1].heading_rad) / dt,
                )
            })
        })
        .collect()
}

fn values(samples: &[(f64, f64)]) -> Vec<f64> {
    samples.iter().map(|s| s.1).collect()
}

/// The profile of `samples` (in time order).
pub fn motion_profile(samples: &[MotionSample]) -> MotionProfile {
    let speed: Vec<(f64, f64)> = samples.iter().map(|s| (s.t_s, s.speed_mps)).collect();
    let accel = derivative(&speed);
    let jerk = derivative(&accel);
    let turn = turn_rates(samples);
    let turn_accel = derivative(&turn);
    let turn_jerk = derivative(&turn_accel);
    MotionProfile {
        speed_mps: Spread::of(&values(&speed)),
        accel_mps2: Spread::of(&values(&accel)),
        jerk_mps3: Spread::of(&values(&jerk)),
        turn_rad_per_s: Spread::of(&values(&turn)),
        turn_accel_rad_per_s2: Spread::of(&values(&turn_accel)),
        turn_jerk_rad_per_s3: Spread::of(&values(&turn_jerk)),
    }
}

/// One span of frames in which the target was not in view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutOfViewSpan {
    /// Time of the first frame without the target, seconds.
    pub from_s: f64,
    /// Time of the first frame with it again (the run's last frame time
    /// when it never came back), seconds.
    pub to_s: f64,
    /// The target came back into view before the run ended.
    pub back_in_view: bool,
}

impl OutOfViewSpan {
    /// Length, seconds.
    pub fn length_s(&self) -> f64 {
        self.to_s - self.from_s
    }
}

/// Whether and how long the target was out of view.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct OutOfView {
    /// Every span, in order.
    pub spans: Vec<OutOfViewSpan>,
    /// Their total length, seconds.
    pub total_s: f64,
    /// The longest, seconds.
    pub longest_s: f64,
    /// The target was in view in the last frame.
    pub in_view_at_end: bool,
}

/// Out-of-view spans of `(t_s, visible)` per frame (in time order).
pub fn out_of_view(frames: &[(f64, bool)]) -> OutOfView {
    let mut spans = Vec::new();
    let mut from: Option<f64> = None;
    for &(t, visible) in frames {
        match (visible, from) {
            (false, None) => from = Some(t),
            (true, Some(start)) => {
                spans.push(OutOfViewSpan {
                    from_s: start,
                    to_s: t,
                    back_in_view: true,
                });
                from = None;
            }
            _ => {}
        }
    }
    if let (Some(start), Some(&(last, _))) = (from, frames.last()) {
        spans.push(OutOfViewSpan {
            from_s: start,
            to_s: last,
            back_in_view: false,
        });
    }
    let total_s = spans
        .iter()
        .map(OutOfViewSpan::length_s)
        .fold(0.0, |a, b| a + b);
    let longest_s = spans
        .iter()
        .map(OutOfViewSpan::length_s)
        .fold(0.0, f64::max);
    OutOfView {
        spans,
        total_s,
        longest_s,
        in_view_at_end: frames.last().is_some_and(|f| f.1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: f64, speed_mps: f64, heading_rad: f64) -> MotionSample {
        MotionSample {
            t_s,
            speed_mps,
            heading_rad,
        }
    }

    #[test]
    fn a_constant_ramp_has_constant_accel_and_no_jerk() {
        // 0.3 m/s^2 for 2 s at 10 Hz, turning at a steady 0.2 rad/s.
        let samples: Vec<MotionSample> = (0..=20)
            .map(|i| {
                let t = f64::from(i) * 0.1;
                sample(t, 0.3 * t, 0.2 * t)
            })
            .collect();
        let p = motion_profile(&samples);
        assert!((p.speed_mps.max - 0.6).abs() < 1e-9);
        assert!((p.accel_mps2.max - 0.3).abs() < 1e-9 && (p.accel_mps2.rms - 0.3).abs() < 1e-9);
        assert!(p.jerk_mps3.max < 1e-9, "{:?}", p.jerk_mps3);
        assert!((p.turn_rad_per_s.rms - 0.2).abs() < 1e-9);
        assert!(p.turn_jerk_rad_per_s3.max < 1e-6);
    }

    #[test]
    fn a_speed_step_shows_as_jerk_and_a_heading_wrap_is_not_a_spin() {
        // 0 then 0.5 m/s from t = 1 s: one 5 m/s^2 step of accel, jerk
        // +-50 m/s^3 around it.
        let samples: Vec<MotionSample> = (0..20)
            .map(|i| {
                let t = f64::from(i) * 0.1;
                let heading = std::f64::consts::PI - 0.01 + 0.001 * f64::from(i);
                sample(t, if i >= 10 { 0.5 } else { 0.0 }, heading)
            })
            .collect();
        let p = motion_profile(&samples);
        assert!((p.accel_mps2.max - 5.0).abs() < 1e-9);
        assert!((p.jerk_mps3.max - 50.0).abs() < 1e-6);
        assert!(p.jerk_mps3.rms > 0.0 && p.jerk_mps3.rms < p.jerk_mps3.max);
        // Heading crosses +pi (wraps to -pi): still 0.01 rad/s.
        assert!(
            (p.turn_rad_per_s.max - 0.01).abs() < 1e-9,
            "{:?}",
            p.turn_rad_per_s
        );
        assert_eq!(motion_profile(&[]), MotionProfile::default());
        assert_eq!(motion_profile(&samples[..1]).jerk_mps3, Spread::default());
    }

    #[test]
    fn out_of_view_spans_are_measured_and_an_unfinished_one_says_so() {
        let frames: Vec<(f64, bool)> = (0..30)
            .map(|i| {
                let t = f64::from(i) * 0.1;
                (t, !(5..10).contains(&i) && i < 25)
            })
            .collect();
        let v = out_of_view(&frames);
        assert_eq!(v.spans.len(), 2);
        assert!((v.spans[0].from_s - 0.5).abs() < 1e-9 && (v.spans[0].to_s - 1.0).abs() < 1e-9);
        assert!(v.spans[0].back_in_view);
        assert!(!v.spans[1].back_in_view);
        assert!((v.spans[1].length_s() - 0.4).abs() < 1e-9);
        assert!((v.total_s - 0.9).abs() < 1e-9 && (v.longest_s - 0.5).abs() < 1e-9);
        assert!(!v.in_view_at_end);
        let always = out_of_view(&[(0.0, true), (0.1, true)]);
        assert!(always.spans.is_empty() && always.in_view_at_end && always.total_s == 0.0);
    }
}
