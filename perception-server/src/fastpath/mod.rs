//! The fast path: the second view on a crop around the epipolar band.
//!
//! Once the target is found in the left image, its image in the right one
//! lies on the same rows (rectified rig, or within a few pixels raw) and
//! shifted left by the disparity `d = b*f/Z`, which the configured range
//! limits bound: `d_min = b*f/Z_max .. d_max = b*f/Z_min` (0.5-10 m on the
//! paper's rig: 5.9-118 px). So the right view only needs the network on
//!
//! ```text
//! rows    y_top - margin_v      .. y_bottom + margin_v
//! columns x_left - d_max - m_h  .. x_right - d_min + m_h
//! ```
//!
//! of the left keypoint box. The crop goes through the network at the same
//! scale per axis as the full frame (the people look exactly as they would
//! in a full-frame run), with the input size rounded up to a multiple of
//! [`FastPathConfig::size_step_px`] and the crop widened to fill it, so only
//! a few input sizes ever occur; they all run in the full frame's ONNX
//! Runtime session (the model's spatial dimensions are dynamic). Keypoints are shifted
//! back to right-image pixels. When the target is not identified in the
//! left view, or the band would cover most of the frame anyway, the right
//! view runs at full frame ([`FastOutcome::FullFrame`]).
//!
//! While the target is tracked the left view needs the network only around
//! the predicted target too ([`plan_tracking`]): both views then run on
//! crops of one input size, as one batch of two, at a scale chosen by the
//! tracked range (a near person is big, so a smaller network input still
//! shows them as large as a far one at full-frame scale).
//!
//! This module is geometry and running crops only; which views run how
//! on a given pair is decided by `server::pipeline` (one per-pair path,
//! `Perception::process`), which calls into here and never the reverse.

use opencv::core::{Mat, Rect};
use opencv::prelude::*;
use sf_shared::geometry::PinholeRig;

use crate::pose::pipeline::{Detection, PoseConfig, PoseError, PosePipeline};
use crate::pose::Person;

/// Settings of the crop.
#[derive(Debug, Clone, PartialEq)]
pub struct FastPathConfig {
    /// Nearest range the target may be at, metres (largest disparity).
    pub min_range_m: f64,
    /// Farthest range, metres (smallest disparity).
    pub max_range_m: f64,
    /// Fixed margin on every side of the band, pixels.
    pub margin_px: f64,
    /// Extra margin above and below, as a fraction of the keypoint box
    /// height (the head top and the feet lie outside the keypoints).
    pub row_margin_fraction: f64,
    /// Extra margin left and right, as a fraction of the box height (arms,
    /// the body beyond the shoulders, and context for the network).
    pub column_margin_fraction: f64,
    /// Network input sizes are rounded up to multiples of this, pixels.
    pub size_step_px: u32,
    /// A crop covering more than this fraction of the frame runs as the
    /// full frame instead.
    pub max_area_fraction: f64,
    /// Tracking crops: a person's height assumed to turn the tracked range
    /// into their image height, metres.
    pub person_height_m: f64,
    /// Tracking crops: the person's height wanted in network pixels. The
    /// input-size table of docs/performance.md finds the target at 6 m at
    /// 320x240, where a person is ~90 network px tall; twice that keeps
    /// the keypoints as dense as the decoder's golden-tested full frame
    /// sees a person at ~4 m.
    pub person_input_px: f64,
    /// Tracking crops: smallest scale relative to the full frame's.
    pub min_scale: f64,
    /// Tracking crops: margin around the predicted box on each side, as a
    /// fraction of its height (motion between frames, arms, context).
    pub track_margin_fraction: f64,
    /// Tracking crops: the right view's band covers the tracked range
    /// times `1 -/+ this` (or 3 sigma, whichever is wider).
    pub range_band_fraction: f64,
}

impl Default for FastPathConfig {
    fn default() -> Self {
        Self {
            min_range_m: 0.5,
            max_range_m: 10.0,
            margin_px: 16.0,
            row_margin_fraction: 0.15,
            column_margin_fraction: 0.15,
            size_step_px: 32,
            max_area_fraction: 0.8,
            person_height_m: 1.7,
            person_input_px: 180.0,
            min_scale: 0.3,
            track_margin_fraction: 0.3,
            range_band_fraction: 0.25,
        }
    }
}

