//! Feeding a recording's stereo frames through the server's per-pair
//! pipeline again ([`Perception::process`]), writing a copy of the
//! recording with the new estimates on `follow/<r>/target/replay`.
//!
//! Frames go through the same pairer as live (split halves are joined), in
//! file order; every pair is processed (live, a busy server skips to the
//! newest pair, so the replay answers more frames than the recording holds
//! estimates for). Recorded `EnrollTarget` commands are enrolled again from
//! the replay's last frame, as the server does; the template file is never
//! written.

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::time::{Duration, Instant};

use serde::Serialize;
use sf_shared::keys::RobotKeys;
use sf_shared::pairing::{FramePairer, PairerConfig};
use sf_shared::wire::{CommandAction, StereoFrame, StereoImages};

use super::compare::{Comparison, Verdict};
use super::read::{Decoded, Recording};
use super::{replay_topic, McapWriter, RecordingError, REPLAY_CHUNK};
use crate::ident::Template;
use crate::server::people::ShownFrame;
use crate::server::{Perception, RobotState, ServerConfig};

/// How fast frames are fed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Speed {
    /// As fast as the pipeline goes.
    Max,
    /// At the pace they were received (log times).
    Recorded,
}

/// The longest wait between two pairs at recorded speed. A longer gap, or a
/// log time that goes back, is a damaged log time (or a paused recorder):
/// the pair is fed at once and the pace starts again from it, so a replay
/// never waits on one bad stamp (`log_time_jumps`).
pub const MAX_RECORDED_GAP: Duration = Duration::from_secs(2);

/// When each pair is due at recorded speed (pure: the caller sleeps).
#[derive(Debug, Default)]
pub struct Pacer {
    /// Wall time and log time the pace runs from.
    anchor: Option<(Instant, u64)>,
    last_log_ns: u64,
    /// Log times that jumped back or by more than [`MAX_RECORDED_GAP`].
    pub jumps: u64,
}

impl Pacer {
    /// When the pair logged at `log_ns` is due; never later than
    /// [`MAX_RECORDED_GAP`] after the previous pair was due.
    pub fn due(&mut self, log_ns: u64, now: Instant) -> Instant {
        let max_gap_ns = u64::try_from(MAX_RECORDED_GAP.as_nanos()).unwrap_or(u64::MAX);
        if let Some((start, t0)) = self.anchor {
            let last = self.last_log_ns;
            if log_ns >= last && log_ns - last <= max_gap_ns {
                self.last_log_ns = log_ns;
                if let Some(due) = start.checked_add(Duration::from_nanos(log_ns - t0)) {
                    return due;
                }
            }
            self.jumps += 1;
        }
        self.anchor = Some((now, log_ns));
        self.last_log_ns = log_ns;
        now
    }
}

/// Where a robot's template came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TemplateOrigin {
    /// `--template`.
    Given,
    /// Attached to the recording.
    Recording,
    /// The server config's template file.
    Config,
    /// None: estimates say `no_template` until an enrolment command.
    None,
}

/// A robot's part of the summary.
#[derive(Debug, Clone, Serialize)]
pub struct RobotSummary {
    /// Where its first template came from.
    pub template: TemplateOrigin,
    /// Enrolment commands replayed, and how many made a template.
    pub enrolments: (u64, u64),
    /// Pairs that produced no estimate, by counter name.
    pub frame_errors: BTreeMap<String, u64>,
    /// Recorded against replayed.
    pub comparison: Comparison,
}

/// What a replay did.
#[derive(Debug, Clone, Serialize)]
pub struct ReplaySummary {
    /// Messages in the recording.
    pub messages: u64,
    /// Stereo frames rebuilt from it (halves count once each).
    pub frames: u64,
    /// Complete pairs processed.
    pub pairs: u64,
    /// Frames whose images were missing.
    pub incomplete_frames: u64,
    /// Log times not waited for at recorded speed ([`MAX_RECORDED_GAP`]).
    pub log_time_jumps: u64,
    /// Speed asked for.
    pub speed: Speed,
    /// Wall time of the replay, seconds.
    pub wall_s: f64,
    /// Pairs per second of wall time.
    pub pairs_per_s: f64,
    /// Per robot.
    pub robots: BTreeMap<String, RobotSummary>,
}

impl ReplaySummary {
    /// A few lines for a terminal.
    pub fn summary(&self) -> String {
        let mut text = format!(
            "replayed {} pairs ({} frames, {} incomplete) of {} messages in {:.1} s: {:.2} pairs/s ({:?} speed)",
            self.pairs,
            self.frames,
            self.incomplete_frames,
            self.messages,
            self.wall_s,
            self.pairs_per_s,
            self.speed,
        );
        for (robot, r) in &self.robots {
            text.push_str(&format!(
                "\n{robot}: template {:?}, enrolments {}/{}, {}",
                r.template,
                r.enrolments.1,
                r.enrolments.0,
                r.comparison.summary()
            ));
            if !r.frame_errors.is_empty() {
                text.push_str(&format!(
                    "; frames without an estimate {:?}",
                    r.frame_errors
                ));
            }
        }
        text
    }
}

