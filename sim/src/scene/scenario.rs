//! The scenario file: what happens in one simulated follow run.
//!
//! A scenario is TOML, strict like every config here: unknown keys are
//! errors and [`Validate`] names the offending key with its dotted path.
//!
//! World frame: metres on the floor, `x` forward along the robot's starting
//! heading, `y` to its left, origin at the robot's starting centre; heights
//! are above the floor. People move along timed waypoints, linearly between
//! them; two waypoints at one place make a stop. Before the first waypoint a
//! person stands at it, after the last one they stay at the last.

use std::path::Path;

use serde::{Deserialize, Serialize};
use sf_shared::config::{
    check_range, from_toml_str, key_path, load_toml, ConfigError, RigConfig, Validate,
};

use sf_test_kit::appearance::{builtin_appearance, AppearanceSpec};
/// How imperfect the two cameras are (the `[cameras]` table): the test
/// kit's own type.
pub use sf_test_kit::camera::{CameraImperfections, RigError};
/// Gain and gamma in force at one time: the compositor's own type.
pub use sf_test_kit::render::Lighting;

/// One simulated follow run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used for the run's output folder.
    pub name: String,
    /// One line on what the scenario exercises.
    #[serde(default)]
    pub description: String,
    /// Length of the run, seconds.
    pub duration_s: f64,
    /// Camera frame rate, frames per second.
    #[serde(default = "default_frame_rate_hz")]
    pub frame_rate_hz: f64,
    /// Seed of the sensor-noise stream (same seed, same images).
    #[serde(default)]
    pub seed: u64,
    /// The stereo rig (paper defaults).
    #[serde(default)]
    pub rig: RigConfig,
    /// Mounting and sensor of the cameras.
    #[serde(default)]
    pub camera: CameraSection,
    /// How the two cameras fall short of ideal ones (per-eye response and
    /// noise, motion blur, rig error); without the table, realistic
    /// defaults; `perfect = true` turns it all off.
    #[serde(default)]
    pub cameras: CameraImperfections,
    /// What is behind the people.
    #[serde(default)]
    pub background: BackgroundSection,
    /// Appearances defined by this file, in addition to the built-in ones.
    #[serde(default, rename = "appearance")]
    pub appearances: Vec<AppearanceSpec>,
    /// The people; exactly one has `role = "target"`.
    #[serde(rename = "person")]
    pub people: Vec<PersonSpec>,
    /// Lighting keyframes; gain and gamma are interpolated between them.
    #[serde(default, rename = "lighting")]
    pub lighting: Vec<LightingKey>,
    /// Walls the robot's sonar hears (floor segments; the cameras see the
    /// `[background]`, not these). None: the sonar hears only the people.
    #[serde(default, rename = "wall")]
    pub walls: Vec<Wall>,
}

/// A wall on the floor, from one end to the other, world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wall {
    /// One end, `[x_m, y_m]`.
    pub from: [f64; 2],
    /// The other end.
    pub to: [f64; 2],
}

/// A person's radius as a sonar sees them, metres (shoulders about 0.45 m
/// wide).
pub const PERSON_SONAR_RADIUS_M: f64 = 0.22;

fn default_frame_rate_hz() -> f64 {
    10.0
}

/// Camera mounting and sensor model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSection {
    /// Height of the optical centres above the floor, metres. The optical
    /// axes are horizontal, so the horizon is the image row `cy`.
    pub height_m: f64,
    /// Standard deviation of the per-pixel Gaussian sensor noise, grey levels.
    pub noise_sigma: f64,
    /// The right image shows the world this much later than the left one,
    /// seconds (unsynchronised webcams); people move during it, the robot's
    /// pose is the one at the left capture.
    pub right_skew_s: f64,
}

impl Default for CameraSection {
    fn default() -> Self {
        Self {
            height_m: 1.0,
            noise_sigma: 2.0,
            right_skew_s: 0.0,
        }
    }
}

