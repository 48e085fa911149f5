//! Which candidate is the target: the best match above the threshold, unless
//! another one is also above it and too close to tell apart.
//!
//! Pure logic over similarity scores. Ambiguity is reported, never resolved
//! here: colour alone cannot tell two people in the same clothes apart, so
//! the tracker decides among [`Decision::contenders`] by motion and position.

use serde::{Deserialize, Serialize};

/// The outcome for one frame's candidates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    /// The target, when exactly one candidate matches confidently.
    pub best: Option<usize>,
    /// Similarity of each candidate, `None` where it could not be described
    /// (no torso, too small, no colour information).
    pub similarities: Vec<Option<f64>>,
    /// Two or more candidates match and are within the ambiguity margin of
    /// the top one; `best` is then `None`.
    pub ambiguous: bool,
    /// Candidates at or above the threshold within the margin of the top
    /// one, most similar first (one entry when `best` is set, two or more
    /// when ambiguous, none otherwise).
    pub contenders: Vec<usize>,
    /// The most similar candidate and its similarity, whatever the outcome.
    pub top: Option<(usize, f64)>,
    /// There were candidates but none had colour information to compare.
    pub no_colour: bool,
}

impl Decision {
    /// A one-word summary: `target`, `ambiguous`, `no_match`, `no_colour` or `nobody`.
    pub fn verdict(&self) -> &'static str {
        if self.best.is_some() {
            "target"
        } else if self.ambiguous {
            "ambiguous"
        } else if self.no_colour {
            "no_colour"
        } else if self.similarities.is_empty() {
            "nobody"
        } else {
            "no_match"
        }
    }
}

/// [`decide`], then also ambiguous when another candidate at or above the
/// threshold looks like the top one: `pair_similarity(top, other)` (the
/// candidates compared with each other) at or above `lookalike_similarity`.
/// That catches two people in the same clothes even when the template
/// happens to be closer to one of them.
pub fn decide_with_lookalikes(
    similarities: &[Option<f64>],
    accept_threshold: f64,
    ambiguity_margin: f64,
    lookalike_similarity: f64,
    mut pair_similarity: impl FnMut(usize, usize) -> Option<f64>,
) -> Decision {
    let mut decision = decide(similarities, accept_threshold, ambiguity_margin);
    let Some(&top) = decision.contenders.first() else {
        return decision;
    };
    let mut others: Vec<(usize, f64)> = decision
        .similarities
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.map(|v| (i, v)))
        .filter(|(i, v)| *v >= accept_threshold && !decision.contenders.contains(i))
        .collect();
    others.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    for (other, _) in others {
        if pair_similarity(top, other).is_some_and(|s| s >= lookalike_similarity) {
            decision.contenders.push(other);
        }
    }
    decision.ambiguous = decision.contenders.len() > 1;
    if decision.ambiguous {
        decision.best = None;
    }
    decision
}

