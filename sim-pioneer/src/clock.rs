//! The closed-loop simulation's virtual clock: wall time minus the time
//! spent paused.
//!
//! In lock-step runs the simulated cameras pause the clock when they take a
//! frame, and the agent resumes it once that frame's estimate has reached
//! the controller. While it is paused the simulated Pioneer does not move,
//! the controller's `now` stands still and the people in the scene wait, so
//! however long the perception server takes, the closed loop sees the same
//! thing: the run depends on virtual time only, not on the CPU's speed.
//!
//! [`PauseLedger`] is the bookkeeping, pure and driven by explicit instants
//! (unit-tested without sleeping); [`SimClock`] is the shared handle that
//! reads the wall clock.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Closed pauses kept individually, newest last; older ones are folded into
/// one total. Stamps converted by [`PauseLedger::elapsed_at`] are at most a
/// few control periods old, far fewer pauses than this ago.
const PAUSES_KEPT: usize = 64;

/// When the clock was paused: a pure record, all instants passed in.
#[derive(Debug, Clone)]
pub struct PauseLedger {
    origin: Instant,
    /// Closed pauses `(start, end)`, oldest first.
    closed: VecDeque<(Instant, Instant)>,
    /// Total length of the closed pauses dropped from `closed` (an instant
    /// before their end is not resolved exactly: it gets all of them).
    folded: Duration,
    /// The open pause, if the clock is paused now.
    open: Option<Instant>,
    pauses: u64,
}

impl PauseLedger {
    /// A running clock whose virtual time is zero at `origin`.
    pub fn new(origin: Instant) -> Self {
        Self {
            origin,
            closed: VecDeque::new(),
            folded: Duration::ZERO,
            open: None,
            pauses: 0,
        }
    }

    /// Stops virtual time at `at` (no effect when already paused).
    pub fn pause(&mut self, at: Instant) {
        if self.open.is_none() {
            // A pause cannot start before the newest event already recorded.
            let latest = self.closed.back().map_or(self.origin, |(_, end)| *end);
            self.open = Some(at.max(latest));
            self.pauses += 1;
        }
    }

    /// Lets virtual time run again from `at` (no effect when running).
    pub fn resume(&mut self, at: Instant) {
        if let Some(start) = self.open.take() {
            self.closed.push_back((start, at.max(start)));
            while self.closed.len() > PAUSES_KEPT {
                if let Some((start, end)) = self.closed.pop_front() {
                    self.folded += end - start;
                }
            }
        }
    }

    /// Whether the clock is paused.
    pub fn is_paused(&self) -> bool {
        self.open.is_some()
    }

    /// How many times it was paused.
    pub fn pauses(&self) -> u64 {
        self.pauses
    }

    /// Wall time spent paused before `at` (pauses still open count up to `at`).
    pub fn paused_before(&self, at: Instant) -> Duration {
        // Pauses folded away are older than any stamp this is asked about.
        let mut total = self.folded;
        let overlap = |start: Instant, end: Instant| {
            if at > start {
                at.min(end) - start
            } else {
                Duration::ZERO
            }
        };
        for (start, end) in &self.closed {
            total += overlap(*start, *end);
        }
        if let Some(start) = self.open {
            total += overlap(start, at.max(start));
        }
        total
    }

    /// Virtual time elapsed from the origin to the wall instant `at`.
    pub fn elapsed_at(&self, at: Instant) -> Duration {
        at.saturating_duration_since(self.origin)
            .saturating_sub(self.paused_before(at))
    }
}

/// The shared virtual clock. Clones share one clock. A clock nobody pauses
/// is the wall clock (the real-time simulation uses one like that).
#[derive(Debug, Clone)]
pub struct SimClock {
    ledger: Arc<Mutex<PauseLedger>>,
    origin: Instant,
    origin_unix_ns: u64,
}

impl Default for SimClock {
    fn default() -> Self {
        Self::new()
    }
}

