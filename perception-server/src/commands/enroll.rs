//! `perception-server enroll`: make a target template from one person in an
//! image (or a video frame, `VIDEO:FRAME_INDEX`).
//!
//! The person is the largest, most central one whose torso has colour, or
//! `--person N` as `detect` numbers them. The template (JSON) carries the
//! identification settings and thresholds; `--paper` uses the paper's
//! method exactly, `--ident-config FILE` any other (TOML, the `[ident]` keys).

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::detect::{load_frame, FrameSource};
use crate::ident::template::{enroll, PersonChoice};
use crate::ident::{IdentConfig, PartIndices};
use crate::pose::pipeline::{PoseConfig, PosePipeline};

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The image (or `VIDEO:FRAME_INDEX`) to take the template from.
    #[arg(long, value_name = "IMG")]
    pub image: String,
    /// The person to enrol, numbered as `detect` prints them (default: the
    /// largest, most central person with a coloured torso).
    #[arg(long, value_name = "N")]
    pub person: Option<usize>,
    /// Where to write the template.
    #[arg(long, value_name = "TEMPLATE.json")]
    pub out: PathBuf,
    /// ONNX pose model (default: the preset's file in `models/`).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Identification settings (TOML with the `[ident]` keys at top level).
    #[arg(long, value_name = "FILE", conflicts_with = "paper")]
    pub ident_config: Option<PathBuf>,
    /// Use the paper's method exactly (hue-only torso histogram).
    #[arg(long)]
    pub paper: bool,
}

/// The identification settings the flags ask for.
pub(crate) fn ident_config(file: Option<&Path>, paper: bool) -> anyhow::Result<IdentConfig> {
    match file {
        Some(path) => Ok(sf_shared::config::load_toml::<IdentConfig>(path)?),
        None if paper => Ok(IdentConfig::paper()),
        None => Ok(IdentConfig::default()),
    }
}

/// The pose pipeline with an optional model override.
pub(crate) fn pose_pipeline(model: Option<&Path>) -> anyhow::Result<PosePipeline> {
    let mut config = PoseConfig::default();
    if let Some(model) = model {
        anyhow::ensure!(model.is_file(), "{}: no such model file", model.display());
        config.model.path = Some(model.to_path_buf());
    }
    PosePipeline::new(&config).context("cannot load the pose model")
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = ident_config(args.ident_config.as_deref(), args.paper)?;
    let image = load_frame(&FrameSource::parse(&args.image))?;
    let mut pipeline = pose_pipeline(args.model.as_deref())?;
    let detection = pipeline.detect(&image).context("pose detection failed")?;
    let parts = PartIndices::from_layout(pipeline.layout()).map_err(|part| {
        anyhow::anyhow!("the model's keypoint layout has no {part}: cannot place the torso")
    })?;
    let choice = args
        .person
        .map_or(PersonChoice::LargestCentral, PersonChoice::Index);
    let enrolment = enroll(
        &image,
        &detection.people,
        &parts,
        choice,
        &config,
        &args.image,
        sf_shared::unix_time_ns(),
    )
    .with_context(|| {
        format!(
            "cannot enrol from {} ({} people detected)",
            args.image,
            detection.people.len()
        )
    })?;
    enrolment.template.save(&args.out)?;
    let t = &enrolment.template;
    let [x, y, w, h] = t.source.bbox;
    println!(
        "enrolled person {} of {} (bbox x {x:.0} y {y:.0} w {w:.0} h {h:.0}): torso {} px, {:.0}% coloured{}{}; {:?} descriptor, {:?} normalisation, {:?} similarity, threshold {:.2}; wrote {}",
        enrolment.person_index,
        detection.people.len(),
        t.current.upper_region_px,
        100.0 * t.current.upper_coloured_fraction,
        if t.current.lower.is_some() { ", legs described" } else { "" },
        if t.current.region_estimated { " (region partly estimated)" } else { "" },
        t.config.descriptor,
        t.config.normalisation,
        t.config.method,
        t.config.accept_threshold,
        args.out.display()
    );
    Ok(())
}
