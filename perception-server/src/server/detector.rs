//! The seam around the pose network: [`PoseDetector`].
//!
//! The per-pair pipeline ([`super::pipeline::Perception`]) asks for people
//! in a whole view, in both views as one batch, or in crops of them (the
//! epipolar band, the tracking crops); it never sees how they are found.
//! [`OnnxPose`] is the product's implementation (the ONNX Runtime
//! pipeline; whole frames and crops of every size run in its one session).
//! [`ScriptedDetector`] answers from detections given beforehand for each
//! image (recorded, or synthetic people at known positions), with no model,
//! so the per-pair logic has deterministic tests that run anywhere.

use std::collections::HashMap;
use std::hash::{DefaultHasher, Hasher};

use opencv::core::Mat;
use opencv::prelude::*;

use crate::fastpath::{CropDetector, CropPlan, FastPathError};
use crate::pose::layout::BodyLayout;
use crate::pose::model::ModelConfig;
use crate::pose::pipeline::{Detection, PoseError, PosePipeline, StageTiming};
use crate::pose::Person;

/// Finds people in images: whole views or crops of them.
pub trait PoseDetector: Send + std::fmt::Debug {
    /// The body layout keypoints come in.
    fn layout(&self) -> &BodyLayout;

    /// Network input `(width, height)` of a whole frame (crop plans scale
    /// from it).
    fn full_input_px(&self) -> (u32, u32);

    /// People in one whole 8-bit BGR image, keypoints in its pixels.
    fn detect(&mut self, image: &Mat) -> Result<Detection, PoseError>;

    /// People in both whole images of a stereo pair (one batch of two).
    fn detect_pair(&mut self, left: &Mat, right: &Mat)
        -> Result<(Detection, Detection), PoseError>;

    /// People in the crop `plan` of `image`, keypoints in `image` pixels.
    /// [`FastPathError::Pose`] is a failure of the network; any other
    /// error means this crop cannot run (the caller looks at all of it).
    fn detect_crop(&mut self, image: &Mat, plan: &CropPlan) -> Result<Detection, FastPathError>;

    /// Both crops of a tracked pair as one batch of two (the plans share
    /// their input size), keypoints in each image's pixels.
    fn detect_crop_pair(
        &mut self,
        left: (&Mat, &CropPlan),
        right: (&Mat, &CropPlan),
    ) -> Result<(Detection, Detection), FastPathError>;

    /// Distinct crop input sizes run so far (none by default).
    fn crop_input_sizes(&self) -> Vec<(u32, u32)> {
        Vec::new()
    }
}

/// The ONNX Runtime implementation: one pipeline (one session) for whole
/// frames, and for crops when the fast path is on.
#[derive(Debug)]
pub struct OnnxPose {
    full: PosePipeline,
    crops: Option<CropDetector>,
}

impl OnnxPose {
    /// Whole frames only; crops are refused (and run as whole frames).
    pub fn new(full: PosePipeline) -> Self {
        Self { full, crops: None }
    }

    /// With crops.
    pub fn with_crops(mut self, crops: CropDetector) -> Self {
        self.crops = Some(crops);
        self
    }

    /// The full-frame pipeline.
    pub fn full_mut(&mut self) -> &mut PosePipeline {
        &mut self.full
    }

    fn crops(
        &mut self,
        plan: &CropPlan,
    ) -> Result<(&mut CropDetector, &mut PosePipeline), FastPathError> {
        match self.crops.as_mut() {
            Some(crops) => Ok((crops, &mut self.full)),
            None => Err(FastPathError::Crop {
                rect: plan.rect_px,
                reason: "no crop planner (fast path off)".into(),
            }),
        }
    }
}

impl PoseDetector for OnnxPose {
    fn layout(&self) -> &BodyLayout {
        self.full.layout()
    }

    fn full_input_px(&self) -> (u32, u32) {
        let d = &self.full.net().description();
        (d.input_width_px, d.input_height_px)
    }

    fn detect(&mut self, image: &Mat) -> Result<Detection, PoseError> {
        self.full.detect(image)
    }

    fn detect_pair(
        &mut self,
        left: &Mat,
        right: &Mat,
    ) -> Result<(Detection, Detection), PoseError> {
        self.full.detect_pair(left, right)
    }

    fn detect_crop(&mut self, image: &Mat, plan: &CropPlan) -> Result<Detection, FastPathError> {
        let (crops, pipeline) = self.crops(plan)?;
        crops.detect(pipeline, image, plan)
    }

    fn detect_crop_pair(
        &mut self,
        left: (&Mat, &CropPlan),
        right: (&Mat, &CropPlan),
    ) -> Result<(Detection, Detection), FastPathError> {
        let (crops, pipeline) = self.crops(left.1)?;
        crops.detect_pair(pipeline, left, right)
    }

    fn crop_input_sizes(&self) -> Vec<(u32, u32)> {
        self.crops
            .as_ref()
            .map(|crops| crops.input_sizes().to_vec())
            .unwrap_or_default()
    }
}

