//! `agent.toml`: the whole robot-agent configuration, one section per part.
//!
//! ```toml
//! robot_id = "p3at-1"
//! [zenoh]    # sf_shared::config::ZenohSettings
//! [camera]   # crate::capture::CaptureConfig
//! [follow]   # crate::control::FollowConfig
//! [pioneer]  # crate::pioneer::PioneerConfig
//! [agent]    # AgentSettings: loop rates, which liveliness means "server up"
//! ```

use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate, ZenohSettings};
use sf_shared::keys::{validate_name, RobotKeys};

use crate::capture::CaptureConfig;
use crate::control::FollowConfig;
use crate::pioneer::PioneerConfig;

/// Node name in keys (`follow/<robot>/alive/robot-agent`, telemetry).
pub const NODE_NAME: &str = "robot-agent";
/// Node name of the perception server whose token is watched by default.
pub const SERVER_NODE_NAME: &str = "perception-server";

/// Loop rates and the liveliness key of the perception server.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentSettings {
    /// Control loop rate, Hz.
    pub control_rate_hz: f64,
    /// RobotStatus rate, Hz.
    pub status_rate_hz: f64,
    /// Telemetry period, seconds.
    pub telemetry_period_s: f64,
    /// Liveliness key expression whose tokens mean "a perception server is
    /// serving this robot" (default `follow/<robot>/alive/perception-server`;
    /// wildcards allowed, alive while any matching token exists).
    pub server_liveliness_key: Option<String>,
    /// Power the motors when following starts (and off at an e-stop).
    pub manage_motors: bool,
    /// A command whose `issued_ns` is further than this from the agent's
    /// wall clock (either way) is refused, seconds: a delayed or replayed
    /// StartFollowing or ClearEStop must not act. EStop and StopFollowing
    /// always act (stopping is never stale).
    pub max_command_age_s: f64,
}

impl Default for AgentSettings {
    fn default() -> Self {
        Self {
            control_rate_hz: 20.0,
            status_rate_hz: 10.0,
            telemetry_period_s: 1.0,
            server_liveliness_key: None,
            manage_motors: true,
            max_command_age_s: 10.0,
        }
    }
}

impl Validate for AgentSettings {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "control_rate_hz", self.control_rate_hz, 1.0, 200.0)?;
        check_range(prefix, "status_rate_hz", self.status_rate_hz, 0.1, 100.0)?;
        check_range(
            prefix,
            "telemetry_period_s",
            self.telemetry_period_s,
            0.1,
            3600.0,
        )?;
        check_range(
            prefix,
            "max_command_age_s",
            self.max_command_age_s,
            0.1,
            3600.0,
        )?;
        if let Some(key) = &self.server_liveliness_key {
            if key.is_empty() || key.starts_with('/') || key.ends_with('/') {
                return Err(ConfigError::OutOfRange {
                    key: key_path(prefix, "server_liveliness_key"),
                    value: format!("{key:?}"),
                    allowed:
                        "a zenoh key expression such as \"follow/p3at-1/alive/perception-server\""
                            .into(),
                });
            }
        }
        Ok(())
    }
}

/// The agent's configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// This robot's id (one key chunk).
    pub robot_id: String,
    /// How to join zenoh.
    pub zenoh: ZenohSettings,
    /// Cameras.
    pub camera: CaptureConfig,
    /// Follow controller.
    pub follow: FollowConfig,
    /// The Pioneer driver.
    pub pioneer: PioneerConfig,
    /// Loop rates and liveliness.
    pub agent: AgentSettings,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            robot_id: "p3at-1".into(),
            zenoh: ZenohSettings::default(),
            camera: CaptureConfig::default(),
            follow: FollowConfig::default(),
            pioneer: PioneerConfig::default(),
            agent: AgentSettings::default(),
        }
    }
}

impl AgentConfig {
    /// The robot's keys.
    pub fn keys(&self) -> Result<RobotKeys, ConfigError> {
        RobotKeys::new(&self.robot_id).map_err(|e| ConfigError::OutOfRange {
            key: "robot_id".into(),
            value: format!("{:?}", self.robot_id),
            allowed: e.to_string(),
        })
    }

    /// The liveliness key expression watched for the perception server.
    pub fn server_liveliness_key(&self) -> Result<String, ConfigError> {
        match &self.agent.server_liveliness_key {
            Some(key) => Ok(key.clone()),
            None => self
                .keys()?
                .alive(SERVER_NODE_NAME)
                .map_err(|e| ConfigError::OutOfRange {
                    key: "agent.server_liveliness_key".into(),
                    value: SERVER_NODE_NAME.into(),
                    allowed: e.to_string(),
                }),
        }
    }
}

impl Validate for AgentConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        validate_name("robot id", &self.robot_id).map_err(|e| ConfigError::OutOfRange {
            key: key_path(prefix, "robot_id"),
            value: format!("{:?}", self.robot_id),
            allowed: e.to_string(),
        })?;
        self.zenoh.validate(&key_path(prefix, "zenoh"))?;
        self.camera.validate(&key_path(prefix, "camera"))?;
        self.follow.validate(&key_path(prefix, "follow"))?;
        self.pioneer.validate(&key_path(prefix, "pioneer"))?;
        self.agent.validate(&key_path(prefix, "agent"))?;
        // The driver clamps too, but the controller must never ask for more
        // than the driver allows or its speed limit would be a lie.
        let driver_max_m_per_s = self.pioneer.max_vel_mm_per_s / 1000.0;
        if self.follow.max_linear_m_per_s > driver_max_m_per_s + 1e-9 {
            return Err(ConfigError::OutOfRange {
                key: key_path(prefix, "follow.max_linear_m_per_s"),
                value: self.follow.max_linear_m_per_s.to_string(),
                allowed: format!("at most pioneer.max_vel_mm_per_s / 1000 = {driver_max_m_per_s}"),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::config::from_toml_str;

    #[test]
    fn an_empty_file_is_a_complete_default_config() {
        let cfg: AgentConfig = from_toml_str("", "test").expect("defaults");
        assert_eq!(cfg.follow.target_distance_m, 2.0);
        assert_eq!(
            cfg.server_liveliness_key().expect("key"),
            "follow/p3at-1/alive/perception-server"
        );
    }

    #[test]
    fn the_example_config_loads() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/config/agent.toml");
        if !sf_shared::test_support::require_inputs(
            "the_example_config_loads",
            &sf_shared::test_support::missing_files([&path]),
            "it is tracked in git: restore deploy/config/agent.toml",
        ) {
            return;
        }
        let cfg: AgentConfig = sf_shared::config::load_toml(&path).expect("example loads");
        assert!(!cfg.robot_id.is_empty());
    }

    #[test]
    fn bad_robot_id_and_nested_keys_are_named() {
        let err = from_toml_str::<AgentConfig>("robot_id = \"a/b\"", "test").expect_err("id");
        assert!(err.to_string().contains("robot_id"), "{err}");
        let err = from_toml_str::<AgentConfig>("[follow]\ntarget_distance_m = 50.0", "test")
            .expect_err("distance");
        assert!(
            err.to_string().contains("follow.target_distance_m"),
            "{err}"
        );
    }

    #[test]
    fn controller_faster_than_driver_is_refused() {
        let err = from_toml_str::<AgentConfig>(
            "[follow]\nmax_linear_m_per_s = 0.9\n[pioneer]\nmax_vel_mm_per_s = 500.0",
            "test",
        )
        .expect_err("faster than the driver");
        assert!(
            err.to_string().contains("follow.max_linear_m_per_s"),
            "{err}"
        );
    }
}
