//! The plain message crate of stereo-follow.
//!
//! Everything the robot agent and the perception server must agree on lives
//! here and nowhere else: the wire messages and their envelope ([`wire`]),
//! the zenoh key space ([`keys`]), configuration loading ([`config`]) and the
//! stereo rig geometry ([`geometry`]), planar poses and angle wrapping
//! ([`se2`]). The crate does no I/O of its own; the zenoh session helper
//! ([`session`]) sits behind the `zenoh` feature so that pure-logic crates
//! and tools can use the messages without a network stack.
#![deny(missing_docs)]

pub mod assignment;
#[cfg(feature = "cli")]
pub mod cli;
pub mod config;
#[cfg(feature = "zenoh")]
pub mod fleet;
pub mod geometry;
pub mod image_header;
pub mod keys;
pub mod log_limit;
pub mod pairing;
pub mod people;
pub mod proc_memory;
#[cfg(feature = "zenoh")]
pub mod publish;
pub mod se2;
#[cfg(feature = "zenoh")]
pub mod session;
pub mod tap;
#[cfg(feature = "test-support")]
pub mod test_support;
pub mod wire;

/// Nanoseconds since the Unix epoch on this machine's wall clock.
///
/// Capture times travel in this unit; both nodes are expected to run NTP/PTP
/// (the skew between robot and server clocks only affects reported latency,
/// never geometry, which uses the robot's own stamps).
#[allow(
    clippy::disallowed_methods,
    reason = "the one reader of the wall clock outside the agent's and the simulation's clocks"
)]
pub fn unix_time_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// Now on the process's monotonic clock, for measuring how long something
/// took (latency, throughput, a tool's timeout): never for control, which
/// takes its time from the agent's `Clock` (clippy.toml bans
/// `Instant::now` elsewhere so that nothing bypasses that clock by accident).
#[allow(
    clippy::disallowed_methods,
    reason = "the one monotonic reader for measurements outside the clocks"
)]
pub fn monotonic_now() -> std::time::Instant {
    std::time::Instant::now()
}

/// FNV-1a 64 of a byte string (the `fnv` crate's): a cheap fingerprint that
/// is the same in every build, e.g. so a tap line proves that an image
/// arrived intact without printing it.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    use std::hash::Hasher as _;
    let mut hasher = fnv::FnvHasher::default();
    hasher.write(bytes);
    hasher.finish()
}

#[cfg(test)]
mod fnv_tests {
    #[test]
    fn fnv1a_matches_reference_vectors() {
        assert_eq!(super::fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(super::fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(super::fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }
}
