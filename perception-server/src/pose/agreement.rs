//! Keypoint agreement between two detectors on the same image (PCK).
//!
//! Judges a cheaper model (int8) by what the rest of the server sees of it:
//! decoded people, not raw maps. Every keypoint the reference found counts;
//! it agrees when the candidate's person matched to that reference person
//! has the same part within `threshold_px` (2 % of the image size is the
//! project's bar, [`pck_threshold_px`]). People are matched greedily by the
//! number of agreeing keypoints. Keypoints only the candidate found are
//! counted apart (`extra`). Pure logic.

use super::Person;

/// Agreement of a candidate's people with a reference's on one or more images.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Agreement {
    /// Reference keypoints the candidate found within the threshold.
    pub agreeing: usize,
    /// Reference keypoints.
    pub reference: usize,
    /// Candidate keypoints with no reference keypoint of that part on the
    /// matched person (or on an unmatched candidate person).
    pub extra: usize,
}

impl Agreement {
    /// Fraction of reference keypoints found within the threshold (1 when
    /// the reference found none).
    pub fn pck(&self) -> f64 {
        if self.reference == 0 {
            1.0
        } else {
            self.agreeing as f64 / self.reference as f64
        }
    }

    /// Both counts summed.
    pub fn add(&mut self, other: Agreement) {
        self.agreeing += other.agreeing;
        self.reference += other.reference;
        self.extra += other.extra;
    }
}

/// 2 % of the image's larger side, pixels.
pub fn pck_threshold_px(width_px: usize, height_px: usize) -> f32 {
    0.02 * width_px.max(height_px) as f32
}

fn agreeing(a: &Person, b: &Person, threshold_px: f32) -> usize {
    a.keypoints
        .iter()
        .zip(&b.keypoints)
        .filter(|(ka, kb)| match (ka, kb) {
            (Some(ka), Some(kb)) => (ka.x - kb.x).hypot(ka.y - kb.y) <= threshold_px,
            _ => false,
        })
        .count()
}

/// Agreement of `candidate` with `reference` on one image.
pub fn agreement(reference: &[Person], candidate: &[Person], threshold_px: f32) -> Agreement {
    // Every (reference, candidate) pair by agreeing keypoints, best first.
    let mut pairs: Vec<(usize, usize, usize)> = Vec::new();
    for (i, r) in reference.iter().enumerate() {
        for (j, c) in candidate.iter().enumerate() {
            let n = agreeing(r, c, threshold_px);
            if n > 0 {
                pairs.push((n, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut reference_taken = vec![false; reference.len()];
    let mut candidate_taken = vec![false; candidate.len()];
    let mut out = Agreement {
        reference: reference.iter().map(Person::keypoint_count).sum(),
        ..Agreement::default()
    };
    for (n, i, j) in pairs {
        if reference_taken[i] || candidate_taken[j] {
            continue;
        }
        reference_taken[i] = true;
        candidate_taken[j] = true;
        out.agreeing += n;
        out.extra += reference[i]
            .keypoints
            .iter()
            .zip(&candidate[j].keypoints)
            .filter(|(r, c)| r.is_none() && c.is_some())
            .count();
    }
    out.extra += candidate
        .iter()
        .zip(&candidate_taken)
        .filter(|(_, taken)| !**taken)
        .map(|(c, _)| c.keypoint_count())
        .sum::<usize>();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::Keypoint;

    fn person(points: &[Option<(f32, f32)>]) -> Person {
        Person {
            keypoints: points
                .iter()
                .map(|p| p.map(|(x, y)| Keypoint { x, y, score: 0.9 }))
                .collect(),
            score: 1.0,
        }
    }

    #[test]
    fn identical_people_agree_fully_and_order_does_not_matter() {
        let a = person(&[Some((10.0, 10.0)), Some((20.0, 30.0)), None]);
        let b = person(&[Some((200.0, 10.0)), None, Some((220.0, 40.0))]);
        let got = agreement(&[a.clone(), b.clone()], &[b, a], 12.8);
        assert_eq!(
            got,
            Agreement {
                agreeing: 4,
                reference: 4,
                extra: 0
            }
        );
        assert_eq!(got.pck(), 1.0);
    }

    #[test]
    fn moved_missing_and_extra_keypoints_are_counted() {
        let reference = person(&[Some((10.0, 10.0)), Some((20.0, 30.0)), None]);
        // One within the threshold, one 20 px off, one the reference lacks.
        let candidate = person(&[Some((15.0, 12.0)), Some((40.0, 30.0)), Some((5.0, 5.0))]);
        let got = agreement(&[reference], &[candidate], 12.8);
        assert_eq!(
            got,
            Agreement {
                agreeing: 1,
                reference: 2,
                extra: 1
            }
        );
        assert_eq!(got.pck(), 0.5);
    }

    #[test]
    fn a_missed_person_costs_all_its_keypoints_and_a_ghost_is_extra() {
        let a = person(&[Some((10.0, 10.0)), Some((20.0, 30.0))]);
        let b = person(&[Some((300.0, 10.0)), Some((320.0, 30.0))]);
        let ghost = person(&[Some((600.0, 400.0)), None]);
        let got = agreement(&[a.clone(), b], &[a, ghost], 12.8);
        assert_eq!(
            got,
            Agreement {
                agreeing: 2,
                reference: 4,
                extra: 1
            }
        );
        assert_eq!(agreement(&[], &[], 1.0).pck(), 1.0);
    }

    #[test]
    fn the_threshold_is_two_percent_of_the_larger_side() {
        assert!((pck_threshold_px(640, 480) - 12.8).abs() < 1e-6);
        assert!((pck_threshold_px(480, 640) - 12.8).abs() < 1e-6);
    }
}
