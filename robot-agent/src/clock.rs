//! Where the agent's control loop takes its time from.
//!
//! Two clocks, kept apart:
//!
//! * **Control time** ([`Clock::control_ns`]) is monotonic: the controller's
//!   `now`, its time steps, the staleness of estimates and the odometry
//!   stamps. NTP stepping the wall clock cannot freeze or stretch it.
//! * **Wall time** ([`Clock::wall_ns`]) is unix time: the stamps that travel
//!   (capture times of frames, which estimates echo back; status stamps).
//!   A stamp comes back into control time only through [`WallOffset`], the
//!   wall-minus-control offset the agent measures every tick; a jump of that
//!   offset is a step of the wall clock, and a step back is reported so the
//!   controller can stop instead of trusting stamps from before it.
//!
//! [`Clock`] is the trait the agent takes its time from: the controller,
//! the Pioneer driver (its reads, timeouts, command cadence and sleeps), the
//! capture pacing, the agent tick and the status and telemetry stamps all
//! read it, and every wait goes through it ([`Clock::sleep_until`],
//! [`Clock::wall_span`]). [`SystemClock`] is the robot's. A lock-step
//! simulation implements it on its virtual clock
//! (`sf_sim::clock::LockStepClock`): control and wall time are then both the
//! simulation's virtual time (the time the simulated Pioneer moves in and the
//! simulated cameras stamp frames with), which may run faster than the wall
//! and stands still while a frame is in the perception server. Tests inject
//! a wall clock that steps ([`WallStep`]).
//!
//! This module is one of the few places allowed to read `Instant::now` and
//! `SystemTime::now` (clippy.toml bans them elsewhere).

use std::ops::{Add, AddAssign};
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use sf_shared::unix_time_ns;

/// Control time of the process's first clock read, ns: well above zero, so
/// "0" (a field never set) never looks recent to the controller.
const CONTROL_BASE_NS: u64 = 1_000_000_000_000;

/// How often a sleeper looks again while control time stands still.
const PAUSED_POLL: Duration = Duration::from_millis(2);

#[allow(
    clippy::disallowed_methods,
    reason = "the robot's clock is the one reader of the monotonic clock in the agent"
)]
fn system_instant() -> Instant {
    Instant::now()
}

fn origin() -> Instant {
    static ORIGIN: OnceLock<Instant> = OnceLock::new();
    *ORIGIN.get_or_init(system_instant)
}

fn ns_u64(ns: u128) -> u64 {
    u64::try_from(ns).unwrap_or(u64::MAX)
}

/// An instant of control time (monotonic; virtual in a simulation), what
/// the driver and the loops keep instead of [`Instant`]: ns on the clock's
/// own scale, comparable only with instants of the same clock.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ControlTime(u64);

impl ControlTime {
    /// The instant `ns` nanoseconds into the clock's scale.
    pub const fn from_ns(ns: u64) -> Self {
        Self(ns)
    }

    /// Nanoseconds on the clock's scale (what `control_ns` stamps are).
    pub const fn as_ns(self) -> u64 {
        self.0
    }

    /// Time from `earlier` to `self`; zero when `earlier` is later.
    pub fn saturating_duration_since(self, earlier: Self) -> Duration {
        Duration::from_nanos(self.0.saturating_sub(earlier.0))
    }

    /// The instant `span` after `self`, saturating.
    pub fn saturating_add(self, span: Duration) -> Self {
        Self(self.0.saturating_add(ns_u64(span.as_nanos())))
    }
}

impl Add<Duration> for ControlTime {
    type Output = Self;
    fn add(self, span: Duration) -> Self {
        self.saturating_add(span)
    }
}

impl AddAssign<Duration> for ControlTime {
    fn add_assign(&mut self, span: Duration) {
        *self = self.saturating_add(span);
    }
}

/// An injectable step of the wall clock (what NTP does to a robot): the
/// wall time is the system's plus an offset that a test moves.
#[derive(Debug, Clone, Default)]
pub struct WallStep(Arc<AtomicI64>);

impl WallStep {
    /// No step yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves the wall clock by `delta_ns` (negative: back).
    pub fn step_by(&self, delta_ns: i64) {
        self.0.fetch_add(delta_ns, Ordering::SeqCst);
    }

