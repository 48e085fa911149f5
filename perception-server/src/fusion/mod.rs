//! Stereo fusion: the target's range and bearing from its detections in the
//! left and right images.
//!
//! This is the paper's "fuse the results, not the pixels" framework: each
//! camera finds and identifies people on its own, and only the target's
//! position is triangulated. Two range methods are offered:
//!
//! * [`FusionMethod::Centre`], the paper's: the disparity of the centre points
//!   of the target's region (the bounding box of its keypoints) in the two
//!   views, `Z = b*f / (delta*(u_l - u_r))` with `f/delta` the focal length in
//!   pixels.
//! * [`FusionMethod::Keypoints`], ours and the default: per-keypoint
//!   disparities of matched body parts, each checked against the epipolar
//!   constraint of a rectified rig (same row within a tolerance), combined by
//!   a weighted mean of those near the weighted median (robust to a
//!   misplaced keypoint, and not snapped to the decoder's ~3 px keypoint
//!   grid as a plain median is); their spread gives `sigma_Z`. A box
//!   centre moves whenever one view misses an extremity (a wrist, an ankle)
//!   that the other found; matched keypoints do not have that failure.
//!
//! [`associate`] decides which left person goes with which right person: the
//! target is accepted only if both views identify it (similarity at or above
//! `min_similarity` in each), its rows agree, and its disparity is positive and
//! inside the range limits. The module is pure: people and similarities in,
//! numbers or a typed refusal out.

pub mod refine;
pub mod skew;
mod stats;
#[cfg(test)]
pub mod synthetic;

use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate};
use sf_shared::geometry::PinholeRig;
use sf_shared::wire::RangeMethod;

use crate::pose::{Keypoint, Person};

/// How range is measured from a matched pair of people.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FusionMethod {
    /// The paper's: disparity of the centres of the two regions.
    Centre,
    /// Weighted median of per-keypoint disparities.
    Keypoints,
}

impl FusionMethod {
    /// The method as the wire message names it.
    pub fn wire(self) -> RangeMethod {
        match self {
            FusionMethod::Centre => RangeMethod::Centre,
            FusionMethod::Keypoints => RangeMethod::Keypoints,
        }
    }
}

/// A COCO-18 body part, in keypoint order (the index is the position in
/// [`Person::keypoints`]).
#[allow(missing_docs)] // The names are the documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CocoPart {
    Nose,
    Neck,
    RShoulder,
    RElbow,
    RWrist,
    LShoulder,
    LElbow,
    LWrist,
    RHip,
    RKnee,
    RAnkle,
    LHip,
    LKnee,
    LAnkle,
    REye,
    LEye,
    REar,
    LEar,
}

impl CocoPart {
    /// All parts in keypoint order.
    pub const ALL: [CocoPart; 18] = [
        CocoPart::Nose,
        CocoPart::Neck,
        CocoPart::RShoulder,
        CocoPart::RElbow,
        CocoPart::RWrist,
        CocoPart::LShoulder,
        CocoPart::LElbow,
        CocoPart::LWrist,
        CocoPart::RHip,
        CocoPart::RKnee,
        CocoPart::RAnkle,
        CocoPart::LHip,
        CocoPart::LKnee,
        CocoPart::LAnkle,
        CocoPart::REye,
        CocoPart::LEye,
        CocoPart::REar,
        CocoPart::LEar,
    ];

