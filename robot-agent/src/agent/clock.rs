//! Where the agent's control loop takes its time from.
//!
//! On a robot (and in real-time simulation) that is the wall clock: every
//! stamp is unix time. A lock-step simulation hands the agent the
//! simulation's [`SimClock`] instead, so the controller's `now`, the
//! odometry stamps and the status stamps are virtual time, the same time
//! the simulated Pioneer moves in and the simulated cameras stamp frames
//! with.

use std::time::Instant;

use sf_shared::unix_time_ns;

use crate::sim::SimClock;

/// The agent's clock.
#[derive(Debug, Clone, Default)]
pub enum Clock {
    /// Unix time from the system clock.
    #[default]
    Wall,
    /// A simulation's virtual clock.
    Sim(SimClock),
}

impl Clock {
    /// Now, nanoseconds.
    pub fn now_ns(&self) -> u64 {
        match self {
            Clock::Wall => unix_time_ns(),
            Clock::Sim(clock) => clock.now_ns(),
        }
    }

    /// The stamp of the past wall instant `at` (when a SIP arrived, say).
    pub fn ns_of(&self, at: Instant) -> u64 {
        match self {
            Clock::Wall => {
                let ago = Instant::now().saturating_duration_since(at);
                unix_time_ns().saturating_sub(u64::try_from(ago.as_nanos()).unwrap_or(u64::MAX))
            }
            Clock::Sim(clock) => clock.ns_of(at),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn wall_stamps_are_unix_time_and_sim_stamps_stop_while_paused() {
        let wall = Clock::Wall;
        assert!(wall.now_ns().abs_diff(unix_time_ns()) < 1_000_000_000);
        let earlier = Instant::now();
        std::thread::sleep(Duration::from_millis(20));
        let now = wall.now_ns();
        let then = wall.ns_of(earlier);
        assert!(now - then >= 20_000_000, "{now} - {then}");

        let sim = SimClock::new();
        let clock = Clock::Sim(sim.clone());
        sim.pause();
        let frozen = clock.now_ns();
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(clock.now_ns(), frozen);
        assert_eq!(clock.ns_of(Instant::now()), frozen);
    }
}
