//! Where things land in each eye: exact pinhole projection of the rig.
//!
//! Pure arithmetic, no images. The rig's two optical centres sit at
//! `+-baseline/2` to the left/right of the robot's centre, at the camera
//! height, looking along the robot's heading with horizontal optical axes.
//! Image coordinates are continuous: pixel `i` covers `[i, i+1)`, so the
//! principal point `cx = 320` of a 640-wide image is the boundary between
//! the two middle columns (the convention of `sf_shared::geometry`).
//!
//! A person is a billboard facing the cameras: a rectangle of the crop's
//! physical width and height at the person's depth. Its image rectangle in
//! an eye follows from projecting its edges, so its size scales exactly with
//! `1/Z` and its horizontal offset between the eyes is exactly `b*f/Z`.

use sf_shared::geometry::PinholeRig;
use sf_shared::wire::Pose2D;

/// Which camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Eye {
    /// The left camera (`+baseline/2` to the robot's left).
    Left,
    /// The right camera.
    Right,
}

impl Eye {
    /// Offset of this eye's optical centre to the left of the robot's
    /// centre, metres.
    pub fn left_offset_m(self, rig: &PinholeRig) -> f64 {
        match self {
            Eye::Left => rig.baseline_m / 2.0,
            Eye::Right => -rig.baseline_m / 2.0,
        }
    }
}

/// The robot's true pose in the world frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RobotPose {
    /// Forward of the start, metres.
    pub x_m: f64,
    /// Left of the start, metres.
    pub y_m: f64,
    /// Heading, radians, counter-clockwise from the starting heading.
    pub heading_rad: f64,
}

impl RobotPose {
    /// The same pose as the planar transform of `sf_shared::se2`.
    pub fn se2(&self) -> Pose2D {
        Pose2D::new(self.x_m, self.y_m, self.heading_rad)
    }

    /// A world floor point in the robot's frame: `(forward_m, left_m)`.
    pub fn to_robot_frame(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        self.se2().inverse_transform_point(x_m, y_m)
    }

    /// A world direction (a step, not a place) in the robot's frame.
    pub fn direction_in_robot_frame(&self, dx_m: f64, dy_m: f64) -> (f64, f64) {
        self.se2().inverse_rotate(dx_m, dy_m)
    }

    /// A point of the robot's frame in the world.
    pub fn to_world(&self, forward_m: f64, left_m: f64) -> (f64, f64) {
        self.se2().transform_point(forward_m, left_m)
    }
}

/// A person's billboard in the robot's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Billboard {
    /// Depth along the optical axes, metres.
    pub forward_m: f64,
    /// Left of the robot's centre, metres (the billboard's centre line).
    pub left_m: f64,
    /// Physical width, metres.
    pub width_m: f64,
    /// Physical height, metres.
    pub height_m: f64,
    /// Height of the bottom edge above the floor, metres.
    pub bottom_m: f64,
}

/// Nearer than this a billboard is not drawn (it would be inside the robot).
pub const MIN_DEPTH_M: f64 = 0.3;

/// A rectangle in continuous image coordinates, pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageRect {
    /// Left edge.
    pub u0: f64,
    /// Top edge.
    pub v0: f64,
    /// Right edge.
    pub u1: f64,
    /// Bottom edge.
    pub v1: f64,
}

impl ImageRect {
    /// Width, pixels.
    pub fn width(&self) -> f64 {
        self.u1 - self.u0
    }

    /// Height, pixels.
    pub fn height(&self) -> f64 {
        self.v1 - self.v0
    }

    /// Centre column.
    pub fn centre_u(&self) -> f64 {
        (self.u0 + self.u1) / 2.0
    }

    /// Whether the point is inside.
    pub fn contains(&self, u: f64, v: f64) -> bool {
        u >= self.u0 && u < self.u1 && v >= self.v0 && v < self.v1
    }
}

