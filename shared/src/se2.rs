//! Planar rigid motion (SE(2)) and heading arithmetic: the one place where
//! angles are wrapped and poses composed.
//!
//! A [`Pose2D`] is a frame in its parent: `a.compose(&b)` is the pose `b`,
//! given in frame `a`, expressed in `a`'s parent. The products are
//! nalgebra's [`Isometry2`]; headings come back wrapped into the half-open
//! range `(-pi, pi]` by [`wrap_angle_rad`] (nalgebra's `UnitComplex::angle`
//! alone may answer `-pi` for a half turn).

use std::f64::consts::{PI, TAU};

use nalgebra::{Isometry2, Point2, Vector2};

use crate::wire::Pose2D;

/// Wraps an angle into `(-pi, pi]`. Angles already in that range come back
/// unchanged, bit for bit; a non-finite angle stays non-finite.
pub fn wrap_angle_rad(angle_rad: f64) -> f64 {
    // `%` is exact and keeps the sign: the remainder lies in (-2pi, 2pi).
    let a = angle_rad % TAU;
    if a <= -PI {
        a + TAU
    } else if a > PI {
        a - TAU
    } else {
        a
    }
}

/// The signed turn from heading `from_rad` to heading `to_rad`, the short
/// way round, in `(-pi, pi]`.
pub fn angle_between_rad(from_rad: f64, to_rad: f64) -> f64 {
    wrap_angle_rad(to_rad - from_rad)
}

impl Pose2D {
    /// The identity pose.
    pub const IDENTITY: Pose2D = Pose2D {
        x_m: 0.0,
        y_m: 0.0,
        theta_rad: 0.0,
    };

    /// A pose from its parts.
    pub fn new(x_m: f64, y_m: f64, theta_rad: f64) -> Self {
        Self {
            x_m,
            y_m,
            theta_rad,
        }
    }

    /// This pose as an nalgebra isometry.
    pub fn isometry(&self) -> Isometry2<f64> {
        Isometry2::new(Vector2::new(self.x_m, self.y_m), self.theta_rad)
    }

    /// The pose of an isometry, its heading in `(-pi, pi]`.
    pub fn from_isometry(iso: &Isometry2<f64>) -> Self {
        Self {
            x_m: iso.translation.vector.x,
            y_m: iso.translation.vector.y,
            theta_rad: wrap_angle_rad(iso.rotation.angle()),
        }
    }

    /// `self * b`: the pose `b` (given in this frame) expressed in this
    /// frame's parent.
    pub fn compose(&self, b: &Pose2D) -> Pose2D {
        Self::from_isometry(&(self.isometry() * b.isometry()))
    }

    /// The inverse transform: `a.inverse().compose(&a)` is the identity.
    pub fn inverse(&self) -> Pose2D {
        Self::from_isometry(&self.isometry().inverse())
    }

    /// A point given in this frame, in the parent frame.
    pub fn transform_point(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        let p = self.isometry() * Point2::new(x_m, y_m);
        (p.x, p.y)
    }

    /// A point given in the parent frame, in this frame.
    pub fn inverse_transform_point(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        let p = self
            .isometry()
            .inverse_transform_point(&Point2::new(x_m, y_m));
        (p.x, p.y)
    }

    /// A direction (free vector) given in the parent frame, in this frame:
    /// rotated by minus the heading, not shifted.
    pub fn inverse_rotate(&self, dx: f64, dy: f64) -> (f64, f64) {
        let v = self
            .isometry()
            .rotation
            .inverse_transform_vector(&Vector2::new(dx, dy));
        (v.x, v.y)
    }

    /// Moves a point seen from this pose into the frame of the pose `now`
    /// (both given in the same parent frame).
    pub fn reexpress_point(&self, now: &Pose2D, x_m: f64, y_m: f64) -> (f64, f64) {
        let (x, y) = self.transform_point(x_m, y_m);
        now.inverse_transform_point(x, y)
    }

