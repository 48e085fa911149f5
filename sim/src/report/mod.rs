//! The run report: what a simulated follow run achieved, from its log.
//!
//! [`RunLog`] is what a run records (per frame: the truth of every person
//! and the robot's true pose; per estimate: what the perception server said;
//! per command: what the controller sent). [`Report::from_log`] computes the
//! numbers of `report.json`; [`plot`] draws `range.png` (distance against
//! time with the undetected spans shaded, the paper's Fig. 11, plus the
//! commanded speed) and `trajectory.png` (a top view). All of it is pure
//! except the final image encoding.

pub mod build;
pub mod motion;
pub mod plot;

use serde::{Deserialize, Serialize};

/// The follow distance the controller aims for, metres (the paper's 2 m).
pub const DEFAULT_GOAL_M: f64 = 2.0;

pub use crate::scene::truth::{FrameRecord, PersonFrame};

/// What the perception server said about one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstimateRecord {
    /// The frame it answers.
    pub sequence: u64,
    /// It measured the target in this frame (not a prediction or a loss).
    pub measured: bool,
    /// Range along the optical axes, metres.
    pub range_m: f64,
    /// Bearing, radians, positive left.
    pub bearing_rad: f64,
    /// The server flagged it as ambiguous.
    pub ambiguous: bool,
    /// Capture to the resulting motor command, milliseconds (when known).
    pub latency_ms: Option<f64>,
}

/// One motion command the controller sent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CommandRecord {
    /// Scenario time, seconds.
    pub t_s: f64,
    /// Forward speed, m/s.
    pub speed_mps: f64,
    /// Turn rate, rad/s, positive left.
    pub turn_rad_per_s: f64,
}

/// Who is who in the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PersonInfo {
    /// Name from the scenario.
    pub name: String,
    /// `target`, `bystander`, `crossing` or `lookalike`.
    pub role: String,
}

/// Everything a run records.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunLog {
    /// Scenario name.
    pub scenario: String,
    /// Follow distance goal, metres.
    pub goal_m: f64,
    /// Time between frames, seconds.
    pub frame_period_s: f64,
    /// The people, indexed by [`PersonFrame::person`].
    pub people: Vec<PersonInfo>,
    /// One per captured frame, in order.
    pub frames: Vec<FrameRecord>,
    /// One per received estimate.
    pub estimates: Vec<EstimateRecord>,
    /// Commands, in order.
    pub commands: Vec<CommandRecord>,
    /// Which parts were real in this run (e.g. "perception-server run").
    pub components: Vec<String>,
}

/// Capture-to-command latency percentiles.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Latency {
    /// Median, milliseconds.
    pub p50: f64,
    /// 95th percentile, milliseconds.
    pub p95: f64,
    /// Samples.
    pub samples: usize,
}

/// The gap counts as re-closed after a restart once the true distance is
/// back within this of the goal, metres.
pub const RECLOSE_TOLERANCE_M: f64 = 0.15;

/// One stop of the target: how close the robot came before it walked on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StopScore {
    /// Scenario time of the first frame with the target standing, seconds.
    pub t_s: f64,
    /// Smallest true robot-target distance from then until it walks again
    /// (or the run ends), metres.
    pub closest_m: f64,
}

/// One start of the target from standing: how long the robot took to
/// close the gap that opened.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RestartScore {
    /// Scenario time of the first frame with the target walking, seconds.
    pub t_s: f64,
    /// Largest true distance in this walk, metres.
    pub widest_m: f64,
    /// From the start until the distance was back within
    /// [`RECLOSE_TOLERANCE_M`] of the goal after the gap opened past it
    /// (0 when it never opened), seconds; `None`: never re-closed.
    pub reclose_s: Option<f64>,
}

