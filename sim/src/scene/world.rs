//! A loaded scenario: appearances cut, backdrop prepared, ready to render
//! the pair the robot sees from any pose at any time.

use std::path::PathBuf;

use sf_shared::geometry::PinholeRig;

use sf_test_kit::appearance::{Appearance, AppearanceSpec, Facing, PeopleMode};
use sf_test_kit::camera::{CameraImperfections, CameraPair};
use sf_test_kit::geometry::RobotPose;
use sf_test_kit::render::{
    composite_pair_skewed, Backdrop, PersonTruth, PlacedPerson, RenderedPair, SceneView,
};

use super::scenario::{PersonRole, PersonSpec, Scenario};
use super::SceneError;

/// The environment variable that picks how people are drawn when the
/// caller does not: `cutout` (the default) or `rectangle`.
pub const PEOPLE_MODE_ENV: &str = "SF_SIM_PEOPLE";

/// The people mode [`PEOPLE_MODE_ENV`] asks for (cut-outs when unset).
pub fn people_mode_from_env() -> Result<PeopleMode, SceneError> {
    match std::env::var(PEOPLE_MODE_ENV) {
        Err(_) => Ok(PeopleMode::Cutout),
        Ok(value) => match value.trim() {
            "" | "cutout" => Ok(PeopleMode::Cutout),
            "rectangle" | "rectangles" => Ok(PeopleMode::Rectangle),
            other => Err(SceneError::BadPeopleMode(other.to_string())),
        },
    }
}

/// The environment variable that can turn the imperfect cameras off
/// (`perfect` or `ideal`) or on (`realistic` or `imperfect`) for a
/// comparison run whatever the scenario says; unset, empty or `scenario`:
/// as the scenario's `[cameras]` says.
pub const CAMERAS_ENV: &str = "SF_SIM_CAMERAS";

/// The scenario's camera imperfections with [`CAMERAS_ENV`] applied.
pub fn cameras_from_env(scenario: &CameraImperfections) -> Result<CameraImperfections, SceneError> {
    match std::env::var(CAMERAS_ENV) {
        Err(_) => Ok(scenario.clone()),
        Ok(value) => match value.trim() {
            "" | "scenario" => Ok(scenario.clone()),
            "perfect" | "ideal" => Ok(CameraImperfections {
                perfect: true,
                ..scenario.clone()
            }),
            "realistic" | "imperfect" => Ok(CameraImperfections {
                perfect: false,
                ..scenario.clone()
            }),
            other => Err(SceneError::BadCamerasMode(other.to_string())),
        },
    }
}

/// One person of the world, with their pixels.
#[derive(Debug, Clone)]
pub struct WorldPerson {
    /// Their entry in the scenario.
    pub spec: PersonSpec,
    /// Their appearance, mirrored / hue-shifted as the scenario says.
    pub appearance: Appearance,
    /// The same person seen from other sides (their appearance's `views`),
    /// mirrored / hue-shifted the same way.
    pub views: Vec<Appearance>,
}

impl WorldPerson {
    /// The view that shows `facing`: one that faces that way, else a side
    /// view mirrored, else the main appearance.
    pub fn view_for(&self, facing: Option<Facing>) -> &Appearance {
        let Some(facing) = facing else {
            return &self.appearance;
        };
        std::iter::once(&self.appearance)
            .chain(&self.views)
            .find(|a| a.facing == facing)
            .unwrap_or(&self.appearance)
    }
}

/// `spec` and its other views, loaded and varied as `person` says; a side
/// view also gives its mirror image (the other side).
fn load_views(
    scenario: &Scenario,
    person: &PersonSpec,
    spec: &AppearanceSpec,
    dirs: &[PathBuf],
    mode: PeopleMode,
) -> Result<(Appearance, Vec<Appearance>), SceneError> {
    let load = |spec: &AppearanceSpec| -> Result<Appearance, SceneError> {
        Ok(Appearance::load(spec, dirs, mode)?.variant(person.mirror, person.hue_shift_deg)?)
    };
    let main = load(spec)?;
    let mut views = Vec::new();
    for name in &spec.views {
        let view_spec = scenario
            .appearance(name)
            .ok_or_else(|| SceneError::UnknownAppearance {
                person: person.name.clone(),
                appearance: name.clone(),
            })?;
        views.push(load(&view_spec)?);
    }
    let sides: Vec<Appearance> = std::iter::once(&main)
        .chain(&views)
        .filter(|a| matches!(a.facing, Facing::Left | Facing::Right))
        .map(|a| a.variant(true, 0.0))
        .collect::<Result<_, _>>()?;
    views.extend(sides);
    Ok((main, views))
}

