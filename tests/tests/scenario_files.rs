//! Every shipped scenario (deploy/scenarios/*.toml) parses, validates, loads
//! its real-photo people and backdrop, and renders a first frame in which
//! the target stands where the file says.

use std::path::PathBuf;

use e2e_tests::workspace_root;
use opencv::prelude::*;
use sf_sim::scene::{Scenario, World};
use sf_test_kit::appearance::default_asset_dirs;
use sf_test_kit::geometry::RobotPose;

/// The scenarios the issue asks for.
const REQUIRED: [&str; 7] = [
    "straight-stop-restart",
    "turn",
    "lighting",
    "crossing",
    "lookalike",
    "brisk-walk",
    "faster-than-robot",
];

fn scenario_files() -> Vec<PathBuf> {
    let dir = workspace_root().join("deploy/scenarios");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|err| panic!("{}: {err}", dir.display()))
        .map(|entry| entry.expect("directory entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_required_scenario_is_shipped() {
    let names: Vec<String> = scenario_files()
        .iter()
        .map(|p| Scenario::load(p).unwrap_or_else(|err| panic!("{err}")).name)
        .collect();
    for required in REQUIRED {
        assert!(
            names.iter().any(|n| n == required),
            "{required} missing from {names:?}"
        );
    }
}

#[test]
fn every_scenario_file_is_named_after_its_scenario() {
    for path in scenario_files() {
        let scenario = Scenario::load(&path).unwrap_or_else(|err| panic!("{err}"));
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        assert_eq!(scenario.name, stem, "{}", path.display());
        assert!(
            !scenario.description.is_empty(),
            "{} has no description",
            path.display()
        );
    }
}

#[test]
fn every_scenario_loads_and_renders_its_first_frame() {
    let dirs = default_asset_dirs(&workspace_root());
    for path in scenario_files() {
        let scenario = Scenario::load(&path).unwrap_or_else(|err| panic!("{err}"));
        let name = scenario.name.clone();
        let target = scenario.target().expect("validated: one target").clone();
        let world = World::load(scenario, &dirs).unwrap_or_else(|err| panic!("{name}: {err}"));
        let pair = world
            .render(RobotPose::default(), 0.0, 0)
            .unwrap_or_else(|err| panic!("{name}: {err}"));
        let rig = world.rig();
        for image in [&pair.left, &pair.right] {
            assert_eq!(
                (image.cols(), image.rows()),
                (rig.width_px as i32, rig.height_px as i32),
                "{name}"
            );
        }
        let index = world.target_index().expect("target");
        let truth = &pair.truth[index];
        let (x, y) = target.position_at(0.0);
        assert!((truth.range_m - x).abs() < 1e-9, "{name}: {truth:?}");
        assert!((truth.left_m - y).abs() < 1e-9, "{name}: {truth:?}");
        assert!(
            truth.visible(),
            "{name}: the target must be in view at the start: {truth:?}"
        );
    }
}

#[test]
fn a_typo_in_a_shipped_scenario_would_be_caught() {
    // The strictness the shipped files rely on: an unknown key is refused.
    let path = &scenario_files()[0];
    let text = std::fs::read_to_string(path).expect("read");
    let broken = text.replacen("duration_s", "duraton_s", 1);
    let err = Scenario::from_toml(&broken, "broken").expect_err("typo refused");
    assert!(err.to_string().contains("duraton_s"), "{err}");
}