/// The numbers of `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Scenario name.
    pub scenario: String,
    /// Scenario time covered by the frames, seconds.
    pub duration_s: f64,
    /// Frames captured.
    pub frames: usize,
    /// Estimates received.
    pub estimates: usize,
    /// Fraction of the frames the server processed (answered) in which it
    /// measured the target.
    pub detected_fraction: f64,
    /// Fraction of the captured frames the server processed (it skips to
    /// the newest frame when it is busy).
    pub processed_fraction: f64,
    /// Scenario time of the first frame in which the target was measured
    /// (how long enrolment and the first lock took), seconds; none if never.
    #[serde(default)]
    pub acquired_at_s: Option<f64>,
    /// Of the frames processed from that one on, the fraction in which the
    /// target was measured: how well the track, once acquired, was kept
    /// (`detected_fraction` also counts the frames before the first lock).
    #[serde(default)]
    pub kept_fraction: f64,
    /// Mean true robot-target distance while the target walks, metres.
    pub follow_distance_mean_m: Option<f64>,
    /// RMS of (true distance - goal) while the target walks, metres.
    pub follow_distance_rmse_m: Option<f64>,
    /// Mean |true distance - goal| while the target walks, metres.
    pub follow_error_mean_m: Option<f64>,
    /// 95th percentile of |true distance - goal| while the target walks, metres.
    pub follow_error_p95_m: Option<f64>,
    /// Every stop of the target, with the closest approach.
    pub stops: Vec<StopScore>,
    /// The smallest closest approach over the stops, metres.
    pub closest_at_stop_m: Option<f64>,
    /// Every start of the target from standing, with the time to re-close.
    pub restarts: Vec<RestartScore>,
    /// The longest re-close time, seconds (`None` without restarts or when
    /// one never re-closed: see `restarts`).
    pub reclose_max_s: Option<f64>,
    /// Estimates received per second of scenario time.
    pub estimate_rate_hz: f64,
    /// RMS of (estimated range - true range) over measured estimates that
    /// point at the target, metres.
    pub range_error_rmse_m: Option<f64>,
    /// Smallest true robot-target distance, metres.
    pub min_distance_m: Option<f64>,
    /// Smallest true distance to anyone, metres.
    pub min_distance_any_m: Option<f64>,
    /// True robot-target distance in the last frame, metres.
    pub final_distance_m: Option<f64>,
    /// The target stands still in the last frame.
    pub final_target_stopped: bool,
    /// Times the measured estimates moved from one person to another.
    pub id_switches: usize,
    /// Time the measured estimates pointed at someone else, seconds.
    pub wrong_target_s: f64,
    /// Longest unbroken time they pointed at one look-alike, seconds.
    pub lookalike_longest_s: f64,
    /// Fraction of estimates flagged ambiguous.
    pub ambiguous_fraction: f64,
    /// Highest true robot speed, m/s.
    pub max_speed_mps: f64,
    /// The robot's true speed and turn-rate profile, with acceleration and
    /// jerk ([`motion::motion_profile`] over the frames).
    #[serde(default)]
    pub motion: motion::MotionProfile,
    /// Whether and how long the target was out of the cameras' view
    /// ([`motion::out_of_view`] over the frames' visibility).
    #[serde(default)]
    pub target_out_of_view: motion::OutOfView,
    /// Capture to command.
    pub latency_ms: Latency,
    /// Which parts were real.
    pub components: Vec<String>,
}

/// The target's stops and starts, scored on the true distance.
fn stops_and_restarts(log: &RunLog, goal_m: f64) -> (Vec<StopScore>, Vec<RestartScore>) {
    let Some(target) = log.target() else {
        return (Vec::new(), Vec::new());
    };
    // (t, walking, distance) of the target in every frame.
    let track: Vec<(f64, bool, f64)> = log
        .frames
        .iter()
        .filter_map(|f| {
            f.people
                .iter()
                .find(|p| p.person == target)
                .map(|p| (f.t_s, p.walking, p.distance_m))
        })
        .collect();
    // Bouts of one state: (first index, end index exclusive, walking).
    let mut bouts: Vec<(usize, usize, bool)> = Vec::new();
    for (i, (_, walking, _)) in track.iter().enumerate() {
        match bouts.last_mut() {
            Some((_, end, state)) if *state == *walking => *end = i + 1,
            _ => bouts.push((i, i + 1, *walking)),
        }
    }
    let mut stops = Vec::new();
    let mut restarts = Vec::new();
    for (n, &(start, end, walking)) in bouts.iter().enumerate() {
        let span = &track[start..end];
        if !walking && n > 0 {
            stops.push(StopScore {
                t_s: track[start].0,
                closest_m: span.iter().map(|p| p.2).fold(f64::INFINITY, f64::min),
            });
        }
        if walking && n > 0 {
            let opened = goal_m + RECLOSE_TOLERANCE_M;
            // The re-close may come after the walk ends (the robot catches
            // up once the person stops): look to the end of the run.
            let rest = &track[start..];
            let reclose_s = match span.iter().position(|p| p.2 > opened) {
                None => Some(0.0),
                Some(j) => rest[j..]
                    .iter()
                    .find(|p| p.2 <= opened)
                    .map(|p| p.0 - track[start].0),
            };
            restarts.push(RestartScore {
                t_s: track[start].0,
                widest_m: span.iter().map(|p| p.2).fold(0.0, f64::max),
                reclose_s,
            });
        }
    }
    (stops, restarts)
}

