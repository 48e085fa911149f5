//! Which robots the server keeps state for: at most `[server] max_robots`.
//!
//! Every robot id that reaches the server costs publishers, two liveliness
//! tokens, a tracker and a decoded image. Ids come from outside (any key
//! `follow/<id>/stereo`), so the set is bounded: a new robot is admitted
//! while there is room, or in place of the robot idle longest once that one
//! has been idle `[server] robot_idle_s`; otherwise it is refused (counted).
//! Idle robots are also swept out on every telemetry tick. The configured
//! robots (`[server] robots`) are never evicted. Pure: the caller passes the
//! time and drops what [`Admission`] evicts.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

/// What [`Admission::admit`] decided.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Admit {
    /// Known already (its activity time is refreshed).
    Known,
    /// Admitted into a free place.
    New,
    /// Admitted in place of this idle robot, which is evicted.
    Replacing(String),
    /// No room, and no robot idle long enough to make room.
    Refused,
}

impl Admit {
    /// Whether the robot may be served.
    pub fn admitted(&self) -> bool {
        !matches!(self, Admit::Refused)
    }
}

/// The bounded set of robots served, with their last activity.
#[derive(Debug, Clone)]
pub struct Admission {
    max_robots: usize,
    idle: Duration,
    pinned: BTreeSet<String>,
    last_active: BTreeMap<String, Instant>,
}

impl Admission {
    /// Room for `max_robots` (at least one), evicting after `idle`; the
    /// `pinned` robots are admitted now and never evicted.
    pub fn new(
        max_robots: usize,
        idle: Duration,
        pinned: impl IntoIterator<Item = String>,
        now: Instant,
    ) -> Self {
        let pinned: BTreeSet<String> = pinned.into_iter().collect();
        let last_active = pinned.iter().map(|r| (r.clone(), now)).collect();
        Self {
            max_robots: max_robots.max(1),
            idle,
            pinned,
            last_active,
        }
    }

    /// Whether `robot` is admitted.
    pub fn contains(&self, robot: &str) -> bool {
        self.last_active.contains_key(robot)
    }

    /// Robots admitted.
    pub fn len(&self) -> usize {
        self.last_active.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.last_active.is_empty()
    }

    /// Notes activity of `robot` at `now`, admitting it if there is room.
    pub fn admit(&mut self, robot: &str, now: Instant) -> Admit {
        if let Some(last) = self.last_active.get_mut(robot) {
            *last = (*last).max(now);
            return Admit::Known;
        }
        if self.last_active.len() < self.max_robots {
            self.last_active.insert(robot.to_string(), now);
            return Admit::New;
        }
        let Some(victim) = self.idlest(now) else {
            return Admit::Refused;
        };
        self.last_active.remove(&victim);
        self.last_active.insert(robot.to_string(), now);
        Admit::Replacing(victim)
    }

    /// Evicts every robot idle `idle` or longer (not the pinned ones).
    pub fn sweep(&mut self, now: Instant) -> Vec<String> {
        let gone: Vec<String> = self
            .last_active
            .iter()
            .filter(|(robot, last)| self.evictable(robot, **last, now))
            .map(|(robot, _)| robot.clone())
            .collect();
        for robot in &gone {
            self.last_active.remove(robot);
        }
        gone
    }

    fn evictable(&self, robot: &str, last: Instant, now: Instant) -> bool {
        !self.pinned.contains(robot) && now.saturating_duration_since(last) >= self.idle
    }

    /// The robot idle longest, if it may be evicted.
    fn idlest(&self, now: Instant) -> Option<String> {
        self.last_active
            .iter()
            .filter(|(robot, last)| self.evictable(robot, **last, now))
            .min_by_key(|(_, last)| **last)
            .map(|(robot, _)| robot.clone())
    }
}

#[cfg(test)]
#[allow(clippy::disallowed_methods, reason = "test code measures wall time")]
mod tests {
    use super::*;

    const IDLE: Duration = Duration::from_secs(10);

    #[test]
    fn a_flood_of_ids_is_bounded_and_active_robots_are_never_evicted() {
        let t0 = Instant::now();
        let mut admission = Admission::new(4, IDLE, ["pinned".to_string()], t0);
        assert_eq!(admission.admit("real", t0), Admit::New);
        let mut refused = 0;
        for i in 0..1000 {
            let now = t0 + Duration::from_millis(i);
            // The real robot keeps sending frames.
            assert_eq!(admission.admit("real", now), Admit::Known);
            if !admission.admit(&format!("flood-{i}"), now).admitted() {
                refused += 1;
            }
            assert!(admission.len() <= 4);
        }
        assert_eq!(refused, 998);
        assert!(admission.contains("pinned") && admission.contains("real"));
    }

    #[test]
    fn an_idle_robot_makes_room_and_is_swept() {
        let t0 = Instant::now();
        let mut admission = Admission::new(2, IDLE, ["pinned".to_string()], t0);
        assert_eq!(admission.admit("a", t0), Admit::New);
        assert_eq!(admission.admit("b", t0 + IDLE / 2), Admit::Refused);
        assert_eq!(
            admission.admit("b", t0 + IDLE),
            Admit::Replacing("a".into())
        );
        assert!(admission
            .sweep(t0 + IDLE * 2 - Duration::from_millis(1))
            .is_empty());
        assert_eq!(admission.sweep(t0 + IDLE * 2), vec!["b".to_string()]);
        // The pinned robot stays, however long it is idle.
        assert!(admission.sweep(t0 + IDLE * 100).is_empty());
        assert!(admission.contains("pinned"));
        assert_eq!(admission.len(), 1);
    }
}
