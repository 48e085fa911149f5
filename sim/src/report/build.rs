//! Assembling a [`RunLog`] from what a simulated run leaves on disk, and
//! writing the report folder.
//!
//! A run leaves two JSON-lines files: the scene's truth (one [`TruthLine`]
//! per rendered frame, keyed by its capture time) and the recorder's events
//! (one [`EventLine`] per estimate or robot status seen on zenoh, with the
//! time it arrived). Estimates are matched to frames by the capture time
//! they echo; scenario time for a status is that of the newest frame
//! captured before it, plus the time since.

use std::io::BufRead as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sf_shared::wire::{ControllerState, RangeMethod, RobotStatus, TargetEstimate, TrackState};

use super::plot::{draw_range, draw_trajectory, write_png, PlotError};
use super::{CommandRecord, EstimateRecord, PersonInfo, Report, RunLog};
use crate::scene::scenario::{PersonRole, Scenario};
pub use crate::scene::truth::TruthLine;

/// A target estimate as recorded (non-finite numbers, which JSON cannot
/// carry, become `None`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedEstimate {
    /// Capture time of the frame it answers, ns since the Unix epoch.
    pub capture_ns: u64,
    /// Tracker state.
    pub state: TrackState,
    /// Range along the optical axes, metres.
    pub range_m: Option<f64>,
    /// Bearing, radians, positive left.
    pub bearing_rad: Option<f64>,
    /// Similarity to the template.
    pub similarity: Option<f64>,
    /// Flagged ambiguous.
    pub ambiguous: bool,
    /// How the range was obtained.
    pub range_method: RangeMethod,
    /// Server receive to publish, milliseconds.
    pub server_total_ms: Option<f64>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl From<&TargetEstimate> for RecordedEstimate {
    fn from(e: &TargetEstimate) -> Self {
        Self {
            capture_ns: e.capture_ns,
            state: e.state,
            range_m: finite(e.range_m),
            bearing_rad: finite(e.bearing_rad),
            similarity: finite(e.similarity),
            ambiguous: e.ambiguous,
            range_method: e.range_method,
            server_total_ms: finite(f64::from(e.timings.total_ms)),
        }
    }
}

/// A robot status as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedStatus {
    /// When the status was assembled, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Commanded forward speed, m/s.
    pub commanded_m_per_s: Option<f64>,
    /// Commanded turn rate, rad/s.
    pub commanded_rad_per_s: Option<f64>,
    /// Follow controller state.
    pub controller: ControllerState,
}

impl From<&RobotStatus> for RecordedStatus {
    fn from(s: &RobotStatus) -> Self {
        Self {
            stamp_ns: s.stamp_ns,
            commanded_m_per_s: finite(s.commanded.linear_m_per_s),
            commanded_rad_per_s: finite(s.commanded.angular_rad_per_s),
            controller: s.controller,
        }
    }
}

/// What the recorder saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Event {
    /// A target estimate for this robot.
    Estimate(RecordedEstimate),
    /// A robot status.
    Status(RecordedStatus),
}

/// One line of the events file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventLine {
    /// When it arrived at the recorder, ns since the Unix epoch.
    pub recv_ns: u64,
    /// What it was.
    pub event: Event,
}

/// A report-building failure.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A line did not parse.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The parser's message.
        message: String,
    },
    /// Drawing failed.
    #[error(transparent)]
    Plot(#[from] PlotError),
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads a JSON-lines file; blank lines are skipped, and a last line cut
/// short (the writer was killed mid-line) is dropped, not an error.
pub fn read_json_lines<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>, ReportError> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let lines: Vec<String> = std::io::BufReader::new(file)
        .lines()
        .collect::<Result<_, _>>()
        .map_err(io_err(path))?;
    let last = lines.iter().rposition(|l| !l.trim().is_empty());
    let mut out = Vec::with_capacity(lines.len());
    for (index, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(line) {
            Ok(value) => out.push(value),
            Err(_) if Some(index) == last && !line.trim_end().ends_with('}') => {}
            Err(err) => {
                return Err(ReportError::Parse {
                    path: path.to_path_buf(),
                    line: index + 1,
                    message: err.to_string(),
                })
            }
        }
    }
    Ok(out)
}

