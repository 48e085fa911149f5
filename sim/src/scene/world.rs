//! A loaded scenario: appearances cut, backdrop prepared, ready to render
//! the pair the robot sees from any pose at any time.

use std::path::PathBuf;

use sf_shared::geometry::PinholeRig;

use super::appearance::Appearance;
use super::geometry::RobotPose;
use super::render::{
    composite_pair_skewed, Backdrop, PersonTruth, PlacedPerson, RenderedPair, SceneView,
};
use super::scenario::{PersonRole, PersonSpec, Scenario};
use super::SceneError;

/// One person of the world, with their pixels.
#[derive(Debug, Clone)]
pub struct WorldPerson {
    /// Their entry in the scenario.
    pub spec: PersonSpec,
    /// Their appearance, mirrored / hue-shifted as the scenario says.
    pub appearance: Appearance,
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
    /// Loads the scenario's appearances and backdrop from `dirs`.
    pub fn load(scenario: Scenario, dirs: &[PathBuf]) -> Result<Self, SceneError> {
        let rig = scenario.rig.pinhole();
        let mut people = Vec::with_capacity(scenario.people.len());
        for spec in &scenario.people {
            let appearance_spec = scenario.appearance(&spec.appearance).ok_or_else(|| {
                SceneError::UnknownAppearance {
                    person: spec.name.clone(),
                    appearance: spec.appearance.clone(),
                }
            })?;
            let appearance = Appearance::load(&appearance_spec, dirs)?
                .variant(spec.mirror, spec.hue_shift_deg)?;
            people.push(WorldPerson {
                spec: spec.clone(),
                appearance,
            });
        }
        let backdrop = Backdrop::load(&scenario.background, &rig, dirs)?;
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
                PlacedPerson::new(&p.appearance, forward_m, left_m)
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
        composite_pair_skewed(&view, &left, &right)
    }

    /// Where everyone is at `t_s` as seen from `pose`, without drawing
    /// (visibility accounts for the frame edges and occlusion).
    pub fn states_at(&self, pose: RobotPose, t_s: f64) -> Vec<PersonState> {
        let placed = self.placed_at(&pose, t_s);
        let truth = super::render::truth_of(&self.rig, self.scenario.camera.height_m, &placed);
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
