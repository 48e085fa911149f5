//! The perception server's config file (`perception-server run --config`).
//!
//! ```toml
//! [server]                  # this file's own section
//! method = "ours"           # or "paper": the paper's pipeline end to end
//! robots = ["p3at-1"]       # liveliness declared at start; others on first frame
//! template_dir = "templates"  # <robot>.json read at start, written by enrolment
//! [server.templates]        # per-robot template files (override template_dir)
//! p3at-1 = "templates/p3at-1.json"
//! [zenoh]   # sf_shared::config::ZenohSettings
//! [rig]     # sf_shared::config::RigConfig (the paper's rig by default)
//! [pose]    # pose::pipeline::PoseConfig
//! [ident]   # ident::IdentConfig, used to enrol (a template carries its own)
//! [fusion]  # fusion::FusionConfig
//! [track]   # track::TrackConfig
//! ```
//!
//! Relative paths are resolved against the config file's folder.
//!
//! `method = "paper"` ([`PipelineMethod::Paper`]) replaces, whatever the
//! file says for them: `[ident]` by [`IdentConfig::paper`] (hue-only
//! histogram of the region below the shoulders, threshold, best match),
//! `[fusion] method` by `centre` with `row_check` and `skew_correction`
//! off (no patch refinement: that is a keypoints step), `[track] filter`
//! off (each pair's measurement published raw), and `fast_path` /
//! `tracking_crops` off (both views whole on every pair). A template
//! carries its own `[ident]`: enrol with `perception-server enroll --paper`
//! (live enrolment uses the replaced `[ident]`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, RigConfig, Validate, ZenohSettings};
use sf_shared::keys::validate_name;

use crate::fusion::{FusionConfig, FusionMethod};
use crate::ident::IdentConfig;
use crate::pose::pipeline::PoseConfig;
use crate::track::TrackConfig;

/// Which pipeline the server runs (`[server] method`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PipelineMethod {
    /// This project's: the `[ident]`, `[fusion]` and `[track]` sections as
    /// configured (their defaults are the measured best).
    #[default]
    Ours,
    /// The paper's, exactly: see the module documentation.
    Paper,
}

/// The `[server]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerSection {
    /// `ours` (default) or `paper`: the paper's pipeline end to end, for
    /// comparison (module documentation).
    pub method: PipelineMethod,
    /// Node name in telemetry and liveliness keys.
    pub node_name: String,
    /// Robots served from the start (liveliness declared, templates loaded);
    /// any other robot is served from its first frame.
    pub robots: Vec<String>,
    /// Most robots served at once (the configured ones included); frames
    /// of further robots are dropped and counted
    /// (`payloads_over_robot_limit`) until an idle robot is evicted.
    pub max_robots: usize,
    /// A robot not configured in `robots` that sent nothing for this long,
    /// seconds, is evicted: its publishers, tokens, tracker and image are
    /// dropped (`robots_evicted`), making room for another.
    pub robot_idle_s: f64,
    /// The worker is stuck when no pair finished for this long, seconds,
    /// while frames waited: the server then exits with an error (its tokens
    /// go, systemd restarts it), as when the worker thread dies.
    pub worker_stall_s: f64,
    /// Folder of templates named `<robot>.json`; enrolment writes there.
    pub template_dir: Option<PathBuf>,
    /// Template file of a robot (takes precedence over `template_dir`).
    pub templates: BTreeMap<String, PathBuf>,
    /// Stereo calibration (our TOML or OpenCV YAML/XML); without it the
    /// `[rig]` pinhole model is used and the images are taken as rectified.
    pub calibration: Option<PathBuf>,
    /// Telemetry period, seconds.
    pub telemetry_period_s: f64,
    /// Run the right view on a crop around the left target's epipolar band
    /// (range limits from `[fusion]`). On by default: the full-frame look
    /// then costs 0.71 of both views whole at the same range error
    /// (docs/performance.md); `false` runs both views whole on every pair.
    pub fast_path: bool,
    /// With `fast_path`: while the target is tracked, run both views on crops
    /// around it (a full-frame look at an interval and whenever the track is
    /// not certain). On by default: 3x fewer milliseconds per pair than both
    /// views whole, range error 0.15 % against 0.41 % on the bench's pairs
    /// (docs/performance.md).
    pub tracking_crops: bool,
    /// Annotated previews (`image/jpeg` on `follow/<robot>/preview`) per
    /// second and robot; 0 turns them off (nothing is drawn then).
    pub preview_hz: f64,
    /// This server's id among several (`follow/_servers/alive/<id>`);
    /// default `<hostname>-<pid>`. Give each server a fixed one to keep its
    /// robots across restarts.
    pub id: Option<String>,
    /// Share the robots with the other live servers by rendezvous hashing
    /// over their liveliness (docs/deploy.md); a server alone serves
    /// everything either way.
    pub scale_out: bool,
}