fn role_name(role: PersonRole) -> &'static str {
    match role {
        PersonRole::Target => "target",
        PersonRole::Bystander => "bystander",
        PersonRole::Crossing => "crossing",
        PersonRole::Lookalike => "lookalike",
    }
}

/// Puts a run's truth and events together.
pub fn assemble(
    scenario: &Scenario,
    goal_m: f64,
    truth: &[TruthLine],
    events: &[EventLine],
    components: Vec<String>,
) -> RunLog {
    let mut truth: Vec<&TruthLine> = truth.iter().collect();
    truth.sort_by_key(|t| t.capture_ns);
    // Scenario time at a wall-clock instant: the newest frame before it.
    let t_at = |ns: u64| -> Option<f64> {
        let i = truth.partition_point(|t| t.capture_ns <= ns);
        let frame = truth.get(i.checked_sub(1)?)?;
        Some(frame.frame.t_s + (ns - frame.capture_ns) as f64 / 1e9)
    };
    let mut estimates = Vec::new();
    let mut commands = Vec::new();
    for line in events {
        match &line.event {
            Event::Estimate(e) => {
                let Ok(i) = truth.binary_search_by_key(&e.capture_ns, |t| t.capture_ns) else {
                    continue; // not a frame of this run
                };
                let range_m = e.range_m.unwrap_or(f64::NAN);
                estimates.push(EstimateRecord {
                    sequence: truth[i].frame.sequence,
                    measured: e.state == TrackState::Tracking
                        && e.range_method != RangeMethod::Predicted
                        && range_m.is_finite()
                        && range_m > 0.0,
                    range_m,
                    bearing_rad: e.bearing_rad.unwrap_or(0.0),
                    ambiguous: e.ambiguous,
                    latency_ms: Some(truth[i].virtual_latency_ms.unwrap_or_else(|| {
                        line.recv_ns
                            .saturating_sub(truth[i].wall_ns.unwrap_or(e.capture_ns))
                            as f64
                            / 1e6
                    })),
                });
            }
            Event::Status(s) => {
                if let Some(t_s) = t_at(s.stamp_ns) {
                    commands.push(CommandRecord {
                        t_s,
                        speed_mps: s.commanded_m_per_s.unwrap_or(0.0),
                        turn_rad_per_s: s.commanded_rad_per_s.unwrap_or(0.0),
                    });
                }
            }
        }
    }
    commands.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    RunLog {
        scenario: scenario.name.clone(),
        goal_m,
        frame_period_s: scenario.frame_period_s(),
        people: scenario
            .people
            .iter()
            .map(|p| PersonInfo {
                name: p.name.clone(),
                role: role_name(p.role).into(),
            })
            .collect(),
        frames: truth.iter().map(|t| t.frame.clone()).collect(),
        estimates,
        commands,
        components,
    }
}

/// Writes `report.json`, `range.png`, `trajectory.png` and `summary.txt`
/// into `dir`; returns the report.
pub fn write_outputs(dir: &Path, log: &RunLog) -> Result<Report, ReportError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let report = Report::from_log(log);
    let json_path = dir.join("report.json");
    let text = serde_json::to_string_pretty(&report).map_err(|err| ReportError::Io {
        path: json_path.clone(),
        source: std::io::Error::other(err),
    })?;
    std::fs::write(&json_path, text + "\n").map_err(io_err(&json_path))?;
    write_png(&dir.join("range.png"), &draw_range(log)?)?;
    write_png(&dir.join("trajectory.png"), &draw_trajectory(log)?)?;
    let summary_path = dir.join("summary.txt");
    std::fs::write(&summary_path, report.summary() + "\n").map_err(io_err(&summary_path))?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::synthetic_log;
    use sf_shared::wire::{Pose2D, StageTimings, Twist2D};

    const SCENARIO: &str = r#"
