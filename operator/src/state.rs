//! What the console knows about one robot, assembled from the bus. Pure:
//! messages and their arrival times in, the console's JSON snapshot out.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use sf_shared::people::PeopleFrame;
use sf_shared::wire::{CommandAction, RobotStatus, TargetEstimate, Telemetry};

/// Left JPEGs kept, newest last: enough to find the image of the people
/// frame being shown (the server answers a frame well within this many).
pub const KEPT_FRAMES: usize = 32;

/// Points of the distance-time chart kept (several minutes at server rate).
pub const CHART_POINTS: usize = 1200;

/// A status older than this is shown as stale (the agent sends 10 a second).
pub const STATUS_STALE_AFTER: Duration = Duration::from_millis(1000);

pub use sf_foxglove_view::{AGENT_NODE, SERVER_NODE};

/// Why a click on a person is not turned into an enrolment.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ClickError {
    /// No people received yet.
    #[error("no people received yet")]
    NoPeople,
    /// No person with that index in the frame.
    #[error("frame {frame} has no person {index}")]
    NoSuchPerson {
        /// Frame.
        frame: u64,
        /// Index clicked.
        index: u32,
    },
}

/// One point of the distance-time chart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChartPoint {
    /// Seconds since the console started.
    pub t_s: f64,
    /// Range, metres (`None`: no target in that frame).
    pub range_m: Option<f64>,
    /// Commanded forward speed at the time, m/s.
    pub commanded_m_per_s: f64,
}

/// The console's view of one robot.
#[derive(Debug)]
pub struct ConsoleState {
    robot_id: String,
    started: Instant,
    status: Option<(RobotStatus, Instant)>,
    target: Option<(TargetEstimate, Instant)>,
    people: Option<(PeopleFrame, Instant)>,
    left_jpegs: VecDeque<(u64, Vec<u8>)>,
    chart: VecDeque<ChartPoint>,
    alive: BTreeSet<String>,
    telemetry: BTreeMap<String, Telemetry>,
    commands_sent: BTreeMap<String, u64>,
    last_command: Option<String>,
}

impl ConsoleState {
    /// An empty view of `robot_id`.
    pub fn new(robot_id: &str, now: Instant) -> Self {
        Self {
            robot_id: robot_id.to_string(),
            started: now,
            status: None,
            target: None,
            people: None,
            left_jpegs: VecDeque::new(),
            chart: VecDeque::new(),
            alive: BTreeSet::new(),
            telemetry: BTreeMap::new(),
            commands_sent: BTreeMap::new(),
            last_command: None,
        }
    }

    /// A robot status arrived.
    pub fn on_status(&mut self, status: RobotStatus, now: Instant) {
        if status.robot_id == self.robot_id {
            self.status = Some((status, now));
        }
    }

    /// A target estimate arrived; it adds a chart point.
    pub fn on_target(&mut self, estimate: TargetEstimate, now: Instant) {
        if estimate.robot_id != self.robot_id {
            return;
        }
        let tracked = matches!(
            estimate.state,
            sf_shared::wire::TrackState::Tracking | sf_shared::wire::TrackState::Coasting
        );
        let range_m = (tracked && estimate.range_m.is_finite()).then_some(estimate.range_m);
        let commanded_m_per_s = self
            .status
            .as_ref()
            .map_or(0.0, |(s, _)| s.commanded.linear_m_per_s);
        if self.chart.len() >= CHART_POINTS {
            self.chart.pop_front();
        }
        self.chart.push_back(ChartPoint {
            t_s: now.duration_since(self.started).as_secs_f64(),
            range_m,
            commanded_m_per_s,
        });
        self.target = Some((estimate, now));
    }

    /// A people frame arrived.
    pub fn on_people(&mut self, people: PeopleFrame, now: Instant) {
        if people.robot_id == self.robot_id {
            self.people = Some((people, now));
        }
    }

    /// A left JPEG of frame `sequence` arrived.
    pub fn on_left_jpeg(&mut self, sequence: u64, jpeg: Vec<u8>) {
        if self.left_jpegs.back().is_some_and(|(s, _)| *s == sequence) {
            return;
        }
        if self.left_jpegs.len() >= KEPT_FRAMES {
            self.left_jpegs.pop_front();
        }
        self.left_jpegs.push_back((sequence, jpeg));
    }

    /// A node's liveliness token came (`true`) or went.
    pub fn on_alive(&mut self, node: &str, alive: bool) {
        if alive {
            self.alive.insert(node.to_string());
        } else {
            self.alive.remove(node);
        }
    }

    /// A node's telemetry arrived.
    pub fn on_telemetry(&mut self, telemetry: Telemetry) {
        if telemetry.robot_id == self.robot_id {
            self.telemetry.insert(telemetry.node.clone(), telemetry);
        }
    }

