//! Transport of a stereo pair: one message or two halves, and pairing the
//! halves again on the server.
//!
//! zenoh sends a message of up to one batch (64 KB) as a unit; anything
//! larger is fragmented, and on a lossy link one lost fragment loses the whole
//! message (zenoh 1.x reassembles fragments only when all arrive). Splitting a pair into a `Left`
//! and a `Right` half with the same sequence number ([`encode_for_transport`]
//! with a budget such as [`HALF_BATCH_BUDGET_BYTES`]) keeps each message
//! inside one batch, but a pair still needs every IP packet of both halves:
//! measured on a lossy link, halves delivered no more complete pairs than one
//! message and left orphan halves behind (`docs/transport.md`). The default
//! is therefore one message per pair ([`DEFAULT_MAX_MESSAGE_BYTES`] has no
//! limit); the split stays available as a configured budget.
//!
//! The server feeds every received frame to a [`FramePairer`], which hands
//! back complete pairs. It keeps at most a small window of incomplete halves
//! per robot and a bounded number of robots, never a growing queue, and
//! counts everything it throws away and why ([`PairerStats`]). It only ever
//! moves forward: a pair older than one already emitted is useless to a
//! tracker and is dropped as late. No I/O and no clock: staleness is measured
//! in sequence numbers.

use std::collections::{BTreeMap, HashMap};

use crate::wire::{self, StereoFrame, StereoImages};

/// Default budget for one encoded `StereoFrame`: none, a pair always goes as
/// one message (the measurement in `docs/transport.md` found no gain in
/// splitting).
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = usize::MAX;

/// A budget that splits any pair which would not fit one zenoh batch: 48 KiB,
/// a quarter below the 65 535-byte batch so that zenoh's own headers and a
/// larger than usual JPEG never push a half into fragmentation.
pub const HALF_BATCH_BUDGET_BYTES: usize = 48 * 1024;

/// The payloads to publish for one captured pair, in order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outgoing {
    /// The encoded pair fits the budget: one message.
    Whole(Vec<u8>),
    /// Too large for one message: the encoded left half, then the right half.
    Halves {
        /// Encoded `StereoImages::Left` frame.
        left: Vec<u8>,
        /// Encoded `StereoImages::Right` frame.
        right: Vec<u8>,
    },
}

impl Outgoing {
    /// The payloads in publishing order.
    pub fn payloads(&self) -> Vec<&[u8]> {
        match self {
            Outgoing::Whole(bytes) => vec![bytes],
            Outgoing::Halves { left, right } => vec![left, right],
        }
    }

    /// Bytes of all payloads together.
    pub fn total_bytes(&self) -> usize {
        self.payloads().iter().map(|p| p.len()).sum()
    }
}

/// Encodes `frame` for publishing: one message while the encoded pair is at
/// most `max_message_bytes`, else its two halves. A frame that already is a
/// half goes out as it is. `0` always splits, `usize::MAX` never does.
pub fn encode_for_transport(frame: StereoFrame, max_message_bytes: usize) -> Outgoing {
    let whole = wire::encode(&frame);
    if whole.len() <= max_message_bytes {
        return Outgoing::Whole(whole);
    }
    match split_pair(frame) {
        Ok((left, right)) => Outgoing::Halves {
            left: wire::encode(&left),
            right: wire::encode(&right),
        },
        Err(_half) => Outgoing::Whole(whole),
    }
}

/// Splits a `Pair` frame into its `Left` and `Right` halves, which share
/// every other field. A frame that is already a half comes back as `Err`.
// The `Err` hands the caller's frame back unchanged (it is a half already);
// boxing it would allocate on every publish for no gain.
#[allow(clippy::result_large_err)]
pub fn split_pair(frame: StereoFrame) -> Result<(StereoFrame, StereoFrame), StereoFrame> {
    let StereoFrame {
        robot_id,
        run_id,
        sequence,
        left_capture_ns,
        right_capture_ns,
        camera,
        images,
    } = frame;
    let half = |images| StereoFrame {
        robot_id: robot_id.clone(),
        run_id,
        sequence,
        left_capture_ns,
        right_capture_ns,
        camera: camera.clone(),
        images,
    };
    match images {
        StereoImages::Pair {
            left_jpeg,
            right_jpeg,
        } => Ok((
            half(StereoImages::Left(left_jpeg)),
            half(StereoImages::Right(right_jpeg)),
        )),
        images => Err(half(images)),
    }
}

