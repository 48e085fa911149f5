//! `sf-sim masks`: the alpha masks of the built-in appearances.
//!
//! For each built-in crop the real pose network (the perception server's
//! [`OnnxPose`]) finds the person in the photo the crop comes from; OpenCV's
//! GrabCut, seeded by that skeleton and its box
//! ([`sf_test_kit::mask::grabcut_mask`]), cuts them out. Each mask is a PNG
//! the crop's size in `test-data/masks/`, with a JSON record of what made it
//! (the crop, a fingerprint of the photo, the skeleton in crop pixels, the
//! area). A mask whose record still matches is kept, so a re-run only
//! checks; `deploy/setup.sh` runs it after fetching the photos.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use opencv::core::{Mat, Scalar, Size};
use opencv::prelude::*;
use opencv::{core, imgcodecs, imgproc};

use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use perception_server::pose::Person;
use perception_server::server::{OnnxPose, PoseDetector};
use sf_test_kit::appearance::{
    builtin_appearance, builtin_names, default_asset_dirs, find_asset, mask_area, mask_path,
    read_mask, read_photo, Appearance, AppearanceSpec, PeopleMode,
};
use sf_test_kit::mask::{grabcut_mask, MaskRecord, Skeleton, GRABCUT_ITERATIONS};

/// `sf-sim masks` arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Make every mask again, even those whose record still matches.
    #[arg(long)]
    pub force: bool,
    /// ONNX pose model (default: the preset's file in `models/`).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Also write a contact sheet (every cut-out over grey beside its crop)
    /// to this PNG.
    #[arg(long, value_name = "OUT.png")]
    pub sheet: Option<PathBuf>,
}

/// What GrabCut was seeded with, for the record.
const METHOD: &str = "OpenCV GrabCut (5 iterations, mask init) seeded by the pose network's \
                      skeleton: outside its grown box background, limb bands probably person, \
                      limb lines, torso and head surely person; largest piece, 5 px closing";

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let dirs = default_asset_dirs(&super::scene::asset_root());
    let mut detector: Option<OnnxPose> = None;
    let mut out = std::io::stdout().lock();
    for name in builtin_names() {
        let spec = builtin_appearance(name).context("a listed built-in resolves")?;
        let started = sf_shared::monotonic_now();
        let outcome = make_mask(&spec, &dirs, &args, &mut detector)
            .with_context(|| format!("making the mask of {name}"))?;
        writeln!(
            out,
            "{name}: {outcome} ({:.1} s)",
            started.elapsed().as_secs_f64()
        )
        .context("writing to stdout")?;
    }
    if let Some(sheet) = &args.sheet {
        write_sheet(sheet, &dirs)?;
        writeln!(out, "contact sheet: {}", sheet.display()).context("writing to stdout")?;
    }
    Ok(())
}

fn record_path(mask: &Path) -> PathBuf {
    mask.with_extension("json")
}

fn make_mask(
    spec: &AppearanceSpec,
    dirs: &[PathBuf],
    args: &Args,
    detector: &mut Option<OnnxPose>,
) -> anyhow::Result<String> {
    let source = find_asset(&spec.file, dirs)?;
    let bytes = std::fs::read(&source).with_context(|| format!("reading {}", source.display()))?;
    let fingerprint = format!("{:016x}", sf_shared::fnv1a(&bytes));
    let png = mask_path(&spec.name, dirs);
    let json = record_path(&png);
    if !args.force && png.is_file() {
        if let Ok(text) = std::fs::read_to_string(&json) {
            if let Ok(old) = serde_json::from_str::<MaskRecord>(&text) {
                if old.spec == *spec && old.source_fnv1a == fingerprint && old.method == METHOD {
                    return Ok(format!(
                        "up to date ({:.0} % of the crop)",
                        100.0 * old.area_fraction
                    ));
                }
            }
        }
    }
    let (photo, _) = read_photo(spec, dirs)?;
    let detector = match detector {
        Some(d) => d,
        None => detector.insert(load_detector(args.model.as_deref())?),
    };
    let detection = detector
        .detect(&photo)
        .context("running the pose network")?;
    let person = best_in_crop(&detection.people, spec.rect_px).with_context(|| {
        format!(
            "the pose network found nobody inside the crop {:?} of {}",
            spec.rect_px,
            source.display()
        )
    })?;
    let skeleton: Skeleton = person
        .keypoints
        .iter()
        .map(|k| k.map(|k| (k.x, k.y)))
        .collect();
    let mask = grabcut_mask(&photo, spec.rect_px, &skeleton)?;
    let [x, y, w, h] = spec.rect_px;
    let area_fraction = f64::from(mask_area(&mask)?) / f64::from((w * h).max(1));
    if let Some(parent) = png.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let written = imgcodecs::imwrite_def(png.to_str().context("mask path is not UTF-8")?, &mask)
        .with_context(|| format!("writing {}", png.display()))?;
    anyhow::ensure!(written, "OpenCV could not write {}", png.display());
    let record = MaskRecord {
        name: spec.name.clone(),
        spec: spec.clone(),
        source_fnv1a: fingerprint,
        skeleton_crop_px: skeleton
            .iter()
            .map(|k| k.map(|(kx, ky)| (kx - x as f32, ky - y as f32)))
            .collect(),
        area_fraction,
        method: METHOD.into(),
    };
    std::fs::write(&json, serde_json::to_string_pretty(&record)?)
        .with_context(|| format!("writing {}", json.display()))?;
    Ok(format!(
        "made {} ({:.0} % of the crop, GrabCut {GRABCUT_ITERATIONS} iterations)",
        png.display(),
        100.0 * area_fraction
    ))
}

