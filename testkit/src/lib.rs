//! stereo-follow's test kit: real people in a stereo pair of known geometry.
//!
//! One compositor serves the simulator, the perception server's tests and
//! bench, and the end-to-end tests: a person is a real photo's own pixels
//! with an alpha mask ([`appearance`]; the masks are made from the photos by
//! GrabCut seeded with the pose network's skeleton, see [`mask`]), drawn as a
//! billboard at its true range and bearing in each eye by the exact pinhole
//! geometry of the rig ([`geometry`], [`render`]), with per-eye placements
//! for capture skew, lighting changes and sensor noise. The rectangle mode
//! (the whole crop, photo background included) stays as an option.
//! [`stereo`] is the same compositor over a photo backdrop in the left
//! camera's frame, for accuracy tests and the perception server's bench.
//!
//! The robot agent never depends on this crate.

pub mod appearance;
pub mod camera;
pub mod chessboard;
pub mod geometry;
pub mod lens;
pub mod mask;
pub mod render;
pub mod skeleton;
pub mod stereo;

use std::path::PathBuf;

pub use appearance::{
    builtin_appearance, builtin_names, default_asset_dirs, Appearance, AppearanceSpec, Facing,
    PeopleMode,
};
pub use camera::{CameraImperfections, CameraPair, FrameCameras, RigError};
pub use geometry::{Eye, ImageRect, RobotPose};
pub use render::{
    composite_pair, composite_pair_skewed, Backdrop, Lighting, PersonTruth, PlacedPerson,
    RenderedPair, SceneView,
};

/// A failure to load or draw a person or a backdrop.
#[derive(Debug, thiserror::Error)]
pub enum KitError {
    /// An image is not installed.
    #[error("image {file} not found in {searched:?}: run `bash deploy/setup.sh`")]
    AssetMissing {
        /// The file name.
        file: String,
        /// The folders looked in.
        searched: Vec<PathBuf>,
    },
    /// An image file does not decode (or a video has no such frame).
    #[error("{0}: cannot decode as an image")]
    AssetUndecodable(PathBuf),
    /// A crop rectangle leaves its photo.
    #[error("appearance {name}: crop {rect_px:?} is outside {image} ({width_px}x{height_px})")]
    CropOutside {
        /// The appearance.
        name: String,
        /// Its rectangle.
        rect_px: [i32; 4],
        /// The photo.
        image: PathBuf,
        /// Photo width.
        width_px: i32,
        /// Photo height.
        height_px: i32,
    },
    /// A cut-out was asked for and its mask has not been made.
    #[error(
        "appearance {name}: no mask {path} (run `sf-sim masks`, which `bash deploy/setup.sh` runs, \
         or draw rectangles with `--people rectangles`)"
    )]
    MaskMissing {
        /// The appearance.
        name: String,
        /// Where it was looked for.
        path: PathBuf,
    },
    /// A mask file exists but does not fit its crop.
    #[error(
        "appearance {name}: mask {path} is {got}, the crop is {want}: run `sf-sim masks` again"
    )]
    MaskMismatch {
        /// The appearance.
        name: String,
        /// The mask file.
        path: PathBuf,
        /// Its size.
        got: String,
        /// The crop's size.
        want: String,
    },
    /// A file could not be read or written.
    #[error("{context} {path}: {source}")]
    Io {
        /// What we were doing.
        context: &'static str,
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A mask's description does not parse.
    #[error("{path}: {message}")]
    BadSidecar {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// OpenCV failed.
    #[error("OpenCV failed while {context}: {message}")]
    OpenCv {
        /// What we were doing.
        context: &'static str,
        /// OpenCV's message.
        message: String,
    },
}

impl KitError {
    /// Maps an OpenCV error, naming what we were doing.
    pub fn cv(context: &'static str) -> impl Fn(opencv::Error) -> KitError {
        move |err| KitError::OpenCv {
            context,
            message: err.message,
        }
    }
}
