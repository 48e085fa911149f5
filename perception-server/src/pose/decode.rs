//! Multi-person PAF decoding: network heatmaps and part-affinity fields in,
//! people with keypoints out. Pure logic, no I/O.
//!
//! # Use (for the inference side)
//! - [`Decoder::new`]`(`[`DecodeParams`]`)` once, then
//!   [`Decoder::decode`]`(&maps, &layout)` per image: it reuses its buffers,
//!   so steady-state decoding does not allocate except for the returned
//!   people. [`decode`] is the one-shot form.
//! - Keypoints are in network-input pixels (see [`super`]): an upsampled-grid
//!   pixel `p` is reported at its centre, `(p + 0.5) * input_w / (grid_w * r)`.
//!   [`Person::score`] is tf-pose's: the sum of part and connection scores
//!   divided by the part count.
//! - [`DecodeParams`] holds every constant. [`DecodePreset`] names the three
//!   presets: `tf-pose` (the default, tf-pose's pafprocess with the two latent
//!   bugs fixed), `tf-pose-strict` (bug-compatible, for golden tests) and
//!   `cmu` (sub-pixel peaks, adaptive PAF sample count, CMU C++ thresholds).
//!
//! # Pipeline (tf-pose `estimator.py` + `pafprocess.cpp`, fact sheet §1.5, §3.1)
//! 1. Heatmaps are upsampled `r`x (`tf.image.resize_area` with an integer
//!    factor is pixel replication), smoothed by tf-pose's separable 25-tap
//!    Gaussian with zero padding, and a pixel is a peak when its smoothed
//!    value equals the 3x3 maximum and exceeds the threshold. The peak score is
//!    the unsmoothed value. Why this is fast and still the same pipeline:
//!    replication followed by a convolution is a polyphase convolution on the
//!    small grid (7 taps instead of 25 per direction for r = 4), and because
//!    the kernel is positive with sum <= 1, the smoothed value can only exceed
//!    the threshold within the kernel radius of a grid cell that exceeds it,
//!    so each channel is smoothed only inside the box around its hot cells.
//!    Neither the upsampled heatmaps nor the upsampled PAFs are materialised:
//!    a replicated pixel is read from its grid cell.
//! 2. Every peak pair of each limb is scored by the PAF line integral
//!    (10 samples; > 6 above 0.05; mean plus distance prior > 0) and matched
//!    greedily per limb by descending score.
//! 3. Connections are assembled into people in limb order, merging disjoint
//!    partial people; people with fewer than 4 parts or a mean score below
//!    0.3 are dropped.
//!
//! The arithmetic of steps 2 and 3 follows pafprocess operation by
//! operation (f32 where it uses float, f64 where C++ promotes), so the same
//! peaks give bit-identical scores. Smoothing sums in a different order than
//! TensorFlow's depthwise convolution (about 1e-7 relative), which only
//! matters for a peak that ties a neighbour or the threshold to that
//! precision.

use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate};

use super::layout::{BodyLayout, MAX_PARTS};
use super::{Keypoint, Person, PoseMaps, TensorLayout};

/// Why a decode was refused.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// `data` does not hold `height * width * channels` values.
    #[error("pose maps hold {len} values but {height}x{width}x{channels} needs {expected}")]
    ShapeMismatch {
        /// Values present.
        len: usize,
        /// Grid height.
        height: usize,
        /// Grid width.
        width: usize,
        /// Channels.
        channels: usize,
        /// Values needed.
        expected: usize,
    },
    /// The network's channel count does not fit the body layout.
    #[error("body layout `{layout}` needs {needed} channels, the network output has {channels}")]
    ChannelMismatch {
        /// Layout name.
        layout: String,
        /// Channels the layout needs.
        needed: usize,
        /// Channels present.
        channels: usize,
    },
    /// The network input size is zero.
    #[error("network input size {width}x{height} is empty")]
    EmptyInput {
        /// Input width, pixels.
        width: usize,
        /// Input height, pixels.
        height: usize,
    },
    /// The body layout is inconsistent.
    #[error("invalid body layout: {0}")]
    Layout(ConfigError),
    /// The decode parameters are out of range.
    #[error("invalid decode parameters: {0}")]
    Params(ConfigError),
}