impl Default for ServerSection {
    fn default() -> Self {
        Self {
            method: PipelineMethod::Ours,
            node_name: "perception-server".into(),
            robots: Vec::new(),
            max_robots: 16,
            robot_idle_s: 30.0,
            worker_stall_s: 10.0,
            template_dir: None,
            templates: BTreeMap::new(),
            calibration: None,
            telemetry_period_s: 1.0,
            fast_path: true,
            tracking_crops: true,
            preview_hz: 1.0,
            id: None,
            scale_out: true,
        }
    }
}

impl Validate for ServerSection {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let name_error = |key: &str, err: sf_shared::keys::InvalidName| ConfigError::OutOfRange {
            key: key_path(prefix, key),
            value: format!("{:?}", err.name),
            allowed: err.to_string(),
        };
        validate_name("node name", &self.node_name).map_err(|e| name_error("node_name", e))?;
        for robot in self.robots.iter().chain(self.templates.keys()) {
            validate_name("robot id", robot).map_err(|e| name_error("robots", e))?;
        }
        check_range(prefix, "max_robots", self.max_robots, 1, 1024)?;
        check_range(prefix, "robots", self.robots.len(), 0, self.max_robots)?;
        check_range(prefix, "robot_idle_s", self.robot_idle_s, 1.0, 86_400.0)?;
        check_range(prefix, "worker_stall_s", self.worker_stall_s, 1.0, 3600.0)?;
        if let Some(id) = &self.id {
            validate_name("server id", id).map_err(|e| name_error("id", e))?;
        }
        check_range(prefix, "preview_hz", self.preview_hz, 0.0, 30.0)?;
        check_range(
            prefix,
            "telemetry_period_s",
            self.telemetry_period_s,
            0.05,
            3600.0,
        )
    }
}

/// The whole file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// Server settings.
    pub server: ServerSection,
    /// How to join zenoh.
    pub zenoh: ZenohSettings,
    /// The rig's pinhole model (used when there is no calibration).
    pub rig: RigConfig,
    /// The pose network and decoder.
    pub pose: PoseConfig,
    /// Identification settings for enrolment.
    pub ident: IdentConfig,
    /// Stereo fusion.
    pub fusion: FusionConfig,
    /// The tracker.
    pub track: TrackConfig,
}

impl Validate for ServerConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        self.server.validate(&key_path(prefix, "server"))?;
        self.zenoh.validate(&key_path(prefix, "zenoh"))?;
        self.rig.validate(&key_path(prefix, "rig"))?;
        self.pose.validate(&key_path(prefix, "pose"))?;
        self.ident.validate(&key_path(prefix, "ident"))?;
        self.fusion.validate(&key_path(prefix, "fusion"))?;
        self.track.validate(&key_path(prefix, "track"))
    }
}

impl ServerConfig {
    /// Reads, validates, resolves relative paths against the file's folder
    /// and applies `[server] method` ([`ServerConfig::with_method`]).
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let mut config: Self = sf_shared::config::load_toml(path)?;
        let base = path.parent().unwrap_or(Path::new("."));
        config.resolve_paths(base);
        Ok(config.with_method())
    }

    /// The settings `[server] method` asks for: unchanged for `ours`; for
    /// `paper` the sections it replaces (module documentation) set to the
    /// paper's pipeline.
    pub fn with_method(mut self) -> Self {
        if self.server.method == PipelineMethod::Paper {
            self.ident = IdentConfig::paper();
            self.fusion.method = FusionMethod::Centre;
            self.fusion.row_check = false;
            self.fusion.skew_correction = false;
            self.fusion.refine.enabled = false;
            self.track.filter = false;
            self.server.fast_path = false;
            self.server.tracking_crops = false;
        }
        self
    }

    /// Makes every relative path in the file relative to `base`.
    pub fn resolve_paths(&mut self, base: &Path) {
        let resolve = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        if let Some(dir) = self.server.template_dir.as_mut() {
            resolve(dir);
        }
        for file in self.server.templates.values_mut() {
            resolve(file);
        }
        if let Some(file) = self.server.calibration.as_mut() {
            resolve(file);
        }
        if let Some(file) = self.zenoh.config_file.as_mut() {
            resolve(file);
        }
    }

    /// This server's id: `[server] id`, else [`default_server_id`].
    pub fn server_id(&self) -> String {
        self.server.id.clone().unwrap_or_else(default_server_id)
    }

    /// The template file of `robot`, if one is configured.
    pub fn template_path(&self, robot: &str) -> Option<PathBuf> {
        self.server.templates.get(robot).cloned().or_else(|| {
            self.server
                .template_dir
                .as_ref()
                .map(|dir| dir.join(format!("{robot}.json")))
        })
    }
}

