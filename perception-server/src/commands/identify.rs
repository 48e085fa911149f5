//! `perception-server identify`: compare every person in an image with a
//! template and print each one's similarity and the decision (`target`,
//! `ambiguous`, `no_match`, `no_colour` or `nobody`).
//!
//! People are described with the template's own settings. `--draw` writes
//! the image with each person's torso and legs outlined (green: the target,
//! yellow: an ambiguous contender, red: others) and the similarity.

use std::path::PathBuf;

use anyhow::Context;
use opencv::core::{Mat, Point, Scalar, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};
use serde::Serialize;

use super::enroll::pose_pipeline;
use crate::detect::{load_frame, FrameSource};
use crate::ident::region::{body_regions, Proportions};
use crate::ident::{describe_people, identify, Decision, Descriptor, PartIndices, Template};
use crate::pose::Person;

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The image (or `VIDEO:FRAME_INDEX`) to look for the target in.
    #[arg(long, value_name = "IMG")]
    pub image: String,
    /// The template made by `enroll`.
    #[arg(long, value_name = "T.json")]
    pub template: PathBuf,
    /// Print one JSON object instead of lines.
    #[arg(long)]
    pub json: bool,
    /// ONNX pose model (default: the preset's file in `models/`).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Write the image with the regions and similarities drawn.
    #[arg(long, value_name = "OUT.png")]
    pub draw: Option<PathBuf>,
}

/// One person as printed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PersonResult {
    /// Index as `detect` numbers people.
    pub index: usize,
    /// `[x, y, w, h]` around the keypoints.
    pub bbox: [f32; 4],
    /// Similarity to the template, when the person could be described.
    pub similarity: Option<f64>,
    /// `described`, or why not: `no_region`, `too_small`, `no_colour`.
    pub status: &'static str,
    /// The reason in words, when not described.
    pub reason: Option<String>,
    /// This person is the decided target.
    pub target: bool,
}

/// The `--json` output.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IdentifyJson {
    /// The image searched.
    pub image: String,
    /// The template used.
    pub template: String,
    /// One entry per detected person.
    pub people: Vec<PersonResult>,
    /// `target`, `ambiguous`, `no_match`, `no_colour` or `nobody`.
    pub verdict: &'static str,
    /// The decision in full.
    pub decision: Decision,
    /// The template's acceptance threshold.
    pub accept_threshold: f32,
    /// The template's ambiguity margin.
    pub ambiguity_margin: f32,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let template = Template::load(&args.template)?;
    let mut image = load_frame(&FrameSource::parse(&args.image))?;
    let mut pipeline = pose_pipeline(args.model.as_deref())?;
    let detection = pipeline.detect(&image).context("pose detection failed")?;
    let parts = PartIndices::from_layout(pipeline.layout()).map_err(|part| {
        anyhow::anyhow!("the model's keypoint layout has no {part}: cannot place the torso")
    })?;
    let described = describe_people(&image, &detection.people, &parts, &template.config)?;
    let mut people = Vec::with_capacity(described.len());
    let mut candidates: Vec<Option<Descriptor>> = Vec::with_capacity(described.len());
    for (index, result) in described.into_iter().enumerate() {
        let bbox = detection.people[index].bbox().unwrap_or([0.0; 4]);
        let (status, reason) = match &result {
            Ok(_) => ("described", None),
            Err(err) => (status_of(err), Some(err.to_string())),
        };
        match result {
            Ok(descriptor) => candidates.push(Some(descriptor)),
            Err(err) if err.is_per_person() => candidates.push(None),
            Err(err) => return Err(err.into()),
        }
        people.push(PersonResult {
            index,
            bbox,
            similarity: None,
            status,
            reason,
            target: false,
        });
    }
    let decision = identify(&template, &candidates)?;
    for person in &mut people {
        person.similarity = decision.similarities.get(person.index).copied().flatten();
        person.target = decision.best == Some(person.index);
    }
    if let Some(out) = &args.draw {
        draw(&mut image, &detection.people, &parts, &template, &decision)?;
        let written = imgcodecs::imwrite(out, &image, &Vector::new())
            .with_context(|| format!("cannot write {}", out.display()))?;
        anyhow::ensure!(
            written,
            "cannot write {} (unknown extension?)",
            out.display()
        );
    }
    let report = IdentifyJson {
        image: args.image.clone(),
        template: args.template.display().to_string(),
        verdict: decision.verdict(),
        people,
        accept_threshold: template.config.accept_threshold,
        ambiguity_margin: template.config.ambiguity_margin,
        decision,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!("{}", text(&report));
    }
    Ok(())
}

