//! Rate limits for log lines that someone outside can trigger.
//!
//! A warning per corrupt payload, refused command or foreign sample lets
//! whoever can publish fill the disk and the journal at network speed. Each
//! such call site owns one [`LogLimiter`] (a `static`): at most one line per
//! interval is written, and that line says how many were held back.
//!
//! ```
//! use std::time::Duration;
//! use sf_shared::log_limit::LogLimiter;
//!
//! static CORRUPT: LogLimiter = LogLimiter::new(Duration::from_secs(5));
//! if let Some(suppressed) = CORRUPT.allow() {
//!     // tracing::warn!(suppressed, "corrupt payload: ...");
//!     let _ = suppressed;
//! }
//! ```

use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The interval most call sites use: one line per 5 s.
pub const DEFAULT_INTERVAL: Duration = Duration::from_secs(5);

/// One line per interval; counts the lines held back in between.
#[derive(Debug)]
pub struct LogLimiter {
    interval: Duration,
    state: Mutex<State>,
}

#[derive(Debug)]
struct State {
    last: Option<Instant>,
    suppressed: u64,
}

impl LogLimiter {
    /// At most one line per `interval`.
    pub const fn new(interval: Duration) -> Self {
        Self {
            interval,
            state: Mutex::new(State {
                last: None,
                suppressed: 0,
            }),
        }
    }

    /// `Some(lines held back since the last one)` when a line may be
    /// written now; `None` (and one more held back) otherwise.
    pub fn allow(&self) -> Option<u64> {
        self.allow_at(crate::monotonic_now())
    }

    /// [`Self::allow`] at a given time (tests).
    pub fn allow_at(&self, now: Instant) -> Option<u64> {
        // A poisoned lock holds two plain numbers: keep using them.
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let due = state
            .last
            .is_none_or(|last| now.saturating_duration_since(last) >= self.interval);
        if due {
            state.last = Some(now);
            Some(std::mem::take(&mut state.suppressed))
        } else {
            state.suppressed = state.suppressed.saturating_add(1);
            None
        }
    }
}

#[cfg(test)]
#[allow(clippy::disallowed_methods, reason = "test code measures wall time")]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_interval_and_the_next_counts_the_held_back() {
        let limiter = LogLimiter::new(Duration::from_secs(5));
        let t0 = Instant::now();
        assert_eq!(limiter.allow_at(t0), Some(0));
        let mut written = 0;
        for i in 1..=1000u64 {
            // A flood of 1000 lines over 4.995 s.
            if limiter
                .allow_at(t0 + Duration::from_millis(i * 5 - 1))
                .is_some()
            {
                written += 1;
            }
        }
        assert_eq!(written, 0);
        assert_eq!(limiter.allow_at(t0 + Duration::from_secs(5)), Some(1000));
        assert_eq!(limiter.allow_at(t0 + Duration::from_secs(6)), None);
        assert_eq!(limiter.allow_at(t0 + Duration::from_secs(10)), Some(1));
    }

    #[test]
    fn a_clock_read_out_of_order_does_not_panic_or_open_the_gate() {
        let limiter = LogLimiter::new(DEFAULT_INTERVAL);
        let t0 = Instant::now() + Duration::from_secs(60);
        assert!(limiter.allow_at(t0).is_some());
        assert!(limiter.allow_at(t0 - Duration::from_secs(30)).is_none());
    }
}
