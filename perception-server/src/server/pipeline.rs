//! One frame of one robot, from JPEG bytes to a target estimate.
//!
//! Steps and where their time goes ([`StageTimings`]): decode both JPEGs;
//! detect people in both as one batch of two; describe every person's
//! clothes and compare with the robot's template in each view on its own;
//! move the right view's keypoints to the left capture time (skew); rectify
//! keypoints when a calibration is loaded; associate the two views and fuse
//! range and bearing; update the robot's tracker. No zenoh here: the service
//! calls [`Perception::process`] and publishes what it returns.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use sf_shared::geometry::PinholeRig;
use sf_shared::wire::{
    RangeMethod, StageTimings, StereoFrame, StereoImages, TargetEstimate, TrackState,
};

use super::detector::{OnnxPose, PoseDetector};
use crate::calib::Rectification;
use crate::fastpath::{
    plan_crop, plan_tracking, CropDetector, CropPlan, FastPathConfig, FastPathError,
};
use crate::fusion::refine::refine_right;
use crate::fusion::skew::{correct_right_view, shifted, ImageMotion, SkewCorrection, SkewStats};
use crate::fusion::{
    associate, fuse_pair, Association, Candidate, FusionConfig, FusionError, FusionMethod, View,
};
use crate::ident::{self, Decision, Descriptor, IdentConfig, PartIndices, PersonChoice, Template};
use crate::pose::layout::BodyLayout;
use crate::pose::pipeline::{Detection, PoseError, PosePipeline};
use crate::pose::Person;
use crate::track::{no_track, FrameObservations, Observation, TrackConfig, Tracker};

/// Why a frame produced no estimate. Every variant is counted and the
/// server carries on with the next frame.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// Only one half of a pair (the pairer should have joined them).
    #[error("frame {sequence} carries only one image")]
    Incomplete {
        /// The frame's sequence number.
        sequence: u64,
    },
    /// A JPEG that does not decode.
    #[error("{view:?} JPEG of frame {sequence} does not decode: {reason}")]
    BadJpeg {
        /// Which image.
        view: View,
        /// The frame's sequence number.
        sequence: u64,
        /// OpenCV's complaint, or "empty image".
        reason: String,
    },
    /// The image size is not the rig's: the geometry would be wrong.
    #[error("{view:?} image of frame {sequence} is {width}x{height}, the rig is {rig_width}x{rig_height}")]
    WrongSize {
        /// Which image.
        view: View,
        /// The frame's sequence number.
        sequence: u64,
        /// Decoded width.
        width: i32,
        /// Decoded height.
        height: i32,
        /// The rig's width.
        rig_width: u32,
        /// The rig's height.
        rig_height: u32,
    },
    /// The pose pipeline failed on this pair.
    #[error("pose detection failed: {0}")]
    Pose(#[from] PoseError),
}

impl FrameError {
    /// The counter this error increments.
    pub fn counter(&self) -> &'static str {
        match self {
            FrameError::Incomplete { .. } => "frames_incomplete",
            FrameError::BadJpeg { .. } => "frames_bad_jpeg",
            FrameError::WrongSize { .. } => "frames_wrong_size",
            FrameError::Pose(_) => "frames_pose_failed",
        }
    }
}

/// The counter a fusion refusal increments.
pub fn refusal_counter(err: &FusionError) -> &'static str {
    match err {
        FusionError::NotIdentified {
            view: View::Left, ..
        } => "fusion_not_identified_left",
        FusionError::NotIdentified {
            view: View::Right, ..
        } => "fusion_not_identified_right",
        FusionError::TooFewKeypoints { .. } => "fusion_too_few_keypoints",
        FusionError::RowsInconsistent { .. } => "fusion_rows_inconsistent",
        FusionError::NonPositiveDisparity { .. } => "fusion_non_positive_disparity",
        FusionError::OutOfRange { .. } => "fusion_out_of_range",
        FusionError::SkewTooLarge { .. } => "fusion_skew_too_large",
    }
}

/// Decodes one JPEG into an 8-bit BGR image.
pub fn decode_jpeg(bytes: &[u8], view: View, sequence: u64) -> Result<Mat, FrameError> {
    let bad = |reason: String| FrameError::BadJpeg {
        view,
        sequence,
        reason,
    };
    let buffer = Vector::<u8>::from_slice(bytes);
    let image =
        imgcodecs::imdecode(&buffer, imgcodecs::IMREAD_COLOR).map_err(|e| bad(e.to_string()))?;
    if image.empty() {
        return Err(bad("not an image".into()));
    }
    Ok(image)
}

/// One view's people and how they compare with the template.
#[derive(Debug, Clone)]
pub struct ViewIdentity {
    /// People as detected (image pixels, not rectified).
    pub people: Vec<Person>,
    /// Descriptors, `None` where a person could not be described.
    pub descriptors: Vec<Option<Descriptor>>,
    /// The identification decision over them.
    pub decision: Decision,
}

impl ViewIdentity {
    /// Similarity of person `i`, 0 when it could not be described.
    pub fn similarity(&self, i: usize) -> f64 {
        self.decision
            .similarities
            .get(i)
            .copied()
            .flatten()
            .unwrap_or(0.0)
    }
}

/// Describes and identifies the people of one view.
pub fn identify_view(template: &Template, image: &Mat, people: Vec<Person>) -> ViewIdentity {
    let described =
        ident::describe_people(image, &people, &PartIndices::coco18(), &template.config);
    let descriptors: Vec<Option<Descriptor>> = match described {
        Ok(results) => results.into_iter().map(Result::ok).collect(),
        // A frame-level failure (a grey image): nobody is comparable.
        Err(_) => vec![None; people.len()],
    };
    let decision = ident::identify(template, &descriptors)
        .unwrap_or_else(|_| ident::decide(&vec![None; descriptors.len()], 1.0, 0.0));
    ViewIdentity {
        people,
        descriptors,
        decision,
    }
}

