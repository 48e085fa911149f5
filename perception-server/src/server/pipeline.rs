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

use crate::calib::Rectification;
use crate::fastpath::{self, CropDetector, FastOutcome};
use crate::fusion::refine::refine_right;
use crate::fusion::skew::{correct_right_view, shifted, ImageMotion, SkewStats};
use crate::fusion::{
    associate, fuse_pair, Association, Candidate, FusionConfig, FusionError, FusionMethod, View,
};
use crate::ident::{self, Decision, Descriptor, IdentConfig, PartIndices, PersonChoice, Template};
use crate::pose::pipeline::{PoseError, PosePipeline};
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
    /// How the fast path ran the right view of the last frame (`None` when
    /// the fast path is off or the frame was not measured).
    pub last_fast_outcome: Option<FastOutcome>,
    /// The last estimate published.
    pub last_estimate: Option<TargetEstimate>,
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
            last_fast_outcome: None,
            last_estimate: None,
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

/// The heavy, shared part: the network, the rig, the settings.
#[derive(Debug)]
pub struct Perception {
    /// The pose pipeline.
    pub pose: PosePipeline,
    /// The rig fusion measures with (the rectified one with a calibration).
    pub rig: PinholeRig,
    /// Keypoint rectification, with a calibration.
    pub rectification: Option<Rectification>,
    /// Fusion settings (thresholds come from each template).
    pub fusion: FusionConfig,
    /// Identification settings for enrolment.
    pub ident: IdentConfig,
    /// The fast path (`[server] fast_path`): the right view runs on a crop
    /// around the epipolar band of the left target, the full view when the
    /// target is not found on the left (docs/performance.md).
    pub fast_path: Option<CropDetector>,
}

impl Perception {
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
        let start = Instant::now();
        // The headers' claims first: nothing is allocated for a size other
        // than the rig's (docs/transport.md).
        super::jpeg_guard::check_view(left_jpeg, View::Left, frame.sequence, &self.rig)?;
        super::jpeg_guard::check_view(right_jpeg, View::Right, frame.sequence, &self.rig)?;
        let left = decode_jpeg(left_jpeg, View::Left, frame.sequence)?;
        let right = decode_jpeg(right_jpeg, View::Right, frame.sequence)?;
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

        robot.last_fast_outcome = None;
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
        let measured = match self.fast_path.take() {
            Some(mut crops) => {
                let result = fastpath::measure_fast(
                    self,
                    &mut crops,
                    template,
                    (&left, &right),
                    (skew_ns, velocity),
                    &mut timings,
                );
                self.fast_path = Some(crops);
                let (measured, outcome) = result?;
                robot.last_fast_outcome = Some(outcome);
                measured
            }
            None => self.measure(template, &left, &right, skew_ns, velocity, &mut timings)?,
        };
        let (left_identity, association) = (measured.left, measured.association);

        let start = Instant::now();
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
        timings.preprocess_ms = left_detection.timing.preprocess_ms as f32;
        timings.inference_ms = left_detection.timing.inference_ms as f32;
        timings.pose_decode_ms = left_detection.timing.decode_ms as f32;

        let start = Instant::now();
        let left_identity = identify_view(template, left, left_detection.people);
        let right_identity = identify_view(template, right, right_detection.people);
        timings.identify_ms = ms_since(start);

        let start = Instant::now();
        let fusion = fusion_for(template, &self.fusion);
        let association = correct_right_view(
            &right_identity.people,
            skew_ns,
            velocity_px_per_s,
            fusion.max_skew_ms,
        )
        .and_then(|(right_people, correction)| {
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
                (left, right),
                &left_identity.people,
                &right_identity.people,
                (correction.shift_u_px, correction.shift_v_px),
                &fusion,
            ))
        });
        timings.fusion_ms = ms_since(start);
        Ok(Measured {
            left: left_identity,
            right: right_identity,
            association,
        })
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
    /// `person_index`, else the largest, most central one.
    pub fn enrol(&mut self, robot: &mut RobotState, person_index: Option<u32>) -> EnrolReply {
        let mut reply = EnrolReply {
            ok: false,
            robot: robot.robot_id.clone(),
            frame_sequence: None,
            person_index: None,
            bbox: None,
            saved_to: None,
            error: None,
        };
        let Some((sequence, image)) = robot.last_left.as_ref() else {
            reply.error = Some("no frame received from this robot yet".into());
            return reply;
        };
        reply.frame_sequence = Some(*sequence);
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
        let jpeg = crate::fusion::composite::encode_jpeg(&image, 90).expect("encode");
        let back = decode_jpeg(&jpeg, View::Left, 1).expect("decode");
        assert_eq!((back.cols(), back.rows(), back.channels()), (64, 48, 3));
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