/// Who a measured estimate points at: the person nearest its floor point,
/// within `max(0.5 m, 25 % of range)`; `None` if nobody is that close.
pub fn attribute(estimate: &EstimateRecord, frame: &FrameRecord) -> Option<usize> {
    let forward = estimate.range_m;
    let left = estimate.range_m * estimate.bearing_rad.tan();
    let gate_m = (0.25 * estimate.range_m).max(0.5);
    frame
        .people
        .iter()
        .map(|p| (p.person, (p.range_m - forward).hypot(p.left_m - left)))
        .filter(|(_, d)| *d <= gate_m)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(person, _)| person)
}

fn rms(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    (n > 0).then(|| (sum / n as f64).sqrt())
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// The `q` quantile (0..1) of `values` by linear interpolation.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    let mut sorted: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if sorted.is_empty() {
        return None;
    }
    sorted.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    Some(sorted[lo] + (pos - lo as f64) * (sorted[hi] - sorted[lo]))
}

impl RunLog {
    /// Index of the target in [`Self::people`].
    pub fn target(&self) -> Option<usize> {
        self.people.iter().position(|p| p.role == "target")
    }

    /// The frame with this sequence number.
    pub fn frame(&self, sequence: u64) -> Option<&FrameRecord> {
        // Frames are in order and usually numbered from 0 without gaps.
        let guess = usize::try_from(sequence)
            .ok()
            .and_then(|i| self.frames.get(i));
        match guess {
            Some(f) if f.sequence == sequence => Some(f),
            _ => self.frames.iter().find(|f| f.sequence == sequence),
        }
    }

    /// Per frame: `Some(measured)` when an estimate answered it, `None`
    /// when the server never processed it.
    pub fn verdict_by_frame(&self) -> Vec<Option<bool>> {
        let mut by_frame: Vec<Option<bool>> = vec![None; self.frames.len()];
        for estimate in &self.estimates {
            if let Some(i) = self
                .frames
                .iter()
                .position(|f| f.sequence == estimate.sequence)
            {
                by_frame[i] = Some(by_frame[i].unwrap_or(false) || estimate.measured);
            }
        }
        by_frame
    }

    /// Per frame: the measured estimate for it, if any.
    pub fn measured_by_frame(&self) -> Vec<Option<&EstimateRecord>> {
        let mut by_frame: Vec<Option<&EstimateRecord>> = vec![None; self.frames.len()];
        let index_of = |seq: u64| self.frames.iter().position(|f| f.sequence == seq);
        for estimate in self.estimates.iter().filter(|e| e.measured) {
            if let Some(i) = index_of(estimate.sequence) {
                by_frame[i] = Some(estimate);
            }
        }
        by_frame
    }
}