    /// The system's wall clock with the steps applied, ns since the epoch.
    pub fn now_ns(&self) -> u64 {
        let stepped = i128::from(unix_time_ns()) + i128::from(self.0.load(Ordering::SeqCst));
        u64::try_from(stepped.max(0)).unwrap_or(u64::MAX)
    }
}

/// Where the agent's time comes from, and how it waits.
pub trait Clock: Send + Sync + std::fmt::Debug {
    /// Control time now: monotonic; virtual in a simulation.
    fn now(&self) -> ControlTime;

    /// Control time now, ns.
    fn control_ns(&self) -> u64 {
        self.now().as_ns()
    }

    /// Wall time now, ns since the epoch: what frames and statuses are
    /// stamped with (virtual in a simulation).
    fn wall_ns(&self) -> u64;

    /// The wall clock operators' commands are stamped against (`issued_ns`);
    /// a simulation answers with the real one, since operators and tools
    /// live outside virtual time.
    fn command_wall_ns(&self) -> u64 {
        self.wall_ns()
    }

    /// How long `span` of control time lasts on the wall clock while this
    /// clock runs: the timeout of a blocking read that waits for a control
    /// time, the period of an async timer. The robot's clock: `span`.
    fn wall_span(&self, span: Duration) -> Duration {
        span
    }

    /// Whether control time stands still now (a lock-step simulation
    /// waiting for the perception server); loops that wait for a control
    /// time return to their caller instead of waiting through it.
    fn is_paused(&self) -> bool {
        false
    }

    /// Blocks until control time reaches `until`.
    fn sleep_until(&self, until: ControlTime) {
        loop {
            let now = self.now();
            if now >= until {
                return;
            }
            let wait = if self.is_paused() {
                PAUSED_POLL
            } else {
                self.wall_span(until.saturating_duration_since(now))
                    .max(Duration::from_micros(50))
            };
            std::thread::sleep(wait);
        }
    }

    /// Blocks for `span` of control time.
    fn sleep(&self, span: Duration) {
        self.sleep_until(self.now() + span);
    }
}

/// Waits for the control loop's next tick, due at control time `due`:
/// ticks keep to control time, so a simulation's clock that runs faster
/// than the wall, or stops and starts, puts them at the same control times
/// however long its pauses last on the wall (a wall-clock interval would
/// not). While the clock stands still it returns after one wall
/// `paused_period` instead (a paused tick: nothing moves, but estimates that
/// arrive are still taken in, and one of them is what lets the clock run).
pub async fn control_tick(clock: &dyn Clock, due: ControlTime, paused_period: Duration) {
    loop {
        let now = clock.now();
        if now >= due {
            return;
        }
        if clock.is_paused() {
            tokio::time::sleep(paused_period).await;
            if clock.is_paused() {
                return;
            }
            continue;
        }
        let wait = clock.wall_span(due.saturating_duration_since(now));
        tokio::time::sleep(wait.max(Duration::from_micros(50))).await;
    }
}

/// The tick after one at control time `ticked` that was due at `due`: one
/// period on from `due`, so the ticks keep their phase; one period from
/// `ticked` where the loop fell a whole period behind (no burst of ticks to
/// catch up, as `MissedTickBehavior::Delay`).
pub fn next_tick(due: ControlTime, ticked: ControlTime, period: Duration) -> ControlTime {
    let next = due + period;
    if next <= ticked {
        ticked + period
    } else {
        next
    }
}

/// Control time on the process's monotonic clock.
fn monotonic_now() -> ControlTime {
    ControlTime(
        CONTROL_BASE_NS.saturating_add(ns_u64(
            system_instant()
                .saturating_duration_since(origin())
                .as_nanos(),
        )),
    )
}

/// The robot's clock: wall time from the system clock, control time from
/// the monotonic clock ([`Instant`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> ControlTime {
        monotonic_now()
    }

    fn wall_ns(&self) -> u64 {
        unix_time_ns()
    }

    fn sleep_until(&self, until: ControlTime) {
        let now = monotonic_now();
        std::thread::sleep(until.saturating_duration_since(now));
    }
}

/// [`SystemClock`] with an injected, steppable wall clock (tests).
impl Clock for WallStep {
    fn now(&self) -> ControlTime {
        monotonic_now()
    }

    fn wall_ns(&self) -> u64 {
        self.now_ns()
    }
}