    /// The console sent a command (counted for its telemetry and shown).
    pub fn on_command_sent(&mut self, action: &CommandAction) {
        let name = action_name(action);
        *self.commands_sent.entry(name.to_string()).or_insert(0) += 1;
        self.last_command = Some(name.to_string());
    }

    /// Commands sent so far, per action.
    pub fn commands_sent(&self) -> &BTreeMap<String, u64> {
        &self.commands_sent
    }

    /// The JPEG to show with the newest people: that frame's own, else the
    /// newest one (then the outlines are not drawn on it).
    pub fn image(&self) -> Option<(u64, &[u8])> {
        let wanted = self.people.as_ref().map(|(p, _)| p.frame_sequence);
        wanted
            .and_then(|w| self.left_jpegs.iter().rev().find(|(s, _)| *s == w))
            .or_else(|| self.left_jpegs.back())
            .map(|(s, j)| (*s, j.as_slice()))
    }

    /// The enrolment a click on person `index` of frame
    /// `run_id`/`frame_sequence` asks for: that frame named, so the server
    /// enrols from it even when newer frames came since (it keeps its last
    /// few; an older one it refuses, counted as `enrol_frame_not_held` in
    /// its telemetry, which the snapshot shows). An index is checked here
    /// when the frame is the newest the console holds.
    pub fn enrol_click(
        &self,
        run_id: u64,
        frame_sequence: u64,
        index: u32,
    ) -> Result<CommandAction, ClickError> {
        let Some((people, _)) = &self.people else {
            return Err(ClickError::NoPeople);
        };
        if people.run_id == run_id
            && people.frame_sequence == frame_sequence
            && !people.people.iter().any(|p| p.index == index)
        {
            return Err(ClickError::NoSuchPerson {
                frame: frame_sequence,
                index,
            });
        }
        Ok(CommandAction::EnrollTargetInFrame {
            person_index: Some(index),
            run_id,
            frame_sequence,
        })
    }

    /// A counter of the server's last telemetry for this robot.
    fn server_counter(&self, name: &str) -> Option<u64> {
        self.telemetry
            .get(SERVER_NODE)
            .and_then(|t| t.counters.get(name).copied())
    }

    /// What the console page shows, as JSON.
    pub fn snapshot(&self, now: Instant) -> Value {
        let age_s = |at: &Instant| now.duration_since(*at).as_secs_f64();
        let status = self.status.as_ref().map(|(s, at)| {
            json!({
                "age_s": age_s(at),
                "stale": now.duration_since(*at) > STATUS_STALE_AFTER,
                "controller": s.controller,
                "stop_reason": s.stop_reason,
                "battery_v": finite(s.battery_v),
                "link_up": s.link_up,
                "motors_enabled": s.motors_enabled,
                "commanded_m_per_s": finite(s.commanded.linear_m_per_s),
                "commanded_rad_per_s": finite(s.commanded.angular_rad_per_s),
                "velocity_m_per_s": finite(s.velocity.linear_m_per_s),
                "pose": {"x_m": finite(s.pose.x_m), "y_m": finite(s.pose.y_m), "theta_rad": finite(s.pose.theta_rad)},
            })
        });
        let target = self.target.as_ref().map(|(t, at)| {
            json!({
                "age_s": age_s(at),
                "frame_sequence": t.frame_sequence,
                "state": t.state,
                "range_m": finite(t.range_m),
                "bearing_rad": finite(t.bearing_rad),
                "sigma_range_m": finite(t.sigma_range_m),
                "similarity": finite(t.similarity),
                "ambiguous": t.ambiguous,
            })
        });
        let image_sequence = self.image().map(|(s, _)| s);
        let people = self.people.as_ref().map(|(p, at)| {
            json!({
                "age_s": age_s(at),
                // As text: a 64-bit run id is past what a JavaScript number
                // holds exactly (`frame.run_id` is rounded there).
                "run_id": p.run_id.to_string(),
                "frame": p,
                // Outlines belong on the image only when it is their frame.
                "matches_image": image_sequence == Some(p.frame_sequence),
            })
        });
        let chart: Vec<Value> = self
            .chart
            .iter()
            .map(|p| json!([p.t_s, p.range_m, p.commanded_m_per_s]))
            .collect();
        json!({
            "robot_id": self.robot_id,
            "now_s": now.duration_since(self.started).as_secs_f64(),
            "status": status,
            "target": target,
            "people": people,
            "image_sequence": image_sequence,
            "alive": self.alive,
            "server_alive": self.alive.contains(SERVER_NODE),
            "agent_alive": self.alive.contains(AGENT_NODE),
            "chart": chart,
            "commands_sent": self.commands_sent,
            "last_command": self.last_command,
            // The server's enrolments, and its refusals of a named frame it
            // no longer holds (the page says so when this grows).
            "enrolments": self.server_counter("enrolments"),
            "enrol_frame_not_held": self.server_counter("enrol_frame_not_held"),
        })
    }
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The JSON view's name of an action (`e_stop`, `enroll_target`, ...).
pub fn action_name(action: &CommandAction) -> &'static str {
    match action {
        CommandAction::StartFollowing => "start_following",
        CommandAction::StopFollowing => "stop_following",
        CommandAction::EnrollTarget { .. } => "enroll_target",
        CommandAction::EnrollTargetInFrame { .. } => "enroll_target_in_frame",
        CommandAction::EStop => "e_stop",
        CommandAction::ClearEStop => "clear_e_stop",
    }
}

