//! A loaded scenario: appearances cut, backdrop prepared, ready to render
//! the pair the robot sees from any pose at any time.

use std::path::PathBuf;

use sf_shared::geometry::PinholeRig;

use sf_test_kit::appearance::{Appearance, AppearanceSpec, Facing, PeopleMode};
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
    rig: PinholeRig,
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
    /// [`PEOPLE_MODE_ENV`] says (cut-outs by default).
    pub fn load(scenario: Scenario, dirs: &[PathBuf]) -> Result<Self, SceneError> {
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
        Ok(Self {
            scenario,
            rig,
            people,
            backdrop,
        })
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The rig the cameras are.
    pub fn rig(&self) -> &PinholeRig {
        &self.rig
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

    fn view(&self, pose: RobotPose, t_s: f64, frame_index: u64) -> SceneView<'_> {
        let camera = &self.scenario.camera;
        SceneView {
            rig: self.rig,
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
        }
    }

    /// The pair the cameras capture at `t_s` from `pose` (the left image at
    /// `t_s`, the right one `camera.right_skew_s` later), with the truth.
    /// `frame_index` picks the noise, so a frame renders the same every time.
    pub fn render(
        &self,
        pose: RobotPose,
        t_s: f64,
        frame_index: u64,
    ) -> Result<RenderedPair, SceneError> {
        let view = self.view(pose, t_s, frame_index);
        let left = self.placed_at(&pose, t_s);
        let skew_s = self.scenario.camera.right_skew_s;
        let right = if skew_s == 0.0 {
            left.clone()
        } else {
            self.placed_at(&pose, t_s + skew_s)
        };
        Ok(composite_pair_skewed(&view, &left, &right)?)
    }

    /// Where everyone is at `t_s` as seen from `pose`, without drawing
    /// (visibility accounts for the frame edges and occlusion).
    pub fn states_at(&self, pose: RobotPose, t_s: f64) -> Vec<PersonState> {
        let placed = self.placed_at(&pose, t_s);
        let truth =
            sf_test_kit::render::truth_of(&self.rig, self.scenario.camera.height_m, &placed);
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
