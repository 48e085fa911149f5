//! Capture statistics: left/right skew and frames a camera dropped. Pure.

use serde::Serialize;

/// Running statistics of the capture loop.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CaptureStats {
    /// Pairs captured.
    pub pairs: u64,
    /// Pairs encoded and published.
    pub published: u64,
    /// Pairs captured but not encoded because nobody subscribed.
    pub skipped_no_subscriber: u64,
    /// Frames the source is estimated to have dropped (gaps in capture times
    /// longer than 1.5 periods).
    pub dropped: u64,
    /// Failed grabs.
    pub grab_errors: u64,
    /// Largest |right - left| capture time seen, ns.
    pub max_abs_skew_ns: u64,
    /// Sum of |skew| for the mean, ns.
    sum_abs_skew_ns: u128,
    /// Last |skew|, ns.
    pub last_abs_skew_ns: u64,
    /// JPEG bytes of the last published pair.
    pub last_jpeg_bytes: u64,
    /// Encoding time of the last published pair, ns.
    pub last_encode_ns: u64,
    #[serde(skip)]
    previous_left_ns: Option<u64>,
}

impl CaptureStats {
    /// Records one captured pair; `period_ns` is the nominal frame period.
    pub fn record_capture(&mut self, left_ns: u64, right_ns: u64, period_ns: u64) {
        self.pairs += 1;
        let skew = left_ns.abs_diff(right_ns);
        self.last_abs_skew_ns = skew;
        self.max_abs_skew_ns = self.max_abs_skew_ns.max(skew);
        self.sum_abs_skew_ns += u128::from(skew);
        if let Some(previous) = self.previous_left_ns {
            self.dropped += dropped_between(previous, left_ns, period_ns);
        }
        self.previous_left_ns = Some(left_ns);
    }

    /// Forgets the previous capture time (after a source restart or a pause
    /// the gap is not a drop).
    pub fn break_sequence(&mut self) {
        self.previous_left_ns = None;
    }

    /// Mean |skew|, ns.
    pub fn mean_abs_skew_ns(&self) -> f64 {
        if self.pairs == 0 {
            0.0
        } else {
            self.sum_abs_skew_ns as f64 / self.pairs as f64
        }
    }
}

/// Frames missing between two capture times `period_ns` apart nominally:
/// a gap of `k` periods (to the nearest) means `k - 1` frames were lost;
/// jitter under half a period is not a drop.
pub fn dropped_between(previous_ns: u64, current_ns: u64, period_ns: u64) -> u64 {
    if period_ns == 0 || current_ns <= previous_ns {
        return 0;
    }
    let gap = current_ns - previous_ns;
    if gap * 2 < period_ns * 3 {
        return 0;
    }
    let periods = (gap + period_ns / 2) / period_ns;
    periods.saturating_sub(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 66_666_667;

    #[test]
    fn regular_frames_drop_nothing() {
        assert_eq!(dropped_between(0, P, P), 0);
        assert_eq!(dropped_between(0, P + P / 3, P), 0);
    }

    #[test]
    fn gaps_count_the_missing_frames() {
        assert_eq!(dropped_between(0, 2 * P, P), 1);
        assert_eq!(dropped_between(0, 4 * P + P / 4, P), 3);
        assert_eq!(dropped_between(0, P * 3 / 2 + 1, P), 1);
    }

    #[test]
    fn time_going_backwards_is_not_a_drop() {
        assert_eq!(dropped_between(10 * P, P, P), 0);
    }

    #[test]
    fn skew_statistics_use_absolute_values() {
        let mut s = CaptureStats::default();
        s.record_capture(1_000, 3_000, P);
        s.record_capture(P + 5_000, P + 1_000, P);
        assert_eq!(s.pairs, 2);
        assert_eq!(s.max_abs_skew_ns, 4_000);
        assert_eq!(s.mean_abs_skew_ns(), 3_000.0);
        assert_eq!(s.dropped, 0);
        s.record_capture(4 * P, 4 * P, P);
        assert_eq!(s.dropped, 2);
        s.break_sequence();
        s.record_capture(40 * P, 40 * P, P);
        assert_eq!(s.dropped, 2);
    }
}
