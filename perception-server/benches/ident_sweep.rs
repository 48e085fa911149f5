//! Identification measurement: every descriptor, normalisation and
//! similarity method tried, on lighting sweeps, distractors and look-alikes,
//! with the paper's hue-only histogram as the baseline. Prints the tables
//! of docs/identification.md.
//!
//! ```text
//! cargo bench -p perception-server --bench ident_sweep --profile dev
//! cargo bench -p perception-server --bench ident_sweep --profile dev -- EXTRA.jpg ...
//! ```
//!
//! Scenes: what setup installs (bus.jpg, zidane.jpg, messi5.jpg, frames of
//! vtest.avi; basketball1.png is grey and must give no colour at all), plus
//! any extra images named on the command line. The pose network runs once
//! per scene on the original image; every change (gamma, gain, colour cast,
//! hue shift) is applied to the pixels and the same keypoints are reused,
//! so the numbers measure identification, not detection.
//!
//! Trials, for every person whose torso has colour in the original image
//! (the template is enrolled there):
//! - genuine: the same person after each lighting change;
//! - impostor: every other person of every scene under the same change
//!   (including no change);
//! - decision: all people of all scenes under one change are the
//!   candidates; the outcome is correct, wrong (a confident match to
//!   someone else), ambiguous (with or without the target) or missed;
//! - look-alikes: the target's own pixels with the hue shifted by 2, 4, 8 or
//!   16 degrees, and the target in shade or brighter light (gain 0.85,
//!   1.15), in the person's box only, added as an extra candidate:
//!   ambiguous or correct are right, a confident match to the copy is wrong;
//! - reframed: the genuine trials again on a crop of half the width around
//!   the person, so whole-image statistics change as when the robot moves.
//!
//! The threshold of each row is the one that maximises TAR - FAR over the
//! genuine and impostor trials (reported with it); the margin and the
//! look-alike similarity are the configured ones (`margin=X` overrides the
//! margin). Caveat: genuine trials share the template's pose, so they
//! measure robustness to lighting and framing, not re-identification
//! across views.

// Trials index several parallel tables ([scene][change][person]) at once.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use opencv::core::Mat;
use perception_server::detect::{load_frame, FrameSource};
use perception_server::ident::descriptor::{descriptor_similarity, Descriptor, FrameColour};
use perception_server::ident::lighting::Change;
use perception_server::ident::{
    decide_with_lookalikes, DescriptorKind, IdentConfig, Method, Normalisation, PartIndices,
};
use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use perception_server::pose::Person;
use sf_shared::test_support::workspace_root;

const OPENCV_SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";
const SCENES: [&str; 7] = [
    "bus.jpg",
    "zidane.jpg",
    "messi5.jpg",
    "vtest.avi:200",
    "vtest.avi:400",
    "vtest.avi:600",
    "basketball1.png",
];

fn resolve(source: &str) -> Option<String> {
    let (file, frame) = match source.rsplit_once(':') {
        Some((file, frame)) if frame.parse::<u64>().is_ok() => (file, Some(frame)),
        _ => (source, None),
    };
    let candidates = [
        PathBuf::from(file),
        Path::new(OPENCV_SAMPLES).join(file),
        workspace_root().join("test-data").join(file),
    ];
    let found = candidates.iter().find(|c| c.is_file())?;
    Some(match frame {
        Some(frame) => format!("{}:{frame}", found.display()),
        None => found.display().to_string(),
    })
}

struct Scene {
    name: String,
    people: Vec<Person>,
    /// The image under each change, `changes` order.
    images: Vec<Mat>,
}

#[derive(Default, Clone, Copy)]
struct Outcomes {
    correct: usize,
    wrong: usize,
    ambiguous_with_target: usize,
    ambiguous_without: usize,
    missed: usize,
}

