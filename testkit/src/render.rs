//! Renders what the two cameras see: a backdrop, a floor plane and the
//! people as billboards (cut-outs or rectangles), each placed in each eye
//! by [`crate::geometry`].
//!
//! Sub-pixel placement matters: at 6 m the paper's rig sees under 10 px of
//! disparity, so half a pixel of rounding would be a 5 % range error. Each
//! billboard is therefore drawn with an affine warp whose translation is the
//! exact projected edge (not a rounded copy), after an area-averaging
//! pre-shrink so that distant people are not aliased. People are drawn far
//! to near (painter's order), so nearer ones occlude.

use opencv::core::{Mat, Rect, Scalar, Size, Vec3b};
use opencv::prelude::*;
use opencv::{core, imgproc};
use sf_shared::geometry::PinholeRig;

use crate::appearance::{find_asset, full_alpha, read_bgr, Appearance};
use crate::camera::{EyeResponse, FrameCameras};
use crate::geometry::{
    bearing_rad, billboard_rect, visible_fraction, Billboard, Eye, ImageRect, RobotPose,
};
use crate::KitError;
use std::path::PathBuf;

/// Gain and gamma of the scene's light at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lighting {
    /// Linear gain.
    pub gain: f64,
    /// Gamma exponent.
    pub gamma: f64,
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            gain: 1.0,
            gamma: 1.0,
        }
    }
}

/// Plain wall colour (BGR) where there is no backdrop image.
const WALL_BGR: [f64; 3] = [150.0, 160.0, 170.0];
/// The two floor tile colours (BGR).
const FLOOR_BGR: [[u8; 3]; 2] = [[92, 104, 118], [128, 138, 150]];
/// Below this many pixels per tile the floor is drawn in its mean colour
/// (finer checkers would only alias).
const MIN_TILE_PX: f64 = 3.0;

/// What is behind the people: an optional image at infinity and an
/// optional floor plane.
#[derive(Debug, Clone)]
pub struct Backdrop {
    /// The image repeated (mirrored every other time) so that any window of
    /// the frame's width starting in the first period is inside it.
    strip: Option<Mat>,
    /// Width of one period (the image and its mirror), pixels.
    period_px: i32,
    /// Floor tile side, metres; `None` without a floor.
    floor_tile_m: Option<f64>,
}

impl Backdrop {
    /// A plain wall over a checkered floor.
    pub fn plain_floor(tile_m: f64) -> Self {
        Self {
            strip: None,
            period_px: 1,
            floor_tile_m: Some(tile_m),
        }
    }

    /// A backdrop of the image `file` (found in `dirs`; `None`: a plain
    /// wall) over a floor of `floor_tile_m` tiles (`None`: no floor).
    pub fn load(
        image: Option<&str>,
        floor_tile_m: Option<f64>,
        rig: &PinholeRig,
        dirs: &[PathBuf],
    ) -> Result<Self, KitError> {
        let Some(file) = image else {
            return Ok(Self {
                strip: None,
                period_px: 1,
                floor_tile_m,
            });
        };
        let image = read_bgr(&find_asset(file, dirs)?)?;
        let mut backdrop = Self::from_image(&image, rig)?;
        backdrop.floor_tile_m = floor_tile_m;
        Ok(backdrop)
    }

    /// A backdrop from an image (scaled to the frame height) with no floor.
    pub fn from_image(image: &Mat, rig: &PinholeRig) -> Result<Self, KitError> {
        let height = i32::try_from(rig.height_px).unwrap_or(i32::MAX);
        let width = i32::try_from(rig.width_px).unwrap_or(i32::MAX);
        let scaled_w = ((f64::from(image.cols()) * f64::from(height) / f64::from(image.rows()))
            .round() as i32)
            .max(1);
        let mut scaled = Mat::default();
        imgproc::resize(
            image,
            &mut scaled,
            Size::new(scaled_w, height),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )
        .map_err(KitError::cv("scaling the backdrop"))?;
        let mut mirrored = Mat::default();
        core::flip(&scaled, &mut mirrored, 1).map_err(KitError::cv("mirroring the backdrop"))?;
        let period_px = 2 * scaled_w;
        let mut strip = scaled.clone();
        let mut next_mirrored = true;
        while strip.cols() < period_px + width {
            let mut longer = Mat::default();
            let piece = if next_mirrored { &mirrored } else { &scaled };
            core::hconcat2(&strip, piece, &mut longer)
                .map_err(KitError::cv("tiling the backdrop"))?;
            strip = longer;
            next_mirrored = !next_mirrored;
        }
        Ok(Self {
            strip: Some(strip),
            period_px,
            floor_tile_m: None,
        })
    }

    /// `image` resized to exactly the rig's frame (a photo seen identically
    /// by both eyes at infinity, as the perception server's accuracy tests
    /// use), no floor; a turn of the robot wraps it round.
    pub fn fitted(image: &Mat, rig: &PinholeRig) -> Result<Self, KitError> {
        let height = i32::try_from(rig.height_px).unwrap_or(i32::MAX);
        let width = i32::try_from(rig.width_px).unwrap_or(i32::MAX);
        let mut scaled = Mat::default();
        imgproc::resize(
            image,
            &mut scaled,
            Size::new(width, height),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )
        .map_err(KitError::cv("fitting the backdrop"))?;
        let mut strip = Mat::default();
        core::hconcat2(&scaled, &scaled, &mut strip)
            .map_err(KitError::cv("tiling the backdrop"))?;
        Ok(Self {
            strip: Some(strip),
            period_px: width,
            floor_tile_m: None,
        })
    }

    /// The same backdrop with a floor of `tile_m` tiles (or none).
    pub fn with_floor(mut self, tile_m: Option<f64>) -> Self {
        self.floor_tile_m = tile_m;
        self
    }
}

/// A person placed in the robot's frame for one rendering.
#[derive(Debug, Clone, Copy)]
pub struct PlacedPerson<'a> {
    /// What they look like.
    pub appearance: &'a Appearance,
    /// Depth along the optical axes, metres.
    pub forward_m: f64,
    /// Left of the robot's centre, metres.
    pub left_m: f64,
    /// How far they move relative to the robot during the exposure,
    /// `(forward_m, left_m)`, centred on the capture (from half the
    /// exposure before it to half after): imperfect cameras smear them
    /// along its image. Zero: standing still.
    pub motion_m: (f64, f64),
}

impl<'a> PlacedPerson<'a> {
    /// `appearance` at depth `forward_m`, `left_m` to the left, still.
    pub fn new(appearance: &'a Appearance, forward_m: f64, left_m: f64) -> Self {
        Self {
            appearance,
            forward_m,
            left_m,
            motion_m: (0.0, 0.0),
        }
    }

    /// The same person moving by `motion_m` (forward, left) relative to the
    /// robot over the exposure.
    pub fn moving(mut self, motion_m: (f64, f64)) -> Self {
        self.motion_m = motion_m;
        self
    }

    /// Their image motion in `eye` over the exposure, pixels `(du, dv)`
    /// (the centre of the billboard from the exposure's start to its end).
    fn image_motion_px(&self, rig: &PinholeRig, camera_height_m: f64, eye: Eye) -> (f64, f64) {
        let (df, dl) = self.motion_m;
        if df == 0.0 && dl == 0.0 {
            return (0.0, 0.0);
        }
        let at = |s: f64| {
            let b = Billboard {
                forward_m: self.forward_m + s * df,
                left_m: self.left_m + s * dl,
                ..self.billboard()
            };
            billboard_rect(rig, camera_height_m, eye, &b)
        };
        match (at(-0.5), at(0.5)) {
            (Some(a), Some(b)) => (
                b.centre_u() - a.centre_u(),
                (b.v0 + b.v1 - a.v0 - a.v1) / 2.0,
            ),
            _ => (0.0, 0.0),
        }
    }