    /// Index of this part in a COCO-18 keypoint list.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// The parts used for range by default: torso, knees and head. Elbows,
/// wrists and ankles swing out of the body plane and are found less reliably.
pub fn default_range_parts() -> Vec<CocoPart> {
    vec![
        CocoPart::Neck,
        CocoPart::RShoulder,
        CocoPart::LShoulder,
        CocoPart::RHip,
        CocoPart::LHip,
        CocoPart::RKnee,
        CocoPart::LKnee,
        CocoPart::Nose,
        CocoPart::REar,
        CocoPart::LEar,
    ]
}

/// The `[fusion]` section of the perception server's config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Range method.
    pub method: FusionMethod,
    /// Largest row difference of a matched keypoint (rectified images), pixels.
    pub epipolar_tolerance_px: f64,
    /// Refuse a pair whose matched keypoints mostly lie on different rows
    /// ([`FusionError::RowsInconsistent`]). Off only for the paper's method
    /// (`[server] method = "paper"`), which has no such check.
    pub row_check: bool,
    /// Move the right view's people to the left capture time by the
    /// target's image velocity (`skew`), refusing a skew above
    /// `max_skew_ms`. Off only for the paper's method, which takes the two
    /// images as simultaneous.
    pub skew_correction: bool,
    /// Nearest accepted range, metres.
    pub min_range_m: f64,
    /// Farthest accepted range, metres.
    pub max_range_m: f64,
    /// Parts whose disparities give the range (`keypoints` method).
    pub keypoints: Vec<CocoPart>,
    /// Keypoints scoring below this in either view are not used.
    pub min_keypoint_score: f32,
    /// Fewest epipolar-consistent keypoints a range needs (`keypoints` method;
    /// `centre` needs this many keypoints to place a region in each view).
    pub min_matched_keypoints: usize,
    /// Similarity to the template (0..1) a person needs in each view to be
    /// the target; set it to the identification threshold.
    pub min_similarity: f64,
    /// A second, disjoint left/right pair this close in similarity to the best
    /// one makes the result ambiguous (the tracker decides by position).
    pub ambiguity_margin: f64,
    /// Smallest disparity standard deviation reported, pixels: the keypoint
    /// localisation limit, and the whole estimate for `centre`.
    pub disparity_sigma_floor_px: f64,
    /// Per-keypoint disparities further than this (or 2.5 robust sigmas,
    /// if more) from their median are outliers and left out of the mean,
    /// pixels. At least the decoder's keypoint grid (about 3 px).
    pub outlier_band_px: f64,
    /// Largest capture skew that is corrected; above it a pair is refused,
    /// because the target's image velocity cannot be extrapolated that far.
    pub max_skew_ms: f64,
    /// Sub-pixel refinement of keypoint disparities by patch matching
    /// (`keypoints` method, applied by the server and `locate`).
    pub refine: refine::RefineConfig,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            method: FusionMethod::Keypoints,
            epipolar_tolerance_px: 6.0,
            row_check: true,
            skew_correction: true,
            min_range_m: 0.5,
            max_range_m: 10.0,
            keypoints: default_range_parts(),
            min_keypoint_score: 0.3,
            min_matched_keypoints: 2,
            min_similarity: 0.5,
            ambiguity_margin: 0.05,
            disparity_sigma_floor_px: 0.5,
            outlier_band_px: 4.0,
            max_skew_ms: 100.0,
            refine: refine::RefineConfig::default(),
        }
    }
}

impl Validate for FusionConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(
            prefix,
            "epipolar_tolerance_px",
            self.epipolar_tolerance_px,
            0.1,
            200.0,
        )?;
        check_range(prefix, "min_range_m", self.min_range_m, 0.05, 100.0)?;
        check_range(
            prefix,
            "max_range_m",
            self.max_range_m,
            self.min_range_m,
            1000.0,
        )?;
        if self.keypoints.is_empty() {
            return Err(ConfigError::OutOfRange {
                key: key_path(prefix, "keypoints"),
                value: "[]".into(),
                allowed: "expected at least one COCO part name".into(),
            });
        }
        for (i, part) in self.keypoints.iter().enumerate() {
            if self.keypoints[..i].contains(part) {
                return Err(ConfigError::OutOfRange {
                    key: key_path(prefix, "keypoints"),
                    value: format!("{part:?} twice"),
                    allowed: "expected each part at most once".into(),
                });
            }
        }
        check_range(
            prefix,
            "min_keypoint_score",
            self.min_keypoint_score,
            0.0,
            1.0,
        )?;
        check_range(
            prefix,
            "min_matched_keypoints",
            self.min_matched_keypoints,
            1,
            CocoPart::ALL.len(),
        )?;
        check_range(prefix, "min_similarity", self.min_similarity, 0.0, 1.0)?;
        check_range(prefix, "ambiguity_margin", self.ambiguity_margin, 0.0, 1.0)?;
        check_range(
            prefix,
            "disparity_sigma_floor_px",
            self.disparity_sigma_floor_px,
            0.01,
            50.0,
        )?;
        check_range(prefix, "outlier_band_px", self.outlier_band_px, 0.0, 100.0)?;
        check_range(prefix, "max_skew_ms", self.max_skew_ms, 0.0, 1000.0)?;
        self.refine.validate(&key_path(prefix, "refine"))
    }
}

/// Which camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum View {
    /// The left (reference) camera.
    Left,
    /// The right camera.
    Right,
}

