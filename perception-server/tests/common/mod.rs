//! Shared helpers of the real-image tests: where setup puts the images.

#![allow(dead_code)] // each test binary uses a different subset

use std::path::{Path, PathBuf};

/// Debian's opencv-doc sample data.
pub const OPENCV_SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

pub use sf_shared::test_support::{missing_files, require_inputs, workspace_root, SETUP};

/// The model file setup installs.
pub const MODEL: &str = "models/openpose-mobilenet-thin.onnx";

/// Whether [`MODEL`] is there; when not, `test` fails in CI (and under
/// `deploy/test.sh`) or prints a loud SKIP (see `sf_shared::test_support`).
pub fn model_present(test: &str) -> bool {
    require_inputs(test, &missing_files([workspace_root().join(MODEL)]), SETUP)
}

/// A real test image from opencv-doc or the git-ignored `test-data/`;
/// panics naming the setup step when it is missing (a missing image is a
/// failure, not a skip: setup is part of the test command).
pub fn real_image(name: &str) -> PathBuf {
    let candidates = [
        Path::new(OPENCV_SAMPLES).join(name),
        workspace_root().join("test-data").join(name),
    ];
    candidates
        .iter()
        .find(|c| c.is_file())
        .cloned()
        .unwrap_or_else(|| {
            panic!("test image {name} not found in {candidates:?}: run `bash deploy/setup.sh`")
        })
}

/// Reads an image as 8-bit BGR.
pub fn read_bgr(path: &Path) -> opencv::core::Mat {
    let image = opencv::imgcodecs::imread(path, opencv::imgcodecs::IMREAD_COLOR).expect("imread");
    assert!(
        opencv::prelude::MatTraitConst::cols(&image) > 0,
        "{} did not decode",
        path.display()
    );
    image
}
