//! The annotated preview: what the server saw in the left camera, for people.
//!
//! ```text
//! ┌──────────────────────────────────────────────┐
//! │ TRACKING  2.00 m  +3.3 deg  sim 0.91          │  black banner, white text
//! │ r-near #812  2 people                         │
//! ├──────────────────────────────────────────────┤
//! │      ┌──────┐                                 │
//! │      │  o   │   o      every person: orange skeleton
//! │      │ /|\  │  /|\     the target: green skeleton and box
//! │      │ / \  │  / \                            │
//! │      └──────┘                                 │
//! └──────────────────────────────────────────────┘
//! ```
//!
//! The left image at full size: keypoints are in its pixels, so nothing is
//! rescaled, and at 640x480 and JPEG quality 80 a preview is a few tens of
//! kB, which at the default 1 Hz is nothing next to the stereo stream.
//! The target colour ([`TARGET_BGR`]) is drawn only inside the target's box
//! ([`target_box`]) so a reader (or a test) can find it by colour. Lines are
//! drawn without anti-aliasing: exact colours, and cheaper.
//!
//! Pure: image and detections in, image out; the service decides when one
//! is due ([`sf_shared::publish::PreviewPublisher::due`]) and publishes it.

use opencv::core::{Mat, Point, Rect, Scalar, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};
use sf_shared::wire::{TargetEstimate, TrackState};

use crate::pose::layout::LimbPair;
use crate::pose::Person;

/// Colour of the target's skeleton and box, BGR.
pub const TARGET_BGR: [u8; 3] = [0, 255, 0];
/// Colour of everyone else's skeleton, BGR.
pub const PERSON_BGR: [u8; 3] = [0, 140, 255];
/// Height of the text banner at the top, pixels.
pub const BANNER_PX: i32 = 44;
/// The target's box is its keypoint box grown by this much on every side.
pub const BOX_MARGIN_PX: i32 = 12;
/// JPEG quality of the published preview.
pub const JPEG_QUALITY: i32 = 80;

const TARGET_THICKNESS: i32 = 3;
const PERSON_THICKNESS: i32 = 2;
const KEYPOINT_RADIUS: i32 = 3;

/// Why a preview could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PreviewError {
    /// OpenCV refused to draw or encode.
    #[error("drawing the preview: {0}")]
    OpenCv(#[from] opencv::Error),
    /// The image is not 8-bit BGR.
    #[error("the preview needs an 8-bit BGR image, got type {mat_type} with {channels} channels")]
    NotBgr {
        /// OpenCV's type code.
        mat_type: i32,
        /// Its channels.
        channels: i32,
    },
}

/// What one preview shows.
#[derive(Debug, Clone, Copy)]
pub struct PreviewScene<'a> {
    /// The robot.
    pub robot_id: &'a str,
    /// Sequence of the frame the image is from.
    pub frame_sequence: u64,
    /// People found in the image.
    pub people: &'a [Person],
    /// Which of them is the target, if the tracker took one.
    pub target: Option<usize>,
    /// What was published for this frame.
    pub estimate: &'a TargetEstimate,
}

/// The banner's two lines: state with range, bearing and similarity (or
/// why there is no target), then robot, frame and people.
pub fn caption(scene: &PreviewScene<'_>) -> [String; 2] {
    let e = scene.estimate;
    let state = match e.state {
        TrackState::Tracking => "TRACKING",
        TrackState::Coasting => "COASTING (predicted)",
        TrackState::Lost => "NO TARGET (lost)",
        TrackState::Searching => "NO TARGET (searching)",
        TrackState::NoTemplate => "NO TARGET (no template)",
    };
    let mut first = match e.state {
        TrackState::Tracking | TrackState::Coasting => format!(
            "{state}  {:.2} m  {:+.1} deg  sim {:.2}",
            e.range_m,
            e.bearing_rad.to_degrees(),
            e.similarity
        ),
        _ => state.to_string(),
    };
    if e.ambiguous {
        first.push_str("  AMBIGUOUS");
    }
    let people = scene.people.len();
    let second = format!(
        "{} #{}  {people} {}",
        scene.robot_id,
        scene.frame_sequence,
        if people == 1 { "person" } else { "people" }
    );
    [first, second]
}

/// The box the target's highlight stays in: its keypoint box grown by
/// [`BOX_MARGIN_PX`], clipped to a `width` x `height` image, `[x, y, w, h]`.
pub fn target_box(person: &Person, width: i32, height: i32) -> Option<[i32; 4]> {
    let [x, y, w, h] = person.bbox()?;
    let x0 = ((x.floor() as i32) - BOX_MARGIN_PX).clamp(0, width - 1);
    let y0 = ((y.floor() as i32) - BOX_MARGIN_PX).clamp(0, height - 1);
    let x1 = (((x + w).ceil() as i32) + BOX_MARGIN_PX).clamp(0, width - 1);
    let y1 = (((y + h).ceil() as i32) + BOX_MARGIN_PX).clamp(0, height - 1);
    Some([x0, y0, x1 - x0 + 1, y1 - y0 + 1])
}