/// Why a left/right pair gives no target position.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusionError {
    /// No person in this view reaches the similarity threshold.
    #[error("no person in the {view:?} view is identified as the target (best similarity {best_similarity:.3}, need {min_similarity:.3})")]
    NotIdentified {
        /// The view.
        view: View,
        /// Best similarity found there (0 when the view has no people).
        best_similarity: f64,
        /// The threshold.
        min_similarity: f64,
    },
    /// Too few keypoints are found in both views to measure.
    #[error("only {usable} usable keypoints, need {needed}")]
    TooFewKeypoints {
        /// Keypoints that passed every check.
        usable: usize,
        /// The configured minimum.
        needed: usize,
    },
    /// Most matched keypoints lie on different rows: not the same person, or
    /// the rig is not rectified.
    #[error("rows disagree: median row offset {row_offset_px:.1} px, {rejected} of {matched} keypoints outside the {tolerance_px} px epipolar tolerance")]
    RowsInconsistent {
        /// Median left-minus-right row of the matched keypoints.
        row_offset_px: f64,
        /// Keypoints outside the tolerance.
        rejected: usize,
        /// Keypoints found in both views.
        matched: usize,
        /// The tolerance.
        tolerance_px: f64,
    },
    /// The right view sees the target at or left of where the left view does.
    #[error("disparity {disparity_px:.2} px is not positive")]
    NonPositiveDisparity {
        /// The measured disparity.
        disparity_px: f64,
    },
    /// The range is outside the configured limits.
    #[error("range {range_m:.2} m is outside {min_range_m} to {max_range_m} m")]
    OutOfRange {
        /// The measured range.
        range_m: f64,
        /// Lower limit.
        min_range_m: f64,
        /// Upper limit.
        max_range_m: f64,
    },
    /// The cameras fired too far apart to correct for motion.
    #[error("capture skew {skew_ms:.1} ms exceeds the {max_skew_ms} ms that can be corrected")]
    SkewTooLarge {
        /// Right minus left capture time.
        skew_ms: f64,
        /// The limit.
        max_skew_ms: f64,
    },
}

/// The target's position from one left/right pair of people.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StereoMeasurement {
    /// Distance along the optical axis, metres.
    pub range_m: f64,
    /// Bearing from the rig's midpoint, radians, positive left.
    pub bearing_rad: f64,
    /// One standard deviation of `range_m`.
    pub sigma_range_m: f64,
    /// One standard deviation of `bearing_rad`.
    pub sigma_bearing_rad: f64,
    /// Left-minus-right column, pixels.
    pub disparity_px: f64,
    /// One standard deviation of `disparity_px`.
    pub sigma_disparity_px: f64,
    /// Median left-minus-right row of the matched keypoints, pixels.
    pub row_offset_px: f64,
    /// Keypoints used (`keypoints`) or found in both views (`centre`).
    pub keypoints_used: usize,
    /// Keypoints dropped by the epipolar check.
    pub keypoints_rejected: usize,
    /// The method that measured it.
    pub method: FusionMethod,
}

impl StereoMeasurement {
    /// Position in the robot frame (origin at the rig's midpoint, x forward,
    /// y left), metres.
    pub fn position_m(&self) -> (f64, f64) {
        (self.range_m, self.range_m * self.bearing_rad.tan())
    }
}

/// A keypoint found in both views.
#[derive(Debug, Clone, Copy)]
struct MatchedKeypoint {
    left: Keypoint,
    right: Keypoint,
}

impl MatchedKeypoint {
    fn row_offset_px(&self) -> f64 {
        f64::from(self.left.y) - f64::from(self.right.y)
    }

    fn disparity_px(&self) -> f64 {
        f64::from(self.left.x) - f64::from(self.right.x)
    }

    fn mid_column_px(&self) -> f64 {
        (f64::from(self.left.x) + f64::from(self.right.x)) / 2.0
    }

    fn weight(&self) -> f64 {
        f64::from(self.left.score.min(self.right.score))
    }
}

fn usable(keypoint: Option<&Option<Keypoint>>, min_score: f32) -> Option<Keypoint> {
    keypoint
        .copied()
        .flatten()
        .filter(|k| k.score >= min_score && k.x.is_finite() && k.y.is_finite())
}

/// Keypoints of `parts` found (score at or above the minimum) in both views.
fn match_parts(
    left: &Person,
    right: &Person,
    parts: &[CocoPart],
    min_score: f32,
) -> Vec<MatchedKeypoint> {
    parts
        .iter()
        .filter_map(|part| {
            let i = part.index();
            Some(MatchedKeypoint {
                left: usable(left.keypoints.get(i), min_score)?,
                right: usable(right.keypoints.get(i), min_score)?,
            })
        })
        .collect()
}

