//! Helpers for the end-to-end tests: locating the workspace's binaries and
//! the real test images that `deploy/setup.sh` installs, and child processes
//! that cannot outlive a failed test.

use std::path::{Path, PathBuf};
use std::process::Child;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Debian's opencv-doc sample data (real images and video).
pub const OPENCV_SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

/// The real backdrop the server tests composite people onto (opencv-doc).
pub const BACKGROUND: &str = "/usr/share/doc/opencv-doc/examples/data/building.jpg";

/// What a test that runs the real network on composited real people needs
/// and lacks: the model, ONNX Runtime's path, the person photo and
/// [`BACKGROUND`]. Such a test skips loudly, naming these, when any is missing.
pub fn missing_model_inputs() -> Vec<PathBuf> {
    let root = workspace_root();
    [
        root.join("models/openpose-mobilenet-thin.onnx"),
        root.join("models/onnxruntime.path"),
        root.join("test-data/bus.jpg"),
        PathBuf::from(BACKGROUND),
    ]
    .into_iter()
    .filter(|p| !p.is_file())
    .collect()
}

/// A spawned process that is killed and reaped when dropped, so a failing
/// test leaves no server or router behind.
#[derive(Debug)]
pub struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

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