/// The named parameter sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DecodePreset {
    /// tf-pose's pipeline and constants with its two latent bugs fixed.
    TfPose,
    /// tf-pose bit-compatible, bugs included (golden tests).
    TfPoseStrict,
    /// CMU OpenPose C++ style: strict NMS, 7x7 sub-pixel peaks, adaptive
    /// PAF sample count, >95 % of samples above threshold, mean of those,
    /// no distance prior, at least 3 parts and a mean score of 0.4.
    Cmu,
}

impl DecodePreset {
    /// The parameters of this preset.
    pub fn params(self) -> DecodeParams {
        match self {
            DecodePreset::TfPose => DecodeParams::default(),
            DecodePreset::TfPoseStrict => DecodeParams {
                tf_pose_quirks: true,
                ..DecodeParams::default()
            },
            DecodePreset::Cmu => DecodeParams {
                nms_strict: true,
                refine_radius: 3,
                paf_adaptive_samples: true,
                paf_min_above_fraction: 0.95,
                paf_mean_above_only: true,
                paf_distance_prior: false,
                min_parts: 3,
                min_mean_score: 0.4,
                ..DecodeParams::default()
            },
        }
    }
}

/// Every constant of the decoder. Defaults: tf-pose (`pafprocess.h`,
/// `estimator.py`) with the two latent bugs fixed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecodeParams {
    /// Integer upsampling factor of the grid before peak finding (tf-pose: 4).
    pub upsample_factor: usize,
    /// Gaussian smoothing taps per direction, odd; 1 disables smoothing (tf-pose: 25).
    pub smooth_taps: usize,
    /// Kernel half-extent in standard deviations, tf-pose `gauss_kernel(nsig)` (3).
    pub smooth_nsig: f64,
    /// A peak's smoothed value must exceed this (tf-pose `THRESH_HEAT` 0.05).
    pub peak_threshold: f32,
    /// Peak must be strictly above all 8 neighbours (CMU) instead of equal to
    /// the 3x3 maximum (tf-pose's max-pool NMS).
    pub nms_strict: bool,
    /// Most peaks kept per part, the highest smoothed values; bounds the
    /// pairwise limb scoring on degenerate maps (CMU: 127; tf-pose: none).
    pub max_peaks_per_part: usize,
    /// Sub-pixel refinement: weighted centroid of positive smoothed values in
    /// a `(2r+1)^2` window; 0 = integer peaks (tf-pose), 3 = CMU's 7x7.
    pub refine_radius: usize,
    /// PAF samples per limb when not adaptive (tf-pose `STEP_PAF` 10).
    pub paf_samples: usize,
    /// CMU sample count `clamp(round(sqrt(5 * max(|dx|, |dy|))), min, max)`
    /// with dx, dy in network-input pixels.
    pub paf_adaptive_samples: bool,
    /// Lower clamp of the adaptive sample count (CMU 5).
    pub paf_adaptive_min_samples: usize,
    /// Upper clamp of the adaptive sample count (CMU 25).
    pub paf_adaptive_max_samples: usize,
    /// A sample counts as "above" when its PAF projection exceeds this (0.05).
    pub paf_sample_threshold: f32,
    /// More than this fraction of the samples must be above (tf-pose: > 6 of
    /// 10, i.e. 0.6; CMU 0.95).
    pub paf_min_above_fraction: f64,
    /// Limb score is the mean of the above-threshold samples (CMU) instead of
    /// the mean of all samples (tf-pose).
    pub paf_mean_above_only: bool,
    /// Add tf-pose's prior `min(0, 0.5 * H / |ab| - 1)` (H: upsampled height).
    pub paf_distance_prior: bool,
    /// Fewest parts a person may have (tf-pose `THRESH_PART_CNT` 4).
    pub min_parts: usize,
    /// Lowest mean score (total / part count) a person may have (tf-pose 0.3).
    pub min_mean_score: f32,
    /// Reproduce tf-pose's two latent bugs: the disjointness test ignores peak
    /// id 0 (`> 0` instead of `>= 0`), and a connection matching three or more
    /// partial people is dropped. Off by default; on for golden tests.
    pub tf_pose_quirks: bool,
}

