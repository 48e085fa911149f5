//! Colour descriptors of a person's clothes, with OpenCV.
//!
//! For each body region (torso; optionally the thighs): take the pixels
//! inside the region's polygons, optionally normalise their colour (grey
//! world), convert to HSV (`cvtColor`; OpenCV hue is 0..180), keep only the
//! pixels whose hue means something (saturation at least `min_saturation`,
//! value within `min_value..=max_value`) and count them into a histogram
//! (`calcHist`): hue alone (the paper), hue weighted by saturation, or hue x
//! saturation. Histograms are stored L1-normalised (they sum to 1), so every
//! `compareHist` method sees the same scale. A region with too few coloured
//! pixels has no colour information: an error, never a histogram of noise.

use opencv::core::{self, Mat, Point, Rect, Scalar, Vector, CV_8UC1, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::{DescriptorKind, IdentConfig, Method, Normalisation};
use super::region::{body_regions, PartIndices, Proportions, Region};
use super::IdentError;
use crate::pose::Person;

/// Saturation levels the saturation-weighted hue histogram integrates over.
const WEIGHTING_SAT_LEVELS: i32 = 16;
/// Grey-world gains are clamped to this factor either way: a near-empty
/// channel (a saturated single-colour scene) must not be amplified wildly.
const MAX_GREY_WORLD_GAIN: f64 = 4.0;

/// The settings a descriptor was made with; two descriptors are comparable
/// only when these are equal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DescriptorSpec {
    /// Histogram kind.
    pub kind: DescriptorKind,
    /// Hue bins.
    pub hue_bins: u32,
    /// Saturation bins (hue-saturation only; 1 otherwise).
    pub sat_bins: u32,
    /// Hue blur passes.
    pub hue_smoothing_passes: u32,
    /// Colour normalisation before HSV.
    pub normalisation: Normalisation,
    /// Saturation mask, 0..255.
    pub min_saturation: u8,
    /// Lower value mask, 0..255.
    pub min_value: u8,
    /// Upper value mask, 0..255.
    pub max_value: u8,
}

impl DescriptorSpec {
    /// The settings `config` describes people with.
    pub fn of(config: &IdentConfig) -> Self {
        Self {
            kind: config.descriptor,
            hue_bins: config.hue_bins,
            sat_bins: match config.descriptor {
                DescriptorKind::HueSat => config.sat_bins,
                DescriptorKind::Hue | DescriptorKind::SatWeightedHue => 1,
            },
            hue_smoothing_passes: config.hue_smoothing_passes,
            normalisation: config.normalisation,
            min_saturation: config.min_saturation,
            min_value: config.min_value,
            max_value: config.max_value,
        }
    }

    /// Values in one histogram.
    pub fn len(&self) -> usize {
        self.hue_bins as usize * self.sat_bins as usize
    }

    /// Never true for a validated config (kept for the `len` convention).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A person's clothes colour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Descriptor {
    /// How it was made.
    pub spec: DescriptorSpec,
    /// Torso histogram, L1-normalised, hue-major (`hue * sat_bins + sat`).
    pub upper: Vec<f32>,
    /// Thigh histogram, when the legs were described and had colour.
    pub lower: Option<Vec<f32>>,
    /// Share of the torso's pixels that passed the masks.
    pub upper_coloured_fraction: f32,
    /// Torso area, pixels.
    pub upper_region_px: u32,
    /// Some region edge was extrapolated from missing keypoints.
    pub region_estimated: bool,
}

/// Maps one `compareHist` result to a similarity: larger is more alike and
/// identical histograms score 1.
pub fn compare(a: &[f32], b: &[f32], method: Method) -> Result<f64, IdentError> {
    if a.len() != b.len() || a.is_empty() {
        return Err(IdentError::OpenCv {
            context: "comparing histograms",
            message: format!("histogram lengths differ ({} vs {})", a.len(), b.len()),
        });
    }
    let a = Mat::from_slice(a).map_err(cv("wrapping a histogram"))?;
    let b = Mat::from_slice(b).map_err(cv("wrapping a histogram"))?;
    let (code, to_similarity): (i32, fn(f64) -> f64) = match method {
        Method::Bhattacharyya => (imgproc::HISTCMP_BHATTACHARYYA, |d| 1.0 - d),
        Method::Correlation => (imgproc::HISTCMP_CORREL, |r| r),
        Method::Intersection => (imgproc::HISTCMP_INTERSECT, |s| s),
    };
    let raw = imgproc::compare_hist(&a, &b, code).map_err(cv("comparing histograms"))?;
    Ok(to_similarity(raw))
}

