//! The real sources: V4L2 webcams, video files, image folders.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};
use sf_shared::unix_time_ns;

use super::{cv, CaptureConfig, CaptureError, CapturedPair, StereoSource};

/// Resizes `image` to `size` unless it already is; converts grey to BGR.
fn to_bgr_size(image: Mat, size: Size) -> Result<Mat, CaptureError> {
    let image = if image.channels() == 1 {
        let mut bgr = Mat::default();
        imgproc::cvt_color_def(&image, &mut bgr, imgproc::COLOR_GRAY2BGR)
            .map_err(cv("grey to BGR"))?;
        bgr
    } else {
        image
    };
    if image.size().map_err(cv("size"))? == size {
        return Ok(image);
    }
    // INTER_AREA only pays for itself when shrinking by 2 or more; for the
    // usual small rescale (768x576 to 640x480) it costs ~3 ms per image on
    // the bench machine against <1 ms for bilinear (benches/capture.rs).
    let shrink = f64::from(size.width) / f64::from(image.cols().max(1));
    let interpolation = if shrink <= 0.5 {
        imgproc::INTER_AREA
    } else {
        imgproc::INTER_LINEAR
    };
    let mut resized = Mat::default();
    imgproc::resize(&image, &mut resized, size, 0.0, 0.0, interpolation).map_err(cv("resize"))?;
    Ok(resized)
}

fn size_of(cfg: &CaptureConfig) -> Size {
    Size::new(cfg.width_px as i32, cfg.height_px as i32)
}

fn required<'a>(path: &'a Option<PathBuf>, key: &str) -> Result<&'a Path, CaptureError> {
    path.as_deref().ok_or_else(|| CaptureError::Open {
        what: format!("camera.{key}"),
        detail: "not set in the config".into(),
    })
}

// ------------------------------------------------------------------ V4L2

/// Two webcams through OpenCV's V4L2 backend.
///
/// Both cameras are `grab()`bed back to back (each returns as soon as its
/// driver hands over a frame) and only then `retrieve()`d (decoded), so the
/// skew is the time between two dequeues rather than two decodes. Each frame
/// is stamped when its grab returns. The driver's queue is cut to one buffer
/// where the driver allows it, so a grab returns the newest frame.
#[derive(Debug)]
pub struct V4l2Stereo {
    left: videoio::VideoCapture,
    right: videoio::VideoCapture,
    names: (String, String),
    size: Size,
}

fn open_camera(path: &Path, cfg: &CaptureConfig) -> Result<videoio::VideoCapture, CaptureError> {
    let what = path.display().to_string();
    let open_err = |detail: String| CaptureError::Open {
        what: what.clone(),
        detail,
    };
    let mut cam = videoio::VideoCapture::from_file(&what, videoio::CAP_V4L2)
        .map_err(|e| open_err(e.message))?;
    if !cam.is_opened().map_err(cv("is_opened"))? {
        return Err(open_err(
            "the V4L2 backend could not open it (missing, busy, or not a capture device)".into(),
        ));
    }
    // Settings a camera does not support are reported by `set` returning
    // false; they are not fatal (the frame size is checked on every frame).
    if let Some(fourcc) = &cfg.fourcc {
        let c: Vec<char> = fourcc.chars().collect();
        if let [a, b, c, d] = c[..] {
            let code = videoio::VideoWriter::fourcc(a, b, c, d).map_err(cv("fourcc"))?;
            cam.set(videoio::CAP_PROP_FOURCC, f64::from(code))
                .map_err(cv("set fourcc"))?;
        }
    }
    cam.set(videoio::CAP_PROP_FRAME_WIDTH, f64::from(cfg.width_px))
        .map_err(cv("set width"))?;
    cam.set(videoio::CAP_PROP_FRAME_HEIGHT, f64::from(cfg.height_px))
        .map_err(cv("set height"))?;
    cam.set(videoio::CAP_PROP_FPS, cfg.frame_rate_hz)
        .map_err(cv("set fps"))?;
    cam.set(videoio::CAP_PROP_BUFFERSIZE, 1.0)
        .map_err(cv("set buffer size"))?;
    match cfg.exposure {
        // V4L2 through OpenCV: 1 = manual, 3 = aperture priority (auto).
        Some(exposure) => {
            cam.set(videoio::CAP_PROP_AUTO_EXPOSURE, 1.0)
                .map_err(cv("set manual exposure"))?;
            cam.set(videoio::CAP_PROP_EXPOSURE, exposure)
                .map_err(cv("set exposure"))?;
        }
        None => {
            cam.set(videoio::CAP_PROP_AUTO_EXPOSURE, 3.0)
                .map_err(cv("set auto exposure"))?;
        }
    }
    Ok(cam)
}