    fn billboard(&self) -> Billboard {
        Billboard {
            forward_m: self.forward_m,
            left_m: self.left_m,
            width_m: self.appearance.width_m(),
            height_m: self.appearance.height_m,
            bottom_m: self.appearance.bottom_m,
        }
    }
}

/// The camera side of one rendering.
#[derive(Debug, Clone, Copy)]
pub struct SceneView<'a> {
    /// The rig.
    pub rig: PinholeRig,
    /// Height of the optical centres above the floor, metres.
    pub camera_height_m: f64,
    /// What is behind the people.
    pub backdrop: &'a Backdrop,
    /// The robot's true pose (moves the floor and pans the backdrop).
    pub pose: RobotPose,
    /// Gain and gamma of the scene.
    pub lighting: Lighting,
    /// Standard deviation of the sensor noise, grey levels (0: none).
    pub noise_sigma: f64,
    /// Seed of the noise; each eye draws its own stream from it.
    pub noise_seed: u64,
    /// Imperfect cameras ([`crate::camera`]) in this frame: each eye's own
    /// response and noise (instead of `noise_sigma` / `noise_seed`), motion
    /// blur, the right eye's offset and roll. `None`: ideal cameras.
    pub cameras: Option<FrameCameras>,
}

impl<'a> SceneView<'a> {
    /// The paper's rig at 1 m height, at the origin, neutral light, no noise.
    pub fn paper(backdrop: &'a Backdrop) -> Self {
        Self {
            rig: PinholeRig::paper(),
            camera_height_m: 1.0,
            backdrop,
            pose: RobotPose::default(),
            lighting: Lighting::default(),
            noise_sigma: 0.0,
            noise_seed: 0,
            cameras: None,
        }
    }
}

/// The true geometry of one person in one rendered pair.
#[derive(Debug, Clone, PartialEq)]
pub struct PersonTruth {
    /// Depth along the optical axes, metres (the wire's `range_m`).
    pub range_m: f64,
    /// Left of the robot's centre, metres.
    pub left_m: f64,
    /// Floor distance from the robot's centre, metres.
    pub distance_m: f64,
    /// Bearing from the robot's centre, radians, positive to the left.
    pub bearing_rad: f64,
    /// The billboard in the left image (`None`: too near to draw).
    pub left_rect: Option<ImageRect>,
    /// The billboard in the right image.
    pub right_rect: Option<ImageRect>,
    /// Exact disparity of the billboard's centre line, pixels.
    pub disparity_px: f64,
    /// Fraction of the billboard seen in the left image (in frame, unoccluded).
    pub visible_left: f64,
    /// Fraction seen in the right image.
    pub visible_right: f64,
}

impl PersonTruth {
    /// Seen well enough in both eyes that a detector should find them.
    pub fn visible(&self) -> bool {
        self.visible_left >= 0.5 && self.visible_right >= 0.5
    }
}

/// A rendered stereo pair and the truth of every person in it (in the
/// order the people were given).
#[derive(Debug, Clone)]
pub struct RenderedPair {
    /// Left image, 8-bit BGR.
    pub left: Mat,
    /// Right image, 8-bit BGR.
    pub right: Mat,
    /// Per person, in input order.
    pub truth: Vec<PersonTruth>,
}

