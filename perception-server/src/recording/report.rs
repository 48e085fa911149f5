//! The distance-time report of a recording (pure but for the drawing, which
//! is `sf-plot`'s chart, the same one the simulation report draws).

use std::collections::BTreeMap;

use serde::Serialize;

use super::compare::{Comparison, Verdict};
use super::read::{Decoded, RecordedEstimate, Recording};
use super::RecordingError;

/// What a recording holds of one robot's run.
#[derive(Debug, Clone, Default)]
pub struct RobotRun {
    /// Capture times of its stereo frames (pairs and halves), ns.
    pub frames_ns: Vec<u64>,
    /// Estimates as served.
    pub recorded: Vec<RecordedEstimate>,
    /// Estimates of a replay.
    pub replayed: Vec<RecordedEstimate>,
    /// `(stamp_ns, commanded m/s)` of its statuses.
    pub commanded: Vec<(u64, Option<f64>)>,
}

/// Every robot's run in a recording.
pub fn runs(recording: &Recording) -> Result<BTreeMap<String, RobotRun>, RecordingError> {
    let mut runs: BTreeMap<String, RobotRun> = BTreeMap::new();
    for entry in recording.entries()? {
        match entry?.decoded {
            Decoded::Frame { frame, .. } => runs
                .entry(frame.robot_id.clone())
                .or_default()
                .frames_ns
                .push(frame.capture_ns()),
            Decoded::Estimate { replayed, estimate } => {
                let run = runs.entry(estimate.robot_id.clone()).or_default();
                if replayed {
                    run.replayed.push(estimate);
                } else {
                    run.recorded.push(estimate);
                }
            }
            Decoded::Status(status) => runs
                .entry(status.robot_id.clone())
                .or_default()
                .commanded
                .push((status.stamp_ns, status.commanded_m_per_s)),
            Decoded::Command(_) | Decoded::Truth(_) | Decoded::Other => {}
        }
    }
    Ok(runs)
}

/// The numbers of one robot's run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// The robot.
    pub robot: String,
    /// First to last stamp, seconds.
    pub duration_s: f64,
    /// Stereo frames recorded.
    pub frames: usize,
    /// Estimates recorded.
    pub estimates: usize,
    /// Of them, with the target measured.
    pub measured: usize,
    /// Smallest, mean and largest measured range, metres.
    pub range_m: Option<(f64, f64, f64)>,
    /// Largest commanded forward speed, m/s (statuses recorded).
    pub max_commanded_m_per_s: Option<f64>,
    /// Replayed estimates against the recorded ones, when the file holds a replay.
    pub replay: Option<Comparison>,
}

impl RunSummary {
    /// A few lines for a terminal.
    pub fn text(&self) -> String {
        let mut text = format!(
            "{}: {:.1} s, {} frames, {} estimates, target measured in {} ({:.0} %)",
            self.robot,
            self.duration_s,
            self.frames,
            self.estimates,
            self.measured,
            if self.estimates == 0 {
                0.0
            } else {
                100.0 * self.measured as f64 / self.estimates as f64
            }
        );
        if let Some((lo, mean, hi)) = self.range_m {
            text.push_str(&format!(
                "; range min {lo:.2} m, mean {mean:.2} m, max {hi:.2} m"
            ));
        }
        if let Some(v) = self.max_commanded_m_per_s {
            text.push_str(&format!("; max commanded speed {v:.2} m/s"));
        }
        if let Some(c) = &self.replay {
            text.push_str(&format!("\nreplay: {}", c.summary()));
        }
        text
    }
}

