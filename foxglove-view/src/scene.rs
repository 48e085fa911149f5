//! Our messages as Foxglove's well-known ones. Pure: no channel, no server.
//!
//! Frames: `odom` (the robot's odometry frame), `base_link` (the robot,
//! x forward, y left, z up) and `camera_left` (optical frame: x right,
//! y down, z forward, as Foxglove's image panels expect).

use foxglove::messages::{
    CircleAnnotation, Color, CompressedImage, CubePrimitive, FrameTransform, ImageAnnotations,
    LinePrimitive, Point2, Point3, PointsAnnotation, Pose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, TextAnnotation, Timestamp, Vector3,
};
use sf_shared::geometry::PinholeRig;
use sf_shared::people::PeopleFrame;
use sf_shared::wire::{RobotStatus, TargetEstimate, TrackState};

/// Frame of the robot's odometry.
pub const ODOM_FRAME: &str = "odom";
/// Frame of the robot body.
pub const BASE_FRAME: &str = "base_link";
/// Optical frame of the left camera.
pub const LEFT_CAMERA_FRAME: &str = "camera_left";
/// Optical frame of the right camera.
pub const RIGHT_CAMERA_FRAME: &str = "camera_right";
/// Height of the cameras above the floor, metres (the P3-AT's top plate).
pub const CAMERA_HEIGHT_M: f64 = 0.5;
/// How far the frustums and the people's bearing rays are drawn, metres.
const RAY_M: f64 = 8.0;

/// A Foxglove timestamp from ns since the Unix epoch.
pub fn stamp(ns: u64) -> Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    // Always below 1e9, so it fits.
    let nsec = u32::try_from(ns % 1_000_000_000).unwrap_or(0);
    Timestamp::new(sec, nsec)
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

const TARGET: (f64, f64, f64) = (0.1, 0.85, 0.2);
const OTHER: (f64, f64, f64) = (1.0, 0.55, 0.1);

/// A JPEG as a `foxglove.CompressedImage`.
pub fn compressed_image(jpeg: Vec<u8>, capture_ns: u64, frame_id: &str) -> CompressedImage {
    CompressedImage {
        timestamp: Some(stamp(capture_ns)),
        frame_id: frame_id.to_string(),
        data: jpeg.into(),
        format: "jpeg".to_string(),
    }
}

/// Skeletons, boxes and numbers of one frame's people on the left image;
/// the target in green, everyone else orange.
pub fn image_annotations(people: &PeopleFrame) -> ImageAnnotations {
    let at = Some(stamp(people.capture_ns));
    let mut out = ImageAnnotations {
        timestamp: at,
        ..Default::default()
    };
    for person in &people.people {
        let is_target = people.target_index == Some(person.index);
        let (r, g, b) = if is_target { TARGET } else { OTHER };
        let [x, y, w, h] = person.bbox_px.map(f64::from);
        out.points.push(PointsAnnotation {
            timestamp: at,
            r#type: foxglove::messages::points_annotation::Type::LineLoop as i32,
            points: vec![
                Point2 { x, y },
                Point2 { x: x + w, y },
                Point2 { x: x + w, y: y + h },
                Point2 { x, y: y + h },
            ],
            outline_color: color(r, g, b, 1.0),
            thickness: if is_target { 4.0 } else { 2.0 },
            ..Default::default()
        });
        let limbs: Vec<Point2> = people
            .limbs
            .iter()
            .filter_map(|[a, b]| {
                let a = person.keypoints.get(usize::from(*a)).copied().flatten()?;
                let b = person.keypoints.get(usize::from(*b)).copied().flatten()?;
                Some([
                    Point2 {
                        x: f64::from(a[0]),
                        y: f64::from(a[1]),
                    },
                    Point2 {
                        x: f64::from(b[0]),
                        y: f64::from(b[1]),
                    },
                ])
            })
            .flatten()
            .collect();
        if !limbs.is_empty() {
            out.points.push(PointsAnnotation {
                timestamp: at,
                r#type: foxglove::messages::points_annotation::Type::LineList as i32,
                points: limbs,
                outline_color: color(r, g, b, 0.9),
                thickness: 2.0,
                ..Default::default()
            });
        }
        for k in person.keypoints.iter().flatten() {
            out.circles.push(CircleAnnotation {
                timestamp: at,
                position: Some(Point2 {
                    x: f64::from(k[0]),
                    y: f64::from(k[1]),
                }),
                diameter: 5.0,
                thickness: 1.0,
                fill_color: color(r, g, b, 1.0),
                outline_color: color(0.0, 0.0, 0.0, 1.0),
                ..Default::default()
            });
        }
        let label = match person.similarity {
            Some(s) => format!("{} ({s:.2})", person.index),
            None => person.index.to_string(),
        };
        out.texts.push(TextAnnotation {
            timestamp: at,
            position: Some(Point2 {
                x,
                y: (y - 6.0).max(14.0),
            }),
            text: if is_target {
                format!("{label} TARGET")
            } else {
                label
            },
            font_size: 18.0,
            text_color: color(1.0, 1.0, 1.0, 1.0),
            background_color: color(r * 0.6, g * 0.6, b * 0.6, 0.85),
            ..Default::default()
        });
    }
    out
}

