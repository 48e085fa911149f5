//! Person appearances: real people cut from real photographs.
//!
//! The simulated cameras must show real people so that the real network
//! detects them; the photos are the ones `deploy/setup.sh` installs
//! (`test-data/bus.jpg`, `test-data/zidane.jpg`) and Debian's opencv-doc
//! samples (`messi5.jpg`, `basketball1.png`, frames of `vtest.avi`). Each
//! crop was chosen by looking at the photo and checked with
//! `perception-server detect` (docs/simulation.md). A crop is a billboard of
//! known physical height standing on (or floating above) the floor.
//!
//! By default a person is a cut-out: the crop's own pixels with an alpha
//! mask ([`crate::mask`] makes the masks; `sf-sim masks` writes them to
//! `test-data/masks/`), so no photo background walks with them.
//! [`PeopleMode::Rectangle`] draws the whole crop, background included.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, Rect, Scalar};
use opencv::prelude::*;
use opencv::{core, imgcodecs, imgproc, videoio};
use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate};

use crate::KitError;

/// Where setup puts the opencv-doc sample images.
pub const OPENCV_SAMPLES_DIR: &str = "/usr/share/doc/opencv-doc/examples/data";

/// Folder (under the first asset folder, `test-data/`) the masks live in.
pub const MASKS_DIR: &str = "masks";

/// Which way a person in a photo faces, as the camera sees them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Facing {
    /// Towards the camera (walking at it).
    #[default]
    Front,
    /// Away from the camera (the follow view).
    Back,
    /// Side view, walking towards the image's left.
    Left,
    /// Side view, walking towards the image's right.
    Right,
}

impl Facing {
    /// The facing a person walking `(forward_m, left_m)` in the robot's
    /// frame shows the robot's cameras; `None` for no movement.
    pub fn of_walk(forward_m: f64, left_m: f64) -> Option<Self> {
        if forward_m.hypot(left_m) < 1e-6 {
            return None;
        }
        Some(if forward_m.abs() >= left_m.abs() {
            if forward_m > 0.0 {
                Facing::Back
            } else {
                Facing::Front
            }
        } else if left_m > 0.0 {
            Facing::Left
        } else {
            Facing::Right
        })
    }

    /// The facing of the mirror image.
    pub fn mirrored(self) -> Self {
        match self {
            Facing::Left => Facing::Right,
            Facing::Right => Facing::Left,
            other => other,
        }
    }
}

/// How people are drawn.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum PeopleMode {
    /// The person's own pixels through their alpha mask (feathered edge).
    #[default]
    Cutout,
    /// The whole crop rectangle, photo background included.
    Rectangle,
}

/// A person cut from a photo (or a video frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AppearanceSpec {
    /// The name scenarios refer to.
    pub name: String,
    /// The photo's file name, looked up in the asset folders.
    pub file: String,
    /// For a video file: the frame, counted from 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<u32>,
    /// The crop in the photo: `[x, y, width, height]`, pixels.
    pub rect_px: [i32; 4],
    /// Physical height the crop's rows span, metres.
    pub height_m: f64,
    /// Height of the crop's bottom edge above the floor, metres (0 for a
    /// crop that ends at the feet).
    #[serde(default)]
    pub bottom_m: f64,
    /// Which way the person in the crop faces.
    #[serde(default)]
    pub facing: Facing,
    /// Other appearances of the same person seen from other sides; the
    /// renderer shows the one that matches their walking direction.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub views: Vec<String>,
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
        if let Some(frame) = self.frame {
            check_range(prefix, "frame", frame, 0, 1_000_000)?;
        }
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

// bus.jpg (810x1080): the man in the beige fleece coat and jeans, head to
// shoes.
const BUS_BEIGE: Builtin = Builtin {
    name: "bus-beige-coat",
    file: "bus.jpg",
    frame: None,
    rect_px: [40, 390, 186, 518],
    height_m: 1.80,
    bottom_m: 0.0,
    facing: Facing::Front,
};

