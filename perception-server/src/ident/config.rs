//! The `[ident]` config section: which colour descriptor, how pixels are
//! masked, how similarity is scored, and the decision thresholds.
//!
//! Defaults are the configuration that measured best (docs/identification.md);
//! [`IdentConfig::paper`] is the paper's method exactly (hue-only histogram of
//! the torso, no normalisation, no adaptation) for comparison.

use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate};

/// What histogram describes a body region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DescriptorKind {
    /// Hue only, each coloured pixel counting once (the paper).
    Hue,
    /// Hue only, each pixel weighted by its saturation, so washed-out
    /// pixels (whose hue is least reliable) count less.
    SatWeightedHue,
    /// Hue x saturation, 2-D.
    HueSat,
}

/// Colour normalisation applied to the pixels before HSV conversion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// None (the paper).
    None,
    /// Grey world over the whole image: each channel is scaled so the
    /// image's channel means are equal, cancelling a global colour cast.
    GreyWorldImage,
    /// Grey world over the body region alone (also removes the clothes'
    /// own colour when it is uniform; measured for comparison).
    GreyWorldRegion,
    /// One gain for all channels so the image's mean brightness is mid-grey
    /// (cancels exposure and light level, keeps colour casts).
    ExposureImage,
    /// Each channel scaled so its image mean is mid-grey: grey world and
    /// exposure together (cancels light level and colour cast).
    ChannelMeanImage,
    /// Each channel of the image histogram-equalised (`equalizeHist`):
    /// invariant to any monotonic per-channel change (gain, gamma, colour
    /// cast) up to clipping and quantisation.
    EqualiseImage,
    /// Per-channel means to mid-grey over the person's surround (the torso
    /// box scaled by `surround_scale`), not the whole image: a colour cast
    /// and light level are local, and the rest of the scene changes as the
    /// robot moves.
    ChannelMeanSurround,
    /// Per-channel equalisation over the person's surround.
    EqualiseSurround,
}

/// How two histograms are compared (OpenCV `compareHist`), mapped to a
/// similarity where larger is more alike and identical histograms score 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// `1 - d_Bhattacharyya`, in `[0, 1]`.
    Bhattacharyya,
    /// Pearson correlation, in `[-1, 1]`.
    Correlation,
    /// Sum of bin-wise minima of L1-normalised histograms, in `[0, 1]`.
    Intersection,
}

/// Target identification settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentConfig {
    /// Histogram kind.
    pub descriptor: DescriptorKind,
    /// Also describe the legs (hips to knees) and combine both regions.
    pub lower_body: bool,
    /// Weight of the legs in the combined similarity (torso gets `1 - w`).
    pub lower_weight: f32,
    /// Colour normalisation before HSV conversion.
    pub normalisation: Normalisation,
    /// Similarity method.
    pub method: Method,
    /// Hue bins over OpenCV's 0..180 hue range.
    pub hue_bins: u32,
    /// Saturation bins (hue-saturation and saturation weighting).
    pub sat_bins: u32,
    /// Passes of a circular `[1, 2, 1] / 4` blur along hue (0: none, the
    /// paper). Spreads each bin into its neighbours so a hue drift smaller
    /// than a bin does not look like a different colour.
    pub hue_smoothing_passes: u32,
    /// Size of the surround window of the `*_surround` normalisations, in
    /// multiples of the region's bounding box (both axes, same centre).
    pub surround_scale: f32,
    /// Pixels below this saturation (0..255) are ignored: their hue is noise.
    pub min_saturation: u8,
    /// Pixels darker than this value (0..255) are ignored.
    pub min_value: u8,
    /// Pixels brighter than this value (0..255) are ignored (clipped highlights).
    pub max_value: u8,
    /// A region smaller than this many pixels is not described.
    pub min_region_px: u32,
    /// A region whose coloured share of pixels is below this has no colour
    /// information.
    pub min_colour_fraction: f32,
    /// Similarity at or above which a person matches the template.
    pub accept_threshold: f32,
    /// Best and second-best both matching and closer than this: ambiguous.
    pub ambiguity_margin: f32,
    /// Two matching candidates at least this similar to each other look
    /// alike: ambiguous, however close the template is to one of them.
    pub lookalike_similarity: f32,
    /// Template update rate per accepted frame (0 disables adaptation).
    pub adaptation_rate: f32,
    /// Adapt only when the match is at least this similar.
    pub adapt_min_similarity: f32,
    /// Torso length assumed when the hips are missing, in shoulder widths.
    pub torso_per_shoulder_width: f32,
    /// Thigh length assumed when the knees are missing, in shoulder widths.
    pub thigh_per_shoulder_width: f32,
}

