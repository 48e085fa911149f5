//! Capture + JPEG encoding cost per 640x480 stereo pair (issue 7 budget:
//! under 20 % of one core at 15 Hz, i.e. under 13.3 ms of CPU per pair).
//!
//! For each source it reads `--pairs` pairs (default 150, ten seconds'
//! worth at 15 Hz) as fast as it can, and measures with getrusage the CPU
//! time of the whole process (OpenCV's worker threads included) for capture
//! alone and for capture plus encoding of both images into one StereoFrame.
//! `--paced` also runs the real capture loop at 15 Hz for `--seconds` and
//! reports the process's CPU share over that time.
//!
//! ```text
//! cargo bench -p robot-agent --bench capture --profile dev -- [--pairs N] [--quality Q] [--paced] [--seconds S]
//! ```
//!
//! Sources: the OpenCV sample stereo pairs (left01..14.jpg / right01..14.jpg,
//! decoded from disk for every pair as a webcam's MJPEG stream would be) and
//! vtest.avi played as both eyes (768x576 decoded and resized), both
//! installed by deploy/setup.sh. A missing one prints SKIP.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use nix::sys::resource::{getrusage, UsageWho};
use robot_agent::capture::sources::{ImageFolderPair, VideoFilePair};
use robot_agent::capture::stream::{run_loop, FrameSink};
use robot_agent::capture::{CaptureConfig, CaptureStats, JpegEncoder, SourceKind, StereoSource};
use sf_shared::pairing::encode_for_transport;

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";
const RATE_HZ: f64 = 15.0;

fn cpu_ns() -> u64 {
    let Ok(usage) = getrusage(UsageWho::RUSAGE_SELF) else {
        return 0;
    };
    let ns = |tv: nix::sys::time::TimeVal| {
        u64::try_from(tv.tv_sec()).unwrap_or(0) * 1_000_000_000
            + u64::try_from(tv.tv_usec()).unwrap_or(0) * 1_000
    };
    ns(usage.user_time()) + ns(usage.system_time())
}

struct Args {
    pairs: usize,
    quality: u8,
    paced: bool,
    seconds: f64,
}

fn parse_args() -> Args {
    let mut args = Args {
        pairs: 150,
        quality: 80,
        paced: false,
        seconds: 10.0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--pairs" => args.pairs = it.next().and_then(|v| v.parse().ok()).unwrap_or(args.pairs),
            "--quality" => {
                args.quality = it
                    .next()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(args.quality)
            }
            "--seconds" => {
                args.seconds = it
                    .next()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(args.seconds)
            }
            "--paced" => args.paced = true,
            _ => {} // `--bench` and friends from cargo
        }
    }
    args
}

fn folder_config(quality: u8) -> CaptureConfig {
    CaptureConfig {
        source: SourceKind::ImageFolders,
        left: Some(PathBuf::from(DATA)),
        right: Some(PathBuf::from(DATA)),
        left_prefix: "left".into(),
        right_prefix: "right".into(),
        loop_playback: true,
        jpeg_quality: quality,
        ..CaptureConfig::default()
    }
}

fn video_config(quality: u8) -> CaptureConfig {
    let video = PathBuf::from(DATA).join("vtest.avi");
    CaptureConfig {
        source: SourceKind::VideoFiles,
        left: Some(video.clone()),
        right: Some(video),
        loop_playback: true,
        jpeg_quality: quality,
        ..CaptureConfig::default()
    }
}

fn open(cfg: &CaptureConfig) -> Result<Box<dyn StereoSource>, String> {
    match cfg.source {
        SourceKind::ImageFolders => ImageFolderPair::open(cfg)
            .map(|s| Box::new(s) as Box<dyn StereoSource>)
            .map_err(|e| e.to_string()),
        SourceKind::VideoFiles => VideoFilePair::open(cfg)
            .map(|s| Box::new(s) as Box<dyn StereoSource>)
            .map_err(|e| e.to_string()),
        _ => Err("not benchmarked".into()),
    }
}

struct Row {
    name: String,
    capture_cpu_ms: f64,
    total_cpu_ms: f64,
    wall_ms: f64,
    jpeg_kib: f64,
    max_skew_ms: f64,
}