impl Default for DecodeParams {
    fn default() -> Self {
        Self {
            upsample_factor: 4,
            smooth_taps: 25,
            smooth_nsig: 3.0,
            peak_threshold: 0.05,
            nms_strict: false,
            max_peaks_per_part: 127,
            refine_radius: 0,
            paf_samples: 10,
            paf_adaptive_samples: false,
            paf_adaptive_min_samples: 5,
            paf_adaptive_max_samples: 25,
            paf_sample_threshold: 0.05,
            paf_min_above_fraction: 0.6,
            paf_mean_above_only: false,
            paf_distance_prior: true,
            min_parts: 4,
            min_mean_score: 0.3,
            tf_pose_quirks: false,
        }
    }
}

impl Validate for DecodeParams {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "upsample_factor", self.upsample_factor, 1, 16)?;
        check_range(prefix, "smooth_taps", self.smooth_taps, 1, 61)?;
        if self.smooth_taps.is_multiple_of(2) {
            return Err(ConfigError::OutOfRange {
                key: key_path(prefix, "smooth_taps"),
                value: self.smooth_taps.to_string(),
                allowed: "expected an odd number".to_string(),
            });
        }
        check_range(prefix, "smooth_nsig", self.smooth_nsig, 0.5, 4.0)?;
        // Positive: the sparse smoothing relies on a threshold above zero.
        check_range(prefix, "peak_threshold", self.peak_threshold, 1e-6, 100.0)?;
        check_range(
            prefix,
            "max_peaks_per_part",
            self.max_peaks_per_part,
            1,
            4096,
        )?;
        check_range(prefix, "refine_radius", self.refine_radius, 0, 8)?;
        check_range(prefix, "paf_samples", self.paf_samples, 1, 100)?;
        check_range(
            prefix,
            "paf_adaptive_min_samples",
            self.paf_adaptive_min_samples,
            1,
            100,
        )?;
        check_range(
            prefix,
            "paf_adaptive_max_samples",
            self.paf_adaptive_max_samples,
            self.paf_adaptive_min_samples,
            100,
        )?;
        check_range(
            prefix,
            "paf_sample_threshold",
            self.paf_sample_threshold,
            -1.0,
            1.0,
        )?;
        check_range(
            prefix,
            "paf_min_above_fraction",
            self.paf_min_above_fraction,
            0.0,
            0.999,
        )?;
        check_range(prefix, "min_parts", self.min_parts, 1, MAX_PARTS)?;
        check_range(prefix, "min_mean_score", self.min_mean_score, -10.0, 10.0)?;
        Ok(())
    }
}

/// A heatmap peak in the upsampled grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Part index in the layout.
    pub part: usize,
    /// Column in the upsampled grid.
    pub ux: usize,
    /// Row in the upsampled grid.
    pub uy: usize,
    /// Position used for limbs and output, upsampled-grid pixels: `ux`, `uy`
    /// or the refined centroid (pixel index units, centre at `+ 0.5`).
    pub x: f32,
    /// See `x`.
    pub y: f32,
    /// Unsmoothed heatmap value at the peak (the keypoint score).
    pub score: f32,
    /// Smoothed value at the peak (what NMS and the threshold saw).
    pub smoothed: f32,
}

#[derive(Debug, Clone, Copy)]
struct Candidate {
    a: usize,
    b: usize,
    score: f32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Connection {
    /// Global peak ids (index into the peak list).
    cid_a: i32,
    cid_b: i32,
    score: f32,
}

/// A partial person during assembly: pafprocess's subset row.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Subset {
    part: [i32; MAX_PARTS],
    score: f32,
    count: i32,
}

/// One output phase of the polyphase (replicate-then-convolve) kernel.
#[derive(Debug, Clone)]
struct Phase {
    /// Grid offset of the first tap relative to `u / r`.
    first: isize,
    /// Weights of grid cells `u / r + first + t`.
    weights: Vec<f32>,
}

/// The decoder: parameters, precomputed kernels and a reusable workspace.
#[derive(Debug, Clone)]
pub struct Decoder {
    params: DecodeParams,
    phases: Vec<Phase>,
    /// Grid cells the polyphase kernel reaches on either side.
    reach: usize,
    plane: Vec<f32>,
    rows: Vec<f32>,
    smooth: Vec<f32>,
    peaks: Vec<Peak>,
    /// `peaks[part_start[p]..part_start[p + 1]]` are part `p`'s peaks.
    part_start: Vec<usize>,
    candidates: Vec<Candidate>,
    connections: Vec<Connection>,
    /// `connections[pair_start[k]..pair_start[k + 1]]` belong to pair `k`.
    pair_start: Vec<usize>,
    used_a: Vec<bool>,
    used_b: Vec<bool>,
    subsets: Vec<Subset>,
}