fn yaw_quaternion(theta_rad: f64) -> Quaternion {
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: (theta_rad / 2.0).sin(),
        w: (theta_rad / 2.0).cos(),
    }
}

fn point(x: f64, y: f64, z: f64) -> Point3 {
    Point3 { x, y, z }
}

fn pose_at(x: f64, y: f64, z: f64) -> Option<Pose> {
    Some(Pose {
        position: Some(Vector3 { x, y, z }),
        orientation: Some(yaw_quaternion(0.0)),
    })
}

/// `odom -> base_link` from the robot's odometry, and the fixed
/// `base_link -> camera_left/right` (optical frames, half the baseline to
/// each side).
pub fn transforms(status: &RobotStatus, baseline_m: f64) -> Vec<FrameTransform> {
    let at = Some(stamp(status.stamp_ns));
    // Optical frame: z forward (base x), x right (base -y), y down (base -z).
    let optical = Quaternion {
        x: -0.5,
        y: 0.5,
        z: -0.5,
        w: 0.5,
    };
    let camera = |child: &str, y_m: f64| FrameTransform {
        timestamp: at,
        parent_frame_id: BASE_FRAME.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(Vector3 {
            x: 0.2,
            y: y_m,
            z: CAMERA_HEIGHT_M,
        }),
        rotation: Some(optical),
    };
    vec![
        FrameTransform {
            timestamp: at,
            parent_frame_id: ODOM_FRAME.to_string(),
            child_frame_id: BASE_FRAME.to_string(),
            translation: Some(Vector3 {
                x: status.pose.x_m,
                y: status.pose.y_m,
                z: 0.0,
            }),
            rotation: Some(yaw_quaternion(status.pose.theta_rad)),
        },
        camera(LEFT_CAMERA_FRAME, baseline_m / 2.0),
        camera(RIGHT_CAMERA_FRAME, -baseline_m / 2.0),
    ]
}

/// Bearing of an image column, radians, positive to the left.
pub fn bearing_of_column(rig: &PinholeRig, x_px: f64) -> f64 {
    ((rig.cx_px - x_px) / rig.focal_px).atan()
}

/// What the 3-D scene shows.
#[derive(Debug)]
pub struct SceneInput<'a> {
    /// Newest status (its stamp dates the scene).
    pub status: Option<&'a RobotStatus>,
    /// Newest estimate.
    pub target: Option<&'a TargetEstimate>,
    /// Newest people.
    pub people: Option<&'a PeopleFrame>,
    /// The rig, for frustums and bearing rays.
    pub rig: &'a PinholeRig,
    /// The follow distance, metres (the ring).
    pub follow_distance_m: f64,
    /// Time of the scene, ns.
    pub stamp_ns: u64,
}