#[cfg(test)]
#[allow(clippy::disallowed_methods, reason = "test code measures wall time")]
mod tests {
    use super::*;
    use sf_shared::people::PersonView;

    fn people(sequence: u64, count: u32) -> PeopleFrame {
        PeopleFrame {
            robot_id: "r1".into(),
            run_id: 7,
            frame_sequence: sequence,
            capture_ns: 0,
            image_width_px: 640,
            image_height_px: 480,
            people: (0..count)
                .map(|index| PersonView {
                    index,
                    bbox_px: [0.0, 0.0, 10.0, 10.0],
                    keypoints: vec![],
                    similarity: None,
                })
                .collect(),
            target_index: None,
            limbs: vec![],
            template_rgb: None,
        }
    }

    #[test]
    fn a_click_names_the_frame_it_was_on() {
        let now = Instant::now();
        let mut state = ConsoleState::new("r1", now);
        assert_eq!(state.enrol_click(7, 1, 0), Err(ClickError::NoPeople));
        state.on_people(people(5, 2), now);
        let in_frame = |frame_sequence, person_index| {
            Ok(CommandAction::EnrollTargetInFrame {
                person_index: Some(person_index),
                run_id: 7,
                frame_sequence,
            })
        };
        assert_eq!(state.enrol_click(7, 5, 1), in_frame(5, 1));
        assert!(matches!(
            state.enrol_click(7, 5, 2),
            Err(ClickError::NoSuchPerson { .. })
        ));
        // Frame 5 after frame 6 came: still frame 5 (the server decides
        // whether it holds it).
        state.on_people(people(6, 2), now);
        assert_eq!(state.enrol_click(7, 5, 1), in_frame(5, 1));
        // Another robot's people are not ours.
        let mut other = people(9, 1);
        other.robot_id = "r2".into();
        state.on_people(other, now);
        assert!(matches!(
            state.enrol_click(7, 6, 2),
            Err(ClickError::NoSuchPerson { .. })
        ));
        let snapshot = state.snapshot(now);
        assert_eq!(snapshot["people"]["run_id"], "7");
        assert!(snapshot["enrol_frame_not_held"].is_null());
        state.on_telemetry(Telemetry {
            node: SERVER_NODE.into(),
            robot_id: "r1".into(),
            counters: [("enrol_frame_not_held".to_string(), 3)].into(),
            ..Telemetry::default()
        });
        assert_eq!(state.snapshot(now)["enrol_frame_not_held"], 3);
    }

    #[test]
    fn the_image_shown_is_the_people_frames_own() {
        let now = Instant::now();
        let mut state = ConsoleState::new("r1", now);
        for s in 1..=(KEPT_FRAMES as u64 + 5) {
            state.on_left_jpeg(s, vec![s as u8]);
        }
        assert_eq!(state.left_jpegs.len(), KEPT_FRAMES);
        let newest = KEPT_FRAMES as u64 + 5;
        assert_eq!(state.image().map(|(s, _)| s), Some(newest));
        state.on_people(people(newest - 3, 1), now);
        assert_eq!(state.image().map(|(s, _)| s), Some(newest - 3));
        let snapshot = state.snapshot(now);
        assert_eq!(snapshot["people"]["matches_image"], true);
        // A frame no longer held: the newest image, outlines not drawn.
        state.on_people(people(1, 1), now);
        assert_eq!(state.image().map(|(s, _)| s), Some(newest));
        assert_eq!(state.snapshot(now)["people"]["matches_image"], false);
    }

    #[test]
    fn liveliness_and_commands_show_in_the_snapshot() {
        let now = Instant::now();
        let mut state = ConsoleState::new("r1", now);
        state.on_alive(SERVER_NODE, true);
        state.on_alive(AGENT_NODE, true);
        state.on_alive(AGENT_NODE, false);
        state.on_command_sent(&CommandAction::EStop);
        state.on_command_sent(&CommandAction::EStop);
        let snapshot = state.snapshot(now);
        assert_eq!(snapshot["server_alive"], true);
        assert_eq!(snapshot["agent_alive"], false);
        assert_eq!(snapshot["commands_sent"]["e_stop"], 2);
        assert_eq!(snapshot["last_command"], "e_stop");
        assert!(snapshot["status"].is_null());
    }
}