/// The fusion settings with the template's thresholds: a person is the
/// target in a view exactly when identification says it matches.
pub fn fusion_for(template: &Template, base: &FusionConfig) -> FusionConfig {
    FusionConfig {
        min_similarity: f64::from(template.config.accept_threshold),
        ambiguity_margin: f64::from(template.config.ambiguity_margin),
        ..base.clone()
    }
}

/// Associates the two identified views on rectified keypoints.
pub fn fuse_views(
    rig: &PinholeRig,
    fusion: &FusionConfig,
    left: &ViewIdentity,
    right_people: &[Person],
    right: &ViewIdentity,
    rectification: Option<&Rectification>,
) -> Result<Association, FusionError> {
    let (left_people, right_people) = match rectification {
        Some(r) => (
            r.rectify_people(View::Left, &left.people),
            r.rectify_people(View::Right, right_people),
        ),
        None => (left.people.clone(), right_people.to_vec()),
    };
    let left_candidates: Vec<Candidate<'_>> = left_people
        .iter()
        .enumerate()
        .map(|(i, person)| Candidate {
            person,
            similarity: left.similarity(i),
        })
        .collect();
    let right_candidates: Vec<Candidate<'_>> = right_people
        .iter()
        .enumerate()
        .map(|(i, person)| Candidate {
            person,
            similarity: right.similarity(i),
        })
        .collect();
    associate(rig, fusion, &left_candidates, &right_candidates)
}

/// Centre of the bounding box of a person's keypoints, pixels.
fn centre_px(person: &Person) -> Option<(f64, f64)> {
    let [x, y, w, h] = person.bbox()?;
    Some((f64::from(x + w / 2.0), f64::from(y + h / 2.0)))
}

fn add_pose_times(timings: &mut StageTimings, detection: &Detection) {
    timings.preprocess_ms += detection.timing.preprocess_ms as f32;
    timings.inference_ms += detection.timing.inference_ms as f32;
    timings.pose_decode_ms += detection.timing.decode_ms as f32;
}

/// Decodes both JPEGs of a pair, the right one on a second thread: the two
/// decodes are independent and the machine has two cores.
pub fn decode_pair(left: &[u8], right: &[u8], sequence: u64) -> Result<(Mat, Mat), FrameError> {
    std::thread::scope(|scope| {
        let worker = std::thread::Builder::new()
            .name("jpeg-right".into())
            .spawn_scoped(scope, || decode_jpeg(right, View::Right, sequence));
        let left = decode_jpeg(left, View::Left, sequence);
        let right = match worker {
            Ok(handle) => handle.join().unwrap_or_else(|_| {
                Err(FrameError::BadJpeg {
                    view: View::Right,
                    sequence,
                    reason: "the decoding thread panicked".into(),
                })
            }),
            // No thread to be had: decode here.
            Err(_) => decode_jpeg(right, View::Right, sequence),
        };
        Ok((left?, right?))
    })
}

fn ms_since(start: Instant) -> f32 {
    (start.elapsed().as_secs_f64() * 1e3) as f32
}

/// One frame measured: both views identified, and their association.
#[derive(Debug, Clone)]
pub struct Measured {
    /// The left view.
    pub left: ViewIdentity,
    /// The right view.
    pub right: ViewIdentity,
    /// The fused target(s), or why there is none.
    pub association: Result<Association, FusionError>,
}

/// What the server keeps per robot.
#[derive(Debug)]
pub struct RobotState {
    /// The robot.
    pub robot_id: String,
    /// Its template, if enrolled.
    pub template: Option<Template>,
    /// Where its template is read from and enrolment writes it.
    pub template_path: Option<PathBuf>,
    /// Its target's track.
    pub tracker: Tracker,
    /// The target's image velocity (skew correction).
    pub motion: ImageMotion,
    /// Measured capture skew.
    pub skew: SkewStats,
    /// Counters for telemetry.
    pub counters: BTreeMap<String, u64>,
    /// Stage times of the last processed frame.
    pub last_timings: StageTimings,
    /// The last decoded left image (live enrolment and the preview use it).
    pub last_left: Option<(u64, Mat)>,
    /// The people found in that image (empty when nothing was detected:
    /// no template yet), for the preview.
    pub last_people: Vec<Person>,
    /// Which of `last_people` the tracker took as the target, if any.
    pub last_target: Option<usize>,
    /// How the network ran on the last frame (`None` when it did not run:
    /// no template, or the frame was refused).
    pub last_pass: Option<PairPass>,
    /// Pairs since the last full-frame look (tracking crops count up).
    pub pairs_since_full_look: u32,
    /// The last estimate published.
    pub last_estimate: Option<TargetEstimate>,
    /// The frames whose people were last published, for enrolment from a
    /// named frame ([`Perception::enrol_in_frame`]).
    pub shown: super::people::ShownFrames,
}

impl RobotState {
    /// A robot with no track; loads its template if the file exists.
    pub fn new(robot_id: &str, template_path: Option<PathBuf>, track: &TrackConfig) -> Self {
        let mut state = Self {
            robot_id: robot_id.to_string(),
            template: None,
            template_path,
            tracker: Tracker::new(track.clone()),
            motion: ImageMotion::default(),
            skew: SkewStats::default(),
            counters: BTreeMap::new(),
            last_timings: StageTimings::default(),
            last_left: None,
            last_people: Vec::new(),
            last_target: None,
            last_pass: None,
            pairs_since_full_look: 0,
            last_estimate: None,
            shown: super::people::ShownFrames::default(),
        };
        if let Some(path) = state.template_path.clone() {
            if path.is_file() {
                match Template::load(&path) {
                    Ok(template) => state.template = Some(template),
                    Err(err) => {
                        tracing::warn!(robot = robot_id, "template {}: {err}", path.display());
                        state.count("template_load_failed");
                    }
                }
            }
        }
        state
    }