/// Projects a floor-frame point `(forward, left, height above floor)` into
/// `eye`: `(u, v)` in continuous pixels; `None` behind the cameras.
pub fn project_point(
    rig: &PinholeRig,
    camera_height_m: f64,
    eye: Eye,
    forward_m: f64,
    left_m: f64,
    height_m: f64,
) -> Option<(f64, f64)> {
    if forward_m <= 0.0 {
        return None;
    }
    // Camera frame: x right, y down, z forward.
    let x_cam = -(left_m - eye.left_offset_m(rig));
    let y_cam = camera_height_m - height_m;
    Some((
        rig.cx_px + rig.focal_px * x_cam / forward_m,
        rig.cy_px + rig.focal_px * y_cam / forward_m,
    ))
}

/// The billboard's rectangle in `eye`; `None` when it is nearer than
/// [`MIN_DEPTH_M`].
pub fn billboard_rect(
    rig: &PinholeRig,
    camera_height_m: f64,
    eye: Eye,
    billboard: &Billboard,
) -> Option<ImageRect> {
    if billboard.forward_m < MIN_DEPTH_M {
        return None;
    }
    let half = billboard.width_m / 2.0;
    let top = billboard.bottom_m + billboard.height_m;
    let b = billboard;
    // The billboard's left edge (in the image) is its right side in the world.
    let (u0, v0) = project_point(rig, camera_height_m, eye, b.forward_m, b.left_m + half, top)?;
    let (u1, v1) = project_point(
        rig,
        camera_height_m,
        eye,
        b.forward_m,
        b.left_m - half,
        b.bottom_m,
    )?;
    Some(ImageRect { u0, v0, u1, v1 })
}

/// Fraction of `rect` inside the image and not covered by any of `nearer`
/// (estimated on a 24x48 grid of sample points).
pub fn visible_fraction(rig: &PinholeRig, rect: &ImageRect, nearer: &[ImageRect]) -> f64 {
    const COLS: u32 = 24;
    const ROWS: u32 = 48;
    let (w, h) = (f64::from(rig.width_px), f64::from(rig.height_px));
    let mut seen = 0u32;
    for row in 0..ROWS {
        let v = rect.v0 + rect.height() * (f64::from(row) + 0.5) / f64::from(ROWS);
        for col in 0..COLS {
            let u = rect.u0 + rect.width() * (f64::from(col) + 0.5) / f64::from(COLS);
            let inside = u >= 0.0 && u < w && v >= 0.0 && v < h;
            if inside && !nearer.iter().any(|n| n.contains(u, v)) {
                seen += 1;
            }
        }
    }
    f64::from(seen) / f64::from(COLS * ROWS)
}