impl V4l2Stereo {
    /// Opens both cameras with the configured settings.
    pub fn open(cfg: &CaptureConfig) -> Result<Self, CaptureError> {
        let left_path = required(&cfg.left, "left")?;
        let right_path = required(&cfg.right, "right")?;
        Ok(Self {
            left: open_camera(left_path, cfg)?,
            right: open_camera(right_path, cfg)?,
            names: (
                left_path.display().to_string(),
                right_path.display().to_string(),
            ),
            size: size_of(cfg),
        })
    }
}

impl StereoSource for V4l2Stereo {
    fn next_pair(&mut self) -> Result<CapturedPair, CaptureError> {
        let grab_err = |what: &str| CaptureError::Grab {
            what: what.to_string(),
            detail: "grab returned no frame".into(),
        };
        if !self.left.grab().map_err(cv("grab left"))? {
            return Err(grab_err(&self.names.0));
        }
        let left_capture_ns = unix_time_ns();
        if !self.right.grab().map_err(cv("grab right"))? {
            return Err(grab_err(&self.names.1));
        }
        let right_capture_ns = unix_time_ns();
        let mut left = Mat::default();
        let mut right = Mat::default();
        if !self
            .left
            .retrieve(&mut left, 0)
            .map_err(cv("retrieve left"))?
            || left.empty()
        {
            return Err(grab_err(&self.names.0));
        }
        if !self
            .right
            .retrieve(&mut right, 0)
            .map_err(cv("retrieve right"))?
            || right.empty()
        {
            return Err(grab_err(&self.names.1));
        }
        Ok(CapturedPair {
            left: to_bgr_size(left, self.size)?,
            right: to_bgr_size(right, self.size)?,
            left_capture_ns,
            right_capture_ns,
        })
    }

    fn describe(&self) -> String {
        format!("v4l2 {} + {}", self.names.0, self.names.1)
    }

    fn is_live(&self) -> bool {
        true
    }
}

// ------------------------------------------------------------ video files

/// Two video files played side by side (grab both, then retrieve), frames
/// stamped when read; optionally looping.
#[derive(Debug)]
pub struct VideoFilePair {
    paths: (PathBuf, PathBuf),
    left: videoio::VideoCapture,
    right: videoio::VideoCapture,
    size: Size,
    loop_playback: bool,
}

fn open_file(path: &Path) -> Result<videoio::VideoCapture, CaptureError> {
    let what = path.display().to_string();
    if !path.is_file() {
        return Err(CaptureError::Open {
            what,
            detail: "no such file".into(),
        });
    }
    let cam = videoio::VideoCapture::from_file(&what, videoio::CAP_ANY).map_err(|e| {
        CaptureError::Open {
            what: what.clone(),
            detail: e.message,
        }
    })?;
    if !cam.is_opened().map_err(cv("is_opened"))? {
        return Err(CaptureError::Open {
            what,
            detail: "no video backend could read it".into(),
        });
    }
    Ok(cam)
}

impl VideoFilePair {
    /// Opens both files.
    pub fn open(cfg: &CaptureConfig) -> Result<Self, CaptureError> {
        let left = required(&cfg.left, "left")?.to_path_buf();
        let right = required(&cfg.right, "right")?.to_path_buf();
        Ok(Self {
            left: open_file(&left)?,
            right: open_file(&right)?,
            paths: (left, right),
            size: size_of(cfg),
            loop_playback: cfg.loop_playback,
        })
    }

    fn read_once(&mut self) -> Result<Option<CapturedPair>, CaptureError> {
        if !self.left.grab().map_err(cv("grab left"))? {
            return Ok(None);
        }
        let left_capture_ns = unix_time_ns();
        if !self.right.grab().map_err(cv("grab right"))? {
            return Ok(None);
        }
        let right_capture_ns = unix_time_ns();
        let mut left = Mat::default();
        let mut right = Mat::default();
        let got_left = self
            .left
            .retrieve(&mut left, 0)
            .map_err(cv("retrieve left"))?;
        let got_right = self
            .right
            .retrieve(&mut right, 0)
            .map_err(cv("retrieve right"))?;
        if !got_left || !got_right || left.empty() || right.empty() {
            return Ok(None);
        }
        Ok(Some(CapturedPair {
            left: to_bgr_size(left, self.size)?,
            right: to_bgr_size(right, self.size)?,
            left_capture_ns,
            right_capture_ns,
        }))
    }
}