    /// Interpolates from this pose to `b` (`t` clamped to 0..1): the
    /// position on the straight line, the heading the short way round.
    pub fn interpolate(&self, b: &Pose2D, t: f64) -> Pose2D {
        let t = t.clamp(0.0, 1.0);
        Pose2D {
            x_m: self.x_m + (b.x_m - self.x_m) * t,
            y_m: self.y_m + (b.y_m - self.y_m) * t,
            theta_rad: wrap_angle_rad(
                self.theta_rad + angle_between_rad(self.theta_rad, b.theta_rad) * t,
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn wrap_is_half_open_at_the_edges() {
        assert_eq!(wrap_angle_rad(PI), PI);
        assert_eq!(wrap_angle_rad(-PI), PI);
        assert_eq!(wrap_angle_rad(3.0 * PI), PI);
        assert_eq!(wrap_angle_rad(-3.0 * PI), PI);
        let below = f64::from_bits(PI.to_bits() - 1);
        assert_eq!(wrap_angle_rad(below), below);
        assert_eq!(wrap_angle_rad(-below), -below);
        // Just past +pi is just past -pi, inside the range.
        let past = wrap_angle_rad(PI + 1e-9);
        assert!(past > -PI && close(past, -PI + 1e-9), "{past}");
        let past = wrap_angle_rad(-PI - 1e-9);
        assert!(past <= PI && close(past, PI - 1e-9), "{past}");
    }

    #[test]
    fn wrap_keeps_angles_in_range_and_unchanged_inside() {
        for a in [0.0, 0.5, -0.5, 1.0, -3.0, 3.1] {
            assert_eq!(wrap_angle_rad(a), a);
        }
        assert!(close(wrap_angle_rad(3.0 * PI / 2.0), -PI / 2.0));
        assert!(close(wrap_angle_rad(-0.5 - 2.0 * PI), -0.5));
        assert!(close(wrap_angle_rad(0.5 + 40.0 * PI), 0.5));
        assert!(wrap_angle_rad(f64::NAN).is_nan());
        for i in -2000..2000 {
            let a = wrap_angle_rad(f64::from(i) * 0.01);
            assert!(a > -PI && a <= PI, "{i}: {a}");
        }
    }

    #[test]
    fn a_half_turn_from_nalgebra_is_plus_pi() {
        let half = Pose2D::new(0.0, 0.0, FRAC_PI_2).compose(&Pose2D::new(0.0, 0.0, FRAC_PI_2));
        assert!(close(half.theta_rad, PI), "{}", half.theta_rad);
        assert!(half.theta_rad > -PI);
        let back = Pose2D::new(0.0, 0.0, -FRAC_PI_2).compose(&Pose2D::new(0.0, 0.0, -FRAC_PI_2));
        assert!(back.theta_rad > -PI && close(back.theta_rad.abs(), PI));
        assert_eq!(Pose2D::new(1.0, 2.0, PI).inverse().theta_rad, PI);
    }

    #[test]
    fn inverse_undoes_compose() {
        let a = Pose2D::new(1.0, -2.0, 0.7);
        let id = a.inverse().compose(&a);
        assert!(close(id.x_m, 0.0) && close(id.y_m, 0.0) && close(id.theta_rad, 0.0));
        let (x, y) = a.transform_point(0.3, -0.8);
        let (x0, y0) = a.inverse_transform_point(x, y);
        assert!(close(x0, 0.3) && close(y0, -0.8));
    }

    #[test]
    fn compose_rotates_then_shifts() {
        let p = Pose2D::new(1.0, 0.0, FRAC_PI_2).compose(&Pose2D::new(0.5, 0.0, 0.1));
        assert!(close(p.x_m, 1.0) && close(p.y_m, 0.5) && close(p.theta_rad, FRAC_PI_2 + 0.1));
        let (dx, dy) = Pose2D::new(5.0, 5.0, FRAC_PI_2).inverse_rotate(0.0, 1.0);
        assert!(close(dx, 1.0) && close(dy, 0.0));
    }

    #[test]
    fn reexpressing_is_frame_independent() {
        let then = Pose2D::new(3.0, 4.0, 1.0);
        let motion = Pose2D::new(0.4, 0.1, 0.2);
        let now = then.compose(&motion);
        let (x, y) = then.reexpress_point(&now, 2.0, 0.5);
        let (x0, y0) = Pose2D::IDENTITY.reexpress_point(&motion, 2.0, 0.5);
        assert!(close(x, x0) && close(y, y0));
    }

    #[test]
    fn interpolation_takes_the_short_way_round() {
        let a = Pose2D::new(0.0, 0.0, PI - 0.1);
        let b = Pose2D::new(2.0, 4.0, -PI + 0.1);
        let p = a.interpolate(&b, 0.5);
        assert!(close(p.x_m, 1.0) && close(p.y_m, 2.0) && close(p.theta_rad, PI));
        assert!(close(angle_between_rad(PI - 0.1, -PI + 0.1), 0.2));
    }
}
