//! `[pioneer]`: how the driver talks to the robot. Defaults follow ARIA
//! (9600 baud, 1 s per sync reply, state refresh every 500 ms) with speed
//! limits far below the P3-AT's 1200 mm/s and 300 deg/s tops, since the
//! robot follows a person at walking pace.

use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate};

/// The host baud rates ARCOS supports, in the order ARIA and p2os probe them.
pub const STANDARD_BAUDS: [u32; 5] = [9600, 38400, 19200, 115200, 57600];

/// Driver settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PioneerConfig {
    /// Serial device of the robot (or a simulator's pty symlink).
    pub port: PathBuf,
    /// Baud tried first; the other standard rates follow.
    pub baud: u32,
    /// Try the other standard bauds when `baud` gets no answer.
    pub probe_other_bauds: bool,
    /// |VEL| limit, mm/s; requests beyond it are clamped.
    pub max_vel_mm_per_s: f64,
    /// |RVEL| limit, deg/s; requests beyond it are clamped.
    pub max_rvel_deg_per_s: f64,
    /// SETA sent after OPEN, mm/s² (unset: the robot's FLASH value).
    pub trans_accel_mm_per_s2: Option<u16>,
    /// SETA with a negative argument (deceleration), mm/s².
    pub trans_decel_mm_per_s2: Option<u16>,
    /// SETRA sent after OPEN, deg/s².
    pub rot_accel_deg_per_s2: Option<u16>,
    /// SETRA with a negative argument (deceleration), deg/s².
    pub rot_decel_deg_per_s2: Option<u16>,
    /// VEL/RVEL (or PULSE while idle) are re-sent at least this often, ms.
    /// Must stay well under the robot's 2 s watchdog.
    pub refresh_ms: u64,
    /// A motion request not renewed for this long decays to zero, ms: a
    /// stalled caller must not leave the robot driving.
    pub setpoint_timeout_ms: u64,
    /// The robot's watchdog, ms (CONFIG reports it; 2000 on ARCOS). After a
    /// silence this long the robot may have stopped and would revive at the
    /// last speed, so the driver sends VEL 0 / RVEL 0 first.
    pub robot_watchdog_ms: u64,
    /// Wait for each SYNC reply, ms.
    pub sync_timeout_ms: u64,
    /// Handshake attempts per baud rate.
    pub sync_tries_per_baud: u32,
    /// Listen before SYNC0 for SIPs of a robot left open, ms.
    pub listen_ms: u64,
    /// Wait for the CONFIG reply after OPEN, ms (the packet is optional).
    pub config_timeout_ms: u64,
    /// No valid packet for this long: the link is declared lost, ms.
    pub link_timeout_ms: u64,
    /// Pause between reconnection attempts after a lost link, ms.
    pub reconnect_interval_ms: u64,
    /// Sonar on after OPEN (the follower does not use it; off halves SIP size).
    pub sonar: bool,
    /// Override DistConvFactor, mm per position unit (unset: from the subclass).
    pub dist_mm_per_unit: Option<f64>,
    /// Deceleration the driver commands (SETA, negative) before it turns the
    /// motors off, mm/s²: unpowered motors do not brake, so an e-stop first
    /// brakes the robot to rest with this, then cuts power.
    pub brake_decel_mm_per_s2: u16,
    /// The same for turning (SETRA, negative), deg/s².
    pub brake_rot_decel_deg_per_s2: u16,
    /// Longest wait for the robot to report rest before the motors go off
    /// anyway, ms.
    pub brake_timeout_ms: u64,
}

impl Default for PioneerConfig {
    fn default() -> Self {
        Self {
            port: PathBuf::from("/dev/ttyS0"),
            baud: 9600,
            probe_other_bauds: true,
            max_vel_mm_per_s: 700.0,
            max_rvel_deg_per_s: 90.0,
            trans_accel_mm_per_s2: None,
            trans_decel_mm_per_s2: None,
            rot_accel_deg_per_s2: None,
            rot_decel_deg_per_s2: None,
            refresh_ms: 500,
            setpoint_timeout_ms: 1000,
            robot_watchdog_ms: 2000,
            sync_timeout_ms: 1000,
            sync_tries_per_baud: 3,
            listen_ms: 250,
            config_timeout_ms: 1000,
            link_timeout_ms: 4000,
            reconnect_interval_ms: 1000,
            sonar: false,
            dist_mm_per_unit: None,
            brake_decel_mm_per_s2: 1000,
            brake_rot_decel_deg_per_s2: 300,
            brake_timeout_ms: 2500,
        }
    }
}

fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}

