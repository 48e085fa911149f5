use super::synthetic::{displaced, without, Detected, StandingPerson};
use super::*;

fn rig() -> PinholeRig {
    PinholeRig::paper()
}

fn config(method: FusionMethod) -> FusionConfig {
    FusionConfig {
        method,
        ..FusionConfig::default()
    }
}

fn relative_error(measured: f64, truth: f64) -> f64 {
    (measured - truth).abs() / truth
}

#[test]
fn defaults_validate() {
    FusionConfig::default()
        .validate("fusion")
        .expect("defaults are valid");
}

#[test]
fn bad_config_values_name_their_key() {
    let bad = FusionConfig {
        max_range_m: 0.2,
        ..FusionConfig::default()
    };
    let err = bad.validate("fusion").unwrap_err().to_string();
    assert!(err.contains("fusion.max_range_m"), "{err}");
    let twice = FusionConfig {
        keypoints: vec![CocoPart::Neck, CocoPart::Neck],
        ..FusionConfig::default()
    };
    let err = twice.validate("fusion").unwrap_err().to_string();
    assert!(err.contains("fusion.keypoints"), "{err}");
}

#[test]
fn config_reads_part_and_method_names_from_toml() {
    let text = "method = \"centre\"\nkeypoints = [\"neck\", \"r_hip\", \"l_hip\"]\n";
    let parsed: FusionConfig = toml_like(text);
    assert_eq!(parsed.method, FusionMethod::Centre);
    assert_eq!(
        parsed.keypoints,
        vec![CocoPart::Neck, CocoPart::RHip, CocoPart::LHip]
    );
}

/// TOML through serde_json's data model is not available here; the shared
/// crate's loader is the real path, so use it.
fn toml_like(text: &str) -> FusionConfig {
    sf_shared::config::from_toml_str(text, "test").expect("parses")
}

#[test]
fn both_methods_recover_exact_geometry() {
    let rig = rig();
    for method in [FusionMethod::Centre, FusionMethod::Keypoints] {
        for z in [1.0, 2.0, 3.5, 5.0, 8.0] {
            for bearing_deg in [-20.0_f64, 0.0, 15.0] {
                let person = StandingPerson::at_bearing(&rig, z, bearing_deg.to_radians());
                let m = fuse_pair(
                    &rig,
                    &config(method),
                    &person.left(&rig),
                    &person.right(&rig),
                )
                .unwrap_or_else(|e| panic!("{method:?} at {z} m: {e}"));
                // Keypoints are f32: a few micro-pixels of rounding.
                assert!(
                    relative_error(m.range_m, z) < 1e-4,
                    "{method:?} {z} m: {}",
                    m.range_m
                );
                assert!(
                    (m.bearing_rad - bearing_deg.to_radians()).abs() < 1e-4,
                    "{method:?} bearing {bearing_deg}: {}",
                    m.bearing_rad.to_degrees()
                );
                assert_eq!(m.method, method);
                assert!(m.row_offset_px.abs() < 1e-3);
            }
        }
    }
}

#[test]
fn sigma_range_grows_with_the_square_of_range() {
    let rig = rig();
    let cfg = config(FusionMethod::Keypoints);
    let at = |z: f64| {
        let p = StandingPerson::ahead(&rig, z);
        fuse_pair(&rig, &cfg, &p.left(&rig), &p.right(&rig)).expect("fuses")
    };
    let (near, far) = (at(2.0), at(4.0));
    // Exact data: both sit on the floor sigma, so the ratio is exactly 4.
    assert!((far.sigma_range_m / near.sigma_range_m - 4.0).abs() < 1e-3);
    let expected = rig.sigma_range_m(2.0, cfg.disparity_sigma_floor_px);
    assert!((near.sigma_range_m - expected).abs() < 1e-6);
}

#[test]
fn a_missed_extremity_moves_the_centre_but_not_the_keypoints() {
    // The paper's failure: the left detector misses the right wrist, so the
    // left region's box shrinks on one side and its centre moves.
    let rig = rig();
    let person = StandingPerson::ahead(&rig, 3.0);
    let left = without(person.left(&rig), CocoPart::RWrist);
    let left = without(left, CocoPart::RElbow);
    let right = person.right(&rig);
    let centre = fuse_pair(&rig, &config(FusionMethod::Centre), &left, &right).expect("centre");
    let keypoints =
        fuse_pair(&rig, &config(FusionMethod::Keypoints), &left, &right).expect("keypoints");
    assert!(
        relative_error(keypoints.range_m, 3.0) < 1e-4,
        "{}",
        keypoints.range_m
    );
    assert!(
        relative_error(centre.range_m, 3.0) > 0.05,
        "centre should be off by the missing arm: {}",
        centre.range_m
    );
}