/// The settings of one replay.
#[derive(Debug)]
pub struct ReplayOptions<'a> {
    /// The server config (tracker, templates, robot limit).
    pub config: &'a ServerConfig,
    /// Templates given by robot.
    pub templates: BTreeMap<String, Template>,
    /// A template for every robot without its own.
    pub any_template: Option<Template>,
    /// Pace.
    pub speed: Speed,
}

struct Robot {
    state: RobotState,
    origin: TemplateOrigin,
    enrolments: (u64, u64),
    frame_errors: BTreeMap<String, u64>,
    recorded: Vec<Verdict>,
    replayed: Vec<Verdict>,
}

struct Replayer<'a> {
    options: &'a ReplayOptions<'a>,
    attached: BTreeMap<String, Template>,
    robots: BTreeMap<String, Robot>,
}

impl Replayer<'_> {
    fn robot(&mut self, robot_id: &str) -> &mut Robot {
        let options = self.options;
        let attached = &self.attached;
        self.robots.entry(robot_id.to_string()).or_insert_with(|| {
            let config_path = options.config.template_path(robot_id);
            let (template, origin) = if let Some(t) = options.templates.get(robot_id) {
                (Some(t.clone()), TemplateOrigin::Given)
            } else if let Some(t) = attached.get(robot_id) {
                (Some(t.clone()), TemplateOrigin::Recording)
            } else if let Some(t) = options.any_template.as_ref() {
                (Some(t.clone()), TemplateOrigin::Given)
            } else if let Some(t) = config_path
                .filter(|p| p.is_file())
                .and_then(|p| Template::load(&p).ok())
            {
                (Some(t), TemplateOrigin::Config)
            } else {
                (None, TemplateOrigin::None)
            };
            // No template path: replayed enrolments must not overwrite a file.
            let mut state = RobotState::new(robot_id, None, &options.config.track);
            if let Some(template) = template {
                state.set_template(template);
            }
            Robot {
                state,
                origin,
                enrolments: (0, 0),
                frame_errors: BTreeMap::new(),
                recorded: Vec::new(),
                replayed: Vec::new(),
            }
        })
    }
}

/// How far a replay is, for progress lines.
#[derive(Debug, Clone, Copy, Default)]
pub struct ReplayProgress {
    /// Messages read so far.
    pub messages: u64,
    /// Stereo frames rebuilt so far.
    pub frames: u64,
    /// Pairs processed so far.
    pub pairs: u64,
}

/// Replays `input` through `perception` into `output` (a copy of `input`
/// plus the new estimates; an earlier replay's estimates are not copied).
/// `progress` is called after every message (it decides what to print).
pub fn replay<W: Write + Seek>(
    perception: &mut Perception,
    input: &Recording,
    output: &mut McapWriter<W>,
    options: &ReplayOptions<'_>,
    progress: &mut dyn FnMut(ReplayProgress),
) -> Result<ReplaySummary, RecordingError> {
    let mut attached = BTreeMap::new();
    for (robot, text) in input.templates() {
        let origin = std::path::PathBuf::from(super::template_attachment(&robot));
        match Template::from_json(&text, &origin) {
            Ok(template) => {
                attached.insert(robot, template);
            }
            Err(err) => tracing::warn!(robot, "attached template unreadable: {err}"),
        }
    }
    let now_ns = sf_shared::unix_time_ns();
    // The output is self-contained: the templates it was replayed with
    // (a given one over the recording's own).
    let mut used = attached.clone();
    used.extend(options.templates.clone());
    for (robot, template) in &used {
        output.attach_template(robot, &template.to_json(), now_ns)?;
    }
    let mut replayer = Replayer {
        options,
        attached,
        robots: BTreeMap::new(),
    };
    let mut pairer = FramePairer::new(PairerConfig {
        max_robots: options.config.server.max_robots,
        ..PairerConfig::default()
    });
    let start = sf_shared::monotonic_now();
    let mut pacer = Pacer::default();
    let (mut messages, mut frames, mut pairs) = (0u64, 0u64, 0u64);
    let mut entries = input.entries()?;
    for entry in entries.by_ref() {
        progress(ReplayProgress {
            messages,
            frames,
            pairs,
        });
        let entry = entry?;
        messages += 1;
        let topic = entry.message.channel.topic.as_str();
        if topic.rsplit('/').next() != Some(REPLAY_CHUNK) {
            output.copy(&entry.message)?;
        }
        match entry.decoded {
            Decoded::Frame { key: _, frame } => {
                frames += 1;
                let log_ns = entry.message.log_time;
                let Some(pair) = pairer.accept(*frame) else {
                    continue;
                };
                if options.speed == Speed::Recorded {
                    let due = pacer.due(log_ns, sf_shared::monotonic_now());
                    std::thread::sleep(due.saturating_duration_since(sf_shared::monotonic_now()));
                }
                pairs += 1;
                process(perception, &mut replayer, output, &pair, log_ns)?;
            }
            Decoded::Estimate {
                replayed: false,
                estimate,
            } => {
                let verdict = Verdict::from(&estimate);
                replayer.robot(&estimate.robot_id).recorded.push(verdict);
            }
            Decoded::Command(command) => {
                let robot = replayer.robot(&command.robot_id);
                // The template is stamped with the recorded command's time,
                // so two replays make the same template.
                let issued_ns = command.issued_ns;
                let reply = match command.action {
                    CommandAction::EnrollTarget { person_index } => {
                        Some(perception.enrol(&mut robot.state, person_index, issued_ns))
                    }
                    // The live server held the frames it published people
                    // for; replay holds every processed one (a superset).
                    CommandAction::EnrollTargetInFrame {
                        person_index,
                        run_id,
                        frame_sequence,
                    } => Some(perception.enrol_in_frame(
                        &mut robot.state,
                        run_id,
                        frame_sequence,
                        person_index,
                        issued_ns,
                    )),
                    _ => None,
                };
                if let Some(reply) = reply {
                    robot.enrolments.0 += 1;
                    robot.enrolments.1 += u64::from(reply.ok);
                }
            }
            _ => {}
        }
    }
    let wall_s = start.elapsed().as_secs_f64();
    Ok(ReplaySummary {
        messages,
        frames,
        pairs,
        incomplete_frames: entries.dropped_frames(),
        log_time_jumps: pacer.jumps,
        speed: options.speed,
        wall_s,
        pairs_per_s: if wall_s > 0.0 {
            pairs as f64 / wall_s
        } else {
            0.0
        },
        robots: replayer
            .robots
            .into_iter()
            .map(|(id, r)| {
                let comparison = Comparison::of(&r.recorded, &r.replayed);
                (
                    id,
                    RobotSummary {
                        template: r.origin,
                        enrolments: r.enrolments,
                        frame_errors: r.frame_errors,
                        comparison,
                    },
                )
            })
            .collect(),
    })
}