/// Decodes one image's maps with a temporary [`Decoder`].
pub fn decode(
    maps: &PoseMaps<'_>,
    layout: &BodyLayout,
    params: &DecodeParams,
) -> Result<Vec<Person>, DecodeError> {
    Decoder::new(params.clone())?.decode(maps, layout)
}

/// tf-pose's `Smoother.gauss_kernel` reduced to its exact 1-D factor:
/// `sqrt(outer(k1, k1))` is `outer(sqrt(k1), sqrt(k1))`, normalised to sum 1.
pub fn gauss_kernel_1d(taps: usize, nsig: f64) -> Vec<f32> {
    let interval = (2.0 * nsig + 1.0) / taps as f64;
    let lo = -nsig - interval / 2.0;
    let hi = nsig + interval / 2.0;
    // numpy linspace: lo + i * step, last point exactly hi.
    let step = (hi - lo) / taps as f64;
    let xs: Vec<f64> = (0..=taps)
        .map(|i| if i == taps { hi } else { lo + i as f64 * step })
        .collect();
    let roots: Vec<f64> = xs
        .windows(2)
        .map(|w| (normal_cdf(w[1]) - normal_cdf(w[0])).sqrt())
        .collect();
    let sum: f64 = roots.iter().sum();
    roots.iter().map(|r| (r / sum) as f32).collect()
}

fn normal_cdf(x: f64) -> f64 {
    0.5 * (1.0 + erf(x / std::f64::consts::SQRT_2))
}

/// Maclaurin series of erf; |x| <= 3 here (nsig <= 4), where 60 terms give
/// about 1e-13 absolute accuracy.
fn erf(x: f64) -> f64 {
    let x2 = x * x;
    let mut term = x; // (-1)^n x^(2n+1) / n!
    let mut sum = x;
    for n in 1..80 {
        term *= -x2 / n as f64;
        sum += term / (2 * n + 1) as f64;
    }
    sum * 2.0 / std::f64::consts::PI.sqrt()
}

/// Polyphase weights of "replicate r times, then convolve with `kernel`".
fn polyphase(kernel: &[f32], r: usize) -> Vec<Phase> {
    let half = (kernel.len() / 2) as isize;
    let r_i = r as isize;
    (0..r_i)
        .map(|k| {
            // Upsampled source u - j lies in grid cell u / r + floor((k - j) / r).
            let first = (k - half).div_euclid(r_i);
            let last = (k + half).div_euclid(r_i);
            let mut weights = vec![0.0f32; (last - first + 1) as usize];
            for (tap, &w) in kernel.iter().enumerate() {
                let j = tap as isize - half;
                let cell = (k - j).div_euclid(r_i);
                weights[(cell - first) as usize] += w;
            }
            Phase { first, weights }
        })
        .collect()
}

/// Reads channel `c` of cell `(y, x)`.
#[inline]
fn at(maps: &PoseMaps<'_>, c: usize, y: usize, x: usize) -> f32 {
    let i = match maps.layout {
        TensorLayout::Nhwc => (y * maps.width + x) * maps.channels + c,
        TensorLayout::Nchw => (c * maps.height + y) * maps.width + x,
    };
    maps.data[i]
}