/// A scenario ready to render.
#[derive(Debug, Clone)]
pub struct World {
    scenario: Scenario,
    /// The configured rig (what the perception server computes with).
    rig: PinholeRig,
    /// The rig the images are drawn with (the configured one plus the
    /// cameras' rig error).
    render_rig: PinholeRig,
    /// The run's imperfect cameras (`None`: ideal ones).
    cameras: Option<CameraPair>,
    people: Vec<WorldPerson>,
    backdrop: Backdrop,
}

/// Where a person is at one time, in the world and as the robot sees them.
#[derive(Debug, Clone, PartialEq)]
pub struct PersonState {
    /// Index in the scenario's person list.
    pub index: usize,
    /// Floor position, world frame, metres.
    pub world_m: (f64, f64),
    /// Walking (not standing).
    pub walking: bool,
    /// Geometry relative to the robot and in the images.
    pub truth: PersonTruth,
}

impl World {
    /// Loads the scenario's appearances and backdrop from `dirs`, people as
    /// [`PEOPLE_MODE_ENV`] says (cut-outs by default), cameras as
    /// [`CAMERAS_ENV`] says (the scenario's by default).
    pub fn load(mut scenario: Scenario, dirs: &[PathBuf]) -> Result<Self, SceneError> {
        scenario.cameras = cameras_from_env(&scenario.cameras)?;
        Self::load_with(scenario, dirs, people_mode_from_env()?)
    }

    /// Loads the scenario's appearances and backdrop from `dirs`, people
    /// drawn as `mode` says.
    pub fn load_with(
        scenario: Scenario,
        dirs: &[PathBuf],
        mode: PeopleMode,
    ) -> Result<Self, SceneError> {
        let rig = scenario.rig.pinhole();
        let mut people = Vec::with_capacity(scenario.people.len());
        for spec in &scenario.people {
            let appearance_spec = scenario.appearance(&spec.appearance).ok_or_else(|| {
                SceneError::UnknownAppearance {
                    person: spec.name.clone(),
                    appearance: spec.appearance.clone(),
                }
            })?;
            let (appearance, views) = load_views(&scenario, spec, &appearance_spec, dirs, mode)?;
            people.push(WorldPerson {
                spec: spec.clone(),
                appearance,
                views,
            });
        }
        let background = &scenario.background;
        let backdrop = Backdrop::load(
            background.image.as_deref(),
            background.floor.then_some(background.floor_tile_m),
            &rig,
            dirs,
        )?;
        let cameras = CameraPair::draw(&scenario.cameras, scenario.seed);
        let render_rig = scenario.cameras.true_rig(&rig);
        Ok(Self {
            scenario,
            rig,
            render_rig,
            cameras,
            people,
            backdrop,
        })
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The configured rig (the scenario's `[rig]`: what the perception
    /// server is told).
    pub fn rig(&self) -> &PinholeRig {
        &self.rig
    }

    /// The rig the images are drawn with: the configured one off by the
    /// cameras' rig error (the same with perfect cameras).
    pub fn render_rig(&self) -> &PinholeRig {
        &self.render_rig
    }

    /// The people.
    pub fn people(&self) -> &[WorldPerson] {
        &self.people
    }

    /// Index of the target in [`Self::people`].
    pub fn target_index(&self) -> Option<usize> {
        self.people
            .iter()
            .position(|p| p.spec.role == PersonRole::Target)
    }

    fn placed_at(&self, pose: &RobotPose, t_s: f64) -> Vec<PlacedPerson<'_>> {
        self.people
            .iter()
            .map(|p| {
                let (x, y) = p.spec.position_at(t_s);
                let (forward_m, left_m) = pose.to_robot_frame(x, y);
                PlacedPerson::new(p.view_for(facing_at(p, pose, t_s)), forward_m, left_m)
            })
            .collect()
    }

    /// The people at `t_s`, each with their motion relative to the robot
    /// over the exposure (the robot driving straight at `speed_mps`; its
    /// turn smears the whole frame instead) when the cameras blur.
    fn placed_moving(&self, pose: &RobotPose, speed_mps: f64, t_s: f64) -> Vec<PlacedPerson<'_>> {
        let placed = self.placed_at(pose, t_s);
        let exposure_s = match &self.cameras {
            Some(c) if c.settings().exposure_s > 0.0 => c.settings().exposure_s,
            _ => return placed,
        };
        let speed = if speed_mps.is_finite() {
            speed_mps
        } else {
            0.0
        };
        let (sin, cos) = pose.heading_rad.sin_cos();
        let at = |s: f64| RobotPose {
            x_m: pose.x_m + s * exposure_s * speed * cos,
            y_m: pose.y_m + s * exposure_s * speed * sin,
            heading_rad: pose.heading_rad,
        };
        let (start, end) = (at(-0.5), at(0.5));
        placed
            .into_iter()
            .zip(&self.people)
            .map(|(placed, p)| {
                let (x0, y0) = p.spec.position_at(t_s - exposure_s / 2.0);
                let (x1, y1) = p.spec.position_at(t_s + exposure_s / 2.0);
                let (f0, l0) = start.to_robot_frame(x0, y0);
                let (f1, l1) = end.to_robot_frame(x1, y1);
                placed.moving((f1 - f0, l1 - l0))
            })
            .collect()
    }