/// Whether a pixel (BGR) reads as the target colour, allowing for JPEG.
pub fn is_target_colour(bgr: [u8; 3]) -> bool {
    let [b, g, r] = bgr.map(i32::from);
    g >= 150 && g - b.max(r) >= 90
}

fn scalar([b, g, r]: [u8; 3]) -> Scalar {
    Scalar::new(f64::from(b), f64::from(g), f64::from(r), 0.0)
}

fn point(x: f32, y: f32) -> Point {
    Point::new(x.round() as i32, y.round() as i32)
}

fn draw_skeleton(
    image: &mut Mat,
    person: &Person,
    limbs: &[LimbPair],
    colour: Scalar,
    thickness: i32,
) -> opencv::Result<()> {
    let keypoint = |i: usize| person.keypoints.get(i).copied().flatten();
    for limb in limbs {
        if let (Some(a), Some(b)) = (keypoint(limb.a), keypoint(limb.b)) {
            imgproc::line(
                image,
                point(a.x, a.y),
                point(b.x, b.y),
                colour,
                thickness,
                imgproc::LINE_8,
                0,
            )?;
        }
    }
    for k in person.keypoints.iter().flatten() {
        imgproc::circle(
            image,
            point(k.x, k.y),
            KEYPOINT_RADIUS,
            colour,
            imgproc::FILLED,
            imgproc::LINE_8,
            0,
        )?;
    }
    Ok(())
}

/// Draws `scene` over a copy of `image` (8-bit BGR): every person's
/// skeleton along `limbs`, the target's in [`TARGET_BGR`] inside its box,
/// and the caption in a banner at the top.
pub fn draw(
    image: &Mat,
    limbs: &[LimbPair],
    scene: &PreviewScene<'_>,
) -> Result<Mat, PreviewError> {
    if image.typ() != opencv::core::CV_8UC3 {
        return Err(PreviewError::NotBgr {
            mat_type: image.typ(),
            channels: image.channels(),
        });
    }
    let mut out = image.try_clone()?;
    let (width, height) = (out.cols(), out.rows());
    let target = scene
        .target
        .filter(|i| *i < scene.people.len())
        .filter(|_| {
            matches!(
                scene.estimate.state,
                TrackState::Tracking | TrackState::Coasting
            )
        });
    for (i, person) in scene.people.iter().enumerate() {
        if Some(i) != target {
            draw_skeleton(
                &mut out,
                person,
                limbs,
                scalar(PERSON_BGR),
                PERSON_THICKNESS,
            )?;
        }
    }
    // The target last, so it is on top where people overlap.
    if let Some(person) = target.and_then(|i| scene.people.get(i)) {
        draw_skeleton(
            &mut out,
            person,
            limbs,
            scalar(TARGET_BGR),
            TARGET_THICKNESS,
        )?;
        if let Some([x, y, w, h]) = target_box(person, width, height) {
            // Inset so the thick outline (OpenCV widens a line by about half
            // its thickness each side, rounded up) stays inside the box.
            let inset = TARGET_THICKNESS;
            imgproc::rectangle(
                &mut out,
                Rect::new(
                    x + inset,
                    y + inset,
                    (w - 2 * inset).max(1),
                    (h - 2 * inset).max(1),
                ),
                scalar(TARGET_BGR),
                TARGET_THICKNESS,
                imgproc::LINE_8,
                0,
            )?;
        }
    }
    imgproc::rectangle(
        &mut out,
        Rect::new(0, 0, width, BANNER_PX.min(height)),
        Scalar::all(0.0),
        imgproc::FILLED,
        imgproc::LINE_8,
        0,
    )?;
    let [first, second] = caption(scene);
    for (line, baseline) in [(first, 18), (second, 38)] {
        imgproc::put_text(
            &mut out,
            &line,
            Point::new(6, baseline),
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.55,
            Scalar::all(255.0),
            1,
            imgproc::LINE_8,
            false,
        )?;
    }
    Ok(out)
}

/// [`draw`], then JPEG at [`JPEG_QUALITY`]: the bytes to publish.
pub fn render_jpeg(
    image: &Mat,
    limbs: &[LimbPair],
    scene: &PreviewScene<'_>,
) -> Result<Vec<u8>, PreviewError> {
    let drawn = draw(image, limbs, scene)?;
    Ok(encode_jpeg(&drawn, JPEG_QUALITY)?)
}

/// JPEG bytes of an 8-bit BGR image at `quality` (OpenCV's encoder).
pub fn encode_jpeg(image: &Mat, quality: i32) -> opencv::Result<Vec<u8>> {
    let mut buffer = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, quality]);
    imgcodecs::imencode(".jpg", image, &mut buffer, &params)?;
    Ok(buffer.to_vec())
}

#[cfg(test)]
mod tests;