impl PioneerConfig {
    /// Bauds in the order they are tried.
    pub fn bauds(&self) -> Vec<u32> {
        let mut out = vec![self.baud];
        if self.probe_other_bauds {
            out.extend(STANDARD_BAUDS.iter().filter(|&&b| b != self.baud));
        }
        out
    }
    /// See [`Self::refresh_ms`].
    pub fn refresh(&self) -> Duration {
        ms(self.refresh_ms)
    }
    /// See [`Self::setpoint_timeout_ms`].
    pub fn setpoint_timeout(&self) -> Duration {
        ms(self.setpoint_timeout_ms)
    }
    /// Silence after which the robot's watchdog may have tripped: three
    /// quarters of it, so scheduling jitter cannot slip past the real trip.
    pub fn watchdog_guard(&self) -> Duration {
        ms(self.robot_watchdog_ms * 3 / 4)
    }
    /// See [`Self::sync_timeout_ms`].
    pub fn sync_timeout(&self) -> Duration {
        ms(self.sync_timeout_ms)
    }
    /// See [`Self::listen_ms`].
    pub fn listen(&self) -> Duration {
        ms(self.listen_ms)
    }
    /// See [`Self::config_timeout_ms`].
    pub fn config_timeout(&self) -> Duration {
        ms(self.config_timeout_ms)
    }
    /// See [`Self::link_timeout_ms`].
    pub fn link_timeout(&self) -> Duration {
        ms(self.link_timeout_ms)
    }
    /// See [`Self::reconnect_interval_ms`].
    pub fn reconnect_interval(&self) -> Duration {
        ms(self.reconnect_interval_ms)
    }
    /// See [`Self::brake_timeout_ms`].
    pub fn brake_timeout(&self) -> Duration {
        ms(self.brake_timeout_ms)
    }
}

impl Validate for PioneerConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        if !STANDARD_BAUDS.contains(&self.baud) {
            return Err(ConfigError::OutOfRange {
                key: key_path(prefix, "baud"),
                value: self.baud.to_string(),
                allowed: format!("expected one of {STANDARD_BAUDS:?}"),
            });
        }
        check_range(
            prefix,
            "max_vel_mm_per_s",
            self.max_vel_mm_per_s,
            0.0,
            1200.0,
        )?;
        check_range(
            prefix,
            "max_rvel_deg_per_s",
            self.max_rvel_deg_per_s,
            0.0,
            300.0,
        )?;
        for (key, v) in [
            ("trans_accel_mm_per_s2", self.trans_accel_mm_per_s2),
            ("trans_decel_mm_per_s2", self.trans_decel_mm_per_s2),
            ("rot_accel_deg_per_s2", self.rot_accel_deg_per_s2),
            ("rot_decel_deg_per_s2", self.rot_decel_deg_per_s2),
        ] {
            if let Some(v) = v {
                check_range(prefix, key, v, 1, 10_000)?;
            }
        }
        check_range(
            prefix,
            "robot_watchdog_ms",
            self.robot_watchdog_ms,
            200,
            60_000,
        )?;
        // The refresh must beat the guard, or every refresh would look like a trip.
        check_range(
            prefix,
            "refresh_ms",
            self.refresh_ms,
            20,
            self.robot_watchdog_ms / 2,
        )?;
        check_range(
            prefix,
            "setpoint_timeout_ms",
            self.setpoint_timeout_ms,
            50,
            60_000,
        )?;
        check_range(prefix, "sync_timeout_ms", self.sync_timeout_ms, 20, 10_000)?;
        check_range(
            prefix,
            "sync_tries_per_baud",
            self.sync_tries_per_baud,
            1,
            50,
        )?;
        check_range(prefix, "listen_ms", self.listen_ms, 0, 5_000)?;
        check_range(
            prefix,
            "config_timeout_ms",
            self.config_timeout_ms,
            0,
            10_000,
        )?;
        check_range(prefix, "link_timeout_ms", self.link_timeout_ms, 300, 60_000)?;
        check_range(
            prefix,
            "reconnect_interval_ms",
            self.reconnect_interval_ms,
            10,
            60_000,
        )?;
        if let Some(d) = self.dist_mm_per_unit {
            check_range(prefix, "dist_mm_per_unit", d, 0.01, 100.0)?;
        }
        check_range(
            prefix,
            "brake_decel_mm_per_s2",
            self.brake_decel_mm_per_s2,
            100,
            10_000,
        )?;
        check_range(
            prefix,
            "brake_rot_decel_deg_per_s2",
            self.brake_rot_decel_deg_per_s2,
            30,
            3_000,
        )?;
        check_range(prefix, "brake_timeout_ms", self.brake_timeout_ms, 0, 10_000)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::config::from_toml_str;

    #[test]
    fn defaults_validate_and_probe_configured_baud_first() {
        let cfg: PioneerConfig = from_toml_str("baud = 38400\n", "test").expect("valid");
        assert_eq!(cfg.bauds(), vec![38400, 9600, 19200, 115200, 57600]);
        assert!(cfg.watchdog_guard() > cfg.refresh());
    }

    #[test]
    fn bad_values_name_their_key() {
        let err = from_toml_str::<PioneerConfig>("baud = 1234\n", "t").expect_err("bad baud");
        assert!(err.to_string().contains("baud"), "{err}");
        let err =
            from_toml_str::<PioneerConfig>("refresh_ms = 1500\n", "t").expect_err("slow refresh");
        assert!(err.to_string().contains("refresh_ms"), "{err}");
        let err = from_toml_str::<PioneerConfig>("max_vel_mm_per_s = nan\n", "t").expect_err("nan");
        assert!(err.to_string().contains("max_vel_mm_per_s"), "{err}");
        let err = from_toml_str::<PioneerConfig>("sped = 1\n", "t").expect_err("typo");
        assert!(err.to_string().contains("sped"), "{err}");
    }
}
