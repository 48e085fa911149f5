//! Body regions from keypoints: the torso (shoulders to hips) and the
//! thighs (hips to knees), as polygons in image pixels, clipped to the image.
//!
//! Pure geometry. Missing keypoints are filled in the way a person is built:
//! one missing shoulder is the other mirrored through the neck, missing hips
//! are the shoulders moved down the body by a configured number of shoulder
//! widths, a missing knee follows the other leg or the torso direction.
//! Anything estimated is flagged so callers can tell.

use crate::pose::layout::BodyLayout;
use crate::pose::{Keypoint, Person};

/// A point in image pixels (pixel `i` covers `[i, i+1)`).
pub type Point = [f32; 2];

/// A convex polygon, vertices in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Polygon(pub Vec<Point>);

impl Polygon {
    /// Area, square pixels (shoelace formula).
    pub fn area_px(&self) -> f32 {
        let n = self.0.len();
        let twice: f32 = (0..n)
            .map(|i| {
                let [x0, y0] = self.0[i];
                let [x1, y1] = self.0[(i + 1) % n];
                x0 * y1 - x1 * y0
            })
            .sum();
        twice.abs() / 2.0
    }

    /// The part inside `[0, width] x [0, height]` (Sutherland-Hodgman).
    pub fn clip_to(&self, width: f32, height: f32) -> Polygon {
        let mut points = self.0.clone();
        // Each edge keeps the half-plane `inside(p)`; `cross` finds where a
        // segment meets it.
        let edges: [(usize, f32, bool); 4] = [
            (0, 0.0, true),
            (0, width, false),
            (1, 0.0, true),
            (1, height, false),
        ];
        for (axis, bound, keep_above) in edges {
            let inside = |p: &Point| {
                if keep_above {
                    p[axis] >= bound
                } else {
                    p[axis] <= bound
                }
            };
            let mut out = Vec::with_capacity(points.len() + 2);
            for i in 0..points.len() {
                let current = points[i];
                let previous = points[(i + points.len() - 1) % points.len()];
                let cross = || {
                    let t = (bound - previous[axis]) / (current[axis] - previous[axis]);
                    [
                        previous[0] + t * (current[0] - previous[0]),
                        previous[1] + t * (current[1] - previous[1]),
                    ]
                };
                match (inside(&previous), inside(&current)) {
                    (true, true) => out.push(current),
                    (true, false) => out.push(cross()),
                    (false, true) => {
                        out.push(cross());
                        out.push(current);
                    }
                    (false, false) => {}
                }
            }
            points = out;
            if points.is_empty() {
                break;
            }
        }
        Polygon(points)
    }
}

/// One body region: one or more polygons (the thighs are two).
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    /// Polygons inside the image, each with a positive area.
    pub polygons: Vec<Polygon>,
    /// Some edge was extrapolated from missing keypoints.
    pub estimated: bool,
}

impl Region {
    /// Total area, square pixels.
    pub fn area_px(&self) -> f32 {
        self.polygons.iter().map(Polygon::area_px).sum()
    }
}

/// Torso and thighs of one person; `None` where they cannot be placed or
/// fall outside the image.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyRegions {
    /// Shoulders to hips.
    pub upper: Option<Region>,
    /// Hips to knees.
    pub lower: Option<Region>,
}

/// Where the parts the regions need are in a layout's keypoint list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PartIndices {
    neck: usize,
    r_shoulder: usize,
    l_shoulder: usize,
    r_hip: usize,
    l_hip: usize,
    r_knee: usize,
    l_knee: usize,
    nose: usize,
}

impl PartIndices {
    /// Finds the parts by name; `None` names the first one the layout lacks.
    pub fn from_layout(layout: &BodyLayout) -> Result<Self, &'static str> {
        let find = |name: &'static str| layout.parts.iter().position(|p| p == name).ok_or(name);
        Ok(Self {
            neck: find("Neck")?,
            r_shoulder: find("RShoulder")?,
            l_shoulder: find("LShoulder")?,
            r_hip: find("RHip")?,
            l_hip: find("LHip")?,
            r_knee: find("RKnee")?,
            l_knee: find("LKnee")?,
            nose: find("Nose")?,
        })
    }

    /// COCO-18 (nose 0, neck 1, shoulders 2/5, hips 8/11, knees 9/12).
    pub fn coco18() -> Self {
        Self {
            neck: 1,
            r_shoulder: 2,
            l_shoulder: 5,
            r_hip: 8,
            l_hip: 11,
            r_knee: 9,
            l_knee: 12,
            nose: 0,
        }
    }
}