/// Bounds of a [`FramePairer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PairerConfig {
    /// Sequence numbers an incomplete half may trail the newest sequence seen
    /// from its robot before it is dropped as stale; this is also the most
    /// halves held per robot. At 15 Hz, 4 is 267 ms.
    pub window: u64,
    /// Robots tracked at once; the one silent the longest is forgotten when a
    /// new one appears beyond this.
    pub max_robots: usize,
}

impl Default for PairerConfig {
    fn default() -> Self {
        Self {
            window: 4,
            max_robots: 16,
        }
    }
}

/// What a [`FramePairer`] did with its input, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PairerStats {
    /// Pairs that arrived as one message and were emitted.
    pub emitted_whole: u64,
    /// Pairs joined from two halves and emitted.
    pub emitted_joined: u64,
    /// A half already held, or a pair or half of the last emitted sequence.
    pub dropped_duplicate: u64,
    /// A half or pair older than the last emitted pair.
    pub dropped_late: u64,
    /// Incomplete halves that fell out of the window (or were held when
    /// their robot restarted).
    pub dropped_stale: u64,
    /// Incomplete halves older than a pair that was emitted.
    pub dropped_superseded: u64,
    /// Pairs of halves with one sequence that came from different captures
    /// (capture times or camera settings differ); both halves are dropped.
    pub dropped_mismatched: u64,
    /// Incomplete halves lost because their robot was forgotten.
    pub dropped_evicted: u64,
    /// Times a robot's frames came with a new run id: its agent restarted,
    /// so its order began again.
    pub robot_restarts: u64,
    /// Frames of a run id that a newer run of the same robot replaced (an
    /// old process's last frames after a quick restart).
    pub dropped_retired_run: u64,
}

impl PairerStats {
    /// Pairs emitted, whole or joined.
    pub fn emitted(&self) -> u64 {
        self.emitted_whole + self.emitted_joined
    }