/// Renders both eyes with the same people (a synchronised pair).
pub fn composite_pair(
    view: &SceneView<'_>,
    people: &[PlacedPerson<'_>],
) -> Result<RenderedPair, KitError> {
    composite_pair_skewed(view, people, people)
}

/// Renders the left eye with `left_people` and the right eye with
/// `right_people` (the same people a moment later, for capture skew); the
/// truth is that of the left capture, visibility per eye.
pub fn composite_pair_skewed(
    view: &SceneView<'_>,
    left_people: &[PlacedPerson<'_>],
    right_people: &[PlacedPerson<'_>],
) -> Result<RenderedPair, KitError> {
    let left = render_eye(view, Eye::Left, left_people)?;
    let right = render_eye(view, Eye::Right, right_people)?;
    let truth = truth_of_skewed(&view.rig, view.camera_height_m, left_people, right_people);
    Ok(RenderedPair { left, right, truth })
}

/// The truth of `people` seen by a synchronised pair, without drawing.
pub fn truth_of(
    rig: &PinholeRig,
    camera_height_m: f64,
    people: &[PlacedPerson<'_>],
) -> Vec<PersonTruth> {
    truth_of_skewed(rig, camera_height_m, people, people)
}

/// Visibility of each person in one eye: in frame and not behind a nearer one.
fn visibilities(
    rig: &PinholeRig,
    camera_height_m: f64,
    eye: Eye,
    people: &[PlacedPerson<'_>],
) -> (Vec<Option<ImageRect>>, Vec<f64>) {
    let rects: Vec<Option<ImageRect>> = people
        .iter()
        .map(|p| billboard_rect(rig, camera_height_m, eye, &p.billboard()))
        .collect();
    let seen = people
        .iter()
        .zip(&rects)
        .map(|(person, rect)| {
            let Some(rect) = rect else { return 0.0 };
            let nearer: Vec<ImageRect> = people
                .iter()
                .zip(&rects)
                .filter(|(other, _)| other.forward_m < person.forward_m)
                .filter_map(|(_, r)| *r)
                .collect();
            visible_fraction(rig, rect, &nearer)
        })
        .collect();
    (rects, seen)
}

/// The truth at the left capture, visibility per eye (the right eye sees
/// `right_people`, index for index).
pub fn truth_of_skewed(
    rig: &PinholeRig,
    camera_height_m: f64,
    left_people: &[PlacedPerson<'_>],
    right_people: &[PlacedPerson<'_>],
) -> Vec<PersonTruth> {
    let (left_rects, left_seen) = visibilities(rig, camera_height_m, Eye::Left, left_people);
    let (right_rects, right_seen) = visibilities(rig, camera_height_m, Eye::Right, right_people);
    left_people
        .iter()
        .enumerate()
        .map(|(i, p)| PersonTruth {
            range_m: p.forward_m,
            left_m: p.left_m,
            distance_m: p.forward_m.hypot(p.left_m),
            bearing_rad: bearing_rad(p.forward_m, p.left_m),
            left_rect: left_rects[i],
            right_rect: right_rects.get(i).copied().flatten(),
            disparity_px: rig.disparity_px_at(p.forward_m),
            visible_left: left_seen[i],
            visible_right: right_seen.get(i).copied().unwrap_or(0.0),
        })
        .collect()
}

/// Renders one eye.
pub fn render_eye(
    view: &SceneView<'_>,
    eye: Eye,
    people: &[PlacedPerson<'_>],
) -> Result<Mat, KitError> {
    let rig = &view.rig;
    let mut frame = backdrop_frame(view)?;
    if let Some(tile_m) = view.backdrop.floor_tile_m {
        draw_floor(&mut frame, view, eye, tile_m)?;
    }
    let rects: Vec<Option<ImageRect>> = people
        .iter()
        .map(|p| billboard_rect(rig, view.camera_height_m, eye, &p.billboard()))
        .collect();
    let mut order: Vec<usize> = (0..people.len()).collect();
    order.sort_by(|&a, &b| people[b].forward_m.total_cmp(&people[a].forward_m));
    let blur_people = view.cameras.is_some_and(|c| c.motion_blur);
    for i in order {
        if let Some(rect) = rects[i] {
            let smear_px = if blur_people {
                people[i].image_motion_px(rig, view.camera_height_m, eye)
            } else {
                (0.0, 0.0)
            };
            draw_billboard(&mut frame, people[i].appearance, &rect, smear_px)?;
        }
    }
    let Some(cameras) = view.cameras else {
        apply_lighting(&mut frame, view.lighting)?;
        if view.noise_sigma > 0.0 {
            let eye_salt = match eye {
                Eye::Left => 0x1EF7,
                Eye::Right => 0x6127,
            };
            add_noise(&mut frame, view.noise_sigma, view.noise_seed ^ eye_salt)?;
        }
        return Ok(frame);
    };
    // The optics first (smear over the exposure, the right camera's pose),
    // then the sensor (response, noise); JPEG is the robot agent's.
    if cameras.motion_blur {
        smear(&mut frame, cameras.turn_blur_px, 0.0)?;
    }
    if eye == Eye::Right {
        offset_and_roll(
            &mut frame,
            rig,
            cameras.right_vertical_px,
            cameras.right_roll_rad,
        )?;
    }
    crate::lens::distort_image(&mut frame, rig, cameras.lens)?;
    let own = cameras.eye(eye);
    apply_response(&mut frame, view.lighting, &own.response)?;
    if own.response.noise_sigma > 0.0 {
        add_noise(&mut frame, own.response.noise_sigma, own.noise_seed)?;
    }
    Ok(frame)
}

/// The scene's lighting and then one eye's response, as one table per
/// channel: `out = 255 * (gain * wb_c * light(in/255))^gamma`, saturated.
pub fn apply_response(
    frame: &mut Mat,
    lighting: Lighting,
    response: &EyeResponse,
) -> Result<(), KitError> {
    let table: Vec<Vec3b> = (0..256)
        .map(|i| {
            let x = f64::from(i) / 255.0;
            let lit = (lighting.gain * x.powf(lighting.gamma)).clamp(0.0, 1.0);
            Vec3b::from(response.white_balance.map(|wb| {
                let sensed = (response.gain * wb * lit).clamp(0.0, 1.0);
                (255.0 * sensed.powf(response.gamma))
                    .round()
                    .clamp(0.0, 255.0) as u8
            }))
        })
        .collect();
    let lut = Mat::from_slice(&table).map_err(KitError::cv("building the response table"))?;
    let mut out = Mat::default();
    core::lut(&*frame, &lut, &mut out).map_err(KitError::cv("applying the cameras' response"))?;
    *frame = out;
    Ok(())
}

/// A normalised kernel that averages along the segment from `-(du, dv)/2`
/// to `+(du, dv)/2` (a box blur along a motion), sampled finely and
/// splatted bilinearly; `None` when the motion is under a quarter pixel.
fn line_kernel(du: f64, dv: f64) -> Result<Option<Mat>, KitError> {
    let length = du.hypot(dv);
    if !length.is_finite() || length < 0.25 {
        return Ok(None);
    }
    let rx = (du.abs() / 2.0).ceil() as i32 + 1;
    let ry = (dv.abs() / 2.0).ceil() as i32 + 1;
    let (w, h) = (2 * rx + 1, 2 * ry + 1);
    let mut weights = vec![0f32; (w * h) as usize];
    let samples = (length * 8.0).ceil() as i32 + 1;
    for k in 0..samples {
        let s = f64::from(k) / f64::from(samples - 1) - 0.5;
        let (x, y) = (f64::from(rx) + s * du, f64::from(ry) + s * dv);
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        for (cx, cy, wgt) in [
            (x0, y0, (1.0 - fx) * (1.0 - fy)),
            (x0 + 1.0, y0, fx * (1.0 - fy)),
            (x0, y0 + 1.0, (1.0 - fx) * fy),
            (x0 + 1.0, y0 + 1.0, fx * fy),
        ] {
            let (cx, cy) = (cx as i32, cy as i32);
            if (0..w).contains(&cx) && (0..h).contains(&cy) {
                weights[(cy * w + cx) as usize] += wgt as f32;
            }
        }
    }
    let total: f32 = weights.iter().sum();
    for v in &mut weights {
        *v /= total;
    }
    let flat = Mat::from_slice(&weights).map_err(KitError::cv("building a blur kernel"))?;
    let kernel = flat
        .reshape(1, h)
        .map_err(KitError::cv("shaping a blur kernel"))?
        .try_clone()
        .map_err(KitError::cv("copying a blur kernel"))?;
    Ok(Some(kernel))
}

/// Box-blurs `image` along the motion `(du, dv)` pixels, centred (edges
/// replicated); nothing under a quarter pixel.
pub fn smear(image: &mut Mat, du: f64, dv: f64) -> Result<(), KitError> {
    smear_with_border(image, du, dv, core::BORDER_REPLICATE)
}

fn smear_with_border(image: &mut Mat, du: f64, dv: f64, border: i32) -> Result<(), KitError> {
    let Some(kernel) = line_kernel(du, dv)? else {
        return Ok(());
    };
    let mut out = Mat::default();
    imgproc::filter_2d(
        &*image,
        &mut out,
        -1,
        &kernel,
        core::Point::new(-1, -1),
        0.0,
        border,
    )
    .map_err(KitError::cv("smearing over the exposure"))?;
    *image = out;
    Ok(())
}

/// Moves the image `down_px` down and rolls it by `roll_rad` about the
/// principal point (the right camera's residual misalignment); edges
/// replicated.
fn offset_and_roll(
    frame: &mut Mat,
    rig: &PinholeRig,
    down_px: f64,
    roll_rad: f64,
) -> Result<(), KitError> {
    if down_px == 0.0 && roll_rad == 0.0 {
        return Ok(());
    }
    // OpenCV addresses pixel centres: the principal point is at c - 0.5.
    let centre = core::Point2f::new((rig.cx_px - 0.5) as f32, (rig.cy_px - 0.5) as f32);
    let mut affine = imgproc::get_rotation_matrix_2d(centre, roll_rad.to_degrees(), 1.0)
        .map_err(KitError::cv("building the roll"))?;
    *affine
        .at_2d_mut::<f64>(1, 2)
        .map_err(KitError::cv("offsetting the right eye"))? += down_px;
    let mut out = Mat::default();
    let size = frame
        .size()
        .map_err(KitError::cv("reading the frame size"))?;
    imgproc::warp_affine(
        &*frame,
        &mut out,
        &affine,
        size,
        imgproc::INTER_LINEAR,
        core::BORDER_REPLICATE,
        Scalar::default(),
    )
    .map_err(KitError::cv("rolling the right eye"))?;
    *frame = out;
    Ok(())
}

/// The backdrop image window for the robot's heading, or the plain wall.
fn backdrop_frame(view: &SceneView<'_>) -> Result<Mat, KitError> {
    let rig = &view.rig;
    let (w, h) = (rig.width_px as i32, rig.height_px as i32);
    let Some(strip) = &view.backdrop.strip else {
        return Mat::new_rows_cols_with_default(
            h,
            w,
            core::CV_8UC3,
            Scalar::new(WALL_BGR[0], WALL_BGR[1], WALL_BGR[2], 0.0),
        )
        .map_err(KitError::cv("allocating a frame"));
    };
    // Things at infinity move by f*dtheta pixels when the robot turns; a
    // left turn (heading up) moves the scene to the right in the image.
    let shift_px = (-rig.focal_px * view.pose.heading_rad).round() as i64;
    let period = i64::from(view.backdrop.period_px.max(1));
    let x0 = shift_px.rem_euclid(period) as i32;
    let window =
        Mat::roi(strip, Rect::new(x0, 0, w, h)).map_err(KitError::cv("panning the backdrop"))?;
    window
        .try_clone()
        .map_err(KitError::cv("copying the backdrop"))
}

/// Paints the floor plane below the horizon with exact geometry: each
/// pixel's ray meets the floor at `Z = f*h / (v - cy)`.
fn draw_floor(
    frame: &mut Mat,
    view: &SceneView<'_>,
    eye: Eye,
    tile_m: f64,
) -> Result<(), KitError> {
    let rig = view.rig;
    let (w, h) = (rig.width_px as usize, rig.height_px as usize);
    let eye_left_m = eye.left_offset_m(&rig);
    let mean = [0usize, 1, 2]
        .map(|c| ((u16::from(FLOOR_BGR[0][c]) + u16::from(FLOOR_BGR[1][c])) / 2) as u8);
    let data = frame
        .data_bytes_mut()
        .map_err(KitError::cv("writing the floor"))?;
    for row in 0..h {
        let below_horizon_px = row as f64 + 0.5 - rig.cy_px;
        if below_horizon_px <= 0.0 {
            continue;
        }
        let depth_m = rig.focal_px * view.camera_height_m / below_horizon_px;
        let tile_px = rig.focal_px * tile_m / depth_m;
        for col in 0..w {
            let colour = if tile_px < MIN_TILE_PX {
                mean
            } else {
                let x_cam_m = (col as f64 + 0.5 - rig.cx_px) * depth_m / rig.focal_px;
                let (x_m, y_m) = view.pose.to_world(depth_m, eye_left_m - x_cam_m);
                let parity = ((x_m / tile_m).floor() + (y_m / tile_m).floor()).rem_euclid(2.0);
                FLOOR_BGR[usize::from(parity >= 1.0)]
            };
            let at = (row * w + col) * 3;
            if let Some(px) = data.get_mut(at..at + 3) {
                px.copy_from_slice(&colour);
            }
        }
    }
    Ok(())
}

/// Draws `person` so that its crop exactly fills `rect` (continuous
/// coordinates), clipped to the frame, through its alpha (a cut-out) or
/// whole (a rectangle). Pixels where the warped alpha is 0 are not touched.
/// `smear_px` is the person's image motion over the exposure (zero: sharp).
fn draw_billboard(
    frame: &mut Mat,
    person: &Appearance,
    rect: &ImageRect,
    smear_px: (f64, f64),
) -> Result<(), KitError> {
    if rect.width() < 1.0 || rect.height() < 1.0 {
        return Ok(());
    }
    let crop = &person.image;
    let alpha_full = match &person.alpha {
        Some(alpha) => alpha.clone(),
        None => full_alpha(crop)?,
    };
    // Premultiply: the warp then blends colour and coverage the same way.
    let premultiplied = premultiply(crop, &alpha_full)?;
    // Shrink by area averaging first; the warp then only fine-tunes.
    let scale = rect.height() / f64::from(crop.rows());
    let (source, source_alpha) = if scale < 0.8 {
        let w = ((f64::from(crop.cols()) * scale).round() as i32).max(1);
        let h = ((f64::from(crop.rows()) * scale).round() as i32).max(1);
        (shrink(&premultiplied, w, h)?, shrink(&alpha_full, w, h)?)
    } else {
        (premultiplied, alpha_full)
    };
    let source = &source;
    let sx = rect.width() / f64::from(source.cols());
    let sy = rect.height() / f64::from(source.rows());
    // The edges ramp over one source pixel centred on the exact edge; the
    // window must hold the whole ramp or the cut would shift the edge.
    // A smear spreads it by half its motion either way.
    let margin = (sx.max(sy) / 2.0).ceil() as i32
        + 1
        + (smear_px.0.abs().max(smear_px.1.abs()) / 2.0).ceil() as i32;
    let (fw, fh) = (frame.cols(), frame.rows());
    let u0 = (rect.u0.floor() as i32 - margin).max(0);
    let v0 = (rect.v0.floor() as i32 - margin).max(0);
    let u1 = (rect.u1.ceil() as i32 + margin).min(fw);
    let v1 = (rect.v1.ceil() as i32 + margin).min(fh);
    if u1 <= u0 || v1 <= v0 {
        return Ok(());
    }
    // Source pixel j covers [j, j+1) and OpenCV addresses pixel centres, so
    // its centre j (cv) is at rect.u0 + sx*(j+0.5) continuous, which is
    // that minus 0.5 in the destination's cv coordinates.
    let tx = rect.u0 + 0.5 * sx - 0.5 - f64::from(u0);
    let ty = rect.v0 + 0.5 * sy - 0.5 - f64::from(v0);
    let affine = Mat::from_slice_2d(&[[sx, 0.0, tx], [0.0, sy, ty]])
        .map_err(KitError::cv("building the warp"))?;
    let size = Size::new(u1 - u0, v1 - v0);
    // Warp the premultiplied crop against black and its alpha the same
    // way: at the billboard's (or the cut-out's) edges the alpha is the
    // fraction of each pixel the person covers and the colour is already
    // premultiplied by it, so `out = fg + (1 - alpha) * bg` places the edges
    // to 1/255 px.
    let mut fg = Mat::default();
    imgproc::warp_affine(
        source,
        &mut fg,
        &affine,
        size,
        imgproc::INTER_LINEAR,
        core::BORDER_CONSTANT,
        Scalar::default(),
    )
    .map_err(KitError::cv("drawing a person"))?;
    let mut alpha = Mat::default();
    imgproc::warp_affine(
        &source_alpha,
        &mut alpha,
        &affine,
        size,
        imgproc::INTER_LINEAR,
        core::BORDER_CONSTANT,
        Scalar::default(),
    )
    .map_err(KitError::cv("warping the mask"))?;
    // Colour and coverage smear alike (premultiplied), against nothing
    // outside the window.
    smear_with_border(&mut fg, smear_px.0, smear_px.1, core::BORDER_CONSTANT)?;
    smear_with_border(&mut alpha, smear_px.0, smear_px.1, core::BORDER_CONSTANT)?;
    let window_rect = Rect::new(u0, v0, u1 - u0, v1 - v0);
    let mut blended = Mat::roi(frame, window_rect)
        .map_err(KitError::cv("selecting the billboard window"))?
        .try_clone()
        .map_err(KitError::cv("copying the billboard window"))?;
    {
        let fg_bytes = fg
            .data_bytes()
            .map_err(KitError::cv("reading the person"))?;
        let alpha_bytes = alpha
            .data_bytes()
            .map_err(KitError::cv("reading the mask"))?;
        let out = blended
            .data_bytes_mut()
            .map_err(KitError::cv("blending the person"))?;
        for (i, &a) in alpha_bytes.iter().enumerate() {
            if a == 0 {
                continue;
            }
            let keep = 255 - u16::from(a);
            for c in 0..3 {
                let at = 3 * i + c;
                if let (Some(o), Some(&f)) = (out.get_mut(at), fg_bytes.get(at)) {
                    let mixed = u16::from(f) + (u16::from(*o) * keep + 127) / 255;
                    *o = mixed.min(255) as u8;
                }
            }
        }
    }
    let mut window =
        Mat::roi_mut(frame, window_rect).map_err(KitError::cv("selecting the billboard window"))?;
    blended
        .copy_to(&mut window)
        .map_err(KitError::cv("writing the billboard window"))
}

/// `image * alpha / 255`, per channel, rounded.
fn premultiply(image: &Mat, alpha: &Mat) -> Result<Mat, KitError> {
    let mut alpha3 = Mat::default();
    imgproc::cvt_color_def(alpha, &mut alpha3, imgproc::COLOR_GRAY2BGR)
        .map_err(KitError::cv("widening the alpha"))?;
    let mut out = Mat::default();
    core::multiply(image, &alpha3, &mut out, 1.0 / 255.0, -1)
        .map_err(KitError::cv("premultiplying a person"))?;
    Ok(out)
}

fn shrink(image: &Mat, w: i32, h: i32) -> Result<Mat, KitError> {
    let mut small = Mat::default();
    imgproc::resize(
        image,
        &mut small,
        Size::new(w, h),
        0.0,
        0.0,
        imgproc::INTER_AREA,
    )
    .map_err(KitError::cv("shrinking a person"))?;
    Ok(small)
}

/// `out = 255 * gain * (in/255)^gamma`, saturated.
pub fn apply_lighting(frame: &mut Mat, lighting: Lighting) -> Result<(), KitError> {
    if lighting.gain == 1.0 && lighting.gamma == 1.0 {
        return Ok(());
    }
    let table: Vec<u8> = (0..256)
        .map(|i| {
            let x = f64::from(i) / 255.0;
            (255.0 * lighting.gain * x.powf(lighting.gamma))
                .round()
                .clamp(0.0, 255.0) as u8
        })
        .collect();
    let lut = Mat::from_slice(&table).map_err(KitError::cv("building the lighting table"))?;
    let mut lit = Mat::default();
    core::lut(&*frame, &lut, &mut lit).map_err(KitError::cv("applying the lighting"))?;
    *frame = lit;
    Ok(())
}

/// Adds zero-mean Gaussian noise of `sigma` grey levels, saturated,
/// from a stream seeded with `seed`.
pub fn add_noise(frame: &mut Mat, sigma: f64, seed: u64) -> Result<(), KitError> {
    let mut noise =
        Mat::new_rows_cols_with_default(frame.rows(), frame.cols(), core::CV_16SC3, 0.into())
            .map_err(KitError::cv("allocating noise"))?;
    // OpenCV's RNG treats a zero state as a fixed non-zero one; any seed works.
    let mut rng = core::RNG::new(seed).map_err(KitError::cv("seeding noise"))?;
    rng.fill(
        &mut noise,
        core::RNG_NORMAL,
        &Scalar::all(0.0),
        &Scalar::all(sigma),
        false,
    )
    .map_err(KitError::cv("drawing noise"))?;
    let mut noisy = Mat::default();
    core::add(
        &*frame,
        &noise,
        &mut noisy,
        &core::no_array(),
        core::CV_8UC3,
    )
    .map_err(KitError::cv("adding noise"))?;
    *frame = noisy;
    Ok(())
}

/// Mean BGR of the pixels of `frame` inside `rect` (clipped), for tests and
/// checks of the lighting; `None` if nothing of it is in the frame.
pub fn mean_bgr_in(frame: &Mat, rect: &ImageRect) -> Result<Option<[f64; 3]>, KitError> {
    let u0 = rect.u0.ceil().max(0.0) as i32;
    let v0 = rect.v0.ceil().max(0.0) as i32;
    let u1 = (rect.u1.floor() as i32).min(frame.cols());
    let v1 = (rect.v1.floor() as i32).min(frame.rows());
    if u1 <= u0 || v1 <= v0 {
        return Ok(None);
    }
    let window = Mat::roi(frame, Rect::new(u0, v0, u1 - u0, v1 - v0))
        .map_err(KitError::cv("selecting a window"))?;
    let mean = core::mean(&window, &core::no_array()).map_err(KitError::cv("averaging"))?;
    Ok(Some([mean[0], mean[1], mean[2]]))
}

/// Column-wise profile helper for tests: the BGR pixel at `(row, col)`.
pub fn pixel(frame: &Mat, row: i32, col: i32) -> Result<[u8; 3], KitError> {
    let px = frame
        .at_2d::<Vec3b>(row, col)
        .map_err(KitError::cv("reading a pixel"))?;
    Ok([px[0], px[1], px[2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic "person": a solid colour crop, 40x120 px.
    fn solid(bgr: [f64; 3], height_m: f64) -> Appearance {
        let image = Mat::new_rows_cols_with_default(
            120,
            40,
            core::CV_8UC3,
            Scalar::new(bgr[0], bgr[1], bgr[2], 0.0),
        )
        .expect("mat");
        Appearance {
            name: "solid".into(),
            image,
            alpha: None,
            height_m,
            bottom_m: 0.0,
            facing: crate::Facing::Back,
        }
    }

    /// Sub-pixel centre of the columns of row `row` close to `bgr`,
    /// weighting edge pixels by how much of the colour they carry.
    fn coloured_centre(frame: &Mat, row: i32, bgr: [u8; 3], wall: [u8; 3]) -> f64 {
        let (mut sum, mut weight) = (0.0, 0.0);
        for col in 0..frame.cols() {
            let px = pixel(frame, row, col).expect("px");
            // Fraction of the way from the wall colour to the person colour.
            let mut fraction = 0.0;
            let mut channels = 0.0;
            for c in 0..3 {
                let span = f64::from(bgr[c]) - f64::from(wall[c]);
                if span.abs() > 20.0 {
                    fraction += (f64::from(px[c]) - f64::from(wall[c])) / span;
                    channels += 1.0;
                }
            }
            let f = (fraction / channels).clamp(0.0, 1.0);
            if f > 0.02 {
                sum += f * (f64::from(col) + 0.5);
                weight += f;
            }
        }
        sum / weight
    }

    #[test]
    fn rendered_disparity_matches_the_geometry_to_a_tenth_of_a_pixel() {
        let backdrop = Backdrop {
            strip: None,
            period_px: 1,
            floor_tile_m: None,
        };
        let view = SceneView::paper(&backdrop);
        let person = solid([0.0, 0.0, 250.0], 1.7);
        let wall = WALL_BGR.map(|c| c as u8);
        for z in [1.5, 2.0, 3.7, 6.0] {
            let pair =
                composite_pair(&view, &[PlacedPerson::new(&person, z, 0.3)]).expect("render");
            // A row at camera height is always inside the billboard.
            let row = view.rig.cy_px as i32;
            let ul = coloured_centre(&pair.left, row, [0, 0, 250], wall);
            let ur = coloured_centre(&pair.right, row, [0, 0, 250], wall);
            let truth = &pair.truth[0];
            assert!(
                (ul - ur - view.rig.disparity_px_at(z)).abs() < 0.1,
                "z={z}: measured {} px, exact {} px",
                ul - ur,
                truth.disparity_px
            );
            let rect = truth.left_rect.expect("drawn");
            assert!(
                (ul - rect.centre_u()).abs() < 0.1,
                "z={z}: {ul} vs {}",
                rect.centre_u()
            );
            assert!(truth.visible());
            assert_eq!(truth.range_m, z);
        }
    }

    /// A 60x160 crop of solid colour whose mask is an ellipse.
    fn ellipse_cutout() -> (Appearance, Mat) {
        let mut person = solid([20.0, 200.0, 240.0], 1.7);
        person.image = Mat::new_rows_cols_with_default(
            160,
            60,
            core::CV_8UC3,
            Scalar::new(20.0, 200.0, 240.0, 0.0),
        )
        .expect("mat");
        let mut mask =
            Mat::new_rows_cols_with_default(160, 60, core::CV_8UC1, Scalar::all(0.0)).expect("m");
        imgproc::ellipse(
            &mut mask,
            core::Point::new(30, 80),
            Size::new(22, 70),
            0.0,
            0.0,
            360.0,
            Scalar::all(255.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .expect("ellipse");
        let person = person
            .with_mask(&mask, std::path::Path::new("ellipse.png"))
            .expect("mask");
        (person, mask)
    }

    #[test]
    fn a_cutout_changes_no_backdrop_pixel_outside_its_mask() {
        let backdrop = Backdrop::plain_floor(0.25);
        let view = SceneView::paper(&backdrop);
        let (person, mask) = ellipse_cutout();
        // 1.6 m: drawn larger than the crop (no pre-shrink); 5 m: shrunk.
        for (z, slack_crop_px) in [(1.6, 1.5), (5.0, 4.0)] {
            let placed = [PlacedPerson::new(&person, z, 0.2)];
            let with = render_eye(&view, Eye::Left, &placed).expect("render");
            let without = render_eye(&view, Eye::Left, &[]).expect("render");
            let rect = truth_of(&view.rig, view.camera_height_m, &placed)[0]
                .left_rect
                .expect("drawn");
            let (sx, sy) = (rect.width() / 60.0, rect.height() / 160.0);
            let near_mask = |u: f64, v: f64| {
                let (cu, cv) = ((u - rect.u0) / sx, (v - rect.v0) / sy);
                let s = slack_crop_px;
                let (r0, r1) = ((cv - s).floor() as i32, (cv + s).ceil() as i32);
                let (c0, c1) = ((cu - s).floor() as i32, (cu + s).ceil() as i32);
                (r0.max(0)..r1.min(160)).any(|r| {
                    (c0.max(0)..c1.min(60)).any(|c| *mask.at_2d::<u8>(r, c).expect("px") > 0)
                })
            };
            let (mut changed, mut inside_changed) = (0, 0);
            for row in 0..with.rows() {
                for col in 0..with.cols() {
                    let a = pixel(&with, row, col).expect("px");
                    let b = pixel(&without, row, col).expect("px");
                    if a != b {
                        changed += 1;
                        let (u, v) = (f64::from(col) + 0.5, f64::from(row) + 0.5);
                        assert!(
                            near_mask(u, v),
                            "z={z}: backdrop pixel ({col}, {row}) outside the mask changed"
                        );
                        inside_changed += 1;
                    }
                }
            }
            // The ellipse covers pi/4 of its bounding box; the crop's corners
            // (outside it) are not drawn, so far fewer than the rectangle's
            // pixels change.
            let rect_px = rect.width() * rect.height();
            assert!(changed > 0 && inside_changed == changed);
            let fraction = f64::from(changed) / rect_px;
            assert!((0.45..0.75).contains(&fraction), "z={z}: {fraction}");
            // The centre shows the person's colour.
            let centre = pixel(
                &with,
                rect.v0 as i32 + (rect.height() / 2.0) as i32,
                rect.centre_u() as i32,
            )
            .expect("px");
            assert_eq!(centre, [20, 200, 240], "z={z}");
        }
    }

    #[test]
    fn nearer_people_occlude_farther_ones_in_either_input_order() {
        let backdrop = Backdrop::plain_floor(0.5);
        let view = SceneView::paper(&backdrop);
        let red = solid([0.0, 0.0, 250.0], 1.7);
        let green = solid([0.0, 250.0, 0.0], 1.7);
        for people in [
            [
                PlacedPerson::new(&red, 4.0, 0.0),
                PlacedPerson::new(&green, 2.0, 0.0),
            ],
            [
                PlacedPerson::new(&green, 2.0, 0.0),
                PlacedPerson::new(&red, 4.0, 0.0),
            ],
        ] {
            let pair = composite_pair(&view, &people).expect("render");
            let centre = pixel(&pair.left, 240, 320).expect("px");
            assert!(centre[1] > 200 && centre[2] < 50, "{centre:?}");
            let red_truth = if people[0].forward_m == 4.0 {
                &pair.truth[0]
            } else {
                &pair.truth[1]
            };
            assert!(red_truth.visible_left < 0.05, "{red_truth:?}");
            assert!(!red_truth.visible());
        }
    }

    #[test]
    fn lighting_scales_intensity_by_gain_and_gamma() {
        let mut frame =
            Mat::new_rows_cols_with_default(4, 4, core::CV_8UC3, Scalar::all(128.0)).expect("mat");
        apply_lighting(
            &mut frame,
            Lighting {
                gain: 0.5,
                gamma: 1.0,
            },
        )
        .expect("light");
        assert_eq!(pixel(&frame, 0, 0).expect("px"), [64, 64, 64]);
        apply_lighting(
            &mut frame,
            Lighting {
                gain: 1.0,
                gamma: 2.0,
            },
        )
        .expect("light");
        // (64/255)^2 * 255 = 16.06
        assert_eq!(pixel(&frame, 0, 0).expect("px"), [16, 16, 16]);
    }

    #[test]
    fn noise_is_seeded_and_has_its_sigma() {
        let base = Mat::new_rows_cols_with_default(100, 100, core::CV_8UC3, Scalar::all(128.0))
            .expect("m");
        let render = |seed| {
            let mut frame = base.clone();
            add_noise(&mut frame, 5.0, seed).expect("noise");
            frame
        };
        let (a, b, c) = (render(7), render(7), render(8));
        let diff = |x: &Mat, y: &Mat| {
            let mut d = Mat::default();
            core::absdiff(x, y, &mut d).expect("absdiff");
            core::sum_elems(&d).expect("sum")[0]
        };
        assert_eq!(diff(&a, &b), 0.0);
        assert!(diff(&a, &c) > 0.0);
        let mut mean = core::Scalar::default();
        let mut stddev = core::Scalar::default();
        core::mean_std_dev(&a, &mut mean, &mut stddev, &core::no_array()).expect("stats");
        assert!((mean[0] - 128.0).abs() < 0.5, "{mean:?}");
        assert!((stddev[0] - 5.0).abs() < 0.5, "{stddev:?}");
    }

    #[test]
    fn backdrop_pans_with_heading() {
        // A 100-column ramp image: column c has value c.
        let mut ramp =
            Mat::new_rows_cols_with_default(10, 100, core::CV_8UC3, Scalar::all(0.0)).expect("m");
        for row in 0..10 {
            for col in 0..100 {
                *ramp.at_2d_mut::<Vec3b>(row, col).expect("px") =
                    Vec3b::from([col as u8, col as u8, col as u8]);
            }
        }
        let rig = PinholeRig::paper();
        let backdrop = Backdrop::from_image(&ramp, &rig).expect("backdrop");
        let mut view = SceneView::paper(&backdrop);
        let straight = render_eye(&view, Eye::Left, &[]).expect("render");
        // Turn left by 10 px worth: the scene moves right by 10 px.
        view.pose.heading_rad = 10.0 / rig.focal_px;
        let turned = render_eye(&view, Eye::Left, &[]).expect("render");
        let before = pixel(&straight, 100, 300).expect("px");
        let after = pixel(&turned, 100, 310).expect("px");
        assert_eq!(before, after);
    }

    #[test]
    fn floor_has_exact_stereo_geometry() {
        // Along an image row the floor is at one depth, Z = f*h/(v - cy);
        // the tile edge on the line y = 1 m (left of the robot) appears
        // b*f/Z further left in the right eye than in the left eye.
        let backdrop = Backdrop::plain_floor(1.0);
        let view = SceneView::paper(&backdrop);
        let rig = view.rig;
        let row = 400;
        let depth_m = rig.focal_px * 1.0 / (f64::from(row) + 0.5 - rig.cy_px);
        let edge_col = |eye: Eye| {
            let frame = render_eye(&view, eye, &[]).expect("render");
            let first = pixel(&frame, row, 20).expect("px");
            (20..300)
                .find(|&col| pixel(&frame, row, col).expect("px") != first)
                .expect("one tile edge between columns 20 and 300")
        };
        let (left, right) = (edge_col(Eye::Left), edge_col(Eye::Right));
        let exact = rig.disparity_px_at(depth_m);
        assert!(
            (f64::from(left - right) - exact).abs() <= 1.0,
            "edge at {left} (left) and {right} (right), exact disparity {exact}"
        );
        let exact_left = rig.cx_px - rig.focal_px * (1.0 - rig.baseline_m / 2.0) / depth_m;
        assert!(
            (f64::from(left) - exact_left).abs() <= 1.0,
            "{left} vs {exact_left}"
        );
        // Above the horizon is the wall.
        let frame = render_eye(&view, Eye::Left, &[]).expect("render");
        assert_eq!(
            pixel(&frame, 100, 100).expect("px"),
            WALL_BGR.map(|c| c as u8)
        );
    }

    /// A frame whose cameras are drawn from `seed`, with `noise` sensor
    /// noise in both eyes and everything else at its defaults.
    fn imperfect(seed: u64, noise: f64) -> FrameCameras {
        let settings = crate::camera::CameraImperfections {
            noise_sigma_dn: [noise, noise],
            ..crate::camera::CameraImperfections::realistic()
        };
        crate::camera::CameraPair::draw(&settings, seed)
            .expect("imperfect")
            .frame(0.0, 0, 0.0, PinholeRig::paper().focal_px)
    }

    /// Imperfect cameras with a neutral, noiseless response (blur and the
    /// right eye's pose only).
    fn neutral_cameras() -> FrameCameras {
        let mut cameras = imperfect(1, 0.0);
        for eye in [&mut cameras.left, &mut cameras.right] {
            eye.response.gain = 1.0;
            eye.response.gamma = 1.0;
            eye.response.white_balance = [1.0; 3];
        }
        cameras
    }

    /// A plain wall, no floor.
    fn wall_only() -> Backdrop {
        Backdrop {
            strip: None,
            period_px: 1,
            floor_tile_m: None,
        }
    }

    fn mean_of(frame: &Mat) -> [f64; 3] {
        let m = core::mean(frame, &core::no_array()).expect("mean");
        [m[0], m[1], m[2]]
    }

    #[test]
    fn the_response_applies_gain_white_balance_and_gamma_per_channel() {
        let flat =
            |v| Mat::new_rows_cols_with_default(4, 4, core::CV_8UC3, Scalar::all(v)).expect("mat");
        let mut frame = flat(128.0);
        let response = EyeResponse {
            gain: 1.0,
            gamma: 1.0,
            white_balance: [1.03, 1.0, 0.97],
            noise_sigma: 0.0,
        };
        apply_response(&mut frame, Lighting::default(), &response).expect("response");
        // 128 * 1.03 = 131.8, 128 * 0.97 = 124.2
        assert_eq!(pixel(&frame, 0, 0).expect("px"), [132, 128, 124]);
        let mut frame = flat(128.0);
        let response = EyeResponse {
            gain: 1.05,
            gamma: 1.05,
            white_balance: [1.0; 3],
            noise_sigma: 0.0,
        };
        apply_response(&mut frame, Lighting::default(), &response).expect("response");
        // 255 * (1.05 * 128 / 255)^1.05 = 131.1
        let expected = (255.0 * (1.05 * 128.0 / 255.0f64).powf(1.05)).round() as u8;
        assert_eq!(expected, 130);
        assert_eq!(pixel(&frame, 0, 0).expect("px"), [expected; 3]);
        // The scene's lighting comes first.
        let mut frame = flat(128.0);
        let dark = Lighting {
            gain: 0.5,
            gamma: 1.0,
        };
        let neutral = EyeResponse {
            gain: 1.0,
            gamma: 1.0,
            white_balance: [1.0; 3],
            noise_sigma: 0.0,
        };
        apply_response(&mut frame, dark, &neutral).expect("response");
        assert_eq!(pixel(&frame, 0, 0).expect("px"), [64, 64, 64]);
    }

    #[test]
    fn imperfect_eyes_differ_and_repeat_bit_for_bit() {
        let backdrop = Backdrop::plain_floor(0.5);
        let person = solid([40.0, 120.0, 200.0], 1.7);
        let placed = [PlacedPerson::new(&person, 2.5, 0.1)];
        let mut view = SceneView::paper(&backdrop);
        let ideal = composite_pair(&view, &placed).expect("render");
        view.cameras = Some(imperfect(5, 2.5));
        let a = composite_pair(&view, &placed).expect("render");
        let b = composite_pair(&view, &placed).expect("render");
        let diff = |x: &Mat, y: &Mat| {
            let mut d = Mat::default();
            core::absdiff(x, y, &mut d).expect("absdiff");
            core::sum_elems(&d).expect("sum").0.iter().sum::<f64>()
        };
        assert_eq!(diff(&a.left, &b.left), 0.0, "seeded: the same pixels");
        assert_eq!(diff(&a.right, &b.right), 0.0, "seeded: the same pixels");
        assert!(diff(&a.left, &ideal.left) > 0.0);
        // The eyes' responses differ: their mean colours over the wall
        // (above the horizon, no person) differ by more than noise would.
        let wall = Rect::new(0, 0, 640, 50);
        let (l, r) = (
            mean_of(
                &Mat::roi(&a.left, wall)
                    .expect("roi")
                    .try_clone()
                    .expect("c"),
            ),
            mean_of(
                &Mat::roi(&a.right, wall)
                    .expect("roi")
                    .try_clone()
                    .expect("c"),
            ),
        );
        assert!(
            l.iter().zip(&r).any(|(x, y)| (x - y).abs() > 0.5),
            "left {l:?}, right {r:?}"
        );
        // Each eye's wall is its response to the wall colour (noise averages
        // out over 64,000 pixels).
        let cameras = view.cameras.expect("set");
        for (eye, mean) in [(&cameras.left, l), (&cameras.right, r)] {
            let resp = eye.response;
            for c in 0..3 {
                let x = WALL_BGR[c] / 255.0;
                let want = 255.0 * (resp.gain * resp.white_balance[c] * x).powf(resp.gamma);
                assert!(
                    (mean[c] - want).abs() < 0.8,
                    "channel {c}: {} vs {want} ({resp:?}, {l:?} {r:?})",
                    mean[c]
                );
            }
        }
        // The noise of each eye has that eye's sigma.
        let quiet = Some(imperfect(5, 0.0));
        let mut still = view;
        still.cameras = quiet;
        let clean = render_eye(&still, Eye::Left, &placed).expect("render");
        let mut d = Mat::default();
        core::subtract(&a.left, &clean, &mut d, &core::no_array(), core::CV_16SC3).expect("sub");
        let (mut mean, mut sd) = (Scalar::default(), Scalar::default());
        core::mean_std_dev(&d, &mut mean, &mut sd, &core::no_array()).expect("stats");
        assert!((sd[1] - 2.5).abs() < 0.25, "{sd:?}");
        // Another frame, another noise.
        let mut next = view;
        next.cameras = Some(
            crate::camera::CameraPair::draw(
                &crate::camera::CameraImperfections {
                    noise_sigma_dn: [2.5, 2.5],
                    ..crate::camera::CameraImperfections::realistic()
                },
                5,
            )
            .expect("imperfect")
            .frame(0.0, 1, 0.0, PinholeRig::paper().focal_px),
        );
        let c = composite_pair(&next, &placed).expect("render");
        assert!(diff(&a.left, &c.left) > 0.0);
    }

    #[test]
    fn perfect_cameras_ignore_motion_and_give_the_ideal_pixels() {
        let backdrop = Backdrop::plain_floor(0.5);
        let person = solid([40.0, 120.0, 200.0], 1.7);
        let mut view = SceneView::paper(&backdrop);
        view.noise_sigma = 2.0;
        view.noise_seed = 9;
        let still = [PlacedPerson::new(&person, 2.5, 0.1)];
        let moving = [PlacedPerson::new(&person, 2.5, 0.1).moving((0.0, 0.05))];
        let a = composite_pair(&view, &still).expect("render");
        let b = composite_pair(&view, &moving).expect("render");
        for (x, y) in [(&a.left, &b.left), (&a.right, &b.right)] {
            let mut d = Mat::default();
            core::absdiff(x, y, &mut d).expect("absdiff");
            assert_eq!(
                core::count_non_zero(&d.reshape(1, 0).expect("r")).expect("n"),
                0
            );
        }
    }

    /// Columns of row `row` whose colour is strictly between the wall's and
    /// the person's (the smeared edge), and the coloured centre.
    fn edge_columns(frame: &Mat, row: i32, bgr: [u8; 3]) -> (usize, f64) {
        let wall = WALL_BGR.map(|c| c as u8);
        let mixed = (0..frame.cols())
            .filter(|&col| {
                let px = pixel(frame, row, col).expect("px");
                let f = (f64::from(px[2]) - f64::from(wall[2]))
                    / (f64::from(bgr[2]) - f64::from(wall[2]));
                (0.05..0.95).contains(&f)
            })
            .count();
        (mixed, coloured_centre(frame, row, bgr, wall))
    }

    #[test]
    fn a_moving_person_is_smeared_along_their_motion_about_their_place() {
        let backdrop = wall_only();
        let person = solid([0.0, 0.0, 250.0], 1.7);
        let mut view = SceneView::paper(&backdrop);
        // Neutral response: only the blur changes pixels here.
        let mut cameras = neutral_cameras();
        cameras.right_vertical_px = 0.0;
        cameras.right_roll_rad = 0.0;
        view.cameras = Some(cameras);
        let row = view.rig.cy_px as i32;
        let still = [PlacedPerson::new(&person, 5.0, 0.3)];
        // 2.5 m/s across over 20 ms at 5 m: f * 0.05 / 5 = 6.3 px.
        let moving = [PlacedPerson::new(&person, 5.0, 0.3).moving((0.0, 0.05))];
        let sharp = render_eye(&view, Eye::Left, &still).expect("render");
        let smeared = render_eye(&view, Eye::Left, &moving).expect("render");
        let (sharp_edge, sharp_centre) = edge_columns(&sharp, row, [0, 0, 250]);
        let (smeared_edge, smeared_centre) = edge_columns(&smeared, row, [0, 0, 250]);
        assert!(sharp_edge <= 4, "{sharp_edge} mixed columns when still");
        // Two edges, each ramp about 6 px longer.
        assert!(
            (sharp_edge + 8..=sharp_edge + 14).contains(&smeared_edge),
            "{smeared_edge} mixed columns, {sharp_edge} still"
        );
        assert!(
            (smeared_centre - sharp_centre).abs() < 0.1,
            "centred on the capture: {smeared_centre} vs {sharp_centre}"
        );
        // Walking straight at the camera hardly smears the columns.
        let approaching = [PlacedPerson::new(&person, 5.0, 0.3).moving((-0.05, 0.0))];
        let radial = render_eye(&view, Eye::Left, &approaching).expect("render");
        let (radial_edge, _) = edge_columns(&radial, row, [0, 0, 250]);
        assert!(
            radial_edge <= sharp_edge + 2,
            "{radial_edge} vs {sharp_edge}"
        );
        // (the smear follows the billboard's centre: a zoom is not modelled)
    }

    #[test]
    fn a_turn_smears_the_whole_frame_horizontally() {
        let mut image =
            Mat::new_rows_cols_with_default(3, 40, core::CV_8UC3, Scalar::all(0.0)).expect("m");
        for row in 0..3 {
            for col in 20..40 {
                *image.at_2d_mut::<Vec3b>(row, col).expect("px") = Vec3b::from([200, 200, 200]);
            }
        }
        let mut smeared = image.clone();
        smear(&mut smeared, 8.0, 0.0).expect("smear");
        let ramp: Vec<u8> = (0..40)
            .map(|c| pixel(&smeared, 1, c).expect("px")[0])
            .collect();
        let partial = ramp.iter().filter(|&&v| v > 2 && v < 198).count();
        assert!((7..=9).contains(&partial), "{ramp:?}");
        // Centred on the edge: half way up at the edge itself.
        assert!(
            (i32::from(ramp[20]) + i32::from(ramp[19]) - 200).abs() <= 15,
            "{ramp:?}"
        );
        assert_eq!(
            pixel(&smeared, 0, 1).expect("px"),
            pixel(&smeared, 2, 1).expect("px")
        );
        let mut tiny = image.clone();
        smear(&mut tiny, 0.2, 0.0).expect("smear");
        assert_eq!(
            pixel(&tiny, 1, 20).expect("px"),
            [200, 200, 200],
            "under 1/4 px: none"
        );
        // Through the renderer: a turning robot's floor is smeared.
        let backdrop = Backdrop::plain_floor(0.5);
        let mut view = SceneView::paper(&backdrop);
        let mut cameras = imperfect(2, 0.0);
        view.cameras = Some(cameras);
        let straight = render_eye(&view, Eye::Left, &[]).expect("render");
        cameras.turn_blur_px = 6.0;
        view.cameras = Some(cameras);
        let turning = render_eye(&view, Eye::Left, &[]).expect("render");
        let changes = |f: &Mat| {
            (1..640)
                .filter(|&c| pixel(f, 400, c).expect("px") != pixel(f, 400, c - 1).expect("px"))
                .count()
        };
        assert!(
            changes(&turning) > 2 * changes(&straight),
            "{} vs {}",
            changes(&turning),
            changes(&straight)
        );
    }

    #[test]
    fn the_right_eye_is_offset_and_rolled_the_left_is_not() {
        let backdrop = wall_only();
        let person = solid([0.0, 0.0, 250.0], 1.0);
        let mut view = SceneView::paper(&backdrop);
        let mut cameras = neutral_cameras();
        let placed = [PlacedPerson::new(&person, 2.0, 0.0)];
        // The top edge's sub-pixel row at column `col`.
        let top = |frame: &Mat, col: i32| {
            let wall = f64::from(WALL_BGR[2] as u8);
            (0..frame.rows())
                .map(|row| {
                    let red = f64::from(pixel(frame, row, col).expect("px")[2]);
                    ((red - wall) / (250.0 - wall)).clamp(0.0, 1.0)
                })
                .sum::<f64>()
        };
        let mut at = |down_px: f64, roll_deg: f64| {
            cameras.right_vertical_px = down_px;
            cameras.right_roll_rad = f64::to_radians(roll_deg);
            view.cameras = Some(cameras);
            composite_pair(&view, &placed).expect("render")
        };
        let level = at(0.0, 0.0);
        let low = at(3.0, 0.0);
        let rolled = at(0.0, 2.0);
        let mut diff = Mat::default();
        core::absdiff(&level.left, &low.left, &mut diff).expect("absdiff");
        assert_eq!(
            core::count_non_zero(&diff.reshape(1, 0).expect("r")).expect("n"),
            0
        );
        // The person's column height drops by the offset (its rows below
        // the frame's bottom are cut, so the coloured count falls by it).
        let centre = level.truth[0].right_rect.expect("drawn").centre_u() as i32;
        let shift = top(&level.right, centre) - top(&low.right, centre);
        assert!((shift - 3.0).abs() < 0.15, "{shift}");
        // A roll moves the two sides of the person's top edge opposite ways.
        let rect = level.truth[0].right_rect.expect("drawn");
        let first_red = |frame: &Mat, col: i32| {
            (0..frame.rows())
                .find(|&row| pixel(frame, row, col).expect("px")[2] > 200)
                .expect("red")
        };
        let (a, b) = (rect.u0 as i32 + 3, rect.u1 as i32 - 3);
        let tilt_level = first_red(&level.right, a) - first_red(&level.right, b);
        let tilt_rolled = first_red(&rolled.right, a) - first_red(&rolled.right, b);
        assert!(
            tilt_level == 0 && tilt_rolled != 0,
            "{tilt_level} {tilt_rolled}"
        );
    }
}