fn process<W: Write + Seek>(
    perception: &mut Perception,
    replayer: &mut Replayer<'_>,
    output: &mut McapWriter<W>,
    pair: &StereoFrame,
    log_ns: u64,
) -> Result<(), RecordingError> {
    let robot = replayer.robot(&pair.robot_id);
    match perception.process(&mut robot.state, pair, sf_shared::monotonic_now()) {
        Ok(estimate) => {
            if let StereoImages::Pair { left_jpeg, .. } = &pair.images {
                robot.state.shown.push(ShownFrame {
                    run_id: pair.run_id,
                    sequence: pair.sequence,
                    left_jpeg: left_jpeg.clone(),
                });
            }
            robot.replayed.push(Verdict::from(&estimate));
            // A robot id the keys refuse cannot have been recorded from zenoh.
            if let Ok(keys) = RobotKeys::new(&pair.robot_id) {
                output.write_estimate(&replay_topic(&keys.target()), &estimate, log_ns)?;
            }
        }
        Err(err) => {
            *robot
                .frame_errors
                .entry(err.counter().to_string())
                .or_insert(0) += 1;
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::disallowed_methods, reason = "test code measures wall time")]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_damaged_log_time_is_not_waited_for() {
        let mut pacer = Pacer::default();
        let t = Instant::now();
        let t0_ns = 1_700_000_000_000 * MS;
        assert_eq!(pacer.due(t0_ns, t), t);
        assert_eq!(
            pacer.due(t0_ns + 100 * MS, t),
            t + Duration::from_millis(100)
        );
        // A bit flip in a log time: years ahead. Fed at once, the pace
        // starts again from it.
        let later = t + Duration::from_millis(150);
        assert_eq!(pacer.due(u64::MAX - 5, later), later);
        // Back to the real stamps: a jump back, again fed at once.
        let after = later + Duration::from_millis(10);
        assert_eq!(pacer.due(t0_ns + 200 * MS, after), after);
        assert_eq!(
            pacer.due(t0_ns + 300 * MS, after),
            after + Duration::from_millis(100)
        );
        assert_eq!(pacer.jumps, 2);
    }

    #[test]
    fn no_wait_is_longer_than_the_gap_bound() {
        let mut pacer = Pacer::default();
        let t = Instant::now();
        let stamps = [0, 10 * MS, 3_000 * MS, 3_010 * MS, 1, u64::MAX, 0];
        let mut previous_due = t;
        for (i, stamp) in stamps.into_iter().enumerate() {
            let now = t + Duration::from_millis(i as u64);
            let due = pacer.due(stamp, now);
            assert!(due <= previous_due.max(now) + MAX_RECORDED_GAP, "stamp {i}");
            previous_due = due;
        }
    }
}
