//! Capture skew: cheap webcams are not synchronised.
//!
//! Each [`StereoFrame`](sf_shared::wire::StereoFrame) carries both capture
//! times, so the skew (right minus left) is known per pair. A walking target
//! moves in the image between the two exposures, which adds a false
//! disparity of `image_velocity * skew`: at 1 m/s across the view at 3 m
//! (about 200 px/s) and 30 ms of skew that is 6 px, against 20 px of true
//! disparity. The correction moves the right view's people back to the left
//! capture time using the target's image velocity, measured from its
//! positions in successive left images ([`ImageMotion`]). [`SkewStats`] keeps
//! the measured skew for telemetry.

use crate::pose::{Keypoint, Person};

use super::FusionError;

/// The target's image velocity in the left view, from its last two positions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImageMotion {
    last: Option<(u64, (f64, f64))>,
    velocity_px_per_s: Option<(f64, f64)>,
}

impl ImageMotion {
    /// Positions further apart than this give no velocity (the target may
    /// have been lost in between, and a stale velocity extrapolates badly).
    pub const MAX_GAP_NS: u64 = 500_000_000;

    /// Records the target's left-image position (pixels) at `capture_ns`.
    pub fn observe(&mut self, capture_ns: u64, position_px: (f64, f64)) {
        if let Some((last_ns, (u0, v0))) = self.last {
            let gap_ns = capture_ns.saturating_sub(last_ns);
            self.velocity_px_per_s = (gap_ns > 0 && gap_ns <= Self::MAX_GAP_NS).then(|| {
                let dt_s = gap_ns as f64 * 1e-9;
                ((position_px.0 - u0) / dt_s, (position_px.1 - v0) / dt_s)
            });
        }
        if self.last.is_none_or(|(last_ns, _)| capture_ns > last_ns) {
            self.last = Some((capture_ns, position_px));
        }
    }

    /// Forgets the target's motion (it was not seen in this frame).
    pub fn miss(&mut self) {
        self.velocity_px_per_s = None;
    }

    /// The last measured velocity, pixels per second, if it is fresh.
    pub fn velocity_px_per_s(&self, now_ns: u64) -> Option<(f64, f64)> {
        let (last_ns, _) = self.last?;
        (now_ns.saturating_sub(last_ns) <= Self::MAX_GAP_NS)
            .then_some(self.velocity_px_per_s)
            .flatten()
    }
}

/// Moves every keypoint of `person` by `(du_px, dv_px)`.
pub fn shifted(person: &Person, du_px: f64, dv_px: f64) -> Person {
    Person {
        keypoints: person
            .keypoints
            .iter()
            .map(|k| {
                k.map(|k| Keypoint {
                    x: (f64::from(k.x) + du_px) as f32,
                    y: (f64::from(k.y) + dv_px) as f32,
                    score: k.score,
                })
            })
            .collect(),
        score: person.score,
    }
}

/// How a right view was corrected for capture skew.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SkewCorrection {
    /// Right minus left capture time, milliseconds.
    pub skew_ms: f64,
    /// Shift applied to the right view's columns, pixels (0 when no velocity
    /// was known).
    pub shift_u_px: f64,
    /// Shift applied to its rows, pixels.
    pub shift_v_px: f64,
}

/// Moves the right view's people back to the left capture time.
///
/// A person seen in the right image `skew` after the left one was at
/// `u_r - velocity * skew` when the left image was taken. Without a velocity
/// the people are returned unchanged. A skew beyond `max_skew_ms` is refused:
/// extrapolating that far is worse than not measuring.
pub fn correct_right_view(
    right: &[Person],
    skew_ns: i64,
    velocity_px_per_s: Option<(f64, f64)>,
    max_skew_ms: f64,
) -> Result<(Vec<Person>, SkewCorrection), FusionError> {
    let skew_ms = skew_ns as f64 * 1e-6;
    if skew_ms.abs() > max_skew_ms {
        return Err(FusionError::SkewTooLarge {
            skew_ms,
            max_skew_ms,
        });
    }
    let (vu, vv) = velocity_px_per_s.unwrap_or((0.0, 0.0));
    let skew_s = skew_ms * 1e-3;
    let correction = SkewCorrection {
        skew_ms,
        shift_u_px: -vu * skew_s,
        shift_v_px: -vv * skew_s,
    };
    if correction.shift_u_px == 0.0 && correction.shift_v_px == 0.0 {
        return Ok((right.to_vec(), correction));
    }
    let people = right
        .iter()
        .map(|p| shifted(p, correction.shift_u_px, correction.shift_v_px))
        .collect();
    Ok((people, correction))
}

