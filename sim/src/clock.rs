//! The simulation's virtual clock as the agent's [`Clock`].
//!
//! [`SimClock`] (in `sf_sim_pioneer`, where the simulated Pioneer moves on it)
//! is the wall clock until a lock-step run pauses it; [`LockStepClock`] hands
//! it to the agent, so the controller, the status stamps and the camera
//! stamps all read the same virtual time as the robot's physics.

use std::time::Instant;

use robot_agent::agent::Clock;
use sf_shared::unix_time_ns;
use sf_sim_pioneer::SimClock;

/// The agent's clock in a simulation: control and wall time are both the
/// simulation's virtual time; operators' commands are judged against the
/// real wall clock (operators and tools live outside virtual time).
#[derive(Debug, Clone, Default)]
pub struct LockStepClock(pub SimClock);

impl Clock for LockStepClock {
    fn control_ns_of(&self, at: Instant) -> u64 {
        self.0.ns_of(at)
    }

    fn wall_ns(&self) -> u64 {
        self.0.now_ns()
    }

    fn command_wall_ns(&self) -> u64 {
        unix_time_ns()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn sim_time_stops_while_paused_but_commands_use_real_time() {
        let sim = SimClock::new();
        let clock = LockStepClock(sim.clone());
        sim.pause();
        let frozen = clock.control_ns();
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(clock.control_ns(), frozen);
        assert_eq!(clock.wall_ns(), frozen);
        assert_eq!(clock.control_ns_of(Instant::now()), frozen);
        assert!(clock.command_wall_ns().abs_diff(unix_time_ns()) < 1_000_000_000);
        sim.resume();
        std::thread::sleep(Duration::from_millis(20));
        assert!(clock.control_ns() > frozen);
    }
}
