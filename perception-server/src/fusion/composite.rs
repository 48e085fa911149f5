//! Composited stereo pairs of known geometry, for accuracy tests.
//!
//! Fusion is measured on real photographs: a person cut from a real photo
//! is pasted into a left and a right image as a billboard standing at a
//! chosen distance, with the exact scale (`f * height / Z`) and horizontal
//! offset (`b * f / Z`) that distance gives in the pinhole rig, over a real
//! background (at infinity: the same in both views). Sub-pixel placement
//! uses `warpAffine` with bilinear interpolation straight onto the
//! background (`BORDER_TRANSPARENT` leaves it where the crop does not land),
//! so the true range is exactly the chosen one, and the detector sees real
//! people, real texture and real JPEG artefacts.

use opencv::core::{Mat, Rect, Scalar, Size, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};
use sf_shared::geometry::PinholeRig;

/// A person cut from a photo.
#[derive(Debug, Clone)]
pub struct PersonCrop {
    /// The crop, 8-bit BGR.
    pub image: Mat,
    /// Physical height its rows span, metres.
    pub height_m: f64,
    /// Height of its bottom edge above the floor, metres.
    pub bottom_m: f64,
}

/// Crops from the photos `deploy/setup.sh` installs, as
/// `(file, [x, y, w, h], height_m, bottom_m)`; the rectangles are the robot
/// simulator's scene crops (sim/src/scene/appearance.rs), chosen by eye
/// and checked with `perception-server detect`.
pub const BUS_BEIGE_COAT: (&str, [i32; 4], f64, f64) = ("bus.jpg", [40, 390, 186, 518], 1.80, 0.0);
/// The man in the black coat over a red shirt in `bus.jpg`, head to shoes.
pub const BUS_BLACK_COAT: (&str, [i32; 4], f64, f64) = ("bus.jpg", [222, 398, 128, 466], 1.76, 0.0);

impl PersonCrop {
    /// Cuts `[x, y, w, h]` out of a BGR photo.
    pub fn cut(
        photo: &Mat,
        rect_px: [i32; 4],
        height_m: f64,
        bottom_m: f64,
    ) -> opencv::Result<Self> {
        let [x, y, w, h] = rect_px;
        let image = Mat::roi(photo, Rect::new(x, y, w, h))?.try_clone()?;
        Ok(Self {
            image,
            height_m,
            bottom_m,
        })
    }

    /// Physical width of the crop, metres (its pixels are square).
    pub fn width_m(&self) -> f64 {
        self.height_m * f64::from(self.image.cols()) / f64::from(self.image.rows().max(1))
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
}

/// A stereo rig looking at a background.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The rig.
    pub rig: PinholeRig,
    /// Camera height above the floor, metres.
    pub camera_height_m: f64,
    /// The background, rig-sized BGR (seen identically by both cameras).
    pub background: Mat,
}

impl Scene {
    /// A scene over `photo` resized to the rig's image size.
    pub fn new(rig: PinholeRig, camera_height_m: f64, photo: &Mat) -> opencv::Result<Self> {
        let mut background = Mat::default();
        let size = Size::new(rig.width_px as i32, rig.height_px as i32);
        imgproc::resize(photo, &mut background, size, 0.0, 0.0, imgproc::INTER_AREA)?;
        Ok(Self {
            rig,
            camera_height_m,
            background,
        })
    }

    /// The affine map from crop pixels to one view's pixels. Continuous
    /// coordinates (pixel `i` covers `[i, i+1)`) are converted to OpenCV's
    /// pixel-centre indices: `index = continuous - 0.5`.
    fn crop_to_view(&self, crop: &PersonCrop, at: Placement, right_view: bool) -> [[f64; 3]; 2] {
        let f = self.rig.focal_px;
        let scale = f * crop.height_m / (at.z_m * f64::from(crop.image.rows().max(1)));
        let eye_x_m = if right_view { self.rig.baseline_m } else { 0.0 };
        let left_edge_m = at.x_m - crop.width_m() / 2.0 - eye_x_m;
        let top_m = self.camera_height_m - (crop.bottom_m + crop.height_m);
        let u0 = self.rig.cx_px + f * left_edge_m / at.z_m;
        let v0 = self.rig.cy_px + f * top_m / at.z_m;
        let shift = 0.5 * (scale - 1.0);
        [[scale, 0.0, u0 + shift], [0.0, scale, v0 + shift]]
    }

    /// Both views with `people` pasted far to near (nearer people hide
    /// farther ones).
    pub fn render(&self, people: &[(&PersonCrop, Placement)]) -> opencv::Result<(Mat, Mat)> {
        self.render_views(people, people)
    }

    /// Both views, each with its own placements: the right camera of an
    /// unsynchronised pair sees a walking person where they are at its own
    /// capture time.
    pub fn render_views(
        &self,
        left: &[(&PersonCrop, Placement)],
        right: &[(&PersonCrop, Placement)],
    ) -> opencv::Result<(Mat, Mat)> {
        Ok((
            self.render_view(left, false)?,
            self.render_view(right, true)?,
        ))
    }

    fn render_view(
        &self,
        people: &[(&PersonCrop, Placement)],
        right_view: bool,
    ) -> opencv::Result<Mat> {
        let mut order: Vec<&(&PersonCrop, Placement)> = people.iter().collect();
        order.sort_by(|a, b| b.1.z_m.total_cmp(&a.1.z_m));
        let mut view = self.background.try_clone()?;
        for (crop, at) in order {
            let m = Mat::from_slice_2d(&self.crop_to_view(crop, *at, right_view))?;
            let size = view.size()?;
            imgproc::warp_affine(
                &crop.image,
                &mut view,
                &m,
                size,
                imgproc::INTER_LINEAR,
                opencv::core::BORDER_TRANSPARENT,
                Scalar::default(),
            )?;
        }
        Ok(view)
    }
}

/// JPEG bytes of an image (what the robot sends).
pub fn encode_jpeg(image: &Mat, quality: i32) -> opencv::Result<Vec<u8>> {
    let mut buffer = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, quality]);
    imgcodecs::imencode(".jpg", image, &mut buffer, &params)?;
    Ok(buffer.to_vec())
}
