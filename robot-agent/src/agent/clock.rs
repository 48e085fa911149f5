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
//! [`Clock`] is the trait the agent takes its time from; [`SystemClock`] is
//! the robot's. A lock-step simulation implements it on its virtual clock
//! (`sf_sim::clock::LockStepClock`): control and wall time are then both the
//! simulation's virtual time (the time the simulated Pioneer moves in and the
//! simulated cameras stamp frames with). Tests inject a wall clock that steps
//! ([`WallStep`]).

use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use sf_shared::unix_time_ns;

/// Control time of the process's first clock read, ns: well above zero, so
/// "0" (a field never set) never looks recent to the controller.
const CONTROL_BASE_NS: u64 = 1_000_000_000_000;

fn origin() -> Instant {
    static ORIGIN: OnceLock<Instant> = OnceLock::new();
    *ORIGIN.get_or_init(Instant::now)
}

fn ns_u64(ns: u128) -> u64 {
    u64::try_from(ns).unwrap_or(u64::MAX)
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

/// Where the agent's time comes from.
pub trait Clock: Send + Sync + std::fmt::Debug {
    /// Control time of the past instant `at` (when a SIP arrived, say), ns:
    /// monotonic; virtual in a simulation.
    fn control_ns_of(&self, at: Instant) -> u64;

    /// Control time now, ns.
    fn control_ns(&self) -> u64 {
        self.control_ns_of(Instant::now())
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
}

/// Control time on the process's monotonic clock, from [`Instant`].
fn monotonic_ns_of(at: Instant) -> u64 {
    CONTROL_BASE_NS.saturating_add(ns_u64(at.saturating_duration_since(origin()).as_nanos()))
}

/// The robot's clock: wall time from the system clock, control time from
/// [`Instant`].
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn control_ns_of(&self, at: Instant) -> u64 {
        monotonic_ns_of(at)
    }

    fn wall_ns(&self) -> u64 {
        unix_time_ns()
    }
}

/// [`SystemClock`] with an injected, steppable wall clock (tests).
impl Clock for WallStep {
    fn control_ns_of(&self, at: Instant) -> u64 {
        monotonic_ns_of(at)
    }

    fn wall_ns(&self) -> u64 {
        self.now_ns()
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
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn control_time_is_monotonic_and_wall_stamps_are_unix_time() {
        let wall = SystemClock;
        assert!(wall.wall_ns().abs_diff(unix_time_ns()) < 1_000_000_000);
        let earlier = Instant::now();
        let then = wall.control_ns_of(earlier);
        std::thread::sleep(Duration::from_millis(20));
        let now = wall.control_ns();
        assert!(now - then >= 20_000_000, "{now} - {then}");
        assert!(then >= CONTROL_BASE_NS);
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