/// Centre of the bounding box of a person's usable keypoints, with their count.
fn region_centre(person: &Person, min_score: f32) -> Option<((f64, f64), usize)> {
    let found: Vec<Keypoint> = (0..person.keypoints.len())
        .filter_map(|i| usable(person.keypoints.get(i), min_score))
        .collect();
    let first = found.first()?;
    let (mut x0, mut y0, mut x1, mut y1) = (first.x, first.y, first.x, first.y);
    for k in &found {
        x0 = x0.min(k.x);
        y0 = y0.min(k.y);
        x1 = x1.max(k.x);
        y1 = y1.max(k.y);
    }
    let centre = (
        (f64::from(x0) + f64::from(x1)) / 2.0,
        (f64::from(y0) + f64::from(y1)) / 2.0,
    );
    Some((centre, found.len()))
}

/// Range and bearing of one left/right pair of people, or why not.
///
/// With `row_check` (the default), rows are checked on the matched keypoints
/// of the configured parts for both methods (a region centre alone cannot
/// tell a mismatched pair from a rectification error): when most of them
/// violate the epipolar tolerance the pair is refused as
/// [`FusionError::RowsInconsistent`]. Without it (the paper's method) every
/// matched keypoint counts as an inlier.
pub fn fuse_pair(
    rig: &PinholeRig,
    config: &FusionConfig,
    left: &Person,
    right: &Person,
) -> Result<StereoMeasurement, FusionError> {
    let matched = match_parts(left, right, &config.keypoints, config.min_keypoint_score);
    let (inliers, rejected): (Vec<MatchedKeypoint>, Vec<MatchedKeypoint>) =
        matched.iter().partition(|m| {
            !config.row_check || m.row_offset_px().abs() <= config.epipolar_tolerance_px
        });
    let row_samples: Vec<(f64, f64)> = matched.iter().map(|m| (m.row_offset_px(), 1.0)).collect();
    let row_offset_px = stats::weighted_median(&row_samples).unwrap_or(0.0);
    if rejected.len() > inliers.len() {
        return Err(FusionError::RowsInconsistent {
            row_offset_px,
            rejected: rejected.len(),
            matched: matched.len(),
            tolerance_px: config.epipolar_tolerance_px,
        });
    }

    let (disparity_px, sigma_disparity_px, mid_column_px, keypoints_used) = match config.method {
        FusionMethod::Keypoints => {
            if inliers.len() < config.min_matched_keypoints {
                return Err(FusionError::TooFewKeypoints {
                    usable: inliers.len(),
                    needed: config.min_matched_keypoints,
                });
            }
            let disparities: Vec<(f64, f64)> = inliers
                .iter()
                .map(|m| (m.disparity_px(), m.weight()))
                .collect();
            let columns: Vec<(f64, f64)> = inliers
                .iter()
                .map(|m| (m.mid_column_px(), m.weight()))
                .collect();
            let (Some(disparity), Some(column)) = (
                stats::robust_mean(&disparities, config.outlier_band_px),
                stats::robust_mean(&columns, config.outlier_band_px),
            ) else {
                // Every weight was zero (score threshold 0 and zero scores).
                return Err(FusionError::TooFewKeypoints {
                    usable: 0,
                    needed: config.min_matched_keypoints,
                });
            };
            let sigma = (disparity.spread / (disparity.kept as f64).sqrt())
                .max(config.disparity_sigma_floor_px);
            let (disparity, column) = (disparity.mean, column.mean);
            (disparity, sigma, column, inliers.len())
        }
        FusionMethod::Centre => {
            let left_region = region_centre(left, config.min_keypoint_score);
            let right_region = region_centre(right, config.min_keypoint_score);
            let (Some((left_centre, left_count)), Some((right_centre, right_count))) =
                (left_region, right_region)
            else {
                return Err(FusionError::TooFewKeypoints {
                    usable: 0,
                    needed: config.min_matched_keypoints,
                });
            };
            let count = left_count.min(right_count);
            if count < config.min_matched_keypoints {
                return Err(FusionError::TooFewKeypoints {
                    usable: count,
                    needed: config.min_matched_keypoints,
                });
            }
            (
                left_centre.0 - right_centre.0,
                config.disparity_sigma_floor_px,
                (left_centre.0 + right_centre.0) / 2.0,
                count,
            )
        }
    };

    let Some(range_m) = rig.range_from_disparity_m(disparity_px) else {
        return Err(FusionError::NonPositiveDisparity { disparity_px });
    };
    if !(config.min_range_m..=config.max_range_m).contains(&range_m) {
        return Err(FusionError::OutOfRange {
            range_m,
            min_range_m: config.min_range_m,
            max_range_m: config.max_range_m,
        });
    }
    // The mid-column of the two views is the column a virtual camera at the
    // rig's midpoint would see, so the bearing is from the midpoint.
    let bearing_rad = rig.bearing_rad(mid_column_px);
    // The mean of two columns has half the noise of their difference.
    let cos = bearing_rad.cos();
    let sigma_bearing_rad = (sigma_disparity_px / 2.0) / rig.focal_px * cos * cos;
    Ok(StereoMeasurement {
        range_m,
        bearing_rad,
        sigma_range_m: rig.sigma_range_m(range_m, sigma_disparity_px),
        sigma_bearing_rad,
        disparity_px,
        sigma_disparity_px,
        row_offset_px,
        keypoints_used,
        keypoints_rejected: rejected.len(),
        method: config.method,
    })
}