impl Outcomes {
    fn total(&self) -> usize {
        self.correct
            + self.wrong
            + self.ambiguous_with_target
            + self.ambiguous_without
            + self.missed
    }
    fn add(&mut self, best: Option<usize>, ambiguous: bool, contenders: &[usize], target: usize) {
        match (best, ambiguous) {
            (Some(b), _) if b == target => self.correct += 1,
            (Some(_), _) => self.wrong += 1,
            (None, true) if contenders.contains(&target) => self.ambiguous_with_target += 1,
            (None, true) => self.ambiguous_without += 1,
            (None, false) => self.missed += 1,
        }
    }
}

struct Row {
    name: String,
    threshold: f64,
    tar: f64,
    tar_reframed: f64,
    far: f64,
    genuine: usize,
    impostor: usize,
    decisions: Outcomes,
    lookalikes: Outcomes,
    lookalikes_by_change: Vec<Outcomes>,
    lookalike_gaps: Vec<f64>,
    templates: usize,
    grey_no_colour: bool,
    per_change_tar: Vec<f64>,
}

fn percent(n: usize, d: usize) -> String {
    if d == 0 {
        "-".into()
    } else {
        format!("{:.0}%", 100.0 * n as f64 / d as f64)
    }
}

fn variants() -> Vec<(String, IdentConfig)> {
    use DescriptorKind::{Hue, HueSat, SatWeightedHue};
    use Normalisation::{
        ChannelMeanImage, ChannelMeanSurround, EqualiseImage, EqualiseSurround, ExposureImage,
        GreyWorldImage, GreyWorldRegion, None,
    };
    // (name, descriptor, normalisation, legs, hue smoothing passes)
    let combos: [(&str, DescriptorKind, Normalisation, bool, u32); 28] = [
        ("hue (paper)", Hue, None, false, 0),
        ("hue + grey world (image)", Hue, GreyWorldImage, false, 0),
        ("hue + grey world (region)", Hue, GreyWorldRegion, false, 0),
        ("hue + exposure", Hue, ExposureImage, false, 0),
        ("hue + channel mean", Hue, ChannelMeanImage, false, 0),
        ("hue + equalised", Hue, EqualiseImage, false, 0),
        ("hue + equalised + smoothed", Hue, EqualiseImage, false, 1),
        ("hue + equalised + legs", Hue, EqualiseImage, true, 0),
        (
            "hue + channel mean (surround)",
            Hue,
            ChannelMeanSurround,
            false,
            0,
        ),
        (
            "hue + equalised (surround)",
            Hue,
            EqualiseSurround,
            false,
            0,
        ),
        (
            "hue-sat + channel mean (surround)",
            HueSat,
            ChannelMeanSurround,
            false,
            0,
        ),
        (
            "hue-sat + equalised (surround)",
            HueSat,
            EqualiseSurround,
            false,
            0,
        ),
        (
            "hue-sat + equalised (surround) + smoothed",
            HueSat,
            EqualiseSurround,
            false,
            1,
        ),
        (
            "sat-weighted hue + channel mean (surround)",
            SatWeightedHue,
            ChannelMeanSurround,
            false,
            0,
        ),
        (
            "hue + channel mean (surround) + legs",
            Hue,
            ChannelMeanSurround,
            true,
            0,
        ),
        ("sat-weighted hue", SatWeightedHue, None, false, 0),
        (
            "sat-weighted hue + grey world",
            SatWeightedHue,
            GreyWorldImage,
            false,
            0,
        ),
        (
            "sat-weighted hue + channel mean",
            SatWeightedHue,
            ChannelMeanImage,
            false,
            0,
        ),
        (
            "sat-weighted hue + equalised",
            SatWeightedHue,
            EqualiseImage,
            false,
            0,
        ),
        ("hue-sat", HueSat, None, false, 0),
        ("hue-sat + grey world", HueSat, GreyWorldImage, false, 0),
        ("hue-sat + channel mean", HueSat, ChannelMeanImage, false, 0),
        ("hue-sat + equalised", HueSat, EqualiseImage, false, 0),
        (
            "hue-sat + equalised + smoothed",
            HueSat,
            EqualiseImage,
            false,
            1,
        ),
        (
            "hue-sat + equalised + smoothed x2",
            HueSat,
            EqualiseImage,
            false,
            2,
        ),
        (
            "hue-sat 16 bins + equalised + smoothed",
            HueSat,
            EqualiseImage,
            false,
            101,
        ),
        ("hue-sat + equalised + legs", HueSat, EqualiseImage, true, 0),
        (
            "hue-sat + equalised + smoothed + legs",
            HueSat,
            EqualiseImage,
            true,
            1,
        ),
    ];
    let mut out = Vec::new();
    for method in [
        Method::Bhattacharyya,
        Method::Correlation,
        Method::Intersection,
    ] {
        for &(name, descriptor, normalisation, lower_body, hue_smoothing_passes) in &combos {
            // 100 + n: 16 hue bins and n smoothing passes.
            let (hue_bins, hue_smoothing_passes) = if hue_smoothing_passes >= 100 {
                (16, hue_smoothing_passes - 100)
            } else {
                (IdentConfig::default().hue_bins, hue_smoothing_passes)
            };
            let config = IdentConfig {
                hue_bins,
                descriptor,
                normalisation,
                lower_body,
                hue_smoothing_passes,
                method,
                adaptation_rate: 0.0,
                ..IdentConfig::default()
            };
            out.push((format!("{name} / {method:?}"), config));
        }
    }
    out
}

