//! A short odometry history (the rigid transforms are `sf_shared::se2`'s).
//!
//! A target estimate describes where the person was, relative to the robot,
//! when its stereo pair was captured: a few hundred milliseconds ago once
//! JPEG, transport and OpenPose are paid for. The robot has moved since. With
//! the odometry pose at capture time (`odom_from_capture`) and now
//! (`odom_from_now`) the target moves into the current frame as
//! `now_from_odom * odom_from_capture * target_in_capture`; that is what the
//! paper's robot lacks when it overshoots a person who stops.

use std::collections::VecDeque;

use sf_shared::wire::Pose2D;

/// The last few seconds of odometry, oldest first, stamped in ns.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    samples: VecDeque<(u64, Pose2D)>,
    span_ns: u64,
}

impl PoseHistory {
    /// Keeps samples up to `span_ns` older than the newest.
    pub fn new(span_ns: u64) -> Self {
        Self {
            samples: VecDeque::new(),
            span_ns,
        }
    }

    /// Adds a sample. Samples out of time order (or with non-finite poses)
    /// are ignored, never reordered.
    pub fn push(&mut self, stamp_ns: u64, pose: Pose2D) {
        let finite = pose.x_m.is_finite() && pose.y_m.is_finite() && pose.theta_rad.is_finite();
        if !finite || self.samples.back().is_some_and(|(t, _)| *t >= stamp_ns) {
            return;
        }
        self.samples.push_back((stamp_ns, pose));
        while self
            .samples
            .front()
            .is_some_and(|(t, _)| stamp_ns.saturating_sub(*t) > self.span_ns)
        {
            self.samples.pop_front();
        }
    }

    /// Forgets everything (odometry may restart after a reconnection).
    pub fn clear(&mut self) {
        self.samples.clear();
    }

    /// Number of samples kept.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// True without samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The newest sample.
    pub fn latest(&self) -> Option<(u64, Pose2D)> {
        self.samples.back().copied()
    }

    /// The pose at `stamp_ns`, interpolated between the samples around it;
    /// `None` outside the kept span (older than the oldest or newer than the
    /// newest sample), where the caller decides how to extrapolate.
    pub fn pose_at(&self, stamp_ns: u64) -> Option<Pose2D> {
        let (first_t, first) = *self.samples.front()?;
        let (last_t, last) = *self.samples.back()?;
        if stamp_ns < first_t || stamp_ns > last_t {
            return None;
        }
        if stamp_ns == last_t {
            return Some(last);
        }
        if stamp_ns == first_t {
            return Some(first);
        }
        // First sample strictly after the stamp; the one before it is at or before.
        let after = self.samples.partition_point(|(t, _)| *t <= stamp_ns);
        let (t1, p1) = *self.samples.get(after)?;
        let (t0, p0) = *self.samples.get(after.checked_sub(1)?)?;
        let span = (t1 - t0) as f64;
        let t = if span > 0.0 {
            (stamp_ns - t0) as f64 / span
        } else {
            0.0
        };
        Some(p0.interpolate(&p1, t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn pose(x_m: f64, y_m: f64, theta_rad: f64) -> Pose2D {
        Pose2D {
            x_m,
            y_m,
            theta_rad,
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn a_point_ahead_of_a_robot_that_drove_forward_is_closer() {
        // Target 2 m ahead at capture; the robot then drove 0.5 m forward.
        let (x, y) = pose(0.0, 0.0, 0.0).reexpress_point(&pose(0.5, 0.0, 0.0), 2.0, 0.0);
        assert!(close(x, 1.5) && close(y, 0.0));
    }

    #[test]
    fn a_point_ahead_of_a_robot_that_turned_left_is_to_the_right() {
        let (x, y) = pose(0.0, 0.0, 0.0).reexpress_point(&pose(0.0, 0.0, FRAC_PI_2), 2.0, 0.0);
        assert!(close(x, 0.0) && close(y, -2.0), "{x} {y}");
    }

    #[test]
    fn history_interpolates_between_samples() {
        let mut h = PoseHistory::new(2_000_000_000);
        h.push(1_000, pose(0.0, 0.0, 0.0));
        h.push(2_000, pose(1.0, 2.0, 0.4));
        let p = h.pose_at(1_250).expect("inside the span");
        assert!(close(p.x_m, 0.25) && close(p.y_m, 0.5) && close(p.theta_rad, 0.1));
        assert!(h.pose_at(999).is_none());
        assert!(h.pose_at(2_001).is_none());
        assert_eq!(h.pose_at(2_000), Some(pose(1.0, 2.0, 0.4)));
    }

    #[test]
    fn heading_interpolates_across_the_wrap() {
        let mut h = PoseHistory::new(u64::MAX);
        h.push(0, pose(0.0, 0.0, PI - 0.1));
        h.push(10, pose(0.0, 0.0, -PI + 0.1));
        let p = h.pose_at(5).expect("inside");
        assert!(close(p.theta_rad.abs(), PI), "{}", p.theta_rad);
    }

    #[test]
    fn history_drops_old_and_out_of_order_samples() {
        let mut h = PoseHistory::new(1_000);
        h.push(0, pose(0.0, 0.0, 0.0));
        h.push(500, pose(1.0, 0.0, 0.0));
        h.push(400, pose(9.0, 0.0, 0.0));
        h.push(1_600, pose(2.0, 0.0, 0.0));
        h.push(1_700, pose(f64::NAN, 0.0, 0.0));
        assert_eq!(h.len(), 1);
        assert_eq!(h.latest(), Some((1_600, pose(2.0, 0.0, 0.0))));
    }
}