/// Similarity of two descriptors made with the same spec: the torso's, or,
/// when both have the legs, `(1 - lower_weight) * torso + lower_weight * legs`.
pub fn descriptor_similarity(
    reference: &Descriptor,
    candidate: &Descriptor,
    method: Method,
    lower_weight: f32,
) -> Result<f64, IdentError> {
    if reference.spec != candidate.spec {
        return Err(IdentError::Incompatible {
            template: reference.spec,
            descriptor: candidate.spec,
        });
    }
    let upper = compare(&reference.upper, &candidate.upper, method)?;
    match (&reference.lower, &candidate.lower) {
        (Some(a), Some(b)) => {
            let lower = compare(a, b, method)?;
            let w = f64::from(lower_weight);
            Ok((1.0 - w) * upper + w * lower)
        }
        _ => Ok(upper),
    }
}

fn cv(context: &'static str) -> impl Fn(opencv::Error) -> IdentError {
    move |err| IdentError::OpenCv {
        context,
        message: err.message,
    }
}

/// One frame prepared for describing its people: the image and, for
/// whole-image grey world, its channel gains (computed once per frame).
#[derive(Debug)]
pub struct FrameColour<'a> {
    image: &'a Mat,
    config: &'a IdentConfig,
    image_gains: Option<[f64; 3]>,
    /// The whole image after per-channel equalisation, for `EqualiseImage`.
    equalised: Option<Mat>,
}

impl<'a> FrameColour<'a> {
    /// Checks the image is 8-bit BGR and computes the frame statistics.
    pub fn new(image_bgr: &'a Mat, config: &'a IdentConfig) -> Result<Self, IdentError> {
        if image_bgr.typ() != CV_8UC3 || image_bgr.empty() {
            return Err(IdentError::NotBgr {
                cv_type: image_bgr.typ(),
            });
        }
        let image_gains = match config.normalisation {
            Normalisation::GreyWorldImage
            | Normalisation::ExposureImage
            | Normalisation::ChannelMeanImage => {
                let means =
                    core::mean(image_bgr, &core::no_array()).map_err(cv("averaging the image"))?;
                let means = [means[0], means[1], means[2]];
                Some(match config.normalisation {
                    Normalisation::GreyWorldImage => grey_world_gains(means),
                    Normalisation::ExposureImage => exposure_gains(means),
                    _ => channel_mean_gains(means),
                })
            }
            Normalisation::None
            | Normalisation::GreyWorldRegion
            | Normalisation::EqualiseImage
            | Normalisation::ChannelMeanSurround
            | Normalisation::EqualiseSurround => None,
        };
        let equalised = match config.normalisation {
            Normalisation::EqualiseImage => Some(equalise_channels(image_bgr)?),
            _ => None,
        };
        Ok(Self {
            image: image_bgr,
            config,
            image_gains,
            equalised,
        })
    }

    /// Describes one person (keypoints in this image's pixels).
    pub fn describe(&self, person: &Person, parts: &PartIndices) -> Result<Descriptor, IdentError> {
        let config = self.config;
        let proportions = Proportions {
            torso_per_shoulder_width: config.torso_per_shoulder_width,
            thigh_per_shoulder_width: config.thigh_per_shoulder_width,
        };
        let regions = body_regions(
            person,
            parts,
            &proportions,
            self.image.cols() as f32,
            self.image.rows() as f32,
        );
        let upper_region = regions.upper.ok_or(IdentError::NoRegion)?;
        let upper = self.region_histogram(&upper_region)?;
        let mut region_estimated = upper_region.estimated;
        let lower = match (&regions.lower, config.lower_body) {
            (Some(region), true) => match self.region_histogram(region) {
                Ok(hist) => {
                    region_estimated |= region.estimated;
                    Some(hist.values)
                }
                // Legs without colour (dark trousers): the torso decides alone.
                Err(err) if err.is_per_person() => None,
                Err(err) => return Err(err),
            },
            _ => None,
        };
        Ok(Descriptor {
            spec: DescriptorSpec::of(config),
            upper: upper.values,
            lower,
            upper_coloured_fraction: upper.coloured_fraction,
            upper_region_px: upper.region_px,
            region_estimated,
        })
    }

