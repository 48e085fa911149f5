//! Crops of many input sizes run in the full frame's one ONNX Runtime
//! session: the process's memory stays put however many sizes it meets
//! (one session per size grew the server by ~140 MiB in a 75 s soak), and
//! a whole frame after crops finds exactly what it found before them.
//! One test in its own binary, so no other test's memory is counted.

mod common_scene;

use perception_server::fastpath::{CropDetector, CropPlan, FastPathConfig};
use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use sf_test_kit::stereo::Placement;

use common_scene::{crops, decode_pair, render_jpeg, scene};

/// Resident memory of this process, KiB.
fn rss_kb() -> u64 {
    sf_shared::proc_memory::process_kib(None, sf_shared::proc_memory::RESIDENT)
        .expect("VmRSS in /proc/self/status")
}

/// A crop centred in a 640x480 view at the full frame's scale per axis
/// for network input `input_px`.
fn centred_plan(input_px: (u32, u32), full_input_px: (u32, u32)) -> CropPlan {
    let w = (f64::from(input_px.0) * 640.0 / f64::from(full_input_px.0)).round() as i32;
    let h = (f64::from(input_px.1) * 480.0 / f64::from(full_input_px.1)).round() as i32;
    let (w, h) = (w.min(640), h.min(480));
    CropPlan {
        rect_px: [(640 - w) / 2, (480 - h) / 2, w, h],
        input_px,
    }
}

#[test]
fn crops_of_many_sizes_share_one_session_and_leave_it_at_the_full_frame() {
    if common_scene::skip("crop_memory") {
        return;
    }
    let scene = scene();
    let (target, _) = crops();
    let at = Placement::at_bearing(&scene.rig, 2.5, 0.0);
    let (left, _) = decode_pair(&render_jpeg(&scene, &[(&target, at)]));
    let base = PoseConfig::default();
    let mut pose = PosePipeline::new(&base).expect("pose");
    let mut crops = CropDetector::new(&base, FastPathConfig::default()).expect("crops");
    let full_input_px = crops.full_input_px();
    let before = pose.detect(&left).expect("full frame").people;
    assert!(!before.is_empty(), "nobody found in the full frame");

    // 30 distinct sizes on the 32 px step, small to nearly full.
    let sizes: Vec<(u32, u32)> = (0..30)
        .map(|i| (96 + 32 * (i % 10), 96 + 32 * (i / 10 + i % 3)))
        .collect();
    let mut distinct = sizes.clone();
    distinct.sort_unstable();
    distinct.dedup();
    assert_eq!(distinct.len(), sizes.len(), "{sizes:?}");
    let run_all = |pose: &mut PosePipeline, crops: &mut CropDetector| {
        for &size in &sizes {
            let plan = centred_plan(size, full_input_px);
            crops.detect(pose, &left, &plan).expect("crop");
        }
    };
    let warm_kb = rss_kb();
    // Three rounds over every size (the arena and ONNX Runtime's per-shape
    // plans settle), then six more that must not grow it.
    for _ in 0..3 {
        run_all(&mut pose, &mut crops);
    }
    let settled_kb = rss_kb();
    for _ in 0..6 {
        run_all(&mut pose, &mut crops);
    }
    let final_kb = rss_kb();
    let mib = |kb: u64| kb as f64 / 1024.0;
    eprintln!(
        "crop_memory: RSS {:.1} MiB after the full frame, {:.1} after 3 rounds of 30 crop sizes, {:.1} after 6 more",
        mib(warm_kb),
        mib(settled_kb),
        mib(final_kb)
    );
    assert_eq!(crops.input_sizes().len(), sizes.len());
    // A session per size costs tens of MiB each; the one session's arena
    // is already sized by the full frame, the largest input.
    assert!(
        settled_kb.saturating_sub(warm_kb) < 96 * 1024,
        "30 crop sizes grew RSS by {:.1} MiB",
        mib(settled_kb.saturating_sub(warm_kb))
    );
    assert!(
        final_kb.saturating_sub(settled_kb) < 8 * 1024,
        "sizes already met grew RSS by {:.1} MiB",
        mib(final_kb.saturating_sub(settled_kb))
    );
    // The pipeline is back at the full frame's input: the same people,
    // to the pixel.
    let after = pose.detect(&left).expect("full frame after crops").people;
    assert_eq!(before, after);
}