// bus.jpg: the man in the black coat over a red shirt, head to shoes.
const BUS_BLACK: Builtin = Builtin {
    name: "bus-black-coat",
    file: "bus.jpg",
    frame: None,
    rect_px: [222, 398, 128, 466],
    height_m: 1.76,
    bottom_m: 0.0,
    facing: Facing::Front,
};

/// `bus-beige-coat` as `(file, [x, y, w, h], height_m, bottom_m)`.
pub const BUS_BEIGE_COAT: (&str, [i32; 4], f64, f64) = (
    BUS_BEIGE.file,
    BUS_BEIGE.rect_px,
    BUS_BEIGE.height_m,
    BUS_BEIGE.bottom_m,
);
/// `bus-black-coat` as `(file, [x, y, w, h], height_m, bottom_m)`.
pub const BUS_BLACK_COAT: (&str, [i32; 4], f64, f64) = (
    BUS_BLACK.file,
    BUS_BLACK.rect_px,
    BUS_BLACK.height_m,
    BUS_BLACK.bottom_m,
);

/// One built-in crop.
struct Builtin {
    name: &'static str,
    file: &'static str,
    frame: Option<u32>,
    rect_px: [i32; 4],
    height_m: f64,
    bottom_m: f64,
    facing: Facing,
}

/// The built-in crops: the one table of which photo, which rectangle is
/// which person (the perception server's tests and bench use it too).
const BUILTIN: &[Builtin] = &[
    BUS_BEIGE,
    BUS_BLACK,
    // basketball1.png (640x480, grey): the man on the left, head to ankles.
    Builtin {
        name: "basketball-grey",
        file: "basketball1.png",
        frame: None,
        rect_px: [24, 72, 150, 408],
        height_m: 1.70,
        bottom_m: 0.08,
        facing: Facing::Front,
    },
    // messi5.jpg (548x342): the footballer mid-kick, crouched, side on,
    // kicking towards the image's left.
    Builtin {
        name: "messi-kick",
        file: "messi5.jpg",
        frame: None,
        rect_px: [64, 58, 400, 282],
        height_m: 1.30,
        bottom_m: 0.0,
        facing: Facing::Left,
    },
    // zidane.jpg (1280x720): the bald man in the black suit, head to hips.
    Builtin {
        name: "zidane-suit",
        file: "zidane.jpg",
        frame: None,
        rect_px: [118, 196, 560, 524],
        height_m: 0.95,
        bottom_m: 0.82,
        facing: Facing::Front,
    },
    // vtest.avi frame 700 (768x576, seen from a first floor): the fair-haired
    // woman in a long black coat walking away, from behind, head to shoes.
    Builtin {
        name: "vtest-black-coat-back",
        file: "vtest.avi",
        frame: Some(700),
        rect_px: [106, 292, 41, 96],
        height_m: 1.68,
        bottom_m: 0.0,
        facing: Facing::Back,
    },
    // vtest.avi frame 700: the grey-haired man in a blue jacket and grey
    // trousers walking away, from behind.
    Builtin {
        name: "vtest-blue-jacket-back",
        file: "vtest.avi",
        frame: Some(700),
        rect_px: [275, 205, 38, 88],
        height_m: 1.75,
        bottom_m: 0.0,
        facing: Facing::Back,
    },
    // vtest.avi frame 700: the man in a black jacket and black trousers
    // walking to the image's right, side on.
    Builtin {
        name: "vtest-black-jacket-side",
        file: "vtest.avi",
        frame: Some(700),
        rect_px: [680, 210, 50, 100],
        height_m: 1.80,
        bottom_m: 0.0,
        facing: Facing::Right,
    },
    // vtest.avi frame 700: the man in a dark jacket and jeans walking
    // towards the camera.
    Builtin {
        name: "vtest-dark-jacket-front",
        file: "vtest.avi",
        frame: Some(700),
        rect_px: [371, 168, 37, 84],
        height_m: 1.78,
        bottom_m: 0.0,
        facing: Facing::Front,
    },
];