/// The 3-D scene in `base_link`: the robot, the target at its fused range
/// and bearing (green, with a 1-sigma range bar), the other people as
/// bearing rays from the left camera (they are not fused: the server
/// ranges only the target), both camera frustums and the follow ring.
pub fn scene_update(input: &SceneInput<'_>) -> SceneUpdate {
    let at = Some(stamp(input.stamp_ns));
    let entity = |id: &str| SceneEntity {
        timestamp: at,
        frame_id: BASE_FRAME.to_string(),
        id: id.to_string(),
        ..Default::default()
    };
    let mut entities = Vec::new();

    let mut robot = entity("robot");
    robot.cubes.push(CubePrimitive {
        pose: pose_at(0.0, 0.0, 0.14),
        size: Some(Vector3 {
            x: 0.63,
            y: 0.5,
            z: 0.28,
        }),
        color: color(0.3, 0.3, 0.35, 1.0),
    });
    if let Some(status) = input.status {
        // Commanded forward speed as a bar ahead of the robot (1 m per m/s).
        let v = status.commanded.linear_m_per_s;
        if v.is_finite() && v.abs() > 1e-3 {
            robot.lines.push(LinePrimitive {
                r#type: foxglove::messages::line_primitive::Type::LineStrip as i32,
                pose: pose_at(0.0, 0.0, 0.3),
                thickness: 0.05,
                points: vec![point(0.32, 0.0, 0.0), point(0.32 + v, 0.0, 0.0)],
                color: color(0.2, 0.5, 1.0, 1.0),
                ..Default::default()
            });
        }
    }
    entities.push(robot);

    let mut ring = entity("follow_ring");
    let n = 72;
    ring.lines.push(LinePrimitive {
        r#type: foxglove::messages::line_primitive::Type::LineLoop as i32,
        pose: pose_at(0.0, 0.0, 0.01),
        thickness: 0.02,
        points: (0..n)
            .map(|i| {
                let a = f64::from(i) / f64::from(n) * std::f64::consts::TAU;
                point(
                    input.follow_distance_m * a.cos(),
                    input.follow_distance_m * a.sin(),
                    0.0,
                )
            })
            .collect(),
        color: color(0.9, 0.9, 0.2, 0.8),
        ..Default::default()
    });
    entities.push(ring);

    let half_fov = bearing_of_column(input.rig, 0.0);
    let mut frustums = entity("camera_frustums");
    for y_m in [0.047, -0.047] {
        let tip = point(0.2, y_m, CAMERA_HEIGHT_M);
        let left = point(
            0.2 + RAY_M * half_fov.cos(),
            y_m + RAY_M * half_fov.sin(),
            CAMERA_HEIGHT_M,
        );
        let right = point(
            0.2 + RAY_M * half_fov.cos(),
            y_m - RAY_M * half_fov.sin(),
            CAMERA_HEIGHT_M,
        );
        frustums.lines.push(LinePrimitive {
            r#type: foxglove::messages::line_primitive::Type::LineList as i32,
            pose: pose_at(0.0, 0.0, 0.0),
            thickness: 0.01,
            points: vec![tip, left, tip, right],
            color: color(0.6, 0.6, 1.0, 0.6),
            ..Default::default()
        });
    }
    entities.push(frustums);

    let mut target = entity("target");
    if let Some(t) = input.target {
        let seen = matches!(t.state, TrackState::Tracking | TrackState::Coasting);
        if seen && t.range_m.is_finite() && t.bearing_rad.is_finite() {
            let (x, y) = (
                t.range_m * t.bearing_rad.cos(),
                t.range_m * t.bearing_rad.sin(),
            );
            target.spheres.push(SpherePrimitive {
                pose: pose_at(x, y, 0.9),
                size: Some(Vector3 {
                    x: 0.4,
                    y: 0.4,
                    z: 1.8,
                }),
                color: color(TARGET.0, TARGET.1, TARGET.2, 0.8),
            });
            let sigma = if t.sigma_range_m.is_finite() {
                t.sigma_range_m
            } else {
                0.0
            };
            let (c, s) = (t.bearing_rad.cos(), t.bearing_rad.sin());
            target.lines.push(LinePrimitive {
                r#type: foxglove::messages::line_primitive::Type::LineStrip as i32,
                pose: pose_at(0.0, 0.0, 0.05),
                thickness: 0.05,
                points: vec![
                    point((t.range_m - sigma) * c, (t.range_m - sigma) * s, 0.0),
                    point((t.range_m + sigma) * c, (t.range_m + sigma) * s, 0.0),
                ],
                color: color(TARGET.0, TARGET.1, TARGET.2, 1.0),
                ..Default::default()
            });
        }
    }
    entities.push(target);

    let mut others = entity("people");
    if let Some(people) = input.people {
        for person in &people.people {
            if people.target_index == Some(person.index) {
                continue;
            }
            let [x, _, w, _] = person.bbox_px.map(f64::from);
            let bearing = bearing_of_column(input.rig, x + w / 2.0);
            others.lines.push(LinePrimitive {
                r#type: foxglove::messages::line_primitive::Type::LineStrip as i32,
                pose: pose_at(0.0, 0.0, 0.0),
                thickness: 0.03,
                points: vec![
                    point(0.2, 0.047, CAMERA_HEIGHT_M),
                    point(
                        0.2 + RAY_M * bearing.cos(),
                        0.047 + RAY_M * bearing.sin(),
                        CAMERA_HEIGHT_M,
                    ),
                ],
                color: color(OTHER.0, OTHER.1, OTHER.2, 0.9),
                ..Default::default()
            });
        }
    }
    entities.push(others);

    SceneUpdate {
        deletions: vec![],
        entities,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::people::PersonView;

    fn frame() -> PeopleFrame {
        PeopleFrame {
            robot_id: "r1".into(),
            run_id: 7,
            frame_sequence: 3,
            capture_ns: 1_500_000_000,
            image_width_px: 640,
            image_height_px: 480,
            people: vec![
                PersonView {
                    index: 0,
                    bbox_px: [100.0, 50.0, 80.0, 300.0],
                    keypoints: vec![Some([140.0, 60.0, 0.9]), Some([140.0, 120.0, 0.8])],
                    similarity: Some(0.91),
                },
                PersonView {
                    index: 1,
                    bbox_px: [400.0, 80.0, 60.0, 200.0],
                    keypoints: vec![Some([430.0, 90.0, 0.9]), None],
                    similarity: None,
                },
            ],
            target_index: Some(0),
            limbs: vec![[0, 1]],
            template_rgb: None,
        }
    }

    #[test]
    fn annotations_number_every_person_and_mark_the_target() {
        let a = image_annotations(&frame());
        let texts: Vec<&str> = a.texts.iter().map(|t| t.text.as_str()).collect();
        assert_eq!(texts, ["0 (0.91) TARGET", "1"]);
        // Two boxes, one skeleton (person 1 has no complete limb), three keypoints.
        assert_eq!(a.points.len(), 3);
        assert_eq!(a.circles.len(), 3);
        assert_eq!(a.timestamp, Some(Timestamp::new(1, 500_000_000)));
        let green = a.points[0].outline_color.unwrap();
        assert!(green.g > green.r, "target box is green");
    }

    #[test]
    fn bearing_is_positive_left_of_centre() {
        let rig = sf_shared::config::RigConfig::default().pinhole();
        assert!(bearing_of_column(&rig, 0.0) > 0.4);
        assert!(bearing_of_column(&rig, 640.0) < -0.4);
        assert!(bearing_of_column(&rig, rig.cx_px).abs() < 1e-12);
    }

    #[test]
    fn the_target_sits_at_its_range_and_bearing() {
        let rig = sf_shared::config::RigConfig::default().pinhole();
        let estimate = TargetEstimate {
            robot_id: "r1".into(),
            run_id: 1,
            frame_sequence: 3,
            capture_ns: 0,
            state: TrackState::Tracking,
            range_m: 2.0,
            bearing_rad: std::f64::consts::FRAC_PI_2,
            sigma_range_m: 0.1,
            sigma_bearing_rad: 0.01,
            similarity: 0.9,
            ambiguous: false,
            range_method: sf_shared::wire::RangeMethod::Keypoints,
            timings: Default::default(),
        };
        let people = frame();
        let scene = scene_update(&SceneInput {
            status: None,
            target: Some(&estimate),
            people: Some(&people),
            rig: &rig,
            follow_distance_m: 2.0,
            stamp_ns: 0,
        });
        let target = scene.entities.iter().find(|e| e.id == "target").unwrap();
        let p = target.spheres[0].pose.unwrap().position.unwrap();
        assert!(p.x.abs() < 1e-9 && (p.y - 2.0).abs() < 1e-9, "{p:?}");
        let others = scene.entities.iter().find(|e| e.id == "people").unwrap();
        assert_eq!(others.lines.len(), 1, "one bystander ray, not the target");
    }
}
