//! The command-line tools refuse an image whose header claims more pixels
//! than `MAX_IMAGE_PIXELS` before decoding it (issue 17, item 8). A 204-byte
//! JPEG whose frame header claims 32000x32000 made `perception-server
//! detect` allocate 3.1 GB and exit 0 after 6 s with a grey image; now the
//! real binary, run under a 1 GiB address-space limit (so an attempt to
//! allocate for the claim would fail instead of succeed), exits with status
//! 2 and says why. `locate` reads its images through the same helper.
//!
//! Needs the workspace binaries (`cargo build --workspace --bins`); no model
//! (the image is read before the network loads).

use std::path::Path;
use std::process::{Command, Output};

use e2e_tests::workspace_binary;

/// SOI, a JFIF APP0 segment, a baseline frame header claiming
/// `width`x`height`, and zero padding to 204 bytes: no image data at all.
fn crafted_jpeg(width: u16, height: u16) -> Vec<u8> {
    let mut bytes = vec![0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10];
    bytes.extend_from_slice(b"JFIF\0\x01\x01\0\0\x01\0\x01\0\0");
    bytes.extend_from_slice(&[0xFF, 0xC0, 0x00, 0x11, 0x08]);
    bytes.extend_from_slice(&height.to_be_bytes());
    bytes.extend_from_slice(&width.to_be_bytes());
    bytes.extend_from_slice(&[3, 1, 0x22, 0, 2, 0x11, 1, 3, 0x11, 1]);
    bytes.resize(204, 0);
    bytes
}

/// Runs the server binary with `args` under a 1 GiB address-space limit.
fn run_bounded(args: &[&str]) -> Output {
    let bin = workspace_binary("perception-server");
    assert!(
        bin.is_file(),
        "{} missing: build the workspace binaries first (`cargo build --workspace --bins`)",
        bin.display()
    );
    Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 1048576 && exec \"$@\"")
        .arg("sh")
        .arg(&bin)
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run perception-server")
}

fn assert_refused(output: &Output, file: &Path) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(
        output.status.code(),
        Some(2),
        "status {:?}; stdout {}; stderr {stderr}",
        output.status,
        String::from_utf8_lossy(&output.stdout)
    );
    assert!(
        stderr.contains("refused before decoding")
            && stderr.contains("32000x32000")
            && stderr.contains(&file.display().to_string()),
        "the message names the file, the claim and the refusal: {stderr}"
    );
}

#[test]
fn detect_refuses_a_204_byte_jpeg_claiming_32000_squared_before_decoding() {
    let dir = tempfile::tempdir().expect("temp dir");
    let file = dir.path().join("huge.jpg");
    let bytes = crafted_jpeg(32000, 32000);
    assert_eq!(bytes.len(), 204);
    std::fs::write(&file, &bytes).expect("write");
    let output = run_bounded(&["detect", file.to_str().expect("utf-8 path")]);
    assert_refused(&output, &file);
}

#[test]
fn locate_refuses_the_same_claim_in_either_image() {
    let dir = tempfile::tempdir().expect("temp dir");
    let huge = dir.path().join("huge.jpg");
    std::fs::write(&huge, crafted_jpeg(32000, 32000)).expect("write");
    let template = dir.path().join("t.json");
    std::fs::write(&template, "{}").expect("write");
    let output = run_bounded(&[
        "locate",
        "--left",
        huge.to_str().expect("utf-8"),
        "--right",
        huge.to_str().expect("utf-8"),
        "--template",
        template.to_str().expect("utf-8"),
    ]);
    assert_refused(&output, &huge);
}