    fn region_histogram(&self, region: &Region) -> Result<RegionHistogram, IdentError> {
        let config = self.config;
        let (width, height) = (self.image.cols(), self.image.rows());
        let Some(roi) = bounding_rect(region, width, height) else {
            return Err(IdentError::NoRegion);
        };
        let mut mask =
            Mat::new_rows_cols_with_default(roi.height, roi.width, CV_8UC1, Scalar::all(0.0))
                .map_err(cv("allocating the region mask"))?;
        let mut polygons: Vector<Vector<Point>> = Vector::new();
        for polygon in &region.polygons {
            polygons.push(
                polygon
                    .0
                    .iter()
                    .map(|[x, y]| Point::new(x.round() as i32 - roi.x, y.round() as i32 - roi.y))
                    .collect(),
            );
        }
        imgproc::fill_poly(
            &mut mask,
            &polygons,
            Scalar::all(255.0),
            imgproc::LINE_8,
            0,
            Point::new(0, 0),
        )
        .map_err(cv("drawing the region mask"))?;
        let region_px = core::count_non_zero(&mask).map_err(cv("counting region pixels"))?;
        let region_px = u32::try_from(region_px).unwrap_or(0);
        if region_px < config.min_region_px {
            return Err(IdentError::RegionTooSmall {
                pixels: region_px,
                min: config.min_region_px,
            });
        }
        let surround = scaled_rect(roi, config.surround_scale, width, height);
        let crop = match config.normalisation {
            Normalisation::EqualiseSurround => {
                let window = Mat::roi(self.image, surround)
                    .and_then(|m| m.try_clone())
                    .map_err(cv("cropping the surround"))?;
                let equalised = equalise_channels(&window)?;
                let inner = Rect::new(
                    roi.x - surround.x,
                    roi.y - surround.y,
                    roi.width,
                    roi.height,
                );
                Mat::roi(&equalised, inner)
                    .and_then(|m| m.try_clone())
                    .map_err(cv("cropping the region"))?
            }
            _ => {
                let source = self.equalised.as_ref().unwrap_or(self.image);
                Mat::roi(source, roi)
                    .and_then(|m| m.try_clone())
                    .map_err(cv("cropping the region"))?
            }
        };
        let gains = match config.normalisation {
            Normalisation::None
            | Normalisation::EqualiseImage
            | Normalisation::EqualiseSurround => None,
            Normalisation::ChannelMeanSurround => {
                let window = Mat::roi(self.image, surround).map_err(cv("cropping the surround"))?;
                let means =
                    core::mean(&window, &core::no_array()).map_err(cv("averaging the surround"))?;
                Some(channel_mean_gains([means[0], means[1], means[2]]))
            }
            Normalisation::GreyWorldImage
            | Normalisation::ExposureImage
            | Normalisation::ChannelMeanImage => self.image_gains,
            Normalisation::GreyWorldRegion => {
                let means = core::mean(&crop, &mask).map_err(cv("averaging the region"))?;
                Some(grey_world_gains([means[0], means[1], means[2]]))
            }
        };
        let crop = match gains {
            Some(gains) => apply_gains(&crop, gains)?,
            None => crop,
        };
        let mut hsv = Mat::default();
        imgproc::cvt_color_def(&crop, &mut hsv, imgproc::COLOR_BGR2HSV)
            .map_err(cv("converting to HSV"))?;
        let mut in_band = Mat::default();
        core::in_range(
            &hsv,
            &Scalar::new(
                0.0,
                f64::from(config.min_saturation),
                f64::from(config.min_value),
                0.0,
            ),
            &Scalar::new(180.0, 255.0, f64::from(config.max_value), 0.0),
            &mut in_band,
        )
        .map_err(cv("masking uncoloured pixels"))?;
        let mut coloured = Mat::default();
        core::bitwise_and(&in_band, &mask, &mut coloured, &core::no_array())
            .map_err(cv("masking uncoloured pixels"))?;
        let coloured_px =
            core::count_non_zero(&coloured).map_err(cv("counting coloured pixels"))?;
        let coloured_fraction = coloured_px as f32 / region_px as f32;
        if coloured_px == 0 || coloured_fraction < config.min_colour_fraction {
            return Err(IdentError::NoColourInformation {
                coloured_percent: 100.0 * coloured_fraction,
                min_percent: 100.0 * config.min_colour_fraction,
            });
        }
        let values = hsv_histogram(&hsv, &coloured, config)?;
        Ok(RegionHistogram {
            values,
            region_px,
            coloured_fraction,
        })
    }
}

