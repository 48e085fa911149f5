//! Tracking the target in the robot frame.
//!
//! Fusion gives one noisy position per frame, or none when the target is
//! occluded, and sometimes two look-alikes. The tracker is a constant-velocity
//! Kalman filter on the target's floor position (robot frame: origin at the
//! rig's midpoint, x forward, y left, metres) with white-acceleration process
//! noise. Each frame:
//!
//! * a measurement is accepted only inside the Mahalanobis gate of the
//!   prediction, so a person crossing in front (the paper's Fig. 10) at
//!   another range is not taken for the target even when their clothes match;
//! * when identity is `ambiguous` the candidate nearest the prediction wins
//!   (position decides what colour cannot);
//! * with no accepted measurement the track coasts on its prediction, and is
//!   declared lost after `lost_after_s` without one;
//! * a new or lost track is confirmed only after `reacquire_frames`
//!   consecutive measurements that agree with each other (a tentative
//!   filter gates them), so one false identification never starts a track.
//!
//! The module is pure: observations and capture times in, an estimate out.

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, ConfigError, Validate};
use sf_shared::wire::{RangeMethod, TrackState};

/// The `[track]` section of the perception server's config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackConfig {
    /// Standard deviation of the target's acceleration (process noise), m/s^2.
    pub accel_sigma_m_per_s2: f64,
    /// Mahalanobis gate, squared distance (chi-square, 2 degrees of freedom:
    /// 9.21 keeps 99 % of true measurements).
    pub gate_chi2: f64,
    /// Without an accepted measurement for this long the target is lost, s.
    pub lost_after_s: f64,
    /// Consecutive consistent measurements that (re-)acquire the target.
    pub reacquire_frames: u32,
    /// Initial speed uncertainty of a new track, m/s.
    pub initial_speed_sigma_m_per_s: f64,
    /// Smallest position standard deviation of one measurement, metres:
    /// keypoint disparities of one body are not independent, so the fused
    /// sigma can be optimistic.
    pub min_measurement_sigma_m: f64,
    /// Run the Kalman filter above (the default). Off (the paper's method,
    /// `[server] method = "paper"`): each frame's most similar candidate is
    /// published as measured, `Tracking`, with no gate, no prediction and
    /// no coasting; a frame without one is `Lost` once a target was seen
    /// (`Searching` before).
    pub filter: bool,
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            accel_sigma_m_per_s2: 1.0,
            gate_chi2: 9.21,
            lost_after_s: 2.0,
            reacquire_frames: 3,
            initial_speed_sigma_m_per_s: 1.5,
            min_measurement_sigma_m: 0.03,
            filter: true,
        }
    }
}

impl Validate for TrackConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(
            prefix,
            "accel_sigma_m_per_s2",
            self.accel_sigma_m_per_s2,
            0.01,
            50.0,
        )?;
        check_range(prefix, "gate_chi2", self.gate_chi2, 0.5, 1000.0)?;
        check_range(prefix, "lost_after_s", self.lost_after_s, 0.05, 60.0)?;
        check_range(prefix, "reacquire_frames", self.reacquire_frames, 1, 100)?;
        check_range(
            prefix,
            "initial_speed_sigma_m_per_s",
            self.initial_speed_sigma_m_per_s,
            0.01,
            20.0,
        )?;
        check_range(
            prefix,
            "min_measurement_sigma_m",
            self.min_measurement_sigma_m,
            0.0,
            5.0,
        )
    }
}

/// One candidate position of the target in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Observation {
    /// Range along the optical axis, metres.
    pub range_m: f64,
    /// Bearing, radians, positive left.
    pub bearing_rad: f64,
    /// One standard deviation of the range.
    pub sigma_range_m: f64,
    /// One standard deviation of the bearing.
    pub sigma_bearing_rad: f64,
    /// Similarity to the template (both views agreeing).
    pub similarity: f64,
    /// How the range was measured.
    pub method: RangeMethod,
}

impl Observation {
    /// Position in the robot frame, metres.
    fn position(&self) -> Vector2<f64> {
        Vector2::new(self.range_m, self.range_m * self.bearing_rad.tan())
    }

    /// Covariance of [`Self::position`], from range and bearing sigmas.
    fn covariance(&self, floor_m: f64) -> Matrix2<f64> {
        let (z, b) = (self.range_m, self.bearing_rad);
        let cos = b.cos();
        let jacobian = Matrix2::new(1.0, 0.0, b.tan(), z / (cos * cos));
        let polar = Matrix2::new(
            self.sigma_range_m.powi(2),
            0.0,
            0.0,
            self.sigma_bearing_rad.powi(2),
        );
        jacobian * polar * jacobian.transpose() + Matrix2::identity() * floor_m.powi(2)
    }
}