    /// Adds one to a counter.
    pub fn count(&mut self, counter: &str) {
        *self.counters.entry(counter.to_string()).or_insert(0) += 1;
    }

    /// Replaces the template: a new target, so the track starts over.
    pub fn set_template(&mut self, template: Template) {
        self.template = Some(template);
        self.tracker.reset();
        self.motion = ImageMotion::default();
    }
}

/// The result of a live enrolment, as the queryable replies it (JSON).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EnrolReply {
    /// Whether a template was made.
    pub ok: bool,
    /// The robot.
    pub robot: String,
    /// Sequence of the frame it was taken from.
    pub frame_sequence: Option<u64>,
    /// Index of the person enrolled.
    pub person_index: Option<usize>,
    /// Their keypoint box in the left image, `[x, y, w, h]`.
    pub bbox: Option<[f32; 4]>,
    /// Where the template was written.
    pub saved_to: Option<String>,
    /// Why not, when `ok` is false.
    pub error: Option<String>,
}

/// How the right view runs when the left one runs at full frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RightView {
    /// Both views at full frame, one batch of two.
    FullFrame,
    /// The right view on the epipolar band of the target found in the left
    /// one (the full view when it is not found there): `fastpath::plan_crop`.
    EpipolarCrop,
}

/// What the per-pair path runs the network on (`[server] fast_path`;
/// docs/performance.md has the measurements behind the defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct PairStrategy {
    /// The right view's strategy on full-frame looks.
    pub right_view: RightView,
    /// While the target is tracked, both views on crops around it (the
    /// left around its predicted box, the right on its band for the
    /// tracked range): `fastpath::plan_tracking`.
    pub track_crops: bool,
    /// A full-frame look at least once in this many pairs while tracking
    /// crops run, so a person entering or crossing is seen (5: three looks
    /// a second at 15 Hz).
    pub full_look_every: u32,
    /// A tracked range less certain than this (one sigma, metres) gets a
    /// full-frame look.
    pub max_track_sigma_m: f64,
}

impl PairStrategy {
    /// Both views at full frame on every pair (no crops).
    pub fn full_frame() -> Self {
        Self {
            right_view: RightView::FullFrame,
            track_crops: false,
            full_look_every: 1,
            max_track_sigma_m: 0.0,
        }
    }
}

impl Default for PairStrategy {
    fn default() -> Self {
        Self {
            right_view: RightView::EpipolarCrop,
            track_crops: true,
            full_look_every: 5,
            max_track_sigma_m: 0.25,
        }
    }
}

/// Why a pair ran with the left view at full frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FullLook {
    /// Tracking crops are off.
    Off,
    /// No confirmed track (acquiring, lost, no template yet).
    NoTrack,
    /// The last estimate was ambiguous (look-alikes).
    Ambiguous,
    /// The tracked range is too uncertain.
    Uncertain,
    /// The fixed interval came round.
    Interval,
    /// No usable crop (no box of the target, or crops as large as the frame).
    NoCrop,
}

impl FullLook {
    /// The telemetry counter of this reason.
    pub fn counter(self) -> &'static str {
        match self {
            FullLook::Off => "full_look_off",
            FullLook::NoTrack => "full_look_no_track",
            FullLook::Ambiguous => "full_look_ambiguous",
            FullLook::Uncertain => "full_look_uncertain",
            FullLook::Interval => "full_look_interval",
            FullLook::NoCrop => "full_look_no_crop",
        }
    }
}

/// How the network ran on one pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PairPass {
    /// Left view at full frame; the right view on its epipolar band
    /// (`Some`) or at full frame (`None`; with [`RightView::FullFrame`]
    /// both as one batch of two).
    FullLook {
        /// Why the left view ran at full frame.
        why: FullLook,
        /// The right view's crop, if it ran on one.
        right: Option<CropPlan>,
    },
    /// Both views on tracking crops, one batch of two.
    Tracking {
        /// The left view's crop.
        left: CropPlan,
        /// The right view's crop.
        right: CropPlan,
    },
}

/// Whether the next pair may run on tracking crops (`Ok`), or why the left
/// view needs a full-frame look: pure, from the last published estimate
/// and the pairs since the last look.
pub fn choose_look(
    strategy: &PairStrategy,
    last: Option<&TargetEstimate>,
    pairs_since_full_look: u32,
) -> Result<(), FullLook> {
    if !strategy.track_crops {
        return Err(FullLook::Off);
    }
    let Some(last) = last.filter(|e| e.state == TrackState::Tracking) else {
        return Err(FullLook::NoTrack);
    };
    if last.ambiguous {
        return Err(FullLook::Ambiguous);
    }
    let certain =
        last.sigma_range_m.is_finite() && last.sigma_range_m <= strategy.max_track_sigma_m;
    if !certain || !last.range_m.is_finite() {
        return Err(FullLook::Uncertain);
    }
    if pairs_since_full_look.saturating_add(1) >= strategy.full_look_every.max(1) {
        return Err(FullLook::Interval);
    }
    Ok(())
}

/// The heavy, shared part: the pose detector, the rig, the settings and
/// the crop strategy. Built with [`Perception::new`] (the ONNX Runtime
/// pipeline; crops added with [`Perception::with_crops`]) or, around any
/// [`PoseDetector`] (a scripted one in tests), [`Perception::with_detector`]
/// and [`Perception::with_crop_config`].
#[derive(Debug)]
pub struct Perception<D: PoseDetector = OnnxPose> {
    pose: D,
    rig: PinholeRig,
    rectification: Option<Rectification>,
    fusion: FusionConfig,
    ident: IdentConfig,
    /// The crop geometry; `None`: every view at full frame.
    crops: Option<FastPathConfig>,
    strategy: PairStrategy,
}

