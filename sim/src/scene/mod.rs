//! The simulated world: scenarios, real-photo people, stereo rendering.
//!
//! The simulation shows the real perception server real people: each person
//! is a crop of a real photo (`sf_test_kit::appearance`) drawn as a
//! billboard at its true place, in each eye by the exact pinhole geometry of
//! the configured rig (`sf_test_kit::geometry`, `sf_test_kit::render`), so
//! the true range and bearing of every person are known for each frame. A
//! scenario file ([`scenario`]) says who walks where, and how the light
//! changes; [`world`] loads it and renders the pair the robot sees from its
//! true pose at any time; [`source`] is that as the agent's camera
//! (`robot_agent::capture::StereoSource`), on a real-time or a lock-step
//! clock; [`truth`] is what every frame writes down.
//!
//! Geometry and scenario logic are pure; images are OpenCV `Mat`s (8-bit
//! BGR, as the capture path hands them on).

pub mod scenario;
pub mod source;
pub mod truth;
pub mod world;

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
    /// An image, a mask or a drawing step failed (the test kit's compositor).
    #[error(transparent)]
    Kit(#[from] sf_test_kit::KitError),
    /// A person refers to an appearance nobody defines.
    #[error("person {person}: unknown appearance {appearance:?}")]
    UnknownAppearance {
        /// The person.
        person: String,
        /// The name they use.
        appearance: String,
    },
    /// `SF_SIM_PEOPLE` holds something else than `cutout` or `rectangle`.
    #[error("SF_SIM_PEOPLE={0:?}: expected cutout or rectangle")]
    BadPeopleMode(String),
    /// `SF_SIM_CAMERAS` holds something else than `perfect`, `realistic`
    /// or `scenario`.
    #[error("SF_SIM_CAMERAS={0:?}: expected perfect, realistic or scenario")]
    BadCamerasMode(String),
}
