use super::*;

const FRAME_NS: u64 = 66_666_667; // 15 Hz

fn at(x_m: f64, y_m: f64, similarity: f64) -> Observation {
    let range_m = x_m;
    Observation {
        range_m,
        bearing_rad: (y_m / x_m).atan(),
        // The paper rig's keypoint sigma at this range (0.5 px of disparity).
        sigma_range_m: range_m * range_m * 0.5 / (0.094 * 628.0),
        sigma_bearing_rad: 0.5 / 628.0,
        similarity,
        method: RangeMethod::Keypoints,
    }
}

fn frame(candidates: Vec<Observation>) -> FrameObservations {
    FrameObservations {
        candidates,
        ambiguous: false,
    }
}

/// A deterministic noise source (a linear congruential generator mapped to
/// roughly Gaussian values by summing uniforms).
struct Noise(u64);

impl Noise {
    fn next_uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    fn gaussian(&mut self) -> f64 {
        (0..12).map(|_| self.next_uniform()).sum::<f64>() - 6.0
    }
}

fn acquired(tracker: &mut Tracker, x_m: f64, y_m: f64, start_frame: u64) -> u64 {
    let mut n = start_frame;
    for _ in 0..tracker.config.reacquire_frames {
        tracker.update(n * FRAME_NS, &frame(vec![at(x_m, y_m, 0.9)]));
        n += 1;
    }
    assert_eq!(tracker.state(), TrackState::Tracking);
    n
}

#[test]
fn defaults_validate_and_bad_values_name_their_key() {
    TrackConfig::default().validate("track").expect("valid");
    let bad = TrackConfig {
        reacquire_frames: 0,
        ..TrackConfig::default()
    };
    let err = bad.validate("track").unwrap_err().to_string();
    assert!(err.contains("track.reacquire_frames"), "{err}");
}

#[test]
fn acquisition_needs_several_consistent_frames() {
    let mut tracker = Tracker::new(TrackConfig::default());
    let first = tracker.update(0, &frame(vec![at(3.0, 0.2, 0.9)]));
    assert_eq!(first.state, TrackState::Searching);
    assert!(first.sigma_range_m.is_infinite());
    let second = tracker.update(FRAME_NS, &frame(vec![at(3.01, 0.2, 0.9)]));
    assert_eq!(second.state, TrackState::Searching);
    let third = tracker.update(2 * FRAME_NS, &frame(vec![at(2.99, 0.21, 0.9)]));
    assert_eq!(third.state, TrackState::Tracking);
    assert_eq!(third.chosen, Some(0));
    assert!((third.range_m - 3.0).abs() < 0.05, "{}", third.range_m);
}

#[test]
fn measurements_that_jump_around_never_acquire() {
    let mut tracker = Tracker::new(TrackConfig::default());
    for n in 0..20 {
        let x = if n % 2 == 0 { 2.0 } else { 4.0 };
        let estimate = tracker.update(n * FRAME_NS, &frame(vec![at(x, 0.0, 0.9)]));
        assert_eq!(estimate.state, TrackState::Searching, "frame {n}");
    }
}

#[test]
fn a_missed_frame_restarts_acquisition() {
    let mut tracker = Tracker::new(TrackConfig::default());
    tracker.update(0, &frame(vec![at(3.0, 0.0, 0.9)]));
    tracker.update(FRAME_NS, &frame(vec![at(3.0, 0.0, 0.9)]));
    tracker.update(2 * FRAME_NS, &frame(vec![]));
    let estimate = tracker.update(3 * FRAME_NS, &frame(vec![at(3.0, 0.0, 0.9)]));
    assert_eq!(estimate.state, TrackState::Searching);
}

#[test]
fn tracking_smooths_noisy_ranges() {
    let config = TrackConfig::default();
    let mut tracker = Tracker::new(config);
    let mut noise = Noise(7);
    let truth = 4.0;
    let raw_sigma = at(truth, 0.0, 0.9).sigma_range_m * 3.0;
    let (mut raw_sq, mut tracked_sq, mut count) = (0.0, 0.0, 0.0);
    let mut coasted = 0u32;
    for n in 0..150 {
        let measured = truth + raw_sigma * noise.gaussian();
        let mut o = at(measured, 0.0, 0.9);
        o.sigma_range_m = raw_sigma;
        let estimate = tracker.update(n * FRAME_NS, &frame(vec![o]));
        if n >= 30 {
            // A 3-sigma measurement falls outside the 99 % gate now and then.
            assert!(
                matches!(estimate.state, TrackState::Tracking | TrackState::Coasting),
                "frame {n}: {:?}",
                estimate.state
            );
            coasted += u32::from(estimate.state == TrackState::Coasting);
            raw_sq += (measured - truth).powi(2);
            tracked_sq += (estimate.range_m - truth).powi(2);
            count += 1.0;
        }
    }
    assert!(coasted <= 6, "{coasted} of 120 frames rejected by the gate");
    let (raw_rms, tracked_rms) = ((raw_sq / count).sqrt(), (tracked_sq / count).sqrt());
    assert!(
        tracked_rms < 0.8 * raw_rms,
        "tracked {tracked_rms:.4} m vs raw {raw_rms:.4} m"
    );
}