/// A clock that only moves when told to or slept on: sleeping on it jumps
/// to the end of the sleep at once. Tests of loops that wait on a [`Clock`]
/// (capture pacing, say) run on it without sleeping. Wall time is control
/// time.
#[derive(Debug, Default)]
pub struct ManualClock(std::sync::atomic::AtomicU64);

impl ManualClock {
    /// A clock standing at control time `ns`.
    pub fn starting_at(ns: u64) -> Self {
        Self(std::sync::atomic::AtomicU64::new(ns))
    }

    /// Moves the clock on by `span`.
    pub fn advance(&self, span: Duration) {
        self.0.fetch_add(ns_u64(span.as_nanos()), Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now(&self) -> ControlTime {
        ControlTime(self.0.load(Ordering::SeqCst))
    }

    fn wall_ns(&self) -> u64 {
        self.0.load(Ordering::SeqCst)
    }

    fn sleep_until(&self, until: ControlTime) {
        self.0.fetch_max(until.0, Ordering::SeqCst);
    }
}

/// The clock an agent shares between its tasks.
pub type SharedClock = Arc<dyn Clock>;

/// A step of the wall clock against control time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WallStepSeen {
    /// The offset moved by less than the tolerance.
    None,
    /// The wall clock jumped forward by this many ns.
    Forward(u64),
    /// The wall clock jumped back by this many ns.
    Back(u64),
}

/// The measured offset of wall time over control time, and the conversion
/// of wall stamps into control time through it.
#[derive(Debug, Clone)]
pub struct WallOffset {
    offset_ns: Option<i128>,
    tolerance_ns: i128,
}

/// Offset changes below this are read noise (two clock reads are not
/// atomic) or NTP slewing, not steps.
pub const WALL_STEP_TOLERANCE_NS: u64 = 50_000_000;

impl Default for WallOffset {
    fn default() -> Self {
        Self::new(WALL_STEP_TOLERANCE_NS)
    }
}

impl WallOffset {
    /// No sample yet; a change beyond `tolerance_ns` counts as a step.
    pub fn new(tolerance_ns: u64) -> Self {
        Self {
            offset_ns: None,
            tolerance_ns: i128::from(tolerance_ns),
        }
    }

    /// Takes one pair of readings (wall and control time, taken together)
    /// and says whether the wall clock stepped since the last pair. The
    /// offset follows every sample, so slow slewing never accumulates.
    pub fn observe(&mut self, wall_ns: u64, control_ns: u64) -> WallStepSeen {
        let sample = i128::from(wall_ns) - i128::from(control_ns);
        let seen = match self.offset_ns {
            Some(old) if sample - old > self.tolerance_ns => {
                WallStepSeen::Forward(ns_u64((sample - old).unsigned_abs()))
            }
            Some(old) if old - sample > self.tolerance_ns => {
                WallStepSeen::Back(ns_u64((old - sample).unsigned_abs()))
            }
            _ => WallStepSeen::None,
        };
        self.offset_ns = Some(sample);
        seen
    }

