//! Helpers shared by the `pioneer_*` integration tests: a simulated robot on
//! a real pseudo-terminal and the real serial driver opening its slave side.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]
#![allow(dead_code)]

use std::path::Path;
use std::time::{Duration, Instant};

use robot_agent::pioneer::{Pioneer, PioneerConfig, PioneerStatus, SerialOpener};
use sf_sim_pioneer::{PtySim, SimConfig, SimSnapshot};

/// Driver settings with short waits, so failing handshakes fail quickly.
pub fn test_config(port: &Path) -> PioneerConfig {
    PioneerConfig {
        port: port.to_path_buf(),
        sync_timeout_ms: 500,
        config_timeout_ms: 500,
        reconnect_interval_ms: 200,
        ..PioneerConfig::default()
    }
}

/// A simulator on a fresh pty.
pub fn sim(cfg: SimConfig) -> PtySim {
    PtySim::spawn(cfg, None).expect("open a pty for the simulator")
}

/// The real driver on the simulator's pty.
pub fn connect(sim: &PtySim, cfg: &PioneerConfig) -> Pioneer {
    let opener = SerialOpener {
        path: sim.slave_path().to_path_buf(),
    };
    let cfg = PioneerConfig {
        port: sim.slave_path().to_path_buf(),
        ..cfg.clone()
    };
    Pioneer::connect(Box::new(opener), &cfg).expect("connect to the simulated Pioneer")
}

/// Services the driver until `done` holds or `limit` passes; true if it held.
pub fn service_until(
    driver: &mut Pioneer,
    limit: Duration,
    mut done: impl FnMut(&PioneerStatus) -> bool,
) -> bool {
    let end = Instant::now() + limit;
    while Instant::now() < end {
        if let Ok(s) = driver.service(Duration::from_millis(20)) {
            if done(s) {
                return true;
            }
        }
    }
    false
}

/// Services the driver for `d`, renewing a motion request every cycle.
pub fn drive_for(driver: &mut Pioneer, d: Duration, vel_mm_per_s: f64, rvel_deg_per_s: f64) {
    let end = Instant::now() + d;
    while Instant::now() < end {
        driver.set_motion(vel_mm_per_s, rvel_deg_per_s);
        let _ = driver.service(Duration::from_millis(20));
    }
}

/// Polls the simulator until `done` holds or `limit` passes.
pub fn wait_sim(
    sim: &PtySim,
    limit: Duration,
    mut done: impl FnMut(&SimSnapshot) -> bool,
) -> Option<SimSnapshot> {
    let end = Instant::now() + limit;
    loop {
        let s = sim.handle().snapshot();
        if done(&s) {
            return Some(s);
        }
        if Instant::now() >= end {
            return None;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