impl Perception<OnnxPose> {
    /// The ONNX Runtime pipeline, both views at full frame on every pair
    /// (no crops).
    pub fn new(
        pose: PosePipeline,
        rig: PinholeRig,
        rectification: Option<Rectification>,
        fusion: FusionConfig,
        ident: IdentConfig,
    ) -> Self {
        Self::with_detector(OnnxPose::new(pose), rig, rectification, fusion, ident)
    }

    /// With crops and the strategy that uses them.
    pub fn with_crops(mut self, crops: CropDetector, strategy: PairStrategy) -> Self {
        let config = crops.config().clone();
        self.pose = self.pose.with_crops(crops);
        self.with_crop_config(config, strategy)
    }

    /// The full-frame pose pipeline (enrolment, the `detect` view of a frame).
    pub fn pose_mut(&mut self) -> &mut PosePipeline {
        self.pose.full_mut()
    }
}

impl<D: PoseDetector> Perception<D> {
    /// Around `pose`, both views at full frame on every pair.
    pub fn with_detector(
        pose: D,
        rig: PinholeRig,
        rectification: Option<Rectification>,
        fusion: FusionConfig,
        ident: IdentConfig,
    ) -> Self {
        Self {
            pose,
            rig,
            rectification,
            fusion,
            ident,
            crops: None,
            strategy: PairStrategy::full_frame(),
        }
    }

    /// Crops planned with `config` (the detector runs them), and the
    /// strategy that uses them.
    pub fn with_crop_config(mut self, config: FastPathConfig, strategy: PairStrategy) -> Self {
        self.crops = Some(config);
        self.strategy = strategy;
        self
    }

    /// The strategy in force.
    pub fn strategy(&self) -> &PairStrategy {
        &self.strategy
    }

    /// Changes the strategy (the bench alternates them); crop strategies
    /// need crops, so without them this stays full frame.
    pub fn set_strategy(&mut self, strategy: PairStrategy) {
        if self.crops.is_some() {
            self.strategy = strategy;
        }
    }

    /// The rig fusion measures with (the rectified one with a calibration).
    pub fn rig(&self) -> &PinholeRig {
        &self.rig
    }

    /// The pose detector.
    pub fn detector(&self) -> &D {
        &self.pose
    }

    /// The pose detector, mutably (people of a frame without a template).
    pub fn detector_mut(&mut self) -> &mut D {
        &mut self.pose
    }

    /// The body layout keypoints come in (the preview draws its limbs).
    pub fn layout(&self) -> &BodyLayout {
        self.pose.layout()
    }

    /// Distinct crop input sizes run so far.
    pub fn crop_input_sizes(&self) -> Vec<(u32, u32)> {
        self.pose.crop_input_sizes()
    }

    /// The right-view crop for a target at `left_bbox_px` in the left view.
    fn band_plan(&self, left_bbox_px: [f32; 4]) -> Option<CropPlan> {
        let config = self.crops.as_ref()?;
        plan_crop(&self.rig, config, self.pose.full_input_px(), left_bbox_px)
    }

    /// Processes one complete stereo pair of `robot`: the estimate to publish.
    pub fn process(
        &mut self,
        robot: &mut RobotState,
        frame: &StereoFrame,
        received: Instant,
    ) -> Result<TargetEstimate, FrameError> {
        let mut timings = StageTimings::default();
        let StereoImages::Pair {
            left_jpeg,
            right_jpeg,
        } = &frame.images
        else {
            return Err(FrameError::Incomplete {
                sequence: frame.sequence,
            });
        };
        let start = sf_shared::monotonic_now();
        // The headers' claims first: nothing is allocated for a size other
        // than the rig's (docs/transport.md).
        super::jpeg_guard::check_view(left_jpeg, View::Left, frame.sequence, &self.rig)?;
        super::jpeg_guard::check_view(right_jpeg, View::Right, frame.sequence, &self.rig)?;
        let (left, right) = decode_pair(left_jpeg, right_jpeg, frame.sequence)?;
        for (view, image) in [(View::Left, &left), (View::Right, &right)] {
            if image.cols() != self.rig.width_px as i32 || image.rows() != self.rig.height_px as i32
            {
                return Err(FrameError::WrongSize {
                    view,
                    sequence: frame.sequence,
                    width: image.cols(),
                    height: image.rows(),
                    rig_width: self.rig.width_px,
                    rig_height: self.rig.height_px,
                });
            }
        }
        timings.jpeg_decode_ms = ms_since(start);
        let skew_ns = frame.capture_skew_ns();
        robot.skew.record(skew_ns);
        let capture_ns = frame.capture_ns();

        robot.last_pass = None;
        let Some(template) = robot.template.as_ref() else {
            robot.last_left = Some((frame.sequence, left));
            robot.last_people.clear();
            robot.last_target = None;
            timings.total_ms = ms_since(received);
            robot.last_timings = timings.clone();
            return Ok(estimate_message(
                robot,
                frame,
                &no_track(TrackState::NoTemplate, false),
                timings,
            ));
        };

        let velocity = robot.motion.velocity_px_per_s(capture_ns);
        let look = choose_look(
            &self.strategy,
            robot.last_estimate.as_ref(),
            robot.pairs_since_full_look,
        )
        .and_then(|()| {
            self.tracking_plan(robot, capture_ns, velocity)
                .ok_or(FullLook::NoCrop)
        });
        let (measured, pass) = self.measure_pass(
            template,
            (&left, &right),
            (skew_ns, velocity),
            look,
            &mut timings,
        )?;
        match pass {
            PairPass::Tracking { .. } => {
                robot.pairs_since_full_look = robot.pairs_since_full_look.saturating_add(1);
                robot.count("pairs_tracking_crops");
            }
            PairPass::FullLook { why, right } => {
                robot.pairs_since_full_look = 0;
                robot.count("pairs_full_look");
                robot.count(why.counter());
                robot.count(match right {
                    Some(_) => "right_view_crop",
                    None => "right_view_full",
                });
            }
        }
        robot.last_pass = Some(pass);
        let (left_identity, association) = (measured.left, measured.association);

        let start = sf_shared::monotonic_now();
        let observations = observations_of(&association, robot);
        let track = robot.tracker.update(capture_ns, &observations);
        timings.tracking_ms = ms_since(start);

        // The target's left-image position feeds the skew correction of the
        // next frame; its appearance (when unambiguous) adapts the template.
        let chosen_left = match (&association, track.chosen) {
            (Ok(association), Some(i)) => association.targets.get(i).map(|t| t.left_index),
            _ => None,
        };
        // While acquiring, the most similar pair is what the tracker is
        // testing; its motion must be known before the track is confirmed,
        // or the first, uncorrected ranges would set the gate.
        let moving_left = match (&association, track.state) {
            (_, TrackState::Tracking | TrackState::Coasting) => chosen_left,
            (Ok(association), _) => association.best().map(|t| t.left_index),
            _ => None,
        };
        match moving_left.and_then(|i| left_identity.people.get(i).and_then(centre_px)) {
            Some(centre) => robot.motion.observe(capture_ns, centre),
            None => robot.motion.miss(),
        }
        if track.state == TrackState::Tracking
            && !track.ambiguous
            && chosen_left.is_some()
            && chosen_left == left_identity.decision.best
        {
            if let Some(template) = robot.template.as_mut() {
                if let Ok(true) =
                    template.adapt(&left_identity.decision, &left_identity.descriptors)
                {
                    robot.count("template_adapted");
                }
            }
        }
        robot.last_left = Some((frame.sequence, left));
        robot.last_people = left_identity.people;
        robot.last_target = chosen_left;
        timings.total_ms = ms_since(received);
        robot.last_timings = timings.clone();
        Ok(estimate_message(robot, frame, &track, timings))
    }