impl Report {
    /// Computes the report of `log`.
    pub fn from_log(log: &RunLog) -> Self {
        let target = log.target();
        let goal_m = if log.goal_m > 0.0 {
            log.goal_m
        } else {
            DEFAULT_GOAL_M
        };
        let target_in =
            |f: &FrameRecord| target.and_then(|t| f.people.iter().find(|p| p.person == t).cloned());
        let walking: Vec<f64> = log
            .frames
            .iter()
            .filter_map(target_in)
            .filter(|p| p.walking)
            .map(|p| p.distance_m)
            .collect();
        let by_frame = log.measured_by_frame();
        let measured_frames = by_frame.iter().filter(|e| e.is_some()).count();
        let verdicts = log.verdict_by_frame();
        let processed_frames = verdicts.iter().flatten().count();
        let first_measured = by_frame.iter().position(Option::is_some);
        let processed_since_acquired =
            first_measured.map_or(0, |first| verdicts[first..].iter().flatten().count());

        // Who each measured estimate points at, in frame order.
        let mut attributed: Vec<Option<usize>> = Vec::new();
        let mut range_errors = Vec::new();
        for (frame, estimate) in log.frames.iter().zip(&by_frame) {
            let Some(estimate) = estimate else { continue };
            let who = attribute(estimate, frame);
            if who.is_some() && who == target {
                if let Some(p) = target_in(frame) {
                    range_errors.push(estimate.range_m - p.range_m);
                }
            }
            attributed.push(who);
        }
        let known: Vec<usize> = attributed.iter().flatten().copied().collect();
        let id_switches = known.windows(2).filter(|w| w[0] != w[1]).count();
        let period = log.frame_period_s;
        let wrong = attributed
            .iter()
            .filter(|w| matches!((w, target), (Some(a), Some(t)) if *a != t))
            .count();
        let is_lookalike = |i: usize| log.people.get(i).is_some_and(|p| p.role == "lookalike");
        let mut longest = 0usize;
        let mut run = 0usize;
        let mut last: Option<usize> = None;
        for who in attributed.iter().flatten() {
            if is_lookalike(*who) && last == Some(*who) {
                run += 1;
            } else if is_lookalike(*who) {
                run = 1;
            } else {
                run = 0;
            }
            longest = longest.max(run);
            last = Some(*who);
        }
        let latencies: Vec<f64> = log.estimates.iter().filter_map(|e| e.latency_ms).collect();
        let last_target = log.frames.last().and_then(target_in);
        let duration_s = match (log.frames.first(), log.frames.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s + period,
            _ => 0.0,
        };
        let (stops, restarts) = stops_and_restarts(log, goal_m);
        let walking_errors: Vec<f64> = walking.iter().map(|d| (d - goal_m).abs()).collect();
        Report {
            follow_error_mean_m: mean(walking_errors.iter().copied()),
            follow_error_p95_m: quantile(&walking_errors, 0.95),
            closest_at_stop_m: stops.iter().map(|s| s.closest_m).min_by(f64::total_cmp),
            reclose_max_s: if restarts.iter().any(|r| r.reclose_s.is_none()) {
                None
            } else {
                restarts
                    .iter()
                    .filter_map(|r| r.reclose_s)
                    .max_by(f64::total_cmp)
            },
            stops,
            restarts,
            estimate_rate_hz: if duration_s > 0.0 {
                log.estimates.len() as f64 / duration_s
            } else {
                0.0
            },
            scenario: log.scenario.clone(),
            duration_s,
            frames: log.frames.len(),
            estimates: log.estimates.len(),
            detected_fraction: if processed_frames == 0 {
                0.0
            } else {
                measured_frames as f64 / processed_frames as f64
            },
            processed_fraction: if log.frames.is_empty() {
                0.0
            } else {
                processed_frames as f64 / log.frames.len() as f64
            },
            acquired_at_s: first_measured.map(|i| log.frames[i].t_s),
            kept_fraction: if processed_since_acquired == 0 {
                0.0
            } else {
                measured_frames as f64 / processed_since_acquired as f64
            },
            follow_distance_mean_m: mean(walking.iter().copied()),
            follow_distance_rmse_m: rms(walking.iter().map(|d| d - goal_m)),
            range_error_rmse_m: rms(range_errors.into_iter()),
            min_distance_m: log
                .frames
                .iter()
                .filter_map(target_in)
                .map(|p| p.distance_m)
                .min_by(f64::total_cmp),
            min_distance_any_m: log
                .frames
                .iter()
                .flat_map(|f| f.people.iter().map(|p| p.distance_m))
                .min_by(f64::total_cmp),
            final_distance_m: last_target.as_ref().map(|p| p.distance_m),
            final_target_stopped: last_target.is_some_and(|p| !p.walking),
            id_switches,
            wrong_target_s: wrong as f64 * period,
            lookalike_longest_s: longest as f64 * period,
            ambiguous_fraction: if log.estimates.is_empty() {
                0.0
            } else {
                log.estimates.iter().filter(|e| e.ambiguous).count() as f64
                    / log.estimates.len() as f64
            },
            max_speed_mps: log
                .frames
                .iter()
                .map(|f| f.robot_speed_mps.abs())
                .chain(log.commands.iter().map(|c| c.speed_mps.abs()))
                .fold(0.0, f64::max),
            motion: motion::motion_profile(
                &log.frames
                    .iter()
                    .map(|f| motion::MotionSample {
                        t_s: f.t_s,
                        speed_mps: f.robot_speed_mps,
                        heading_rad: f.robot_heading_rad,
                    })
                    .collect::<Vec<_>>(),
            ),
            target_out_of_view: motion::out_of_view(
                &log.frames
                    .iter()
                    .map(|f| (f.t_s, target_in(f).is_some_and(|p| p.visible)))
                    .collect::<Vec<_>>(),
            ),
            latency_ms: Latency {
                p50: quantile(&latencies, 0.5).unwrap_or(0.0),
                p95: quantile(&latencies, 0.95).unwrap_or(0.0),
                samples: latencies.len(),
            },
            components: log.components.clone(),
        }
    }