/// Proportions used when keypoints are missing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proportions {
    /// Shoulder line to hip line, in shoulder widths.
    pub torso_per_shoulder_width: f32,
    /// Hip to knee, in shoulder widths.
    pub thigh_per_shoulder_width: f32,
}

fn add(a: Point, b: Point) -> Point {
    [a[0] + b[0], a[1] + b[1]]
}

fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}

fn scale(a: Point, k: f32) -> Point {
    [a[0] * k, a[1] * k]
}

fn norm(a: Point) -> f32 {
    a[0].hypot(a[1])
}

fn mid(a: Point, b: Point) -> Point {
    scale(add(a, b), 0.5)
}

/// A thigh as a quadrilateral around the hip-knee segment.
fn limb_quad(from: Point, to: Point, half_width: f32) -> Polygon {
    let along = sub(to, from);
    let length = norm(along).max(1e-3);
    let across = [
        -along[1] / length * half_width,
        along[0] / length * half_width,
    ];
    Polygon(vec![
        add(from, across),
        add(to, across),
        sub(to, across),
        sub(from, across),
    ])
}

fn clipped(polygons: Vec<Polygon>, width: f32, height: f32, estimated: bool) -> Option<Region> {
    let polygons: Vec<Polygon> = polygons
        .iter()
        .map(|p| p.clip_to(width, height))
        .filter(|p| p.0.len() >= 3 && p.area_px() >= 1.0)
        .collect();
    (!polygons.is_empty()).then_some(Region {
        polygons,
        estimated,
    })
}