/// What is behind the people.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackgroundSection {
    /// An image from the installed test images (e.g. `building.jpg`) seen
    /// at infinity above the horizon (no disparity; it pans with the robot's
    /// heading and repeats, mirrored, around the circle). `None`: a plain wall.
    pub image: Option<String>,
    /// Draw a checkered floor plane below the horizon, with exact stereo
    /// geometry (it moves with the robot, so motion is visible).
    pub floor: bool,
    /// Side of one floor tile, metres.
    pub floor_tile_m: f64,
}

impl Default for BackgroundSection {
    fn default() -> Self {
        Self {
            image: None,
            floor: true,
            floor_tile_m: 0.5,
        }
    }
}

/// What a person is there for; the report scores the run by role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PersonRole {
    /// The person the robot must follow.
    Target,
    /// Someone else in the scene.
    Bystander,
    /// Someone who walks between the robot and the target (paper Fig. 10).
    Crossing,
    /// Someone dressed like the target.
    Lookalike,
}

/// One person in the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersonSpec {
    /// Name in the report and the plots.
    pub name: String,
    /// What the person is there for.
    pub role: PersonRole,
    /// A built-in appearance (see `appearance::BUILTIN`) or one defined in
    /// this file's `[[appearance]]` list.
    pub appearance: String,
    /// Show the photo mirrored left-right.
    #[serde(default)]
    pub mirror: bool,
    /// Rotate the photo's hue by this many degrees (a look-alike in a
    /// slightly different shade).
    #[serde(default)]
    pub hue_shift_deg: f64,
    /// The walking path.
    pub waypoints: Vec<Waypoint>,
}

/// Where a person is at one time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Seconds from the start of the run.
    pub t_s: f64,
    /// Forward of the robot's start, metres.
    pub x_m: f64,
    /// Left of the robot's start, metres.
    pub y_m: f64,
}

/// Scene lighting from this time on (interpolated to the next keyframe).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightingKey {
    /// Seconds from the start of the run.
    pub t_s: f64,
    /// Multiplies linear intensity (1 = unchanged, 0.3 = dark room).
    #[serde(default = "one")]
    pub gain: f64,
    /// Applied as `out = gain * in^gamma` on 0..1 intensities (> 1 darkens
    /// mid-tones, as an under-exposed webcam).
    #[serde(default = "one")]
    pub gamma: f64,
}

fn one() -> f64 {
    1.0
}

impl Scenario {
    /// Parses and validates scenario TOML; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        from_toml_str(text, origin)
    }

    /// Reads, parses and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        load_toml(path)
    }

    /// The target person.
    pub fn target(&self) -> Option<&PersonSpec> {
        self.people.iter().find(|p| p.role == PersonRole::Target)
    }

    /// The appearance named `name`: this file's own first, then the built-in.
    pub fn appearance(&self, name: &str) -> Option<AppearanceSpec> {
        self.appearances
            .iter()
            .find(|a| a.name == name)
            .cloned()
            .or_else(|| builtin_appearance(name))
    }

    /// What the simulated Pioneer's sonar hears at `t_s`: the walls and
    /// every person where they are then (world frame).
    pub fn sonar_scene(&self, t_s: f64) -> sf_sim_pioneer::SonarScene {
        sf_sim_pioneer::SonarScene {
            walls: self
                .walls
                .iter()
                .map(|w| [(w.from[0], w.from[1]), (w.to[0], w.to[1])])
                .collect(),
            people: self.people.iter().map(|p| p.position_at(t_s)).collect(),
            person_radius_m: PERSON_SONAR_RADIUS_M,
        }
    }

    /// Time between frames, seconds.
    pub fn frame_period_s(&self) -> f64 {
        1.0 / self.frame_rate_hz
    }

    /// Frames the run has.
    pub fn frame_count(&self) -> u64 {
        (self.duration_s * self.frame_rate_hz).floor() as u64
    }

    /// Lighting at `t_s`: the keyframes linearly interpolated, constant
    /// before the first and after the last; neutral with none.
    pub fn lighting_at(&self, t_s: f64) -> Lighting {
        let keys = &self.lighting;
        let (Some(first), Some(last)) = (keys.first(), keys.last()) else {
            return Lighting::default();
        };
        if t_s <= first.t_s {
            return Lighting {
                gain: first.gain,
                gamma: first.gamma,
            };
        }
        for pair in keys.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            if t_s <= b.t_s {
                let w = (t_s - a.t_s) / (b.t_s - a.t_s);
                return Lighting {
                    gain: a.gain + w * (b.gain - a.gain),
                    gamma: a.gamma + w * (b.gamma - a.gamma),
                };
            }
        }
        Lighting {
            gain: last.gain,
            gamma: last.gamma,
        }
    }
}