fn describe_all(
    scenes: &[Scene],
    change_count: usize,
    parts: &PartIndices,
    config: &IdentConfig,
) -> Result<Vec<Vec<Vec<Option<Descriptor>>>>> {
    // [scene][change][person]
    scenes
        .iter()
        .map(|scene| {
            (0..change_count)
                .map(|c| {
                    let frame = FrameColour::new(&scene.images[c], config)?;
                    Ok(scene
                        .people
                        .iter()
                        .map(|p| frame.describe(p, parts).ok())
                        .collect())
                })
                .collect::<Result<Vec<_>>>()
        })
        .collect()
}

/// The image cropped to half its width and 70% of its height around the
/// person (clamped inside), and the person in crop coordinates: the same
/// pixels with a different share of background, so whole-image statistics
/// (grey world, equalisation) change as they do when the robot moves.
fn reframe(image: &Mat, person: &Person) -> Result<Option<(Mat, Person)>> {
    use opencv::core::Rect;
    use opencv::prelude::*;
    let Some([x, y, w, h]) = person.bbox() else {
        return Ok(None);
    };
    let (width, height) = (image.cols(), image.rows());
    let crop_w = width / 2;
    let crop_h = height * 7 / 10;
    let cx = (x + w / 2.0) as i32;
    let cy = (y + h / 2.0) as i32;
    let x0 = (cx - crop_w / 2).clamp(0, width - crop_w);
    let y0 = (cy - crop_h / 2).clamp(0, height - crop_h);
    let crop = Mat::roi(image, Rect::new(x0, y0, crop_w, crop_h))?.try_clone()?;
    let mut moved = person.clone();
    for k in moved.keypoints.iter_mut().flatten() {
        k.x -= x0 as f32;
        k.y -= y0 as f32;
    }
    // Keypoints now outside the crop are lost, as they would be.
    for k in moved.keypoints.iter_mut() {
        if k.is_some_and(|k| k.x < 0.0 || k.y < 0.0 || k.x > crop_w as f32 || k.y > crop_h as f32) {
            *k = None;
        }
    }
    Ok(Some((crop, moved)))
}

/// The decision `ident::identify` makes, at a given threshold and margin.
fn decide_like_identify(
    similarities: &[Option<f64>],
    described: &[Option<&Descriptor>],
    threshold: f64,
    margin: f64,
    config: &IdentConfig,
) -> perception_server::ident::Decision {
    decide_with_lookalikes(
        similarities,
        threshold,
        margin,
        f64::from(config.lookalike_similarity),
        |a, b| match (
            described.get(a).copied().flatten(),
            described.get(b).copied().flatten(),
        ) {
            (Some(x), Some(y)) => {
                descriptor_similarity(x, y, config.method, config.lower_weight).ok()
            }
            _ => None,
        },
    )
}