    /// Detects (both views as one batch), identifies each view against
    /// `template`, corrects the right view for `skew_ns` with the target's
    /// image velocity, and fuses: everything of a frame but the tracker.
    pub fn measure(
        &mut self,
        template: &Template,
        left: &Mat,
        right: &Mat,
        skew_ns: i64,
        velocity_px_per_s: Option<(f64, f64)>,
        timings: &mut StageTimings,
    ) -> Result<Measured, FrameError> {
        let (left_detection, right_detection) = self.pose.detect_pair(left, right)?;
        add_pose_times(timings, &left_detection);
        let start = sf_shared::monotonic_now();
        let left_identity = identify_view(template, left, left_detection.people);
        let right_identity = identify_view(template, right, right_detection.people);
        timings.identify_ms += ms_since(start);
        Ok(self.fuse_identified(
            template,
            (left, right),
            (left_identity, right_identity),
            (skew_ns, velocity_px_per_s),
            1.0,
            timings,
        ))
    }

    /// [`Perception::measure`] on the views `look` asks for: `Ok` both on
    /// their tracking crops (one batch of two), `Err` a full-frame look of
    /// the left view with the right one by [`PairStrategy::right_view`].
    /// Times of several network runs are summed.
    pub fn measure_pass(
        &mut self,
        template: &Template,
        (left, right): (&Mat, &Mat),
        skew: (i64, Option<(f64, f64)>),
        look: Result<(CropPlan, CropPlan), FullLook>,
        timings: &mut StageTimings,
    ) -> Result<(Measured, PairPass), FrameError> {
        let why = match look {
            Ok((left_plan, right_plan)) => {
                let detected = if self.crops.is_some() {
                    Some(
                        self.pose
                            .detect_crop_pair((left, &left_plan), (right, &right_plan)),
                    )
                } else {
                    None
                };
                match detected {
                    Some(Ok((l, r))) => {
                        add_pose_times(timings, &l);
                        let start = sf_shared::monotonic_now();
                        let identities = (
                            identify_view(template, left, l.people),
                            identify_view(template, right, r.people),
                        );
                        timings.identify_ms += ms_since(start);
                        let network_scale = self.crop_network_scale(&left_plan);
                        let measured = self.fuse_identified(
                            template,
                            (left, right),
                            identities,
                            skew,
                            network_scale,
                            timings,
                        );
                        let pass = PairPass::Tracking {
                            left: left_plan,
                            right: right_plan,
                        };
                        return Ok((measured, pass));
                    }
                    Some(Err(FastPathError::Pose(err))) => return Err(FrameError::Pose(err)),
                    // A crop OpenCV refuses, or no crops: look at all of it.
                    Some(Err(_)) | None => FullLook::NoCrop,
                }
            }
            Err(why) => why,
        };
        let band = self.strategy.right_view == RightView::EpipolarCrop && self.crops.is_some();
        if !band {
            let measured = self.measure(template, left, right, skew.0, skew.1, timings)?;
            return Ok((measured, PairPass::FullLook { why, right: None }));
        }
        // Left at full frame; the right on the band of the target found there.
        let left_detection = self.pose.detect(left)?;
        add_pose_times(timings, &left_detection);
        let start = sf_shared::monotonic_now();
        let left_identity = identify_view(template, left, left_detection.people);
        timings.identify_ms += ms_since(start);
        let plan = left_identity
            .decision
            .best
            .and_then(|i| left_identity.people.get(i))
            .and_then(Person::bbox)
            .and_then(|bbox| self.band_plan(bbox));
        let on_crop = match plan {
            Some(plan) => match self.pose.detect_crop(right, &plan) {
                Ok(detection) => Some((detection, plan)),
                Err(FastPathError::Pose(err)) => return Err(FrameError::Pose(err)),
                Err(_) => None,
            },
            None => None,
        };
        let (right_detection, right_plan): (Detection, Option<CropPlan>) = match on_crop {
            Some((detection, plan)) => (detection, Some(plan)),
            None => (self.pose.detect(right)?, None),
        };
        add_pose_times(timings, &right_detection);
        let start = sf_shared::monotonic_now();
        let right_identity = identify_view(template, right, right_detection.people);
        timings.identify_ms += ms_since(start);
        let measured = self.fuse_identified(
            template,
            (left, right),
            (left_identity, right_identity),
            skew,
            1.0,
            timings,
        );
        Ok((
            measured,
            PairPass::FullLook {
                why,
                right: right_plan,
            },
        ))
    }