#[test]
fn one_misplaced_keypoint_is_outvoted() {
    let rig = rig();
    let person = StandingPerson::ahead(&rig, 2.0);
    // 8 px along the row: inside the epipolar tolerance, so only the median
    // protects the range.
    let right = displaced(person.right(&rig), CocoPart::Neck, 8.0, 0.0);
    let m = fuse_pair(
        &rig,
        &config(FusionMethod::Keypoints),
        &person.left(&rig),
        &right,
    )
    .expect("fuses");
    assert!(relative_error(m.range_m, 2.0) < 0.01, "{}", m.range_m);
    assert_eq!(m.keypoints_rejected, 0);
}

#[test]
fn keypoints_off_the_row_are_rejected_by_the_epipolar_check() {
    let rig = rig();
    let person = StandingPerson::ahead(&rig, 2.0);
    let right = displaced(person.right(&rig), CocoPart::LHip, -40.0, 25.0);
    let m = fuse_pair(
        &rig,
        &config(FusionMethod::Keypoints),
        &person.left(&rig),
        &right,
    )
    .expect("fuses");
    assert_eq!(m.keypoints_rejected, 1);
    assert!(relative_error(m.range_m, 2.0) < 1e-4, "{}", m.range_m);
}

#[test]
fn different_people_on_different_rows_are_refused() {
    // A near child and a far adult can overlap in columns; their rows differ.
    let rig = rig();
    let adult = StandingPerson::ahead(&rig, 4.0);
    let child = StandingPerson {
        scale: 0.6,
        ..StandingPerson::ahead(&rig, 2.0)
    };
    let err = fuse_pair(
        &rig,
        &config(FusionMethod::Keypoints),
        &adult.left(&rig),
        &child.right(&rig),
    )
    .unwrap_err();
    assert!(matches!(err, FusionError::RowsInconsistent { .. }), "{err}");
}

#[test]
fn negative_disparity_and_out_of_range_are_refused() {
    let rig = rig();
    let person = StandingPerson::ahead(&rig, 2.0);
    // Views swapped: the disparity is negative.
    let err = fuse_pair(
        &rig,
        &config(FusionMethod::Keypoints),
        &person.right(&rig),
        &person.left(&rig),
    )
    .unwrap_err();
    assert!(
        matches!(err, FusionError::NonPositiveDisparity { .. }),
        "{err}"
    );
    let far = StandingPerson::ahead(&rig, 14.0);
    let err = fuse_pair(
        &rig,
        &config(FusionMethod::Keypoints),
        &far.left(&rig),
        &far.right(&rig),
    )
    .unwrap_err();
    assert!(
        matches!(err, FusionError::OutOfRange { range_m, .. } if range_m > 13.0),
        "{err}"
    );
}

#[test]
fn too_few_keypoints_are_refused() {
    let rig = rig();
    let person = StandingPerson::ahead(&rig, 2.0);
    let mut left = person.left(&rig);
    for part in default_range_parts().into_iter().skip(1) {
        left = without(left, part);
    }
    let err = fuse_pair(
        &rig,
        &config(FusionMethod::Keypoints),
        &left,
        &person.right(&rig),
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            FusionError::TooFewKeypoints {
                usable: 1,
                needed: 2
            }
        ),
        "{err}"
    );
}

#[test]
fn low_scores_do_not_count() {
    let rig = rig();
    let weak = StandingPerson {
        score: 0.1,
        ..StandingPerson::ahead(&rig, 2.0)
    };
    let err = fuse_pair(
        &rig,
        &config(FusionMethod::Keypoints),
        &weak.left(&rig),
        &weak.right(&rig),
    )
    .unwrap_err();
    assert!(matches!(err, FusionError::TooFewKeypoints { .. }), "{err}");
}

#[test]
fn nan_keypoints_are_ignored_not_propagated() {
    let rig = rig();
    let person = StandingPerson::ahead(&rig, 2.0);
    let mut right = person.right(&rig);
    if let Some(Some(k)) = right.keypoints.get_mut(CocoPart::Neck.index()) {
        k.x = f32::NAN;
    }
    let m = fuse_pair(
        &rig,
        &config(FusionMethod::Keypoints),
        &person.left(&rig),
        &right,
    )
    .expect("fuses without the neck");
    assert!(m.range_m.is_finite() && relative_error(m.range_m, 2.0) < 1e-4);
}

