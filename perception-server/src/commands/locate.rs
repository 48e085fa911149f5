//! `perception-server locate --left L --right R --template T [--calib C] [--json]`:
//! the target's range and bearing in one stereo pair, offline, through the
//! server's own per-frame code (detect both views as one batch, identify,
//! refine, fuse; no tracker).

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use opencv::core::Mat;
use opencv::prelude::*;
use serde::Serialize;

use crate::calib::StereoCalibration;
use crate::fusion::{FusionConfig, FusionMethod};
use crate::ident::{IdentConfig, Template};
use crate::pose::pipeline::{PoseConfig, PosePipeline};
use crate::server::Perception;
use sf_shared::config::RigConfig;
use sf_shared::wire::StageTimings;

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Left camera image.
    #[arg(long)]
    pub left: PathBuf,
    /// Right camera image.
    #[arg(long)]
    pub right: PathBuf,
    /// Target template (JSON, from `enroll`).
    #[arg(long)]
    pub template: PathBuf,
    /// Stereo calibration (TOML from `calibrate`, or OpenCV YAML/XML);
    /// without it, the paper's rig (640x480, 54 deg, 94 mm) taken as rectified.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Range method: `keypoints` (default) or the paper's `centre`.
    #[arg(long, value_parser = ["keypoints", "centre"], default_value = "keypoints")]
    pub method: String,
    /// Print one JSON object instead of a sentence.
    #[arg(long)]
    pub json: bool,
}

/// What `locate` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Located {
    /// Whether the target was found in both views and fused.
    pub found: bool,
    /// Range along the optical axis, metres.
    pub range_m: Option<f64>,
    /// Bearing, degrees, positive left.
    pub bearing_deg: Option<f64>,
    /// One standard deviation of the range, metres.
    pub sigma_range_m: Option<f64>,
    /// Left-minus-right column, pixels.
    pub disparity_px: Option<f64>,
    /// The pair's similarity to the template (the lower of the two views).
    pub similarity: Option<f64>,
    /// `keypoints` or `centre`.
    pub method: &'static str,
    /// Why not, when not found.
    pub reason: Option<String>,
    /// People detected in each view.
    pub people: [usize; 2],
}

fn read(path: &Path) -> anyhow::Result<Mat> {
    Ok(crate::detect::read_image_bounded(
        path,
        opencv::imgcodecs::IMREAD_COLOR,
    )?)
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let left = read(&args.left)?;
    let right = read(&args.right)?;
    let template = Template::load(&args.template).context("loading the template")?;
    let method = if args.method == "centre" {
        FusionMethod::Centre
    } else {
        FusionMethod::Keypoints
    };
    let (rig, rectification) = match &args.calib {
        Some(path) => {
            let rectification = StereoCalibration::load(path)
                .and_then(|c| c.rectification())
                .with_context(|| format!("calibration {}", path.display()))?;
            (rectification.rig, Some(rectification))
        }
        None => {
            let rig = RigConfig {
                width_px: left.cols().max(0) as u32,
                height_px: left.rows().max(0) as u32,
                ..RigConfig::default()
            };
            (rig.pinhole(), None)
        }
    };
    let mut perception = Perception::new(
        PosePipeline::new(&PoseConfig::default()).context("loading the pose network")?,
        rig,
        rectification,
        FusionConfig {
            method,
            ..FusionConfig::default()
        },
        IdentConfig::default(),
    );
    let mut timings = StageTimings::default();
    let measured = perception
        .measure(&template, &left, &right, 0, None, &mut timings)
        .context("measuring the pair")?;
    let method_name = match method {
        FusionMethod::Centre => "centre",
        FusionMethod::Keypoints => "keypoints",
    };
    let people = [measured.left.people.len(), measured.right.people.len()];
    let located = match measured
        .association
        .as_ref()
        .map(|a| (a.best(), a.ambiguous))
    {
        Ok((Some(best), ambiguous)) => Located {
            found: true,
            range_m: Some(best.measurement.range_m),
            bearing_deg: Some(best.measurement.bearing_rad.to_degrees()),
            sigma_range_m: Some(best.measurement.sigma_range_m),
            disparity_px: Some(best.measurement.disparity_px),
            similarity: Some(best.similarity),
            method: method_name,
            reason: ambiguous.then(|| "ambiguous: another pair is as similar".to_string()),
            people,
        },
        Ok((None, _)) => not_found(method_name, "no pair".into(), people),
        Err(err) => not_found(method_name, err.to_string(), people),
    };
    let text = if args.json {
        serde_json::to_string(&located).context("encoding the result")?
    } else if let (true, Some(range), Some(bearing), Some(sigma)) = (
        located.found,
        located.range_m,
        located.bearing_deg,
        located.sigma_range_m,
    ) {
        format!(
            "target at {range:.3} m (sigma {sigma:.3} m), bearing {bearing:+.2} deg, disparity {:.2} px, similarity {:.3} ({method_name})",
            located.disparity_px.unwrap_or(f64::NAN),
            located.similarity.unwrap_or(f64::NAN),
        )
    } else {
        format!(
            "target not found: {}",
            located.reason.as_deref().unwrap_or("unknown")
        )
    };
    print_line(&text)
}

/// Prints a result line; a reader that stops early (`| head`) is not an error.
pub(crate) fn print_line(text: &str) -> anyhow::Result<()> {
    use std::io::Write as _;
    match writeln!(std::io::stdout(), "{text}") {
        Err(err) if err.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::from(err).context("cannot write the result"))
        }
        _ => Ok(()),
    }
}

fn not_found(method: &'static str, reason: String, people: [usize; 2]) -> Located {
    Located {
        found: false,
        range_m: None,
        bearing_deg: None,
        sigma_range_m: None,
        disparity_px: None,
        similarity: None,
        method,
        reason: Some(reason),
        people,
    }
}
