//! A bad line: 5% corrupted bytes both ways, dropped bytes, bad checksums,
//! silence, and garbage where a robot should be. The driver keeps its
//! session where the robot is still there, and never panics.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

mod pioneer_util;

use std::io;
use std::time::{Duration, Instant};

use rand::{Rng as _, SeedableRng};
use rand_chacha::ChaCha8Rng;

use pioneer_util::*;
use robot_agent::pioneer::{LinkOpener, Pioneer, PioneerConfig, PioneerError, RobotLink};
use sf_sim_pioneer::SimConfig;

#[test]
fn survives_five_percent_corrupted_bytes_without_losing_the_connection() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    driver.enable_motors(true);
    assert!(service_until(&mut driver, Duration::from_secs(3), |s| s.motors_enabled));
    let sips_before = driver.status().sips;
    sim.handle().lock().faults.corrupt_byte_prob = 0.05;

    drive_for(&mut driver, Duration::from_secs(8), 300.0, 0.0);

    sim.handle().lock().faults.corrupt_byte_prob = 0.0;
    driver.stop();
    service_until(&mut driver, Duration::from_secs(3), |s| {
        s.vel_mm_per_s == 0.0
    });
    service_until(&mut driver, Duration::from_millis(300), |_| false);
    let s = driver.status().clone();
    let snap = sim.handle().snapshot();
    println!(
        "5% corruption, 8 s: {} SIPs decoded, {} bad checksums, {} bad counts at the driver; \
         {} bad checksums at the robot; {} watchdog trips; {:.3} m driven",
        s.sips - sips_before,
        s.decode.bad_checksums,
        s.decode.bad_counts,
        snap.bad_checksums,
        snap.watchdog_trips,
        snap.true_pose.x_m
    );
    assert!(s.link_up);
    assert_eq!(
        (s.sessions, s.link_losses, s.left_open_recoveries),
        (1, 0, 0)
    );
    assert_eq!(
        (snap.sessions, snap.closes),
        (1, 0),
        "the robot saw a reconnect"
    );
    assert!(
        s.decode.bad_checksums > 10 && snap.bad_checksums > 0,
        "faults were not injected"
    );
    assert!(s.sips - sips_before > 10);
    assert!(
        snap.true_pose.x_m > 1.5,
        "drove only {} m",
        snap.true_pose.x_m
    );
    // Odometry survived the lost SIPs.
    let err_mm = (s.pose.x_mm - snap.true_pose.x_m * 1000.0)
        .hypot(s.pose.y_mm - snap.true_pose.y_m * 1000.0);
    assert!(
        err_mm < 0.01 * snap.true_pose.x_m * 1000.0,
        "odometry off by {err_mm} mm"
    );
}

#[test]
fn dropped_bytes_and_bad_checksums_are_tolerated() {
    let sim = sim(SimConfig::default());
    let mut driver = connect(&sim, &test_config(sim.slave_path()));
    driver.enable_motors(true);
    {
        let mut robot = sim.handle().lock();
        robot.faults.drop_byte_prob = 0.02;
        robot.faults.corrupt_checksum_prob = 0.2;
    }
    let before = driver.status().sips;
    drive_for(&mut driver, Duration::from_secs(3), 200.0, 10.0);
    let s = driver.status();
    assert!(s.link_up && s.link_losses == 0);
    assert!(s.sips - before > 5, "{} SIPs", s.sips - before);
    assert!(s.decode.bad_checksums > 0);
    assert!(sim.handle().snapshot().speed_mm_per_s > 100.0);
}

#[test]
fn silence_is_reported_as_a_lost_link_and_recovered() {
    let sim = sim(SimConfig::default());
    let cfg = PioneerConfig {
        link_timeout_ms: 1000,
        probe_other_bauds: false,
        sync_tries_per_baud: 1,
        ..test_config(sim.slave_path())
    };
    let mut driver = connect(&sim, &cfg);
    sim.handle().lock().faults.silent = true;
    let end = Instant::now() + Duration::from_secs(10);
    let mut lost = None;
    while Instant::now() < end && lost.is_none() {
        lost = driver.service(Duration::from_millis(50)).err();
    }
    let lost = lost.expect("silence is reported");
    assert!(matches!(lost, PioneerError::LinkLost { .. }), "{lost}");
    assert!(lost.to_string().contains("no valid packet"), "{lost}");
    // Reconnect attempts fail while the robot stays silent, without panicking.
    service_until(&mut driver, Duration::from_secs(2), |_| false);
    assert!(!driver.status().link_up);
    assert!(driver.status().last_error.is_some());
    sim.handle().lock().faults.silent = false;
    assert!(
        service_until(&mut driver, Duration::from_secs(10), |s| s.link_up),
        "{:?}",
        driver.status().last_error
    );
    assert_eq!(driver.status().sessions, 2);
}

/// A "robot" that answers everything with pseudo-random bytes.
/// Seeded random bytes instead of a robot.
struct Garbage(ChaCha8Rng);

impl RobotLink for Garbage {
    fn read_timeout(&mut self, buf: &mut [u8], _timeout: Duration) -> io::Result<usize> {
        std::thread::sleep(Duration::from_millis(2));
        let n = buf.len().min(64);
        for b in &mut buf[..n] {
            // Bias towards header bytes so candidate frames are frequent.
            *b = match self.0.gen_range(0..5) {
                0 => 0xFA,
                1 => 0xFB,
                _ => self.0.gen(),
            };
        }
        Ok(n)
    }
    fn write_all(&mut self, _bytes: &[u8]) -> io::Result<()> {
        Ok(())
    }
    fn set_baud(&mut self, _baud: u32) -> io::Result<()> {
        Ok(())
    }
    fn clear_input(&mut self) -> io::Result<()> {
        Ok(())
    }
}

struct GarbageOpener;

impl LinkOpener for GarbageOpener {
    fn open(&mut self, _baud: u32) -> io::Result<Box<dyn RobotLink>> {
        Ok(Box::new(Garbage(ChaCha8Rng::seed_from_u64(
            0x9E37_79B9_7F4A_7C15,
        ))))
    }
    fn describe(&self) -> String {
        "garbage".into()
    }
}

#[test]
fn garbage_instead_of_a_robot_is_a_clear_error() {
    let cfg = PioneerConfig {
        sync_timeout_ms: 50,
        listen_ms: 50,
        sync_tries_per_baud: 2,
        ..PioneerConfig::default()
    };
    let err = Pioneer::connect(Box::new(GarbageOpener), &cfg).expect_err("no robot there");
    assert!(matches!(err, PioneerError::NoRobot { .. }), "{err}");
}
