//! Person appearances: rectangles cut from real photographs.
//!
//! The simulated cameras must show real people so that the real network
//! detects them; the photos are the ones `deploy/setup.sh` installs
//! (`test-data/bus.jpg`, `test-data/zidane.jpg`) and Debian's opencv-doc
//! samples. Each crop was chosen by looking at the photo and checked with
//! `perception-server detect` (docs/simulation.md). A crop is a billboard of
//! known physical height standing on (or floating above) the floor.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, Rect};
use opencv::prelude::*;
use opencv::{core, imgcodecs, imgproc};
use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate};

use super::SceneError;

/// Where setup puts the opencv-doc sample images.
pub const OPENCV_SAMPLES_DIR: &str = "/usr/share/doc/opencv-doc/examples/data";

/// A person cut from a photo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AppearanceSpec {
    /// The name scenarios refer to.
    pub name: String,
    /// The photo's file name, looked up in the asset folders.
    pub file: String,
    /// The crop in the photo: `[x, y, width, height]`, pixels.
    pub rect_px: [i32; 4],
    /// Physical height the crop's rows span, metres.
    pub height_m: f64,
    /// Height of the crop's bottom edge above the floor, metres (0 for a
    /// crop that ends at the feet).
    #[serde(default)]
    pub bottom_m: f64,
}

impl Validate for AppearanceSpec {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let [x, y, w, h] = self.rect_px;
        check_range(prefix, "rect_px.x", x, 0, 20_000)?;
        check_range(prefix, "rect_px.y", y, 0, 20_000)?;
        check_range(prefix, "rect_px.width", w, 8, 20_000)?;
        check_range(prefix, "rect_px.height", h, 8, 20_000)?;
        check_range(prefix, "height_m", self.height_m, 0.2, 2.5)?;
        check_range(prefix, "bottom_m", self.bottom_m, 0.0, 2.0)?;
        if self.file.is_empty() {
            return Err(ConfigError::OutOfRange {
                key: key_path(prefix, "file"),
                value: "\"\"".into(),
                allowed: "expected an image file name".into(),
            });
        }
        Ok(())
    }
}

/// `(name, file, [x, y, w, h], height_m, bottom_m)` of the built-in crops.
const BUILTIN: &[(&str, &str, [i32; 4], f64, f64)] = &[
    // bus.jpg (810x1080): the man in the beige fleece coat and jeans,
    // head to shoes.
    ("bus-beige-coat", "bus.jpg", [40, 390, 186, 518], 1.80, 0.0),
    // bus.jpg: the man in the black coat over a red shirt, head to shoes.
    ("bus-black-coat", "bus.jpg", [222, 398, 128, 466], 1.76, 0.0),
    // basketball1.png (640x480, grey): the man on the left, head to ankles.
    (
        "basketball-grey",
        "basketball1.png",
        [24, 72, 150, 408],
        1.70,
        0.08,
    ),
    // messi5.jpg (548x342): the footballer mid-kick, crouched.
    ("messi-kick", "messi5.jpg", [64, 58, 400, 282], 1.30, 0.0),
    // zidane.jpg (1280x720): the bald man in the black suit, head to hips.
    (
        "zidane-suit",
        "zidane.jpg",
        [118, 196, 560, 524],
        0.95,
        0.82,
    ),
];

/// The built-in appearance called `name`.
pub fn builtin_appearance(name: &str) -> Option<AppearanceSpec> {
    BUILTIN
        .iter()
        .find(|(n, ..)| *n == name)
        .map(
            |&(name, file, rect_px, height_m, bottom_m)| AppearanceSpec {
                name: name.into(),
                file: file.into(),
                rect_px,
                height_m,
                bottom_m,
            },
        )
}

/// Names of all built-in appearances.
pub fn builtin_names() -> impl Iterator<Item = &'static str> {
    BUILTIN.iter().map(|(n, ..)| *n)
}

/// The folders images are looked up in: the workspace's `test-data/` (what
/// setup downloads) and the opencv-doc samples.
pub fn default_asset_dirs(workspace_root: &Path) -> Vec<PathBuf> {
    vec![
        workspace_root.join("test-data"),
        PathBuf::from(OPENCV_SAMPLES_DIR),
    ]
}

/// Finds `file` in `dirs` (an absolute or existing relative path is taken as is).
pub fn find_asset(file: &str, dirs: &[PathBuf]) -> Result<PathBuf, SceneError> {
    let direct = Path::new(file);
    if direct.is_file() && (direct.is_absolute() || direct.components().count() > 1) {
        return Ok(direct.to_path_buf());
    }
    dirs.iter()
        .map(|d| d.join(file))
        .find(|p| p.is_file())
        .ok_or_else(|| SceneError::AssetMissing {
            file: file.to_string(),
            searched: dirs.to_vec(),
        })
}

/// Reads an image file as 8-bit BGR.
pub fn read_bgr(path: &Path) -> Result<Mat, SceneError> {
    let undecodable = || SceneError::AssetUndecodable(path.to_path_buf());
    let image = imgcodecs::imread(path, imgcodecs::IMREAD_COLOR).map_err(|_| undecodable())?;
    if image.empty() {
        return Err(undecodable());
    }
    Ok(image)
}

/// A loaded appearance: the crop's pixels and its physical size.
#[derive(Debug, Clone)]
pub struct Appearance {
    /// Its name.
    pub name: String,
    /// The crop, 8-bit BGR.
    pub image: Mat,
    /// Physical height of the crop, metres.
    pub height_m: f64,
    /// Height of its bottom edge above the floor, metres.
    pub bottom_m: f64,
}