fn load_detector(model: Option<&Path>) -> anyhow::Result<OnnxPose> {
    let mut config = PoseConfig::default();
    if let Some(model) = model {
        anyhow::ensure!(model.is_file(), "{}: no such model file", model.display());
        config.model.path = Some(model.to_path_buf());
    }
    let pipeline = PosePipeline::new(&config)
        .context("cannot load the pose model (run `bash deploy/setup.sh`)")?;
    Ok(OnnxPose::new(pipeline))
}

/// The person with the most keypoints inside `rect_px` (then the highest
/// score), if any has at least four.
fn best_in_crop(people: &[Person], rect_px: [i32; 4]) -> Option<&Person> {
    let [x, y, w, h] = rect_px.map(|v| v as f32);
    let inside = |p: &Person| {
        p.keypoints
            .iter()
            .flatten()
            .filter(|k| k.x >= x && k.x < x + w && k.y >= y && k.y < y + h)
            .count()
    };
    people
        .iter()
        .filter(|p| inside(p) >= 4)
        .max_by(|a, b| inside(a).cmp(&inside(b)).then(a.score.total_cmp(&b.score)))
}

/// Every built-in cut-out over mid grey beside its crop, 240 px high.
fn write_sheet(path: &Path, dirs: &[PathBuf]) -> anyhow::Result<()> {
    const ROW_PX: i32 = 240;
    let mut tiles: Vec<Mat> = Vec::new();
    for name in builtin_names() {
        let spec = builtin_appearance(name).context("a listed built-in resolves")?;
        let cut = Appearance::load(&spec, dirs, PeopleMode::Cutout)?;
        let plain = Appearance::load(&spec, dirs, PeopleMode::Rectangle)?;
        let mask = read_mask(name, &mask_path(name, dirs))?;
        let alpha = cut.alpha.as_ref().context("a cut-out has an alpha")?;
        let grey = Mat::new_rows_cols_with_default(
            cut.image.rows(),
            cut.image.cols(),
            core::CV_8UC3,
            Scalar::all(128.0),
        )?;
        let over_grey = blend(&cut.image, &grey, alpha)?;
        // The crop with the mask's outline in green.
        let mut outlined = plain.image.clone();
        let mut contours = core::Vector::<core::Vector<core::Point>>::new();
        imgproc::find_contours_def(
            &mask,
            &mut contours,
            imgproc::RETR_EXTERNAL,
            imgproc::CHAIN_APPROX_SIMPLE,
        )?;
        imgproc::draw_contours_def(
            &mut outlined,
            &contours,
            -1,
            Scalar::new(0.0, 255.0, 0.0, 0.0),
        )?;
        for image in [outlined, over_grey] {
            let w = (f64::from(image.cols()) * f64::from(ROW_PX) / f64::from(image.rows())).round()
                as i32;
            let mut scaled = Mat::default();
            imgproc::resize(
                &image,
                &mut scaled,
                Size::new(w.max(1), ROW_PX),
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )?;
            tiles.push(scaled);
        }
        tiles.push(Mat::new_rows_cols_with_default(
            ROW_PX,
            8,
            core::CV_8UC3,
            Scalar::all(0.0),
        )?);
    }
    // Two rows, so the sheet stays viewable.
    let half = tiles.len().div_ceil(2) / 3 * 3;
    let row = |tiles: &[Mat]| -> anyhow::Result<Mat> {
        let mut v = core::Vector::<Mat>::new();
        for t in tiles {
            v.push(t.clone());
        }
        let mut out = Mat::default();
        core::hconcat(&v, &mut out)?;
        Ok(out)
    };
    let top = row(&tiles[..half])?;
    let bottom = row(&tiles[half..])?;
    let width = top.cols().max(bottom.cols());
    let pad = |m: Mat| -> anyhow::Result<Mat> {
        let mut out = Mat::default();
        core::copy_make_border(
            &m,
            &mut out,
            0,
            0,
            0,
            width - m.cols(),
            core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )?;
        Ok(out)
    };
    let mut sheet = Mat::default();
    core::vconcat2(&pad(top)?, &pad(bottom)?, &mut sheet)?;
    let written =
        imgcodecs::imwrite_def(path.to_str().context("sheet path is not UTF-8")?, &sheet)?;
    anyhow::ensure!(written, "OpenCV could not write {}", path.display());
    Ok(())
}

/// `fg * alpha + bg * (1 - alpha)`.
fn blend(fg: &Mat, bg: &Mat, alpha: &Mat) -> anyhow::Result<Mat> {
    let mut a3 = Mat::default();
    imgproc::cvt_color_def(alpha, &mut a3, imgproc::COLOR_GRAY2BGR)?;
    let mut inv = Mat::default();
    core::bitwise_not_def(&a3, &mut inv)?;
    let (mut f, mut b, mut out) = (Mat::default(), Mat::default(), Mat::default());
    core::multiply(fg, &a3, &mut f, 1.0 / 255.0, -1)?;
    core::multiply(bg, &inv, &mut b, 1.0 / 255.0, -1)?;
    core::add_def(&f, &b, &mut out)?;
    Ok(out)
}
