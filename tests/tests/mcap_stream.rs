//! `perception-server report` streams a recording instead of reading it
//! whole (issue 17, item 16): on a generated 400 MB recording (2 000 stereo
//! frames of two 75 KB images each, written by the recorder's own writer)
//! the real process's peak resident memory stays under 160 MiB, less than
//! half the file. Before the fix the file was read into memory whole, so
//! the peak was above the file's size. The peak is read from the child's
//! `/proc/<pid>/status` (`VmHWM`, the high-water mark) while it runs.
//!
//! Needs the workspace binaries (`cargo build --workspace --bins`); no model.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::io::Read as _;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use e2e_tests::{workspace_binary, KillOnDrop};
use perception_server::recording::McapWriter;
use sf_shared::wire::{AnyMessage, CameraSettings, StereoFrame, StereoImages};

const FRAMES: u64 = 2_000;
const IMAGE_BYTES: usize = 75_000;
const PEAK_RSS_BOUND_KIB: u64 = 160 * 1024;

fn write_recording(path: &Path) {
    // Incompressible-looking bytes (a JPEG's entropy-coded data is); the
    // report never decodes them.
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut image = vec![0u8; IMAGE_BYTES];
    for byte in image.iter_mut() {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        *byte = state as u8;
    }
    image[..2].copy_from_slice(&[0xFF, 0xD8]);
    let mut writer = McapWriter::create(path).expect("create recording");
    let t0 = 1_700_000_000_000_000_000u64;
    for sequence in 1..=FRAMES {
        let capture_ns = t0 + sequence * 66_666_667;
        let frame = StereoFrame {
            robot_id: "r-big".into(),
            run_id: 1,
            sequence,
            left_capture_ns: capture_ns,
            right_capture_ns: capture_ns + 1_000_000,
            camera: CameraSettings {
                width_px: 640,
                height_px: 480,
                frame_rate_hz: 15.0,
                jpeg_quality: 80,
                exposure: None,
            },
            images: StereoImages::Pair {
                left_jpeg: image.clone(),
                right_jpeg: image.clone(),
            },
        };
        writer
            .write_message(
                "follow/r-big/stereo",
                &AnyMessage::StereoFrame(frame),
                capture_ns + 5_000_000,
            )
            .expect("write frame");
    }
    writer.finish().expect("finish recording");
}

/// `VmHWM` of a live process, KiB.
fn peak_rss_kib(pid: u32) -> Option<u64> {
    sf_shared::proc_memory::process_kib(Some(pid), sf_shared::proc_memory::PEAK_RESIDENT)
}

#[test]
fn report_streams_a_recording_larger_than_its_memory_bound() {
    let bin = workspace_binary("perception-server");
    assert!(
        bin.is_file(),
        "{} missing: build the workspace binaries first (`cargo build --workspace --bins`)",
        bin.display()
    );
    let dir = tempfile::tempdir().expect("temp dir");
    let recording = dir.path().join("big.mcap");
    write_recording(&recording);
    let size = std::fs::metadata(&recording).expect("metadata").len();
    assert!(
        size > 2 * PEAK_RSS_BOUND_KIB * 1024,
        "the recording ({size} bytes) must be over twice the bound"
    );

    let mut child = KillOnDrop(
        Command::new(&bin)
            .arg("report")
            .arg(&recording)
            .args(["--json", "--out"])
            .arg(dir.path().join("big.png"))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start report"),
    );
    let pid = child.0.id();
    let mut peak_kib = 0;
    let deadline = Instant::now() + Duration::from_secs(300);
    let status = loop {
        if let Some(kib) = peak_rss_kib(pid) {
            peak_kib = peak_kib.max(kib);
        }
        if let Some(status) = child.0.try_wait().expect("try_wait") {
            break status;
        }
        assert!(
            Instant::now() < deadline,
            "report still running after 300 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let (mut stdout, mut stderr) = (String::new(), String::new());
    if let Some(mut pipe) = child.0.stdout.take() {
        pipe.read_to_string(&mut stdout).expect("stdout");
    }
    if let Some(mut pipe) = child.0.stderr.take() {
        pipe.read_to_string(&mut stderr).expect("stderr");
    }
    assert!(status.success(), "report failed: {stderr}\n{stdout}");
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON summary");
    assert_eq!(summary["frames"], serde_json::json!(FRAMES), "{summary}");
    println!(
        "recording {:.0} MB, report peak RSS {:.0} MiB (bound {} MiB)",
        size as f64 / 1e6,
        peak_kib as f64 / 1024.0,
        PEAK_RSS_BOUND_KIB / 1024
    );
    assert!(peak_kib > 0, "no RSS sample read");
    assert!(
        peak_kib < PEAK_RSS_BOUND_KIB,
        "peak RSS {peak_kib} KiB over the {PEAK_RSS_BOUND_KIB} KiB bound for a {size}-byte file"
    );
}