impl PersonSpec {
    /// Floor position `(x_m, y_m)` at `t_s`.
    pub fn position_at(&self, t_s: f64) -> (f64, f64) {
        position_on_path(&self.waypoints, t_s)
    }

    /// Walking velocity `(vx, vy)` in m/s at `t_s` (zero while stopped).
    pub fn velocity_at(&self, t_s: f64) -> (f64, f64) {
        for pair in self.waypoints.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            if t_s >= a.t_s && t_s < b.t_s {
                let dt = b.t_s - a.t_s;
                return ((b.x_m - a.x_m) / dt, (b.y_m - a.y_m) / dt);
            }
        }
        (0.0, 0.0)
    }

    /// Whether the person is walking (not standing) at `t_s`.
    pub fn is_walking_at(&self, t_s: f64) -> bool {
        let (vx, vy) = self.velocity_at(t_s);
        vx.hypot(vy) > 1e-6
    }
}

/// Position on a waypoint path at `t_s` (linear between waypoints, held
/// outside them). An empty path is at the origin.
pub fn position_on_path(waypoints: &[Waypoint], t_s: f64) -> (f64, f64) {
    let (Some(first), Some(last)) = (waypoints.first(), waypoints.last()) else {
        return (0.0, 0.0);
    };
    if t_s <= first.t_s {
        return (first.x_m, first.y_m);
    }
    for pair in waypoints.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        if t_s <= b.t_s {
            let w = (t_s - a.t_s) / (b.t_s - a.t_s);
            return (a.x_m + w * (b.x_m - a.x_m), a.y_m + w * (b.y_m - a.y_m));
        }
    }
    (last.x_m, last.y_m)
}

fn out_of_range(key: String, value: impl std::fmt::Display, allowed: &str) -> ConfigError {
    ConfigError::OutOfRange {
        key,
        value: value.to_string(),
        allowed: allowed.to_string(),
    }
}