/// Running statistics of the measured capture skew, for telemetry.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SkewStats {
    /// Pairs seen.
    pub pairs: u64,
    /// The last pair's skew, milliseconds.
    pub last_ms: f64,
    /// Largest absolute skew seen, milliseconds.
    pub max_abs_ms: f64,
    sum_abs_ms: f64,
}

impl SkewStats {
    /// Records one pair's skew.
    pub fn record(&mut self, skew_ns: i64) {
        let ms = skew_ns as f64 * 1e-6;
        self.pairs += 1;
        self.last_ms = ms;
        self.max_abs_ms = self.max_abs_ms.max(ms.abs());
        self.sum_abs_ms += ms.abs();
    }

    /// Mean absolute skew, milliseconds (0 before the first pair).
    pub fn mean_abs_ms(&self) -> f64 {
        if self.pairs == 0 {
            0.0
        } else {
            self.sum_abs_ms / self.pairs as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_point(x: f32, y: f32) -> Person {
        Person {
            keypoints: vec![Some(Keypoint { x, y, score: 0.9 }), None],
            score: 1.0,
        }
    }

    #[test]
    fn velocity_comes_from_the_last_two_positions() {
        let mut motion = ImageMotion::default();
        motion.observe(1_000_000_000, (100.0, 50.0));
        assert_eq!(motion.velocity_px_per_s(1_000_000_000), None);
        motion.observe(1_100_000_000, (120.0, 50.0));
        let (vu, vv) = motion.velocity_px_per_s(1_100_000_000).expect("velocity");
        assert!((vu - 200.0).abs() < 1e-9 && vv.abs() < 1e-9, "{vu} {vv}");
    }

    #[test]
    fn old_positions_give_no_velocity() {
        let mut motion = ImageMotion::default();
        motion.observe(0, (100.0, 50.0));
        motion.observe(2_000_000_000, (300.0, 50.0));
        assert_eq!(motion.velocity_px_per_s(2_000_000_000), None);
        motion.observe(2_100_000_000, (310.0, 50.0));
        assert!(motion.velocity_px_per_s(2_100_000_000).is_some());
        // Stale by the time of a later frame.
        assert_eq!(motion.velocity_px_per_s(3_000_000_000), None);
    }

    #[test]
    fn right_view_moves_back_to_the_left_capture_time() {
        // Target moving right at 200 px/s; the right camera fired 30 ms late,
        // so it saw the target 6 px further right than at the left exposure.
        let right = [one_point(306.0, 200.0)];
        let (people, correction) =
            correct_right_view(&right, 30_000_000, Some((200.0, 0.0)), 100.0).expect("within");
        let k = people[0].keypoints[0].expect("kept");
        assert!((k.x - 300.0).abs() < 1e-4, "{}", k.x);
        assert!((correction.skew_ms - 30.0).abs() < 1e-9);
        assert!(people[0].keypoints[1].is_none());
    }

    #[test]
    fn without_velocity_nothing_moves() {
        let right = [one_point(306.0, 200.0)];
        let (people, correction) =
            correct_right_view(&right, -20_000_000, None, 100.0).expect("within");
        assert_eq!(people, right.to_vec());
        assert_eq!(correction.shift_u_px, 0.0);
    }

    #[test]
    fn too_much_skew_is_refused() {
        let err = correct_right_view(&[], 150_000_000, None, 100.0).unwrap_err();
        assert!(
            matches!(err, FusionError::SkewTooLarge { skew_ms, .. } if (skew_ms - 150.0).abs() < 1e-9),
            "{err}"
        );
    }

    #[test]
    fn stats_keep_last_max_and_mean() {
        let mut stats = SkewStats::default();
        assert_eq!(stats.mean_abs_ms(), 0.0);
        stats.record(10_000_000);
        stats.record(-30_000_000);
        assert_eq!(stats.pairs, 2);
        assert!((stats.last_ms + 30.0).abs() < 1e-9);
        assert!((stats.max_abs_ms - 30.0).abs() < 1e-9);
        assert!((stats.mean_abs_ms() - 20.0).abs() < 1e-9);
    }
}