struct RegionHistogram {
    values: Vec<f32>,
    region_px: u32,
    coloured_fraction: f32,
}

/// Integer pixel rectangle around a region, inside the image.
fn bounding_rect(region: &Region, width: i32, height: i32) -> Option<Rect> {
    let points = region.polygons.iter().flat_map(|p| p.0.iter());
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for [x, y] in points {
        x0 = x0.min(*x);
        y0 = y0.min(*y);
        x1 = x1.max(*x);
        y1 = y1.max(*y);
    }
    let x0 = (x0.floor() as i32).clamp(0, width);
    let y0 = (y0.floor() as i32).clamp(0, height);
    let x1 = (x1.ceil() as i32 + 1).clamp(0, width);
    let y1 = (y1.ceil() as i32 + 1).clamp(0, height);
    (x1 > x0 && y1 > y0).then(|| Rect::new(x0, y0, x1 - x0, y1 - y0))
}

/// `rect` scaled by `scale` about its centre; moved inside the image at an
/// edge, clipped where it is larger than the image.
fn scaled_rect(rect: Rect, scale: f32, width: i32, height: i32) -> Rect {
    let w = (rect.width as f32 * scale).round() as i32;
    let h = (rect.height as f32 * scale).round() as i32;
    let x0 = (rect.x + rect.width / 2 - w / 2).clamp(0, (width - w).max(0));
    let y0 = (rect.y + rect.height / 2 - h / 2).clamp(0, (height - h).max(0));
    let x1 = (x0 + w).clamp(0, width);
    let y1 = (y0 + h).clamp(0, height);
    // Always contains `rect` (which is inside the image).
    let x0 = x0.min(rect.x);
    let y0 = y0.min(rect.y);
    let x1 = x1.max(rect.x + rect.width);
    let y1 = y1.max(rect.y + rect.height);
    Rect::new(x0, y0, x1 - x0, y1 - y0)
}

/// Channel gains that make the B, G, R means equal to their average.
pub fn grey_world_gains(means_bgr: [f64; 3]) -> [f64; 3] {
    let grey = (means_bgr[0] + means_bgr[1] + means_bgr[2]) / 3.0;
    means_bgr.map(|m| {
        if m > 0.5 && grey > 0.5 {
            (grey / m).clamp(1.0 / MAX_GREY_WORLD_GAIN, MAX_GREY_WORLD_GAIN)
        } else {
            1.0
        }
    })
}

/// Mean brightness the exposure normalisations scale to.
const MID_GREY: f64 = 128.0;
/// Exposure gains are clamped to this factor either way.
const MAX_EXPOSURE_GAIN: f64 = 8.0;

/// One gain for all channels that brings the mean brightness to mid-grey.
pub fn exposure_gains(means_bgr: [f64; 3]) -> [f64; 3] {
    let grey = (means_bgr[0] + means_bgr[1] + means_bgr[2]) / 3.0;
    let gain = if grey > 0.5 {
        (MID_GREY / grey).clamp(1.0 / MAX_EXPOSURE_GAIN, MAX_EXPOSURE_GAIN)
    } else {
        1.0
    };
    [gain; 3]
}