impl Validate for Scenario {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(out_of_range(
                key_path(prefix, "name"),
                format!("{:?}", self.name),
                "expected a non-empty name of letters, digits, '-' and '_'",
            ));
        }
        check_range(prefix, "duration_s", self.duration_s, 0.5, 3600.0)?;
        check_range(prefix, "frame_rate_hz", self.frame_rate_hz, 0.5, 60.0)?;
        self.rig.validate(&key_path(prefix, "rig"))?;
        self.camera.validate(&key_path(prefix, "camera"))?;
        self.cameras.validate(&key_path(prefix, "cameras"))?;
        self.background.validate(&key_path(prefix, "background"))?;
        for (i, appearance) in self.appearances.iter().enumerate() {
            appearance.validate(&key_path(prefix, &format!("appearance[{i}]")))?;
        }
        if self.people.is_empty() {
            return Err(out_of_range(
                key_path(prefix, "person"),
                "[]",
                "expected at least one [[person]], the target",
            ));
        }
        let targets = self
            .people
            .iter()
            .filter(|p| p.role == PersonRole::Target)
            .count();
        if targets != 1 {
            return Err(out_of_range(
                key_path(prefix, "person"),
                format!("{targets} people with role = \"target\""),
                "expected exactly one target",
            ));
        }
        for (i, person) in self.people.iter().enumerate() {
            let at = key_path(prefix, &format!("person[{i}]"));
            person.validate(&at)?;
            if self.appearance(&person.appearance).is_none() {
                return Err(out_of_range(
                    key_path(&at, "appearance"),
                    format!("{:?}", person.appearance),
                    "expected a built-in appearance or one defined in [[appearance]]",
                ));
            }
            if self.people[..i].iter().any(|p| p.name == person.name) {
                return Err(out_of_range(
                    key_path(&at, "name"),
                    format!("{:?}", person.name),
                    "expected names that differ",
                ));
            }
        }
        let mut previous_t_s = f64::NEG_INFINITY;
        for (i, key) in self.lighting.iter().enumerate() {
            let at = key_path(prefix, &format!("lighting[{i}]"));
            check_range(&at, "t_s", key.t_s, 0.0, self.duration_s)?;
            if key.t_s <= previous_t_s {
                return Err(out_of_range(
                    key_path(&at, "t_s"),
                    key.t_s,
                    "expected times that increase from one keyframe to the next",
                ));
            }
            previous_t_s = key.t_s;
            check_range(&at, "gain", key.gain, 0.05, 4.0)?;
            check_range(&at, "gamma", key.gamma, 0.2, 5.0)?;
        }
        for (i, wall) in self.walls.iter().enumerate() {
            let at = key_path(prefix, &format!("wall[{i}]"));
            for (key, end) in [("from", wall.from), ("to", wall.to)] {
                if end.iter().any(|v| !v.is_finite() || v.abs() > 1000.0) {
                    return Err(out_of_range(
                        key_path(&at, key),
                        format!("{end:?}"),
                        "expected finite coordinates within 1000 m",
                    ));
                }
            }
            if wall.from == wall.to {
                return Err(out_of_range(
                    key_path(&at, "to"),
                    format!("{:?}", wall.to),
                    "expected a wall with two different ends",
                ));
            }
        }
        Ok(())
    }
}

impl Validate for CameraSection {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "height_m", self.height_m, 0.2, 2.5)?;
        check_range(prefix, "noise_sigma", self.noise_sigma, 0.0, 50.0)?;
        check_range(prefix, "right_skew_s", self.right_skew_s, -0.5, 0.5)
    }
}

impl Validate for BackgroundSection {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        if self.image.as_deref() == Some("") {
            return Err(out_of_range(
                key_path(prefix, "image"),
                "\"\"",
                "expected an image file name, or no key for a plain wall",
            ));
        }
        check_range(prefix, "floor_tile_m", self.floor_tile_m, 0.05, 10.0)
    }
}