#[test]
fn a_walking_target_is_followed_with_its_velocity() {
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut last = None;
    for n in 0..45 {
        let t = n as f64 * FRAME_NS as f64 * 1e-9;
        // Walking away at 1 m/s and drifting left at 0.3 m/s.
        last = Some(tracker.update(n * FRAME_NS, &frame(vec![at(2.0 + t, 0.3 * t, 0.9)])));
    }
    let estimate = last.expect("updated");
    assert_eq!(estimate.state, TrackState::Tracking);
    let t = 44.0 * FRAME_NS as f64 * 1e-9;
    assert!(
        (estimate.range_m - (2.0 + t)).abs() < 0.05,
        "{}",
        estimate.range_m
    );
    let (vx, vy) = estimate.velocity_m_per_s;
    assert!(
        (vx - 1.0).abs() < 0.15 && (vy - 0.3).abs() < 0.15,
        "{vx} {vy}"
    );
}

#[test]
fn a_person_crossing_in_front_is_coasted_through_and_not_followed() {
    // The paper's Fig. 10: the target stands 3 m ahead; a second person in
    // similar clothes walks across 1.5 m ahead, hiding the target for 0.6 s.
    // While both are visible the crosser even scores higher.
    let mut tracker = Tracker::new(TrackConfig::default());
    let target = |n: u64| at(3.0, 0.1 + 0.002 * n as f64, 0.82);
    let crosser = |n: u64| at(1.5, 1.2 - 0.08 * (n as f64 - 30.0), 0.9);
    let mut states = Vec::new();
    for n in 0..70u64 {
        let crossing = (30..=60).contains(&n);
        let occluded = (40..=48).contains(&n);
        let mut candidates = Vec::new();
        if crossing {
            candidates.push(crosser(n));
        }
        if !occluded {
            candidates.push(target(n));
        }
        let estimate = tracker.update(n * FRAME_NS, &frame(candidates.clone()));
        states.push(estimate.state);
        if n >= 3 {
            assert!(
                (estimate.range_m - 3.0).abs() < 0.15,
                "frame {n}: range {} ({:?}) followed the crosser?",
                estimate.range_m,
                estimate.state
            );
        }
        if occluded {
            assert_eq!(estimate.state, TrackState::Coasting, "frame {n}");
            assert_eq!(estimate.method, RangeMethod::Predicted);
            assert_eq!(estimate.chosen, None);
        } else if n >= 3 {
            assert_eq!(estimate.state, TrackState::Tracking, "frame {n}");
            let chosen = estimate.chosen.expect("a candidate");
            assert!(
                (candidates[chosen].range_m - 3.0).abs() < 1e-9,
                "frame {n}: chose the crosser"
            );
        }
    }
    assert!(states.contains(&TrackState::Coasting));
}

#[test]
fn ambiguous_identities_are_resolved_by_position() {
    let mut tracker = Tracker::new(TrackConfig::default());
    let n = acquired(&mut tracker, 3.0, 0.3, 0);
    // A look-alike at 4 m comes first (marginally more similar).
    let observations = FrameObservations {
        candidates: vec![at(4.0, -0.3, 0.81), at(3.0, 0.3, 0.8)],
        ambiguous: true,
    };
    let estimate = tracker.update(n * FRAME_NS, &observations);
    assert_eq!(estimate.state, TrackState::Tracking);
    assert_eq!(estimate.chosen, Some(1));
    assert!(estimate.ambiguous);
    assert!((estimate.range_m - 3.0).abs() < 0.05);
}

#[test]
fn an_ambiguous_frame_does_not_start_a_track() {
    let mut tracker = Tracker::new(TrackConfig::default());
    for n in 0..10 {
        let observations = FrameObservations {
            candidates: vec![at(4.0, -0.3, 0.81), at(3.0, 0.3, 0.8)],
            ambiguous: true,
        };
        let estimate = tracker.update(n * FRAME_NS, &observations);
        assert_eq!(estimate.state, TrackState::Searching);
        assert!(estimate.ambiguous);
    }
}