/// Per-channel gains that bring each channel's mean to mid-grey.
pub fn channel_mean_gains(means_bgr: [f64; 3]) -> [f64; 3] {
    let exposure = exposure_gains(means_bgr)[0];
    let balance = grey_world_gains(means_bgr);
    balance.map(|b| (b * exposure).clamp(1.0 / MAX_EXPOSURE_GAIN, MAX_EXPOSURE_GAIN))
}

/// Each channel histogram-equalised.
fn equalise_channels(bgr: &Mat) -> Result<Mat, IdentError> {
    let mut channels: Vector<Mat> = Vector::new();
    core::split(bgr, &mut channels).map_err(cv("splitting channels"))?;
    let mut equalised: Vector<Mat> = Vector::new();
    for channel in channels.iter() {
        let mut out = Mat::default();
        imgproc::equalize_hist(&channel, &mut out).map_err(cv("equalising a channel"))?;
        equalised.push(out);
    }
    let mut out = Mat::default();
    core::merge(&equalised, &mut out).map_err(cv("merging channels"))?;
    Ok(out)
}

fn apply_gains(bgr: &Mat, gains: [f64; 3]) -> Result<Mat, IdentError> {
    let mut channels: Vector<Mat> = Vector::new();
    core::split(bgr, &mut channels).map_err(cv("splitting channels"))?;
    let mut scaled: Vector<Mat> = Vector::new();
    for (channel, gain) in channels.iter().zip(gains) {
        let mut out = Mat::default();
        // convert_to saturates to 0..255 for 8-bit output.
        channel
            .convert_to(&mut out, -1, gain, 0.0)
            .map_err(cv("scaling a channel"))?;
        scaled.push(out);
    }
    let mut out = Mat::default();
    core::merge(&scaled, &mut out).map_err(cv("merging channels"))?;
    Ok(out)
}

/// The configured histogram of the masked HSV pixels, L1-normalised.
fn hsv_histogram(hsv: &Mat, mask: &Mat, config: &IdentConfig) -> Result<Vec<f32>, IdentError> {
    let hue_bins = config.hue_bins as i32;
    let min_sat = f32::from(config.min_saturation);
    let mut images: Vector<Mat> = Vector::new();
    images.push(hsv.try_clone().map_err(cv("preparing calcHist"))?);
    let mut hist = Mat::default();
    let values: Vec<f32> = match config.descriptor {
        DescriptorKind::Hue => {
            imgproc::calc_hist(
                &images,
                &Vector::from_slice(&[0]),
                mask,
                &mut hist,
                &Vector::from_slice(&[hue_bins]),
                &Vector::from_slice(&[0.0, 180.0]),
                false,
            )
            .map_err(cv("computing the hue histogram"))?;
            hist.data_typed::<f32>()
                .map_err(cv("reading the histogram"))?
                .to_vec()
        }
        DescriptorKind::HueSat => {
            // Saturation bins span only the unmasked range, for resolution.
            imgproc::calc_hist(
                &images,
                &Vector::from_slice(&[0, 1]),
                mask,
                &mut hist,
                &Vector::from_slice(&[hue_bins, config.sat_bins as i32]),
                &Vector::from_slice(&[0.0, 180.0, min_sat, 256.0]),
                false,
            )
            .map_err(cv("computing the hue-saturation histogram"))?;
            hist.data_typed::<f32>()
                .map_err(cv("reading the histogram"))?
                .to_vec()
        }
        DescriptorKind::SatWeightedHue => {
            // calcHist has no weights: count hue x saturation level, then
            // weight each level by its saturation and sum the levels.
            imgproc::calc_hist(
                &images,
                &Vector::from_slice(&[0, 1]),
                mask,
                &mut hist,
                &Vector::from_slice(&[hue_bins, WEIGHTING_SAT_LEVELS]),
                &Vector::from_slice(&[0.0, 180.0, min_sat, 256.0]),
                false,
            )
            .map_err(cv("computing the saturation-weighted hue histogram"))?;
            let counts = hist
                .data_typed::<f32>()
                .map_err(cv("reading the histogram"))?;
            let level_width = (256.0 - min_sat) / WEIGHTING_SAT_LEVELS as f32;
            counts
                .chunks(WEIGHTING_SAT_LEVELS as usize)
                .map(|levels| {
                    levels
                        .iter()
                        .enumerate()
                        .map(|(level, count)| {
                            count * (min_sat + (level as f32 + 0.5) * level_width) / 255.0
                        })
                        .sum()
                })
                .collect()
        }
    };
    let total: f32 = values.iter().sum();
    if total.is_nan() || total <= 0.0 {
        return Err(IdentError::NoColourInformation {
            coloured_percent: 0.0,
            min_percent: 100.0 * config.min_colour_fraction,
        });
    }
    let sat_bins = values.len() / config.hue_bins.max(1) as usize;
    let values = smooth_hue(values, sat_bins, config.hue_smoothing_passes);
    Ok(values.into_iter().map(|v| v / total).collect())
}

