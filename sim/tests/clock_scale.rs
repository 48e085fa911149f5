//! The real Pioneer driver on the simulation's clock sped up tenfold: its
//! command cadence (PULSE every `refresh_ms`), its reads and the simulated
//! robot's SIPs all follow virtual time, so four virtual seconds take well
//! under one wall second and look, to the robot, like four seconds.
#![allow(
    clippy::disallowed_methods,
    reason = "the test measures wall time against virtual time"
)]

use std::sync::Arc;
use std::time::{Duration, Instant};

use robot_agent::agent::Clock;
use robot_agent::pioneer::{Pioneer, PioneerConfig, SerialOpener};
use sf_arcos::command::num;
use sf_sim::clock::LockStepClock;
use sf_sim_pioneer::{PtySim, SimClock, SimConfig};

#[test]
fn the_driver_runs_on_an_injected_scaled_clock() {
    const SCALE: f64 = 10.0;
    let sim_clock = SimClock::with_time_scale(SCALE);
    let sim = PtySim::spawn_with_clock(SimConfig::default(), None, sim_clock.clone())
        .expect("a pty for the simulated Pioneer");
    let clock = Arc::new(LockStepClock(sim_clock.clone()));
    let cfg = PioneerConfig {
        port: sim.slave_path().to_path_buf(),
        ..PioneerConfig::default()
    };
    let opener = SerialOpener {
        path: sim.slave_path().to_path_buf(),
    };
    let mut driver = Pioneer::connect_with_clock(Box::new(opener), &cfg, clock.clone())
        .expect("connect to the simulated Pioneer");

    let (wall, start) = (Instant::now(), clock.now());
    let sim_start = sim_clock.elapsed();
    let sips_before = driver.status().sips;
    let span = Duration::from_secs(4);
    while clock.now().saturating_duration_since(start) < span {
        driver.service(Duration::from_millis(20)).expect("link up");
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let sips = driver.status().sips - sips_before;
    let sim_end = sim_clock.elapsed();
    // The idle driver's PULSEs, on the robot's (virtual) clock.
    let pulses: Vec<Duration> = sim
        .handle()
        .lock()
        .command_log()
        .filter(|(at, c)| c.cmd == num::PULSE && *at >= sim_start && *at <= sim_end)
        .map(|(at, _)| *at)
        .collect();
    drop(driver);
    eprintln!(
        "4 virtual s in {wall_s:.2} wall s: {sips} SIPs, {} PULSEs",
        pulses.len()
    );
    assert!(
        wall_s < 2.0,
        "4 s of virtual time at scale {SCALE} took {wall_s:.2} s of wall time"
    );
    // One SIP per 100 ms of virtual time.
    assert!(
        (30..=45).contains(&sips),
        "{sips} SIPs in 4 virtual seconds"
    );
    // One PULSE per refresh_ms (500 ms) of virtual time, not of wall time
    // (a driver on the wall clock would send one or none in 0.4 wall s).
    assert!(
        (6..=9).contains(&pulses.len()),
        "{} PULSEs in 4 virtual seconds: {pulses:?}",
        pulses.len()
    );
    for pair in pulses.windows(2) {
        let gap = pair[1] - pair[0];
        assert!(
            gap >= Duration::from_millis(450) && gap <= Duration::from_millis(800),
            "PULSE gap {gap:?} (refresh_ms 500): {pulses:?}"
        );
    }
}