name = "synthetic"
duration_s = 15.0
[[person]]
name = "target"
role = "target"
appearance = "bus-beige-coat"
waypoints = [{ t_s = 0.0, x_m = 2.0, y_m = 0.0 }, { t_s = 10.0, x_m = 7.0, y_m = 0.0 }]
[[person]]
name = "other"
role = "lookalike"
appearance = "bus-beige-coat"
waypoints = [{ t_s = 0.0, x_m = 6.0, y_m = 1.0 }]
"#;

    fn estimate(capture_ns: u64, range_m: f64, state: TrackState) -> TargetEstimate {
        TargetEstimate {
            robot_id: "r".into(),
            run_id: 1,
            frame_sequence: 0,
            capture_ns,
            state,
            range_m,
            bearing_rad: 0.0,
            sigma_range_m: 0.1,
            sigma_bearing_rad: 0.01,
            similarity: 0.9,
            ambiguous: false,
            range_method: RangeMethod::Centre,
            timings: StageTimings::default(),
        }
    }

    fn status(stamp_ns: u64, speed: f64) -> RobotStatus {
        RobotStatus {
            robot_id: "r".into(),
            run_id: 1,
            stamp_ns,
            pose: Pose2D::default(),
            velocity: Twist2D::default(),
            commanded: Twist2D {
                linear_m_per_s: speed,
                angular_rad_per_s: 0.0,
            },
            battery_v: 13.0,
            stall_left: false,
            stall_right: false,
            bumpers: 0,
            motors_enabled: true,
            hardware_estop: false,
            link_up: true,
            controller: ControllerState::Idle,
            stop_reason: None,
        }
    }

    #[test]
    fn lock_step_latency_is_measured_on_the_wall_clock() {
        let scenario = Scenario::from_toml(SCENARIO, "test").expect("scenario");
        let base = synthetic_log();
        // Virtual stamps 0.2 s apart; on the wall the clock paused ~0.8 s per
        // frame, so the virtual stamps fall further behind the wall each frame.
        let virtual0 = 1_700_000_000_000_000_000u64;
        let wall0 = virtual0 + 5_000_000_000;
        let truth: Vec<TruthLine> = base.frames[..5]
            .iter()
            .enumerate()
            .map(|(i, f)| TruthLine {
                capture_ns: virtual0 + i as u64 * 200_000_000,
                wall_ns: Some(wall0 + i as u64 * 1_000_000_000),
                virtual_latency_ms: None,
                frame: f.clone(),
            })
            .collect();
        let events: Vec<EventLine> = truth
            .iter()
            .map(|t| EventLine {
                recv_ns: t.wall_ns.expect("wall") + 450_000_000,
                event: Event::Estimate(RecordedEstimate::from(&estimate(
                    t.capture_ns,
                    3.0,
                    TrackState::Tracking,
                ))),
            })
            .collect();
        let log = assemble(&scenario, 2.0, &truth, &events, vec!["test".into()]);
        assert_eq!(log.estimates.len(), 5);
        for e in &log.estimates {
            assert_eq!(e.latency_ms, Some(450.0), "{e:?}");
        }
        // With a virtual latency the frame records it, and that is the latency.
        let delayed: Vec<TruthLine> = truth
            .iter()
            .map(|t| TruthLine {
                virtual_latency_ms: Some(150.0),
                ..t.clone()
            })
            .collect();
        let log = assemble(&scenario, 2.0, &delayed, &events, vec!["test".into()]);
        for e in &log.estimates {
            assert_eq!(e.latency_ms, Some(150.0), "{e:?}");
        }
    }

    #[test]
    fn estimates_are_matched_to_frames_by_capture_time() {
        let scenario = Scenario::from_toml(SCENARIO, "test").expect("scenario");
        let base = synthetic_log();
        let t0 = 1_700_000_000_000_000_000u64;
        // Lock-step: frames 0.1 s apart in scenario time, 0.5 s on the wall.
        let truth: Vec<TruthLine> = base.frames[..20]
            .iter()
            .enumerate()
            .map(|(i, f)| TruthLine {
                capture_ns: t0 + i as u64 * 500_000_000,
                wall_ns: None,
                virtual_latency_ms: None,
                frame: f.clone(),
            })
            .collect();
        let true_range = truth[3].frame.people[0].range_m;
        let events = vec![
            EventLine {
                recv_ns: truth[3].capture_ns + 300_000_000,
                event: Event::Estimate(RecordedEstimate::from(&estimate(
                    truth[3].capture_ns,
                    true_range + 0.2,
                    TrackState::Tracking,
                ))),
            },
            EventLine {
                recv_ns: truth[4].capture_ns + 100_000_000,
                event: Event::Estimate(RecordedEstimate::from(&estimate(
                    truth[4].capture_ns,
                    9.0,
                    TrackState::Coasting,
                ))),
            },
            // From another run: no such frame.
            EventLine {
                recv_ns: t0,
                event: Event::Estimate(RecordedEstimate::from(&estimate(
                    t0 + 1,
                    2.0,
                    TrackState::Tracking,
                ))),
            },
            EventLine {
                recv_ns: truth[5].capture_ns + 250_000_000,
                event: Event::Status(RecordedStatus::from(&status(
                    truth[5].capture_ns + 250_000_000,
                    0.4,
                ))),
            },
        ];
        let log = assemble(&scenario, 2.0, &truth, &events, vec!["test".into()]);
        assert_eq!(log.frames.len(), 20);
        assert_eq!(log.estimates.len(), 2);
        assert_eq!(log.estimates[0].sequence, 3);
        assert!(log.estimates[0].measured);
        assert!(!log.estimates[1].measured);
        assert_eq!(log.estimates[0].latency_ms, Some(300.0));
        assert_eq!(log.people[1].role, "lookalike");
        assert_eq!(log.commands.len(), 1);
        // Frame 5 is at 0.5 s scenario time; the status came 0.25 s later.
        assert!(
            (log.commands[0].t_s - 0.75).abs() < 1e-9,
            "{:?}",
            log.commands
        );
        let report = Report::from_log(&log);
        assert!((report.range_error_rmse_m.expect("one") - 0.2).abs() < 1e-9);
        // Two frames processed, one of them measured.
        assert!((report.detected_fraction - 0.5).abs() < 1e-9);
        assert!((report.processed_fraction - 2.0 / 20.0).abs() < 1e-9);
    }

    #[test]
    fn non_finite_numbers_survive_the_events_file() {
        let mut e = estimate(5, f64::NAN, TrackState::Lost);
        e.bearing_rad = f64::INFINITY;
        let line = EventLine {
            recv_ns: 6,
            event: Event::Estimate(RecordedEstimate::from(&e)),
        };
        let text = serde_json::to_string(&line).expect("json");
        let back: EventLine = serde_json::from_str(&text).expect("parse back");
        assert_eq!(back, line);
        let Event::Estimate(r) = back.event else {
            panic!("an estimate")
        };
        assert_eq!((r.range_m, r.bearing_rad), (None, None));
    }

    #[test]
    fn json_lines_round_trip_and_a_cut_last_line_is_dropped() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("truth.jsonl");
        let frames = synthetic_log().frames;
        let mut text = String::new();
        for (i, f) in frames[..3].iter().enumerate() {
            let line = TruthLine {
                capture_ns: i as u64,
                wall_ns: (i == 1).then_some(7),
                virtual_latency_ms: None,
                frame: f.clone(),
            };
            text += &serde_json::to_string(&line).expect("json");
            text += "\n";
        }
        text += "{\"capture_ns\": 3, \"frame\": {\"seq";
        std::fs::write(&path, &text).expect("write");
        let back: Vec<TruthLine> = read_json_lines(&path).expect("read");
        assert_eq!(back.len(), 3);
        assert_eq!(back[2].frame, frames[2]);
        // A broken line in the middle is an error naming the line.
        std::fs::write(&path, "{\"x\": 1}\n{}\n").expect("write");
        let err = read_json_lines::<TruthLine>(&path).expect_err("bad lines");
        assert!(err.to_string().contains(":1:"), "{err}");
    }

    #[test]
    fn the_report_folder_has_all_four_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let report = write_outputs(dir.path(), &synthetic_log()).expect("write");
        for name in ["report.json", "range.png", "trajectory.png", "summary.txt"] {
            assert!(dir.path().join(name).is_file(), "{name} missing");
        }
        let json: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("report.json")).expect("read"),
        )
        .expect("json");
        for key in [
            "duration_s",
            "frames",
            "estimates",
            "detected_fraction",
            "processed_fraction",
            "follow_distance_mean_m",
            "follow_distance_rmse_m",
            "range_error_rmse_m",
            "min_distance_m",
            "id_switches",
            "wrong_target_s",
            "max_speed_mps",
            "latency_ms",
        ] {
            assert!(json.get(key).is_some(), "report.json lacks {key}");
        }
        assert_eq!(json["frames"], 150);
        assert_eq!(json["latency_ms"]["p50"], report.latency_ms.p50);
    }
}
