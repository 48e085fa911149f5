//! Target identification by clothes colour.
//!
//! The paper's method (Matsubara et al., §III): the region below the
//! shoulders of the target seen from the back is converted to HSV, a
//! histogram of hue alone is the template, and every detected person whose
//! histogram is similar enough to the template is the target.
//! [`IdentConfig::paper`] is exactly that; the default configuration adds
//! what measured better (docs/identification.md): per-channel equalisation
//! over the person's surround (robust to light level, gamma and colour casts
//! without depending on the rest of the scene), a hue x saturation
//! histogram with a slight hue blur, and an ambiguity report for look-alikes.
//!
//! The flow, each step its own module:
//!
//! 1. [`region`]: torso (shoulders to hips) and thigh polygons from the
//!    keypoints, clipped to the image (pure geometry).
//! 2. [`descriptor`]: normalise, convert to HSV, mask out pixels whose hue
//!    means nothing (unsaturated, too dark, clipped) and build the
//!    histograms with OpenCV (`cvtColor`, `calcHist`); compare them with
//!    `compareHist`. A region with too few coloured pixels has *no colour
//!    information* ([`IdentError::NoColourInformation`]), never a random match.
//! 3. [`decision`]: over all candidates in a frame, the best match above the
//!    threshold, or *ambiguous* when a second one is above the threshold and
//!    close to it or looks like it, so the tracker decides by motion and
//!    position instead (pure).
//! 4. [`template`]: the versioned JSON template file (descriptor, when and
//!    from what it was made, the config and thresholds), enrolment from a
//!    frame, and slow adaptation that only learns from confident,
//!    unambiguous matches.
//! 5. [`lighting`]: synthetic lighting changes and look-alikes, shared by
//!    the tests and the `ident_sweep` bench.
//!
//! The one-call API the server uses: [`describe`] (or [`describe_people`]
//! for a whole frame), [`similarity`], [`identify`], and
//! [`template::enroll`].

pub mod config;
pub mod decision;
pub mod descriptor;
pub mod lighting;
pub mod region;
pub mod template;

use std::path::PathBuf;

use opencv::core::Mat;

pub use config::{DescriptorKind, IdentConfig, Method, Normalisation};
pub use decision::{decide, decide_with_lookalikes, Decision};
pub use descriptor::{Descriptor, DescriptorSpec};
pub use region::PartIndices;
pub use template::{enroll, Enrolment, PersonChoice, Template, TemplateSource};

use crate::pose::Person;

/// An identification failure. The first three are outcomes for one person
/// (the caller keeps running and treats that person as "not comparable").
#[derive(Debug, thiserror::Error)]
pub enum IdentError {
    /// The keypoints do not place a torso inside the image (neck and a
    /// shoulder are needed).
    #[error(
        "no torso region: the neck and at least one shoulder must be detected inside the image"
    )]
    NoRegion,
    /// The torso is too small in the image to describe.
    #[error("the torso region covers {pixels} px, below the minimum of {min} px")]
    RegionTooSmall {
        /// Pixels in the region.
        pixels: u32,
        /// `min_region_px`.
        min: u32,
    },
    /// Too few pixels of the region have a meaningful hue (grey, black or
    /// white clothes, a grey image, darkness).
    #[error("no colour information: {coloured_percent:.1}% of the torso's pixels are coloured, below the minimum of {min_percent:.1}%")]
    NoColourInformation {
        /// Share of the region's pixels that passed the saturation and value masks, percent.
        coloured_percent: f32,
        /// `min_colour_fraction`, percent.
        min_percent: f32,
    },
    /// The image is not 8-bit, 3-channel BGR.
    #[error("the image must be 8-bit BGR (CV_8UC3); got OpenCV type {cv_type}")]
    NotBgr {
        /// OpenCV's type code of the image.
        cv_type: i32,
    },
    /// The descriptor was made with other settings than the template's.
    #[error("descriptor settings {descriptor:?} differ from the template's {template:?}: describe people with the template's config")]
    Incompatible {
        /// The template's settings.
        template: DescriptorSpec,
        /// The descriptor's settings.
        descriptor: DescriptorSpec,
    },
    /// Enrolment found nobody to take the template from.
    #[error("no person in the image has a describable torso")]
    NoPerson,
    /// `--person N` past the people detected.
    #[error("person {index} was asked for, but {count} people were detected (numbered from 0)")]
    PersonIndexOutOfRange {
        /// Index asked for.
        index: usize,
        /// People detected.
        count: usize,
    },
    /// OpenCV failed.
    #[error("OpenCV failed while {context}: {message}")]
    OpenCv {
        /// What we were doing.
        context: &'static str,
        /// OpenCV's message.
        message: String,
    },
    /// A template file could not be read or written.
    #[error("template {path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why (not a `source`: the message already says it).
        cause: std::io::Error,
    },
    /// A template file is not a valid template.
    #[error("template {path}: {message}")]
    BadTemplate {
        /// The file (or `<inline>`).
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl IdentError {
    /// True for the outcomes that concern one person's appearance (no region,
    /// too small, no colour) rather than a fault.
    pub fn is_per_person(&self) -> bool {
        matches!(
            self,
            IdentError::NoRegion
                | IdentError::RegionTooSmall { .. }
                | IdentError::NoColourInformation { .. }
        )
    }
}

/// Describes one person of a BGR image with COCO-18 keypoints (the
/// `mobilenet_thin` layout); see [`descriptor::describe_with_parts`] for
/// other layouts.
pub fn describe(
    image_bgr: &Mat,
    person: &Person,
    config: &IdentConfig,
) -> Result<Descriptor, IdentError> {
    descriptor::describe_with_parts(image_bgr, person, &PartIndices::coco18(), config)
}

/// Describes every person of one frame (image statistics computed once).
/// One result per person, in order.
pub fn describe_people(
    image_bgr: &Mat,
    people: &[Person],
    parts: &PartIndices,
    config: &IdentConfig,
) -> Result<Vec<Result<Descriptor, IdentError>>, IdentError> {
    let frame = descriptor::FrameColour::new(image_bgr, config)?;
    Ok(people
        .iter()
        .map(|person| frame.describe(person, parts))
        .collect())
}

/// Similarity of a descriptor to the template under the template's method:
/// larger is more alike, identical histograms score 1.
pub fn similarity(template: &Template, descriptor: &Descriptor) -> Result<f64, IdentError> {
    template.similarity(descriptor)
}

/// The decision over one frame's candidates (`None` where a person could
/// not be described), with the template's thresholds.
pub fn identify(
    template: &Template,
    candidates: &[Option<Descriptor>],
) -> Result<Decision, IdentError> {
    let similarities = candidates
        .iter()
        .map(|c| c.as_ref().map(|d| template.similarity(d)).transpose())
        .collect::<Result<Vec<_>, _>>()?;
    let config = &template.config;
    let mut pair_error = None;
    let decision = decide_with_lookalikes(
        &similarities,
        f64::from(config.accept_threshold),
        f64::from(config.ambiguity_margin),
        f64::from(config.lookalike_similarity),
        |a, b| match (candidates.get(a)?, candidates.get(b)?) {
            (Some(x), Some(y)) => {
                match descriptor::descriptor_similarity(x, y, config.method, config.lower_weight) {
                    Ok(s) => Some(s),
                    Err(err) => {
                        pair_error.get_or_insert(err);
                        None
                    }
                }
            }
            _ => None,
        },
    );
    match pair_error {
        Some(err) => Err(err),
        None => Ok(decision),
    }
}