/// Why the fast path could not run.
#[derive(Debug, thiserror::Error)]
pub enum FastPathError {
    /// A setting out of range.
    #[error("fast path setting {name} = {value} is invalid: {why}")]
    Config {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        why: &'static str,
    },
    /// The pose pipeline for a crop failed.
    #[error(transparent)]
    Pose(#[from] PoseError),
    /// OpenCV refused the crop.
    #[error("cropping {rect:?} failed: {reason}")]
    Crop {
        /// The rectangle `[x, y, w, h]`.
        rect: [i32; 4],
        /// OpenCV's message.
        reason: String,
    },
}

/// A crop of the right view and the network input it runs at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CropPlan {
    /// `[x, y, w, h]` in right-image pixels, inside the image.
    pub rect_px: [i32; 4],
    /// Network input `(width, height)`, multiples of the size step.
    pub input_px: (u32, u32),
}

impl CropPlan {
    /// Fraction of an image of `size_px` the crop covers.
    pub fn area_fraction(&self, size_px: (u32, u32)) -> f64 {
        let area = f64::from(self.rect_px[2]) * f64::from(self.rect_px[3]);
        area / (f64::from(size_px.0) * f64::from(size_px.1)).max(1.0)
    }
}

/// The band before snapping to input sizes: `[x0, y0, x1, y1]`, right-image
/// pixels, clamped to the image (continuous coordinates). `None` when the
/// box is degenerate or the band misses the image.
pub fn epipolar_band(
    rig: &PinholeRig,
    config: &FastPathConfig,
    left_bbox_px: [f32; 4],
) -> Option<[f64; 4]> {
    let [x, y, w, h] = left_bbox_px.map(f64::from);
    if !(x.is_finite() && y.is_finite() && w.is_finite() && h.is_finite()) || w < 0.0 || h < 0.0 {
        return None;
    }
    let d_min = rig.disparity_px_at(config.max_range_m);
    let d_max = rig.disparity_px_at(config.min_range_m);
    let m_v = config.margin_px + config.row_margin_fraction * h;
    let m_h = config.margin_px + config.column_margin_fraction * h;
    let (width, height) = (f64::from(rig.width_px), f64::from(rig.height_px));
    let x0 = (x - d_max - m_h).max(0.0);
    let x1 = (x + w - d_min + m_h).min(width);
    let y0 = (y - m_v).max(0.0);
    let y1 = (y + h + m_v).min(height);
    (x1 - x0 >= 1.0 && y1 - y0 >= 1.0).then_some([x0, y0, x1, y1])
}

/// One axis of a plan: the input length (a multiple of `step`, at most
/// what the whole image needs at this scale) and the crop `(start, length)`
/// that fills it at `factor` times the full frame's scale, centred on the
/// band and kept inside the image.
fn snap_axis(
    band: (f64, f64),
    image_px: u32,
    full_input_px: u32,
    step: u32,
    factor: f64,
) -> (u32, i32, i32) {
    let scale = factor * f64::from(full_input_px) / f64::from(image_px.max(1));
    let step = step.max(1);
    let whole = ((f64::from(image_px) * scale).ceil().max(1.0) as u32)
        .div_ceil(step)
        .saturating_mul(step)
        .min(full_input_px.max(step));
    let wanted = ((band.1 - band.0) * scale).ceil().max(1.0) as u32;
    let input = wanted
        .div_ceil(step)
        .saturating_mul(step)
        .min(whole)
        .max(step.min(whole));
    let length = ((f64::from(input) / scale).round() as i32).clamp(1, image_px as i32);
    let centre = 0.5 * (band.0 + band.1);
    let start =
        ((centre - f64::from(length) / 2.0).round() as i32).clamp(0, image_px as i32 - length);
    (input, start, length)
}