impl RobotRun {
    /// Every stamp in the run, ns.
    fn stamps_ns(&self) -> impl Iterator<Item = u64> + '_ {
        self.frames_ns
            .iter()
            .copied()
            .chain(self.recorded.iter().map(|e| e.capture_ns))
            .chain(self.replayed.iter().map(|e| e.capture_ns))
            .chain(self.commanded.iter().map(|c| c.0))
    }

    /// The earliest stamp of anything in the run, ns.
    fn t0_ns(&self) -> u64 {
        self.stamps_ns().min().unwrap_or(0)
    }

    fn t_end_s(&self) -> f64 {
        let t0_ns = self.t0_ns();
        self.stamps_ns()
            .max()
            .map_or(0.0, |ns| seconds_since(t0_ns, ns))
    }

    /// The run's numbers.
    pub fn summary(&self, robot: &str) -> RunSummary {
        let ranges: Vec<f64> = self
            .recorded
            .iter()
            .filter_map(RecordedEstimate::measured_range_m)
            .collect();
        let range_m = (!ranges.is_empty()).then(|| {
            let lo = ranges.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = ranges.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (lo, ranges.iter().sum::<f64>() / ranges.len() as f64, hi)
        });
        let verdicts = |e: &[RecordedEstimate]| e.iter().map(Verdict::from).collect::<Vec<_>>();
        RunSummary {
            robot: robot.to_string(),
            duration_s: self.t_end_s(),
            frames: self.frames_ns.len(),
            estimates: self.recorded.len(),
            measured: ranges.len(),
            range_m,
            max_commanded_m_per_s: self
                .commanded
                .iter()
                .filter_map(|c| c.1)
                .map(f64::abs)
                .reduce(f64::max),
            replay: (!self.replayed.is_empty())
                .then(|| Comparison::of(&verdicts(&self.recorded), &verdicts(&self.replayed))),
        }
    }

    /// The distance-time chart: measured ranges as served (and replayed),
    /// spans where served estimates had no measurement shaded, commanded
    /// speed on the right axis when statuses were recorded.
    pub fn chart(&self, title: &str, goal_m: Option<f64>) -> sf_plot::RangeChart {
        // Once, not per point: the run's start scans every stamp.
        let t0_ns = self.t0_ns();
        let t_s = |ns: u64| seconds_since(t0_ns, ns);
        let points = |estimates: &[RecordedEstimate]| -> Vec<(f64, f64)> {
            estimates
                .iter()
                .filter_map(|e| Some((t_s(e.capture_ns), e.measured_range_m()?)))
                .collect()
        };
        let mut series = Vec::new();
        if !self.replayed.is_empty() {
            series.push(sf_plot::Series {
                label: "replayed range".into(),
                colour: sf_plot::BLUE,
                style: sf_plot::Style::Dots(4),
                points: points(&self.replayed),
            });
        }
        series.push(sf_plot::Series {
            label: "recorded range".into(),
            colour: sf_plot::GREEN,
            style: sf_plot::Style::Dots(2),
            points: points(&self.recorded),
        });
        // Shading from the served estimates, else from the replay's.
        let verdicts = if self.recorded.is_empty() {
            &self.replayed
        } else {
            &self.recorded
        };
        let mut processed: Vec<(f64, bool)> = verdicts
            .iter()
            .map(|e| (t_s(e.capture_ns), e.measured_range_m().is_some()))
            .collect();
        processed.sort_by(|a, b| a.0.total_cmp(&b.0));
        let t_end_s = self.t_end_s();
        sf_plot::RangeChart {
            title: title.to_string(),
            t_end_s,
            goal_m,
            series,
            speed: (!self.commanded.is_empty()).then(|| {
                self.commanded
                    .iter()
                    .filter_map(|(ns, v)| Some((t_s(*ns), (*v)?)))
                    .collect()
            }),
            shaded: sf_plot::unmeasured_spans(&processed, t_end_s),
            shade_label: "target not measured".into(),
        }
    }
}

/// Seconds from `t0_ns` to `ns` (0 for stamps before it).
fn seconds_since(t0_ns: u64, ns: u64) -> f64 {
    ns.saturating_sub(t0_ns) as f64 / 1e9
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::wire::{RangeMethod, TrackState};

    fn estimate(t_s: f64, range_m: Option<f64>) -> RecordedEstimate {
        RecordedEstimate {
            robot_id: "r1".into(),
            frame_sequence: (t_s * 10.0) as u64,
            capture_ns: 1_000_000_000 + (t_s * 1e9) as u64,
            state: if range_m.is_some() {
                TrackState::Tracking
            } else {
                TrackState::Searching
            },
            range_m,
            bearing_rad: Some(0.0),
            similarity: Some(0.9),
            ambiguous: false,
            range_method: if range_m.is_some() {
                RangeMethod::Keypoints
            } else {
                RangeMethod::Predicted
            },
            server_total_ms: None,
        }
    }

    #[test]
    fn the_chart_shades_unmeasured_spans_and_the_summary_counts() {
        let run = RobotRun {
            frames_ns: (0..10).map(|i| 1_000_000_000 + i * 100_000_000).collect(),
            recorded: vec![
                estimate(0.0, Some(2.0)),
                estimate(0.3, None),
                estimate(0.5, Some(2.2)),
                estimate(0.9, Some(2.4)),
            ],
            replayed: vec![estimate(0.0, Some(2.01)), estimate(0.5, Some(2.2))],
            commanded: vec![(1_000_000_000, Some(0.3)), (1_500_000_000, Some(-0.5))],
        };
        let chart = run.chart("t", Some(2.0));
        assert_eq!(chart.shaded, vec![(0.3, 0.5)]);
        assert_eq!(chart.series.len(), 2);
        assert_eq!(chart.series[1].points.len(), 3);
        let summary = run.summary("r1");
        assert_eq!(
            (summary.frames, summary.estimates, summary.measured),
            (10, 4, 3)
        );
        let (lo, mean, hi) = summary.range_m.expect("ranges");
        assert!((lo - 2.0).abs() < 1e-12 && (hi - 2.4).abs() < 1e-12);
        assert!((mean - 2.2).abs() < 1e-9);
        assert_eq!(summary.max_commanded_m_per_s, Some(0.5));
        let replay = summary.replay.clone().expect("replay");
        assert_eq!(replay.both_measured, 2);
        assert!(summary.text().contains("replay:"));
    }
}
