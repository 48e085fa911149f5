//! Configuration files: TOML, one per node, strict.
//!
//! Every config struct denies unknown keys (a typo is an error, not a silently
//! ignored setting) and implements [`Validate`], which names the offending key
//! with its full dotted path. The sections both nodes use live here; each node
//! composes them into its own file type.

use std::path::{Path, PathBuf};

use serde::{de::DeserializeOwned, Deserialize, Serialize};

use crate::geometry::PinholeRig;

/// A configuration problem, naming the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key, or a value of the wrong type.
    #[error("invalid config {origin}: {message}")]
    Parse {
        /// The file, or `<inline>`.
        origin: String,
        /// The parser's message, which names the key and line.
        message: String,
    },
    /// A value outside its allowed range.
    #[error("config key `{key}` = {value} is out of range: {allowed}")]
    OutOfRange {
        /// Dotted path of the key, e.g. `rig.baseline_m`.
        key: String,
        /// The value found.
        value: String,
        /// What is allowed.
        allowed: String,
    },
}

/// Range checks of a config section.
pub trait Validate {
    /// Checks every value; `prefix` is the dotted path of this section
    /// (empty at the top level) so errors can name the full key.
    fn validate(&self, prefix: &str) -> Result<(), ConfigError>;
}

/// Joins a section prefix and a key name.
pub fn key_path(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}

/// Checks `min <= value <= max` for the key `prefix.key`.
pub fn check_range<T: PartialOrd + std::fmt::Display>(
    prefix: &str,
    key: &str,
    value: T,
    min: T,
    max: T,
) -> Result<(), ConfigError> {
    // NaN fails both comparisons, so it is rejected too.
    if value >= min && value <= max {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key: key_path(prefix, key),
            value: value.to_string(),
            allowed: format!("expected {min} to {max}"),
        })
    }
}

/// Parses and validates a config from TOML text; `origin` names it in errors.
pub fn from_toml_str<T: DeserializeOwned + Validate>(
    text: &str,
    origin: &str,
) -> Result<T, ConfigError> {
    let value: T = toml::from_str(text).map_err(|err| ConfigError::Parse {
        origin: origin.to_string(),
        message: err.to_string().trim_end().replace('\n', " | "),
    })?;
    value.validate("")?;
    Ok(value)
}

/// Reads, parses and validates a config file.
pub fn load_toml<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    from_toml_str(&text, &path.display().to_string())
}

/// The stereo rig as configured. Defaults are the paper's: 640x480, 54 deg
/// horizontal field of view, 94 mm baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigConfig {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Horizontal field of view, degrees (used when `focal_px` is not set).
    pub hfov_deg: f64,
    /// Focal length in pixels; overrides `hfov_deg`. Equivalent to the
    /// paper's `f / delta` (focal length over pixel pitch).
    pub focal_px: Option<f64>,
    /// Principal point x, pixels (default: image centre).
    pub cx_px: Option<f64>,
    /// Principal point y, pixels (default: image centre).
    pub cy_px: Option<f64>,
    /// Baseline between the optical centres, metres.
    pub baseline_m: f64,
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            width_px: 640,
            height_px: 480,
            hfov_deg: 54.0,
            focal_px: None,
            cx_px: None,
            cy_px: None,
            baseline_m: 0.094,
        }
    }
}

impl RigConfig {
    /// The pinhole model this section describes.
    pub fn pinhole(&self) -> PinholeRig {
        let mut rig = PinholeRig::from_fov(
            self.width_px,
            self.height_px,
            self.hfov_deg,
            self.baseline_m,
        );
        if let Some(f) = self.focal_px {
            rig.focal_px = f;
        }
        if let Some(cx) = self.cx_px {
            rig.cx_px = cx;
        }
        if let Some(cy) = self.cy_px {
            rig.cy_px = cy;
        }
        rig
    }
}

impl Validate for RigConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "width_px", self.width_px, 16, 8192)?;
        check_range(prefix, "height_px", self.height_px, 16, 8192)?;
        check_range(prefix, "hfov_deg", self.hfov_deg, 5.0, 170.0)?;
        if let Some(f) = self.focal_px {
            check_range(prefix, "focal_px", f, 10.0, 100_000.0)?;
        }
        if let Some(cx) = self.cx_px {
            check_range(prefix, "cx_px", cx, 0.0, f64::from(self.width_px))?;
        }
        if let Some(cy) = self.cy_px {
            check_range(prefix, "cy_px", cy, 0.0, f64::from(self.height_px))?;
        }
        check_range(prefix, "baseline_m", self.baseline_m, 0.01, 2.0)
    }
}

