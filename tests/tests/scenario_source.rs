//! The simulated scene as the agent's camera: lock-step pacing renders one
//! frame period per frame, waits for each estimate, and records the truth
//! of every frame under its capture time.

use std::sync::Arc;
use std::time::Duration;

use e2e_tests::workspace_root;
use opencv::prelude::*;
use robot_agent::capture::StereoSource;
use sf_sim::report::build::read_run;
use sf_sim::scene::truth::RunRecorder;
use sf_sim::scene::{FixedPose, LockStepGate, Pacing, Scenario, SimStereoSource, World};
use sf_test_kit::appearance::default_asset_dirs;
use sf_test_kit::geometry::RobotPose;

fn world(name: &str) -> Arc<World> {
    let path = workspace_root().join(format!("deploy/scenarios/{name}.toml"));
    let scenario = Scenario::load(&path).unwrap_or_else(|err| panic!("{err}"));
    Arc::new(
        World::load(scenario, &default_asset_dirs(&workspace_root()))
            .unwrap_or_else(|err| panic!("{err}")),
    )
}

#[test]
fn lock_step_advances_one_period_per_answered_frame() {
    let world = world("straight-stop-restart");
    let gate = LockStepGate::new(Duration::from_secs(30));
    let dir = tempfile::tempdir().expect("tempdir");
    let recording = dir.path().join("run.mcap");
    let recorder = RunRecorder::create(&recording, "r1").expect("recording");
    let mut camera = SimStereoSource::new(
        Arc::clone(&world),
        Box::new(FixedPose(RobotPose::default())),
        Pacing::LockStep(gate.clone()),
    )
    .with_recorder(recorder.clone());
    let log = camera.truth_log();
    let mut stamps = Vec::new();
    for _ in 0..3 {
        let pair = camera.next_pair().expect("a frame");
        assert_eq!((pair.left.cols(), pair.left.rows()), (640, 480));
        assert_eq!(pair.right_capture_ns, pair.left_capture_ns);
        stamps.push(pair.left_capture_ns);
        // The "perception server" answers this frame.
        gate.answered(pair.left_capture_ns);
    }
    recorder.finish().expect("finish");
    // The truth went to the recording, one message per frame.
    let records = read_run(&recording)
        .unwrap_or_else(|err| panic!("{err}"))
        .truth;
    assert_eq!(records.len(), 3);
    for (i, line) in records.iter().enumerate() {
        let record = &line.frame;
        assert_eq!(line.capture_ns, stamps[i]);
        assert_eq!(record.sequence, i as u64);
        assert!((record.t_s - i as f64 * 0.1).abs() < 1e-9, "{record:?}");
        // The target stands 2.5 m ahead for the first 4 s.
        assert!((record.people[0].range_m - 2.5).abs() < 1e-9);
        assert!(record.people[0].visible);
        assert!(!record.people[0].walking);
    }
    assert_eq!(log.sequence_of(stamps[1]), Some(1));
    assert_eq!(log.len(), 3);
    assert_eq!(log.latest_t_s(), Some(records[2].frame.t_s));
    assert_eq!(log.lockstep_timeouts(), 0);
    assert!(camera.describe().contains("lock-step"));
}

#[test]
fn lock_step_without_an_answer_times_out_and_counts_it() {
    let world = world("turn");
    let gate = LockStepGate::new(Duration::from_millis(10));
    let mut camera = SimStereoSource::new(
        world,
        Box::new(FixedPose(RobotPose::default())),
        Pacing::LockStep(gate),
    );
    camera.next_pair().expect("first frame needs no answer");
    camera.next_pair().expect("second frame after the timeout");
    assert_eq!(camera.truth_log().lockstep_timeouts(), 1);
}

#[test]
fn the_scene_ends_with_the_scenario() {
    let mut scenario = Scenario::load(&workspace_root().join("deploy/scenarios/turn.toml"))
        .unwrap_or_else(|err| panic!("{err}"));
    scenario.duration_s = 0.25; // two frames: at 0.0 and 0.1 s
    let world = Arc::new(
        World::load(scenario, &default_asset_dirs(&workspace_root()))
            .unwrap_or_else(|err| panic!("{err}")),
    );
    let gate = LockStepGate::new(Duration::from_millis(1));
    let mut camera = SimStereoSource::new(
        world,
        Box::new(FixedPose(RobotPose::default())),
        Pacing::LockStep(gate),
    );
    for _ in 0..2 {
        camera.next_pair().expect("frame");
    }
    let err = camera.next_pair().expect_err("past the end");
    assert!(err.to_string().contains("end of input"), "{err}");
}