/// The right-view crop for a target at `left_bbox_px` in the left view, at
/// a network input of the full frame's scale (`full_input_px`). `None`
/// when there is no band, or it covers more than `max_area_fraction`.
pub fn plan_crop(
    rig: &PinholeRig,
    config: &FastPathConfig,
    full_input_px: (u32, u32),
    left_bbox_px: [f32; 4],
) -> Option<CropPlan> {
    let [x0, y0, x1, y1] = epipolar_band(rig, config, left_bbox_px)?;
    let step = config.size_step_px;
    let (in_w, cx, cw) = snap_axis((x0, x1), rig.width_px, full_input_px.0, step, 1.0);
    let (in_h, cy, ch) = snap_axis((y0, y1), rig.height_px, full_input_px.1, step, 1.0);
    let plan = CropPlan {
        rect_px: [cx, cy, cw, ch],
        input_px: (in_w, in_h),
    };
    (plan.area_fraction((rig.width_px, rig.height_px)) <= config.max_area_fraction).then_some(plan)
}

/// Scale of the tracking crops relative to the full frame's, for a target
/// at `range_m`: the person's expected image height brought to
/// `person_input_px` network pixels, between `min_scale` and 1 (never
/// larger than in a full-frame run).
pub fn tracking_scale(
    rig: &PinholeRig,
    config: &FastPathConfig,
    full_input_px: (u32, u32),
    range_m: f64,
) -> f64 {
    if !(range_m.is_finite() && range_m > 0.0) {
        return 1.0;
    }
    let full_scale = f64::from(full_input_px.1) / f64::from(rig.height_px.max(1));
    let person_px = rig.focal_px * config.person_height_m / range_m;
    let wanted = config.person_input_px / (person_px * full_scale).max(1e-6);
    if wanted.is_finite() {
        // Tenths, rounded up: a few scales, so input sizes (and sessions) repeat.
        ((wanted * 10.0).ceil() / 10.0).clamp(config.min_scale.clamp(0.05, 1.0), 1.0)
    } else {
        1.0
    }
}

/// Both crops of a tracked pair: the left around `predicted_bbox_px` (the
/// target's keypoint box in the left view, moved to this frame), the right
/// on its epipolar band for the tracked `range_m` (within the band of
/// `range_band_fraction` or 3 `sigma_range_m`, and the range limits). Both
/// have the same height, width and network input, so they run as one batch
/// of two. `None` when the box is unusable or the crops would cost about
/// as much as the full frames (input area above `max_area_fraction` of the
/// full frame's).
pub fn plan_tracking(
    rig: &PinholeRig,
    config: &FastPathConfig,
    full_input_px: (u32, u32),
    predicted_bbox_px: [f32; 4],
    range_m: f64,
    sigma_range_m: f64,
) -> Option<(CropPlan, CropPlan)> {
    let [x, y, w, h] = predicted_bbox_px.map(f64::from);
    let finite = [x, y, w, h, range_m, sigma_range_m]
        .iter()
        .all(|v| v.is_finite());
    if !finite || w < 0.0 || h <= 0.0 || range_m <= 0.0 {
        return None;
    }
    let (width, height) = (f64::from(rig.width_px), f64::from(rig.height_px));
    let margin = config.margin_px + config.track_margin_fraction * h;
    let left = (
        (x - margin).max(0.0),
        (y - margin).max(0.0),
        (x + w + margin).min(width),
        (y + h + margin).min(height),
    );
    if left.2 - left.0 < 1.0 || left.3 - left.1 < 1.0 {
        return None;
    }
    let spread = (config.range_band_fraction * range_m).max(3.0 * sigma_range_m.max(0.0));
    let near_m = (range_m - spread).clamp(config.min_range_m, config.max_range_m);
    let far_m = (range_m + spread).clamp(config.min_range_m, config.max_range_m);
    let (d_hi, d_lo) = (rig.disparity_px_at(near_m), rig.disparity_px_at(far_m));
    let right = ((left.0 - d_hi).max(0.0), (left.2 - d_lo).min(width));
    if right.1 - right.0 < 1.0 {
        return None;
    }
    // One width for both: the wider band, centred on each.
    let span = (left.2 - left.0).max(right.1 - right.0);
    let widen = |(a, b): (f64, f64)| {
        let c = 0.5 * (a + b);
        (c - span / 2.0, c + span / 2.0)
    };
    let factor = tracking_scale(rig, config, full_input_px, range_m);
    let step = config.size_step_px;
    let rows = snap_axis(
        (left.1, left.3),
        rig.height_px,
        full_input_px.1,
        step,
        factor,
    );
    let left_cols = snap_axis(
        widen((left.0, left.2)),
        rig.width_px,
        full_input_px.0,
        step,
        factor,
    );
    let right_cols = snap_axis(widen(right), rig.width_px, full_input_px.0, step, factor);
    let plan = |cols: (u32, i32, i32)| CropPlan {
        rect_px: [cols.1, rows.1, cols.2, rows.2],
        input_px: (cols.0, rows.0),
    };
    let (left_plan, right_plan) = (plan(left_cols), plan(right_cols));
    let input_area = f64::from(left_plan.input_px.0) * f64::from(left_plan.input_px.1);
    let full_area = f64::from(full_input_px.0) * f64::from(full_input_px.1);
    (left_plan.input_px == right_plan.input_px
        && input_area <= config.max_area_fraction * full_area)
        .then_some((left_plan, right_plan))
}