/// `<hostname>-<pid>`, reduced to the characters a key chunk may hold:
/// unique among the servers of one fleet while this process lives.
pub fn default_server_id() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    server_id_from(&host, std::process::id())
}

/// The id for `host` and `pid`: characters other than ASCII letters,
/// digits, `-` and `_` become `_`, and the host is shortened so the id
/// fits a key chunk (64 bytes).
pub fn server_id_from(host: &str, pid: u32) -> String {
    let suffix = format!("-{pid}");
    let host: String = host
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .take(64 - suffix.len())
        .collect();
    let host = if host.is_empty() {
        "perception-server".to_string()
    } else {
        host
    };
    format!("{host}{suffix}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_is_a_valid_paper_rig_server() {
        let config: ServerConfig = sf_shared::config::from_toml_str("", "test").expect("valid");
        assert_eq!(
            config.rig.pinhole(),
            sf_shared::geometry::PinholeRig::paper()
        );
        assert_eq!(config.server.node_name, "perception-server");
    }

    #[test]
    fn a_bad_robot_name_names_its_key() {
        let err = sf_shared::config::from_toml_str::<ServerConfig>(
            "[server]\nrobots = [\"a/b\"]\n",
            "test",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("server.robots"), "{err}");
    }

    #[test]
    fn the_default_server_id_is_a_valid_key_chunk() {
        let long = "h".repeat(100);
        for host in ["ws-1.lab", "", "we*ird/host name\n", "  ", long.as_str()] {
            let id = server_id_from(host, 4242);
            validate_name("server id", &id).expect("valid");
            assert!(id.ends_with("-4242"), "{id}");
        }
        assert_eq!(server_id_from("ws-1.lab\n", 7), "ws-1_lab-7");
        validate_name("server id", &default_server_id()).expect("valid");
        let err =
            sf_shared::config::from_toml_str::<ServerConfig>("[server]\nid = \"a/b\"\n", "test")
                .unwrap_err()
                .to_string();
        assert!(err.contains("server.id"), "{err}");
    }

    #[test]
    fn unknown_keys_are_refused() {
        let err =
            sf_shared::config::from_toml_str::<ServerConfig>("[fusion]\nmethod_x = 1\n", "test")
                .unwrap_err()
                .to_string();
        assert!(err.contains("method_x"), "{err}");
    }

    #[test]
    fn the_paper_method_switches_every_stage_and_an_unknown_one_is_refused() {
        let ours: ServerConfig =
            sf_shared::config::from_toml_str("[server]\nmethod = \"ours\"\n", "test")
                .expect("valid");
        assert_eq!(ours.clone().with_method(), ServerConfig::default());
        let paper: ServerConfig = sf_shared::config::from_toml_str(
            "[server]\nmethod = \"paper\"\nfast_path = true\n[fusion]\nmethod = \"keypoints\"\n",
            "test",
        )
        .expect("valid");
        let paper = paper.with_method();
        assert_eq!(paper.ident, IdentConfig::paper());
        assert_eq!(paper.fusion.method, FusionMethod::Centre);
        assert!(!paper.fusion.row_check && !paper.fusion.skew_correction);
        assert!(!paper.fusion.refine.enabled);
        assert!(!paper.track.filter);
        assert!(!paper.server.fast_path && !paper.server.tracking_crops);
        // Everything else keeps the file's values and defaults.
        assert_eq!(
            paper.fusion.min_range_m,
            FusionConfig::default().min_range_m
        );
        assert_eq!(
            paper.track.lost_after_s,
            TrackConfig::default().lost_after_s
        );

        let err = sf_shared::config::from_toml_str::<ServerConfig>(
            "[server]\nmethod = \"papre\"\n",
            "test",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("papre") && err.contains("paper"), "{err}");
    }

    #[test]
    fn relative_paths_follow_the_config_file_and_templates_resolve_per_robot() {
        let mut config: ServerConfig = sf_shared::config::from_toml_str(
            "[server]\ntemplate_dir = \"t\"\n[server.templates]\nr2 = \"/abs/r2.json\"\n",
            "test",
        )
        .expect("valid");
        config.resolve_paths(Path::new("/etc/sf"));
        assert_eq!(
            config.template_path("r1"),
            Some(PathBuf::from("/etc/sf/t/r1.json"))
        );
        assert_eq!(
            config.template_path("r2"),
            Some(PathBuf::from("/abs/r2.json"))
        );
    }

    #[test]
    fn the_shipped_example_loads_and_matches_the_defaults_it_documents() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/config/server.toml");
        let config = ServerConfig::load(&path).expect("deploy/config/server.toml is valid");
        assert_eq!(config.fusion, FusionConfig::default());
        assert_eq!(config.track, TrackConfig::default());
        assert_eq!(config.rig, RigConfig::default());
        assert!(config
            .template_path("p3at-1")
            .is_some_and(|p| p.ends_with("deploy/config/templates/p3at-1.json")));
    }
}