/// What fusion found in one frame.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FrameObservations {
    /// Candidate positions, most similar first.
    pub candidates: Vec<Observation>,
    /// Identity alone cannot choose between the first two.
    pub ambiguous: bool,
}

/// The tracker's answer for one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackEstimate {
    /// Tracking, coasting, lost or searching.
    pub state: TrackState,
    /// Range along the optical axis, metres (0 when there is no track).
    pub range_m: f64,
    /// Bearing, radians, positive left (0 when there is no track).
    pub bearing_rad: f64,
    /// One standard deviation of `range_m` (infinite when there is no track).
    pub sigma_range_m: f64,
    /// One standard deviation of `bearing_rad` (infinite when there is no track).
    pub sigma_bearing_rad: f64,
    /// Similarity of the measurement used (the last one while coasting).
    pub similarity: f64,
    /// The frame's identities were ambiguous.
    pub ambiguous: bool,
    /// How `range_m` was obtained in this frame.
    pub method: RangeMethod,
    /// Index of the candidate taken as the target, if one was.
    pub chosen: Option<usize>,
    /// Forward and left speed of the target, m/s (0 when there is no track).
    pub velocity_m_per_s: (f64, f64),
}

/// Constant-velocity Kalman filter on `[x, y, vx, vy]`.
#[derive(Debug, Clone, PartialEq)]
struct Filter {
    state: Vector4<f64>,
    covariance: Matrix4<f64>,
    time_ns: u64,
}

fn observation_matrix() -> Matrix2x4<f64> {
    Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
}

impl Filter {
    fn new(observation: &Observation, time_ns: u64, config: &TrackConfig) -> Self {
        let position = observation.position();
        let r = observation.covariance(config.min_measurement_sigma_m);
        let speed_var = config.initial_speed_sigma_m_per_s.powi(2);
        let mut covariance = Matrix4::zeros();
        covariance.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
        covariance[(2, 2)] = speed_var;
        covariance[(3, 3)] = speed_var;
        Self {
            state: Vector4::new(position.x, position.y, 0.0, 0.0),
            covariance,
            time_ns,
        }
    }

    /// The filter moved to `time_ns` (never backwards: an older frame is
    /// treated as simultaneous).
    fn predicted(&self, time_ns: u64, config: &TrackConfig) -> Self {
        let dt = time_ns.saturating_sub(self.time_ns) as f64 * 1e-9;
        if dt <= 0.0 {
            return self.clone();
        }
        let mut transition = Matrix4::identity();
        transition[(0, 2)] = dt;
        transition[(1, 3)] = dt;
        let q = config.accel_sigma_m_per_s2.powi(2);
        let (dt2, dt3) = (dt * dt / 2.0, dt * dt * dt / 3.0);
        let mut noise = Matrix4::zeros();
        for axis in 0..2 {
            noise[(axis, axis)] = q * dt3;
            noise[(axis, axis + 2)] = q * dt2;
            noise[(axis + 2, axis)] = q * dt2;
            noise[(axis + 2, axis + 2)] = q * dt;
        }
        Self {
            state: transition * self.state,
            covariance: transition * self.covariance * transition.transpose() + noise,
            time_ns: time_ns.max(self.time_ns),
        }
    }

    /// Squared Mahalanobis distance of an observation, and the pieces of the
    /// update; `None` if the innovation covariance is singular.
    fn innovation(
        &self,
        observation: &Observation,
        config: &TrackConfig,
    ) -> Option<(f64, Vector2<f64>, Matrix2<f64>)> {
        let h = observation_matrix();
        let residual = observation.position() - h * self.state;
        let s = h * self.covariance * h.transpose()
            + observation.covariance(config.min_measurement_sigma_m);
        let s_inv = s.try_inverse()?;
        let d2 = (residual.transpose() * s_inv * residual)[(0, 0)];
        d2.is_finite().then_some((d2, residual, s_inv))
    }

    fn update(&mut self, residual: Vector2<f64>, s_inv: Matrix2<f64>) {
        let h = observation_matrix();
        let gain = self.covariance * h.transpose() * s_inv;
        self.state += gain * residual;
        // Joseph-free form is fine here: the gain is optimal and P stays
        // symmetric after the explicit symmetrisation.
        let updated = (Matrix4::identity() - gain * h) * self.covariance;
        self.covariance = (updated + updated.transpose()) / 2.0;
    }