impl Builtin {
    fn spec(&self) -> AppearanceSpec {
        AppearanceSpec {
            name: self.name.into(),
            file: self.file.into(),
            frame: self.frame,
            rect_px: self.rect_px,
            height_m: self.height_m,
            bottom_m: self.bottom_m,
            facing: self.facing,
            views: Vec::new(),
        }
    }
}

/// The built-in appearance called `name`.
pub fn builtin_appearance(name: &str) -> Option<AppearanceSpec> {
    BUILTIN.iter().find(|b| b.name == name).map(Builtin::spec)
}

/// Names of all built-in appearances.
pub fn builtin_names() -> impl Iterator<Item = &'static str> {
    BUILTIN.iter().map(|b| b.name)
}

/// The folders images are looked up in: the workspace's `test-data/` (what
/// setup downloads, and the masks made from it) and the opencv-doc samples.
pub fn default_asset_dirs(workspace_root: &Path) -> Vec<PathBuf> {
    vec![
        workspace_root.join("test-data"),
        PathBuf::from(OPENCV_SAMPLES_DIR),
    ]
}

/// Finds `file` in `dirs` (an absolute or existing relative path is taken as is).
pub fn find_asset(file: &str, dirs: &[PathBuf]) -> Result<PathBuf, KitError> {
    let direct = Path::new(file);
    if direct.is_file() && (direct.is_absolute() || direct.components().count() > 1) {
        return Ok(direct.to_path_buf());
    }
    dirs.iter()
        .map(|d| d.join(file))
        .find(|p| p.is_file())
        .ok_or_else(|| KitError::AssetMissing {
            file: file.to_string(),
            searched: dirs.to_vec(),
        })
}

/// Reads an image file as 8-bit BGR.
pub fn read_bgr(path: &Path) -> Result<Mat, KitError> {
    let undecodable = || KitError::AssetUndecodable(path.to_path_buf());
    let image = imgcodecs::imread(path, imgcodecs::IMREAD_COLOR).map_err(|_| undecodable())?;
    if image.empty() {
        return Err(undecodable());
    }
    Ok(image)
}

/// Reads frame `index` (from 0) of a video file as 8-bit BGR.
pub fn read_video_frame(path: &Path, index: u32) -> Result<Mat, KitError> {
    let undecodable = || KitError::AssetUndecodable(path.to_path_buf());
    let name = path.to_str().ok_or_else(undecodable)?;
    let mut video =
        videoio::VideoCapture::from_file(name, videoio::CAP_ANY).map_err(|_| undecodable())?;
    if !video.is_opened().map_err(|_| undecodable())? {
        return Err(undecodable());
    }
    let mut frame = Mat::default();
    // Decode up to the frame: seeking is not exact in every container.
    for _ in 0..=index {
        if !video.read(&mut frame).map_err(|_| undecodable())? {
            return Err(undecodable());
        }
    }
    if frame.empty() {
        return Err(undecodable());
    }
    Ok(frame)
}

/// The photo (or video frame) of `spec`, found in `dirs`, and its path.
pub fn read_photo(spec: &AppearanceSpec, dirs: &[PathBuf]) -> Result<(Mat, PathBuf), KitError> {
    let path = find_asset(&spec.file, dirs)?;
    let photo = match spec.frame {
        Some(index) => read_video_frame(&path, index)?,
        None => read_bgr(&path)?,
    };
    Ok((photo, path))
}

/// Where `sf-sim masks` writes the mask of appearance `name` (PNG, one
/// 8-bit channel the size of the crop, 255 = person): under the first of
/// `dirs`.
pub fn mask_path(name: &str, dirs: &[PathBuf]) -> PathBuf {
    let base = dirs
        .first()
        .cloned()
        .unwrap_or_else(|| PathBuf::from("test-data"));
    base.join(MASKS_DIR).join(format!("{name}.png"))
}