/// Decides over `similarities` (one per candidate): candidates at or above
/// `accept_threshold` are matches; the top match is the target unless
/// another match is within `ambiguity_margin` of it (a tie is ambiguous). NaN scores count as
/// absent.
pub fn decide(
    similarities: &[Option<f64>],
    accept_threshold: f64,
    ambiguity_margin: f64,
) -> Decision {
    let similarities: Vec<Option<f64>> = similarities
        .iter()
        .map(|s| s.filter(|v| v.is_finite()))
        .collect();
    let mut ranked: Vec<(usize, f64)> = similarities
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.map(|v| (i, v)))
        .collect();
    // Most similar first; ties keep the lower index first.
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let top = ranked.first().copied();
    let no_colour = !similarities.is_empty() && ranked.is_empty();
    let contenders: Vec<usize> = match top {
        Some((top_index, top_score)) if top_score >= accept_threshold => std::iter::once(top_index)
            .chain(
                ranked
                    .iter()
                    .skip(1)
                    .take_while(|(_, s)| {
                        *s >= accept_threshold && top_score - *s <= ambiguity_margin
                    })
                    .map(|(i, _)| *i),
            )
            .collect(),
        _ => Vec::new(),
    };
    let ambiguous = contenders.len() > 1;
    let best = (contenders.len() == 1).then(|| contenders[0]);
    Decision {
        best,
        similarities,
        ambiguous,
        contenders,
        top,
        no_colour,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_best_match_above_the_threshold_wins() {
        let d = decide(&[Some(0.3), Some(0.9), Some(0.65)], 0.6, 0.08);
        assert_eq!(d.best, Some(1));
        assert!(!d.ambiguous);
        assert_eq!(d.contenders, vec![1]);
        assert_eq!(d.top, Some((1, 0.9)));
        assert_eq!(d.verdict(), "target");
    }

    #[test]
    fn two_close_matches_are_ambiguous_not_a_choice() {
        let d = decide(&[Some(0.85), Some(0.3), Some(0.9)], 0.6, 0.08);
        assert_eq!(d.best, None);
        assert!(d.ambiguous);
        assert_eq!(d.contenders, vec![2, 0]);
        assert_eq!(d.verdict(), "ambiguous");
    }

    #[test]
    fn a_close_second_below_the_threshold_is_not_ambiguous() {
        let d = decide(&[Some(0.62), Some(0.58)], 0.6, 0.08);
        assert_eq!(d.best, Some(0));
        assert!(!d.ambiguous);
    }

    #[test]
    fn nothing_above_the_threshold_is_no_match() {
        let d = decide(&[Some(0.2), None, Some(0.5)], 0.6, 0.08);
        assert_eq!(d.best, None);
        assert!(!d.ambiguous && !d.no_colour);
        assert!(d.contenders.is_empty());
        assert_eq!(d.top, Some((2, 0.5)));
        assert_eq!(d.verdict(), "no_match");
    }

    #[test]
    fn no_describable_candidate_is_no_colour_and_nobody_is_nobody() {
        let d = decide(&[None, None], 0.6, 0.08);
        assert!(d.no_colour);
        assert_eq!(d.best, None);
        assert_eq!(d.verdict(), "no_colour");
        let d = decide(&[], 0.6, 0.08);
        assert!(!d.no_colour);
        assert_eq!(d.verdict(), "nobody");
    }

    #[test]
    fn a_matching_lookalike_makes_it_ambiguous_even_outside_the_margin() {
        let sims = [Some(0.95), Some(0.7), Some(0.65)];
        // 0 and 2 look alike; 1 does not.
        let pair = |a: usize, b: usize| match (a.min(b), a.max(b)) {
            (0, 2) => Some(0.9),
            _ => Some(0.2),
        };
        let d = decide_with_lookalikes(&sims, 0.6, 0.08, 0.75, pair);
        assert!(d.ambiguous);
        assert_eq!(d.best, None);
        assert_eq!(d.contenders, vec![0, 2]);
        // Below the threshold a look-alike does not matter.
        let d = decide_with_lookalikes(&[Some(0.95), Some(0.5)], 0.6, 0.08, 0.75, |_, _| Some(1.0));
        assert_eq!(d.best, Some(0));
        // Unlike candidates: the plain decision.
        let d = decide_with_lookalikes(&sims, 0.6, 0.08, 0.75, |_, _| Some(0.3));
        assert_eq!(d.best, Some(0));
        assert!(!d.ambiguous);
    }

    #[test]
    fn nan_scores_count_as_absent() {
        let d = decide(&[Some(f64::NAN), Some(0.7)], 0.6, 0.08);
        assert_eq!(d.best, Some(1));
        assert_eq!(d.similarities[0], None);
    }

    #[test]
    fn a_zero_margin_reports_only_exact_ties_as_ambiguous() {
        let d = decide(&[Some(0.8), Some(0.79)], 0.6, 0.0);
        assert_eq!(d.best, Some(0));
        let d = decide(&[Some(0.8), Some(0.8)], 0.6, 0.0);
        assert!(d.ambiguous);
        assert_eq!(d.contenders, vec![0, 1]);
    }
}