    fn estimate(&self) -> (f64, f64, f64, f64) {
        let (x, y) = (self.state.x, self.state.y);
        let r2 = (x * x + y * y).max(1e-12);
        let bearing = y.atan2(x);
        let sigma_range = self.covariance[(0, 0)].max(0.0).sqrt();
        // d(atan2(y, x)) = (-y dx + x dy) / r^2
        let j = nalgebra::RowVector2::new(-y / r2, x / r2);
        let p = self.covariance.fixed_view::<2, 2>(0, 0);
        let sigma_bearing = (j * p * j.transpose())[(0, 0)].max(0.0).sqrt();
        (x, bearing, sigma_range, sigma_bearing)
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Never acquired (or the template changed), or lost; a tentative track
    /// collects consistent measurements.
    Acquiring {
        lost: bool,
        tentative: Option<(Filter, u32)>,
    },
    /// A confirmed track.
    Confirmed {
        filter: Filter,
        last_update_ns: u64,
        similarity: f64,
    },
}

/// Tracks one robot's target.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracker {
    config: TrackConfig,
    phase: Phase,
}

impl Tracker {
    /// A tracker searching for its first acquisition.
    pub fn new(config: TrackConfig) -> Self {
        Self {
            config,
            phase: Phase::Acquiring {
                lost: false,
                tentative: None,
            },
        }
    }

    /// Forgets the track (a new template: a new target).
    pub fn reset(&mut self) {
        self.phase = Phase::Acquiring {
            lost: false,
            tentative: None,
        };
    }

    /// The state the last update left.
    pub fn state(&self) -> TrackState {
        match &self.phase {
            Phase::Acquiring { lost: true, .. } => TrackState::Lost,
            Phase::Acquiring { lost: false, .. } => TrackState::Searching,
            Phase::Confirmed { .. } => TrackState::Tracking,
        }
    }

    /// Picks the candidate the filter accepts: the most similar one inside
    /// the gate, or, when identity is ambiguous, the nearest inside the gate.
    fn select(
        &self,
        filter: &Filter,
        observations: &FrameObservations,
    ) -> Option<(usize, Vector2<f64>, Matrix2<f64>)> {
        let mut gated: Vec<(usize, f64, Vector2<f64>, Matrix2<f64>)> = observations
            .candidates
            .iter()
            .enumerate()
            .filter_map(|(i, o)| {
                let (d2, residual, s_inv) = filter.innovation(o, &self.config)?;
                (d2 <= self.config.gate_chi2).then_some((i, d2, residual, s_inv))
            })
            .collect();
        if observations.ambiguous {
            gated.sort_by(|a, b| a.1.total_cmp(&b.1));
        }
        gated
            .into_iter()
            .next()
            .map(|(i, _, residual, s_inv)| (i, residual, s_inv))
    }

    /// Advances the tracker to a frame captured at `capture_ns` with what
    /// fusion found in it.
    pub fn update(&mut self, capture_ns: u64, observations: &FrameObservations) -> TrackEstimate {
        if !self.config.filter {
            return self.raw_update(observations);
        }
        let config = self.config.clone();
        let phase = std::mem::replace(
            &mut self.phase,
            Phase::Acquiring {
                lost: false,
                tentative: None,
            },
        );
        let (phase, estimate) = match phase {
            Phase::Confirmed {
                filter,
                last_update_ns,
                similarity,
            } => {
                let mut predicted = filter.predicted(capture_ns, &config);
                match self.select(&predicted, observations) {
                    Some((i, residual, s_inv)) => {
                        predicted.update(residual, s_inv);
                        let observation = observations.candidates[i];
                        let estimate = track_estimate(
                            &predicted,
                            TrackState::Tracking,
                            observation.similarity,
                            observations.ambiguous,
                            observation.method,
                            Some(i),
                        );
                        (
                            Phase::Confirmed {
                                filter: predicted,
                                last_update_ns: capture_ns,
                                similarity: observation.similarity,
                            },
                            estimate,
                        )
                    }
                    None => {
                        let unseen_s = capture_ns.saturating_sub(last_update_ns) as f64 * 1e-9;
                        if unseen_s > config.lost_after_s {
                            // A confirmed track is never restarted from this
                            // frame's candidates: they failed the gate.
                            (
                                Phase::Acquiring {
                                    lost: true,
                                    tentative: None,
                                },
                                no_track(TrackState::Lost, observations.ambiguous),
                            )
                        } else {
                            let estimate = track_estimate(
                                &predicted,
                                TrackState::Coasting,
                                similarity,
                                observations.ambiguous,
                                RangeMethod::Predicted,
                                None,
                            );
                            (
                                Phase::Confirmed {
                                    filter: predicted,
                                    last_update_ns,
                                    similarity,
                                },
                                estimate,
                            )
                        }
                    }
                }
            }
            Phase::Acquiring { lost, tentative } => {
                self.acquire(lost, tentative, capture_ns, observations, &config)
            }
        };
        self.phase = phase;
        estimate
    }