/// A loaded appearance: the crop's pixels, its alpha and its physical size.
#[derive(Debug, Clone)]
pub struct Appearance {
    /// Its name.
    pub name: String,
    /// The crop, 8-bit BGR.
    pub image: Mat,
    /// Alpha, 8-bit one channel the crop's size (255 = person); `None`:
    /// the whole rectangle.
    pub alpha: Option<Mat>,
    /// Physical height of the crop, metres.
    pub height_m: f64,
    /// Height of its bottom edge above the floor, metres.
    pub bottom_m: f64,
    /// Which way the person faces.
    pub facing: Facing,
}

impl Appearance {
    /// Cuts the crop out of its photo, found in `dirs`; a cut-out also reads
    /// its mask (made by `sf-sim masks`) and feathers it.
    pub fn load(
        spec: &AppearanceSpec,
        dirs: &[PathBuf],
        mode: PeopleMode,
    ) -> Result<Self, KitError> {
        let (photo, path) = read_photo(spec, dirs)?;
        let rectangle = Self::from_photo(spec, &photo, &path)?;
        match mode {
            PeopleMode::Rectangle => Ok(rectangle),
            PeopleMode::Cutout => {
                let mask_file = mask_path(&spec.name, dirs);
                let mask = read_mask(&spec.name, &mask_file)?;
                rectangle.with_mask(&mask, &mask_file)
            }
        }
    }

    /// Cuts the crop out of an already decoded photo (`path` names it in errors).
    pub fn from_photo(spec: &AppearanceSpec, photo: &Mat, path: &Path) -> Result<Self, KitError> {
        let [x, y, w, h] = spec.rect_px;
        if x + w > photo.cols() || y + h > photo.rows() {
            return Err(KitError::CropOutside {
                name: spec.name.clone(),
                rect_px: spec.rect_px,
                image: path.to_path_buf(),
                width_px: photo.cols(),
                height_px: photo.rows(),
            });
        }
        let roi = Mat::roi(photo, Rect::new(x, y, w, h)).map_err(KitError::cv("cropping"))?;
        let image = roi.try_clone().map_err(KitError::cv("copying a crop"))?;
        Ok(Self {
            name: spec.name.clone(),
            image,
            alpha: None,
            height_m: spec.height_m,
            bottom_m: spec.bottom_m,
            facing: spec.facing,
        })
    }

    /// The same crop drawn through `mask` (8-bit, the crop's size, non-zero
    /// = person), feathered inwards: alpha ramps up over the mask's outer
    /// two pixels and is zero everywhere the mask is (`path` names the mask
    /// in errors).
    pub fn with_mask(mut self, mask: &Mat, path: &Path) -> Result<Self, KitError> {
        if mask.rows() != self.image.rows() || mask.cols() != self.image.cols() {
            return Err(KitError::MaskMismatch {
                name: self.name.clone(),
                path: path.to_path_buf(),
                got: format!("{}x{}", mask.cols(), mask.rows()),
                want: format!("{}x{}", self.image.cols(), self.image.rows()),
            });
        }
        self.alpha = Some(feathered(mask)?);
        Ok(self)
    }

    /// Physical width of the billboard, metres (the crop's aspect ratio).
    pub fn width_m(&self) -> f64 {
        self.height_m * f64::from(self.image.cols()) / f64::from(self.image.rows())
    }

    /// A variant: mirrored left-right and/or hue rotated by `hue_shift_deg`.
    pub fn variant(&self, mirror: bool, hue_shift_deg: f64) -> Result<Self, KitError> {
        let mut out = self.clone();
        if mirror {
            out.image = flipped(&self.image)?;
            out.alpha = self.alpha.as_ref().map(flipped).transpose()?;
            out.facing = self.facing.mirrored();
        }
        if hue_shift_deg != 0.0 {
            out.image = shift_hue(&out.image, hue_shift_deg)?;
        }
        Ok(out)
    }
}

