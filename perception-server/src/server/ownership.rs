//! Which robots this server serves when several servers run at once.
//!
//! With `[server] scale_out` on, every server declares
//! `follow/_servers/alive/<id>` and watches the others' tokens
//! (`sf_shared::fleet::FleetWatch`); a robot belongs to the live server that
//! rendezvous hashing names (`sf_shared::assignment`). This server counts
//! itself as live whether or not its own token has come back through zenoh
//! yet, so a server alone serves every robot from its first frame, exactly
//! as without scale-out. Pure: the service feeds it the live set and acts on
//! [`Ownership::handover`].

use std::collections::BTreeSet;

use sf_shared::assignment::{self, LiveServers};

/// Who owns which robot, as far as this server knows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ownership {
    /// No scale-out: this server serves every robot.
    All,
    /// Scale-out: the robots rendezvous hashing gives `me` among `live`.
    Shared {
        /// This server's id.
        me: String,
        /// The other servers seen alive (may or may not include `me`).
        live: LiveServers,
    },
}

/// What changes when the live set changes.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Handover {
    /// Served robots that now belong to another server: stop serving them.
    pub release: Vec<String>,
    /// Robots not served yet that are now ours: start serving them.
    pub take: Vec<String>,
}

impl Ownership {
    /// The server that owns `robot`, `None` without scale-out.
    pub fn owner_of<'a>(&'a self, robot: &str) -> Option<&'a str> {
        match self {
            Ownership::All => None,
            Ownership::Shared { me, live } => assignment::owner(
                robot,
                live.ids()
                    .iter()
                    .map(String::as_str)
                    .chain(std::iter::once(me.as_str())),
            ),
        }
    }

    /// Whether this server serves `robot` now.
    pub fn owns(&self, robot: &str) -> bool {
        match self {
            Ownership::All => true,
            Ownership::Shared { me, .. } => self.owner_of(robot) == Some(me.as_str()),
        }
    }

    /// Given the robots `served` now and those `wanted` from the start
    /// (`[server] robots`), which to release and which to take.
    pub fn handover<'a>(
        &self,
        served: impl IntoIterator<Item = &'a str>,
        wanted: impl IntoIterator<Item = &'a str>,
    ) -> Handover {
        let served: BTreeSet<&str> = served.into_iter().collect();
        let release = served
            .iter()
            .filter(|robot| !self.owns(robot))
            .map(|robot| robot.to_string())
            .collect();
        let take = wanted
            .into_iter()
            .collect::<BTreeSet<&str>>()
            .into_iter()
            .filter(|robot| !served.contains(robot) && self.owns(robot))
            .map(str::to_string)
            .collect();
        Handover { release, take }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shared(me: &str, others: &[&str]) -> Ownership {
        let mut live = LiveServers::new();
        for id in others {
            live.up(id);
        }
        Ownership::Shared {
            me: me.into(),
            live,
        }
    }

    const ROBOTS: [&str; 6] = ["p3at-1", "p3at-2", "p3at-3", "r-a", "r-b", "r-c"];

    #[test]
    fn alone_a_server_owns_everything_before_and_after_its_token_comes_back() {
        for ownership in [
            Ownership::All,
            shared("ws-a", &[]),
            shared("ws-a", &["ws-a"]),
        ] {
            for robot in ROBOTS {
                assert!(ownership.owns(robot), "{ownership:?} {robot}");
            }
        }
    }

    #[test]
    fn two_servers_split_the_robots_and_agree_without_talking() {
        // Each side's view: itself plus the other's token.
        let a = shared("ws-a", &["ws-b"]);
        let b = shared("ws-b", &["ws-a", "ws-b"]);
        for robot in ROBOTS {
            assert!(a.owns(robot) ^ b.owns(robot), "{robot}: one owner");
            assert_eq!(a.owner_of(robot), b.owner_of(robot));
        }
        // The split is not all-or-nothing for these ids (the tests rely on it).
        assert!(ROBOTS.iter().any(|r| a.owns(r)) && ROBOTS.iter().any(|r| b.owns(r)));
    }

    #[test]
    fn when_the_other_server_dies_its_robots_are_taken_and_none_released() {
        let before = shared("ws-a", &["ws-b"]);
        let served: Vec<&str> = ROBOTS.into_iter().filter(|r| before.owns(r)).collect();
        let after = shared("ws-a", &[]);
        let handover = after.handover(served.iter().copied(), ROBOTS);
        assert!(handover.release.is_empty());
        let expected: Vec<String> = ROBOTS
            .into_iter()
            .filter(|r| !before.owns(r))
            .map(str::to_string)
            .collect();
        assert_eq!(handover.take, expected);
    }

    #[test]
    fn when_a_server_joins_the_robots_it_wins_are_released() {
        let alone = shared("ws-a", &[]);
        let joined = shared("ws-a", &["ws-b"]);
        let handover = joined.handover(ROBOTS, ROBOTS);
        assert!(handover.take.is_empty());
        let expected: Vec<String> = ROBOTS
            .into_iter()
            .filter(|r| alone.owns(r) && !joined.owns(r))
            .map(str::to_string)
            .collect();
        assert_eq!(handover.release, expected);
        assert!(!expected.is_empty());
        // Without scale-out nothing ever moves.
        assert_eq!(Ownership::All.handover(ROBOTS, ROBOTS), Handover::default());
    }
}