    /// Input messages (halves or pairs) dropped for any reason.
    pub fn dropped_messages(&self) -> u64 {
        self.dropped_duplicate
            + self.dropped_late
            + self.dropped_stale
            + self.dropped_superseded
            + 2 * self.dropped_mismatched
            + self.dropped_evicted
            + self.dropped_retired_run
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Emitted {
    sequence: u64,
    capture_ns: u64,
}

/// Run ids remembered per robot as replaced, so an old process's stragglers
/// cannot take the order back from its successor.
const RETIRED_RUNS_KEPT: usize = 4;

#[derive(Debug, Default)]
struct RobotWindow {
    /// The run whose order is followed.
    run_id: Option<u64>,
    /// Runs replaced by a newer one, newest last (at most [`RETIRED_RUNS_KEPT`]).
    retired_runs: std::collections::VecDeque<u64>,
    /// Incomplete halves by sequence.
    pending: BTreeMap<u64, (Side, StereoFrame)>,
    last_emitted: Option<Emitted>,
    newest_seen: Option<u64>,
    /// Pairer-wide input count when this robot last sent something.
    last_active: u64,
}

/// Joins `Left`/`Right` halves into pairs, passes whole pairs through, and
/// drops what is late, duplicated, stale or mismatched.
#[derive(Debug)]
pub struct FramePairer {
    config: PairerConfig,
    robots: HashMap<String, RobotWindow>,
    stats: PairerStats,
    inputs: u64,
}

impl Default for FramePairer {
    fn default() -> Self {
        Self::new(PairerConfig::default())
    }
}

impl FramePairer {
    /// A pairer with these bounds (0 for either is taken as 1, so a half
    /// always has somewhere to wait).
    pub fn new(config: PairerConfig) -> Self {
        let config = PairerConfig {
            window: config.window.max(1),
            max_robots: config.max_robots.max(1),
        };
        Self {
            config,
            robots: HashMap::new(),
            stats: PairerStats::default(),
            inputs: 0,
        }
    }

    /// The bounds in force.
    pub fn config(&self) -> PairerConfig {
        self.config
    }

    /// Counters since creation.
    pub fn stats(&self) -> PairerStats {
        self.stats
    }

    /// Frames accepted since creation.
    pub fn inputs(&self) -> u64 {
        self.inputs
    }

    /// Incomplete halves held, over all robots; never more than
    /// `window * max_robots`.
    pub fn pending_halves(&self) -> usize {
        self.robots.values().map(|r| r.pending.len()).sum()
    }

    /// Robots currently tracked; never more than `max_robots`.
    pub fn robots_tracked(&self) -> usize {
        self.robots.len()
    }

    /// Takes one received frame; returns a complete `Pair` frame when this
    /// input is, or completes, a pair newer than the last one emitted for
    /// its robot.
    pub fn accept(&mut self, frame: StereoFrame) -> Option<StereoFrame> {
        self.inputs += 1;
        self.make_room_for(&frame.robot_id);
        let window = self.config.window;
        let stats = &mut self.stats;
        let robot = self.robots.entry(frame.robot_id.clone()).or_default();
        robot.last_active = self.inputs;
        let seq = frame.sequence;

        // Sequence numbers are ordered within one run id only. A new run id
        // is a restarted agent: forget the old order at once rather than drop
        // the new run's frames as late until its counter catches up (and
        // without asking the clocks, which may have stepped).
        match robot.run_id {
            Some(run) if run == frame.run_id => {}
            Some(_) if robot.retired_runs.contains(&frame.run_id) => {
                stats.dropped_retired_run += 1;
                return None;
            }
            Some(run) => {
                stats.robot_restarts += 1;
                stats.dropped_stale += robot.pending.len() as u64;
                robot.pending.clear();
                robot.last_emitted = None;
                robot.newest_seen = None;
                if robot.retired_runs.len() >= RETIRED_RUNS_KEPT {
                    robot.retired_runs.pop_front();
                }
                robot.retired_runs.push_back(run);
                robot.run_id = Some(frame.run_id);
            }
            None => robot.run_id = Some(frame.run_id),
        }

        if let Some(last) = robot.last_emitted {
            if seq <= last.sequence {
                if seq == last.sequence {
                    stats.dropped_duplicate += 1;
                    return None;
                } else {
                    stats.dropped_late += 1;
                    return None;
                }
            }
        }

        let side = match &frame.images {
            StereoImages::Pair { .. } => None,
            StereoImages::Left(_) => Some(Side::Left),
            StereoImages::Right(_) => Some(Side::Right),
        };
        let Some(side) = side else {
            stats.emitted_whole += 1;
            Self::record_emitted(robot, &frame, stats);
            return Some(frame);
        };

        let newest = match robot.newest_seen {
            Some(newest) if seq.saturating_add(window) <= newest => {
                // Its partner, had it come first, would already be dropped.
                stats.dropped_stale += 1;
                return None;
            }
            Some(newest) => newest.max(seq),
            None => seq,
        };
        robot.newest_seen = Some(newest);

        let out = match robot.pending.remove(&seq) {
            Some(held) if held.0 == side => {
                robot.pending.insert(seq, held);
                stats.dropped_duplicate += 1;
                None
            }
            Some((_, held)) => {
                let (left, right) = match side {
                    Side::Left => (frame, held),
                    Side::Right => (held, frame),
                };
                match join(left, right) {
                    Some(pair) => {
                        stats.emitted_joined += 1;
                        Self::record_emitted(robot, &pair, stats);
                        Some(pair)
                    }
                    None => {
                        stats.dropped_mismatched += 1;
                        None
                    }
                }
            }
            None => {
                robot.pending.insert(seq, (side, frame));
                None
            }
        };
        // Keep only halves within the window below the newest sequence.
        let kept = robot.pending.split_off(&newest.saturating_sub(window - 1));
        stats.dropped_stale += robot.pending.len() as u64;
        robot.pending = kept;
        out
    }

    /// Records an emitted pair and drops the older incomplete halves.
    fn record_emitted(robot: &mut RobotWindow, pair: &StereoFrame, stats: &mut PairerStats) {
        let seq = pair.sequence;
        robot.last_emitted = Some(Emitted {
            sequence: seq,
            capture_ns: pair.capture_ns(),
        });
        robot.newest_seen = Some(robot.newest_seen.map_or(seq, |n| n.max(seq)));
        let newer = robot.pending.split_off(&seq.saturating_add(1));
        stats.dropped_superseded += robot.pending.len() as u64;
        robot.pending = newer;
    }

    /// Forgets the robot silent the longest if `robot_id` is new and the
    /// robot bound is reached.
    fn make_room_for(&mut self, robot_id: &str) {
        if self.robots.contains_key(robot_id) || self.robots.len() < self.config.max_robots {
            return;
        }
        let oldest = self
            .robots
            .iter()
            .min_by_key(|(_, r)| r.last_active)
            .map(|(id, _)| id.clone());
        if let Some(gone) = oldest.and_then(|id| self.robots.remove(&id)) {
            self.stats.dropped_evicted += gone.pending.len() as u64;
        }
    }
}

/// Joins two halves of one capture; `None` when they are not from the same
/// capture (robot and sequence are known to agree; capture times and camera
/// settings must agree too).
fn join(left: StereoFrame, right: StereoFrame) -> Option<StereoFrame> {
    let same_capture = left.robot_id == right.robot_id
        && left.run_id == right.run_id
        && left.sequence == right.sequence
        && left.left_capture_ns == right.left_capture_ns
        && left.right_capture_ns == right.right_capture_ns
        && left.camera == right.camera;
    match (left.images, right.images) {
        (StereoImages::Left(left_jpeg), StereoImages::Right(right_jpeg)) if same_capture => {
            Some(StereoFrame {
                robot_id: left.robot_id,
                run_id: left.run_id,
                sequence: left.sequence,
                left_capture_ns: left.left_capture_ns,
                right_capture_ns: left.right_capture_ns,
                camera: left.camera,
                images: StereoImages::Pair {
                    left_jpeg,
                    right_jpeg,
                },
            })
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::CameraSettings;
    use proptest::prelude::*;

    fn camera() -> CameraSettings {
        CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 15.0,
            jpeg_quality: 80,
            exposure: None,
        }
    }

    /// A pair whose JPEG bytes name their robot, sequence and side, so that a
    /// mismatched join is visible in the output.
    fn pair(robot: &str, seq: u64, jpeg_len: usize) -> StereoFrame {
        let tag = |side: u8| {
            let mut bytes = vec![side];
            bytes.extend_from_slice(robot.as_bytes());
            bytes.extend_from_slice(&seq.to_le_bytes());
            bytes.resize(jpeg_len.max(bytes.len()), side);
            bytes
        };
        StereoFrame {
            robot_id: robot.to_string(),
            run_id: 1,
            sequence: seq,
            left_capture_ns: 1_000_000 + seq * 66_666_667,
            right_capture_ns: 1_000_500 + seq * 66_666_667,
            camera: camera(),
            images: StereoImages::Pair {
                left_jpeg: tag(b'L'),
                right_jpeg: tag(b'R'),
            },
        }
    }

    fn halves(robot: &str, seq: u64) -> (StereoFrame, StereoFrame) {
        split_pair(pair(robot, seq, 16)).expect("a pair splits")
    }

    fn decode_all(out: &Outgoing) -> Vec<StereoFrame> {
        out.payloads()
            .into_iter()
            .map(|p| wire::decode::<StereoFrame>(p).expect("our own payload decodes"))
            .collect()
    }

    #[test]
    fn by_default_even_a_large_pair_goes_as_one_message() {
        let frame = pair("r1", 7, 200_000);
        let out = encode_for_transport(frame.clone(), DEFAULT_MAX_MESSAGE_BYTES);
        assert!(matches!(out, Outgoing::Whole(_)));
        assert_eq!(decode_all(&out), vec![frame]);
    }

    #[test]
    fn a_pair_within_budget_goes_as_one_message() {
        let frame = pair("r1", 7, 20_000);
        let out = encode_for_transport(frame.clone(), HALF_BATCH_BUDGET_BYTES);
        assert!(matches!(out, Outgoing::Whole(_)));
        assert_eq!(decode_all(&out), vec![frame]);
    }

    #[test]
    fn a_pair_over_budget_goes_as_two_halves_that_pair_again() {
        let frame = pair("r1", 7, 30_000);
        let out = encode_for_transport(frame.clone(), HALF_BATCH_BUDGET_BYTES);
        let Outgoing::Halves { left, right } = &out else {
            panic!("60 kB pair was not split: {out:?}");
        };
        assert!(left.len() <= HALF_BATCH_BUDGET_BYTES && right.len() <= HALF_BATCH_BUDGET_BYTES);
        let frames = decode_all(&out);
        assert!(matches!(frames[0].images, StereoImages::Left(_)));
        assert!(matches!(frames[1].images, StereoImages::Right(_)));
        let mut pairer = FramePairer::default();
        assert_eq!(pairer.accept(frames[0].clone()), None);
        assert_eq!(pairer.accept(frames[1].clone()), Some(frame));
    }

    #[test]
    fn the_budget_is_on_the_encoded_message_inclusive() {
        let frame = pair("r1", 1, 1000);
        let exact = wire::encode(&frame).len();
        assert!(matches!(
            encode_for_transport(frame.clone(), exact),
            Outgoing::Whole(_)
        ));
        assert!(matches!(
            encode_for_transport(frame, exact - 1),
            Outgoing::Halves { .. }
        ));
    }

    #[test]
    fn a_half_is_sent_as_it_is_even_over_budget() {
        let (left, _) = halves("r1", 3);
        let out = encode_for_transport(left.clone(), 0);
        assert_eq!(decode_all(&out), vec![left]);
    }

    #[test]
    fn the_default_budget_leaves_room_below_the_zenoh_batch() {
        // zenoh's batch is 65 535 bytes including its own headers.
        const { assert!(HALF_BATCH_BUDGET_BYTES + 8 * 1024 <= 65_535) };
    }

    #[test]
    fn halves_pair_in_either_order() {
        let mut pairer = FramePairer::default();
        let (l, r) = halves("r1", 1);
        assert_eq!(pairer.accept(r), None);
        let out = pairer.accept(l).expect("pair completes");
        assert_eq!(out, pair("r1", 1, 16));
        assert_eq!(pairer.stats().emitted_joined, 1);
        assert_eq!(pairer.pending_halves(), 0);
    }

    #[test]
    fn a_duplicate_half_is_counted_and_does_not_complete_a_pair() {
        let mut pairer = FramePairer::default();
        let (l, r) = halves("r1", 1);
        assert_eq!(pairer.accept(l.clone()), None);
        assert_eq!(pairer.accept(l.clone()), None);
        assert_eq!(pairer.stats().dropped_duplicate, 1);
        assert!(pairer.accept(r.clone()).is_some());
        // Both halves again after the pair went out.
        assert_eq!(pairer.accept(l), None);
        assert_eq!(pairer.accept(r), None);
        assert_eq!(pairer.stats().dropped_duplicate, 3);
        assert_eq!(pairer.stats().emitted(), 1);
    }

    #[test]
    fn an_older_pair_after_a_newer_one_is_late() {
        let mut pairer = FramePairer::default();
        assert!(pairer.accept(pair("r1", 5, 8)).is_some());
        assert_eq!(pairer.accept(pair("r1", 4, 8)), None);
        let (l, _) = halves("r1", 3);
        assert_eq!(pairer.accept(l), None);
        assert_eq!(pairer.stats().dropped_late, 2);
    }

    #[test]
    fn an_emitted_pair_supersedes_older_incomplete_halves() {
        let mut pairer = FramePairer::default();
        let (l1, _) = halves("r1", 1);
        let (_, r2) = halves("r1", 2);
        let (l4, _) = halves("r1", 4);
        pairer.accept(l1);
        pairer.accept(r2);
        pairer.accept(l4);
        assert!(pairer.accept(pair("r1", 3, 8)).is_some());
        assert_eq!(pairer.stats().dropped_superseded, 2);
        // The newer half still waits for its partner.
        assert_eq!(pairer.pending_halves(), 1);
        assert!(pairer.accept(halves("r1", 4).1).is_some());
    }

    #[test]
    fn incomplete_halves_fall_out_of_the_window() {
        let mut pairer = FramePairer::new(PairerConfig {
            window: 3,
            max_robots: 4,
        });
        for seq in 0..10 {
            pairer.accept(halves("r1", seq).0);
            assert!(pairer.pending_halves() <= 3);
        }
        assert_eq!(pairer.stats().dropped_stale, 7);
        // The right half of a sequence already out of the window is stale too.
        assert_eq!(pairer.accept(halves("r1", 6).1), None);
        assert_eq!(pairer.stats().dropped_stale, 8);
        // One inside the window still pairs.
        assert!(pairer.accept(halves("r1", 8).1).is_some());
    }

    #[test]
    fn halves_of_different_captures_are_never_joined() {
        let mut pairer = FramePairer::default();
        let (l, _) = halves("r1", 1);
        let (_, mut r) = halves("r1", 1);
        r.left_capture_ns += 1;
        assert_eq!(pairer.accept(l), None);
        assert_eq!(pairer.accept(r), None);
        assert_eq!(pairer.stats().dropped_mismatched, 1);
        assert_eq!(pairer.pending_halves(), 0);
    }

    #[test]
    fn robots_are_paired_separately() {
        let mut pairer = FramePairer::default();
        let (a_l, a_r) = halves("a", 1);
        let (b_l, b_r) = halves("b", 1);
        assert_eq!(pairer.accept(a_l), None);
        assert_eq!(pairer.accept(b_r), None);
        assert_eq!(pairer.accept(a_r).map(|p| p.robot_id), Some("a".into()));
        assert_eq!(pairer.accept(b_l).map(|p| p.robot_id), Some("b".into()));
    }

    #[test]
    fn the_robot_silent_longest_is_forgotten_beyond_the_bound() {
        let mut pairer = FramePairer::new(PairerConfig {
            window: 4,
            max_robots: 2,
        });
        pairer.accept(halves("a", 1).0);
        pairer.accept(halves("b", 1).0);
        pairer.accept(halves("c", 1).0);
        assert_eq!(pairer.robots_tracked(), 2);
        assert_eq!(pairer.stats().dropped_evicted, 1);
        // "a" was forgotten: its right half now waits alone.
        assert_eq!(pairer.accept(halves("a", 1).1), None);
        assert!(pairer.accept(halves("c", 1).1).is_some());
    }

    #[test]
    fn a_restarted_robot_is_followed_again_at_once() {
        let mut pairer = FramePairer::default();
        assert!(pairer.accept(pair("r1", 500, 8)).is_some());
        // A new run: counter back to 0, and its clock stepped back too (the
        // capture time is earlier than frame 500's), so only the run id tells.
        let restart = |seq| StereoFrame {
            run_id: 2,
            ..pair("r1", seq, 8)
        };
        assert!(pairer.accept(restart(0)).is_some());
        assert_eq!(pairer.stats().robot_restarts, 1);
        // A duplicate of the new frame 0 is not another restart.
        assert_eq!(pairer.accept(restart(0)), None);
        assert_eq!(pairer.stats().dropped_duplicate, 1);
        // The old process's last frame, high sequence and all, is refused:
        // it neither blocks the new run nor takes the order back.
        assert_eq!(pairer.accept(pair("r1", 501, 8)), None);
        assert_eq!(pairer.stats().dropped_retired_run, 1);
        assert!(pairer.accept(restart(1)).is_some());
        assert_eq!(pairer.stats().robot_restarts, 1);
    }

    #[test]
    fn within_one_run_a_lower_sequence_is_late_whatever_its_capture_time() {
        let mut pairer = FramePairer::default();
        assert!(pairer.accept(pair("r1", 500, 8)).is_some());
        let mut lower = pair("r1", 3, 8);
        lower.left_capture_ns = pair("r1", 900, 8).left_capture_ns;
        assert_eq!(pairer.accept(lower), None);
        assert_eq!(pairer.stats().dropped_late, 1);
        assert_eq!(pairer.stats().robot_restarts, 0);
    }

    /// One delivery event: which original frame, how, and how often.
    #[derive(Debug, Clone)]
    struct Sent {
        robot: usize,
        seq: u64,
        /// 0: as a whole pair, 1: left half, 2: right half.
        part: u8,
    }

    fn message(sent: &Sent) -> StereoFrame {
        let robot = format!("r{}", sent.robot);
        let frame = pair(&robot, sent.seq, 4);
        match sent.part {
            0 => frame,
            1 => split_pair(frame).expect("pair").0,
            _ => split_pair(frame).expect("pair").1,
        }
    }

    /// Robots publish pairs 0..n, some whole and some split; the network
    /// loses, duplicates and reorders messages (each moves up to `jitter`
    /// places).
    fn network() -> impl Strategy<Value = Vec<Sent>> {
        (1usize..4, 1u64..40, 0usize..12).prop_flat_map(|(robots, frames, jitter)| {
            let total = robots * frames as usize;
            (
                proptest::collection::vec(any::<bool>(), total),
                proptest::collection::vec((0u8..10, 0u8..10, 0usize..=jitter), 2 * total),
            )
                .prop_map(move |(split, fate)| {
                    let mut out: Vec<(usize, Sent)> = Vec::new();
                    let mut fates = fate.into_iter();
                    for seq in 0..frames {
                        for robot in 0..robots {
                            let parts: &[u8] = if split[robot * frames as usize + seq as usize] {
                                &[1, 2]
                            } else {
                                &[0]
                            };
                            for &part in parts {
                                let (loss, dup, shift) = fates.next().unwrap_or((9, 9, 0));
                                let copies = match (loss, dup) {
                                    (0 | 1, _) => 0,
                                    (_, 0) => 2,
                                    _ => 1,
                                };
                                for _ in 0..copies {
                                    let at = out.len() + shift;
                                    out.push((at, Sent { robot, seq, part }));
                                }
                            }
                        }
                    }
                    out.sort_by_key(|(at, _)| *at);
                    out.into_iter().map(|(_, s)| s).collect()
                })
        })
    }

    proptest! {
        #[test]
        fn never_a_mismatched_pair_never_beyond_its_bounds(
            sent in network(), window in 1u64..6, max_robots in 1usize..4,
        ) {
            let config = PairerConfig { window, max_robots };
            let mut pairer = FramePairer::new(config);
            let mut last: HashMap<String, u64> = HashMap::new();
            let mut emitted = 0u64;
            let robots = sent.iter().map(|s| s.robot).collect::<std::collections::HashSet<_>>().len();
            for s in &sent {
                if let Some(out) = pairer.accept(message(s)) {
                    emitted += 1;
                    // Left and right are the two images of one original pair.
                    prop_assert_eq!(&out, &pair(&out.robot_id, out.sequence, 4));
                    // Each robot's pairs come out in increasing order, each
                    // once, while the robot is not forgotten for lack of room.
                    if let Some(prev) = last.insert(out.robot_id.clone(), out.sequence) {
                        prop_assert!(
                            out.sequence > prev || robots > max_robots,
                            "{} after {}", out.sequence, prev
                        );
                    }
                }
                prop_assert!(pairer.robots_tracked() <= max_robots);
                prop_assert!(pairer.pending_halves() as u64 <= window * max_robots as u64);
                for robot in pairer.robots.values() {
                    prop_assert!(robot.pending.len() as u64 <= window);
                }
            }
            // Every input is emitted, dropped with a reason, or still waiting.
            let stats = pairer.stats();
            prop_assert_eq!(stats.emitted(), emitted);
            prop_assert_eq!(
                pairer.inputs(),
                stats.emitted_whole + 2 * stats.emitted_joined + stats.dropped_messages()
                    + pairer.pending_halves() as u64
            );
            prop_assert_eq!(stats.robot_restarts, 0);
        }

        #[test]
        fn in_order_delivery_emits_every_pair_that_arrived_complete(
            frames in 1u64..60, lost in proptest::collection::vec(0u8..10, 120),
        ) {
            let mut pairer = FramePairer::default();
            let mut complete = 0;
            for seq in 0..frames {
                let (l, r) = halves("r1", seq);
                let left_arrives = lost[2 * seq as usize] != 0;
                let right_arrives = lost[2 * seq as usize + 1] != 0;
                let mut out = None;
                if left_arrives { out = pairer.accept(l); }
                if right_arrives { out = out.or(pairer.accept(r)); }
                if left_arrives && right_arrives {
                    complete += 1;
                    prop_assert_eq!(out, Some(pair("r1", seq, 16)));
                } else {
                    prop_assert_eq!(out, None);
                }
            }
            prop_assert_eq!(pairer.stats().emitted_joined, complete);
        }

        #[test]
        fn encoded_halves_never_exceed_a_budget_the_halves_fit(
            left_len in 0usize..40_000, right_len in 0usize..40_000, budget in 0usize..90_000,
        ) {
            let mut frame = pair("r1", 9, 0);
            frame.images = StereoImages::Pair { left_jpeg: vec![1; left_len], right_jpeg: vec![2; right_len] };
            let whole_len = wire::encode(&frame).len();
            let out = encode_for_transport(frame.clone(), budget);
            match &out {
                Outgoing::Whole(bytes) => prop_assert!(bytes.len() <= budget && bytes.len() == whole_len),
                Outgoing::Halves { .. } => prop_assert!(whole_len > budget),
            }
            let mut pairer = FramePairer::default();
            let mut got = None;
            for f in decode_all(&out) { got = got.or(pairer.accept(f)); }
            prop_assert_eq!(got, Some(frame));
        }
    }
}