impl Default for IdentConfig {
    fn default() -> Self {
        Self {
            descriptor: DescriptorKind::HueSat,
            lower_body: false,
            lower_weight: 0.4,
            normalisation: Normalisation::EqualiseSurround,
            method: Method::Bhattacharyya,
            hue_bins: 30,
            sat_bins: 8,
            hue_smoothing_passes: 1,
            surround_scale: 3.0,
            min_saturation: 40,
            min_value: 25,
            max_value: 250,
            min_region_px: 200,
            min_colour_fraction: 0.15,
            accept_threshold: 0.55,
            ambiguity_margin: 0.08,
            lookalike_similarity: 0.6,
            adaptation_rate: 0.05,
            adapt_min_similarity: 0.75,
            torso_per_shoulder_width: 1.5,
            thigh_per_shoulder_width: 1.2,
        }
    }
}

impl IdentConfig {
    /// The paper's method: hue-only histogram of the region below the
    /// shoulders, no normalisation, no adaptation. Masks, bins and the
    /// threshold (which the paper does not give) keep the defaults.
    pub fn paper() -> Self {
        Self {
            descriptor: DescriptorKind::Hue,
            lower_body: false,
            normalisation: Normalisation::None,
            adaptation_rate: 0.0,
            hue_smoothing_passes: 0,
            // The paper takes the best match above the threshold: no
            // ambiguity report except exact ties and identical twins.
            ambiguity_margin: 0.0,
            lookalike_similarity: 1.0,
            ..Self::default()
        }
    }
}

impl Validate for IdentConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "lower_weight", self.lower_weight, 0.0, 1.0)?;
        check_range(prefix, "hue_bins", self.hue_bins, 2, 180)?;
        check_range(prefix, "sat_bins", self.sat_bins, 1, 64)?;
        check_range(
            prefix,
            "hue_smoothing_passes",
            self.hue_smoothing_passes,
            0,
            8,
        )?;
        check_range(prefix, "min_value", self.min_value, 0, 254)?;
        if self.max_value <= self.min_value {
            return Err(ConfigError::OutOfRange {
                key: key_path(prefix, "max_value"),
                value: self.max_value.to_string(),
                allowed: format!("above min_value ({})", self.min_value),
            });
        }
        check_range(prefix, "min_region_px", self.min_region_px, 1, 10_000_000)?;
        check_range(
            prefix,
            "min_colour_fraction",
            self.min_colour_fraction,
            0.0,
            1.0,
        )?;
        check_range(prefix, "accept_threshold", self.accept_threshold, -1.0, 1.0)?;
        check_range(prefix, "ambiguity_margin", self.ambiguity_margin, 0.0, 2.0)?;
        check_range(
            prefix,
            "lookalike_similarity",
            self.lookalike_similarity,
            -1.0,
            1.0,
        )?;
        check_range(prefix, "adaptation_rate", self.adaptation_rate, 0.0, 1.0)?;
        check_range(
            prefix,
            "adapt_min_similarity",
            self.adapt_min_similarity,
            self.accept_threshold,
            1.0,
        )?;
        check_range(
            prefix,
            "torso_per_shoulder_width",
            self.torso_per_shoulder_width,
            0.1,
            10.0,
        )?;
        check_range(
            prefix,
            "thigh_per_shoulder_width",
            self.thigh_per_shoulder_width,
            0.1,
            10.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::config::from_toml_str;

    #[test]
    fn defaults_and_paper_validate() {
        IdentConfig::default().validate("ident").expect("default");
        IdentConfig::paper().validate("ident").expect("paper");
    }

    #[test]
    fn unknown_keys_and_bad_ranges_name_the_key() {
        let parse = |text: &str| from_toml_str::<IdentConfig>(text, "test").map(|_| ());
        let err = parse("hue_binz = 4").expect_err("typo");
        assert!(err.to_string().contains("hue_binz"), "{err}");
        let err = parse("hue_bins = 1").expect_err("too few bins");
        assert!(err.to_string().contains("hue_bins"), "{err}");
        let err = parse("min_value = 200\nmax_value = 100").expect_err("empty value band");
        assert!(err.to_string().contains("max_value"), "{err}");
        let err = parse("accept_threshold = 0.8\nadapt_min_similarity = 0.7")
            .expect_err("adapting below acceptance");
        assert!(err.to_string().contains("adapt_min_similarity"), "{err}");
    }

    #[test]
    fn enums_use_snake_case_names() {
        let config: IdentConfig = from_toml_str(
            "descriptor = \"sat_weighted_hue\"\nnormalisation = \"grey_world_region\"\nmethod = \"intersection\"",
            "test",
        )
        .expect("parses");
        assert_eq!(config.descriptor, DescriptorKind::SatWeightedHue);
        assert_eq!(config.normalisation, Normalisation::GreyWorldRegion);
        assert_eq!(config.method, Method::Intersection);
    }
}
