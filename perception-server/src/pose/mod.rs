//! Multi-person pose estimation, OpenPose style.
//!
//! A network ([`infer`], ONNX Runtime) turns an image into part heatmaps and
//! part-affinity fields (PAFs); a decoder ([`decode`]) turns those maps into
//! people with keypoints. The two halves meet at [`PoseMaps`] (one image's
//! network output) and [`Person`] (one decoded person).
//!
//! Coordinate convention at the seam: the decoder returns keypoints in
//! *network-input pixels* (the resized image the network saw), continuous,
//! with pixel `i` covering `[i, i+1)`. The inference side maps them back to
//! original-image pixels, undoing the resize exactly.

pub mod agreement;
pub mod decode;
pub mod infer;
pub mod layout;
pub mod model;
pub mod pipeline;

/// Memory order of one image's network output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TensorLayout {
    /// Channel last: index `((y * width) + x) * channels + c` (tf-pose via tf2onnx).
    Nhwc,
    /// Channel first: index `(c * height + y) * width + x` (Caffe/CMU exports).
    Nchw,
}

/// One image's network output: heatmaps first, then PAF channels.
#[derive(Debug, Clone, Copy)]
pub struct PoseMaps<'a> {
    /// The output tensor of one batch element.
    pub data: &'a [f32],
    /// Output grid height (network input height / stride).
    pub height: usize,
    /// Output grid width.
    pub width: usize,
    /// Channels: heatmaps (parts + background) followed by PAF components.
    pub channels: usize,
    /// Memory order of `data`.
    pub layout: TensorLayout,
    /// Network input size this grid came from (width, height), pixels.
    pub input_size: (usize, usize),
}

/// One keypoint.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Keypoint {
    /// Column, pixels (see the module's coordinate convention).
    pub x: f32,
    /// Row, pixels.
    pub y: f32,
    /// Heatmap confidence at the peak.
    pub score: f32,
}

/// One detected person.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Person {
    /// One entry per part of the body layout (COCO-18: 18), `None` when not found.
    pub keypoints: Vec<Option<Keypoint>>,
    /// The decoder's person score: the sum of its part and connection scores
    /// divided by its part count (tf-pose's `get_score`).
    pub score: f32,
}

impl Person {
    /// Number of keypoints found.
    pub fn keypoint_count(&self) -> usize {
        self.keypoints.iter().flatten().count()
    }

    /// Axis-aligned bounding box of the found keypoints: `[x, y, w, h]`.
    pub fn bbox(&self) -> Option<[f32; 4]> {
        let mut found = self.keypoints.iter().flatten();
        let first = found.next()?;
        let (mut x0, mut y0, mut x1, mut y1) = (first.x, first.y, first.x, first.y);
        for k in found {
            x0 = x0.min(k.x);
            y0 = y0.min(k.y);
            x1 = x1.max(k.x);
            y1 = y1.max(k.y);
        }
        Some([x0, y0, x1 - x0, y1 - y0])
    }
}
