//! `perception-server detect` as a user runs it: JSON shape, drawing,
//! video frames, and one-line errors with exit status 2. Needs
//! `bash deploy/setup.sh`.

mod common;

use std::process::{Command, Output};

use opencv::prelude::*;

fn detect(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_perception-server"))
        .arg("detect")
        .args(args)
        .output()
        .expect("run perception-server")
}

fn path_str(name: &str) -> String {
    common::real_image(name).to_string_lossy().to_string()
}

fn assert_fails_with(output: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "stderr: {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.contains(needle), "{stderr:?} lacks {needle:?}");
}

#[test]
fn json_has_the_documented_shape() {
    let output = detect(&["--json", &path_str("messi5.jpg")]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("one JSON object");
    assert_eq!(json["width"], 548);
    assert_eq!(json["height"], 342);
    let people = json["people"].as_array().expect("people");
    assert!(people.len() >= 2);
    for person in people {
        assert!(person["score"].as_f64().expect("score") > 0.0);
        let bbox = person["bbox"].as_array().expect("bbox");
        assert_eq!(bbox.len(), 4);
        let keypoints = person["keypoints"].as_array().expect("keypoints");
        assert_eq!(keypoints.len(), 18);
        for k in keypoints {
            assert!(
                k.is_null() || k.as_array().is_some_and(|a| a.len() == 3),
                "{k}"
            );
        }
    }
    let timing = &json["timing_ms"];
    for stage in ["preprocess", "inference", "decode", "total"] {
        assert!(timing[stage].as_f64().expect(stage) >= 0.0);
    }
    let sum: f64 = ["preprocess", "inference", "decode"]
        .iter()
        .map(|s| timing[*s].as_f64().unwrap_or(0.0))
        .sum();
    assert!(timing["total"].as_f64().unwrap_or(0.0) >= sum * 0.99);
}

#[test]
fn draw_writes_the_image_with_skeletons() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("drawn.png");
    let input = path_str("basketball1.png");
    let output = detect(&[&input, "--draw", &out.to_string_lossy()]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let summary = String::from_utf8_lossy(&output.stdout);
    assert!(summary.contains("people"), "{summary}");
    let drawn = common::read_bgr(&out);
    let original = common::read_bgr(std::path::Path::new(&input));
    assert_eq!(
        (drawn.cols(), drawn.rows()),
        (original.cols(), original.rows())
    );
    let mut diff = opencv::core::Mat::default();
    opencv::core::absdiff(&drawn, &original, &mut diff).expect("absdiff");
    let gray = {
        let mut g = opencv::core::Mat::default();
        opencv::imgproc::cvt_color_def(&diff, &mut g, opencv::imgproc::COLOR_BGR2GRAY)
            .expect("gray");
        g
    };
    let changed = opencv::core::count_non_zero(&gray).expect("count");
    assert!(changed > 500, "only {changed} pixels changed");
}

#[test]
fn a_video_frame_can_be_named() {
    let spec = format!("{}:200", path_str("vtest.avi"));
    let output = detect(&["--json", &spec]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("json");
    assert_eq!(
        (json["width"].as_u64(), json["height"].as_u64()),
        (Some(768), Some(576))
    );
    assert!(json["people"].as_array().expect("people").len() >= 3);
}

#[test]
fn a_missing_file_fails_in_one_line() {
    assert_fails_with(
        &detect(&["/nonexistent/photo.png"]),
        "/nonexistent/photo.png",
    );
}

#[test]
fn an_undecodable_image_fails_in_one_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    let junk = dir.path().join("junk.png");
    std::fs::write(&junk, b"this is not a PNG").expect("write");
    assert_fails_with(&detect(&[&junk.to_string_lossy()]), "cannot decode");
}

#[test]
fn a_frame_past_the_end_fails_in_one_line() {
    let spec = format!("{}:100000", path_str("vtest.avi"));
    assert_fails_with(&detect(&[&spec]), "past the end");
}

#[test]
fn a_wrong_model_fails_in_one_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    let junk = dir.path().join("not-a-model.onnx");
    std::fs::write(&junk, b"garbage").expect("write");
    let image = path_str("messi5.jpg");
    assert_fails_with(
        &detect(&["--model", &junk.to_string_lossy(), &image]),
        "not-a-model.onnx",
    );
    assert_fails_with(
        &detect(&["--model", "/nonexistent/m.onnx", &image]),
        "/nonexistent/m.onnx",
    );
}

#[test]
fn the_cmu_decoder_is_selectable_and_finds_the_same_people() {
    let image = path_str("basketball1.png");
    let people = |decode: &str| {
        let output = detect(&["--json", "--decode", decode, &image]);
        assert!(
            output.status.success(),
            "{decode}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("json");
        json["people"].as_array().expect("people").clone()
    };
    let tf_pose = people("tf-pose");
    let cmu = people("cmu");
    assert!(!cmu.is_empty());
    // The man on the left is the best-found person in both modes, within a
    // few pixels: CMU mode refines peaks to sub-pixel centroids.
    let best = |people: &[serde_json::Value]| {
        people
            .iter()
            .max_by_key(|p| {
                p["keypoints"]
                    .as_array()
                    .map_or(0, |k| k.iter().filter(|k| !k.is_null()).count())
            })
            .map(|p| p["bbox"].clone())
            .expect("someone")
    };
    let (a, b) = (best(&tf_pose), best(&cmu));
    for i in 0..4 {
        let (x, y) = (a[i].as_f64().unwrap_or(0.0), b[i].as_f64().unwrap_or(-1e9));
        assert!((x - y).abs() < 12.0, "bbox {a} vs {b}");
    }
}

#[test]
fn an_unknown_decoder_preset_is_refused() {
    let output = detect(&["--decode", "fastest", &path_str("messi5.jpg")]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("fastest"), "{stderr}");
}
