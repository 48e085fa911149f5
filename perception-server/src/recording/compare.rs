//! Recorded against replayed estimates (pure): how well a replay agrees
//! with what the server said live.

use serde::Serialize;
use sf_shared::wire::TargetEstimate;

use super::read::RecordedEstimate;

/// An estimate reduced to what the comparison needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    /// Frame it answers.
    pub frame_sequence: u64,
    /// Capture time of that frame.
    pub capture_ns: u64,
    /// The measured range, `None` when the target was not measured.
    pub range_m: Option<f64>,
}

impl From<&RecordedEstimate> for Verdict {
    fn from(e: &RecordedEstimate) -> Self {
        Self {
            frame_sequence: e.frame_sequence,
            capture_ns: e.capture_ns,
            range_m: e.measured_range_m(),
        }
    }
}

impl From<&TargetEstimate> for Verdict {
    fn from(e: &TargetEstimate) -> Self {
        let measured = e.state == sf_shared::wire::TrackState::Tracking
            && e.range_method != sf_shared::wire::RangeMethod::Predicted
            && e.range_m.is_finite()
            && e.range_m > 0.0;
        Self {
            frame_sequence: e.frame_sequence,
            capture_ns: e.capture_ns,
            range_m: measured.then_some(e.range_m),
        }
    }
}

/// The comparison of one robot's estimates.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    /// Estimates in the recording.
    pub recorded: usize,
    /// Estimates the replay made.
    pub replayed: usize,
    /// Frames answered by both.
    pub common: usize,
    /// Fraction of recorded estimates with a measured target.
    pub recorded_detected_fraction: f64,
    /// Fraction of replayed estimates with a measured target.
    pub replayed_detected_fraction: f64,
    /// Common frames where both measured the target.
    pub both_measured: usize,
    /// Common frames measured live only.
    pub recorded_only: usize,
    /// Common frames measured in the replay only.
    pub replayed_only: usize,
    /// Mean of |replayed - recorded| range over `both_measured`, metres.
    pub range_mean_abs_diff_m: Option<f64>,
    /// Largest |replayed - recorded| range, metres.
    pub range_max_abs_diff_m: Option<f64>,
}

fn fraction(verdicts: &[Verdict]) -> f64 {
    if verdicts.is_empty() {
        return 0.0;
    }
    verdicts.iter().filter(|v| v.range_m.is_some()).count() as f64 / verdicts.len() as f64
}

impl Comparison {
    /// Compares estimates that answer the same frame (sequence and capture time).
    pub fn of(recorded: &[Verdict], replayed: &[Verdict]) -> Self {
        let mut diffs = Vec::new();
        let (mut common, mut recorded_only, mut replayed_only) = (0, 0, 0);
        for live in recorded {
            let Some(again) = replayed.iter().find(|r| {
                r.frame_sequence == live.frame_sequence && r.capture_ns == live.capture_ns
            }) else {
                continue;
            };
            common += 1;
            match (live.range_m, again.range_m) {
                (Some(a), Some(b)) => diffs.push((b - a).abs()),
                (Some(_), None) => recorded_only += 1,
                (None, Some(_)) => replayed_only += 1,
                (None, None) => {}
            }
        }
        Self {
            recorded: recorded.len(),
            replayed: replayed.len(),
            common,
            recorded_detected_fraction: fraction(recorded),
            replayed_detected_fraction: fraction(replayed),
            both_measured: diffs.len(),
            recorded_only,
            replayed_only,
            range_mean_abs_diff_m: (!diffs.is_empty())
                .then(|| diffs.iter().sum::<f64>() / diffs.len() as f64),
            range_max_abs_diff_m: diffs.iter().copied().reduce(f64::max),
        }
    }

    /// One line for a terminal.
    pub fn summary(&self) -> String {
        let m = |v: Option<f64>| v.map_or_else(|| "-".into(), |v| format!("{v:.4} m"));
        format!(
            "{} recorded / {} replayed estimates, {} frames in common; target measured in {:.0} % recorded, \
             {:.0} % replayed; both measured {} (live only {}, replay only {}); range |replayed - recorded| mean {}, max {}",
            self.recorded,
            self.replayed,
            self.common,
            100.0 * self.recorded_detected_fraction,
            100.0 * self.replayed_detected_fraction,
            self.both_measured,
            self.recorded_only,
            self.replayed_only,
            m(self.range_mean_abs_diff_m),
            m(self.range_max_abs_diff_m),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(frame_sequence: u64, range_m: Option<f64>) -> Verdict {
        Verdict {
            frame_sequence,
            capture_ns: frame_sequence * 10,
            range_m,
        }
    }

    #[test]
    fn frames_are_matched_and_differences_measured_where_both_measured() {
        let recorded = [
            v(1, Some(2.0)),
            v(3, Some(2.1)),
            v(5, None),
            v(7, Some(3.0)),
        ];
        let replayed = [
            v(1, Some(2.01)),
            v(2, Some(2.0)),
            v(3, Some(2.13)),
            v(5, Some(2.2)),
            v(7, None),
        ];
        let c = Comparison::of(&recorded, &replayed);
        assert_eq!((c.recorded, c.replayed, c.common), (4, 5, 4));
        assert_eq!(
            (c.both_measured, c.recorded_only, c.replayed_only),
            (2, 1, 1)
        );
        assert!((c.range_mean_abs_diff_m.expect("mean") - 0.02).abs() < 1e-9);
        assert!((c.range_max_abs_diff_m.expect("max") - 0.03).abs() < 1e-9);
        assert!((c.recorded_detected_fraction - 0.75).abs() < 1e-12);
        assert!((c.replayed_detected_fraction - 0.8).abs() < 1e-12);
        assert!(c.summary().contains("4 frames in common"));
    }

    #[test]
    fn a_frame_with_another_capture_time_is_another_frame() {
        let mut again = v(1, Some(2.0));
        again.capture_ns += 1;
        let c = Comparison::of(&[v(1, Some(2.0))], &[again]);
        assert_eq!(c.common, 0);
        assert_eq!(c.range_max_abs_diff_m, None);
    }
}
