//! Sub-pixel disparity refinement by local image matching.
//!
//! The pose decoder reports keypoints on a grid of about 3 px (its heatmaps
//! are upsampled from the network's stride-8 output without sub-pixel peak
//! fitting), so a keypoint disparity is off by up to a grid step, and the
//! network does not place a keypoint identically in two views whose content
//! differs by a sub-stride shift. At 5 m the whole disparity is 12 px. The
//! two views of one person are, however, nearly the same image shifted by
//! the disparity, so each matched keypoint is refined by matching a small
//! patch of the left image around it along the same rows of the right image
//! (normalised cross-correlation, `matchTemplate`), in a window around the
//! keypoint's detected position, with a parabola through the peak for the
//! sub-pixel offset. A weak or edge-of-window peak keeps the detected
//! position. Only the right keypoints move; fusion then proceeds unchanged.

use opencv::core::{self as cv, Mat, Point, Rect};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, ConfigError, Validate};

use super::CocoPart;
use crate::pose::{Keypoint, Person};

/// The `[fusion.refine]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineConfig {
    /// Refine keypoint disparities by patch matching.
    pub enabled: bool,
    /// Search this far either side of the detected right column, pixels.
    pub search_px: i32,
    /// Search this far above and below the detected right row, pixels.
    pub search_rows_px: i32,
    /// Patch side as a fraction of the person's keypoint-box height.
    pub patch_fraction: f64,
    /// Smallest patch half-width, pixels.
    pub min_half_patch_px: i32,
    /// Largest patch half-width, pixels.
    pub max_half_patch_px: i32,
    /// Weakest normalised correlation accepted as a match.
    pub min_correlation: f64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            search_px: 5,
            search_rows_px: 3,
            patch_fraction: 0.08,
            min_half_patch_px: 4,
            max_half_patch_px: 16,
            min_correlation: 0.7,
        }
    }
}

/// The widest column search a config may ask for, pixels.
const MAX_SEARCH_PX: i32 = 64;
/// The widest row search a config may ask for, pixels.
const MAX_SEARCH_ROWS_PX: i32 = 32;

impl Validate for RefineConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "search_px", self.search_px, 1, MAX_SEARCH_PX)?;
        check_range(
            prefix,
            "search_rows_px",
            self.search_rows_px,
            0,
            MAX_SEARCH_ROWS_PX,
        )?;
        check_range(prefix, "patch_fraction", self.patch_fraction, 0.005, 1.0)?;
        check_range(prefix, "min_half_patch_px", self.min_half_patch_px, 1, 64)?;
        check_range(
            prefix,
            "max_half_patch_px",
            self.max_half_patch_px,
            self.min_half_patch_px,
            128,
        )?;
        check_range(prefix, "min_correlation", self.min_correlation, -1.0, 1.0)
    }
}

impl RefineConfig {
    /// The search for keypoints found at `network_scale` times the full
    /// frame's network scale: their grid, and so how far a detected right
    /// keypoint can be off, grows as `1 / network_scale`, and a window
    /// that stays narrower than that leaves the peak at its edge (kept as
    /// detected). Patch sizes are unchanged: they follow the person.
    pub fn at_network_scale(&self, network_scale: f64) -> Self {
        let widen = |px: i32, most: i32| {
            if !(network_scale.is_finite() && network_scale > 0.0) || network_scale >= 1.0 {
                return px;
            }
            ((f64::from(px) / network_scale).ceil() as i32).clamp(px, most)
        };
        Self {
            search_px: widen(self.search_px, MAX_SEARCH_PX),
            search_rows_px: widen(self.search_rows_px, MAX_SEARCH_ROWS_PX),
            ..self.clone()
        }
    }
}

/// Sub-pixel offset of a peak from three samples around it.
fn parabola_offset(before: f64, peak: f64, after: f64) -> f64 {
    let curvature = before - 2.0 * peak + after;
    if curvature >= 0.0 {
        return 0.0;
    }
    (0.5 * (before - after) / curvature).clamp(-0.5, 0.5)
}

fn inside(rect: Rect, image: &Mat) -> bool {
    rect.x >= 0
        && rect.y >= 0
        && rect.x + rect.width <= image.cols()
        && rect.y + rect.height <= image.rows()
}

