//! `perception-server enroll` and `identify` as a user runs them: the
//! template file, the printed decision, and one-line errors with exit
//! status 2. Needs the model from `bash deploy/setup.sh` (SKIP without it).

mod common;

use std::path::Path;
use std::process::{Command, Output};

fn run(command: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_perception-server"))
        .arg(command)
        .args(args)
        .output()
        .expect("run perception-server")
}

fn image(name: &str) -> String {
    common::real_image(name).to_string_lossy().to_string()
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).to_string()
}

fn assert_fails_with(output: &Output, needle: &str) {
    let text = stderr(output);
    assert_eq!(output.status.code(), Some(2), "stderr: {text}");
    assert_eq!(text.trim_end().lines().count(), 1, "one line: {text}");
    assert!(text.contains(needle), "{text:?} lacks {needle:?}");
}

fn enroll(args: &[&str], out: &Path) -> Output {
    let out = out.to_string_lossy().to_string();
    let mut all: Vec<&str> = args.to_vec();
    all.extend(["--out", &out]);
    run("enroll", &all)
}

#[test]
fn enroll_then_identify_finds_the_enrolled_person() {
    if !common::model_present("enroll_then_identify_finds_the_enrolled_person") {
        return;
    }
    let dir = tempfile::tempdir().expect("dir");
    let template = dir.path().join("t.json");
    let bus = image("bus.jpg");
    let output = enroll(&["--image", &bus, "--person", "1"], &template);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(String::from_utf8_lossy(&output.stdout).contains("enrolled person 1"));

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&template).expect("template written"))
            .expect("template is JSON");
    assert_eq!(json["format"], "stereo-follow/ident-template");
    assert_eq!(json["version"], 1);
    assert_eq!(json["source"]["person_index"], 1);
    assert_eq!(json["source"]["chosen_by"]["index"], 1);
    assert!(json["config"]["accept_threshold"].is_number());
    assert!(json["created_utc"]
        .as_str()
        .is_some_and(|t| t.ends_with('Z')));

    let template_arg = template.to_string_lossy().to_string();
    let output = run(
        "identify",
        &["--image", &bus, "--template", &template_arg, "--json"],
    );
    assert!(output.status.success(), "{}", stderr(&output));
    let report: serde_json::Value =
        serde_json::from_slice(&output.stdout).expect("one JSON object");
    assert_eq!(report["verdict"], "target");
    assert_eq!(report["decision"]["best"], 1);
    let people = report["people"].as_array().expect("people");
    assert!(people.len() >= 2);
    assert_eq!(people[1]["target"], true);
    let threshold = report["accept_threshold"].as_f64().expect("threshold");
    for (i, person) in people.iter().enumerate() {
        if i != 1 {
            assert_eq!(person["target"], false);
            assert!(person["similarity"].as_f64().is_none_or(|s| s < threshold));
        }
    }

    // The text form names the decision.
    let output = run("identify", &["--image", &bus, "--template", &template_arg]);
    assert!(output.status.success(), "{}", stderr(&output));
    assert!(String::from_utf8_lossy(&output.stdout).contains("decision: target is person 1"));
}

#[test]
fn a_grey_image_says_no_colour_information() {
    if !common::model_present("a_grey_image_says_no_colour_information") {
        return;
    }
    let dir = tempfile::tempdir().expect("dir");
    let template = dir.path().join("t.json");
    let grey = image("basketball1.png");
    assert_fails_with(
        &enroll(&["--image", &grey], &template),
        "no colour information",
    );
    assert!(!template.exists());

    let output = enroll(&["--image", &image("messi5.jpg")], &template);
    assert!(output.status.success(), "{}", stderr(&output));
    let template_arg = template.to_string_lossy().to_string();
    let output = run(
        "identify",
        &["--image", &grey, "--template", &template_arg, "--json"],
    );
    assert!(output.status.success(), "{}", stderr(&output));
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).expect("JSON");
    assert_eq!(report["verdict"], "no_colour");
    assert!(report["people"]
        .as_array()
        .expect("people")
        .iter()
        .all(|p| p["status"] == "no_colour"
            || p["status"] == "no_region"
            || p["status"] == "too_small"));
}

#[test]
fn bad_inputs_fail_with_one_line() {
    if !common::model_present("bad_inputs_fail_with_one_line") {
        return;
    }
    let dir = tempfile::tempdir().expect("dir");
    let template = dir.path().join("t.json");
    let bus = image("bus.jpg");
    assert_fails_with(
        &enroll(&["--image", &bus, "--person", "99"], &template),
        "person 99 was asked for",
    );
    let junk = dir.path().join("junk.json");
    std::fs::write(&junk, "{\"format\": \"something\"}").expect("write");
    let junk_arg = junk.to_string_lossy().to_string();
    assert_fails_with(
        &run("identify", &["--image", &bus, "--template", &junk_arg]),
        "expected \"stereo-follow/ident-template\"",
    );
    let missing = dir.path().join("none.json").to_string_lossy().to_string();
    assert_fails_with(
        &run("identify", &["--image", &bus, "--template", &missing]),
        "No such file",
    );
}