fn measure(name: &str, cfg: &CaptureConfig, pairs: usize) -> Result<Row, String> {
    // Capture only (what the agent does while nobody subscribes).
    let mut source = open(cfg)?;
    source.next_pair().map_err(|e| e.to_string())?; // warm-up: open, first decode
    let cpu0 = cpu_ns();
    for _ in 0..pairs {
        source.next_pair().map_err(|e| e.to_string())?;
    }
    let capture_cpu_ns = cpu_ns() - cpu0;

    // Capture + encode + wire encoding, as published.
    let mut source = open(cfg)?;
    source.next_pair().map_err(|e| e.to_string())?;
    let mut encoder = JpegEncoder::new(cfg.jpeg_quality);
    let camera = cfg.camera_settings();
    let mut jpeg_bytes = 0usize;
    let mut max_skew_ns = 0u64;
    let wall0 = Instant::now();
    let cpu0 = cpu_ns();
    for sequence in 0..pairs {
        let pair = source.next_pair().map_err(|e| e.to_string())?;
        max_skew_ns = max_skew_ns.max(pair.left_capture_ns.abs_diff(pair.right_capture_ns));
        let frame = encoder
            .encode_pair("bench", sequence as u64, &pair, &camera)
            .map_err(|e| e.to_string())?;
        jpeg_bytes += frame.images.jpeg_bytes();
        let out = encode_for_transport(frame, cfg.max_message_bytes);
        std::hint::black_box(out.total_bytes());
    }
    let total_cpu_ns = cpu_ns() - cpu0;
    let wall = wall0.elapsed();
    let n = pairs as f64;
    Ok(Row {
        name: name.to_string(),
        capture_cpu_ms: capture_cpu_ns as f64 / 1e6 / n,
        total_cpu_ms: total_cpu_ns as f64 / 1e6 / n,
        wall_ms: wall.as_secs_f64() * 1e3 / n,
        jpeg_kib: jpeg_bytes as f64 / 1024.0 / n,
        max_skew_ms: max_skew_ns as f64 / 1e6,
    })
}

struct CountingSink;

impl FrameSink for CountingSink {
    fn wants_frames(&self) -> bool {
        true
    }
    fn publish(&mut self, payload: Vec<u8>) -> Result<(), String> {
        std::hint::black_box(payload.len());
        Ok(())
    }
}

/// The real capture loop, paced at 15 Hz, for `seconds`: process CPU share.
fn paced(name: &str, cfg: &CaptureConfig, seconds: f64) -> Result<(), String> {
    let source = open(cfg)?;
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let stats = std::sync::Arc::new(Mutex::new(CaptureStats::default()));
    let cfg2 = cfg.clone();
    let (stop2, stats2) = (stop.clone(), stats.clone());
    let cpu0 = cpu_ns();
    let wall0 = Instant::now();
    let thread = std::thread::Builder::new()
        .name("bench-capture".into())
        .spawn(move || {
            run_loop(
                "bench",
                &cfg2,
                source,
                Box::new(CountingSink),
                &stop2,
                &stats2,
                &robot_agent::agent::SystemClock,
            )
        })
        .map_err(|e| e.to_string())?;
    std::thread::sleep(Duration::from_secs_f64(seconds));
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let _ = thread.join();
    let cpu = (cpu_ns() - cpu0) as f64;
    let wall = wall0.elapsed().as_secs_f64() * 1e9;
    let s = stats.lock().map(|s| s.clone()).unwrap_or_default();
    println!(
        "| {name} (paced {RATE_HZ} Hz, {seconds} s) | {} pairs, {} published | {:.1} % of one core | {:.2} ms CPU/pair |",
        s.pairs,
        s.published,
        100.0 * cpu / wall,
        cpu / 1e6 / s.published.max(1) as f64
    );
    Ok(())
}

fn main() {
    let args = parse_args();
    if !sf_shared::test_support::require_inputs(
        "capture bench",
        &sf_shared::test_support::missing_files([Path::new(DATA).join("left01.jpg")]),
        sf_shared::test_support::SETUP,
    ) {
        return;
    }
    println!(
        "capture + JPEG (quality {}) of 640x480 stereo pairs, {} pairs per source, process CPU via getrusage",
        args.quality, args.pairs
    );
    println!(
        "budget: 20 % of one core at {RATE_HZ} Hz = {:.1} ms CPU per pair",
        200.0 / RATE_HZ
    );
    println!();
    println!("| source | capture CPU ms/pair | capture+encode CPU ms/pair | % of one core at 15 Hz | wall ms/pair | JPEG KiB/pair | max L/R skew ms |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    let sources = [
        (
            "image folders (left/right*.jpg)",
            folder_config(args.quality),
        ),
        (
            "video files (vtest.avi x2, resized)",
            video_config(args.quality),
        ),
    ];
    for (name, cfg) in &sources {
        match measure(name, cfg, args.pairs) {
            Ok(r) => println!(
                "| {} | {:.2} | {:.2} | {:.1} | {:.2} | {:.1} | {:.2} |",
                r.name,
                r.capture_cpu_ms,
                r.total_cpu_ms,
                r.total_cpu_ms * RATE_HZ / 10.0,
                r.wall_ms,
                r.jpeg_kib,
                r.max_skew_ms
            ),
            Err(e) => println!("| {name} | SKIP: {e} | | | | | |"),
        }
    }
    if args.paced {
        println!();
        for (name, cfg) in &sources {
            if let Err(e) = paced(name, cfg, args.seconds) {
                println!("| {name} | SKIP: {e} |");
            }
        }
    }
}