    /// A few lines for a terminal.
    pub fn summary(&self) -> String {
        let m = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.2} m"));
        let stops: Vec<String> = self
            .stops
            .iter()
            .map(|s| format!("{:.1} s: {:.2} m", s.t_s, s.closest_m))
            .collect();
        let restarts: Vec<String> = self
            .restarts
            .iter()
            .map(|r| {
                let reclose = r
                    .reclose_s
                    .map_or_else(|| "never".to_string(), |v| format!("{v:.1} s"));
                format!(
                    "{:.1} s: widest {:.2} m, re-closed {reclose}",
                    r.t_s, r.widest_m
                )
            })
            .collect();
        let walking = format!(
            "\nwalking |distance - goal|: mean {}, p95 {}; closest at each stop [{}]; restarts [{}]; \
             estimates {:.1} per second; first lock at {}, then measured in {:.0} % of processed frames\n\
             target out of view {:.1} s in {} spans (longest {:.1} s, in view at the end: {}); \
             jerk rms {:.2} max {:.2} m/s^3, turn rate rms {:.2} max {:.2} rad/s",
            m(self.follow_error_mean_m),
            m(self.follow_error_p95_m),
            stops.join(", "),
            restarts.join(", "),
            self.estimate_rate_hz,
            self.acquired_at_s
                .map_or_else(|| "never".to_string(), |t| format!("{t:.1} s")),
            100.0 * self.kept_fraction,
            self.target_out_of_view.total_s,
            self.target_out_of_view.spans.len(),
            self.target_out_of_view.longest_s,
            self.target_out_of_view.in_view_at_end,
            self.motion.jerk_mps3.rms,
            self.motion.jerk_mps3.max,
            self.motion.turn_rad_per_s.rms,
            self.motion.turn_rad_per_s.max,
        );
        self.summary_head() + &walking
    }

    fn summary_head(&self) -> String {
        let m = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.2} m"));
        format!(
            "scenario {}: {:.1} s, {} frames, {} estimates ({:.0} % of frames processed), \
             target measured in {:.0} % of processed frames\n\
             follow distance while walking: mean {}, rmse vs goal {}; min {}; final {}{}\n\
             range error rmse {}; id switches {}; wrong target {:.1} s; look-alike longest {:.1} s; \
             ambiguous {:.0} %\n\
             max speed {:.2} m/s; latency capture->command p50 {:.0} ms, p95 {:.0} ms ({} samples)",
            self.scenario,
            self.duration_s,
            self.frames,
            self.estimates,
            100.0 * self.processed_fraction,
            100.0 * self.detected_fraction,
            m(self.follow_distance_mean_m),
            m(self.follow_distance_rmse_m),
            m(self.min_distance_m),
            m(self.final_distance_m),
            if self.final_target_stopped {
                " (target stopped)"
            } else {
                ""
            },
            m(self.range_error_rmse_m),
            self.id_switches,
            self.wrong_target_s,
            self.lookalike_longest_s,
            100.0 * self.ambiguous_fraction,
            self.max_speed_mps,
            self.latency_ms.p50,
            self.latency_ms.p95,
            self.latency_ms.samples,
        )
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A synthetic run: the target walks away at 0.5 m/s from 2 m for 10 s
    /// then stops; the robot follows perfectly from 1 s on; a second person
    /// stands at (6, 1). Estimates measure the target with +0.1 m bias,
    /// except frames 50..60 which point at the other person.
    pub(crate) fn synthetic_log() -> RunLog {
        let period = 0.1;
        let mut log = RunLog {
            scenario: "synthetic".into(),
            goal_m: 2.0,
            frame_period_s: period,
            people: vec![
                PersonInfo {
                    name: "target".into(),
                    role: "target".into(),
                },
                PersonInfo {
                    name: "other".into(),
                    role: "lookalike".into(),
                },
            ],
            components: vec!["synthetic".into()],
            ..RunLog::default()
        };
        for i in 0..150u64 {
            let t = i as f64 * period;
            let target_x = 2.0 + 0.5 * t.min(10.0);
            let robot_x = (target_x - 2.0 - 0.2).max(0.0);
            let person = |index: usize, x: f64, y: f64, walking: bool| PersonFrame {
                person: index,
                x_m: x,
                y_m: y,
                range_m: x - robot_x,
                left_m: y,
                distance_m: (x - robot_x).hypot(y),
                visible: true,
                walking,
            };
            log.frames.push(FrameRecord {
                sequence: i,
                t_s: t,
                robot_x_m: robot_x,
                robot_y_m: 0.0,
                robot_heading_rad: 0.0,
                robot_speed_mps: if t < 10.0 && robot_x > 0.0 { 0.5 } else { 0.0 },
                people: vec![
                    person(0, target_x, 0.0, t < 10.0),
                    person(1, 6.0, 1.0, false),
                ],
            });
            let frame = &log.frames[i as usize];
            let (range_m, bearing_rad) = if (50..60).contains(&i) {
                let p = &frame.people[1];
                (p.range_m, p.left_m.atan2(p.range_m))
            } else {
                (frame.people[0].range_m + 0.1, 0.0)
            };
            // Every fourth frame is not measured.
            log.estimates.push(EstimateRecord {
                sequence: i,
                measured: i % 4 != 3,
                range_m,
                bearing_rad,
                ambiguous: (50..60).contains(&i),
                latency_ms: Some(100.0 + (i % 10) as f64),
            });
            log.commands.push(CommandRecord {
                t_s: t,
                speed_mps: 0.5,
                turn_rad_per_s: 0.0,
            });
        }
        log
    }

    #[test]
    fn frames_before_the_first_lock_count_against_detection_but_not_against_keeping() {
        let mut log = synthetic_log();
        for estimate in &mut log.estimates {
            estimate.measured = estimate.sequence >= 5;
        }
        let r = Report::from_log(&log);
        assert!((r.detected_fraction - 145.0 / 150.0).abs() < 1e-9);
        assert_eq!(r.kept_fraction, 1.0);
        let first_lock_s = log.frames[5].t_s;
        assert_eq!(r.acquired_at_s, Some(first_lock_s));
        // A miss after the lock counts against keeping.
        log.estimates[100].measured = false;
        let r = Report::from_log(&log);
        assert!((r.kept_fraction - 144.0 / 145.0).abs() < 1e-9);
        // Never measured: never acquired, nothing kept.
        for estimate in &mut log.estimates {
            estimate.measured = false;
        }
        let r = Report::from_log(&log);
        assert_eq!((r.acquired_at_s, r.kept_fraction), (None, 0.0));
    }

    #[test]
    fn report_of_a_synthetic_run() {
        let log = synthetic_log();
        let r = Report::from_log(&log);
        assert_eq!(r.frames, 150);
        assert_eq!(r.estimates, 150);
        assert!((r.duration_s - 15.0).abs() < 1e-9);
        // 3 of every 4 frames measured.
        assert!(
            (r.detected_fraction - 113.0 / 150.0).abs() < 1e-9,
            "{}",
            r.detected_fraction
        );
        // The robot is 2.2 m behind after it starts, 2.0..2.2 m before.
        let mean = r.follow_distance_mean_m.expect("walking frames");
        assert!(mean > 2.1 && mean < 2.2 + 1e-9, "{mean}");
        let rmse = r.follow_distance_rmse_m.expect("walking frames");
        assert!(rmse > 0.15 && rmse < 0.2 + 1e-9, "{rmse}");
        assert!((r.range_error_rmse_m.expect("target estimates") - 0.1).abs() < 1e-9);
        // The robot's speed steps 0 -> 0.5 m/s (frame 5) and back (t = 10 s):
        // jerk shows it; it never turns; the target is always in view.
        assert!((r.motion.speed_mps.max - 0.5).abs() < 1e-9);
        assert!(r.motion.jerk_mps3.max > 40.0, "{:?}", r.motion.jerk_mps3);
        assert_eq!(r.motion.turn_rad_per_s.max, 0.0);
        assert!(r.target_out_of_view.spans.is_empty() && r.target_out_of_view.in_view_at_end);
        assert!((r.min_distance_m.expect("frames") - 2.0).abs() < 1e-9);
        assert!((r.final_distance_m.expect("frames") - 2.2).abs() < 1e-9);
        assert!(r.final_target_stopped);
        // Frames 50..60: measured ones are 50,52,53,54,56,57,58 (not 51,55,59).
        assert_eq!(r.id_switches, 2);
        assert!(
            (r.wrong_target_s - 0.7).abs() < 1e-9,
            "{}",
            r.wrong_target_s
        );
        assert!((r.lookalike_longest_s - 0.7).abs() < 1e-9);
        assert!((r.ambiguous_fraction - 10.0 / 150.0).abs() < 1e-9);
        assert!((r.max_speed_mps - 0.5).abs() < 1e-9);
        assert!(
            (r.latency_ms.p50 - 104.5).abs() < 1e-9,
            "{:?}",
            r.latency_ms
        );
        assert!(r.latency_ms.p95 > 108.0 && r.latency_ms.p95 <= 109.0);
        assert!(r.summary().contains("synthetic"));
    }

    #[test]
    fn stops_and_restarts_are_scored() {
        let mut log = synthetic_log();
        // One stop at 10 s; the robot is 2.2 m behind from then on.
        let r = Report::from_log(&log);
        assert_eq!(r.stops.len(), 1);
        assert!((r.stops[0].t_s - 10.0).abs() < 1e-9, "{:?}", r.stops);
        assert!((r.stops[0].closest_m - 2.2).abs() < 1e-9, "{:?}", r.stops);
        assert_eq!(r.closest_at_stop_m, Some(r.stops[0].closest_m));
        assert!(r.restarts.is_empty());
        assert!((r.estimate_rate_hz - 10.0).abs() < 1e-9);
        let p95 = r.follow_error_p95_m.expect("walking");
        assert!((0.19..=0.2 + 1e-9).contains(&p95), "{p95}");
        // The target walks on at 12 s (5 frames at 2.5 m, then 2.0 m).
        for (i, f) in log.frames.iter_mut().enumerate().skip(120) {
            f.people[0].walking = true;
            f.people[0].distance_m = if i < 125 { 2.5 } else { 2.0 };
        }
        let r = Report::from_log(&log);
        assert_eq!(r.restarts.len(), 1);
        let restart = r.restarts[0];
        assert!((restart.t_s - 12.0).abs() < 1e-9, "{restart:?}");
        assert!((restart.widest_m - 2.5).abs() < 1e-9, "{restart:?}");
        assert!(
            (restart.reclose_s.expect("re-closed") - 0.5).abs() < 1e-9,
            "{restart:?}"
        );
        assert!(r.summary().contains("re-closed 0.5 s"), "{}", r.summary());
        // A gap that never closes.
        for f in log.frames.iter_mut().skip(125) {
            f.people[0].distance_m = 3.0;
        }
        let r = Report::from_log(&log);
        assert_eq!(r.restarts[0].reclose_s, None);
        assert_eq!(r.reclose_max_s, None);
    }

    #[test]
    fn an_empty_log_reports_nothing_rather_than_failing() {
        let r = Report::from_log(&RunLog::default());
        assert_eq!(r.frames, 0);
        assert_eq!(r.detected_fraction, 0.0);
        assert_eq!(r.follow_distance_rmse_m, None);
        assert_eq!(r.min_distance_m, None);
        assert_eq!(r.id_switches, 0);
    }

    #[test]
    fn attribution_gates_by_distance() {
        let log = synthetic_log();
        let frame = &log.frames[0];
        let mut e = log.estimates[0].clone();
        assert_eq!(attribute(&e, frame), Some(0));
        e.range_m = 20.0;
        assert_eq!(attribute(&e, frame), None);
    }

    #[test]
    fn quantiles_interpolate() {
        assert_eq!(quantile(&[], 0.5), None);
        assert_eq!(quantile(&[3.0], 0.95), Some(3.0));
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.5), Some(2.5));
        assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0], 1.0), Some(4.0));
    }
}