fn flipped(image: &Mat) -> Result<Mat, KitError> {
    let mut out = Mat::default();
    core::flip(image, &mut out, 1).map_err(KitError::cv("mirroring"))?;
    Ok(out)
}

/// Reads a mask PNG as 8-bit one channel.
pub fn read_mask(name: &str, path: &Path) -> Result<Mat, KitError> {
    if !path.is_file() {
        return Err(KitError::MaskMissing {
            name: name.to_string(),
            path: path.to_path_buf(),
        });
    }
    let undecodable = || KitError::AssetUndecodable(path.to_path_buf());
    let mask = imgcodecs::imread(path, imgcodecs::IMREAD_GRAYSCALE).map_err(|_| undecodable())?;
    if mask.empty() {
        return Err(undecodable());
    }
    Ok(mask)
}

/// Pixels of the mask's edge ramp, crop pixels.
const FEATHER_PX: i32 = 2;

/// `min(mask, blur(mask))`: a soft edge that never reaches outside the mask.
fn feathered(mask: &Mat) -> Result<Mat, KitError> {
    let mut binary = Mat::default();
    imgproc::threshold(mask, &mut binary, 0.0, 255.0, imgproc::THRESH_BINARY)
        .map_err(KitError::cv("binarising a mask"))?;
    let mut blurred = Mat::default();
    let k = 2 * FEATHER_PX + 1;
    imgproc::blur_def(&binary, &mut blurred, core::Size::new(k, k))
        .map_err(KitError::cv("feathering a mask"))?;
    let mut alpha = Mat::default();
    core::min(&binary, &blurred, &mut alpha).map_err(KitError::cv("feathering a mask"))?;
    Ok(alpha)
}

/// Number of non-zero pixels of a one-channel mask.
pub fn mask_area(mask: &Mat) -> Result<i32, KitError> {
    core::count_non_zero(mask).map_err(KitError::cv("counting mask pixels"))
}

/// An all-person alpha (the rectangle) the size of `image`.
pub fn full_alpha(image: &Mat) -> Result<Mat, KitError> {
    Mat::new_rows_cols_with_default(
        image.rows(),
        image.cols(),
        core::CV_8UC1,
        Scalar::all(255.0),
    )
    .map_err(KitError::cv("allocating a mask"))
}