    /// A crop pass's network scale over the full frame's (rows: the crop's
    /// input height per image row against the full frame's).
    fn crop_network_scale(&self, plan: &CropPlan) -> f64 {
        let full_rows =
            f64::from(self.pose.full_input_px().1) / f64::from(self.rig.height_px.max(1));
        let crop_rows = f64::from(plan.input_px.1) / f64::from(plan.rect_px[3].max(1));
        (crop_rows / full_rows).clamp(0.05, 1.0)
    }

    /// The tracking crops for `robot`'s next pair: its target's box in the
    /// last left view moved by the target's image velocity to this
    /// capture, at the last estimate's range. `None` without crops,
    /// a box or a usable plan.
    fn tracking_plan(
        &self,
        robot: &RobotState,
        capture_ns: u64,
        velocity_px_per_s: Option<(f64, f64)>,
    ) -> Option<(CropPlan, CropPlan)> {
        let config = self.crops.as_ref()?;
        let last = robot.last_estimate.as_ref()?;
        let [x, y, w, h] = robot
            .last_target
            .and_then(|i| robot.last_people.get(i))
            .and_then(Person::bbox)?;
        let dt_s = (capture_ns.saturating_sub(last.capture_ns) as f64 * 1e-9).min(1.0);
        let (vx, vy) = velocity_px_per_s.unwrap_or((0.0, 0.0));
        let predicted = [x + (vx * dt_s) as f32, y + (vy * dt_s) as f32, w, h];
        plan_tracking(
            &self.rig,
            config,
            self.pose.full_input_px(),
            predicted,
            last.range_m,
            last.sigma_range_m,
        )
    }

    /// The common tail of every pass: skew correction of the right view,
    /// association of the identified views, refinement.
    ///
    /// `network_scale` is the pass's network scale over the full frame's
    /// (1 for a full-frame or band pass): keypoints found at a smaller
    /// scale lie on a coarser grid, so refinement searches wider.
    fn fuse_identified(
        &self,
        template: &Template,
        images: (&Mat, &Mat),
        (left_identity, right_identity): (ViewIdentity, ViewIdentity),
        (skew_ns, velocity_px_per_s): (i64, Option<(f64, f64)>),
        network_scale: f64,
        timings: &mut StageTimings,
    ) -> Measured {
        let start = sf_shared::monotonic_now();
        let mut fusion = fusion_for(template, &self.fusion);
        fusion.refine = fusion.refine.at_network_scale(network_scale);
        let corrected = if fusion.skew_correction {
            correct_right_view(
                &right_identity.people,
                skew_ns,
                velocity_px_per_s,
                fusion.max_skew_ms,
            )
        } else {
            // The paper's method: the two images taken as simultaneous.
            Ok((
                right_identity.people.clone(),
                SkewCorrection {
                    skew_ms: skew_ns as f64 * 1e-6,
                    shift_u_px: 0.0,
                    shift_v_px: 0.0,
                },
            ))
        };
        let association = corrected.and_then(|(right_people, correction)| {
            let association = fuse_views(
                &self.rig,
                &fusion,
                &left_identity,
                &right_people,
                &right_identity,
                self.rectification.as_ref(),
            )?;
            Ok(self.refined(
                association,
                images,
                &left_identity.people,
                &right_identity.people,
                (correction.shift_u_px, correction.shift_v_px),
                &fusion,
            ))
        });
        timings.fusion_ms += ms_since(start);
        Measured {
            left: left_identity,
            right: right_identity,
            association,
        }
    }

    /// Re-measures each associated pair with the right keypoints refined
    /// by patch matching (raw images; then the skew shift and
    /// rectification as before). A pair whose refined fusion fails keeps
    /// its first measurement.
    fn refined(
        &self,
        mut association: Association,
        images: (&Mat, &Mat),
        left_people: &[Person],
        right_people: &[Person],
        skew_shift_px: (f64, f64),
        fusion: &FusionConfig,
    ) -> Association {
        if !fusion.refine.enabled || fusion.method != FusionMethod::Keypoints {
            return association;
        }
        for target in &mut association.targets {
            let (Some(left), Some(right)) = (
                left_people.get(target.left_index),
                right_people.get(target.right_index),
            ) else {
                continue;
            };
            let (right, refined) = refine_right(
                images.0,
                images.1,
                left,
                right,
                &fusion.keypoints,
                &fusion.refine,
            );
            if refined == 0 {
                continue;
            }
            let right = shifted(&right, skew_shift_px.0, skew_shift_px.1);
            let (left, right) = match &self.rectification {
                Some(r) => (
                    r.rectify_people(View::Left, std::slice::from_ref(left)),
                    r.rectify_people(View::Right, &[right]),
                ),
                None => (vec![left.clone()], vec![right]),
            };
            if let Ok(measurement) = fuse_pair(&self.rig, fusion, &left[0], &right[0]) {
                target.measurement = measurement;
            }
        }
        association
    }

    /// Takes the robot's template from its last frame: the person with
    /// `person_index`, else the largest, most central one. The template is
    /// stamped `now_unix_ns` (the caller's clock: the request's time live,
    /// the recorded time in a replay).
    pub fn enrol(
        &mut self,
        robot: &mut RobotState,
        person_index: Option<u32>,
        now_unix_ns: u64,
    ) -> EnrolReply {
        let Some((sequence, image)) = robot.last_left.take() else {
            let mut reply = enrol_refusal(robot);
            reply.error = Some("no frame received from this robot yet".into());
            return reply;
        };
        let reply = self.enrol_from(robot, sequence, &image, person_index, now_unix_ns);
        robot.last_left = Some((sequence, image));
        reply
    }