/// Circular `[1, 2, 1] / 4` blur along hue (the major axis of a hue-major
/// histogram with `sat_bins` values per hue bin), `passes` times. Keeps the sum.
pub fn smooth_hue(mut values: Vec<f32>, sat_bins: usize, passes: u32) -> Vec<f32> {
    let sat_bins = sat_bins.max(1);
    let hue_bins = values.len() / sat_bins;
    if hue_bins < 3 {
        return values;
    }
    for _ in 0..passes {
        let previous = values.clone();
        for h in 0..hue_bins {
            let before = (h + hue_bins - 1) % hue_bins;
            let after = (h + 1) % hue_bins;
            for s in 0..sat_bins {
                values[h * sat_bins + s] = 0.25 * previous[before * sat_bins + s]
                    + 0.5 * previous[h * sat_bins + s]
                    + 0.25 * previous[after * sat_bins + s];
            }
        }
    }
    values
}

/// Describes one person with a layout's part indices.
pub fn describe_with_parts(
    image_bgr: &Mat,
    person: &Person,
    parts: &PartIndices,
    config: &IdentConfig,
) -> Result<Descriptor, IdentError> {
    FrameColour::new(image_bgr, config)?.describe(person, parts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::Keypoint;

    /// A 200x200 image: background grey, a torso-sized block of `bgr`.
    fn image_with_shirt(bgr: [f64; 3]) -> Mat {
        let mut image =
            Mat::new_rows_cols_with_default(200, 200, CV_8UC3, Scalar::all(128.0)).expect("image");
        imgproc::rectangle(
            &mut image,
            Rect::new(60, 50, 80, 100),
            Scalar::new(bgr[0], bgr[1], bgr[2], 0.0),
            imgproc::FILLED,
            imgproc::LINE_8,
            0,
        )
        .expect("draw");
        image
    }

    /// Neck, shoulders and hips framing the block drawn above.
    fn person() -> Person {
        let mut keypoints = vec![None; 18];
        for (i, x, y) in [
            (0, 100.0, 30.0),
            (1, 100.0, 55.0),
            (2, 65.0, 55.0),
            (5, 135.0, 55.0),
            (8, 75.0, 140.0),
            (11, 125.0, 140.0),
        ] {
            keypoints[i] = Some(Keypoint { x, y, score: 0.9 });
        }
        Person {
            keypoints,
            score: 1.0,
        }
    }

    fn config(kind: DescriptorKind, normalisation: Normalisation) -> IdentConfig {
        IdentConfig {
            descriptor: kind,
            normalisation,
            lower_body: false,
            ..IdentConfig::paper()
        }
    }

    /// OpenCV hue (0..180) of a pure BGR colour, for the bin checks.
    fn hue_bin(hue: f32, bins: u32) -> usize {
        (hue / 180.0 * bins as f32) as usize
    }

    #[test]
    fn a_red_shirt_fills_the_red_hue_bin() {
        let image = image_with_shirt([0.0, 0.0, 200.0]);
        let config = config(DescriptorKind::Hue, Normalisation::None);
        let d = describe_with_parts(&image, &person(), &PartIndices::coco18(), &config)
            .expect("describe");
        assert_eq!(d.upper.len(), 30);
        assert!((d.upper.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!(d.upper[hue_bin(0.0, 30)] > 0.99, "{:?}", d.upper);
        assert!(d.upper_coloured_fraction > 0.95);
    }

    #[test]
    fn a_grey_shirt_has_no_colour_information() {
        let image = image_with_shirt([90.0, 90.0, 90.0]);
        for kind in [
            DescriptorKind::Hue,
            DescriptorKind::HueSat,
            DescriptorKind::SatWeightedHue,
        ] {
            let err = describe_with_parts(
                &image,
                &person(),
                &PartIndices::coco18(),
                &config(kind, Normalisation::GreyWorldImage),
            )
            .expect_err("grey");
            assert!(
                matches!(err, IdentError::NoColourInformation { .. }),
                "{err}"
            );
            assert!(err.to_string().contains("no colour information"));
        }
    }

    #[test]
    fn similar_colours_score_high_and_different_colours_low_for_every_method() {
        let red = image_with_shirt([0.0, 0.0, 200.0]);
        let blue = image_with_shirt([200.0, 0.0, 0.0]);
        for method in [
            Method::Bhattacharyya,
            Method::Correlation,
            Method::Intersection,
        ] {
            for kind in [
                DescriptorKind::Hue,
                DescriptorKind::HueSat,
                DescriptorKind::SatWeightedHue,
            ] {
                let config = config(kind, Normalisation::None);
                let parts = PartIndices::coco18();
                let a = describe_with_parts(&red, &person(), &parts, &config).expect("red");
                let b = describe_with_parts(&blue, &person(), &parts, &config).expect("blue");
                let same = descriptor_similarity(&a, &a, method, 0.0).expect("same");
                let other = descriptor_similarity(&a, &b, method, 0.0).expect("other");
                assert!((same - 1.0).abs() < 1e-6, "{method:?} {kind:?}: {same}");
                assert!(other < 0.2, "{method:?} {kind:?}: {other}");
            }
        }
    }

    #[test]
    fn grey_world_cancels_a_colour_cast() {
        // A cyan-ish shirt on grey, then the same scene under a warm cast.
        let neutral = image_with_shirt([160.0, 140.0, 40.0]);
        let mut warm = Mat::default();
        apply_gains(&neutral, [0.6, 1.0, 1.5])
            .expect("gains")
            .copy_to(&mut warm)
            .expect("copy");
        let parts = PartIndices::coco18();
        let score = |normalisation| {
            let config = config(DescriptorKind::Hue, normalisation);
            let a = describe_with_parts(&neutral, &person(), &parts, &config).expect("neutral");
            let b = describe_with_parts(&warm, &person(), &parts, &config).expect("warm");
            descriptor_similarity(&a, &b, Method::Bhattacharyya, 0.0).expect("compare")
        };
        let raw = score(Normalisation::None);
        let grey_world = score(Normalisation::GreyWorldImage);
        assert!(grey_world > raw + 0.2, "raw {raw}, grey world {grey_world}");
        assert!(grey_world > 0.8, "{grey_world}");
    }

    #[test]
    fn exposure_normalisation_cancels_a_light_level_change() {
        let bright = image_with_shirt([160.0, 140.0, 40.0]);
        let dark = apply_gains(&bright, [0.3, 0.3, 0.3]).expect("gains");
        let parts = PartIndices::coco18();
        let score = |normalisation| {
            let config = config(DescriptorKind::HueSat, normalisation);
            let a = describe_with_parts(&bright, &person(), &parts, &config).expect("bright");
            let b = describe_with_parts(&dark, &person(), &parts, &config).expect("dark");
            descriptor_similarity(&a, &b, Method::Bhattacharyya, 0.0).expect("compare")
        };
        for normalisation in [
            Normalisation::ExposureImage,
            Normalisation::ChannelMeanImage,
        ] {
            let s = score(normalisation);
            assert!(s > 0.9, "{normalisation:?}: {s}");
        }
        let g = channel_mean_gains([32.0, 64.0, 64.0]);
        assert!(
            (g[0] - 4.0).abs() < 1e-9 && (g[1] - 2.0).abs() < 1e-9,
            "{g:?}"
        );
        assert_eq!(exposure_gains([0.0; 3]), [1.0; 3]);
    }

    #[test]
    fn hue_smoothing_is_circular_and_keeps_the_sum() {
        let mut h = vec![0.0; 6];
        h[0] = 1.0;
        let s = smooth_hue(h.clone(), 1, 1);
        assert_eq!(s, vec![0.5, 0.25, 0.0, 0.0, 0.0, 0.25]);
        // Two saturation bins per hue: each saturation column blurs on its own.
        let mut hs = vec![0.0; 8];
        hs[1] = 1.0;
        let s = smooth_hue(hs, 2, 1);
        assert_eq!(s, vec![0.0, 0.5, 0.0, 0.25, 0.0, 0.0, 0.0, 0.25]);
        assert_eq!(smooth_hue(h.clone(), 1, 0), h);
        let total: f32 = smooth_hue(h, 1, 3).iter().sum();
        assert!((total - 1.0).abs() < 1e-6);
    }

    #[test]
    fn surround_windows_grow_about_the_centre_and_stay_inside() {
        let r = scaled_rect(Rect::new(40, 40, 20, 10), 3.0, 200, 100);
        assert_eq!(r, Rect::new(20, 30, 60, 30));
        // At the edge the window moves inside rather than shrinking.
        let edge = scaled_rect(Rect::new(0, 0, 20, 10), 3.0, 200, 100);
        assert_eq!(edge, Rect::new(0, 0, 60, 30));
        let far_edge = scaled_rect(Rect::new(180, 90, 20, 10), 3.0, 200, 100);
        assert_eq!(far_edge, Rect::new(140, 70, 60, 30));
        // Larger than the image: the whole image.
        let all = scaled_rect(Rect::new(90, 40, 20, 20), 20.0, 200, 100);
        assert_eq!(all, Rect::new(0, 0, 200, 100));
    }

    #[test]
    fn gains_are_clamped_and_neutral_on_grey() {
        assert_eq!(grey_world_gains([100.0, 100.0, 100.0]), [1.0, 1.0, 1.0]);
        let g = grey_world_gains([1.0, 100.0, 200.0]);
        assert_eq!(g[0], MAX_GREY_WORLD_GAIN);
        assert_eq!(grey_world_gains([0.0, 0.0, 0.0]), [1.0, 1.0, 1.0]);
    }

    #[test]
    fn descriptors_of_other_settings_are_not_compared() {
        let image = image_with_shirt([0.0, 0.0, 200.0]);
        let parts = PartIndices::coco18();
        let a = describe_with_parts(
            &image,
            &person(),
            &parts,
            &config(DescriptorKind::Hue, Normalisation::None),
        )
        .expect("hue");
        let b = describe_with_parts(
            &image,
            &person(),
            &parts,
            &config(DescriptorKind::HueSat, Normalisation::None),
        )
        .expect("hue-sat");
        assert!(matches!(
            descriptor_similarity(&a, &b, Method::Bhattacharyya, 0.0),
            Err(IdentError::Incompatible { .. })
        ));
    }

    #[test]
    fn non_bgr_images_are_rejected() {
        let grey = Mat::new_rows_cols_with_default(10, 10, CV_8UC1, Scalar::all(0.0)).expect("mat");
        let err = describe_with_parts(
            &grey,
            &person(),
            &PartIndices::coco18(),
            &IdentConfig::default(),
        )
        .expect_err("grey mat");
        assert!(matches!(err, IdentError::NotBgr { .. }));
    }

    #[test]
    fn a_tiny_torso_is_too_small() {
        let image = image_with_shirt([0.0, 0.0, 200.0]);
        let mut p = person();
        // Shoulders 4 px apart: a region of a few dozen pixels.
        p.keypoints[2] = Some(Keypoint {
            x: 98.0,
            y: 55.0,
            score: 0.9,
        });
        p.keypoints[5] = Some(Keypoint {
            x: 102.0,
            y: 55.0,
            score: 0.9,
        });
        p.keypoints[8] = None;
        p.keypoints[11] = None;
        let err = describe_with_parts(&image, &p, &PartIndices::coco18(), &IdentConfig::default())
            .expect_err("tiny");
        assert!(matches!(err, IdentError::RegionTooSmall { .. }), "{err}");
    }
}