impl Decoder {
    /// A decoder with validated parameters.
    pub fn new(params: DecodeParams) -> Result<Self, DecodeError> {
        params.validate("decode").map_err(DecodeError::Params)?;
        let kernel = if params.smooth_taps == 1 {
            vec![1.0]
        } else {
            gauss_kernel_1d(params.smooth_taps, params.smooth_nsig)
        };
        let phases = polyphase(&kernel, params.upsample_factor);
        let reach = phases
            .iter()
            .map(|p| {
                (-p.first)
                    .max(p.first + p.weights.len() as isize - 1)
                    .max(0) as usize
            })
            .max()
            .unwrap_or(0);
        Ok(Self {
            params,
            phases,
            reach,
            plane: Vec::new(),
            rows: Vec::new(),
            smooth: Vec::new(),
            peaks: Vec::new(),
            part_start: Vec::new(),
            candidates: Vec::new(),
            connections: Vec::new(),
            pair_start: Vec::new(),
            used_a: Vec::new(),
            used_b: Vec::new(),
            subsets: Vec::new(),
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &DecodeParams {
        &self.params
    }

    /// Decodes one image: [`Self::find_peaks`] then [`Self::connect`].
    pub fn decode(
        &mut self,
        maps: &PoseMaps<'_>,
        layout: &BodyLayout,
    ) -> Result<Vec<Person>, DecodeError> {
        self.find_peaks(maps, layout)?;
        self.connect(maps, layout)
    }

    /// The peaks of the last [`Self::find_peaks`], in part order, each part
    /// in raster order; a peak's index is its pafprocess id.
    pub fn peaks(&self) -> &[Peak] {
        &self.peaks
    }

    fn check(maps: &PoseMaps<'_>, layout: &BodyLayout) -> Result<(), DecodeError> {
        layout.validate("layout").map_err(DecodeError::Layout)?;
        let expected = maps
            .height
            .checked_mul(maps.width)
            .and_then(|n| n.checked_mul(maps.channels));
        if expected != Some(maps.data.len()) {
            return Err(DecodeError::ShapeMismatch {
                len: maps.data.len(),
                height: maps.height,
                width: maps.width,
                channels: maps.channels,
                expected: expected.unwrap_or(usize::MAX),
            });
        }
        if maps.channels != layout.channel_count() {
            return Err(DecodeError::ChannelMismatch {
                layout: layout.name.clone(),
                needed: layout.channel_count(),
                channels: maps.channels,
            });
        }
        if maps.input_size.0 == 0 || maps.input_size.1 == 0 {
            return Err(DecodeError::EmptyInput {
                width: maps.input_size.0,
                height: maps.input_size.1,
            });
        }
        Ok(())
    }

    /// Stage 1: upsampling, smoothing and NMS of every part heatmap; fills
    /// [`Self::peaks`].
    pub fn find_peaks(
        &mut self,
        maps: &PoseMaps<'_>,
        layout: &BodyLayout,
    ) -> Result<(), DecodeError> {
        Self::check(maps, layout)?;
        self.peaks.clear();
        self.part_start.clear();
        for part in 0..layout.part_count() {
            self.part_start.push(self.peaks.len());
            self.find_part_peaks(maps, part);
        }
        self.part_start.push(self.peaks.len());
        Ok(())
    }

    fn find_part_peaks(&mut self, maps: &PoseMaps<'_>, part: usize) {
        let (h, w) = (maps.height, maps.width);
        if h == 0 || w == 0 {
            return;
        }
        let r = self.params.upsample_factor;
        let (hu, wu) = (h * r, w * r);
        let thresh = self.params.peak_threshold;
        // Slack for the smoothing's rounding: a cell below this cannot make a
        // smoothed value above the threshold.
        let hot_thresh = thresh - thresh * 1e-5;
        let pad = self.reach;
        let wp = w + 2 * pad;

        // Copy the channel into a zero-padded plane and find its hot box.
        self.plane.clear();
        self.plane.resize(h * wp, 0.0);
        let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
        for y in 0..h {
            let row = &mut self.plane[y * wp + pad..y * wp + pad + w];
            for (x, v) in row.iter_mut().enumerate() {
                *v = at(maps, part, y, x);
                if *v > hot_thresh {
                    x0 = x0.min(x);
                    x1 = x1.max(x);
                    y0 = y0.min(y);
                    y1 = y1.max(y);
                }
            }
        }
        if x0 == usize::MAX {
            return;
        }
        // Upsampled box where a smoothed value can pass the threshold, plus
        // the refinement window around such a pixel.
        let margin = self.reach * r + self.params.refine_radius;
        let ux0 = (x0 * r).saturating_sub(margin);
        let ux1 = ((x1 + 1) * r + margin).min(wu);
        let uy0 = (y0 * r).saturating_sub(margin);
        let uy1 = ((y1 + 1) * r + margin).min(hu);
        let bw = ux1 - ux0;
        let bh = uy1 - uy0;

        // Horizontal pass on the grid rows the vertical pass reads.
        let reach = self.reach as isize;
        let gy0 = ((uy0 / r) as isize - reach).max(0) as usize;
        let gy1 = ((((uy1 - 1) / r) as isize + reach) as usize).min(h - 1);
        self.rows.clear();
        self.rows.resize((gy1 - gy0 + 1) * bw, 0.0);
        for gy in gy0..=gy1 {
            let src = &self.plane[gy * wp..(gy + 1) * wp];
            let dst = &mut self.rows[(gy - gy0) * bw..(gy - gy0 + 1) * bw];
            for (i, out) in dst.iter_mut().enumerate() {
                let ux = ux0 + i;
                let phase = &self.phases[ux % r];
                let start = ((ux / r + pad) as isize + phase.first) as usize;
                let taps = &src[start..start + phase.weights.len()];
                *out = taps
                    .iter()
                    .zip(&phase.weights)
                    .fold(0.0, |acc, (v, k)| acc + v * k);
            }
        }

        // Vertical pass into the smoothed box.
        self.smooth.clear();
        self.smooth.resize(bh * bw, 0.0);
        for uy in uy0..uy1 {
            let phase = &self.phases[uy % r];
            let out = &mut self.smooth[(uy - uy0) * bw..(uy - uy0 + 1) * bw];
            for (t, &k) in phase.weights.iter().enumerate() {
                let gy = (uy / r) as isize + phase.first + t as isize;
                if gy < gy0 as isize || gy > gy1 as isize {
                    continue; // zero padding (rows outside the grid)
                }
                let src = &self.rows[(gy as usize - gy0) * bw..(gy as usize - gy0 + 1) * bw];
                for (o, v) in out.iter_mut().zip(src) {
                    *o += k * v;
                }
            }
        }

        // NMS. Pixels outside the box are <= threshold, so never beat a
        // candidate; outside the image there is nothing (SAME max-pool).
        let start = self.peaks.len();
        let strict = self.params.nms_strict;
        for by in 0..bh {
            for bx in 0..bw {
                let v = self.smooth[by * bw + bx];
                if v <= thresh || v.is_nan() {
                    continue;
                }
                let mut is_peak = true;
                'nb: for ny in by.saturating_sub(1)..=(by + 1).min(bh - 1) {
                    for nx in bx.saturating_sub(1)..=(bx + 1).min(bw - 1) {
                        if ny == by && nx == bx {
                            continue;
                        }
                        let n = self.smooth[ny * bw + nx];
                        if n > v || (strict && n == v) {
                            is_peak = false;
                            break 'nb;
                        }
                    }
                }
                if is_peak {
                    let (ux, uy) = (ux0 + bx, uy0 + by);
                    let (x, y) = self.refine(bx, by, bw, bh);
                    self.peaks.push(Peak {
                        part,
                        ux,
                        uy,
                        x: x + ux0 as f32,
                        y: y + uy0 as f32,
                        score: self.plane[(uy / r) * wp + pad + ux / r],
                        smoothed: v,
                    });
                }
            }
        }
        let cap = self.params.max_peaks_per_part;
        let found = &mut self.peaks[start..];
        if found.len() > cap {
            // Keep the strongest, then restore raster order (ids follow it).
            found.sort_unstable_by(|p, q| {
                q.smoothed
                    .total_cmp(&p.smoothed)
                    .then((p.uy, p.ux).cmp(&(q.uy, q.ux)))
            });
            found[..cap].sort_unstable_by_key(|p| (p.uy, p.ux));
            self.peaks.truncate(start + cap);
        }
    }

    /// Peak position within the box: the pixel, or the CMU weighted centroid
    /// of the positive smoothed values around it.
    fn refine(&self, bx: usize, by: usize, bw: usize, bh: usize) -> (f32, f32) {
        let rad = self.params.refine_radius;
        if rad == 0 {
            return (bx as f32, by as f32);
        }
        let (mut sx, mut sy, mut sw) = (0.0f32, 0.0f32, 0.0f32);
        for ny in by.saturating_sub(rad)..=(by + rad).min(bh - 1) {
            for nx in bx.saturating_sub(rad)..=(bx + rad).min(bw - 1) {
                let v = self.smooth[ny * bw + nx];
                if v > 0.0 {
                    sx += nx as f32 * v;
                    sy += ny as f32 * v;
                    sw += v;
                }
            }
        }
        if sw > 0.0 {
            (sx / sw, sy / sw)
        } else {
            (bx as f32, by as f32)
        }
    }

    /// Stage 2: limb scoring, greedy matching, assembly and the final
    /// filter, on the peaks of the last [`Self::find_peaks`] with `maps`.
    pub fn connect(
        &mut self,
        maps: &PoseMaps<'_>,
        layout: &BodyLayout,
    ) -> Result<Vec<Person>, DecodeError> {
        Self::check(maps, layout)?;
        if self.part_start.len() != layout.part_count() + 1 {
            // No peaks for this layout yet: nothing to connect.
            return Ok(Vec::new());
        }
        self.connections.clear();
        self.pair_start.clear();
        for pair_index in 0..layout.pairs.len() {
            self.pair_start.push(self.connections.len());
            self.score_pair(maps, layout, pair_index);
        }
        self.pair_start.push(self.connections.len());
        let peak_scores = |id: i32| self.peaks[id as usize].score;
        assemble(
            layout,
            &self.connections,
            &self.pair_start,
            &peak_scores,
            self.params.tf_pose_quirks,
            &mut self.subsets,
        );
        // pafprocess deletes `count < 4 || score / count < 0.3`; written as a
        // keep-condition so a NaN score is dropped too.
        let (min_parts, min_score) = (self.params.min_parts as i32, self.params.min_mean_score);
        self.subsets
            .retain(|s| s.count >= min_parts && s.score / s.count as f32 >= min_score);
        Ok(self.people(maps, layout))
    }

    /// Scores every peak pair of one limb and appends the greedy matches.
    fn score_pair(&mut self, maps: &PoseMaps<'_>, layout: &BodyLayout, pair_index: usize) {
        let pair = layout.pairs[pair_index];
        let (a0, a1) = (self.part_start[pair.a], self.part_start[pair.a + 1]);
        let (b0, b1) = (self.part_start[pair.b], self.part_start[pair.b + 1]);
        if a0 == a1 || b0 == b1 {
            return;
        }
        let p = &self.params;
        let r = p.upsample_factor;
        let (hu, wu) = (maps.height * r, maps.width * r);
        let ch_x = layout.paf_offset + pair.paf_x;
        let ch_y = layout.paf_offset + pair.paf_y;
        let net_per_up =
            (maps.input_size.0 as f32 / wu as f32).max(maps.input_size.1 as f32 / hu as f32);
        self.candidates.clear();
        for ia in a0..a1 {
            let pa = self.peaks[ia];
            for ib in b0..b1 {
                let pb = self.peaks[ib];
                // pafprocess: float vector, float norm, float steps.
                let dx = pb.x - pa.x;
                let dy = pb.y - pa.y;
                let norm = (dx * dx + dy * dy).sqrt();
                if norm < 1e-12 {
                    continue;
                }
                let (vx, vy) = (dx / norm, dy / norm);
                let n = if p.paf_adaptive_samples {
                    let longest = dx.abs().max(dy.abs()) * net_per_up;
                    ((5.0 * longest).sqrt().round() as usize)
                        .clamp(p.paf_adaptive_min_samples, p.paf_adaptive_max_samples)
                } else {
                    p.paf_samples
                };
                let step_x = dx / n as f32;
                let step_y = dy / n as f32;
                let (mut sum, mut sum_above, mut above) = (0.0f32, 0.0f32, 0usize);
                for i in 0..n {
                    // roundpaf: (int)(v + 0.5) with v float, 0.5 double.
                    let sx = ((pa.x + i as f32 * step_x) as f64 + 0.5) as i64;
                    let sy = ((pa.y + i as f32 * step_y) as f64 + 0.5) as i64;
                    let sx = sx.clamp(0, wu as i64 - 1) as usize / r;
                    let sy = sy.clamp(0, hu as i64 - 1) as usize / r;
                    let s = vx * at(maps, ch_x, sy, sx) + vy * at(maps, ch_y, sy, sx);
                    sum += s;
                    if s > p.paf_sample_threshold {
                        above += 1;
                        sum_above += s;
                    }
                }
                let mean = if p.paf_mean_above_only {
                    if above == 0 {
                        continue;
                    }
                    sum_above / above as f32
                } else {
                    sum / n as f32
                };
                let score = if p.paf_distance_prior {
                    let prior = (0.5 * hu as f64 / norm as f64 - 1.0).min(0.0);
                    (mean as f64 + prior) as f32
                } else {
                    mean
                };
                let enough = above as f64 > p.paf_min_above_fraction * n as f64 + 1e-9;
                if enough && score > 0.0 {
                    self.candidates.push(Candidate {
                        a: ia - a0,
                        b: ib - b0,
                        score,
                    });
                }
            }
        }
        // Descending score; ties keep generation order (a stable sort).
        self.candidates.sort_unstable_by(|c, d| {
            d.score
                .total_cmp(&c.score)
                .then((c.a, c.b).cmp(&(d.a, d.b)))
        });
        self.used_a.clear();
        self.used_a.resize(a1 - a0, false);
        self.used_b.clear();
        self.used_b.resize(b1 - b0, false);
        for c in &self.candidates {
            if self.used_a[c.a] || self.used_b[c.b] {
                continue;
            }
            self.used_a[c.a] = true;
            self.used_b[c.b] = true;
            self.connections.push(Connection {
                cid_a: (a0 + c.a) as i32,
                cid_b: (b0 + c.b) as i32,
                score: c.score,
            });
        }
    }

    /// The surviving subsets as people, keypoints in network-input pixels.
    fn people(&self, maps: &PoseMaps<'_>, layout: &BodyLayout) -> Vec<Person> {
        let r = self.params.upsample_factor;
        let sx = maps.input_size.0 as f32 / (maps.width * r) as f32;
        let sy = maps.input_size.1 as f32 / (maps.height * r) as f32;
        let parts = layout.part_count();
        self.subsets
            .iter()
            .map(|s| Person {
                keypoints: s.part[..parts]
                    .iter()
                    .map(|&id| {
                        // Quirk mode can fabricate ids past the end (tf-pose
                        // reads out of bounds there); they count as missing.
                        let peak = usize::try_from(id).ok().and_then(|i| self.peaks.get(i))?;
                        Some(Keypoint {
                            x: (peak.x + 0.5) * sx,
                            y: (peak.y + 0.5) * sy,
                            score: peak.score,
                        })
                    })
                    .collect(),
                score: s.score / s.count as f32,
            })
            .collect()
    }
}

/// pafprocess's "generate subset" and "delete some rows", fed with the
/// greedy connections of each pair in layout order.
fn assemble(
    layout: &BodyLayout,
    connections: &[Connection],
    pair_start: &[usize],
    peak_score: &dyn Fn(i32) -> f32,
    quirks: bool,
    subsets: &mut Vec<Subset>,
) {
    subsets.clear();
    let parts = layout.part_count();
    for (k, pair) in layout.pairs.iter().enumerate() {
        let (a, b) = (pair.a, pair.b);
        for conn in &connections[pair_start[k]..pair_start[k + 1]] {
            let mut found = 0;
            let (mut i1, mut i2) = (0, 0);
            for (i, s) in subsets.iter().enumerate() {
                if s.part[a] == conn.cid_a || s.part[b] == conn.cid_b {
                    if found == 0 {
                        i1 = i;
                    } else if found == 1 {
                        i2 = i;
                    }
                    found += 1;
                }
            }
            // tf-pose drops a connection that touches three partial people;
            // the fix treats it like two (the first two found).
            if found >= 3 && !quirks {
                found = 2;
            }
            match found {
                1 => {
                    let s = &mut subsets[i1];
                    if s.part[b] != conn.cid_b {
                        s.part[b] = conn.cid_b;
                        s.count += 1;
                        s.score += peak_score(conn.cid_b) + conn.score;
                    }
                }
                2 => {
                    let (s1, s2) = (subsets[i1], subsets[i2]);
                    // tf-pose tests `> 0`, which misses peak id 0.
                    let present = |id: i32| if quirks { id > 0 } else { id >= 0 };
                    let overlap = (0..parts).any(|p| present(s1.part[p]) && present(s2.part[p]));
                    let s = &mut subsets[i1];
                    if !overlap {
                        for p in 0..parts {
                            s.part[p] += s2.part[p] + 1;
                        }
                        s.count += s2.count;
                        s.score += s2.score;
                        s.score += conn.score;
                        subsets.remove(i2);
                    } else {
                        s.part[b] = conn.cid_b;
                        s.count += 1;
                        s.score += peak_score(conn.cid_b) + conn.score;
                    }
                }
                0 if layout.may_start_person(k) => {
                    let mut part = [-1; MAX_PARTS];
                    part[a] = conn.cid_a;
                    part[b] = conn.cid_b;
                    subsets.push(Subset {
                        part,
                        score: peak_score(conn.cid_a) + peak_score(conn.cid_b) + conn.score,
                        count: 2,
                    });
                }
                _ => {}
            }
        }
    }
}

#[cfg(test)]
#[path = "decode_tests.rs"]
mod tests;