    /// Takes the robot's template from the frame `run_id`/`frame_sequence`
    /// its people were published for (held in [`RobotState::shown`]), so
    /// the index means the person a console showed for that frame. A frame
    /// no longer held is refused and counted (`enrol_frame_not_held`).
    pub fn enrol_in_frame(
        &mut self,
        robot: &mut RobotState,
        run_id: u64,
        frame_sequence: u64,
        person_index: Option<u32>,
        now_unix_ns: u64,
    ) -> EnrolReply {
        let Some(shown) = robot.shown.get(run_id, frame_sequence).cloned() else {
            robot.count("enrol_frame_not_held");
            let mut reply = enrol_refusal(robot);
            reply.frame_sequence = Some(frame_sequence);
            reply.error = Some(format!(
                "frame {frame_sequence} of run {run_id:016x} is no longer held \
                 (the server keeps the last {} frames it published people for): \
                 pick the person on a newer frame",
                super::people::SHOWN_FRAMES
            ));
            return reply;
        };
        self.enrol_from_shown(robot, &shown, person_index, now_unix_ns)
    }

    /// Takes the robot's template from the newest frame its people were
    /// published for, else its last frame (`EnrollTarget`).
    pub fn enrol_latest_shown(
        &mut self,
        robot: &mut RobotState,
        person_index: Option<u32>,
        now_unix_ns: u64,
    ) -> EnrolReply {
        match robot.shown.latest().cloned() {
            Some(shown) => self.enrol_from_shown(robot, &shown, person_index, now_unix_ns),
            None => self.enrol(robot, person_index, now_unix_ns),
        }
    }

    fn enrol_from_shown(
        &mut self,
        robot: &mut RobotState,
        shown: &super::people::ShownFrame,
        person_index: Option<u32>,
        now_unix_ns: u64,
    ) -> EnrolReply {
        match decode_jpeg(&shown.left_jpeg, View::Left, shown.sequence) {
            Ok(image) => self.enrol_from(robot, shown.sequence, &image, person_index, now_unix_ns),
            Err(err) => {
                let mut reply = enrol_refusal(robot);
                reply.frame_sequence = Some(shown.sequence);
                reply.error = Some(err.to_string());
                reply
            }
        }
    }

    /// Enrols the person `person_index` (else the largest, most central
    /// one) of `image`, the left view of frame `sequence`.
    fn enrol_from(
        &mut self,
        robot: &mut RobotState,
        sequence: u64,
        image: &Mat,
        person_index: Option<u32>,
        now_unix_ns: u64,
    ) -> EnrolReply {
        let mut reply = enrol_refusal(robot);
        reply.frame_sequence = Some(sequence);
        let people = match self.pose.detect(image) {
            Ok(detection) => detection.people,
            Err(err) => {
                reply.error = Some(format!("pose detection failed: {err}"));
                return reply;
            }
        };
        let choice = match person_index {
            Some(i) => PersonChoice::Index(i as usize),
            None => PersonChoice::LargestCentral,
        };
        let origin = format!("robot {} left camera, frame {sequence}", robot.robot_id);
        let enrolment = match ident::enroll(
            image,
            &people,
            &PartIndices::coco18(),
            choice,
            &self.ident,
            &origin,
            now_unix_ns,
        ) {
            Ok(enrolment) => enrolment,
            Err(err) => {
                reply.error = Some(err.to_string());
                return reply;
            }
        };
        reply.person_index = Some(enrolment.person_index);
        reply.bbox = people.get(enrolment.person_index).and_then(Person::bbox);
        if let Some(path) = robot.template_path.clone() {
            if let Some(dir) = path.parent() {
                // A failure shows in `save` below.
                let _ = std::fs::create_dir_all(dir);
            }
            match enrolment.template.save(&path) {
                Ok(()) => reply.saved_to = Some(path.display().to_string()),
                Err(err) => {
                    // The template still serves this run; say it was not kept.
                    reply.error = Some(format!("enrolled, but not saved: {err}"));
                }
            }
        }
        robot.set_template(enrolment.template);
        robot.count("enrolments");
        reply.ok = true;
        reply
    }
}

/// A refusal for `robot`, to fill in.
fn enrol_refusal(robot: &RobotState) -> EnrolReply {
    EnrolReply {
        ok: false,
        robot: robot.robot_id.clone(),
        frame_sequence: None,
        person_index: None,
        bbox: None,
        saved_to: None,
        error: None,
    }
}

fn estimate_message(
    robot: &mut RobotState,
    frame: &StereoFrame,
    track: &crate::track::TrackEstimate,
    timings: StageTimings,
) -> TargetEstimate {
    let estimate = TargetEstimate {
        robot_id: robot.robot_id.clone(),
        run_id: frame.run_id,
        frame_sequence: frame.sequence,
        capture_ns: frame.capture_ns(),
        state: track.state,
        range_m: track.range_m,
        bearing_rad: track.bearing_rad,
        sigma_range_m: track.sigma_range_m,
        sigma_bearing_rad: track.sigma_bearing_rad,
        similarity: track.similarity,
        ambiguous: track.ambiguous,
        range_method: match track.state {
            TrackState::Tracking => track.method,
            _ => RangeMethod::Predicted,
        },
        timings,
    };
    robot.last_estimate = Some(estimate.clone());
    estimate
}

