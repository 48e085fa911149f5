//! The closed-loop simulation's virtual clock: wall time minus the time
//! spent paused, times a time scale.
//!
//! The time scale (default 1) makes virtual time run that many times faster
//! than the wall while the clock runs; pauses are unchanged. Everything in
//! the closed loop waits on this clock (the simulated Pioneer's physics and
//! SIPs, the driver's reads and cadence, the agent's tick, the cameras'
//! frame slots, the people's motion, which follows frame time), so a scaled
//! run is the same run in less wall time, as long as the machine keeps up.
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
//! reads the wall clock (one of the few places clippy.toml lets read it).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Closed pauses kept individually, newest last; older ones are folded into
/// one total. Stamps converted by [`PauseLedger::elapsed_at`] are at most a
/// few control periods old, far fewer pauses than this ago.
const PAUSES_KEPT: usize = 64;

#[allow(
    clippy::disallowed_methods,
    reason = "the simulation's clock is built on the wall clock"
)]
fn wall_instant() -> Instant {
    Instant::now()
}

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
    /// Virtual seconds per running wall second.
    scale: f64,
}

impl PauseLedger {
    /// A running clock whose virtual time is zero at `origin`.
    pub fn new(origin: Instant) -> Self {
        Self::with_scale(origin, 1.0)
    }

    /// [`Self::new`] with virtual time running `scale` times faster than
    /// the wall while not paused (a scale that is not finite and positive
    /// counts as 1).
    pub fn with_scale(origin: Instant, scale: f64) -> Self {
        Self {
            origin,
            closed: VecDeque::new(),
            folded: Duration::ZERO,
            open: None,
            pauses: 0,
            scale: if scale.is_finite() && scale > 0.0 {
                scale
            } else {
                1.0
            },
        }
    }

    /// Virtual seconds per running wall second.
    pub fn scale(&self) -> f64 {
        self.scale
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

    /// Arms a pause that begins exactly when virtual time reaches `target`
    /// (as seen at wall instant `now`, with the clock running): readers
    /// never see virtual time past `target`, however late the caller wakes
    /// up. The pause's wall instant; `now` where `target` has already
    /// passed (a pause from now). No effect when already paused.
    pub fn pause_at_elapsed(&mut self, target: Duration, now: Instant) -> Instant {
        if let Some(start) = self.open {
            return start;
        }
        let ahead = target.saturating_sub(self.elapsed_at(now));
        let start = if ahead.is_zero() {
            now
        } else {
            // Running from now on: virtual time gains `scale` s per wall s.
            now + ahead.div_f64(self.scale)
        };
        self.pause(start);
        self.open.unwrap_or(start)
    }

    /// Lets virtual time run again from `at` (no effect when running; a
    /// pause armed for later than `at` is called off).
    pub fn resume(&mut self, at: Instant) {
        if let Some(start) = self.open.take() {
            if start > at {
                self.pauses = self.pauses.saturating_sub(1);
                return;
            }
            self.closed.push_back((start, at.max(start)));
            while self.closed.len() > PAUSES_KEPT {
                if let Some((start, end)) = self.closed.pop_front() {
                    self.folded += end - start;
                }
            }
        }
    }

    /// Whether the clock stands still at `at` (a pause armed for later
    /// has not begun yet).
    pub fn is_paused_at(&self, at: Instant) -> bool {
        self.open.is_some_and(|start| at >= start)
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
        let running = at
            .saturating_duration_since(self.origin)
            .saturating_sub(self.paused_before(at));
        if self.scale == 1.0 {
            running
        } else {
            running.mul_f64(self.scale)
        }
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
        Self::with_time_scale(1.0)
    }

    /// A clock whose virtual time runs `scale` times faster than the wall
    /// while it is not paused (see the module docs; not finite or not
    /// positive: 1).
    pub fn with_time_scale(scale: f64) -> Self {
        let origin = wall_instant();
        Self {
            ledger: Arc::new(Mutex::new(PauseLedger::with_scale(origin, scale))),
            origin,
            origin_unix_ns: sf_shared::unix_time_ns(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, PauseLedger> {
        // Nothing panics while holding it; a poisoned ledger is still consistent.
        self.ledger.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Virtual seconds per running wall second.
    pub fn time_scale(&self) -> f64 {
        self.lock().scale()
    }

    /// How long `span` of virtual time lasts on the wall clock while the
    /// clock runs.
    pub fn wall_span(&self, span: Duration) -> Duration {
        let scale = self.time_scale();
        if scale == 1.0 {
            span
        } else {
            span.div_f64(scale)
        }
    }

    /// Stops virtual time now.
    pub fn pause(&self) {
        self.lock().pause(wall_instant());
    }

    /// Lets virtual time run again.
    pub fn resume(&self) {
        self.lock().resume(wall_instant());
    }

    /// Whether the clock is paused now.
    pub fn is_paused(&self) -> bool {
        self.lock().is_paused_at(wall_instant())
    }

    /// Pauses the clock exactly when virtual time reaches `target` since the
    /// origin, and returns once it stands there: every reader (the
    /// simulated Pioneer, the agent's tick, the cameras' stamps) sees the
    /// pause at that virtual instant, not at a sleeper's late wake-up, so a
    /// lock-step run does not depend on how punctually its threads wake.
    /// A target already passed pauses now; while the clock is paused it
    /// first waits for someone to resume it.
    pub fn pause_at_elapsed(&self, target: Duration) {
        loop {
            let now = wall_instant();
            let start = {
                let mut ledger = self.lock();
                if ledger.is_paused_at(now) {
                    None
                } else {
                    Some(ledger.pause_at_elapsed(target, now))
                }
            };
            match start {
                // Someone else's pause: wait for its end.
                None => std::thread::sleep(Duration::from_millis(2)),
                Some(start) => {
                    std::thread::sleep(start.saturating_duration_since(now));
                    // Ours stands at `target`; one armed by someone else may
                    // stand short of it (then wait for its end and go on).
                    if self.elapsed() >= target {
                        return;
                    }
                }
            }
        }
    }

    /// Virtual time since the clock was made.
    pub fn elapsed(&self) -> Duration {
        self.lock().elapsed_at(wall_instant())
    }

    /// Wall time spent paused so far.
    pub fn paused_total(&self) -> Duration {
        self.lock().paused_before(wall_instant())
    }

    /// How many times the clock was paused.
    pub fn pauses(&self) -> u64 {
        self.lock().pauses()
    }

    /// Virtual now as unix-like nanoseconds.
    pub fn now_ns(&self) -> u64 {
        self.ns_of(wall_instant())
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
            // Running: virtual time advances at the scaled wall's rate.
            // Paused: look again shortly.
            let wait = if self.is_paused() {
                Duration::from_millis(2)
            } else {
                self.wall_span(target - now)
            };
            std::thread::sleep(wait);
        }
    }
}

#[cfg(test)]
#[allow(
    clippy::disallowed_methods,
    reason = "the tests drive the ledger with wall instants"
)]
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
        assert!(ledger.is_paused_at(t0 + ms(100)));
        assert_eq!(ledger.elapsed_at(t0 + ms(100)), ms(100));
        assert_eq!(ledger.elapsed_at(t0 + ms(900)), ms(100));
        ledger.resume(t0 + ms(900));
        assert!(!ledger.is_paused_at(t0 + ms(900)));
        assert_eq!(ledger.elapsed_at(t0 + ms(1000)), ms(200));
        // Instants inside and before the pause map as they did then.
        assert_eq!(ledger.elapsed_at(t0 + ms(50)), ms(50));
        assert_eq!(ledger.elapsed_at(t0 + ms(500)), ms(100));
        assert_eq!(ledger.paused_before(t0 + ms(2000)), ms(800));
    }