/// The right keypoint of one part matched to the left one, or `None` when
/// the match is weak, at the window's edge, or the patch leaves an image.
fn refine_keypoint(
    left_image: &Mat,
    right_image: &Mat,
    left: Keypoint,
    right: Keypoint,
    half: i32,
    config: &RefineConfig,
) -> opencv::Result<Option<Keypoint>> {
    // The pixel holding each keypoint, and the keypoint's offset in it.
    let (lc, lr) = (left.x.floor() as i32, left.y.floor() as i32);
    let (rc, rr) = (right.x.floor() as i32, right.y.floor() as i32);
    let patch = Rect::new(lc - half, lr - half, 2 * half + 1, 2 * half + 1);
    let (sx, sy) = (config.search_px, config.search_rows_px);
    let window = Rect::new(
        rc - half - sx,
        rr - half - sy,
        2 * half + 1 + 2 * sx,
        2 * half + 1 + 2 * sy,
    );
    if !inside(patch, left_image) || !inside(window, right_image) {
        return Ok(None);
    }
    let template = Mat::roi(left_image, patch)?;
    let search = Mat::roi(right_image, window)?;
    let mut scores = Mat::default();
    imgproc::match_template(
        &search,
        &template,
        &mut scores,
        imgproc::TM_CCOEFF_NORMED,
        &cv::no_array(),
    )?;
    let mut best = 0.0;
    let mut at = Point::default();
    cv::min_max_loc(
        &scores,
        None,
        Some(&mut best),
        None,
        Some(&mut at),
        &cv::no_array(),
    )?;
    if best < config.min_correlation || at.x == 0 || at.x == scores.cols() - 1 || !best.is_finite()
    {
        return Ok(None);
    }
    let score =
        |x: i32, y: i32| -> opencv::Result<f64> { Ok(f64::from(*scores.at_2d::<f32>(y, x)?)) };
    let dx = parabola_offset(score(at.x - 1, at.y)?, best, score(at.x + 1, at.y)?);
    let dy = if at.y > 0 && at.y < scores.rows() - 1 {
        parabola_offset(score(at.x, at.y - 1)?, best, score(at.x, at.y + 1)?)
    } else {
        0.0
    };
    // Column of the matched patch's centre pixel, then the left keypoint's
    // offset inside its pixel carried over.
    let centre_x = f64::from(window.x + at.x + half) + dx;
    let centre_y = f64::from(window.y + at.y + half) + dy;
    Ok(Some(Keypoint {
        x: (centre_x + (f64::from(left.x) - f64::from(lc))) as f32,
        y: (centre_y + (f64::from(left.y) - f64::from(lr))) as f32,
        score: right.score,
    }))
}