/// What the tracker sees of one frame: every associated target, or nothing
/// (the refusal counted) when the views could not be associated.
pub fn observations_of(
    association: &Result<Association, FusionError>,
    robot: &mut RobotState,
) -> FrameObservations {
    match association {
        Ok(association) => FrameObservations {
            candidates: association
                .targets
                .iter()
                .map(|t| Observation {
                    range_m: t.measurement.range_m,
                    bearing_rad: t.measurement.bearing_rad,
                    sigma_range_m: t.measurement.sigma_range_m,
                    sigma_bearing_rad: t.measurement.sigma_bearing_rad,
                    similarity: t.similarity,
                    method: t.measurement.method.wire(),
                })
                .collect(),
            ambiguous: association.ambiguous,
        },
        Err(err) => {
            robot.count(refusal_counter(err));
            FrameObservations::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_and_truncated_jpegs_are_typed_errors_not_panics() {
        for bytes in [
            &b""[..],
            &b"not a jpeg"[..],
            &[0xFF, 0xD8, 0xFF, 0xE0, 0, 16][..],
        ] {
            let err = decode_jpeg(bytes, View::Right, 7).unwrap_err();
            assert!(
                matches!(
                    err,
                    FrameError::BadJpeg {
                        view: View::Right,
                        sequence: 7,
                        ..
                    }
                ),
                "{err}"
            );
            assert_eq!(err.counter(), "frames_bad_jpeg");
        }
    }

    #[test]
    fn a_real_jpeg_decodes_to_bgr() {
        let image = Mat::new_rows_cols_with_default(
            48,
            64,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(120.0),
        )
        .expect("mat");
        let jpeg = crate::preview::encode_jpeg(&image, 90).expect("encode");
        let back = decode_jpeg(&jpeg, View::Left, 1).expect("decode");
        assert_eq!((back.cols(), back.rows(), back.channels()), (64, 48, 3));
    }

    fn estimate(state: TrackState, ambiguous: bool, sigma_range_m: f64) -> TargetEstimate {
        TargetEstimate {
            robot_id: "r".into(),
            run_id: 1,
            frame_sequence: 1,
            capture_ns: 1,
            state,
            range_m: 2.0,
            bearing_rad: 0.0,
            sigma_range_m,
            sigma_bearing_rad: 0.01,
            similarity: 0.9,
            ambiguous,
            range_method: RangeMethod::Keypoints,
            timings: StageTimings::default(),
        }
    }

    #[test]
    fn tracking_crops_run_only_on_a_certain_unambiguous_track_between_looks() {
        let strategy = PairStrategy::default();
        let tracked = estimate(TrackState::Tracking, false, 0.05);
        assert_eq!(choose_look(&strategy, Some(&tracked), 0), Ok(()));
        assert_eq!(
            choose_look(&strategy, Some(&tracked), strategy.full_look_every - 2),
            Ok(())
        );
        // The fixed interval: one look in `full_look_every` pairs.
        assert_eq!(
            choose_look(&strategy, Some(&tracked), strategy.full_look_every - 1),
            Err(FullLook::Interval)
        );
        assert_eq!(choose_look(&strategy, None, 0), Err(FullLook::NoTrack));
        for state in [
            TrackState::Searching,
            TrackState::Coasting,
            TrackState::Lost,
            TrackState::NoTemplate,
        ] {
            assert_eq!(
                choose_look(&strategy, Some(&estimate(state, false, 0.05)), 0),
                Err(FullLook::NoTrack),
                "{state:?}"
            );
        }
        assert_eq!(
            choose_look(
                &strategy,
                Some(&estimate(TrackState::Tracking, true, 0.05)),
                0
            ),
            Err(FullLook::Ambiguous)
        );
        for sigma in [0.5, f64::NAN] {
            assert_eq!(
                choose_look(
                    &strategy,
                    Some(&estimate(TrackState::Tracking, false, sigma)),
                    0
                ),
                Err(FullLook::Uncertain)
            );
        }
        assert_eq!(
            choose_look(&PairStrategy::full_frame(), Some(&tracked), 0),
            Err(FullLook::Off)
        );
        let mut names: Vec<&str> = [
            FullLook::Off,
            FullLook::NoTrack,
            FullLook::Ambiguous,
            FullLook::Uncertain,
            FullLook::Interval,
            FullLook::NoCrop,
        ]
        .into_iter()
        .map(FullLook::counter)
        .collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), 6);
    }

    #[test]
    fn a_pair_decodes_on_two_threads_and_a_bad_half_is_named() {
        let image = Mat::new_rows_cols_with_default(
            48,
            64,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(90.0),
        )
        .expect("mat");
        let jpeg = crate::preview::encode_jpeg(&image, 90).expect("encode");
        let (l, r) = decode_pair(&jpeg, &jpeg, 3).expect("pair");
        assert_eq!((l.cols(), r.rows()), (64, 48));
        let err = decode_pair(&jpeg, b"junk", 3).unwrap_err();
        assert!(
            matches!(
                err,
                FrameError::BadJpeg {
                    view: View::Right,
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn every_refusal_has_its_own_counter() {
        let refusals = [
            FusionError::NotIdentified {
                view: View::Left,
                best_similarity: 0.0,
                min_similarity: 0.5,
            },
            FusionError::NotIdentified {
                view: View::Right,
                best_similarity: 0.0,
                min_similarity: 0.5,
            },
            FusionError::TooFewKeypoints {
                usable: 0,
                needed: 2,
            },
            FusionError::RowsInconsistent {
                row_offset_px: 9.0,
                rejected: 3,
                matched: 4,
                tolerance_px: 6.0,
            },
            FusionError::NonPositiveDisparity { disparity_px: -1.0 },
            FusionError::OutOfRange {
                range_m: 12.0,
                min_range_m: 0.5,
                max_range_m: 10.0,
            },
            FusionError::SkewTooLarge {
                skew_ms: 150.0,
                max_skew_ms: 100.0,
            },
        ];
        let mut names: Vec<&str> = refusals.iter().map(refusal_counter).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), refusals.len());
    }
}