    /// Without the filter: the most similar candidate as measured.
    fn raw_update(&mut self, observations: &FrameObservations) -> TrackEstimate {
        let seen_before = matches!(self.phase, Phase::Acquiring { lost: true, .. });
        let Some(observation) = observations.candidates.first() else {
            let state = if seen_before {
                TrackState::Lost
            } else {
                TrackState::Searching
            };
            return no_track(state, observations.ambiguous);
        };
        // `lost: true` remembers that a target was seen.
        self.phase = Phase::Acquiring {
            lost: true,
            tentative: None,
        };
        TrackEstimate {
            state: TrackState::Tracking,
            range_m: observation.range_m,
            bearing_rad: observation.bearing_rad,
            sigma_range_m: observation.sigma_range_m,
            sigma_bearing_rad: observation.sigma_bearing_rad,
            similarity: observation.similarity,
            ambiguous: observations.ambiguous,
            method: observation.method,
            chosen: Some(0),
            velocity_m_per_s: (0.0, 0.0),
        }
    }

    fn acquire(
        &self,
        lost: bool,
        tentative: Option<(Filter, u32)>,
        capture_ns: u64,
        observations: &FrameObservations,
        config: &TrackConfig,
    ) -> (Phase, TrackEstimate) {
        let waiting = if lost {
            TrackState::Lost
        } else {
            TrackState::Searching
        };
        let continued = tentative.and_then(|(filter, hits)| {
            let mut predicted = filter.predicted(capture_ns, config);
            self.select(&predicted, observations)
                .map(|(i, residual, s_inv)| {
                    predicted.update(residual, s_inv);
                    (predicted, hits + 1, i)
                })
        });
        // A tentative track that misses starts over from this frame's most
        // similar candidate; identity alone cannot start one between
        // look-alikes.
        let next = continued.or_else(|| {
            if observations.ambiguous {
                return None;
            }
            observations
                .candidates
                .first()
                .map(|o| (Filter::new(o, capture_ns, config), 1, 0))
        });
        match next {
            Some((filter, hits, i)) if hits >= config.reacquire_frames => {
                let observation = observations.candidates[i];
                let estimate = track_estimate(
                    &filter,
                    TrackState::Tracking,
                    observation.similarity,
                    observations.ambiguous,
                    observation.method,
                    Some(i),
                );
                (
                    Phase::Confirmed {
                        filter,
                        last_update_ns: capture_ns,
                        similarity: observation.similarity,
                    },
                    estimate,
                )
            }
            Some((filter, hits, _)) => (
                Phase::Acquiring {
                    lost,
                    tentative: Some((filter, hits)),
                },
                no_track(waiting, observations.ambiguous),
            ),
            None => (
                Phase::Acquiring {
                    lost,
                    tentative: None,
                },
                no_track(waiting, observations.ambiguous),
            ),
        }
    }
}

fn track_estimate(
    filter: &Filter,
    state: TrackState,
    similarity: f64,
    ambiguous: bool,
    method: RangeMethod,
    chosen: Option<usize>,
) -> TrackEstimate {
    let (range_m, bearing_rad, sigma_range_m, sigma_bearing_rad) = filter.estimate();
    TrackEstimate {
        state,
        range_m,
        bearing_rad,
        sigma_range_m,
        sigma_bearing_rad,
        similarity,
        ambiguous,
        method,
        chosen,
        velocity_m_per_s: (filter.state[2], filter.state[3]),
    }
}

/// The estimate published when there is no track.
pub fn no_track(state: TrackState, ambiguous: bool) -> TrackEstimate {
    TrackEstimate {
        state,
        range_m: 0.0,
        bearing_rad: 0.0,
        sigma_range_m: f64::INFINITY,
        sigma_bearing_rad: f64::INFINITY,
        similarity: 0.0,
        ambiguous,
        method: RangeMethod::Predicted,
        chosen: None,
        velocity_m_per_s: (0.0, 0.0),
    }
}

#[cfg(test)]
mod tests;