fn candidates<'a>(people: &'a [Person], similarities: &[f64]) -> Vec<Candidate<'a>> {
    people
        .iter()
        .zip(similarities)
        .map(|(person, &similarity)| Candidate { person, similarity })
        .collect()
}

#[test]
fn association_pairs_the_target_across_views() {
    let rig = rig();
    let target = StandingPerson::at_bearing(&rig, 3.0, 0.1);
    let other = StandingPerson::at_bearing(&rig, 2.0, -0.2);
    // Detection order differs between the views.
    let left = [other.left(&rig), target.left(&rig)];
    let right = [target.right(&rig), other.right(&rig)];
    let result = associate(
        &rig,
        &FusionConfig::default(),
        &candidates(&left, &[0.2, 0.9]),
        &candidates(&right, &[0.85, 0.3]),
    )
    .expect("associates");
    let best = result.best().expect("a target");
    assert_eq!((best.left_index, best.right_index), (1, 0));
    assert!((best.similarity - 0.85).abs() < 1e-12);
    assert!(relative_error(best.measurement.range_m, 3.0) < 1e-4);
    assert!(!result.ambiguous);
    assert_eq!(result.targets.len(), 1);
}

#[test]
fn association_needs_the_target_in_both_views() {
    let rig = rig();
    let target = StandingPerson::ahead(&rig, 3.0);
    let left = [target.left(&rig)];
    let right = [target.right(&rig)];
    let err = associate(
        &rig,
        &FusionConfig::default(),
        &candidates(&left, &[0.9]),
        &candidates(&right, &[0.3]),
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            FusionError::NotIdentified {
                view: View::Right,
                ..
            }
        ),
        "{err}"
    );
    let err = associate(
        &rig,
        &FusionConfig::default(),
        &[],
        &candidates(&right, &[0.9]),
    )
    .unwrap_err();
    assert!(
        matches!(err, FusionError::NotIdentified { view: View::Left, best_similarity, .. } if best_similarity == 0.0),
        "{err}"
    );
}

#[test]
fn two_look_alikes_are_ambiguous_and_both_kept() {
    let rig = rig();
    let a = StandingPerson::at_bearing(&rig, 3.0, 0.15);
    let b = StandingPerson::at_bearing(&rig, 4.0, -0.15);
    let left = [a.left(&rig), b.left(&rig)];
    let right = [a.right(&rig), b.right(&rig)];
    let result = associate(
        &rig,
        &FusionConfig::default(),
        &candidates(&left, &[0.8, 0.78]),
        &candidates(&right, &[0.8, 0.79]),
    )
    .expect("associates");
    assert!(result.ambiguous);
    assert_eq!(result.targets.len(), 2);
    let ranges: Vec<f64> = result
        .targets
        .iter()
        .map(|t| t.measurement.range_m)
        .collect();
    assert!(
        ranges.iter().any(|r| relative_error(*r, 3.0) < 1e-4),
        "{ranges:?}"
    );
    assert!(
        ranges.iter().any(|r| relative_error(*r, 4.0) < 1e-4),
        "{ranges:?}"
    );
}

#[test]
fn a_cross_pairing_of_two_people_is_not_accepted() {
    // Two identified people side by side at the same range: pairing left A
    // with right B gives a wrong disparity. The greedy disjoint selection must
    // keep the two true pairs.
    let rig = rig();
    let a = StandingPerson::at_bearing(&rig, 3.0, 0.05);
    let b = StandingPerson::at_bearing(&rig, 3.0, -0.05);
    let left = [a.left(&rig), b.left(&rig)];
    let right = [a.right(&rig), b.right(&rig)];
    let result = associate(
        &rig,
        &FusionConfig::default(),
        &candidates(&left, &[0.9, 0.6]),
        &candidates(&right, &[0.9, 0.6]),
    )
    .expect("associates");
    let best = result.best().expect("a target");
    assert_eq!((best.left_index, best.right_index), (0, 0));
    assert!(relative_error(best.measurement.range_m, 3.0) < 1e-4);
}

#[test]
fn position_is_range_ahead_and_offset_left() {
    let rig = rig();
    let person = StandingPerson::at_bearing(&rig, 2.0, 0.2);
    let m = fuse_pair(
        &rig,
        &FusionConfig::default(),
        &person.left(&rig),
        &person.right(&rig),
    )
    .expect("fuses");
    let (x, y) = m.position_m();
    assert!((x - 2.0).abs() < 1e-3);
    assert!((y - 2.0 * 0.2_f64.tan()).abs() < 1e-3, "{y}");
}
