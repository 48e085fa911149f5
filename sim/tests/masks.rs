//! The shipped cut-outs: every built-in appearance's mask (made by
//! `sf-sim masks`) covers a plausible part of its crop, holds the skeleton
//! it was seeded with, and the real pose network, run on the cut-out alone
//! over grey, finds a person whose neck, hips and knees lie inside it.

use opencv::core::{self, Mat, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;

use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use perception_server::server::{OnnxPose, PoseDetector};
use sf_shared::test_support::{missing_files, require_inputs, workspace_root};
use sf_test_kit::appearance::{
    builtin_appearance, builtin_names, default_asset_dirs, mask_area, mask_path, read_mask,
    Appearance, PeopleMode,
};
use sf_test_kit::mask::{inside, part, MaskRecord};

/// The parts that must be inside the mask when the network reports them.
const CORE_PARTS: [usize; 5] = [
    part::NECK,
    part::R_HIP,
    part::L_HIP,
    part::R_KNEE,
    part::L_KNEE,
];

fn masks_present(test: &str) -> bool {
    let dirs = default_asset_dirs(&workspace_root());
    let files: Vec<_> = builtin_names()
        .flat_map(|n| {
            let png = mask_path(n, &dirs);
            [png.with_extension("json"), png]
        })
        .collect();
    require_inputs(
        test,
        &missing_files(&files),
        "run `bash deploy/setup.sh` (or `sf-sim masks`)",
    )
}

#[test]
fn every_mask_covers_a_plausible_part_of_its_crop_and_holds_its_seed_skeleton() {
    if !masks_present("every_mask_covers_a_plausible_part_of_its_crop") {
        return;
    }
    let dirs = default_asset_dirs(&workspace_root());
    for name in builtin_names() {
        let spec = builtin_appearance(name).expect("listed");
        let png = mask_path(name, &dirs);
        let mask = read_mask(name, &png).expect("mask reads");
        let [_, _, w, h] = spec.rect_px;
        assert_eq!((mask.cols(), mask.rows()), (w, h), "{name}: mask size");
        let fraction = f64::from(mask_area(&mask).expect("area")) / f64::from(w * h);
        // A person fills 15-85 % of a crop drawn round them (messi-kick,
        // arms and a leg stretched out, is the emptiest at about a fifth).
        assert!(
            (0.15..=0.85).contains(&fraction),
            "{name}: mask is {:.0} % of the crop",
            100.0 * fraction
        );
        let text = std::fs::read_to_string(png.with_extension("json")).expect("record");
        let record: MaskRecord = serde_json::from_str(&text).expect("record parses");
        assert_eq!(
            record.spec, spec,
            "{name}: the mask is of another crop: run `sf-sim masks`"
        );
        let neck = record.skeleton_crop_px.get(part::NECK).copied().flatten();
        assert!(neck.is_some(), "{name}: the seed skeleton has no neck");
        for i in CORE_PARTS {
            if let Some((x, y)) = record.skeleton_crop_px.get(i).copied().flatten() {
                if x >= 0.0 && y >= 0.0 && x < w as f32 && y < h as f32 {
                    assert!(
                        inside(&mask, x, y, 1).expect("px"),
                        "{name}: seed keypoint {i} at ({x}, {y}) is outside the mask"
                    );
                }
            }
        }
    }
}

#[test]
fn the_network_finds_each_cutout_alone_with_its_skeleton_inside_the_mask() {
    let test = "the_network_finds_each_cutout_alone";
    let root = workspace_root();
    let model = root.join("models/openpose-mobilenet-thin.onnx");
    let runtime = root.join("models/onnxruntime.path");
    if !masks_present(test)
        || !require_inputs(
            test,
            &missing_files([&model, &runtime]),
            "run `bash deploy/setup.sh`",
        )
    {
        return;
    }
    let dirs = default_asset_dirs(&root);
    let pipeline = PosePipeline::new(&PoseConfig::default()).expect("pose model loads");
    let mut detector = OnnxPose::new(pipeline);
    for name in builtin_names() {
        let spec = builtin_appearance(name).expect("listed");
        let cut = Appearance::load(&spec, &dirs, PeopleMode::Cutout).expect("cut-out loads");
        let alpha = cut.alpha.as_ref().expect("a cut-out has alpha");
        // At least 320 px tall (the vtest.avi people are under 100 px),
        // centred on a grey canvas with room round it.
        let scale = (320.0 / f64::from(cut.image.rows())).max(1.0);
        let size = Size::new(
            (f64::from(cut.image.cols()) * scale).round() as i32,
            (f64::from(cut.image.rows()) * scale).round() as i32,
        );
        let (mut image, mut mask) = (Mat::default(), Mat::default());
        imgproc::resize(&cut.image, &mut image, size, 0.0, 0.0, imgproc::INTER_CUBIC)
            .expect("scale");
        imgproc::resize(alpha, &mut mask, size, 0.0, 0.0, imgproc::INTER_LINEAR).expect("scale");
        let margin = size.height / 4;
        let mut canvas = Mat::new_rows_cols_with_default(
            size.height + 2 * margin,
            size.width + 2 * margin,
            core::CV_8UC3,
            Scalar::all(128.0),
        )
        .expect("canvas");
        {
            let roi = core::Rect::new(margin, margin, size.width, size.height);
            let mut window = Mat::roi_mut(&mut canvas, roi).expect("window");
            image.copy_to_masked(&mut window, &mask).expect("paste");
        }
        let found = detector.detect(&canvas).expect("detect");
        let best = found
            .people
            .iter()
            .max_by_key(|p| p.keypoint_count())
            .unwrap_or_else(|| panic!("{name}: nobody found in the cut-out over grey"));
        assert!(
            best.keypoints.get(part::NECK).copied().flatten().is_some(),
            "{name}: no neck found in the cut-out"
        );
        let slack = (size.height / 50).max(2);
        let mut checked = 0;
        for i in CORE_PARTS {
            if let Some(k) = best.keypoints.get(i).copied().flatten() {
                let (x, y) = (k.x - margin as f32, k.y - margin as f32);
                assert!(
                    inside(&mask, x, y, slack).expect("px"),
                    "{name}: part {i} at ({x:.0}, {y:.0}) of the {}x{} cut-out is outside its mask",
                    size.width,
                    size.height
                );
                checked += 1;
            }
        }
        eprintln!("{name}: {checked} of neck/hips/knees found, all inside the mask");
    }
}
