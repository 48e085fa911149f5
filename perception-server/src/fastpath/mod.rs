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
//! a few input sizes ever occur; one ONNX Runtime session per input size is
//! kept (the model's spatial dimensions are dynamic). Keypoints are shifted
//! back to right-image pixels. When the target is not identified in the
//! left view, or the band would cover most of the frame anyway, the right
//! view runs at full frame ([`FastOutcome::FullFrame`]).
//!
//! [`measure_fast`] is `Perception::measure` with this ordering (left full
//! frame, identify, right crop, identify, skew, fuse, refine);
//! `Perception::process` calls it when `[server] fast_path` is on (and so
//! does `perception-server bench`: there is one per-pair path).

use std::time::Instant;

use opencv::core::{Mat, Rect};
use opencv::prelude::*;
use sf_shared::geometry::PinholeRig;
use sf_shared::wire::StageTimings;

use crate::fusion::refine::refine_right;
use crate::fusion::skew::{correct_right_view, shifted};
use crate::fusion::{fuse_pair, FusionMethod, View};
use crate::ident::Template;
use crate::pose::pipeline::{Detection, PoseConfig, PoseError, PosePipeline};
use crate::pose::Person;
use crate::server::pipeline::{
    fuse_views, fusion_for, identify_view, FrameError, Measured, Perception,
};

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
    /// Sessions kept (one per input size), least recently used dropped.
    pub max_sessions: usize,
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
            max_sessions: 12,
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

/// One axis of a plan: the input length (a multiple of `step`, at most the
/// full-frame input) and the crop `(start, length)` that fills it at the
/// full frame's scale, centred on the band and kept inside the image.
fn snap_axis(band: (f64, f64), image_px: u32, full_input_px: u32, step: u32) -> (u32, i32, i32) {
    let scale = f64::from(full_input_px) / f64::from(image_px.max(1));
    let step = step.max(1);
    let wanted = ((band.1 - band.0) * scale).ceil().max(1.0) as u32;
    let input = wanted
        .div_ceil(step)
        .saturating_mul(step)
        .min(full_input_px)
        .max(step.min(full_input_px));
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
    let (in_w, cx, cw) = snap_axis((x0, x1), rig.width_px, full_input_px.0, step);
    let (in_h, cy, ch) = snap_axis((y0, y1), rig.height_px, full_input_px.1, step);
    let plan = CropPlan {
        rect_px: [cx, cy, cw, ch],
        input_px: (in_w, in_h),
    };
    (plan.area_fraction((rig.width_px, rig.height_px)) <= config.max_area_fraction).then_some(plan)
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

/// Pose pipelines for crops, one per network input size.
#[derive(Debug)]
pub struct CropDetector {
    base: PoseConfig,
    config: FastPathConfig,
    full_input_px: (u32, u32),
    /// Most recently used last.
    sessions: Vec<((u32, u32), PosePipeline)>,
}

impl CropDetector {
    /// Checks the settings; sessions are made on first use of each size.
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
            base: base.clone(),
            full_input_px: (description.input_width_px, description.input_height_px),
            config: FastPathConfig {
                max_sessions: config.max_sessions.max(1),
                ..config
            },
            sessions: Vec::new(),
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

    /// Input sizes with a live session.
    pub fn session_sizes(&self) -> Vec<(u32, u32)> {
        self.sessions.iter().map(|(size, _)| *size).collect()
    }

    /// The crop for a target at `left_bbox_px` (see [`plan_crop`]).
    pub fn plan(&self, rig: &PinholeRig, left_bbox_px: [f32; 4]) -> Option<CropPlan> {
        plan_crop(rig, &self.config, self.full_input_px, left_bbox_px)
    }

    fn pipeline(&mut self, input_px: (u32, u32)) -> Result<&mut PosePipeline, FastPathError> {
        if let Some(i) = self.sessions.iter().position(|(size, _)| *size == input_px) {
            let entry = self.sessions.remove(i);
            self.sessions.push(entry);
        } else {
            let mut config = self.base.clone();
            config.model.input_width_px = Some(input_px.0);
            config.model.input_height_px = Some(input_px.1);
            let pipeline = PosePipeline::new(&config)?;
            if self.sessions.len() >= self.config.max_sessions {
                self.sessions.remove(0);
            }
            self.sessions.push((input_px, pipeline));
        }
        let last = self.sessions.len() - 1; // never empty here: one was found or pushed
        Ok(&mut self.sessions[last].1)
    }

    /// People in the crop `plan` of `image`, keypoints in `image` pixels.
    pub fn detect(&mut self, image: &Mat, plan: &CropPlan) -> Result<Detection, FastPathError> {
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
        // The crop's pixels (a few hundred kB: a copy costs well under
        // 0.1 ms next to the network).
        let roi = Mat::roi(image, Rect::new(x, y, w, h))
            .and_then(|roi| roi.try_clone())
            .map_err(|e| crop_err(e.to_string()))?;
        let pipeline = self.pipeline(plan.input_px)?;
        let mut detection = pipeline.detect(&roi)?;
        shift_people(&mut detection.people, x as f32, y as f32);
        detection.width = image.cols() as usize;
        detection.height = image.rows() as usize;
        Ok(detection)
    }
}

/// How the right view of a frame was processed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FastOutcome {
    /// On the crop.
    Crop(CropPlan),
    /// At full frame: the target was not identified in the left view.
    FullNotIdentified,
    /// At full frame: the band covered most of the frame.
    FullBandTooWide,
}

