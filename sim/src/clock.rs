//! The simulation's virtual clock as the agent's [`Clock`].
//!
//! [`SimClock`] (in `sf_sim_pioneer`, where the simulated Pioneer moves on it)
//! is the wall clock, optionally sped up by a time scale, until a lock-step
//! run pauses it; [`LockStepClock`] hands it to the agent, so the controller,
//! the Pioneer driver, the capture pacing, the status stamps and the camera
//! stamps all read (and wait on) the same virtual time as the robot's
//! physics.

use std::time::Duration;

use robot_agent::agent::{Clock, ControlTime};
use sf_shared::unix_time_ns;
use sf_sim_pioneer::SimClock;

/// The agent's clock in a simulation: control and wall time are both the
/// simulation's virtual time; operators' commands are judged against the
/// real wall clock (operators and tools live outside virtual time).
#[derive(Debug, Clone, Default)]
pub struct LockStepClock(pub SimClock);

impl Clock for LockStepClock {
    fn now(&self) -> ControlTime {
        ControlTime::from_ns(self.0.now_ns())
    }

    fn wall_ns(&self) -> u64 {
        self.0.now_ns()
    }

    fn command_wall_ns(&self) -> u64 {
        unix_time_ns()
    }

    fn wall_span(&self, span: Duration) -> Duration {
        self.0.wall_span(span)
    }

    fn is_paused(&self) -> bool {
        self.0.is_paused()
    }
}

#[cfg(test)]
#[allow(
    clippy::disallowed_methods,
    reason = "the tests measure wall time against virtual time"
)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[test]
    fn sim_time_stops_while_paused_but_commands_use_real_time() {
        let sim = SimClock::new();
        let clock = LockStepClock(sim.clone());
        sim.pause();
        let frozen = clock.control_ns();
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(clock.control_ns(), frozen);
        assert_eq!(clock.wall_ns(), frozen);
        assert!(clock.is_paused());
        assert!(clock.command_wall_ns().abs_diff(unix_time_ns()) < 1_000_000_000);
        sim.resume();
        std::thread::sleep(Duration::from_millis(20));
        assert!(clock.control_ns() > frozen);
    }

    #[test]
    fn a_scaled_clock_sleeps_in_virtual_time() {
        let clock = LockStepClock(SimClock::with_time_scale(8.0));
        let (wall, start) = (Instant::now(), clock.now());
        clock.sleep(Duration::from_millis(400));
        let slept = clock.now().saturating_duration_since(start);
        assert!(slept >= Duration::from_millis(400), "{slept:?}");
        // 400 ms of virtual time is 50 ms of wall time at scale 8.
        assert!(
            wall.elapsed() < Duration::from_millis(300),
            "{:?}",
            wall.elapsed()
        );
        assert_eq!(
            clock.wall_span(Duration::from_millis(800)),
            Duration::from_millis(100)
        );
    }
}