impl SimClock {
    /// A running clock starting now; its nanosecond stamps start at the
    /// current unix time, so they look like the wall-clock stamps they
    /// replace (and fall behind them by the time spent paused).
    pub fn new() -> Self {
        let origin = Instant::now();
        Self {
            ledger: Arc::new(Mutex::new(PauseLedger::new(origin))),
            origin,
            origin_unix_ns: sf_shared::unix_time_ns(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, PauseLedger> {
        // Nothing panics while holding it; a poisoned ledger is still consistent.
        self.ledger.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Stops virtual time now.
    pub fn pause(&self) {
        self.lock().pause(Instant::now());
    }

    /// Lets virtual time run again.
    pub fn resume(&self) {
        self.lock().resume(Instant::now());
    }

    /// Whether the clock is paused now.
    pub fn is_paused(&self) -> bool {
        self.lock().is_paused()
    }

    /// Virtual time since the clock was made.
    pub fn elapsed(&self) -> Duration {
        self.lock().elapsed_at(Instant::now())
    }

    /// Wall time spent paused so far.
    pub fn paused_total(&self) -> Duration {
        self.lock().paused_before(Instant::now())
    }

    /// How many times the clock was paused.
    pub fn pauses(&self) -> u64 {
        self.lock().pauses()
    }

    /// Virtual now as unix-like nanoseconds.
    pub fn now_ns(&self) -> u64 {
        self.ns_of(Instant::now())
    }

    /// The virtual stamp of the wall instant `at` (a SIP's arrival, say).
    pub fn ns_of(&self, at: Instant) -> u64 {
        let elapsed = self.lock().elapsed_at(at.max(self.origin));
        self.origin_unix_ns
            .saturating_add(u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX))
    }

    /// Sleeps until virtual time reaches `target` since the origin. While
    /// the clock is paused it waits for someone to resume it.
    pub fn sleep_until_elapsed(&self, target: Duration) {
        loop {
            let now = self.elapsed();
            if now >= target {
                return;
            }
            // Running: virtual time advances at the wall's rate. Paused:
            // look again shortly.
            let wait = if self.is_paused() {
                Duration::from_millis(5)
            } else {
                target - now
            };
            std::thread::sleep(wait);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn an_unpaused_clock_is_the_wall_clock() {
        let t0 = Instant::now();
        let ledger = PauseLedger::new(t0);
        assert_eq!(ledger.elapsed_at(t0 + ms(1234)), ms(1234));
        assert_eq!(ledger.elapsed_at(t0), Duration::ZERO);
    }

    #[test]
    fn time_stands_still_while_paused_and_runs_on_after() {
        let t0 = Instant::now();
        let mut ledger = PauseLedger::new(t0);
        ledger.pause(t0 + ms(100));
        assert!(ledger.is_paused());
        assert_eq!(ledger.elapsed_at(t0 + ms(100)), ms(100));
        assert_eq!(ledger.elapsed_at(t0 + ms(900)), ms(100));
        ledger.resume(t0 + ms(900));
        assert!(!ledger.is_paused());
        assert_eq!(ledger.elapsed_at(t0 + ms(1000)), ms(200));
        // Instants inside and before the pause map as they did then.
        assert_eq!(ledger.elapsed_at(t0 + ms(50)), ms(50));
        assert_eq!(ledger.elapsed_at(t0 + ms(500)), ms(100));
        assert_eq!(ledger.paused_before(t0 + ms(2000)), ms(800));
    }

    #[test]
    fn repeated_pause_and_resume_are_idempotent() {
        let t0 = Instant::now();
        let mut ledger = PauseLedger::new(t0);
        ledger.resume(t0 + ms(10)); // not paused: nothing
        ledger.pause(t0 + ms(100));
        ledger.pause(t0 + ms(200)); // already paused: keeps the first start
        ledger.resume(t0 + ms(300));
        ledger.resume(t0 + ms(400));
        assert_eq!(ledger.pauses(), 1);
        assert_eq!(ledger.elapsed_at(t0 + ms(500)), ms(300));
    }

    #[test]
    fn virtual_time_never_runs_backwards_over_many_pauses() {
        let t0 = Instant::now();
        let mut ledger = PauseLedger::new(t0);
        let mut last = Duration::ZERO;
        for i in 0..500u64 {
            // 200 ms running, then a pause of 300-700 ms, as a lock-step frame.
            let start = t0 + ms(i * 1000 + 200);
            ledger.pause(start);
            let end = start + ms(300 + (i * 37) % 400);
            for probe in [start - ms(1), start, end - ms(1), end] {
                let now = ledger.elapsed_at(probe);
                assert!(now >= last, "step {i}: {now:?} < {last:?}");
                last = now;
            }
            ledger.resume(end);
        }
        // 500 running stretches of 200 ms, whatever the pauses were.
        assert_eq!(ledger.elapsed_at(t0 + ms(500 * 1000)), {
            let paused: u64 = (0..500u64).map(|i| 300 + (i * 37) % 400).sum();
            ms(500 * 1000 - paused)
        });
        // Recent stamps are still exact after old pauses were folded away.
        let recent = t0 + ms(499 * 1000 + 250);
        let expected = ledger.elapsed_at(t0 + ms(499 * 1000 + 200));
        assert_eq!(ledger.elapsed_at(recent), expected);
    }

    #[test]
    fn the_shared_clock_stamps_follow_its_pauses() {
        let clock = SimClock::new();
        clock.pause();
        let paused_at = clock.now_ns();
        std::thread::sleep(ms(30));
        assert_eq!(clock.now_ns(), paused_at, "time moved while paused");
        let inside = Instant::now();
        assert_eq!(clock.ns_of(inside), paused_at);
        clock.resume();
        assert!(clock.paused_total() >= ms(30));
        clock.sleep_until_elapsed(clock.elapsed() + ms(20));
        assert!(clock.now_ns() >= paused_at + 20_000_000);
        assert_eq!(clock.ns_of(inside), paused_at);
    }
}
