//! The simulated world: scenarios, real-photo people, stereo rendering.
//!
//! The simulation shows the real perception server real people: each person
//! is a crop of a real photo ([`appearance`]) drawn as a billboard at its
//! true place, in each eye by the exact pinhole geometry of the configured
//! rig ([`geometry`], [`render`]), so the true range and bearing of every
//! person are known for each frame. A scenario file ([`scenario`]) says who
//! walks where, and how the light changes; [`world`] loads it and renders
//! the pair the robot sees from its true pose at any time; [`source`] is
//! that as the agent's camera (`robot_agent::capture::StereoSource`), on a
//! real-time or a lock-step clock; [`truth`] is what every frame writes down.
//!
//! Geometry and scenario logic are pure; images are OpenCV `Mat`s (8-bit
//! BGR, as the capture path hands them on).

pub mod appearance;
pub mod geometry;
pub mod render;
pub mod scenario;
pub mod source;
pub mod truth;
pub mod world;

use std::path::PathBuf;

pub use appearance::{builtin_appearance, default_asset_dirs, Appearance, AppearanceSpec};
pub use geometry::{Eye, ImageRect, RobotPose};
pub use render::{composite_pair, Backdrop, PersonTruth, PlacedPerson, RenderedPair, SceneView};
pub use scenario::{PersonRole, Scenario};
pub use source::{
    FixedPose, LockStepGate, MeasuredLatency, Pacing, PoseProvider, SimStereoSource, TruthLog,
    VirtualLatency,
};
pub use world::{PersonState, World};

/// A failure to load or render the simulated world.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The scenario file is invalid.
    #[error(transparent)]
    Config(#[from] sf_shared::config::ConfigError),
    /// An image the scenario needs is not installed.
    #[error("image {file} not found in {searched:?}: run `bash deploy/setup.sh`")]
    AssetMissing {
        /// The file name.
        file: String,
        /// The folders looked in.
        searched: Vec<PathBuf>,
    },
    /// An image file does not decode.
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
    /// A person refers to an appearance nobody defines.
    #[error("person {person}: unknown appearance {appearance:?}")]
    UnknownAppearance {
        /// The person.
        person: String,
        /// The name they use.
        appearance: String,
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

impl SceneError {
    pub(crate) fn cv(context: &'static str) -> impl Fn(opencv::Error) -> SceneError {
        move |err| SceneError::OpenCv {
            context,
            message: err.message,
        }
    }
}