/// Rotates the hue of every pixel by `shift_deg` (OpenCV's 8-bit hue runs 0..180).
fn shift_hue(image: &Mat, shift_deg: f64) -> Result<Mat, KitError> {
    let mut hsv = Mat::default();
    imgproc::cvt_color_def(image, &mut hsv, imgproc::COLOR_BGR2HSV)
        .map_err(KitError::cv("converting to HSV"))?;
    let shift = (shift_deg / 2.0).round() as i32;
    let rows = hsv.rows();
    let cols = hsv.cols();
    for row in 0..rows {
        for col in 0..cols {
            let px = hsv
                .at_2d_mut::<core::Vec3b>(row, col)
                .map_err(KitError::cv("reading a pixel"))?;
            px[0] = (i32::from(px[0]) + shift).rem_euclid(180) as u8;
        }
    }
    let mut bgr = Mat::default();
    imgproc::cvt_color_def(&hsv, &mut bgr, imgproc::COLOR_HSV2BGR)
        .map_err(KitError::cv("converting from HSV"))?;
    Ok(bgr)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(rect_px: [i32; 4], height_m: f64) -> AppearanceSpec {
        AppearanceSpec {
            name: "x".into(),
            file: "x.png".into(),
            frame: None,
            rect_px,
            height_m,
            bottom_m: 0.0,
            facing: Facing::Left,
            views: Vec::new(),
        }
    }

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
    fn old_scenario_appearances_still_parse() {
        // A scenario's [[appearance]] entry from before facings and masks.
        let text = r#"{"name":"a","file":"bus.jpg","rect_px":[1,2,30,40],"height_m":1.7}"#;
        let spec: AppearanceSpec = serde_json::from_str(text).expect("parses");
        assert_eq!(spec.facing, Facing::Front);
        assert_eq!(spec.frame, None);
        assert!(spec.views.is_empty());
    }

    #[test]
    fn walking_direction_picks_the_facing() {
        assert_eq!(Facing::of_walk(1.0, 0.2), Some(Facing::Back));
        assert_eq!(Facing::of_walk(-1.0, 0.2), Some(Facing::Front));
        assert_eq!(Facing::of_walk(0.1, 1.0), Some(Facing::Left));
        assert_eq!(Facing::of_walk(0.1, -1.0), Some(Facing::Right));
        assert_eq!(Facing::of_walk(0.0, 0.0), None);
        assert_eq!(Facing::Left.mirrored(), Facing::Right);
        assert_eq!(Facing::Back.mirrored(), Facing::Back);
    }

    #[test]
    fn crop_outside_the_photo_is_an_error() {
        let photo =
            Mat::new_rows_cols_with_default(100, 100, core::CV_8UC3, 0.into()).expect("mat");
        let err = Appearance::from_photo(&spec([50, 50, 60, 20], 1.7), &photo, Path::new("x.png"))
            .expect_err("crop leaves the photo");
        assert!(err.to_string().contains("outside"), "{err}");
    }

    #[test]
    fn a_missing_or_misfit_mask_says_what_to_run() {
        let photo =
            Mat::new_rows_cols_with_default(100, 100, core::CV_8UC3, 0.into()).expect("mat");
        let a = Appearance::from_photo(&spec([0, 0, 20, 40], 1.7), &photo, Path::new("x.png"))
            .expect("crop");
        let err = read_mask("x", Path::new("/nonexistent/x.png")).expect_err("no mask");
        assert!(err.to_string().contains("sf-sim masks"), "{err}");
        let small = Mat::new_rows_cols_with_default(10, 10, core::CV_8UC1, 255.into()).expect("m");
        let err = a
            .with_mask(&small, Path::new("m.png"))
            .expect_err("wrong size");
        assert!(err.to_string().contains("10x10"), "{err}");
    }

    #[test]
    fn feathering_stays_inside_the_mask() {
        let mut mask = Mat::new_rows_cols_with_default(40, 20, core::CV_8UC1, 0.into()).expect("m");
        for row in 10..30 {
            for col in 5..15 {
                *mask.at_2d_mut::<u8>(row, col).expect("px") = 255;
            }
        }
        let alpha = feathered(&mask).expect("feather");
        for row in 0..40 {
            for col in 0..20 {
                let m = *mask.at_2d::<u8>(row, col).expect("px");
                let a = *alpha.at_2d::<u8>(row, col).expect("px");
                assert!(a <= m, "alpha {a} outside the mask at {row},{col}");
            }
        }
        // The centre is solid, the edge is soft.
        assert_eq!(*alpha.at_2d::<u8>(20, 10).expect("px"), 255);
        let edge = *alpha.at_2d::<u8>(20, 5).expect("px");
        assert!(edge > 0 && edge < 255, "{edge}");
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
        let a = Appearance::from_photo(&spec([0, 0, 20, 10], 1.0), &photo, Path::new("x.png"))
            .expect("crop");
        let mirrored = a.variant(true, 0.0).expect("mirror");
        assert_eq!(
            *mirrored.image.at_2d::<core::Vec3b>(0, 0).expect("px"),
            core::Vec3b::from([0, 255, 0])
        );
        assert_eq!(mirrored.facing, Facing::Right);
        // Red (hue 0) shifted by 120 degrees is green.
        let shifted = a.variant(false, 120.0).expect("shift");
        let px = *shifted.image.at_2d::<core::Vec3b>(0, 0).expect("px");
        assert!(px[1] > 200 && px[2] < 30, "{px:?}");
        assert!((a.width_m() - 2.0).abs() < 1e-12);
    }
}