/// The image with `change` applied to the person's box (grown by 20% in
/// width, 10% in height) only.
fn lookalike(image: &Mat, person: &Person, change: Change) -> Result<Mat> {
    let Some([x, y, w, h]) = person.bbox() else {
        return Ok(image.clone());
    };
    let rect = opencv::core::Rect::new(
        (x - 0.2 * w) as i32,
        (y - 0.1 * h) as i32,
        (1.4 * w) as i32,
        (1.2 * h) as i32,
    );
    Ok(change.apply_in(image, rect)?)
}

fn main() -> Result<()> {
    let model = workspace_root().join("models/openpose-mobilenet-thin.onnx");
    if sf_shared::test_support::require_file("ident_sweep", &model, sf_shared::test_support::SETUP)
        .is_none()
    {
        return Ok(());
    }
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    // `margin=0.15` sets the ambiguity margin; anything else is an extra scene.
    let margin: f64 = args
        .iter()
        .find_map(|a| a.strip_prefix("margin=").and_then(|m| m.parse().ok()))
        .unwrap_or(IdentConfig::default().ambiguity_margin.into());
    let extra: Vec<String> = args
        .into_iter()
        .filter(|a| !a.starts_with("margin="))
        .collect();
    println!("ambiguity margin {margin}");
    let mut changes = vec![Change::Identity];
    changes.extend(Change::lighting_sweep());
    let lighting_count = changes.len();
    // Look-alike copies: hue shifts, then shade.
    // Applied to the person's box only, so the surroundings stay.
    let lookalike_changes = [
        Change::HueShift(1),
        Change::HueShift(-1),
        Change::HueShift(2),
        Change::HueShift(-2),
        Change::HueShift(4),
        Change::HueShift(-4),
        Change::HueShift(8),
        Change::HueShift(-8),
        Change::Gain(0.85),
        Change::Gain(1.15),
    ];

    let mut pipeline =
        PosePipeline::new(&PoseConfig::default()).context("loading the pose model")?;
    let parts =
        PartIndices::from_layout(pipeline.layout()).map_err(|p| anyhow::anyhow!("no {p}"))?;
    let mut scenes = Vec::new();
    for source in SCENES.iter().map(|s| s.to_string()).chain(extra) {
        let Some(path) = resolve(&source) else {
            println!("SKIP scene {source}: not found");
            continue;
        };
        let image = load_frame(&FrameSource::parse(&path))?;
        let detection = pipeline.detect(&image)?;
        let images = changes
            .iter()
            .map(|c| c.apply(&image))
            .collect::<Result<Vec<_>, _>>()?;
        scenes.push(Scene {
            name: source,
            people: detection.people,
            images,
        });
    }
    let grey_scene = scenes.iter().position(|s| s.name == "basketball1.png");

    let mut rows = Vec::new();
    for (name, config) in variants() {
        let d = describe_all(&scenes, changes.len(), &parts, &config)?;
        let sim = |a: &Descriptor, b: &Descriptor| {
            descriptor_similarity(a, b, config.method, config.lower_weight)
        };
        let mut genuine: Vec<Option<f64>> = Vec::new();
        let mut genuine_reframed: Vec<Option<f64>> = Vec::new();
        let mut genuine_by_change: Vec<Vec<Option<f64>>> = vec![Vec::new(); lighting_count];
        let mut impostor: Vec<f64> = Vec::new();
        let mut templates = Vec::new();
        for (s, scene) in scenes.iter().enumerate() {
            if Some(s) == grey_scene {
                continue;
            }
            for p in 0..scene.people.len() {
                if let Some(t) = &d[s][0][p] {
                    templates.push((s, p, t.clone()));
                }
            }
        }
        for (s, p, t) in &templates {
            for c in 0..lighting_count {
                let g = d[*s][c][*p].as_ref().map(|x| sim(t, x)).transpose()?;
                if c > 0 {
                    genuine.push(g);
                }
                let reframed = reframe(&scenes[*s].images[c], &scenes[*s].people[*p])?;
                genuine_reframed.push(match reframed {
                    Some((crop, person)) => FrameColour::new(&crop, &config)?
                        .describe(&person, &parts)
                        .ok()
                        .map(|x| sim(t, &x))
                        .transpose()?,
                    None => None,
                });
                genuine_by_change[c].push(g);
                for (s2, scene2) in scenes.iter().enumerate() {
                    for q in 0..scene2.people.len() {
                        if (s2, q) == (*s, *p) {
                            continue;
                        }
                        if let Some(x) = &d[s2][c][q] {
                            impostor.push(sim(t, x)?);
                        }
                    }
                }
            }
        }
        // Threshold: maximise TAR - FAR; ties go to the higher threshold.
        let rate = |scores: &[Option<f64>], t: f64| {
            scores.iter().filter(|s| s.is_some_and(|v| v >= t)).count() as f64
                / scores.len().max(1) as f64
        };
        let impostor_opt: Vec<Option<f64>> = impostor.iter().map(|v| Some(*v)).collect();
        let mut best = (f64::MIN, 0.5);
        for step in 0..=118 {
            let t = -0.2 + 0.01 * f64::from(step);
            let j = rate(&genuine, t) - rate(&impostor_opt, t);
            if j >= best.0 - 1e-12 {
                best = (j, t);
            }
        }
        let threshold = best.1;
        // Decisions and look-alikes at that threshold.
        let mut decisions = Outcomes::default();
        let mut lookalikes = Outcomes::default();
        let mut lookalikes_by_change = vec![Outcomes::default(); lookalike_changes.len()];
        let mut gaps: Vec<Vec<f64>> = vec![Vec::new(); lookalike_changes.len()];
        for (s, p, t) in &templates {
            for c in 0..lighting_count {
                let mut candidates: Vec<Option<f64>> = Vec::new();
                let mut described: Vec<Option<&Descriptor>> = Vec::new();
                let mut target = 0;
                for (s2, scene2) in scenes.iter().enumerate() {
                    for q in 0..scene2.people.len() {
                        if (s2, q) == (*s, *p) {
                            target = candidates.len();
                        }
                        candidates.push(d[s2][c][q].as_ref().map(|x| sim(t, x)).transpose()?);
                        described.push(d[s2][c][q].as_ref());
                    }
                }
                let decision =
                    decide_like_identify(&candidates, &described, threshold, margin, &config);
                decisions.add(
                    decision.best,
                    decision.ambiguous,
                    &decision.contenders,
                    target,
                );
            }
            // The target's own scene, unchanged, plus one look-alike copy.
            for l in 0..lookalike_changes.len() {
                let copy = lookalike(
                    &scenes[*s].images[0],
                    &scenes[*s].people[*p],
                    lookalike_changes[l],
                )?;
                let copy = FrameColour::new(&copy, &config)?
                    .describe(&scenes[*s].people[*p], &parts)
                    .ok();
                let mut described: Vec<Option<&Descriptor>> =
                    d[*s][0].iter().map(Option::as_ref).collect();
                described.push(copy.as_ref());
                let mut candidates: Vec<Option<f64>> = d[*s][0]
                    .iter()
                    .map(|x| x.as_ref().map(|x| sim(t, x)).transpose())
                    .collect::<Result<_, _>>()?;
                candidates.push(copy.as_ref().map(|x| sim(t, x)).transpose()?);
                if let (Some(Some(target)), Some(Some(copy))) =
                    (candidates.get(*p), candidates.last())
                {
                    gaps[l].push(target - copy);
                }
                let decision =
                    decide_like_identify(&candidates, &described, threshold, margin, &config);
                lookalikes.add(decision.best, decision.ambiguous, &decision.contenders, *p);
                lookalikes_by_change[l].add(
                    decision.best,
                    decision.ambiguous,
                    &decision.contenders,
                    *p,
                );
            }
        }
        let grey_no_colour = grey_scene.is_none_or(|g| d[g][0].iter().all(Option::is_none));
        rows.push(Row {
            name,
            threshold,
            tar: rate(&genuine, threshold),
            tar_reframed: rate(&genuine_reframed, threshold),
            far: rate(&impostor_opt, threshold),
            genuine: genuine.len(),
            impostor: impostor.len(),
            decisions,
            lookalikes,
            lookalikes_by_change,
            lookalike_gaps: gaps
                .iter_mut()
                .map(|g| {
                    g.sort_by(f64::total_cmp);
                    g.get(g.len() / 2).copied().unwrap_or(f64::NAN)
                })
                .collect(),
            templates: templates.len(),
            grey_no_colour,
            per_change_tar: genuine_by_change
                .iter()
                .map(|g| rate(g, threshold))
                .collect(),
        });
    }

    println!("scenes:");
    for scene in &scenes {
        println!("  {}: {} people", scene.name, scene.people.len());
    }
    println!(
        "\n| descriptor / method | templates | threshold | TAR (lighting) | TAR (lighting, reframed) | FAR | decisions correct / wrong / ambiguous (with target) / missed | look-alikes correct / wrong / ambiguous | grey image: no colour |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        let d = &r.decisions;
        let l = &r.lookalikes;
        println!(
            "| {} | {} | {:.2} | {} of {} | {:.0}% | {}% of {} | {} / {} / {} ({}) / {} | {} / {} / {} | {} |",
            r.name,
            r.templates,
            r.threshold,
            percent((r.tar * r.genuine as f64).round() as usize, r.genuine),
            r.genuine,
            100.0 * r.tar_reframed,
            (100.0 * r.far * 10.0).round() / 10.0,
            r.impostor,
            percent(d.correct, d.total()),
            percent(d.wrong, d.total()),
            percent(d.ambiguous_with_target + d.ambiguous_without, d.total()),
            percent(d.ambiguous_with_target, d.total()),
            percent(d.missed, d.total()),
            percent(l.correct, l.total()),
            percent(l.wrong, l.total()),
            percent(l.ambiguous_with_target + l.ambiguous_without, l.total()),
            if r.grey_no_colour { "yes" } else { "NO" }
        );
    }
    println!("\nTAR per lighting change at each row's threshold:");
    let header: Vec<String> = changes[..lighting_count]
        .iter()
        .map(Change::label)
        .collect();
    println!("| descriptor / method | {} |", header.join(" | "));
    println!("|---|{}", "---|".repeat(lighting_count));
    for r in &rows {
        let cells: Vec<String> = r
            .per_change_tar
            .iter()
            .map(|t| format!("{:.0}%", 100.0 * t))
            .collect();
        println!("| {} | {} |", r.name, cells.join(" | "));
    }
    println!(
        "\nLook-alike copies of the target (correct / wrong / ambiguous), Bhattacharyya rows:"
    );
    let header: Vec<String> = lookalike_changes.iter().map(Change::label).collect();
    println!("| descriptor / method | {} |", header.join(" | "));
    println!("|---|{}", "---|".repeat(lookalike_changes.len()));
    for r in rows.iter().filter(|r| r.name.ends_with("Bhattacharyya")) {
        let cells: Vec<String> = r
            .lookalikes_by_change
            .iter()
            .map(|o| {
                format!(
                    "{} / {} / {}",
                    o.correct,
                    o.wrong,
                    o.ambiguous_with_target + o.ambiguous_without
                )
            })
            .zip(&r.lookalike_gaps)
            .map(|(cell, gap)| format!("{cell} (gap {gap:.2})"))
            .collect();
        println!("| {} | {} |", r.name, cells.join(" | "));
    }
    Ok(())
}