/// [`Perception::measure`] with the right view on the epipolar crop of the
/// left target; `images` are `(left, right)`, `skew` is the capture skew
/// (ns) and the target's image velocity (px/s) as `Perception::measure`
/// takes them. Times go into `timings` the same way (preprocess,
/// inference and decode summed over both network runs).
pub fn measure_fast(
    perception: &mut Perception,
    crops: &mut CropDetector,
    template: &Template,
    (left, right): (&Mat, &Mat),
    (skew_ns, velocity_px_per_s): (i64, Option<(f64, f64)>),
    timings: &mut StageTimings,
) -> Result<(Measured, FastOutcome), FrameError> {
    let left_detection = perception.pose.detect(left)?;
    add_pose_times(timings, &left_detection);
    let start = Instant::now();
    let left_identity = identify_view(template, left, left_detection.people);
    timings.identify_ms = ms_since(start);

    let plan = left_identity
        .decision
        .best
        .and_then(|i| left_identity.people.get(i))
        .and_then(Person::bbox)
        .map(|bbox| crops.plan(&perception.rig, bbox));
    let (right_detection, outcome) = match plan {
        Some(Some(plan)) => match crops.detect(right, &plan) {
            Ok(detection) => (detection, FastOutcome::Crop(plan)),
            Err(FastPathError::Pose(err)) => return Err(FrameError::Pose(err)),
            // A crop OpenCV refuses: the whole view instead.
            Err(_) => (perception.pose.detect(right)?, FastOutcome::FullBandTooWide),
        },
        Some(None) => (perception.pose.detect(right)?, FastOutcome::FullBandTooWide),
        None => (
            perception.pose.detect(right)?,
            FastOutcome::FullNotIdentified,
        ),
    };
    add_pose_times(timings, &right_detection);
    let start = Instant::now();
    let right_identity = identify_view(template, right, right_detection.people);
    timings.identify_ms += ms_since(start);

    let start = Instant::now();
    let fusion = fusion_for(template, &perception.fusion);
    let association = correct_right_view(
        &right_identity.people,
        skew_ns,
        velocity_px_per_s,
        fusion.max_skew_ms,
    )
    .and_then(|(right_people, correction)| {
        let mut association = fuse_views(
            &perception.rig,
            &fusion,
            &left_identity,
            &right_people,
            &right_identity,
            perception.rectification.as_ref(),
        )?;
        // The server's refinement (Perception::refined), on the same images.
        if fusion.refine.enabled && fusion.method == FusionMethod::Keypoints {
            for target in &mut association.targets {
                let (Some(l), Some(r)) = (
                    left_identity.people.get(target.left_index),
                    right_identity.people.get(target.right_index),
                ) else {
                    continue;
                };
                let (r, refined) =
                    refine_right(left, right, l, r, &fusion.keypoints, &fusion.refine);
                if refined == 0 {
                    continue;
                }
                let r = shifted(&r, correction.shift_u_px, correction.shift_v_px);
                let (l, r) = match &perception.rectification {
                    Some(rect) => (
                        rect.rectify_people(View::Left, std::slice::from_ref(l)),
                        rect.rectify_people(View::Right, &[r]),
                    ),
                    None => (vec![l.clone()], vec![r]),
                };
                if let Ok(m) = fuse_pair(&perception.rig, &fusion, &l[0], &r[0]) {
                    target.measurement = m;
                }
            }
        }
        Ok(association)
    });
    timings.fusion_ms = ms_since(start);
    Ok((
        Measured {
            left: left_identity,
            right: right_identity,
            association,
        },
        outcome,
    ))
}

fn add_pose_times(timings: &mut StageTimings, detection: &Detection) {
    timings.preprocess_ms += detection.timing.preprocess_ms as f32;
    timings.inference_ms += detection.timing.inference_ms as f32;
    timings.pose_decode_ms += detection.timing.decode_ms as f32;
}

fn ms_since(start: Instant) -> f32 {
    (start.elapsed().as_secs_f64() * 1e3) as f32
}
