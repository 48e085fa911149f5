//! `perception-server locate` on a composited pair of known geometry: a
//! template is enrolled from the left image (the target alone, 3 m ahead),
//! then the command must find the target in a pair where a bystander in
//! other clothes stands nearer, and print the documented JSON with the
//! true range (3 % at 3 m) for the default method and the paper's centre
//! method beside it. Needs `bash deploy/setup.sh`.

mod common_scene;

use std::process::Command;

use perception_server::ident::{self, IdentConfig, PartIndices, PersonChoice};
use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use sf_test_kit::stereo::Placement;

use common_scene::{crops, decode_pair, render_jpeg, scene};

/// When the tests' templates are made (any fixed time).
const ENROLLED_UNIX_NS: u64 = 1_765_915_200_000_000_000;

#[test]
fn locate_prints_the_targets_range_and_bearing_as_json() {
    if common_scene::skip("fusion_locate_cli") {
        return;
    }
    let scene = scene();
    let rig = scene.rig;
    let (target, bystander) = crops();
    let target_at = Placement::at_bearing(&rig, 3.0, -0.08);
    let dir = tempfile::tempdir().expect("temp dir");

    // Template from a frame with the target alone.
    let alone = render_jpeg(&scene, &[(&target, target_at)]);
    let (alone_left, _) = decode_pair(&alone);
    let mut pose = PosePipeline::new(&PoseConfig::default()).expect("pose");
    let people = pose.detect(&alone_left).expect("detect").people;
    let enrolment = ident::enroll(
        &alone_left,
        &people,
        &PartIndices::coco18(),
        PersonChoice::LargestCentral,
        &IdentConfig::default(),
        "fusion_locate_cli",
        ENROLLED_UNIX_NS,
    )
    .expect("enrol");
    let template = dir.path().join("target.json");
    enrolment.template.save(&template).expect("save template");

    // The pair to locate: the bystander nearer, off to the other side.
    let pair = render_jpeg(
        &scene,
        &[
            (&target, target_at),
            (&bystander, Placement::at_bearing(&rig, 2.2, 0.25)),
        ],
    );
    let (left, right) = (dir.path().join("l.jpg"), dir.path().join("r.jpg"));
    std::fs::write(&left, &pair.0).expect("write");
    std::fs::write(&right, &pair.1).expect("write");

    for method in ["keypoints", "centre"] {
        let output = Command::new(env!("CARGO_BIN_EXE_perception-server"))
            .arg("locate")
            .arg("--left")
            .arg(&left)
            .arg("--right")
            .arg(&right)
            .arg("--template")
            .arg(&template)
            .args(["--method", method, "--json"])
            .output()
            .expect("run locate");
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert!(
            output.status.success(),
            "{stdout}{}",
            String::from_utf8_lossy(&output.stderr)
        );
        println!("{method}: {stdout}");
        let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON");
        for key in [
            "found",
            "range_m",
            "bearing_deg",
            "sigma_range_m",
            "disparity_px",
            "similarity",
            "method",
        ] {
            assert!(v.get(key).is_some(), "{key} missing from {v}");
        }
        assert_eq!(v["found"], true, "{v}");
        assert_eq!(v["method"], method);
        let range = v["range_m"].as_f64().expect("range");
        let bearing = v["bearing_deg"].as_f64().expect("bearing");
        // The target, not the bystander (at +14 deg, 2.2 m).
        assert!(bearing < 0.0, "bearing {bearing} deg: the bystander?");
        if method == "keypoints" {
            assert!((range - 3.0).abs() / 3.0 < 0.03, "range {range} m");
            let disparity = v["disparity_px"].as_f64().expect("disparity");
            assert!(
                (disparity - rig.disparity_px_at(3.0)).abs() < 0.6,
                "{disparity}"
            );
        }
    }
}

#[test]
fn locate_says_not_found_when_the_target_is_absent() {
    if common_scene::skip("fusion_locate_cli") {
        return;
    }
    let scene = scene();
    let rig = scene.rig;
    let (target, bystander) = crops();
    let dir = tempfile::tempdir().expect("temp dir");
    let alone = render_jpeg(&scene, &[(&target, Placement::at_bearing(&rig, 3.0, 0.0))]);
    let (alone_left, _) = decode_pair(&alone);
    let mut pose = PosePipeline::new(&PoseConfig::default()).expect("pose");
    let people = pose.detect(&alone_left).expect("detect").people;
    let enrolment = ident::enroll(
        &alone_left,
        &people,
        &PartIndices::coco18(),
        PersonChoice::LargestCentral,
        &IdentConfig::default(),
        "fusion_locate_cli",
        ENROLLED_UNIX_NS,
    )
    .expect("enrol");
    let template = dir.path().join("target.json");
    enrolment.template.save(&template).expect("save template");
    let pair = render_jpeg(
        &scene,
        &[(&bystander, Placement::at_bearing(&rig, 3.0, 0.0))],
    );
    let (left, right) = (dir.path().join("l.jpg"), dir.path().join("r.jpg"));
    std::fs::write(&left, &pair.0).expect("write");
    std::fs::write(&right, &pair.1).expect("write");
    let output = Command::new(env!("CARGO_BIN_EXE_perception-server"))
        .arg("locate")
        .arg("--left")
        .arg(&left)
        .arg("--right")
        .arg(&right)
        .arg("--template")
        .arg(&template)
        .arg("--json")
        .output()
        .expect("run locate");
    assert!(output.status.success());
    let v: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&output.stdout).trim()).expect("JSON");
    assert_eq!(v["found"], false, "{v}");
    assert!(
        v["reason"]
            .as_str()
            .is_some_and(|r| r.contains("identified")),
        "{v}"
    );
}