#[test]
fn an_unseen_target_is_lost_after_the_timeout_and_reacquired_after_several_frames() {
    let config = TrackConfig::default();
    let lost_after_frames = (config.lost_after_s * 1e9 / FRAME_NS as f64).ceil() as u64;
    let mut tracker = Tracker::new(config.clone());
    let mut n = acquired(&mut tracker, 2.5, 0.0, 0);
    let last_seen = n - 1;
    loop {
        let estimate = tracker.update(n * FRAME_NS, &frame(vec![]));
        if estimate.state == TrackState::Lost {
            break;
        }
        assert_eq!(estimate.state, TrackState::Coasting, "frame {n}");
        assert!(n - last_seen <= lost_after_frames + 1, "never lost");
        n += 1;
    }
    assert!(
        (n - last_seen) as f64 * FRAME_NS as f64 * 1e-9 > config.lost_after_s,
        "lost too early"
    );
    for k in 1..config.reacquire_frames {
        let estimate = tracker.update(
            (n + u64::from(k)) * FRAME_NS,
            &frame(vec![at(2.0, 0.5, 0.9)]),
        );
        assert_eq!(
            estimate.state,
            TrackState::Lost,
            "re-acquired after {k} frames"
        );
    }
    let estimate = tracker.update(
        (n + u64::from(config.reacquire_frames)) * FRAME_NS,
        &frame(vec![at(2.0, 0.5, 0.9)]),
    );
    assert_eq!(estimate.state, TrackState::Tracking);
    assert!((estimate.range_m - 2.0).abs() < 0.05);
}

#[test]
fn reset_forgets_the_target() {
    let mut tracker = Tracker::new(TrackConfig::default());
    let n = acquired(&mut tracker, 3.0, 0.0, 0);
    tracker.reset();
    assert_eq!(tracker.state(), TrackState::Searching);
    let estimate = tracker.update(n * FRAME_NS, &frame(vec![at(3.0, 0.0, 0.9)]));
    assert_eq!(estimate.state, TrackState::Searching);
}

#[test]
fn an_out_of_order_frame_does_not_move_time_backwards() {
    let mut tracker = Tracker::new(TrackConfig::default());
    let n = acquired(&mut tracker, 3.0, 0.0, 10);
    let estimate = tracker.update((n - 5) * FRAME_NS, &frame(vec![at(3.0, 0.0, 0.9)]));
    assert_eq!(estimate.state, TrackState::Tracking);
    assert!(estimate.range_m.is_finite());
}

#[test]
fn without_the_filter_each_frame_publishes_its_most_similar_candidate_raw() {
    let config = TrackConfig {
        filter: false,
        ..TrackConfig::default()
    };
    let mut tracker = Tracker::new(config);
    // Nothing seen yet: searching.
    let none = tracker.update(0, &frame(vec![]));
    assert_eq!(none.state, TrackState::Searching);
    // The first measurement is published at once (no reacquire frames),
    // exactly as measured.
    let first = tracker.update(FRAME_NS, &frame(vec![at(2.0, 0.1, 0.9), at(4.0, 0.0, 0.7)]));
    assert_eq!(first.state, TrackState::Tracking);
    assert_eq!(first.chosen, Some(0));
    assert!((first.range_m - 2.0).abs() < 1e-12);
    assert_eq!(first.method, RangeMethod::Keypoints);
    // A jump the filter's gate would refuse is taken as it comes: no gate.
    let jump = tracker.update(2 * FRAME_NS, &frame(vec![at(5.5, -1.0, 0.8)]));
    assert_eq!(jump.state, TrackState::Tracking);
    assert!((jump.range_m - 5.5).abs() < 1e-12);
    assert_eq!(jump.velocity_m_per_s, (0.0, 0.0));
    // No coasting: a frame without a candidate is lost at once.
    let gone = tracker.update(3 * FRAME_NS, &frame(vec![]));
    assert_eq!(gone.state, TrackState::Lost);
    assert!(gone.sigma_range_m.is_infinite());

    // The filter, on the same frames, waits for reacquire_frames and
    // refuses the jump.
    let mut filtered = Tracker::new(TrackConfig::default());
    let first = filtered.update(FRAME_NS, &frame(vec![at(2.0, 0.1, 0.9)]));
    assert_eq!(first.state, TrackState::Searching);
    let n = acquired(&mut filtered, 2.0, 0.1, 2);
    let jump = filtered.update(n * FRAME_NS, &frame(vec![at(5.5, -1.0, 0.8)]));
    assert_eq!(jump.state, TrackState::Coasting);
}