    fn view(
        &self,
        pose: RobotPose,
        t_s: f64,
        frame_index: u64,
        turn_rad_per_s: f64,
    ) -> SceneView<'_> {
        let camera = &self.scenario.camera;
        SceneView {
            rig: self.render_rig,
            camera_height_m: camera.height_m,
            backdrop: &self.backdrop,
            pose,
            lighting: self.scenario.lighting_at(t_s),
            noise_sigma: camera.noise_sigma,
            noise_seed: self
                .scenario
                .seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(frame_index),
            cameras: self
                .cameras
                .as_ref()
                .map(|c| c.frame(t_s, frame_index, turn_rad_per_s, self.render_rig.focal_px)),
        }
    }

    /// The pair the cameras capture at `t_s` from `pose` (the left image at
    /// `t_s`, the right one `camera.right_skew_s` later), with the truth,
    /// the robot standing still. `frame_index` picks the noise, so a frame
    /// renders the same every time.
    pub fn render(
        &self,
        pose: RobotPose,
        t_s: f64,
        frame_index: u64,
    ) -> Result<RenderedPair, SceneError> {
        self.render_moving(pose, 0.0, 0.0, t_s, frame_index)
    }

    /// [`Self::render`] from a robot driving at `speed_mps` and turning at
    /// `turn_rad_per_s` (positive left): imperfect cameras smear what moves
    /// over their exposure.
    pub fn render_moving(
        &self,
        pose: RobotPose,
        speed_mps: f64,
        turn_rad_per_s: f64,
        t_s: f64,
        frame_index: u64,
    ) -> Result<RenderedPair, SceneError> {
        let view = self.view(pose, t_s, frame_index, turn_rad_per_s);
        let left = self.placed_moving(&pose, speed_mps, t_s);
        let skew_s = self.scenario.camera.right_skew_s;
        let right = if skew_s == 0.0 {
            left.clone()
        } else {
            self.placed_moving(&pose, speed_mps, t_s + skew_s)
        };
        Ok(composite_pair_skewed(&view, &left, &right)?)
    }

    /// Where everyone is at `t_s` as seen from `pose`, without drawing
    /// (visibility accounts for the frame edges and occlusion).
    pub fn states_at(&self, pose: RobotPose, t_s: f64) -> Vec<PersonState> {
        let placed = self.placed_at(&pose, t_s);
        let truth =
            sf_test_kit::render::truth_of(&self.render_rig, self.scenario.camera.height_m, &placed);
        self.people
            .iter()
            .zip(truth)
            .enumerate()
            .map(|(index, (p, truth))| PersonState {
                index,
                world_m: p.spec.position_at(t_s),
                walking: p.spec.is_walking_at(t_s),
                truth,
            })
            .collect()
    }
}