    /// The control time of the wall stamp `wall_ns`, through the current
    /// offset (a stamp taken before a step converts to a time off by the
    /// step: the controller's latency bounds refuse it). Before the first
    /// sample there is no offset and no conversion.
    pub fn to_control(&self, wall_ns: u64) -> Option<u64> {
        let offset = self.offset_ns?;
        u64::try_from((i128::from(wall_ns) - offset).max(0)).ok()
    }
}

#[cfg(test)]
#[allow(
    clippy::disallowed_methods,
    reason = "the tests compare with the system clock"
)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicBool;
    use std::time::Duration;

    /// A clock that stands still while `paused` (a lock-step pause).
    #[derive(Debug, Default)]
    struct Frozen {
        at: ManualClock,
        paused: AtomicBool,
    }

    impl Clock for Frozen {
        fn now(&self) -> ControlTime {
            self.at.now()
        }
        fn wall_ns(&self) -> u64 {
            self.at.wall_ns()
        }
        fn is_paused(&self) -> bool {
            self.paused.load(Ordering::SeqCst)
        }
    }

    #[test]
    fn ticks_keep_their_phase_and_a_late_loop_does_not_burst() {
        let ms = |v: u64| ControlTime::from_ns(CONTROL_BASE_NS + v * 1_000_000);
        let period = Duration::from_millis(50);
        // On time or a little late: one period on from when it was due.
        assert_eq!(next_tick(ms(100), ms(100), period), ms(150));
        assert_eq!(next_tick(ms(100), ms(103), period), ms(150));
        // A whole period behind: one period from now, no catching up.
        assert_eq!(next_tick(ms(100), ms(170), period), ms(220));
    }

    #[test]
    fn a_tick_waits_for_its_control_time_or_one_paused_period() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .expect("runtime");
        rt.block_on(async {
            let wall = SystemClock;
            let due = wall.now() + Duration::from_millis(30);
            control_tick(&wall, due, Duration::from_millis(1)).await;
            assert!(wall.now() >= due);
            // Due already: at once.
            control_tick(&wall, due, Duration::from_secs(60)).await;
            // A clock that stands still short of `due` gives a paused tick
            // after one paused period; time has not moved.
            let frozen = Frozen::default();
            frozen.paused.store(true, Ordering::SeqCst);
            let before = frozen.now();
            control_tick(
                &frozen,
                before + Duration::from_secs(1),
                Duration::from_millis(5),
            )
            .await;
            assert_eq!(frozen.now(), before);
        });
    }

    #[test]
    fn control_time_is_monotonic_and_wall_stamps_are_unix_time() {
        let wall = SystemClock;
        assert!(wall.wall_ns().abs_diff(unix_time_ns()) < 1_000_000_000);
        let then = wall.now();
        wall.sleep(Duration::from_millis(20));
        let now = wall.now();
        assert!(
            now.saturating_duration_since(then) >= Duration::from_millis(20),
            "{now:?} - {then:?}"
        );
        assert!(then.as_ns() >= CONTROL_BASE_NS);
        assert_eq!(
            then + Duration::from_millis(5),
            ControlTime(then.0 + 5_000_000)
        );
        assert_eq!(then.saturating_duration_since(now), Duration::ZERO);
    }

    #[test]
    fn a_manual_clock_moves_only_when_advanced_or_slept_on() {
        let clock = ManualClock::starting_at(CONTROL_BASE_NS);
        let t0 = clock.now();
        assert_eq!(clock.now(), t0);
        clock.advance(Duration::from_millis(30));
        clock.sleep(Duration::from_secs(3600));
        assert_eq!(
            clock.now().saturating_duration_since(t0),
            Duration::from_millis(3_600_030)
        );
        // A sleep into the past does not move it back.
        clock.sleep_until(t0);
        assert_eq!(clock.wall_ns(), t0.as_ns() + 3_600_030_000_000);
    }

    #[test]
    fn a_stepped_wall_clock_moves_wall_time_but_not_control_time() {
        let step = WallStep::new();
        let clock = step.clone();
        let (wall_before, control_before) = (clock.wall_ns(), clock.control_ns());
        step.step_by(-5_000_000_000);
        let (wall_after, control_after) = (clock.wall_ns(), clock.control_ns());
        assert!(wall_before - wall_after > 4_900_000_000);
        assert!(control_after >= control_before);
        // Commands are judged against the same (stepped) wall clock.
        assert!(clock.command_wall_ns().abs_diff(wall_after) < 1_000_000_000);
    }

    #[test]
    fn the_offset_tracks_slewing_and_reports_steps_both_ways() {
        let mut offset = WallOffset::default();
        let wall = 1_700_000_000_000_000_000u64;
        let control = CONTROL_BASE_NS;
        assert_eq!(offset.to_control(wall), None);
        assert_eq!(offset.observe(wall, control), WallStepSeen::None);
        assert_eq!(offset.to_control(wall - 100), Some(control - 100));
        // 1 ms of slewing over a tick is no step, and is followed.
        assert_eq!(
            offset.observe(wall + 51_000_000, control + 50_000_000),
            WallStepSeen::None
        );
        assert_eq!(
            offset.to_control(wall + 51_000_000),
            Some(control + 50_000_000)
        );
        assert_eq!(
            offset.observe(wall + 5_101_000_000, control + 100_000_000),
            WallStepSeen::Forward(5_000_000_000)
        );
        assert_eq!(
            offset.observe(wall + 151_000_000, control + 150_000_000),
            WallStepSeen::Back(5_000_000_000)
        );
        // A stamp from before the step now converts 5 s into the future.
        let before_step = wall + 5_100_000_000;
        assert_eq!(
            offset.to_control(before_step),
            Some(control + 5_099_000_000)
        );
    }
}