impl StereoSource for VideoFilePair {
    fn next_pair(&mut self) -> Result<CapturedPair, CaptureError> {
        if let Some(pair) = self.read_once()? {
            return Ok(pair);
        }
        if !self.loop_playback {
            return Err(CaptureError::EndOfStream(self.describe()));
        }
        // Rewind by reopening: seeking is inexact in many containers.
        self.left = open_file(&self.paths.0)?;
        self.right = open_file(&self.paths.1)?;
        self.read_once()?
            .ok_or_else(|| CaptureError::EndOfStream(format!("{} (no frames)", self.describe())))
    }

    fn describe(&self) -> String {
        format!(
            "video files {} + {}",
            self.paths.0.display(),
            self.paths.1.display()
        )
    }
}

// ----------------------------------------------------------- image folders

/// Pairs of still images from two folders (or one), matched by the part of
/// the file name after the side's prefix: `left07.jpg` pairs with
/// `right07.jpg`. Images are decoded from disk for every pair, as a camera's
/// MJPEG stream would be, and stamped when read.
#[derive(Debug)]
pub struct ImageFolderPair {
    pairs: Vec<(PathBuf, PathBuf)>,
    next: usize,
    size: Size,
    loop_playback: bool,
    description: String,
}

const IMAGE_EXTENSIONS: [&str; 5] = ["jpg", "jpeg", "png", "bmp", "ppm"];

fn images_by_suffix(
    dir: &Path,
    prefix: &str,
) -> Result<std::collections::BTreeMap<String, PathBuf>, CaptureError> {
    let entries = std::fs::read_dir(dir).map_err(|e| CaptureError::Open {
        what: dir.display().to_string(),
        detail: e.to_string(),
    })?;
    let mut found = std::collections::BTreeMap::new();
    for entry in entries.flatten() {
        let path = entry.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let is_image = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()));
        if let (true, Some(suffix)) = (is_image && path.is_file(), name.strip_prefix(prefix)) {
            found.insert(suffix.to_string(), path.clone());
        }
    }
    Ok(found)
}

impl ImageFolderPair {
    /// Lists both folders and pairs their images.
    pub fn open(cfg: &CaptureConfig) -> Result<Self, CaptureError> {
        let left_dir = required(&cfg.left, "left")?;
        let right_dir = required(&cfg.right, "right")?;
        let left = images_by_suffix(left_dir, &cfg.left_prefix)?;
        let right = images_by_suffix(right_dir, &cfg.right_prefix)?;
        let pairs: Vec<(PathBuf, PathBuf)> = left
            .into_iter()
            .filter_map(|(suffix, l)| right.get(&suffix).map(|r| (l, r.clone())))
            .collect();
        let description = format!(
            "image folders {}/{}* + {}/{}* ({} pairs)",
            left_dir.display(),
            cfg.left_prefix,
            right_dir.display(),
            cfg.right_prefix,
            pairs.len()
        );
        if pairs.is_empty() {
            return Err(CaptureError::Open {
                what: description,
                detail: "no image names match between the two sides".into(),
            });
        }
        Ok(Self {
            pairs,
            next: 0,
            size: size_of(cfg),
            loop_playback: cfg.loop_playback,
            description,
        })
    }

    /// Number of pairs found.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// True when no pairs were found (never, once opened).
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }
}

fn read_image(path: &Path) -> Result<Mat, CaptureError> {
    let image = imgcodecs::imread(path, imgcodecs::IMREAD_COLOR).map_err(cv("imread"))?;
    if image.empty() {
        return Err(CaptureError::Grab {
            what: path.display().to_string(),
            detail: "not a readable image".into(),
        });
    }
    Ok(image)
}

impl StereoSource for ImageFolderPair {
    fn next_pair(&mut self) -> Result<CapturedPair, CaptureError> {
        if self.next >= self.pairs.len() {
            if !self.loop_playback {
                return Err(CaptureError::EndOfStream(self.description.clone()));
            }
            self.next = 0;
        }
        let Some((left_path, right_path)) = self.pairs.get(self.next).cloned() else {
            return Err(CaptureError::EndOfStream(self.description.clone()));
        };
        self.next += 1;
        let left = read_image(&left_path)?;
        let left_capture_ns = unix_time_ns();
        let right = read_image(&right_path)?;
        let right_capture_ns = unix_time_ns();
        Ok(CapturedPair {
            left: to_bgr_size(left, self.size)?,
            right: to_bgr_size(right, self.size)?,
            left_capture_ns,
            right_capture_ns,
        })
    }

    fn describe(&self) -> String {
        self.description.clone()
    }
}