/// A person in one view with its similarity to the template.
#[derive(Debug, Clone, Copy)]
pub struct Candidate<'a> {
    /// The detection.
    pub person: &'a Person,
    /// Similarity to the template, 0..1, higher is closer.
    pub similarity: f64,
}

/// One accepted left/right pairing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FusedTarget {
    /// Index of the person in the left candidates.
    pub left_index: usize,
    /// Index of the person in the right candidates.
    pub right_index: usize,
    /// The pair's similarity: the lower of its two views (both must agree).
    pub similarity: f64,
    /// Where it is.
    pub measurement: StereoMeasurement,
}

/// The result of associating the two views.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Association {
    /// Disjoint accepted pairs (no person in two of them), most similar first.
    pub targets: Vec<FusedTarget>,
    /// The runner-up is within `ambiguity_margin` of the best: identity alone
    /// cannot choose, position must (see [`crate::track`]).
    pub ambiguous: bool,
}

impl Association {
    /// The most similar pair.
    pub fn best(&self) -> Option<&FusedTarget> {
        self.targets.first()
    }
}

/// Pairs the target across the two views.
///
/// Every left person that reaches `min_similarity` is tried with every right
/// person that does; a pair is kept when [`fuse_pair`] accepts it. When no
/// pair survives, the refusal of the most similar pair is returned, so the
/// caller learns the specific reason (negative disparity, rows, range).
pub fn associate(
    rig: &PinholeRig,
    config: &FusionConfig,
    left: &[Candidate<'_>],
    right: &[Candidate<'_>],
) -> Result<Association, FusionError> {
    let identified = |view: View, candidates: &[Candidate<'_>]| {
        let best_similarity = candidates
            .iter()
            .map(|c| c.similarity)
            .filter(|s| s.is_finite())
            .fold(0.0, f64::max);
        let chosen: Vec<usize> = (0..candidates.len())
            .filter(|&i| candidates[i].similarity >= config.min_similarity)
            .collect();
        if chosen.is_empty() {
            Err(FusionError::NotIdentified {
                view,
                best_similarity,
                min_similarity: config.min_similarity,
            })
        } else {
            Ok(chosen)
        }
    };
    let left_ids = identified(View::Left, left)?;
    let right_ids = identified(View::Right, right)?;

    let mut accepted: Vec<FusedTarget> = Vec::new();
    let mut best_refusal: Option<(f64, FusionError)> = None;
    for &li in &left_ids {
        for &ri in &right_ids {
            let similarity = left[li].similarity.min(right[ri].similarity);
            match fuse_pair(rig, config, left[li].person, right[ri].person) {
                Ok(measurement) => accepted.push(FusedTarget {
                    left_index: li,
                    right_index: ri,
                    similarity,
                    measurement,
                }),
                Err(err) => {
                    if best_refusal.as_ref().is_none_or(|(s, _)| similarity > *s) {
                        best_refusal = Some((similarity, err));
                    }
                }
            }
        }
    }
    if accepted.is_empty() {
        return Err(best_refusal.map_or(
            FusionError::TooFewKeypoints {
                usable: 0,
                needed: config.min_matched_keypoints,
            },
            |(_, err)| err,
        ));
    }
    accepted.sort_by(|a, b| {
        b.similarity.total_cmp(&a.similarity).then(
            b.measurement
                .keypoints_used
                .cmp(&a.measurement.keypoints_used),
        )
    });
    // Greedy: a person belongs to at most one pair.
    let mut targets: Vec<FusedTarget> = Vec::new();
    for pair in accepted {
        if targets
            .iter()
            .all(|t| t.left_index != pair.left_index && t.right_index != pair.right_index)
        {
            targets.push(pair);
        }
    }
    let ambiguous = match targets.as_slice() {
        [best, second, ..] => best.similarity - second.similarity <= config.ambiguity_margin,
        _ => false,
    };
    Ok(Association { targets, ambiguous })
}

#[cfg(test)]
mod tests;