    #[test]
    fn an_armed_pause_stops_virtual_time_exactly_at_its_target() {
        let t0 = Instant::now();
        // Scale 4, one earlier pause: the armed pause's wall instant must
        // account for both.
        let mut ledger = PauseLedger::with_scale(t0, 4.0);
        ledger.pause(t0 + ms(50));
        ledger.resume(t0 + ms(350));
        // At wall 400 ms: 100 ms running = 400 ms virtual.
        assert_eq!(ledger.elapsed_at(t0 + ms(400)), ms(400));
        let start = ledger.pause_at_elapsed(ms(1000), t0 + ms(400));
        assert_eq!(start, t0 + ms(550));
        assert!(!ledger.is_paused_at(t0 + ms(549)));
        assert!(ledger.is_paused_at(t0 + ms(550)));
        assert_eq!(ledger.elapsed_at(t0 + ms(500)), ms(800));
        // However late a reader looks, virtual time stands at the target.
        for late in [550, 551, 600, 5000] {
            assert_eq!(ledger.elapsed_at(t0 + ms(late)), ms(1000), "{late}");
        }
        ledger.resume(t0 + ms(6000));
        assert_eq!(ledger.elapsed_at(t0 + ms(6010)), ms(1040));
        // A target already passed pauses now; arming while paused keeps
        // the pause there is.
        assert_eq!(
            ledger.pause_at_elapsed(ms(10), t0 + ms(7000)),
            t0 + ms(7000)
        );
        assert_eq!(
            ledger.pause_at_elapsed(ms(99_000), t0 + ms(7100)),
            t0 + ms(7000)
        );
        assert_eq!(ledger.pauses(), 3);
    }

    #[test]
    fn resuming_before_an_armed_pause_calls_it_off() {
        let t0 = Instant::now();
        let mut ledger = PauseLedger::new(t0);
        ledger.pause_at_elapsed(ms(500), t0 + ms(100));
        ledger.resume(t0 + ms(200));
        assert_eq!(ledger.pauses(), 0);
        assert_eq!(ledger.elapsed_at(t0 + ms(800)), ms(800));
        assert!(!ledger.is_paused_at(t0 + ms(800)));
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
    fn a_scaled_clock_runs_faster_between_pauses_only() {
        let t0 = Instant::now();
        let mut ledger = PauseLedger::with_scale(t0, 4.0);
        assert_eq!(ledger.elapsed_at(t0 + ms(100)), ms(400));
        ledger.pause(t0 + ms(100));
        // A pause of 900 ms of wall time adds nothing, scaled or not.
        assert_eq!(ledger.elapsed_at(t0 + ms(1000)), ms(400));
        ledger.resume(t0 + ms(1000));
        assert_eq!(ledger.elapsed_at(t0 + ms(1050)), ms(600));
        assert_eq!(PauseLedger::with_scale(t0, f64::NAN).scale(), 1.0);
        assert_eq!(PauseLedger::with_scale(t0, -2.0).scale(), 1.0);

        let clock = SimClock::with_time_scale(10.0);
        assert_eq!(clock.wall_span(ms(500)), ms(50));
        let wall = Instant::now();
        clock.sleep_until_elapsed(clock.elapsed() + ms(300));
        // 300 ms of virtual time took about 30 ms of wall time.
        assert!(wall.elapsed() < ms(250), "{:?}", wall.elapsed());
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
