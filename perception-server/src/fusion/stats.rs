//! Weighted robust statistics for combining per-keypoint disparities.
//!
//! A handful of keypoints (typically 4 to 10) carry the range, and a pose
//! detector occasionally misplaces one by many pixels, so the combination must
//! ignore a minority of outliers: the weighted median does, and the weighted
//! median absolute deviation gives a spread that one outlier cannot inflate.

/// Consistency factor of the MAD for Gaussian data: `sigma = 1.4826 * MAD`.
pub(crate) const MAD_TO_SIGMA: f64 = 1.4826;

/// Weighted median of `(value, weight)` samples: the smallest value at which
/// the cumulative weight reaches half the total, averaged with the next value
/// when it lands exactly on half (so two equal-weight samples give their
/// mean). `None` when there is no sample with positive finite weight.
pub(crate) fn weighted_median(samples: &[(f64, f64)]) -> Option<f64> {
    let mut sorted: Vec<(f64, f64)> = samples
        .iter()
        .copied()
        .filter(|(v, w)| v.is_finite() && w.is_finite() && *w > 0.0)
        .collect();
    if sorted.is_empty() {
        return None;
    }
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = sorted.iter().map(|(_, w)| w).sum();
    let half = total / 2.0;
    let mut cumulative = 0.0;
    for (i, (value, weight)) in sorted.iter().enumerate() {
        cumulative += weight;
        // Relative tolerance: weights are sums of f32 scores.
        if (cumulative - half).abs() <= 1e-12 * total {
            let next = sorted.get(i + 1).map_or(*value, |(v, _)| *v);
            return Some((value + next) / 2.0);
        }
        if cumulative > half {
            return Some(*value);
        }
    }
    sorted.last().map(|(v, _)| *v)
}

/// Weighted median absolute deviation from `centre`.
pub(crate) fn weighted_mad(samples: &[(f64, f64)], centre: f64) -> Option<f64> {
    let deviations: Vec<(f64, f64)> = samples
        .iter()
        .map(|(v, w)| ((v - centre).abs(), *w))
        .collect();
    weighted_median(&deviations)
}

/// A robust weighted mean and its spread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RobustMean {
    /// Weighted mean of the samples near the median.
    pub mean: f64,
    /// Weighted standard deviation of those samples.
    pub spread: f64,
    /// How many samples were kept.
    pub kept: usize,
}

/// Weighted mean of the samples within a band around the weighted median:
/// `max(2.5 * 1.4826 * MAD, min_band)`. The median alone rejects outliers
/// but snaps to one sample, and the pose decoder reports keypoints on a
/// grid of about 3 px, so a median disparity is quantised to that grid; the
/// mean of the samples near it is not. `min_band` keeps every sample of a
/// tight, quantised cluster (where the MAD can be 0).
pub(crate) fn robust_mean(samples: &[(f64, f64)], min_band: f64) -> Option<RobustMean> {
    let median = weighted_median(samples)?;
    let band = (2.5 * MAD_TO_SIGMA * weighted_mad(samples, median).unwrap_or(0.0)).max(min_band);
    let kept: Vec<(f64, f64)> = samples
        .iter()
        .copied()
        .filter(|(v, w)| v.is_finite() && w.is_finite() && *w > 0.0 && (v - median).abs() <= band)
        .collect();
    let total: f64 = kept.iter().map(|(_, w)| w).sum();
    if kept.is_empty() || total <= 0.0 {
        return None;
    }
    let mean = kept.iter().map(|(v, w)| v * w).sum::<f64>() / total;
    let variance = kept
        .iter()
        .map(|(v, w)| w * (v - mean).powi(2))
        .sum::<f64>()
        / total;
    Some(RobustMean {
        mean,
        spread: variance.max(0.0).sqrt(),
        kept: kept.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_equal_weights_is_the_ordinary_median() {
        let s = [(3.0, 1.0), (1.0, 1.0), (2.0, 1.0)];
        assert_eq!(weighted_median(&s), Some(2.0));
        let even = [(1.0, 1.0), (4.0, 1.0)];
        assert_eq!(weighted_median(&even), Some(2.5));
    }

    #[test]
    fn heavy_weight_pulls_the_median() {
        let s = [(1.0, 0.1), (2.0, 0.1), (10.0, 5.0)];
        assert_eq!(weighted_median(&s), Some(10.0));
    }

    #[test]
    fn one_outlier_moves_neither_median_nor_mad_much() {
        let clean = [
            (10.0, 1.0),
            (10.5, 1.0),
            (9.5, 1.0),
            (10.2, 1.0),
            (9.8, 1.0),
        ];
        let mut dirty = clean.to_vec();
        dirty[0].0 = 60.0;
        let m_clean = weighted_median(&clean).unwrap();
        let m_dirty = weighted_median(&dirty).unwrap();
        assert!((m_clean - m_dirty).abs() <= 0.2, "{m_clean} vs {m_dirty}");
        let mad = weighted_mad(&dirty, m_dirty).unwrap();
        assert!(mad < 1.0, "{mad}");
    }

    #[test]
    fn robust_mean_averages_a_quantised_cluster_and_drops_an_outlier() {
        // Disparities on a 3 px grid around a true 28: the median is 27,
        // the mean of the cluster is closer; the 60 px outlier is dropped.
        let s = [
            (27.0, 1.0),
            (27.0, 1.0),
            (30.0, 1.0),
            (27.0, 1.0),
            (30.0, 1.0),
            (60.0, 1.0),
        ];
        let m = robust_mean(&s, 4.0).unwrap();
        assert_eq!(m.kept, 5);
        assert!((m.mean - 28.2).abs() < 1e-9, "{}", m.mean);
        assert!(m.spread > 1.0 && m.spread < 2.0, "{}", m.spread);
        assert_eq!(robust_mean(&[], 4.0), None);
    }

    #[test]
    fn empty_or_weightless_input_has_no_median() {
        assert_eq!(weighted_median(&[]), None);
        assert_eq!(weighted_median(&[(1.0, 0.0), (f64::NAN, 1.0)]), None);
    }
}
