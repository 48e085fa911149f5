//! The real network finds the simulated people: frames of every shipped
//! scenario, rendered with the robot placed 1.5 to 6 m behind the target,
//! go through the real pose pipeline (mobilenet_thin via ONNX Runtime), and
//! in both eyes a detected person must sit on the target's billboard and on
//! every other fully visible person's within 6 m. At 1 m a 1.8 m person
//! does not fit the 41 degree vertical field of view of a camera at 1 m
//! height (head and legs are cut off) and the network finds nobody, as the
//! paper saw when its robot stopped close (Figs. 8c, 9c); 1.5 m is the
//! nearest distance checked. Skips loudly without the model.

use std::path::PathBuf;

use e2e_tests::workspace_root;
use perception_server::pose::pipeline::{Detection, PoseConfig, PosePipeline};
use sf_sim::scene::{Scenario, World};
use sf_test_kit::appearance::default_asset_dirs;
use sf_test_kit::geometry::{ImageRect, RobotPose};

/// Distances behind the target the robot is placed at, metres.
const DISTANCES_M: [f64; 5] = [1.5, 2.0, 3.0, 4.5, 6.0];

fn pipeline() -> Option<PosePipeline> {
    let model = workspace_root().join("models/openpose-mobilenet-thin.onnx");
    e2e_tests::require_file("scenario_detect", &model, e2e_tests::SETUP)?;
    Some(PosePipeline::new(&PoseConfig::default()).unwrap_or_else(|err| panic!("{err}")))
}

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

/// A detected person whose keypoints' centre lies inside `rect`.
fn found_in(detection: &Detection, rect: &ImageRect) -> bool {
    detection.people.iter().any(|person| {
        let found: Vec<_> = person.keypoints.iter().flatten().collect();
        if found.len() < 4 {
            return false;
        }
        let n = found.len() as f64;
        let u = found.iter().map(|k| f64::from(k.x)).sum::<f64>() / n;
        let v = found.iter().map(|k| f64::from(k.y)).sum::<f64>() / n;
        rect.contains(u, v)
    })
}

#[test]
fn the_network_finds_the_people_of_every_scenario_at_1_5_to_6_m() {
    let Some(mut pipeline) = pipeline() else {
        return;
    };
    let dirs = default_asset_dirs(&workspace_root());
    let mut failures = Vec::new();
    let mut checked = 0;
    for path in scenario_files() {
        let scenario = Scenario::load(&path).unwrap_or_else(|err| panic!("{err}"));
        let name = scenario.name.clone();
        let target = scenario.target().expect("target").clone();
        let world = World::load(scenario, &dirs).unwrap_or_else(|err| panic!("{name}: {err}"));
        let target_index = world.target_index().expect("target");
        let t_s = 0.0;
        let (tx, ty) = target.position_at(t_s);
        for distance_m in DISTANCES_M {
            let pose = RobotPose {
                x_m: tx - distance_m,
                y_m: ty,
                heading_rad: 0.0,
            };
            let pair = world
                .render(pose, t_s, 0)
                .unwrap_or_else(|err| panic!("{err}"));
            let (left, right) = pipeline
                .detect_pair(&pair.left, &pair.right)
                .unwrap_or_else(|err| panic!("{err}"));
            for (index, truth) in pair.truth.iter().enumerate() {
                // The target always; others when wholly in view, unoccluded
                // and at most 6 m away (beyond, a 1.7 m person is under
                // 180 px tall and mobilenet_thin misses some).
                let must = index == target_index
                    || (truth.visible_left > 0.95
                        && truth.visible_right > 0.95
                        && truth.range_m <= 6.0);
                if !must {
                    continue;
                }
                checked += 1;
                let person = &world.people()[index].spec.name;
                for (eye, detection, rect) in [
                    ("left", &left, truth.left_rect),
                    ("right", &right, truth.right_rect),
                ] {
                    let rect = rect.expect("in front of the cameras");
                    if !found_in(detection, &rect) {
                        failures.push(format!(
                            "{name}: {person} at {:.2} m not found in the {eye} image ({} people found)",
                            truth.range_m,
                            detection.people.len()
                        ));
                    }
                }
            }
        }
    }
    assert!(checked >= 25, "only {checked} people checked");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
