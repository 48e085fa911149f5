//! Alpha masks of the people in the photos: OpenCV's GrabCut seeded by the
//! pose network's own skeleton.
//!
//! The seeds: outside the person's box (the skeleton's bounding box grown
//! for the head, the feet and the arms' width) is background; inside it is
//! probably background, thick bands along the limbs and the torso are
//! probably the person, and thin lines along the limbs, the filled torso
//! and the head are surely the person. GrabCut then fits colour models to
//! both and cuts along the image's edges. The largest connected piece that
//! holds the torso is kept, small holes are closed. `sf-sim masks` runs the
//! network on each photo and writes the masks (and what made them) to
//! `test-data/masks/`.

use opencv::core::{Mat, Point, Rect, Scalar};
use opencv::prelude::*;
use opencv::{core, imgproc};
use serde::{Deserialize, Serialize};

use crate::KitError;

/// COCO-18 indices of the parts the seeds use.
pub mod part {
    /// Nose.
    pub const NOSE: usize = 0;
    /// Neck.
    pub const NECK: usize = 1;
    /// Right shoulder.
    pub const R_SHOULDER: usize = 2;
    /// Right elbow.
    pub const R_ELBOW: usize = 3;
    /// Right wrist.
    pub const R_WRIST: usize = 4;
    /// Left shoulder.
    pub const L_SHOULDER: usize = 5;
    /// Left elbow.
    pub const L_ELBOW: usize = 6;
    /// Left wrist.
    pub const L_WRIST: usize = 7;
    /// Right hip.
    pub const R_HIP: usize = 8;
    /// Right knee.
    pub const R_KNEE: usize = 9;
    /// Right ankle.
    pub const R_ANKLE: usize = 10;
    /// Left hip.
    pub const L_HIP: usize = 11;
    /// Left knee.
    pub const L_KNEE: usize = 12;
    /// Left ankle.
    pub const L_ANKLE: usize = 13;
}

/// The limbs drawn as seeds (COCO-18 pairs).
const LIMBS: [(usize, usize); 13] = [
    (part::NECK, part::NOSE),
    (part::NECK, part::R_SHOULDER),
    (part::NECK, part::L_SHOULDER),
    (part::R_SHOULDER, part::R_ELBOW),
    (part::R_ELBOW, part::R_WRIST),
    (part::L_SHOULDER, part::L_ELBOW),
    (part::L_ELBOW, part::L_WRIST),
    (part::NECK, part::R_HIP),
    (part::NECK, part::L_HIP),
    (part::R_HIP, part::R_KNEE),
    (part::R_KNEE, part::R_ANKLE),
    (part::L_HIP, part::L_KNEE),
    (part::L_KNEE, part::L_ANKLE),
];

/// GrabCut iterations.
pub const GRABCUT_ITERATIONS: i32 = 5;

/// A skeleton in some image's pixels: one entry per COCO-18 part.
pub type Skeleton = Vec<Option<(f32, f32)>>;

/// What a mask was made from, written beside it (`<name>.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MaskRecord {
    /// The appearance.
    pub name: String,
    /// Its spec when the mask was made (a changed crop makes a new mask).
    pub spec: crate::AppearanceSpec,
    /// FNV-1a of the photo (or video) file's bytes, hex.
    pub source_fnv1a: String,
    /// The skeleton the network found, crop pixels.
    pub skeleton_crop_px: Skeleton,
    /// Person pixels / crop pixels.
    pub area_fraction: f64,
    /// How it was made.
    pub method: String,
}

fn pt(p: (f32, f32)) -> Point {
    Point::new(p.0.round() as i32, p.1.round() as i32)
}

