//! Which perception server serves which robot, when several run at once.
//!
//! Every server declares the liveliness token `follow/_servers/alive/<id>`
//! ([`crate::keys::server_alive`]) and watches the others'. Each computes,
//! from the same set of live ids, the same owner for every robot by
//! rendezvous (highest-random-weight) hashing: the owner of robot `r` is the
//! live server `s` with the largest `weight(s, r)`. No messages are
//! exchanged to agree, every robot has exactly one owner while any server
//! lives, and when a server disappears only the robots it owned move (each to
//! its own runner-up), so the others' trackers keep their state.
//!
//! The weight must be identical on every machine and build, so it is not
//! `std`'s `DefaultHasher` (unspecified across releases) but FNV-1a 64 of
//! `server \0 robot` followed by the SplitMix64 finaliser, which spreads
//! FNV's weak low bits.

use std::collections::{BTreeMap, BTreeSet};

/// The rendezvous weight of `server` for `robot`.
pub fn weight(server: &str, robot: &str) -> u64 {
    use std::hash::Hasher as _;
    // FNV-1a over `server`, a zero byte and `robot` ([`crate::fnv1a`] of
    // their concatenation).
    let mut hasher = fnv::FnvHasher::default();
    hasher.write(server.as_bytes());
    hasher.write(&[0]);
    hasher.write(robot.as_bytes());
    splitmix64(hasher.finish())
}

fn splitmix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The server that owns `robot` among `servers`, or `None` when there is none.
/// Ties (vanishingly rare) go to the smaller id, so the choice never depends
/// on iteration order.
pub fn owner<'a, I>(robot: &str, servers: I) -> Option<&'a str>
where
    I: IntoIterator<Item = &'a str>,
{
    servers
        .into_iter()
        .map(|server| (weight(server, robot), std::cmp::Reverse(server), server))
        .max()
        .map(|(_, _, server)| server)
}

/// Owner of each robot (robots with no owner, because no server lives, are left out).
pub fn assign<'r, 's>(
    robots: impl IntoIterator<Item = &'r str>,
    servers: &'s BTreeSet<String>,
) -> BTreeMap<&'r str, &'s str> {
    robots
        .into_iter()
        .filter_map(|robot| Some((robot, owner(robot, servers.iter().map(String::as_str))?)))
        .collect()
}

/// The live servers one node knows of, kept from liveliness events.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LiveServers {
    ids: BTreeSet<String>,
}

impl LiveServers {
    /// Nobody alive yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// A server's token appeared; `true` if it was new.
    pub fn up(&mut self, id: &str) -> bool {
        self.ids.insert(id.to_string())
    }

    /// A server's token went away; `true` if it was known.
    pub fn down(&mut self, id: &str) -> bool {
        self.ids.remove(id)
    }

    /// The live ids, sorted.
    pub fn ids(&self) -> &BTreeSet<String> {
        &self.ids
    }

    /// The owner of `robot` now.
    pub fn owner_of(&self, robot: &str) -> Option<&str> {
        owner(robot, self.ids.iter().map(String::as_str))
    }

    /// Whether `server` should serve `robot` now.
    pub fn serves(&self, server: &str, robot: &str) -> bool {
        self.owner_of(robot) == Some(server)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn set(ids: &[&str]) -> BTreeSet<String> {
        ids.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn weights_are_fixed_across_builds() {
        // Pinned values: a change here would split a fleet running mixed builds.
        // Computed independently (Python) from the definition above.
        assert_eq!(weight("ws-a", "r1"), 0x2771_b811_21de_c448);
        assert_ne!(weight("ws-a", "r1"), weight("ws-b", "r1"));
        assert_ne!(weight("ab", "c"), weight("a", "bc"), "separator missing");
        assert_eq!(weight("", ""), splitmix64(0xaf63_bd4c_8601_b7df));
    }

    #[test]
    fn no_server_means_no_owner() {
        assert_eq!(owner("r1", std::iter::empty()), None);
        assert!(assign(["r1"], &BTreeSet::new()).is_empty());
    }

    #[test]
    fn one_server_owns_every_robot() {
        let servers = set(&["only"]);
        let map = assign(["r1", "r2", "r3"], &servers);
        assert!(map.values().all(|s| *s == "only") && map.len() == 3);
    }

    #[test]
    fn robots_spread_over_servers() {
        let servers = set(&["ws-a", "ws-b", "ws-c"]);
        let robots: Vec<String> = (0..300).map(|i| format!("robot-{i}")).collect();
        let map = assign(robots.iter().map(String::as_str), &servers);
        for server in &servers {
            let n = map.values().filter(|s| **s == server).count();
            assert!((60..=140).contains(&n), "{server} owns {n} of 300");
        }
    }

    #[test]
    fn live_servers_follow_up_and_down_events() {
        let mut live = LiveServers::new();
        assert!(live.up("a"));
        assert!(!live.up("a"));
        assert!(live.up("b"));
        assert!(live.serves(live.owner_of("r1").unwrap_or_default(), "r1"));
        assert!(live.down("a"));
        assert!(!live.down("a"));
        assert_eq!(live.owner_of("r1"), Some("b"));
    }

    proptest! {
        #[test]
        fn every_robot_has_exactly_one_live_owner(
            servers in proptest::collection::btree_set("[a-z0-9-]{1,8}", 1..6),
            robots in proptest::collection::btree_set("[a-z0-9-]{1,8}", 1..20),
        ) {
            let map = assign(robots.iter().map(String::as_str), &servers);
            prop_assert_eq!(map.len(), robots.len());
            for server in map.values() {
                prop_assert!(servers.contains(*server));
            }
        }

        #[test]
        fn removing_a_server_moves_only_its_robots(
            servers in proptest::collection::btree_set("[a-z0-9-]{1,8}", 2..6),
            robots in proptest::collection::btree_set("[a-z0-9-]{1,8}", 1..20),
            victim_index: usize,
        ) {
            let victim = servers.iter().nth(victim_index % servers.len()).cloned().unwrap_or_default();
            let before = assign(robots.iter().map(String::as_str), &servers);
            let mut survivors = servers.clone();
            survivors.remove(&victim);
            let after = assign(robots.iter().map(String::as_str), &survivors);
            for robot in &robots {
                let was = before[robot.as_str()];
                let now = after[robot.as_str()];
                if was == victim {
                    prop_assert_ne!(now, victim.as_str());
                } else {
                    prop_assert_eq!(was, now, "robot {} moved off a live server", robot);
                }
            }
        }

        #[test]
        fn the_owner_does_not_depend_on_the_order_servers_are_listed(
            servers in proptest::collection::vec("[a-z0-9-]{1,8}", 1..6),
            robot in "[a-z0-9-]{1,8}",
        ) {
            let forward = owner(&robot, servers.iter().map(String::as_str));
            let backward = owner(&robot, servers.iter().rev().map(String::as_str));
            prop_assert_eq!(forward, backward);
        }
    }
}