/// Moves keypoints by `(dx, dy)` pixels (crop to image coordinates).
pub fn shift_people(people: &mut [Person], dx_px: f32, dy_px: f32) {
    for person in people {
        for keypoint in person.keypoints.iter_mut().flatten() {
            keypoint.x += dx_px;
            keypoint.y += dy_px;
        }
    }
}

/// Most distinct crop input sizes remembered for reports.
const MAX_INPUT_SIZES_KEPT: usize = 64;

/// Crops through the one pose pipeline: plans them and runs them at their
/// input size. The pipeline's session serves every size (the model's
/// spatial dimensions are dynamic), so crops add no sessions: one session
/// per size made the server's memory grow with every new size it met
/// (about 140 MiB in a 75 s soak) and stalled a frame on each new one.
#[derive(Debug)]
pub struct CropDetector {
    config: FastPathConfig,
    full_input_px: (u32, u32),
    /// Distinct input sizes run so far, first seen first.
    input_sizes: Vec<(u32, u32)>,
}

impl CropDetector {
    /// Checks the settings; `base` is the pose configuration of the
    /// pipeline the crops will run through (its input size is the full
    /// frame's).
    pub fn new(base: &PoseConfig, config: FastPathConfig) -> Result<Self, FastPathError> {
        let bad = |name, value, why| Err(FastPathError::Config { name, value, why });
        if !(config.min_range_m > 0.0 && config.min_range_m < config.max_range_m) {
            return bad(
                "min_range_m",
                config.min_range_m,
                "positive and below max_range_m",
            );
        }
        if !config.max_range_m.is_finite() {
            return bad("max_range_m", config.max_range_m, "finite");
        }
        if !(config.margin_px >= 0.0 && config.margin_px.is_finite()) {
            return bad("margin_px", config.margin_px, "finite, >= 0");
        }
        if config.size_step_px == 0 || !config.size_step_px.is_multiple_of(8) {
            return bad(
                "size_step_px",
                f64::from(config.size_step_px),
                "a positive multiple of 8 (the network's stride)",
            );
        }
        let description = base.model.description();
        Ok(Self {
            config,
            full_input_px: (description.input_width_px, description.input_height_px),
            input_sizes: Vec::new(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &FastPathConfig {
        &self.config
    }

    /// Network input of a full frame `(width, height)`.
    pub fn full_input_px(&self) -> (u32, u32) {
        self.full_input_px
    }

    /// Distinct crop input sizes run so far (the first 64).
    pub fn input_sizes(&self) -> &[(u32, u32)] {
        &self.input_sizes
    }

    /// The crop for a target at `left_bbox_px` (see [`plan_crop`]).
    pub fn plan(&self, rig: &PinholeRig, left_bbox_px: [f32; 4]) -> Option<CropPlan> {
        plan_crop(rig, &self.config, self.full_input_px, left_bbox_px)
    }

    /// Both tracking crops (see [`plan_tracking`]).
    pub fn plan_tracking(
        &self,
        rig: &PinholeRig,
        predicted_bbox_px: [f32; 4],
        range_m: f64,
        sigma_range_m: f64,
    ) -> Option<(CropPlan, CropPlan)> {
        plan_tracking(
            rig,
            &self.config,
            self.full_input_px,
            predicted_bbox_px,
            range_m,
            sigma_range_m,
        )
    }

    /// Runs `run` on `pipeline` at `input_px`, and puts the pipeline back
    /// at the input it had whatever happened (so whole-frame calls never
    /// see a crop's size).
    fn at_input<T>(
        &mut self,
        pipeline: &mut PosePipeline,
        input_px: (u32, u32),
        run: impl FnOnce(&mut PosePipeline) -> Result<T, PoseError>,
    ) -> Result<T, FastPathError> {
        let description = pipeline.net().description();
        let previous_px = (description.input_width_px, description.input_height_px);
        pipeline.set_input_size(input_px)?;
        if !self.input_sizes.contains(&input_px) && self.input_sizes.len() < MAX_INPUT_SIZES_KEPT {
            self.input_sizes.push(input_px);
        }
        let result = run(pipeline);
        pipeline.set_input_size(previous_px)?;
        Ok(result?)
    }

    /// People in the crop `plan` of `image` through `pipeline`, keypoints
    /// in `image` pixels.
    pub fn detect(
        &mut self,
        pipeline: &mut PosePipeline,
        image: &Mat,
        plan: &CropPlan,
    ) -> Result<Detection, FastPathError> {
        let roi = crop_of(image, plan)?;
        let mut detection = self.at_input(pipeline, plan.input_px, |p| p.detect(&roi))?;
        to_image(&mut detection, image, plan);
        Ok(detection)
    }

    /// Both crops of a tracked pair as one batch of two (the plans of
    /// [`plan_tracking`] share their input size), keypoints in each
    /// image's pixels.
    pub fn detect_pair(
        &mut self,
        pipeline: &mut PosePipeline,
        (left, left_plan): (&Mat, &CropPlan),
        (right, right_plan): (&Mat, &CropPlan),
    ) -> Result<(Detection, Detection), FastPathError> {
        if left_plan.input_px != right_plan.input_px {
            return Err(FastPathError::Crop {
                rect: right_plan.rect_px,
                reason: format!(
                    "input {:?} differs from the left crop's {:?}",
                    right_plan.input_px, left_plan.input_px
                ),
            });
        }
        let (left_roi, right_roi) = (crop_of(left, left_plan)?, crop_of(right, right_plan)?);
        let (mut l, mut r) = self.at_input(pipeline, left_plan.input_px, |p| {
            p.detect_pair(&left_roi, &right_roi)
        })?;
        to_image(&mut l, left, left_plan);
        to_image(&mut r, right, right_plan);
        Ok((l, r))
    }
}

/// The pixels of `plan`'s rectangle of `image` (a few hundred kB: a copy
/// costs well under 0.1 ms next to the network).
fn crop_of(image: &Mat, plan: &CropPlan) -> Result<Mat, FastPathError> {
    let [x, y, w, h] = plan.rect_px;
    let crop_err = |reason: String| FastPathError::Crop {
        rect: plan.rect_px,
        reason,
    };
    if x < 0 || y < 0 || w <= 0 || h <= 0 || x + w > image.cols() || y + h > image.rows() {
        return Err(crop_err(format!(
            "outside the {}x{} image",
            image.cols(),
            image.rows()
        )));
    }
    Mat::roi(image, Rect::new(x, y, w, h))
        .and_then(|roi| roi.try_clone())
        .map_err(|e| crop_err(e.to_string()))
}

/// Crop pixels back to the whole image's.
fn to_image(detection: &mut Detection, image: &Mat, plan: &CropPlan) {
    shift_people(
        &mut detection.people,
        plan.rect_px[0] as f32,
        plan.rect_px[1] as f32,
    );
    detection.width = image.cols() as usize;
    detection.height = image.rows() as usize;
}

#[cfg(test)]
mod tests {
    use super::*;

    const FULL_INPUT: (u32, u32) = (432, 368);

    #[test]
    fn a_near_target_runs_at_a_smaller_scale_than_a_far_one() {
        let rig = PinholeRig::paper();
        let config = FastPathConfig::default();
        let near = tracking_scale(&rig, &config, FULL_INPUT, 1.5);
        let far = tracking_scale(&rig, &config, FULL_INPUT, 6.0);
        assert!(near < far, "{near} vs {far}");
        assert!((config.min_scale..=1.0).contains(&near));
        assert_eq!(tracking_scale(&rig, &config, FULL_INPUT, 9.0), 1.0);
        assert_eq!(tracking_scale(&rig, &config, FULL_INPUT, f64::NAN), 1.0);
    }

    #[test]
    fn tracking_crops_share_one_input_and_hold_the_target_in_both_views() {
        let rig = PinholeRig::paper();
        let config = FastPathConfig::default();
        for (range_m, bbox) in [
            (2.0, [280.0_f32, 40.0, 90.0, 400.0]),
            (4.0, [300.0, 150.0, 50.0, 200.0]),
            (6.0, [10.0, 180.0, 30.0, 130.0]),
        ] {
            let (left, right) =
                plan_tracking(&rig, &config, FULL_INPUT, bbox, range_m, 0.05).expect("plans");
            assert_eq!(left.input_px, right.input_px);
            assert_eq!(left.input_px.0 % config.size_step_px, 0);
            assert_eq!(left.input_px.1 % config.size_step_px, 0);
            for plan in [left, right] {
                let [x, y, w, h] = plan.rect_px;
                assert!(x >= 0 && y >= 0 && x + w <= 640 && y + h <= 480, "{plan:?}");
            }
            // The left box lies in the left crop; the right view's box (the
            // left one moved by the disparity at the tracked range) in the right crop.
            let d = rig.disparity_px_at(range_m) as f32;
            for (plan, dx) in [(left, 0.0), (right, d)] {
                let [x, y, w, h] = plan.rect_px.map(|v| v as f32);
                let [bx, by, bw, bh] = bbox;
                assert!(
                    x <= (bx - dx).max(0.0) + 1.0 && bx - dx + bw <= x + w + 1.0,
                    "{range_m}: {plan:?}"
                );
                assert!(
                    y <= by + 1.0 && (by + bh).min(480.0) <= y + h + 1.0,
                    "{range_m}: {plan:?}"
                );
            }
            // Cheaper than a full frame.
            assert!(left.input_px.0 * left.input_px.1 < FULL_INPUT.0 * FULL_INPUT.1);
        }
    }

    #[test]
    fn unusable_boxes_and_ranges_have_no_tracking_plan() {
        let rig = PinholeRig::paper();
        let config = FastPathConfig::default();
        let bbox = [300.0_f32, 100.0, 60.0, 200.0];
        assert!(plan_tracking(
            &rig,
            &config,
            FULL_INPUT,
            [f32::NAN, 0.0, 1.0, 1.0],
            2.0,
            0.1
        )
        .is_none());
        assert!(plan_tracking(&rig, &config, FULL_INPUT, bbox, f64::NAN, 0.1).is_none());
        assert!(plan_tracking(&rig, &config, FULL_INPUT, bbox, -1.0, 0.1).is_none());
        assert!(plan_tracking(
            &rig,
            &config,
            FULL_INPUT,
            [300.0, 100.0, 60.0, 0.0],
            2.0,
            0.1
        )
        .is_none());
        // A very uncertain range needs the whole disparity range: as wide
        // as the frame at full scale, so no crop.
        assert!(plan_tracking(
            &rig,
            &config,
            FULL_INPUT,
            [250.0, 0.0, 300.0, 480.0],
            8.0,
            5.0
        )
        .is_none());
    }
}