/// How a node joins the zenoh network. The default is a peer that neither
/// listens nor connects, with multicast scouting off.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSettings {
    /// A zenoh JSON5 config file; when set, the fields below are applied on top of it.
    pub config_file: Option<PathBuf>,
    /// `peer` or `client` (a `router` is zenohd's job).
    pub mode: Option<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.10:7447`.
    pub connect: Vec<String>,
    /// Multicast scouting. Off by default: on a shared robot network it
    /// auto-connects to every zenoh node it finds.
    pub multicast_scouting: bool,
    /// Opt-in to listen without authentication on an address other than
    /// loopback (plain `tcp/0.0.0.0:7447`): anyone on that network may then
    /// drive the robot and read its cameras. Off by default, when such a
    /// listener is refused (`sf_shared::session`); on, it logs a warning at
    /// start. The secure layout (mutual TLS, docs/deploy.md) needs no opt-in.
    pub insecure_open_lan: bool,
}

impl ZenohSettings {
    /// Settings that listen on `endpoint` (loopback tests: `tcp/127.0.0.1:PORT`).
    pub fn listening(endpoint: &str) -> Self {
        Self {
            listen: vec![endpoint.to_string()],
            ..Self::default()
        }
    }

    /// Settings that connect to `endpoint` and do not listen.
    pub fn connecting(endpoint: &str) -> Self {
        Self {
            connect: vec![endpoint.to_string()],
            ..Self::default()
        }
    }
}

impl Validate for ZenohSettings {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        if let Some(mode) = &self.mode {
            if mode != "peer" && mode != "client" {
                return Err(ConfigError::OutOfRange {
                    key: key_path(prefix, "mode"),
                    value: format!("{mode:?}"),
                    allowed: "expected \"peer\" or \"client\"".into(),
                });
            }
        }
        for (key, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for endpoint in list {
                if !endpoint.contains('/') {
                    return Err(ConfigError::OutOfRange {
                        key: key_path(prefix, key),
                        value: format!("{endpoint:?}"),
                        allowed: "expected endpoints like \"tcp/127.0.0.1:7447\"".into(),
                    });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize, Default)]
    #[serde(deny_unknown_fields, default)]
    struct NodeFile {
        rig: RigConfig,
        zenoh: ZenohSettings,
    }

    impl Validate for NodeFile {
        fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
            self.rig.validate(&key_path(prefix, "rig"))?;
            self.zenoh.validate(&key_path(prefix, "zenoh"))
        }
    }

    #[test]
    fn empty_file_gives_the_paper_rig() {
        let cfg: NodeFile = from_toml_str("", "test").unwrap();
        assert_eq!(cfg.rig.pinhole(), PinholeRig::paper());
        assert!(!cfg.zenoh.multicast_scouting);
    }

    #[test]
    fn unknown_key_is_an_error_that_names_it() {
        let err = from_toml_str::<NodeFile>("[rig]\nbaseline_mm = 94\n", "test").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("baseline_mm"), "{text}");
    }

    #[test]
    fn out_of_range_value_names_the_full_key() {
        let err = from_toml_str::<NodeFile>("[rig]\nbaseline_m = 94.0\n", "test").unwrap_err();
        assert!(
            matches!(&err, ConfigError::OutOfRange { key, .. } if key == "rig.baseline_m"),
            "{err}"
        );
    }

    #[test]
    fn nan_is_out_of_range() {
        let err = from_toml_str::<NodeFile>("[rig]\nhfov_deg = nan\n", "test").unwrap_err();
        assert!(err.to_string().contains("rig.hfov_deg"), "{err}");
    }

    #[test]
    fn focal_override_replaces_fov() {
        let cfg: NodeFile =
            from_toml_str("[rig]\nfocal_px = 500.0\ncx_px = 300.0\n", "test").unwrap();
        let rig = cfg.rig.pinhole();
        assert_eq!(rig.focal_px, 500.0);
        assert_eq!(rig.cx_px, 300.0);
        assert_eq!(rig.cy_px, 240.0);
    }

    #[test]
    fn bad_zenoh_mode_is_refused() {
        let err = from_toml_str::<NodeFile>("[zenoh]\nmode = \"router\"\n", "test").unwrap_err();
        assert!(err.to_string().contains("zenoh.mode"), "{err}");
    }

    #[test]
    fn missing_file_says_which() {
        let err = load_toml::<NodeFile>(Path::new("/nonexistent/x.toml")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/x.toml"), "{err}");
    }
}