/// What the pipeline asked a [`ScriptedDetector`] for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// A whole image.
    Full,
    /// A crop.
    Crop(CropPlan),
}

/// Detections given beforehand, per image: the people of each view of
/// each frame, found again by the image's pixels (so the order and number
/// of calls the pipeline makes do not matter). An image it was not given
/// has nobody in it. On a crop it answers what a network would see there:
/// each person's keypoints inside the crop, a person with none dropped.
#[derive(Debug, Clone)]
pub struct ScriptedDetector {
    layout: BodyLayout,
    full_input_px: (u32, u32),
    people: HashMap<u64, Vec<Person>>,
    requests: Vec<Request>,
}

impl Default for ScriptedDetector {
    fn default() -> Self {
        Self::new()
    }
}

impl ScriptedDetector {
    /// COCO-18 people, the default model's input size.
    pub fn new() -> Self {
        let description = ModelConfig::default().description();
        Self {
            layout: BodyLayout::coco18(),
            full_input_px: (description.input_width_px, description.input_height_px),
            people: HashMap::new(),
            requests: Vec::new(),
        }
    }

    /// `people` (image pixels) are what is found in `image`.
    pub fn insert(&mut self, image: &Mat, people: Vec<Person>) {
        self.people.insert(fingerprint(image), people);
    }

    /// Every request so far, in order.
    pub fn requests(&self) -> &[Request] {
        &self.requests
    }

    /// Forgets the requests.
    pub fn clear_requests(&mut self) {
        self.requests.clear();
    }

    fn found(&self, image: &Mat) -> Vec<Person> {
        self.people
            .get(&fingerprint(image))
            .cloned()
            .unwrap_or_default()
    }

    fn answer(&mut self, image: &Mat, crop: Option<&CropPlan>) -> Detection {
        self.requests
            .push(crop.map_or(Request::Full, |p| Request::Crop(*p)));
        let mut people = self.found(image);
        if let Some(plan) = crop {
            let [x, y, w, h] = plan.rect_px.map(|v| v as f32);
            for person in &mut people {
                for keypoint in &mut person.keypoints {
                    let inside = keypoint
                        .is_some_and(|k| k.x >= x && k.x < x + w && k.y >= y && k.y < y + h);
                    if !inside {
                        *keypoint = None;
                    }
                }
            }
            people.retain(|p| p.keypoint_count() > 0);
        }
        Detection {
            width: image.cols().max(0) as usize,
            height: image.rows().max(0) as usize,
            people,
            timing: StageTiming::default(),
        }
    }
}

/// A hash of an image's size, type and pixels.
fn fingerprint(image: &Mat) -> u64 {
    let mut hasher = DefaultHasher::new();
    hasher.write_i32(image.rows());
    hasher.write_i32(image.cols());
    hasher.write_i32(image.typ());
    match image.data_bytes() {
        Ok(bytes) => hasher.write(bytes),
        // Not continuous: row by row.
        Err(_) => {
            for row in 0..image.rows() {
                if let Ok(r) = image.row(row).and_then(|r| r.try_clone()) {
                    hasher.write(r.data_bytes().unwrap_or_default());
                }
            }
        }
    }
    hasher.finish()
}

fn crop_inside(image: &Mat, plan: &CropPlan) -> Result<(), FastPathError> {
    let [x, y, w, h] = plan.rect_px;
    if x < 0 || y < 0 || w <= 0 || h <= 0 || x + w > image.cols() || y + h > image.rows() {
        return Err(FastPathError::Crop {
            rect: plan.rect_px,
            reason: format!("outside the {}x{} image", image.cols(), image.rows()),
        });
    }
    Ok(())
}

impl PoseDetector for ScriptedDetector {
    fn layout(&self) -> &BodyLayout {
        &self.layout
    }

    fn full_input_px(&self) -> (u32, u32) {
        self.full_input_px
    }

    fn detect(&mut self, image: &Mat) -> Result<Detection, PoseError> {
        Ok(self.answer(image, None))
    }

    fn detect_pair(
        &mut self,
        left: &Mat,
        right: &Mat,
    ) -> Result<(Detection, Detection), PoseError> {
        Ok((self.answer(left, None), self.answer(right, None)))
    }

    fn detect_crop(&mut self, image: &Mat, plan: &CropPlan) -> Result<Detection, FastPathError> {
        crop_inside(image, plan)?;
        Ok(self.answer(image, Some(plan)))
    }

    fn detect_crop_pair(
        &mut self,
        (left, left_plan): (&Mat, &CropPlan),
        (right, right_plan): (&Mat, &CropPlan),
    ) -> Result<(Detection, Detection), FastPathError> {
        crop_inside(left, left_plan)?;
        crop_inside(right, right_plan)?;
        Ok((
            self.answer(left, Some(left_plan)),
            self.answer(right, Some(right_plan)),
        ))
    }
}
