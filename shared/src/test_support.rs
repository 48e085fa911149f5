//! Helpers for the workspace's tests (feature `test-support`): where the
//! workspace is, and one rule for inputs a test cannot run without.
//!
//! A test whose input (the model, ONNX Runtime, a real image, a built
//! binary, a tool) is missing calls [`require_inputs`]. When inputs are
//! required (`CI=true`, or `SF_REQUIRE_INPUTS=1`, which `deploy/test.sh`
//! sets) it panics naming the input and how to get it, so a test command
//! never passes with a skip; otherwise (a developer's `cargo test`, or an
//! explicit `SF_REQUIRE_INPUTS=0`) it prints a loud `SKIP:` line and the
//! test returns early.

use std::path::{Path, PathBuf};

use crate::wire::{ControllerState, Pose2D, RobotStatus, Twist2D};

/// The status of a healthy robot that is following while at rest at the
/// origin: the one status fixture; tests change fields with `..`.
pub fn robot_status(robot_id: &str) -> RobotStatus {
    RobotStatus {
        robot_id: robot_id.into(),
        run_id: 1,
        stamp_ns: 1,
        pose: Pose2D::default(),
        velocity: Twist2D::default(),
        commanded: Twist2D::default(),
        battery_v: 12.5,
        stall_left: false,
        stall_right: false,
        bumpers: 0,
        motors_enabled: true,
        hardware_estop: false,
        link_up: true,
        controller: ControllerState::Following,
        stop_reason: None,
    }
}

/// The workspace root (this crate lives in `shared/` directly below it).
pub fn workspace_root() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest).to_path_buf()
}

/// Whether a missing input fails the test: `SF_REQUIRE_INPUTS=1` (or
/// `true`) says yes and `0` (or `false`) no; unset, `CI=true` decides.
pub fn inputs_required() -> bool {
    decide(
        std::env::var("SF_REQUIRE_INPUTS").ok().as_deref(),
        std::env::var("CI").ok().as_deref(),
    )
}

fn decide(require: Option<&str>, ci: Option<&str>) -> bool {
    match require.map(str::trim) {
        Some("1" | "true" | "yes") => true,
        Some("0" | "false" | "no") => false,
        _ => ci.is_some_and(|v| v.trim() == "true" || v.trim() == "1"),
    }
}

/// `true` when `test` may run: nothing of `missing` is missing. Otherwise,
/// with inputs required it panics; without, it prints
/// `SKIP: <test>: missing <...> (<how>)` and returns `false`.
///
/// `how` says how to get them, e.g. "run `bash deploy/setup.sh`".
pub fn require_inputs(test: &str, missing: &[String], how: &str) -> bool {
    if missing.is_empty() {
        return true;
    }
    let message = format!("{test}: missing {} ({how})", missing.join(", "));
    if inputs_required() {
        panic!(
            "{message}; inputs are required here (CI=true or SF_REQUIRE_INPUTS=1; \
             a developer may opt out with SF_REQUIRE_INPUTS=0)"
        );
    }
    eprintln!("SKIP: {message}");
    false
}

/// [`require_inputs`] for one file: `Some(path)` when it exists.
pub fn require_file(test: &str, path: impl AsRef<Path>, how: &str) -> Option<PathBuf> {
    let path = path.as_ref();
    require_inputs(test, &missing_files([path]), how).then(|| path.to_path_buf())
}

/// The paths of `paths` that are not files, as display strings.
pub fn missing_files<P: AsRef<Path>>(paths: impl IntoIterator<Item = P>) -> Vec<String> {
    paths
        .into_iter()
        .filter(|p| !p.as_ref().is_file())
        .map(|p| p.as_ref().display().to_string())
        .collect()
}

/// How to get what `deploy/setup.sh` installs.
pub const SETUP: &str = "run `bash deploy/setup.sh`";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_explicit_switch_wins_and_ci_decides_otherwise() {
        assert!(decide(Some("1"), None));
        assert!(decide(Some("1"), Some("false")));
        assert!(!decide(Some("0"), Some("true")));
        assert!(decide(None, Some("true")));
        assert!(!decide(None, None));
        assert!(!decide(None, Some("")));
        assert!(!decide(Some("maybe"), None));
    }

    #[test]
    fn nothing_missing_runs_and_missing_files_are_named() {
        assert!(require_inputs("t", &[], SETUP));
        let here = workspace_root().join("Cargo.toml");
        let gone = workspace_root().join("no-such-file.onnx");
        assert_eq!(
            missing_files([&here, &gone]),
            vec![gone.display().to_string()]
        );
        assert!(workspace_root().join("shared/Cargo.toml").is_file());
    }
}