impl Appearance {
    /// Cuts the crop out of its photo, found in `dirs`.
    pub fn load(spec: &AppearanceSpec, dirs: &[PathBuf]) -> Result<Self, SceneError> {
        let path = find_asset(&spec.file, dirs)?;
        let photo = read_bgr(&path)?;
        Self::from_photo(spec, &photo, &path)
    }

    /// Cuts the crop out of an already decoded photo (`path` names it in errors).
    pub fn from_photo(spec: &AppearanceSpec, photo: &Mat, path: &Path) -> Result<Self, SceneError> {
        let [x, y, w, h] = spec.rect_px;
        if x + w > photo.cols() || y + h > photo.rows() {
            return Err(SceneError::CropOutside {
                name: spec.name.clone(),
                rect_px: spec.rect_px,
                image: path.to_path_buf(),
                width_px: photo.cols(),
                height_px: photo.rows(),
            });
        }
        let roi = Mat::roi(photo, Rect::new(x, y, w, h)).map_err(SceneError::cv("cropping"))?;
        let image = roi.try_clone().map_err(SceneError::cv("copying a crop"))?;
        Ok(Self {
            name: spec.name.clone(),
            image,
            height_m: spec.height_m,
            bottom_m: spec.bottom_m,
        })
    }

    /// Physical width of the billboard, metres (the crop's aspect ratio).
    pub fn width_m(&self) -> f64 {
        self.height_m * f64::from(self.image.cols()) / f64::from(self.image.rows())
    }

    /// A variant: mirrored left-right and/or hue rotated by `hue_shift_deg`.
    pub fn variant(&self, mirror: bool, hue_shift_deg: f64) -> Result<Self, SceneError> {
        let mut image = self.image.clone();
        if mirror {
            let mut flipped = Mat::default();
            core::flip(&image, &mut flipped, 1).map_err(SceneError::cv("mirroring"))?;
            image = flipped;
        }
        if hue_shift_deg != 0.0 {
            image = shift_hue(&image, hue_shift_deg)?;
        }
        Ok(Self {
            image,
            ..self.clone()
        })
    }
}

/// Rotates the hue of every pixel by `shift_deg` (OpenCV's 8-bit hue runs 0..180).
fn shift_hue(image: &Mat, shift_deg: f64) -> Result<Mat, SceneError> {
    let mut hsv = Mat::default();
    imgproc::cvt_color_def(image, &mut hsv, imgproc::COLOR_BGR2HSV)
        .map_err(SceneError::cv("converting to HSV"))?;
    let shift = (shift_deg / 2.0).round() as i32;
    let rows = hsv.rows();
    let cols = hsv.cols();
    for row in 0..rows {
        for col in 0..cols {
            let px = hsv
                .at_2d_mut::<core::Vec3b>(row, col)
                .map_err(SceneError::cv("reading a pixel"))?;
            px[0] = (i32::from(px[0]) + shift).rem_euclid(180) as u8;
        }
    }
    let mut bgr = Mat::default();
    imgproc::cvt_color_def(&hsv, &mut bgr, imgproc::COLOR_HSV2BGR)
        .map_err(SceneError::cv("converting from HSV"))?;
    Ok(bgr)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_is_valid_and_found_by_name() {
        for name in builtin_names() {
            let spec = builtin_appearance(name).expect("listed name resolves");
            spec.validate(name).expect("built-in crop is valid");
            assert_eq!(spec.name, name);
        }
        assert!(builtin_appearance("nobody").is_none());
    }

    #[test]
    fn crop_outside_the_photo_is_an_error() {
        let photo =
            Mat::new_rows_cols_with_default(100, 100, core::CV_8UC3, 0.into()).expect("mat");
        let spec = AppearanceSpec {
            name: "x".into(),
            file: "x.png".into(),
            rect_px: [50, 50, 60, 20],
            height_m: 1.7,
            bottom_m: 0.0,
        };
        let err = Appearance::from_photo(&spec, &photo, Path::new("x.png"))
            .expect_err("crop leaves the photo");
        assert!(err.to_string().contains("outside"), "{err}");
    }

    #[test]
    fn hue_shift_rotates_hue_and_mirror_flips() {
        // Left half pure red, right half pure green.
        let mut photo =
            Mat::new_rows_cols_with_default(10, 20, core::CV_8UC3, 0.into()).expect("mat");
        for row in 0..10 {
            for col in 0..20 {
                let px = photo.at_2d_mut::<core::Vec3b>(row, col).expect("px");
                *px = if col < 10 {
                    core::Vec3b::from([0, 0, 255])
                } else {
                    core::Vec3b::from([0, 255, 0])
                };
            }
        }
        let spec = AppearanceSpec {
            name: "x".into(),
            file: "x.png".into(),
            rect_px: [0, 0, 20, 10],
            height_m: 1.0,
            bottom_m: 0.0,
        };
        let a = Appearance::from_photo(&spec, &photo, Path::new("x.png")).expect("crop");
        let mirrored = a.variant(true, 0.0).expect("mirror");
        assert_eq!(
            *mirrored.image.at_2d::<core::Vec3b>(0, 0).expect("px"),
            core::Vec3b::from([0, 255, 0])
        );
        // Red (hue 0) shifted by 120 degrees is green.
        let shifted = a.variant(false, 120.0).expect("shift");
        let px = *shifted.image.at_2d::<core::Vec3b>(0, 0).expect("px");
        assert!(px[1] > 200 && px[2] < 30, "{px:?}");
        assert!((a.width_m() - 2.0).abs() < 1e-12);
    }
}