/// Which way `person` faces the robot at `t_s`: their walking direction
/// over the next 0.2 s in the robot's frame (`None` while standing).
fn facing_at(person: &WorldPerson, pose: &RobotPose, t_s: f64) -> Option<Facing> {
    const AHEAD_S: f64 = 0.2;
    let (x0, y0) = person.spec.position_at(t_s);
    let (x1, y1) = person.spec.position_at(t_s + AHEAD_S);
    let (dx, dy) = (x1 - x0, y1 - y0);
    if dx.hypot(dy) < 0.01 * AHEAD_S {
        return None;
    }
    let (sin, cos) = pose.heading_rad.sin_cos();
    // The walk in the robot's frame: rotate by minus the heading.
    Facing::of_walk(cos * dx + sin * dy, -sin * dx + cos * dy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_test_kit::appearance::default_asset_dirs;

    fn scenario_world(perfect: bool) -> Option<World> {
        let root = sf_shared::test_support::workspace_root();
        let mut scenario =
            Scenario::load(&root.join("deploy/scenarios/group.toml")).expect("group parses");
        scenario.cameras.perfect = perfect;
        match World::load_with(scenario, &default_asset_dirs(&root), PeopleMode::Cutout) {
            Ok(world) => Some(world),
            // The project's skip: loud for a developer, a failure in CI.
            Err(err) => {
                let missing = [err.to_string()];
                sf_shared::test_support::require_inputs(
                    "world",
                    &missing,
                    sf_shared::test_support::SETUP,
                );
                None
            }
        }
    }

    /// Render cost per frame of the `group` scenario (four people), ideal
    /// against imperfect cameras with the robot driving and turning,
    /// interleaved so that both see the same load:
    /// `cargo test -p sf-sim --release --lib render_cost -- --ignored --nocapture`.
    #[test]
    #[ignore = "a timing, not a check"]
    fn render_cost_per_frame() {
        let (Some(ideal), Some(real)) = (scenario_world(true), scenario_world(false)) else {
            return;
        };
        let pose = RobotPose::default();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for frame in 0..60u64 {
            let t_s = 4.0 + frame as f64 * 0.2;
            let started = sf_shared::monotonic_now();
            ideal
                .render_moving(pose, 0.5, 0.5, t_s, frame)
                .expect("render");
            a.push(started.elapsed().as_secs_f64() * 1e3);
            let started = sf_shared::monotonic_now();
            real.render_moving(pose, 0.5, 0.5, t_s, frame)
                .expect("render");
            b.push(started.elapsed().as_secs_f64() * 1e3);
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        eprintln!(
            "render per pair: ideal {:.1} ms, imperfect (turning 0.5 rad/s, 0.5 m/s) {:.1} ms (medians of 60)",
            median(&mut a),
            median(&mut b)
        );
    }

    #[test]
    fn perfect_cameras_render_what_the_ideal_compositor_draws() {
        let Some(world) = scenario_world(true) else {
            return;
        };
        assert_eq!(world.render_rig(), world.rig());
        let pose = RobotPose {
            x_m: 0.3,
            y_m: 0.1,
            heading_rad: 0.2,
        };
        let moving = world.render_moving(pose, 0.5, 0.7, 5.0, 3).expect("render");
        // The ideal compositor as the world called it before imperfect
        // cameras: no motion, the configured rig, one noise for both eyes.
        let mut view = world.view(pose, 5.0, 3, 0.0);
        view.cameras = None;
        let placed = world.placed_at(&pose, 5.0);
        let ideal = composite_pair_skewed(&view, &placed, &placed).expect("render");
        for (a, b) in [(&moving.left, &ideal.left), (&moving.right, &ideal.right)] {
            let mut diff = opencv::core::Mat::default();
            opencv::core::absdiff(a, b, &mut diff).expect("absdiff");
            let sum = opencv::core::sum_elems(&diff).expect("sum");
            assert_eq!(sum.0.iter().sum::<f64>(), 0.0);
        }
    }

    #[test]
    fn imperfect_cameras_repeat_bit_for_bit_and_blur_a_turn() {
        let Some(world) = scenario_world(false) else {
            return;
        };
        assert_ne!(world.render_rig(), world.rig());
        let pose = RobotPose::default();
        let a = world.render_moving(pose, 0.5, 0.7, 5.0, 3).expect("render");
        let b = world.render_moving(pose, 0.5, 0.7, 5.0, 3).expect("render");
        let still = world.render_moving(pose, 0.0, 0.0, 5.0, 3).expect("render");
        let differs = |x: &opencv::core::Mat, y: &opencv::core::Mat| {
            let mut diff = opencv::core::Mat::default();
            opencv::core::absdiff(x, y, &mut diff).expect("absdiff");
            opencv::core::sum_elems(&diff)
                .expect("sum")
                .0
                .iter()
                .sum::<f64>()
        };
        assert_eq!(differs(&a.left, &b.left), 0.0);
        assert_eq!(differs(&a.right, &b.right), 0.0);
        assert!(differs(&a.left, &still.left) > 0.0, "the turn smears");
    }
}