/// Bearing of a robot-frame point, radians, positive to the left.
pub fn bearing_rad(forward_m: f64, left_m: f64) -> f64 {
    left_m.atan2(forward_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn person_at(forward_m: f64, left_m: f64) -> Billboard {
        Billboard {
            forward_m,
            left_m,
            width_m: 0.6,
            height_m: 1.7,
            bottom_m: 0.0,
        }
    }

    #[test]
    fn disparity_is_exactly_baseline_times_focal_over_depth() {
        let rig = PinholeRig::paper();
        for z in [1.0, 1.5, 2.0, 3.3, 6.0, 9.0] {
            for x in [-1.0, 0.0, 0.4] {
                let l = billboard_rect(&rig, 1.0, Eye::Left, &person_at(z, x)).expect("left");
                let r = billboard_rect(&rig, 1.0, Eye::Right, &person_at(z, x)).expect("right");
                let d = l.centre_u() - r.centre_u();
                assert!(
                    (d - rig.baseline_m * rig.focal_px / z).abs() < 1e-9,
                    "z={z}"
                );
                assert!((d - rig.disparity_px_at(z)).abs() < 1e-9);
                // Same rows in both eyes (rectified rig).
                assert_eq!((l.v0, l.v1), (r.v0, r.v1));
                // The fused range of this disparity is the true depth.
                let range = rig.range_from_disparity_m(d).expect("positive");
                assert!((range - z).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn size_scales_with_inverse_depth() {
        let rig = PinholeRig::paper();
        let near = billboard_rect(&rig, 1.0, Eye::Left, &person_at(2.0, 0.0)).expect("near");
        let far = billboard_rect(&rig, 1.0, Eye::Left, &person_at(6.0, 0.0)).expect("far");
        assert!((near.height() - rig.focal_px * 1.7 / 2.0).abs() < 1e-9);
        assert!((near.width() - rig.focal_px * 0.6 / 2.0).abs() < 1e-9);
        assert!((near.height() / far.height() - 3.0).abs() < 1e-12);
        assert!((near.width() / far.width() - 3.0).abs() < 1e-12);
    }

    #[test]
    fn centred_person_straddles_the_principal_point_by_half_the_disparity() {
        let rig = PinholeRig::paper();
        let l = billboard_rect(&rig, 1.0, Eye::Left, &person_at(2.0, 0.0)).expect("left");
        let r = billboard_rect(&rig, 1.0, Eye::Right, &person_at(2.0, 0.0)).expect("right");
        let half_d = rig.disparity_px_at(2.0) / 2.0;
        assert!((l.centre_u() - (rig.cx_px + half_d)).abs() < 1e-9);
        assert!((r.centre_u() - (rig.cx_px - half_d)).abs() < 1e-9);
        // The horizon (camera height) is the row cy.
        let (_, v) = project_point(&rig, 1.0, Eye::Left, 2.0, 0.0, 1.0).expect("ahead");
        assert_eq!(v, rig.cy_px);
    }

    #[test]
    fn person_on_the_left_is_left_in_the_image_with_positive_bearing() {
        let rig = PinholeRig::paper();
        let l = billboard_rect(&rig, 1.0, Eye::Left, &person_at(3.0, 1.0)).expect("left");
        assert!(l.centre_u() < rig.cx_px);
        assert!(bearing_rad(3.0, 1.0) > 0.0);
        // The pixel bearing of the rig centre's projection matches.
        let u_centre = rig.cx_px - rig.focal_px * 1.0 / 3.0;
        assert!((rig.bearing_rad(u_centre) - bearing_rad(3.0, 1.0)).abs() < 1e-12);
    }

    #[test]
    fn too_near_or_behind_is_not_drawn() {
        let rig = PinholeRig::paper();
        assert!(billboard_rect(&rig, 1.0, Eye::Left, &person_at(0.2, 0.0)).is_none());
        assert!(billboard_rect(&rig, 1.0, Eye::Left, &person_at(-2.0, 0.0)).is_none());
        assert!(project_point(&rig, 1.0, Eye::Left, 0.0, 0.0, 0.0).is_none());
    }

    #[test]
    fn pose_transforms_are_inverse() {
        let pose = RobotPose {
            x_m: 1.0,
            y_m: -2.0,
            heading_rad: 0.7,
        };
        let (f, l) = pose.to_robot_frame(3.0, 0.5);
        let (x, y) = pose.to_world(f, l);
        assert!((x - 3.0).abs() < 1e-12 && (y - 0.5).abs() < 1e-12);
        // Facing +y, a point further along +y is straight ahead.
        let facing_left = RobotPose {
            heading_rad: std::f64::consts::FRAC_PI_2,
            ..RobotPose::default()
        };
        let (f, l) = facing_left.to_robot_frame(0.0, 2.0);
        assert!((f - 2.0).abs() < 1e-12 && l.abs() < 1e-12);
        // A step along +y is forward wherever the robot stands.
        let away = RobotPose {
            x_m: 5.0,
            ..facing_left
        };
        let (f, l) = away.direction_in_robot_frame(0.0, 0.3);
        assert!((f - 0.3).abs() < 1e-12 && l.abs() < 1e-12);
    }

    #[test]
    fn occlusion_and_clipping_reduce_visibility() {
        let rig = PinholeRig::paper();
        let far = billboard_rect(&rig, 1.0, Eye::Left, &person_at(5.0, 0.0)).expect("far");
        assert_eq!(visible_fraction(&rig, &far, &[]), 1.0);
        let blocker = billboard_rect(&rig, 1.0, Eye::Left, &person_at(2.0, 0.0)).expect("near");
        assert_eq!(visible_fraction(&rig, &far, &[blocker]), 0.0);
        // At 1 m a 1.7 m person standing below a 1 m camera is cut off.
        let close = billboard_rect(&rig, 1.0, Eye::Left, &person_at(1.0, 0.0)).expect("close");
        let seen = visible_fraction(&rig, &close, &[]);
        assert!(seen > 0.2 && seen < 0.7, "{seen}");
    }
}
