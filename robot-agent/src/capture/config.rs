//! `[camera]` in `agent.toml`: which source, resolution, rate, exposure, JPEG.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate};
use sf_shared::pairing::DEFAULT_MAX_MESSAGE_BYTES;
use sf_shared::wire::CameraSettings;

/// Where pairs come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// Two webcams through V4L2; `left`/`right` are device paths.
    V4l2,
    /// Two video files; `left`/`right` are the files.
    VideoFiles,
    /// Two image folders (or one folder, told apart by prefixes).
    ImageFolders,
    /// The simulated scene rendered from the simulated robot's pose.
    Sim,
    /// No cameras: the agent only drives (perception gets frames elsewhere).
    None,
}

/// The capture settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaptureConfig {
    /// Which source.
    pub source: SourceKind,
    /// Left device / file / folder.
    pub left: Option<PathBuf>,
    /// Right device / file / folder.
    pub right: Option<PathBuf>,
    /// Image folders: only files whose names start with this (left side).
    pub left_prefix: String,
    /// Image folders: only files whose names start with this (right side).
    pub right_prefix: String,
    /// Image width, pixels (sources are resized to it when they differ).
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Capture rate, Hz (cameras are asked for it; file sources are paced to it).
    pub frame_rate_hz: f64,
    /// Manual exposure in the driver's units (V4L2: 100 us steps); unset = automatic.
    pub exposure: Option<f64>,
    /// V4L2 pixel format, e.g. `MJPG` (two 640x480 YUYV streams at 15 Hz
    /// rarely fit one USB 2 bus).
    pub fourcc: Option<String>,
    /// Start file sources again at the end instead of stopping.
    pub loop_playback: bool,
    /// JPEG quality, 1-100.
    pub jpeg_quality: u8,
    /// Largest encoded StereoFrame sent as one message; larger pairs go as
    /// two halves (0 always splits; the default never does).
    pub max_message_bytes: usize,
}

impl Default for CaptureConfig {
    fn default() -> Self {
        Self {
            source: SourceKind::V4l2,
            left: Some(PathBuf::from("/dev/video0")),
            right: Some(PathBuf::from("/dev/video2")),
            left_prefix: String::new(),
            right_prefix: String::new(),
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 15.0,
            exposure: None,
            fourcc: Some("MJPG".into()),
            loop_playback: true,
            jpeg_quality: 80,
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
        }
    }
}

impl CaptureConfig {
    /// The settings as they travel in every frame.
    pub fn camera_settings(&self) -> CameraSettings {
        CameraSettings {
            width_px: self.width_px,
            height_px: self.height_px,
            frame_rate_hz: self.frame_rate_hz as f32,
            jpeg_quality: self.jpeg_quality,
            exposure: self.exposure.map(|e| e as f32),
        }
    }

    /// Period between pairs, ns.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.frame_rate_hz) as u64
    }
}

impl Validate for CaptureConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "width_px", self.width_px, 16, 4096)?;
        check_range(prefix, "height_px", self.height_px, 16, 4096)?;
        check_range(prefix, "frame_rate_hz", self.frame_rate_hz, 0.1, 120.0)?;
        check_range(prefix, "jpeg_quality", self.jpeg_quality, 1, 100)?;
        if let Some(exposure) = self.exposure {
            check_range(prefix, "exposure", exposure, 0.0, 1e6)?;
        }
        if let Some(fourcc) = &self.fourcc {
            if fourcc.chars().count() != 4 || !fourcc.is_ascii() {
                return Err(ConfigError::OutOfRange {
                    key: key_path(prefix, "fourcc"),
                    value: format!("{fourcc:?}"),
                    allowed: "expected four ASCII characters, e.g. \"MJPG\"".into(),
                });
            }
        }
        let needs_paths = matches!(
            self.source,
            SourceKind::V4l2 | SourceKind::VideoFiles | SourceKind::ImageFolders
        );
        if needs_paths {
            for (key, value) in [("left", &self.left), ("right", &self.right)] {
                if value.is_none() {
                    return Err(ConfigError::OutOfRange {
                        key: key_path(prefix, key),
                        value: "unset".into(),
                        allowed: format!("required for source = {:?}", self.source),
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
    use sf_shared::config::from_toml_str;

    #[test]
    fn defaults_are_two_v4l2_cameras_at_15_hz() {
        let cfg: CaptureConfig = from_toml_str("", "test").expect("defaults");
        assert_eq!(cfg.source, SourceKind::V4l2);
        assert_eq!(cfg.frame_rate_hz, 15.0);
        assert_eq!(cfg.period_ns(), 66_666_666);
        assert_eq!(cfg.camera_settings().jpeg_quality, 80);
    }

    #[test]
    fn file_sources_need_both_paths() {
        let mut cfg: CaptureConfig = from_toml_str("source = \"video_files\"", "test").expect("ok");
        cfg.right = None;
        let err = cfg.validate("camera").expect_err("missing right");
        assert!(err.to_string().contains("camera.right"), "{err}");
    }

    #[test]
    fn bad_quality_and_fourcc_name_their_keys() {
        let err = from_toml_str::<CaptureConfig>("jpeg_quality = 0", "test").expect_err("q");
        assert!(err.to_string().contains("jpeg_quality"), "{err}");
        let err = from_toml_str::<CaptureConfig>("fourcc = \"MJPEG\"", "test").expect_err("cc");
        assert!(err.to_string().contains("fourcc"), "{err}");
    }
}