/// The skeleton's height (top keypoint to bottom keypoint), pixels.
fn skeleton_extent(skeleton: &Skeleton) -> Option<(f32, f32, f32, f32)> {
    let mut found = skeleton.iter().flatten();
    let &(x, y) = found.next()?;
    let (mut x0, mut y0, mut x1, mut y1) = (x, y, x, y);
    for &(x, y) in found {
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    Some((x0, y0, x1, y1))
}

/// The person's box in `crop`'s pixels: the skeleton's bounding box grown
/// for the top of the head, the feet and the body's width, clipped to the
/// crop.
pub fn person_box(skeleton: &Skeleton, crop_w: i32, crop_h: i32) -> Option<Rect> {
    let (x0, y0, x1, y1) = skeleton_extent(skeleton)?;
    let h = (y1 - y0).max(8.0);
    let grow_x = (0.25 * (x1 - x0)).max(0.18 * h);
    let bx0 = (x0 - grow_x).floor().max(0.0) as i32;
    let by0 = (y0 - 0.15 * h).floor().max(0.0) as i32;
    let bx1 = ((x1 + grow_x).ceil() as i32).min(crop_w);
    let by1 = ((y1 + 0.08 * h).ceil() as i32).min(crop_h);
    (bx1 > bx0 && by1 > by0).then(|| Rect::new(bx0, by0, bx1 - bx0, by1 - by0))
}

/// The seed mask GrabCut starts from (`GC_*` values), the crop's size.
pub fn seeds(skeleton: &Skeleton, crop_w: i32, crop_h: i32) -> Result<Mat, KitError> {
    let cv = KitError::cv("drawing the seeds");
    let mut seeds =
        Mat::new_rows_cols_with_default(crop_h, crop_w, core::CV_8UC1, Scalar::all(0.0))
            .map_err(&cv)?;
    let Some(body) = person_box(skeleton, crop_w, crop_h) else {
        return Ok(seeds);
    };
    let (_, y0, _, y1) = skeleton_extent(skeleton).unwrap_or((0.0, 0.0, 0.0, 1.0));
    let h = f64::from((y1 - y0).max(8.0));
    let colour = |v: i32| Scalar::all(f64::from(v));
    imgproc::rectangle(
        &mut seeds,
        body,
        colour(imgproc::GC_PR_BGD),
        -1,
        imgproc::LINE_8,
        0,
    )
    .map_err(&cv)?;
    let get = |i: usize| skeleton.get(i).copied().flatten();
    // Probably the person: thick bands along the limbs, the head.
    let thick = ((0.11 * h).round() as i32).max(3);
    let thin = ((0.025 * h).round() as i32).max(1);
    for (band, value) in [(thick, imgproc::GC_PR_FGD), (thin, imgproc::GC_FGD)] {
        for (a, b) in LIMBS {
            if let (Some(a), Some(b)) = (get(a), get(b)) {
                imgproc::line(
                    &mut seeds,
                    pt(a),
                    pt(b),
                    colour(value),
                    band,
                    imgproc::LINE_8,
                    0,
                )
                .map_err(&cv)?;
            }
        }
    }
    if let (Some(nose), Some(neck)) = (get(part::NOSE), get(part::NECK)) {
        let r = (0.5 * f64::from((nose.1 - neck.1).hypot(nose.0 - neck.0))).max(2.0);
        imgproc::circle(
            &mut seeds,
            pt(nose),
            r.round() as i32,
            colour(imgproc::GC_FGD),
            -1,
            imgproc::LINE_8,
            0,
        )
        .map_err(&cv)?;
    }
    // Surely the person: the torso between shoulders and hips.
    let torso: Vec<Point> = [part::R_SHOULDER, part::L_SHOULDER, part::L_HIP, part::R_HIP]
        .iter()
        .filter_map(|&i| get(i))
        .map(pt)
        .collect();
    if torso.len() >= 3 {
        let polygon = core::Vector::<Point>::from_iter(torso);
        imgproc::fill_convex_poly(
            &mut seeds,
            &polygon,
            colour(imgproc::GC_FGD),
            imgproc::LINE_8,
            0,
        )
        .map_err(&cv)?;
    }
    Ok(seeds)
}

/// The mask of the person whose `skeleton` (in `photo` pixels) stands in
/// `crop_px` of `photo`: 8-bit, the crop's size, 255 = person. GrabCut runs
/// on the crop grown by a margin, so it sees background round the person.
pub fn grabcut_mask(photo: &Mat, crop_px: [i32; 4], skeleton: &Skeleton) -> Result<Mat, KitError> {
    let [cx, cy, cw, ch] = crop_px;
    let margin = (ch / 8).max(4);
    let wx0 = (cx - margin).max(0);
    let wy0 = (cy - margin).max(0);
    let wx1 = (cx + cw + margin).min(photo.cols());
    let wy1 = (cy + ch + margin).min(photo.rows());
    let window_rect = Rect::new(wx0, wy0, wx1 - wx0, wy1 - wy0);
    let window = Mat::roi(photo, window_rect)
        .map_err(KitError::cv("selecting the GrabCut window"))?
        .try_clone()
        .map_err(KitError::cv("copying the GrabCut window"))?;
    let local: Skeleton = skeleton
        .iter()
        .map(|k| k.map(|(x, y)| (x - wx0 as f32, y - wy0 as f32)))
        .collect();
    let mut mask = seeds(&local, window_rect.width, window_rect.height)?;
    // Nothing outside the crop belongs to this appearance.
    let crop_in_window = Rect::new(cx - wx0, cy - wy0, cw, ch);
    let mut outside = Mat::new_rows_cols_with_default(
        window_rect.height,
        window_rect.width,
        core::CV_8UC1,
        Scalar::all(255.0),
    )
    .map_err(KitError::cv("allocating a mask"))?;
    imgproc::rectangle(
        &mut outside,
        crop_in_window,
        Scalar::all(0.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .map_err(KitError::cv("drawing the crop"))?;
    mask.set_to(&Scalar::all(f64::from(imgproc::GC_BGD)), &outside)
        .map_err(KitError::cv("clearing outside the crop"))?;
    let has_person = core::count_non_zero(&mask).map_err(KitError::cv("counting seeds"))? > 0;
    if has_person {
        let mut bgd = Mat::default();
        let mut fgd = Mat::default();
        imgproc::grab_cut(
            &window,
            &mut mask,
            Rect::default(),
            &mut bgd,
            &mut fgd,
            GRABCUT_ITERATIONS,
            imgproc::GC_INIT_WITH_MASK,
        )
        .map_err(KitError::cv("running GrabCut"))?;
    }
    // Person = surely or probably foreground: (value & 1) == 1.
    let mut bit = Mat::default();
    core::bitwise_and(&mask, &Scalar::all(1.0), &mut bit, &core::no_array())
        .map_err(KitError::cv("reading the cut"))?;
    let mut person = Mat::default();
    imgproc::threshold(&bit, &mut person, 0.0, 255.0, imgproc::THRESH_BINARY)
        .map_err(KitError::cv("reading the cut"))?;
    let cleaned = largest_piece_closed(&person)?;
    Mat::roi(&cleaned, crop_in_window)
        .map_err(KitError::cv("cropping the mask"))?
        .try_clone()
        .map_err(KitError::cv("copying the mask"))
}

/// The largest 8-connected piece of a binary mask, with holes smaller than
/// a few pixels closed.
fn largest_piece_closed(mask: &Mat) -> Result<Mat, KitError> {
    let cv = KitError::cv("cleaning the mask");
    let mut labels = Mat::default();
    let mut stats = Mat::default();
    let mut centroids = Mat::default();
    let n = imgproc::connected_components_with_stats(
        mask,
        &mut labels,
        &mut stats,
        &mut centroids,
        8,
        core::CV_32S,
    )
    .map_err(&cv)?;
    let mut best = (0, 0);
    for label in 1..n {
        let area = *stats
            .at_2d::<i32>(label, imgproc::CC_STAT_AREA)
            .map_err(&cv)?;
        if area > best.1 {
            best = (label, area);
        }
    }
    let mut piece = Mat::default();
    if best.1 == 0 {
        return mask.try_clone().map_err(&cv);
    }
    core::compare(
        &labels,
        &Scalar::all(f64::from(best.0)),
        &mut piece,
        core::CMP_EQ,
    )
    .map_err(&cv)?;
    let kernel = imgproc::get_structuring_element(
        imgproc::MORPH_ELLIPSE,
        core::Size::new(5, 5),
        Point::new(-1, -1),
    )
    .map_err(&cv)?;
    let mut closed = Mat::default();
    imgproc::morphology_ex(
        &piece,
        &mut closed,
        imgproc::MORPH_CLOSE,
        &kernel,
        Point::new(-1, -1),
        1,
        core::BORDER_CONSTANT,
        Scalar::all(0.0),
    )
    .map_err(&cv)?;
    Ok(closed)
}

/// Whether `(x, y)` (continuous pixels) is inside the mask, allowing
/// `slack_px` pixels.
pub fn inside(mask: &Mat, x: f32, y: f32, slack_px: i32) -> Result<bool, KitError> {
    let (col, row) = (x.floor() as i32, y.floor() as i32);
    for dr in -slack_px..=slack_px {
        for dc in -slack_px..=slack_px {
            let (r, c) = (row + dr, col + dc);
            if r < 0 || c < 0 || r >= mask.rows() || c >= mask.cols() {
                continue;
            }
            if *mask
                .at_2d::<u8>(r, c)
                .map_err(KitError::cv("reading a mask"))?
                > 0
            {
                return Ok(true);
            }
        }
    }
    Ok(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A dark figure (head, torso, legs) on a light, textured background.
    fn figure() -> (Mat, Skeleton) {
        let mut photo =
            Mat::new_rows_cols_with_default(200, 120, core::CV_8UC3, Scalar::all(0.0)).expect("m");
        for row in 0..200 {
            for col in 0..120 {
                let v = 180 + ((row * 7 + col * 13) % 40) as u8;
                *photo.at_2d_mut::<core::Vec3b>(row, col).expect("px") =
                    core::Vec3b::from([v, v, v.saturating_sub(20)]);
            }
        }
        let dark = Scalar::new(40.0, 30.0, 120.0, 0.0);
        imgproc::circle(
            &mut photo,
            Point::new(60, 30),
            12,
            dark,
            -1,
            imgproc::LINE_8,
            0,
        )
        .expect("head");
        imgproc::rectangle(
            &mut photo,
            Rect::new(45, 42, 30, 60),
            dark,
            -1,
            imgproc::LINE_8,
            0,
        )
        .expect("torso");
        imgproc::rectangle(
            &mut photo,
            Rect::new(47, 100, 10, 80),
            dark,
            -1,
            imgproc::LINE_8,
            0,
        )
        .expect("leg");
        imgproc::rectangle(
            &mut photo,
            Rect::new(63, 100, 10, 80),
            dark,
            -1,
            imgproc::LINE_8,
            0,
        )
        .expect("leg");
        let mut skeleton: Skeleton = vec![None; 18];
        skeleton[part::NOSE] = Some((60.0, 32.0));
        skeleton[part::NECK] = Some((60.0, 45.0));
        skeleton[part::R_SHOULDER] = Some((48.0, 46.0));
        skeleton[part::L_SHOULDER] = Some((72.0, 46.0));
        skeleton[part::R_HIP] = Some((52.0, 100.0));
        skeleton[part::L_HIP] = Some((68.0, 100.0));
        skeleton[part::R_KNEE] = Some((52.0, 140.0));
        skeleton[part::L_KNEE] = Some((68.0, 140.0));
        skeleton[part::R_ANKLE] = Some((52.0, 176.0));
        skeleton[part::L_ANKLE] = Some((68.0, 176.0));
        (photo, skeleton)
    }

    #[test]
    fn grabcut_finds_the_figure_and_not_the_background() {
        let (photo, skeleton) = figure();
        let mask = grabcut_mask(&photo, [20, 10, 80, 185], &skeleton).expect("mask");
        assert_eq!((mask.cols(), mask.rows()), (80, 185));
        // The figure's pixels, in the crop: head ~450, torso 1800, legs 1600.
        let area = crate::appearance::mask_area(&mask).expect("area");
        assert!((3_000..=4_800).contains(&area), "area {area}");
        // A torso pixel is in, a background corner is out.
        assert!(inside(&mask, 40.0, 60.0, 0).expect("px"));
        assert!(!inside(&mask, 5.0, 5.0, 0).expect("px"));
        assert!(!inside(&mask, 5.0, 150.0, 0).expect("px"));
        for i in [part::NECK, part::R_HIP, part::L_KNEE] {
            let (x, y) = skeleton[i].expect("kp");
            assert!(
                inside(&mask, x - 20.0, y - 10.0, 1).expect("px"),
                "part {i}"
            );
        }
    }

    #[test]
    fn no_skeleton_no_person() {
        let (photo, _) = figure();
        let mask = grabcut_mask(&photo, [20, 10, 80, 185], &vec![None; 18]).expect("mask");
        assert_eq!(crate::appearance::mask_area(&mask).expect("area"), 0);
    }
}
