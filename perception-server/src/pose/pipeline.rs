//! The whole pose pipeline: image(s) in, people in image pixels out.
//!
//! [`PosePipeline`] joins [`PoseNet`](super::infer::PoseNet) (preprocessing
//! and the network) with the PAF [`Decoder`](super::decode::Decoder) and maps
//! keypoints back to original-image pixels. A stereo pair goes through the
//! network as one batch of two ([`PosePipeline::detect_pair`]). Stage times
//! are measured for the benchmark and the `detect` command.

use opencv::core::Mat;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};
use sf_shared::config::{key_path, ConfigError, Validate};

use super::decode::{DecodeError, DecodeParams, Decoder};
use super::infer::{InferError, PoseNet, RuntimeConfig};
use super::layout::BodyLayout;
use super::model::ModelConfig;
use super::Person;

/// The `[pose]` section of the perception server's config.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseConfig {
    /// Which network and how to feed it.
    pub model: ModelConfig,
    /// ONNX Runtime library, execution provider, threads.
    pub runtime: RuntimeConfig,
    /// Decoder constants.
    pub decode: DecodeParams,
}

impl Validate for PoseConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        self.model.validate(&key_path(prefix, "model"))?;
        self.runtime.validate(&key_path(prefix, "runtime"))?;
        self.decode.validate(&key_path(prefix, "decode"))
    }
}

/// A pipeline failure.
#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    /// Loading or running the network.
    #[error(transparent)]
    Infer(#[from] InferError),
    /// Decoding its output.
    #[error("decoding the network output failed: {0}")]
    Decode(#[from] DecodeError),
}

/// Wall time of each stage, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageTiming {
    /// Resize and tensor packing.
    pub preprocess_ms: f64,
    /// Network run, including copying its output.
    pub inference_ms: f64,
    /// PAF decoding and mapping back to image pixels.
    pub decode_ms: f64,
    /// All of it.
    pub total_ms: f64,
}

/// People found in one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// People, keypoints in image pixels (pixel `i` covers `[i, i+1)`).
    pub people: Vec<Person>,
    /// Stage times of the call that produced this (shared by both images of a pair).
    pub timing: StageTiming,
}

/// Network plus decoder, with their buffers.
#[derive(Debug)]
pub struct PosePipeline {
    net: PoseNet,
    decoder: Decoder,
}

impl PosePipeline {
    /// Loads the model and checks the configuration.
    pub fn new(config: &PoseConfig) -> Result<Self, PoseError> {
        let net = PoseNet::new(&config.model, &config.runtime)?;
        let decoder = Decoder::new(config.decode.clone())?;
        Ok(Self { net, decoder })
    }

    /// The body layout keypoints come in.
    pub fn layout(&self) -> &BodyLayout {
        &self.net.description().layout
    }

    /// The network half.
    pub fn net(&self) -> &PoseNet {
        &self.net
    }

    /// Sets the network input size of the next calls (see
    /// [`PoseNet::set_input_size`]).
    pub fn set_input_size(&mut self, input_px: (u32, u32)) -> Result<(), PoseError> {
        Ok(self.net.set_input_size(input_px)?)
    }

    /// People in one 8-bit BGR image.
    pub fn detect(&mut self, image: &Mat) -> Result<Detection, PoseError> {
        let mut detections = self.detect_batch(&[image])?;
        detections
            .pop()
            .ok_or(PoseError::Infer(InferError::BadImage {
                index: 0,
                reason: "the network returned no output".into(),
            }))
    }

    /// People in both images of a stereo pair, run as one batch of two.
    pub fn detect_pair(
        &mut self,
        left: &Mat,
        right: &Mat,
    ) -> Result<(Detection, Detection), PoseError> {
        let mut detections = self.detect_batch(&[left, right])?.into_iter();
        match (detections.next(), detections.next()) {
            (Some(l), Some(r)) => Ok((l, r)),
            _ => Err(PoseError::Infer(InferError::BadImage {
                index: 1,
                reason: "the network returned fewer than two outputs".into(),
            })),
        }
    }

    /// People in each of `images`, run through the network as one batch.
    pub fn detect_batch(&mut self, images: &[&Mat]) -> Result<Vec<Detection>, PoseError> {
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let start = sf_shared::monotonic_now();
        let infer = self.net.run(images)?;
        let decode_start = sf_shared::monotonic_now();
        let layout = &self.net.description().layout;
        let mut detections = Vec::with_capacity(images.len());
        for (index, image) in images.iter().enumerate() {
            let Some(maps) = self.net.maps(index) else {
                break;
            };
            let mut people = self.decoder.decode(&maps, layout)?;
            self.net.to_image_pixels(index, &mut people);
            detections.push(Detection {
                width: image.cols() as usize,
                height: image.rows() as usize,
                people,
                timing: StageTiming::default(),
            });
        }
        let end = sf_shared::monotonic_now();
        let timing = StageTiming {
            preprocess_ms: infer.preprocess_ms,
            inference_ms: infer.inference_ms,
            decode_ms: (end - decode_start).as_secs_f64() * 1e3,
            total_ms: (end - start).as_secs_f64() * 1e3,
        };
        for detection in &mut detections {
            detection.timing = timing;
        }
        Ok(detections)
    }
}