impl Validate for PersonSpec {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        if self.name.is_empty() {
            return Err(out_of_range(
                key_path(prefix, "name"),
                "\"\"",
                "expected a name",
            ));
        }
        check_range(prefix, "hue_shift_deg", self.hue_shift_deg, -180.0, 180.0)?;
        if self.waypoints.is_empty() {
            return Err(out_of_range(
                key_path(prefix, "waypoints"),
                "[]",
                "expected at least one waypoint",
            ));
        }
        let mut previous_t_s = f64::NEG_INFINITY;
        for (i, waypoint) in self.waypoints.iter().enumerate() {
            let at = key_path(prefix, &format!("waypoints[{i}]"));
            check_range(&at, "t_s", waypoint.t_s, 0.0, 3600.0)?;
            if waypoint.t_s <= previous_t_s {
                return Err(out_of_range(
                    key_path(&at, "t_s"),
                    waypoint.t_s,
                    "expected times that increase from one waypoint to the next",
                ));
            }
            previous_t_s = waypoint.t_s;
            check_range(&at, "x_m", waypoint.x_m, -100.0, 100.0)?;
            check_range(&at, "y_m", waypoint.y_m, -100.0, 100.0)?;
        }
        for (i, pair) in self.waypoints.windows(2).enumerate() {
            let (a, b) = (pair[0], pair[1]);
            let speed_mps = (b.x_m - a.x_m).hypot(b.y_m - a.y_m) / (b.t_s - a.t_s);
            // Faster than a run is a typo in a waypoint, not a walk.
            if speed_mps > 3.0 {
                return Err(out_of_range(
                    key_path(prefix, &format!("waypoints[{}]", i + 1)),
                    format!("{speed_mps:.2} m/s from the waypoint before"),
                    "expected at most 3 m/s between waypoints",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
name = "t"
duration_s = 10.0
[[person]]
name = "target"
role = "target"
appearance = "bus-beige-coat"
waypoints = [{ t_s = 0.0, x_m = 2.0, y_m = 0.0 }, { t_s = 4.0, x_m = 6.0, y_m = 0.0 },
             { t_s = 6.0, x_m = 6.0, y_m = 0.0 }, { t_s = 8.0, x_m = 8.0, y_m = 1.0 }]
"#;

    fn minimal() -> Scenario {
        Scenario::from_toml(MINIMAL, "test").expect("minimal scenario parses")
    }

    #[test]
    fn minimal_scenario_takes_the_defaults() {
        let s = minimal();
        assert_eq!(s.frame_rate_hz, 10.0);
        assert_eq!(s.frame_count(), 100);
        assert_eq!(s.rig.pinhole(), sf_shared::geometry::PinholeRig::paper());
        assert_eq!(s.camera.height_m, 1.0);
        assert_eq!(s.background.image, None);
        assert!(s.background.floor);
        assert_eq!(s.target().map(|t| t.name.as_str()), Some("target"));
    }

    #[test]
    fn cameras_are_imperfect_by_default_and_the_table_is_optional() {
        let s = minimal();
        assert_eq!(s.cameras, CameraImperfections::default());
        assert_eq!(s.cameras.perfect, sf_test_kit::camera::PERFECT_BY_DEFAULT);
        let on = Scenario::from_toml(&format!("{MINIMAL}\n[cameras]\nperfect = false\n"), "t")
            .expect("parses");
        assert_eq!(on.cameras, CameraImperfections::realistic());
        let perfect = Scenario::from_toml(&format!("{MINIMAL}\n[cameras]\nperfect = true\n"), "t")
            .expect("parses");
        assert!(perfect.cameras.perfect);
        let tuned = Scenario::from_toml(
            &format!("{MINIMAL}\n[cameras]\nexposure_s = 0.03\n[cameras.rig_error]\nbaseline_mm = -1.0\n"),
            "t",
        )
        .expect("parses");
        assert_eq!(tuned.cameras.exposure_s, 0.03);
        assert_eq!(tuned.cameras.rig_error.baseline_mm, -1.0);
        assert_eq!(tuned.cameras.rig_error.focal_percent, 0.5);
        let err = error_of(&format!("{MINIMAL}\n[cameras]\nexposure = 0.03\n"));
        assert!(err.contains("exposure"), "{err}");
        let err = error_of(&format!("{MINIMAL}\n[cameras]\ngain_spread = 0.9\n"));
        assert!(err.contains("cameras.gain_spread"), "{err}");
    }

    #[test]
    fn path_interpolates_stops_and_holds() {
        let s = minimal();
        let p = s.target().expect("target");
        assert_eq!(p.position_at(-1.0), (2.0, 0.0));
        assert_eq!(p.position_at(2.0), (4.0, 0.0));
        assert_eq!(p.position_at(5.0), (6.0, 0.0));
        assert_eq!(p.position_at(7.0), (7.0, 0.5));
        assert_eq!(p.position_at(100.0), (8.0, 1.0));
        assert!(p.is_walking_at(1.0));
        assert!(!p.is_walking_at(5.0));
        assert!(!p.is_walking_at(9.0));
        assert_eq!(p.velocity_at(1.0), (1.0, 0.0));
    }

    #[test]
    fn lighting_is_interpolated_between_keyframes() {
        let mut s = minimal();
        assert_eq!(s.lighting_at(3.0), Lighting::default());
        s.lighting = vec![
            LightingKey {
                t_s: 2.0,
                gain: 1.0,
                gamma: 1.0,
            },
            LightingKey {
                t_s: 4.0,
                gain: 0.5,
                gamma: 2.0,
            },
        ];
        assert_eq!(s.lighting_at(0.0).gain, 1.0);
        let mid = s.lighting_at(3.0);
        assert!((mid.gain - 0.75).abs() < 1e-12 && (mid.gamma - 1.5).abs() < 1e-12);
        assert_eq!(s.lighting_at(9.0).gamma, 2.0);
    }

    fn error_of(text: &str) -> String {
        Scenario::from_toml(text, "test")
            .expect_err("scenario must be refused")
            .to_string()
    }

    #[test]
    fn unknown_key_is_refused_by_name() {
        let text = MINIMAL.replace("duration_s", "duration_s = 10.0\nduraton");
        assert!(error_of(&text).contains("duraton"));
    }

    #[test]
    fn waypoints_out_of_order_name_the_waypoint() {
        let text = MINIMAL.replace("t_s = 4.0", "t_s = 0.0");
        let err = error_of(&text);
        assert!(err.contains("person[0].waypoints[1].t_s"), "{err}");
    }

    #[test]
    fn teleporting_person_is_refused() {
        let text = MINIMAL.replace("x_m = 8.0", "x_m = 80.0");
        let err = error_of(&text);
        assert!(err.contains("person[0].waypoints[3]"), "{err}");
    }

    #[test]
    fn unknown_appearance_is_refused() {
        let err = error_of(&MINIMAL.replace("bus-beige-coat", "nobody"));
        assert!(err.contains("person[0].appearance"), "{err}");
    }

    #[test]
    fn exactly_one_target_is_required() {
        let err = error_of(&MINIMAL.replace("role = \"target\"", "role = \"bystander\""));
        assert!(err.contains("exactly one target"), "{err}");
    }

    #[test]
    fn bad_lighting_names_the_keyframe() {
        let text = format!("{MINIMAL}\n[[lighting]]\nt_s = 1.0\ngain = 0.0\n");
        let err = error_of(&text);
        assert!(err.contains("lighting[0].gain"), "{err}");
    }

    #[test]
    fn every_shipped_scenario_loads_and_walls_reach_the_sonar() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios");
        let mut names = Vec::new();
        for entry in std::fs::read_dir(&dir).expect("deploy/scenarios") {
            let path = entry.expect("entry").path();
            if path.extension().is_some_and(|e| e == "toml") {
                let s = Scenario::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                names.push(s.name);
            }
        }
        names.sort();
        for new in ["close-stop", "group", "sharp-turn", "turn-back", "crossing"] {
            assert!(names.iter().any(|n| n == new), "{new} missing: {names:?}");
        }
        // Old files (no walls) load with none; the sonar hears the people.
        let s = minimal();
        assert!(s.walls.is_empty());
        let scene = s.sonar_scene(2.0);
        assert_eq!(scene.people, vec![(4.0, 0.0)]);
        assert!(scene.walls.is_empty());
        let with_wall = Scenario::from_toml(
            &format!("{MINIMAL}\n[[wall]]\nfrom = [-3.0, -5.0]\nto = [-3.0, 5.0]\n"),
            "test",
        )
        .expect("a wall");
        assert_eq!(
            with_wall.sonar_scene(0.0).walls,
            vec![[(-3.0, -5.0), (-3.0, 5.0)]]
        );
        let err = error_of(&format!(
            "{MINIMAL}\n[[wall]]\nfrom = [1.0, 1.0]\nto = [1.0, 1.0]\n"
        ));
        assert!(err.contains("wall[0].to"), "{err}");
    }

    #[test]
    fn bad_camera_height_is_refused() {
        let err = error_of(&format!("{MINIMAL}\n[camera]\nheight_m = 9.0\n"));
        assert!(err.contains("camera.height_m"), "{err}");
    }
}
