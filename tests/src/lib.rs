//! Helpers for the end-to-end tests: locating the workspace's binaries and
//! the real test images that `deploy/setup.sh` installs.

use std::path::{Path, PathBuf};

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Debian's opencv-doc sample data (real images and video).
pub const OPENCV_SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

/// A real test image: from opencv-doc, or from the project's git-ignored
/// `test-data/` that setup fills. Panics with a message naming the setup
/// step when it is missing, so a test never silently passes without data.
pub fn real_image(name: &str) -> PathBuf {
    let candidates = [
        Path::new(OPENCV_SAMPLES).join(name),
        workspace_root().join("test-data").join(name),
    ];
    for candidate in &candidates {
        if candidate.is_file() {
            return candidate.clone();
        }
    }
    panic!(
        "test image {name} not found in {candidates:?}: run `bash deploy/setup.sh` (it installs opencv-doc and test-data/)"
    );
}

/// Path of a binary built from this workspace, in the same profile as the test.
pub fn workspace_binary(name: &str) -> PathBuf {
    // Integration tests live in target/<profile>/deps; binaries one level up.
    let exe = std::env::current_exe().unwrap_or_default();
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_default();
    dir.join(name)
}
