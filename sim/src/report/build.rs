//! Assembling a [`RunLog`] from a simulated run's recording, and writing
//! the report folder.
//!
//! A run leaves one MCAP recording (`sf-sim run --record`, the format of
//! `perception-server record`, [`sf_recording`]): the scene's truth (one
//! [`TruthLine`] per rendered frame, keyed by its capture time, on its own
//! topic) and every estimate and robot status the run saw on zenoh, logged
//! at the time it arrived. [`read_run`] reads it through the one recording
//! reader ([`Recording`]). Estimates are matched to frames by the capture
//! time they echo; scenario time for a status is that of the newest frame
//! captured before it, plus the time since.
//!
//! Recordings of older runs were two JSON-lines files (`truth.jsonl`,
//! `events.jsonl`); they are refused with a message saying how to make the
//! recording again ([`ReportError::OldFormat`]).

use std::io::Read as _;
use std::path::{Path, PathBuf};

use sf_recording::{Decoded, Recording, RecordingError};
use sf_shared::wire::{RangeMethod, TrackState};

use super::plot::{draw_range, draw_trajectory, write_png, PlotError};
use super::{CommandRecord, EstimateRecord, PersonInfo, Report, RunLog};
use crate::scene::scenario::{PersonRole, Scenario};
pub use crate::scene::truth::TruthLine;
pub use sf_recording::{RecordedEstimate, RecordedStatus};

/// What the run saw on the bus.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A target estimate for this robot.
    Estimate(RecordedEstimate),
    /// A robot status.
    Status(RecordedStatus),
}

/// One estimate or status with the time it arrived (the recording's log time).
#[derive(Debug, Clone, PartialEq)]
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
    /// The recording could not be read.
    #[error("{path}: {source}")]
    Recording {
        /// The file.
        path: PathBuf,
        /// Why.
        source: RecordingError,
    },
    /// A JSON-lines truth or events file of a run before recordings.
    #[error(
        "{path}: a JSON-lines file of an older run, not a recording; the report reads \
         the MCAP recording `sf-sim run --record FILE` writes: run the scenario again \
         with --record (old truth and events files cannot be converted)"
    )]
    OldFormat {
        /// The file.
        path: PathBuf,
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

/// What [`read_run`] found in a run's recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunRecording {
    /// The truth of every recorded frame, in file order.
    pub truth: Vec<TruthLine>,
    /// Every estimate and status, in file order.
    pub events: Vec<EventLine>,
    /// Where the file broke off (a run killed before it finished its
    /// recording): what was read before it still counts.
    pub cut_short: Option<String>,
}

/// Reads a simulated run's recording through the one recording reader.
/// A file cut short gives what it holds (and says so in `cut_short`); a
/// JSON-lines file of an older run is [`ReportError::OldFormat`].
pub fn read_run(path: &Path) -> Result<RunRecording, ReportError> {
    let recording_err = |source| ReportError::Recording {
        path: path.to_path_buf(),
        source,
    };
    let recording = match Recording::open(path) {
        Ok(recording) => recording,
        Err(err @ RecordingError::Mcap { .. }) => {
            let mut start = [0u8; 1];
            let json = std::fs::File::open(path)
                .and_then(|mut f| f.read_exact(&mut start))
                .is_ok()
                && start[0] == b'{';
            return Err(if json {
                ReportError::OldFormat {
                    path: path.to_path_buf(),
                }
            } else {
                recording_err(err)
            });
        }
        Err(err) => return Err(recording_err(err)),
    };
    let mut run = RunRecording::default();
    for entry in recording.entries().map_err(recording_err)? {
        let entry = match entry {
            Ok(entry) => entry,
            Err(err) => {
                run.cut_short = Some(err.to_string());
                break;
            }
        };
        let recv_ns = entry.message.log_time;
        match entry.decoded {
            Decoded::Truth(truth) => run.truth.push(*truth),
            Decoded::Estimate {
                replayed: false,
                estimate,
            } => run.events.push(EventLine {
                recv_ns,
                event: Event::Estimate(estimate),
            }),
            Decoded::Status(status) => run.events.push(EventLine {
                recv_ns,
                event: Event::Status(status),
            }),
            _ => {}
        }
    }
    Ok(run)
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
    use sf_shared::wire::{ControllerState, RobotStatus, StageTimings, TargetEstimate, Twist2D};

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
            stamp_ns,
            commanded: Twist2D {
                linear_m_per_s: speed,
                angular_rad_per_s: 0.0,
            },
            battery_v: 13.0,
            controller: ControllerState::Idle,
            ..sf_shared::test_support::robot_status("r")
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
    fn a_run_recording_reads_back_truth_estimates_and_statuses_with_arrival_times() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("run.mcap");
        let frames = synthetic_log().frames;
        let recorder = crate::scene::truth::RunRecorder::create(&path, "r").expect("create");
        let truth: Vec<TruthLine> = frames[..3]
            .iter()
            .enumerate()
            .map(|(i, f)| TruthLine {
                capture_ns: 1000 + i as u64,
                wall_ns: (i == 1).then_some(7),
                virtual_latency_ms: None,
                frame: f.clone(),
            })
            .collect();
        for line in &truth {
            recorder.truth(line, line.capture_ns);
        }
        let mut e = estimate(1001, f64::NAN, TrackState::Lost);
        e.bearing_rad = f64::INFINITY;
        let encoding = sf_shared::wire::MessageKind::TargetEstimate.encoding();
        recorder.sample(
            "follow/r/target",
            &encoding,
            &sf_shared::wire::encode(&e),
            2000,
        );
        let s = status(1500, 0.3);
        let encoding = sf_shared::wire::MessageKind::RobotStatus.encoding();
        recorder.sample(
            "follow/r/status",
            &encoding,
            &sf_shared::wire::encode(&s),
            2100,
        );
        recorder.finish().expect("finish");
        let run = read_run(&path).expect("read");
        assert_eq!(run.truth, truth);
        assert_eq!(run.cut_short, None);
        assert_eq!(
            run.events,
            vec![
                EventLine {
                    recv_ns: 2000,
                    event: Event::Estimate(RecordedEstimate::from(&e)),
                },
                EventLine {
                    recv_ns: 2100,
                    event: Event::Status(RecordedStatus::from(&s)),
                },
            ]
        );
        let Event::Estimate(r) = &run.events[0].event else {
            panic!("an estimate")
        };
        assert_eq!((r.range_m, r.bearing_rad), (None, None));
        // Cut short (a killed run): the frames before the cut still count.
        let bytes = std::fs::read(&path).expect("read");
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() - 200]).expect("write");
        let run = read_run(&cut).expect("a cut file reads");
        assert!(run.cut_short.is_some() || run.truth.len() == 3, "{run:?}");
    }

    #[test]
    fn an_old_json_lines_file_is_refused_with_how_to_regenerate_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("truth.jsonl");
        std::fs::write(&path, "{\"capture_ns\": 3}\n").expect("write");
        let err = read_run(&path).expect_err("old format").to_string();
        assert!(err.contains("sf-sim run --record"), "{err}");
        std::fs::write(&path, "garbage").expect("write");
        let err = read_run(&path).expect_err("garbage").to_string();
        assert!(err.contains("not a readable MCAP file"), "{err}");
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
            "acquired_at_s",
            "kept_fraction",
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