/// The torso and thigh regions of `person` in a `width` x `height` image.
pub fn body_regions(
    person: &Person,
    parts: &PartIndices,
    proportions: &Proportions,
    width: f32,
    height: f32,
) -> BodyRegions {
    let none = BodyRegions {
        upper: None,
        lower: None,
    };
    let get = |i: usize| -> Option<Point> {
        person
            .keypoints
            .get(i)
            .copied()
            .flatten()
            .filter(|k: &Keypoint| k.x.is_finite() && k.y.is_finite())
            .map(|k| [k.x, k.y])
    };
    let Some(neck) = get(parts.neck) else {
        return none;
    };
    let mut estimated = false;
    let (r_shoulder, l_shoulder) = match (get(parts.r_shoulder), get(parts.l_shoulder)) {
        (Some(r), Some(l)) => (r, l),
        (Some(r), None) => {
            estimated = true;
            (r, sub(scale(neck, 2.0), r))
        }
        (None, Some(l)) => {
            estimated = true;
            (sub(scale(neck, 2.0), l), l)
        }
        (None, None) => return none,
    };
    let shoulder_line = sub(l_shoulder, r_shoulder);
    let shoulder_width = norm(shoulder_line);
    if shoulder_width < 1.0 {
        return none;
    }
    let shoulder_mid = mid(r_shoulder, l_shoulder);
    // Down the body: perpendicular to the shoulders, away from the head.
    let mut down = [
        -shoulder_line[1] / shoulder_width,
        shoulder_line[0] / shoulder_width,
    ];
    let head_dir = get(parts.nose).map(|n| sub(n, shoulder_mid));
    let points_up = match head_dir {
        Some(h) => down[0] * h[0] + down[1] * h[1] > 0.0,
        None => down[1] < 0.0,
    };
    if points_up {
        down = scale(down, -1.0);
    }

    let real_r_hip = get(parts.r_hip);
    let real_l_hip = get(parts.l_hip);
    let (r_hip, l_hip, hips_estimated) = match (real_r_hip, real_l_hip) {
        (Some(r), Some(l)) => (r, l, false),
        // One hip: the other sits the shoulder offset away.
        (Some(r), None) => (r, add(r, shoulder_line), true),
        (None, Some(l)) => (sub(l, shoulder_line), l, true),
        (None, None) => {
            let drop = scale(down, proportions.torso_per_shoulder_width * shoulder_width);
            (add(r_shoulder, drop), add(l_shoulder, drop), true)
        }
    };
    let upper = clipped(
        vec![Polygon(vec![r_shoulder, l_shoulder, l_hip, r_hip])],
        width,
        height,
        estimated || hips_estimated,
    );

    // Thighs only from a hip that was seen: two extrapolations deep is a guess.
    let lower = if real_r_hip.is_some() || real_l_hip.is_some() {
        let torso_dir = {
            let along = sub(mid(r_hip, l_hip), shoulder_mid);
            let length = norm(along);
            if length > 1e-3 {
                scale(along, 1.0 / length)
            } else {
                down
            }
        };
        let thigh = scale(
            torso_dir,
            proportions.thigh_per_shoulder_width * shoulder_width,
        );
        let (r_knee, l_knee, knees_estimated) = match (get(parts.r_knee), get(parts.l_knee)) {
            (Some(r), Some(l)) => (r, l, false),
            (Some(r), None) => (r, add(l_hip, sub(r, r_hip)), true),
            (None, Some(l)) => (add(r_hip, sub(l, l_hip)), l, true),
            (None, None) => (add(r_hip, thigh), add(l_hip, thigh), true),
        };
        // Thighs are about 0.6 of the hip-joint spacing wide; profile views
        // bring the hips together, so keep a floor tied to the shoulders.
        let half_width = (0.3 * norm(sub(l_hip, r_hip))).max(0.15 * shoulder_width);
        clipped(
            vec![
                limb_quad(r_hip, r_knee, half_width),
                limb_quad(l_hip, l_knee, half_width),
            ],
            width,
            height,
            estimated || hips_estimated || knees_estimated,
        )
    } else {
        None
    };
    BodyRegions { upper, lower }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PROPORTIONS: Proportions = Proportions {
        torso_per_shoulder_width: 1.5,
        thigh_per_shoulder_width: 1.2,
    };

    fn person(points: &[(usize, f32, f32)]) -> Person {
        let mut keypoints = vec![None; 18];
        for &(i, x, y) in points {
            keypoints[i] = Some(Keypoint { x, y, score: 0.9 });
        }
        Person {
            keypoints,
            score: 1.0,
        }
    }

    /// Upright person facing away: right shoulder on the image left.
    fn upright() -> Vec<(usize, f32, f32)> {
        vec![
            (0, 100.0, 40.0),
            (1, 100.0, 60.0),
            (2, 80.0, 60.0),
            (5, 120.0, 60.0),
            (8, 88.0, 120.0),
            (11, 112.0, 120.0),
            (9, 88.0, 170.0),
            (12, 112.0, 170.0),
        ]
    }

    fn regions(points: &[(usize, f32, f32)]) -> BodyRegions {
        body_regions(
            &person(points),
            &PartIndices::coco18(),
            &PROPORTIONS,
            640.0,
            480.0,
        )
    }

    #[test]
    fn shoelace_and_clipping() {
        let square = Polygon(vec![
            [-10.0, -10.0],
            [10.0, -10.0],
            [10.0, 10.0],
            [-10.0, 10.0],
        ]);
        assert_eq!(square.area_px(), 400.0);
        let clipped = square.clip_to(100.0, 100.0);
        assert!((clipped.area_px() - 100.0).abs() < 1e-3, "{clipped:?}");
        assert!(square.clip_to(5.0, 5.0).area_px() - 25.0 < 1e-3);
        let outside = Polygon(vec![[200.0, 0.0], [210.0, 0.0], [210.0, 10.0]]);
        assert!(outside.clip_to(100.0, 100.0).0.is_empty());
    }

    #[test]
    fn full_keypoints_give_the_torso_trapezoid_and_two_thighs() {
        let r = regions(&upright());
        let upper = r.upper.expect("torso");
        assert!(!upper.estimated);
        // Trapezoid: top 40, bottom 24, height 60.
        assert!((upper.area_px() - 0.5 * (40.0 + 24.0) * 60.0).abs() < 1e-2);
        let lower = r.lower.expect("thighs");
        assert_eq!(lower.polygons.len(), 2);
        assert!(!lower.estimated);
        // Each thigh: 50 long, half-width max(0.3*24, 0.15*40) = 7.2.
        assert!((lower.area_px() - 2.0 * 50.0 * 14.4).abs() < 1e-2);
    }

    #[test]
    fn missing_hips_extend_down_by_the_configured_proportion() {
        let points: Vec<_> = upright()
            .into_iter()
            .filter(|p| p.0 == 0 || p.0 == 1 || p.0 == 2 || p.0 == 5)
            .collect();
        let r = regions(&points);
        let upper = r.upper.expect("torso");
        assert!(upper.estimated);
        // Rectangle 40 wide, 1.5 * 40 = 60 long.
        assert!((upper.area_px() - 2400.0).abs() < 1e-2);
        assert!(r.lower.is_none(), "no thighs without a seen hip");
        let ys: Vec<f32> = upper.polygons[0].0.iter().map(|p| p[1]).collect();
        assert!(
            ys.iter().all(|&y| (60.0..=120.0 + 1e-3).contains(&y)),
            "{ys:?}"
        );
    }

    #[test]
    fn down_is_away_from_the_nose_even_upside_down() {
        // Same person rotated 180 degrees: nose below the neck.
        let points = vec![
            (0, 100.0, 80.0),
            (1, 100.0, 60.0),
            (2, 120.0, 60.0),
            (5, 80.0, 60.0),
        ];
        let upper = regions(&points).upper.expect("torso");
        assert!(upper.polygons[0].0.iter().all(|p| p[1] <= 60.0 + 1e-3));
    }

    #[test]
    fn one_shoulder_is_mirrored_through_the_neck() {
        let points: Vec<_> = upright().into_iter().filter(|p| p.0 != 2).collect();
        let upper = regions(&points).upper.expect("torso");
        assert!(upper.estimated);
        assert!(upper.polygons[0].0.contains(&[80.0, 60.0]));
    }

    #[test]
    fn needs_the_neck_and_a_shoulder() {
        let no_neck: Vec<_> = upright().into_iter().filter(|p| p.0 != 1).collect();
        assert_eq!(regions(&no_neck).upper, None);
        let no_shoulders: Vec<_> = upright()
            .into_iter()
            .filter(|p| p.0 != 2 && p.0 != 5)
            .collect();
        assert_eq!(regions(&no_shoulders).upper, None);
        assert_eq!(regions(&[]).upper, None);
    }

    #[test]
    fn regions_are_clipped_to_the_image() {
        // Shoulders near the bottom edge: the extrapolated torso leaves the image.
        let points = vec![(1, 100.0, 460.0), (2, 80.0, 460.0), (5, 120.0, 460.0)];
        let upper = regions(&points).upper.expect("torso");
        assert!((upper.area_px() - 40.0 * 20.0).abs() < 1e-2);
        let gone = vec![(1, 100.0, 500.0), (2, 80.0, 500.0), (5, 120.0, 500.0)];
        assert_eq!(regions(&gone).upper, None);
    }

    #[test]
    fn a_missing_knee_follows_the_other_leg() {
        let points: Vec<_> = upright().into_iter().filter(|p| p.0 != 12).collect();
        let lower = regions(&points).lower.expect("thighs");
        assert!(lower.estimated);
        assert!((lower.area_px() - 2.0 * 50.0 * 14.4).abs() < 1e-2);
    }

    #[test]
    fn layout_lookup_by_name_matches_coco18() {
        assert_eq!(
            PartIndices::from_layout(&BodyLayout::coco18()),
            Ok(PartIndices::coco18())
        );
        let body25 = PartIndices::from_layout(&BodyLayout::body25()).expect("body25");
        assert_ne!(body25, PartIndices::coco18());
    }
}
