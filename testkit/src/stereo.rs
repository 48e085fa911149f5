//! The compositor over a photo, in the left camera's frame: composited
//! stereo pairs of known geometry for the perception server's accuracy
//! tests, its bench and the end-to-end tests.
//!
//! A person cut from a real photo is drawn into a left and a right image as
//! a billboard standing at a chosen distance, with the exact scale
//! (`f * height / Z`) and horizontal offset (`b * f / Z`) that distance gives
//! in the pinhole rig, over a real background at infinity (the same in both
//! views). This is [`crate::render`]'s compositor (sub-pixel placement,
//! premultiplied alpha, painter's order) with a fitted photo backdrop, no
//! floor, neutral light and no noise, so the true range is exactly the
//! chosen one and the detector sees real people, real texture and real JPEG
//! artefacts.

use opencv::core::{Mat, Rect, Vector};
use opencv::imgcodecs;
use opencv::prelude::*;
use sf_shared::geometry::PinholeRig;

use crate::appearance::{Appearance, Facing};
use crate::geometry::{Eye, RobotPose};
use crate::render::{render_eye, Backdrop, Lighting, PlacedPerson, SceneView};
use crate::KitError;

pub use crate::appearance::{BUS_BEIGE_COAT, BUS_BLACK_COAT};

/// A person cut from a photo (a rectangle unless given a mask).
pub type PersonCrop = Appearance;

impl Appearance {
    /// Cuts `[x, y, w, h]` out of a BGR photo as a rectangle appearance.
    pub fn cut(
        photo: &Mat,
        rect_px: [i32; 4],
        height_m: f64,
        bottom_m: f64,
    ) -> Result<Self, KitError> {
        let [x, y, w, h] = rect_px;
        if x < 0 || y < 0 || x + w > photo.cols() || y + h > photo.rows() {
            return Err(KitError::CropOutside {
                name: "crop".into(),
                rect_px,
                image: "(photo)".into(),
                width_px: photo.cols(),
                height_px: photo.rows(),
            });
        }
        let image = Mat::roi(photo, Rect::new(x, y, w, h))
            .map_err(KitError::cv("cropping"))?
            .try_clone()
            .map_err(KitError::cv("copying a crop"))?;
        Ok(Self {
            name: "crop".into(),
            image,
            alpha: None,
            height_m,
            bottom_m,
            facing: Facing::Front,
        })
    }
}

/// A crop standing at a place in the left-camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Lateral position of the crop's centre line, metres, positive right
    /// (left-camera frame).
    pub x_m: f64,
    /// Distance along the optical axis, metres.
    pub z_m: f64,
}

impl Placement {
    /// Centred between the cameras at `z_m`, offset by `bearing_rad`
    /// (positive left) from the rig's midpoint.
    pub fn at_bearing(rig: &PinholeRig, z_m: f64, bearing_rad: f64) -> Self {
        Self {
            x_m: rig.baseline_m / 2.0 - z_m * bearing_rad.tan(),
            z_m,
        }
    }

    /// Left of the rig's midpoint, metres (the simulator's frame).
    pub fn left_m(&self, rig: &PinholeRig) -> f64 {
        rig.baseline_m / 2.0 - self.x_m
    }
}

/// A stereo rig looking at a background.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The rig.
    pub rig: PinholeRig,
    /// Camera height above the floor, metres.
    pub camera_height_m: f64,
    backdrop: Backdrop,
}

impl Scene {
    /// A scene over `photo` resized to the rig's image size.
    pub fn new(rig: PinholeRig, camera_height_m: f64, photo: &Mat) -> Result<Self, KitError> {
        Ok(Self {
            rig,
            camera_height_m,
            backdrop: Backdrop::fitted(photo, &rig)?,
        })
    }

    /// Both views with `people` pasted far to near (nearer people hide
    /// farther ones).
    pub fn render(&self, people: &[(&PersonCrop, Placement)]) -> Result<(Mat, Mat), KitError> {
        self.render_views(people, people)
    }

    /// Both views, each with its own placements: the right camera of an
    /// unsynchronised pair sees a walking person where they are at its own
    /// capture time.
    pub fn render_views(
        &self,
        left: &[(&PersonCrop, Placement)],
        right: &[(&PersonCrop, Placement)],
    ) -> Result<(Mat, Mat), KitError> {
        let view = SceneView {
            rig: self.rig,
            camera_height_m: self.camera_height_m,
            backdrop: &self.backdrop,
            pose: RobotPose::default(),
            lighting: Lighting::default(),
            noise_sigma: 0.0,
            noise_seed: 0,
            cameras: None,
        };
        Ok((
            render_eye(&view, Eye::Left, &placed(&self.rig, left))?,
            render_eye(&view, Eye::Right, &placed(&self.rig, right))?,
        ))
    }
}

fn placed<'a>(rig: &PinholeRig, people: &[(&'a PersonCrop, Placement)]) -> Vec<PlacedPerson<'a>> {
    people
        .iter()
        .map(|(crop, at)| PlacedPerson::new(crop, at.z_m, at.left_m(rig)))
        .collect()
}

/// JPEG bytes of an image (what the robot sends).
pub fn encode_jpeg(image: &Mat, quality: i32) -> Result<Vec<u8>, KitError> {
    let mut buffer = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, quality]);
    imgcodecs::imencode(".jpg", image, &mut buffer, &params)
        .map_err(KitError::cv("encoding a JPEG"))?;
    Ok(buffer.to_vec())
}