/// Opens the source the config names (all but `sim`, which needs the
/// simulated robot, and `none`).
pub fn open_configured(cfg: &CaptureConfig) -> Result<Box<dyn StereoSource>, CaptureError> {
    use super::SourceKind;
    match cfg.source {
        SourceKind::V4l2 => Ok(Box::new(V4l2Stereo::open(cfg)?)),
        SourceKind::VideoFiles => Ok(Box::new(VideoFilePair::open(cfg)?)),
        SourceKind::ImageFolders => Ok(Box::new(ImageFolderPair::open(cfg)?)),
        SourceKind::Sim | SourceKind::None => Err(CaptureError::Open {
            what: format!("camera source {:?}", cfg.source),
            detail: "built by the agent from the simulated robot, not from the config alone".into(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::SourceKind;

    const OPENCV_DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

    fn folder_cfg(dir: &Path) -> CaptureConfig {
        CaptureConfig {
            source: SourceKind::ImageFolders,
            left: Some(dir.to_path_buf()),
            right: Some(dir.to_path_buf()),
            left_prefix: "left".into(),
            right_prefix: "right".into(),
            loop_playback: false,
            ..CaptureConfig::default()
        }
    }

    #[test]
    fn image_folders_pair_by_name_and_resize() {
        let dir = Path::new(OPENCV_DATA);
        if !sf_shared::test_support::require_inputs(
            "image_folders_pair_by_name_and_resize",
            &sf_shared::test_support::missing_files([dir.join("left01.jpg")]),
            sf_shared::test_support::SETUP,
        ) {
            return;
        }
        let mut source = ImageFolderPair::open(&folder_cfg(dir)).expect("open");
        // left.jpg/right.jpg and left01..14 without 10: at least 13 pairs.
        assert!(source.len() >= 13, "{}", source.describe());
        let mut count = 0;
        loop {
            match source.next_pair() {
                Ok(pair) => {
                    count += 1;
                    assert_eq!((pair.left.cols(), pair.left.rows()), (640, 480));
                    assert_eq!(pair.left.channels(), 3);
                    assert_eq!(pair.right.size().ok(), pair.left.size().ok());
                    assert!(pair.right_capture_ns >= pair.left_capture_ns);
                }
                Err(CaptureError::EndOfStream(_)) => break,
                Err(e) => panic!("{e}"),
            }
        }
        assert_eq!(count, source.len());
    }

    #[test]
    fn image_folders_without_matches_are_an_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::write(dir.path().join("left1.jpg"), b"x").expect("write");
        std::fs::write(dir.path().join("right2.jpg"), b"x").expect("write");
        let err = ImageFolderPair::open(&folder_cfg(dir.path())).expect_err("no pairs");
        assert!(err.to_string().contains("no image names match"), "{err}");
    }

    #[test]
    fn an_unreadable_image_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::write(dir.path().join("left1.jpg"), b"not a jpeg").expect("write");
        std::fs::write(dir.path().join("right1.jpg"), b"not a jpeg").expect("write");
        let mut source = ImageFolderPair::open(&folder_cfg(dir.path())).expect("open");
        assert!(matches!(source.next_pair(), Err(CaptureError::Grab { .. })));
    }

    #[test]
    fn video_files_play_and_loop() {
        let video = Path::new(OPENCV_DATA).join("vtest.avi");
        if !sf_shared::test_support::require_inputs(
            "video_files_play_and_loop",
            &sf_shared::test_support::missing_files([&video]),
            sf_shared::test_support::SETUP,
        ) {
            return;
        }
        let cfg = CaptureConfig {
            source: SourceKind::VideoFiles,
            left: Some(video.clone()),
            right: Some(video),
            ..CaptureConfig::default()
        };
        let mut source = VideoFilePair::open(&cfg).expect("open");
        for _ in 0..3 {
            let pair = source.next_pair().expect("frame");
            assert_eq!((pair.left.cols(), pair.left.rows()), (640, 480));
        }
    }

    #[test]
    fn a_missing_device_is_an_open_error() {
        let cfg = CaptureConfig {
            left: Some(PathBuf::from("/dev/video-does-not-exist")),
            ..CaptureConfig::default()
        };
        assert!(matches!(
            V4l2Stereo::open(&cfg),
            Err(CaptureError::Open { .. })
        ));
        let cfg = CaptureConfig {
            source: SourceKind::VideoFiles,
            left: Some(PathBuf::from("/nonexistent.avi")),
            ..CaptureConfig::default()
        };
        assert!(matches!(
            VideoFilePair::open(&cfg),
            Err(CaptureError::Open { .. })
        ));
    }
}