fn status_of(err: &crate::ident::IdentError) -> &'static str {
    use crate::ident::IdentError;
    match err {
        IdentError::NoRegion => "no_region",
        IdentError::RegionTooSmall { .. } => "too_small",
        IdentError::NoColourInformation { .. } => "no_colour",
        _ => "error",
    }
}

/// The human-readable report.
pub fn text(report: &IdentifyJson) -> String {
    let mut out = format!(
        "{}: {} people; threshold {:.2}, ambiguity margin {:.2}",
        report.image,
        report.people.len(),
        report.accept_threshold,
        report.ambiguity_margin
    );
    for p in &report.people {
        let [x, y, w, h] = p.bbox;
        let what = match (p.similarity, &p.reason) {
            (Some(s), _) => format!(
                "similarity {s:.3}{}",
                if p.target { "  <- target" } else { "" }
            ),
            (None, Some(reason)) => reason.clone(),
            (None, None) => "not described".to_string(),
        };
        out.push_str(&format!(
            "\nperson {} (bbox x {x:.0} y {y:.0} w {w:.0} h {h:.0}): {what}",
            p.index
        ));
    }
    let d = &report.decision;
    let verdict = match d.verdict() {
        "target" => format!("target is person {}", d.best.unwrap_or_default()),
        "ambiguous" => format!(
            "ambiguous between persons {:?}: colour cannot tell them apart (the tracker decides by motion and position)",
            d.contenders
        ),
        "no_colour" => "no colour information: nobody's clothes have enough colour to compare".to_string(),
        "nobody" => "nobody detected".to_string(),
        _ => match d.top {
            Some((i, s)) => format!("no match (best is person {i} at {s:.3}, below the threshold)"),
            None => "no match".to_string(),
        },
    };
    out.push_str(&format!("\ndecision: {verdict}"));
    out
}

fn draw(
    image: &mut Mat,
    people: &[Person],
    parts: &PartIndices,
    template: &Template,
    decision: &Decision,
) -> anyhow::Result<()> {
    let proportions = Proportions {
        torso_per_shoulder_width: template.config.torso_per_shoulder_width,
        thigh_per_shoulder_width: template.config.thigh_per_shoulder_width,
    };
    let (width, height) = (image.cols() as f32, image.rows() as f32);
    let thickness = (image.cols().max(image.rows()) / 400).max(1);
    for (index, person) in people.iter().enumerate() {
        let colour = if decision.best == Some(index) {
            Scalar::new(0.0, 255.0, 0.0, 0.0)
        } else if decision.ambiguous && decision.contenders.contains(&index) {
            Scalar::new(0.0, 255.0, 255.0, 0.0)
        } else {
            Scalar::new(0.0, 0.0, 255.0, 0.0)
        };
        let regions = body_regions(person, parts, &proportions, width, height);
        let mut label_at = None;
        for region in regions.upper.iter().chain(regions.lower.iter()) {
            for polygon in &region.polygons {
                let points: Vector<Point> = polygon
                    .0
                    .iter()
                    .map(|[x, y]| Point::new(*x as i32, *y as i32))
                    .collect();
                label_at.get_or_insert(points.get(0).unwrap_or_default());
                let mut polygons: Vector<Vector<Point>> = Vector::new();
                polygons.push(points);
                imgproc::polylines(
                    image,
                    &polygons,
                    true,
                    colour,
                    thickness,
                    imgproc::LINE_AA,
                    0,
                )
                .context("drawing a region")?;
            }
        }
        let label = match decision.similarities.get(index).copied().flatten() {
            Some(s) => format!("{index}: {s:.2}"),
            None => format!("{index}: -"),
        };
        let at = label_at.unwrap_or_else(|| {
            let [x, y, _, _] = person.bbox().unwrap_or([0.0; 4]);
            Point::new(x as i32, y as i32)
        });
        imgproc::put_text(
            image,
            &label,
            Point::new(at.x, (at.y - 4).max(12)),
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.5 * f64::from(thickness),
            colour,
            thickness,
            imgproc::LINE_AA,
            false,
        )
        .context("drawing a label")?;
    }
    Ok(())
}