/// The right person with the keypoints of `parts` moved to where the left
/// image's patches match best; other keypoints, and parts that do not
/// match well, are left as detected. Returns how many were refined.
pub fn refine_right(
    left_image: &Mat,
    right_image: &Mat,
    left: &Person,
    right: &Person,
    parts: &[CocoPart],
    config: &RefineConfig,
) -> (Person, usize) {
    let mut out = right.clone();
    if !config.enabled {
        return (out, 0);
    }
    let height = f64::from(left.bbox().map_or(0.0, |[_, _, _, h]| h));
    let half = ((config.patch_fraction * height / 2.0).round() as i32)
        .clamp(config.min_half_patch_px, config.max_half_patch_px);
    let mut refined = 0;
    for part in parts {
        let i = part.index();
        let (Some(Some(l)), Some(Some(r))) = (left.keypoints.get(i), right.keypoints.get(i)) else {
            continue;
        };
        if !(l.x.is_finite() && l.y.is_finite() && r.x.is_finite() && r.y.is_finite()) {
            continue;
        }
        if let Ok(Some(k)) = refine_keypoint(left_image, right_image, *l, *r, half, config) {
            out.keypoints[i] = Some(k);
            refined += 1;
        }
    }
    (out, refined)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Scalar, Size, CV_8UC3};

    /// A textured image: a smooth pattern with no repeats within the search.
    fn textured(width: i32, height: i32, shift_px: f64) -> Mat {
        let mut image =
            Mat::new_size_with_default(Size::new(width, height), CV_8UC3, Scalar::all(0.0))
                .expect("mat");
        for y in 0..height {
            for x in 0..width {
                let u = f64::from(x) + shift_px;
                let v = f64::from(y);
                let value = 127.0
                    + 60.0 * (u * 0.31).sin() * (v * 0.23).cos()
                    + 50.0 * (u * 0.071 + v * 0.053).sin();
                let p = image.at_2d_mut::<cv::Vec3b>(y, x).expect("pixel");
                *p = cv::Vec3b::from([value as u8, (255.0 - value) as u8, (value * 0.5) as u8]);
            }
        }
        image
    }

    fn person_at(x: f32, y: f32) -> Person {
        let mut keypoints = vec![None; 18];
        keypoints[CocoPart::Neck.index()] = Some(Keypoint { x, y, score: 0.9 });
        keypoints[CocoPart::RHip.index()] = Some(Keypoint {
            x,
            y: y + 40.0,
            score: 0.9,
        });
        Person {
            keypoints,
            score: 1.0,
        }
    }

    #[test]
    fn a_smaller_network_scale_widens_the_search_within_the_config_bounds() {
        let config = RefineConfig::default();
        assert_eq!(config.at_network_scale(1.0), config);
        assert_eq!(config.at_network_scale(f64::NAN), config);
        let half = config.at_network_scale(0.5);
        assert_eq!(half.search_px, 2 * config.search_px);
        assert_eq!(half.search_rows_px, 2 * config.search_rows_px);
        assert_eq!(half.max_half_patch_px, config.max_half_patch_px);
        let tiny = config.at_network_scale(0.01);
        assert_eq!((tiny.search_px, tiny.search_rows_px), (64, 32));
        assert!(tiny.validate("fusion.refine").is_ok());
    }

    #[test]
    fn a_keypoint_off_by_a_coarse_grid_step_is_refined_only_with_the_widened_search() {
        // Detected 9 px off, as a crop at half the full frame's scale can.
        let left = textured(200, 120, 0.0);
        let right = textured(200, 120, 12.4);
        let l = person_at(100.3, 40.6);
        let r = person_at(100.3 - 12.4 + 9.0, 40.6);
        let parts = [CocoPart::Neck, CocoPart::RHip];
        let narrow = RefineConfig::default();
        let (_, count) = refine_right(&left, &right, &l, &r, &parts, &narrow);
        assert_eq!(count, 0, "the default window cannot reach a 9 px error");
        let (refined, count) =
            refine_right(&left, &right, &l, &r, &parts, &narrow.at_network_scale(0.5));
        assert_eq!(count, 2);
        let neck = refined.keypoints[CocoPart::Neck.index()].expect("neck");
        assert!(
            (f64::from(neck.x) - (100.3 - 12.4)).abs() < 0.3,
            "{}",
            neck.x
        );
    }

    #[test]
    fn a_quantised_right_keypoint_moves_to_the_sub_pixel_match() {
        // The right view is the left one moved 12.4 px left (disparity 12.4).
        let left = textured(200, 120, 0.0);
        let right = textured(200, 120, 12.4);
        let l = person_at(100.3, 40.6);
        // Detected 2.6 px off, as the keypoint grid would place it.
        let r = person_at(100.3 - 12.4 + 2.6, 40.6);
        let (refined, count) = refine_right(
            &left,
            &right,
            &l,
            &r,
            &[CocoPart::Neck, CocoPart::RHip],
            &RefineConfig::default(),
        );
        assert_eq!(count, 2);
        let k = refined.keypoints[CocoPart::Neck.index()].expect("neck");
        let disparity = 100.3 - f64::from(k.x);
        assert!((disparity - 12.4).abs() < 0.25, "{disparity}");
        assert!((f64::from(k.y) - 40.6).abs() < 0.25, "{}", k.y);
    }

    #[test]
    fn a_keypoint_near_the_border_is_left_alone() {
        let left = textured(200, 120, 0.0);
        let right = textured(200, 120, 10.0);
        let l = person_at(3.0, 5.0);
        let r = person_at(1.0, 5.0);
        let (refined, count) = refine_right(
            &left,
            &right,
            &l,
            &r,
            &[CocoPart::Neck],
            &RefineConfig::default(),
        );
        assert_eq!(count, 0);
        assert_eq!(refined, r);
    }

    #[test]
    fn unrelated_content_is_not_matched() {
        let left = textured(200, 120, 0.0);
        let flat = Mat::new_size_with_default(Size::new(200, 120), CV_8UC3, Scalar::all(90.0))
            .expect("mat");
        let l = person_at(100.0, 60.0);
        let (_, count) = refine_right(
            &left,
            &flat,
            &l,
            &l,
            &[CocoPart::Neck],
            &RefineConfig::default(),
        );
        assert_eq!(count, 0);
    }
}
