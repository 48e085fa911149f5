//! The simulated scene as a camera: a [`StereoSource`] that renders the
//! pair the robot would see from the simulated Pioneer's true pose.
//!
//! Two clocks. [`Pacing::RealTime`] (the demo): frames come at the
//! scenario's rate on the wall clock, and a consumer that falls behind
//! misses frames, as with real webcams. [`Pacing::LockStep`] (tests): frame
//! `n` is only rendered once the estimate for frame `n-1` has come back
//! (or a timeout passed), and scenario time advances exactly one frame
//! period per frame, so a slow CPU changes how long a run takes, not what
//! the perception server sees. Whoever receives estimates reports them to
//! the [`LockStepGate`].
//!
//! A gate made [`LockStepGate::with_clock`] also drives the simulation's
//! virtual clock ([`SimClock`]): frame `n` is taken when virtual time
//! reaches `n` periods after frame 0, the clock is paused at that moment
//! (the robot stops moving, the controller's time stands still), frames are
//! stamped in virtual time, and the answer to the frame resumes the clock
//! (so does the timeout: a lost frame costs wall time, not virtual time).
//! That makes the whole closed loop independent of how long perception
//! takes.
//!
//! A [`VirtualLatency`] puts the perception latency back in, in virtual
//! time: the frame is rendered (and stamped) at its slot, then the clock
//! runs on for the latency (the robot drives on its last command, the
//! people walk), and only then is it paused again and the frame handed on,
//! so its estimate reaches the controller exactly that late, as on a real
//! robot. A frame whose slot has passed meanwhile (a latency longer than
//! the frame period) is skipped, as a busy server skips to the newest
//! frame.
//!
//! Every rendered frame's truth goes to the run's recording
//! ([`RunRecorder`], streamed to its file), keyed by its capture time (what
//! the server echoes in `TargetEstimate::capture_ns`), for the run report;
//! the [`TruthLog`] keeps only what the run itself asks of it, in bounded
//! memory.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use sf_shared::unix_time_ns;

use super::truth::{FrameRecord, PersonFrame, RunRecorder, TruthLine};
use super::world::World;
use robot_agent::capture::{CaptureError, CapturedPair, StereoSource};
use sf_sim_pioneer::{SimClock, SimHandle};
use sf_test_kit::geometry::RobotPose;

/// The robot's true state, as the simulation knows it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RobotTruth {
    /// True pose in the world (the simulated robot starts at the origin).
    pub pose: RobotPose,
    /// True forward speed, m/s.
    pub speed_mps: f64,
}

/// Where the robot really is.
pub trait PoseProvider: Send {
    /// The robot's true state now.
    fn robot_truth(&self) -> RobotTruth;

    /// The robot's true turn rate now, radians per second, positive left
    /// (what smears the cameras' frames; none by default).
    fn turn_rate_rad_per_s(&self) -> f64 {
        0.0
    }
}

impl PoseProvider for SimHandle {
    fn robot_truth(&self) -> RobotTruth {
        let snapshot = self.snapshot();
        RobotTruth {
            pose: RobotPose {
                x_m: snapshot.true_pose.x_m,
                y_m: snapshot.true_pose.y_m,
                heading_rad: snapshot.true_pose.theta_rad,
            },
            speed_mps: snapshot.speed_mm_per_s / 1000.0,
        }
    }

    fn turn_rate_rad_per_s(&self) -> f64 {
        self.snapshot().turn_deg_per_s.to_radians()
    }
}

/// A robot that does not move (for tests and stills).
#[derive(Debug, Clone, Copy, Default)]
pub struct FixedPose(pub RobotPose);

impl PoseProvider for FixedPose {
    fn robot_truth(&self) -> RobotTruth {
        RobotTruth {
            pose: self.0,
            speed_mps: 0.0,
        }
    }
}

/// What the gate knows: the newest capture time answered, and the frame
/// the virtual clock is paused for.
#[derive(Debug, Default)]
struct GateState {
    newest: u64,
    paused_for: Option<u64>,
}

/// Shared state of the lock-step clock: the newest capture time answered.
#[derive(Debug, Clone)]
pub struct LockStepGate {
    inner: Arc<(Mutex<GateState>, Condvar)>,
    timeout: Duration,
    clock: Option<SimClock>,
}

impl LockStepGate {
    /// A gate that waits at most `timeout` for each estimate (a lost frame
    /// must not stall the run forever).
    pub fn new(timeout: Duration) -> Self {
        Self {
            inner: Arc::new((Mutex::new(GateState::default()), Condvar::new())),
            timeout,
            clock: None,
        }
    }

    /// Also drives `clock`: paused from each frame's capture until its
    /// answer (the deterministic closed loop, module docs).
    pub fn with_clock(mut self, clock: SimClock) -> Self {
        self.clock = Some(clock);
        self
    }

    /// The virtual clock this gate drives, if any.
    pub fn clock(&self) -> Option<&SimClock> {
        self.clock.as_ref()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, GateState> {
        self.inner.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// An estimate for the frame captured at `capture_ns` arrived (this
    /// answers every earlier frame too). Resumes the clock when it answers
    /// the frame the clock is paused for; a late answer to an older frame
    /// does not.
    pub fn answered(&self, capture_ns: u64) {
        let mut state = self.lock();
        if capture_ns > state.newest {
            state.newest = capture_ns;
        }
        if let (Some(clock), Some(paused_for)) = (&self.clock, state.paused_for) {
            if capture_ns >= paused_for {
                clock.resume();
                state.paused_for = None;
            }
        }
        self.inner.1.notify_all();
    }

    /// Waits until the frame captured at `capture_ns` is answered; false
    /// when the timeout passed first.
    pub fn wait_for(&self, capture_ns: u64) -> bool {
        let state = self.lock();
        let (state, _) = self
            .inner
            .1
            .wait_timeout_while(state, self.timeout, |state| state.newest < capture_ns)
            .unwrap_or_else(|p| p.into_inner());
        state.newest >= capture_ns
    }

    /// Pauses the clock for a frame taken at virtual `slot` (exactly there,
    /// however late this thread wakes); the frame's virtual stamp. The
    /// lock is taken once the clock stands, so an answer to an older frame
    /// that arrives meanwhile cannot resume it (answers to older frames no
    /// longer resume anything: `paused_for` is none until now).
    fn pause_for_frame(&self, clock: &SimClock, slot: Duration) -> u64 {
        clock.pause_at_elapsed(slot);
        let mut state = self.lock();
        let capture_ns = clock.now_ns();
        state.paused_for = Some(capture_ns);
        capture_ns
    }

    /// Lets virtual time run on for `latency` after the frame paused for at
    /// `capture_elapsed`, then pauses it again for the same frame (whose
    /// answer still resumes it).
    fn run_latency(&self, clock: &SimClock, capture_elapsed: Duration, latency: Duration) {
        if latency.is_zero() {
            return;
        }
        clock.resume();
        clock.pause_at_elapsed(capture_elapsed + latency);
    }

    /// The frame the clock is paused for will get no answer (the simulation
    /// damaged it on purpose, so that nothing can decode it): lets virtual
    /// time run on at once, from where it stands, as the lock-step timeout
    /// would after its wall-clock wait; the next frame does not wait for
    /// it either.
    pub fn unanswerable(&self) {
        let paused_for = self.lock().paused_for;
        if let Some(capture_ns) = paused_for {
            self.answered(capture_ns);
        }
    }

    /// Lets the clock run after a frame that got no answer in time.
    fn give_up_on_frame(&self, clock: &SimClock) {
        let mut state = self.lock();
        clock.resume();
        state.paused_for = None;
    }
}

/// The server's per-pair time, as measured in this run (the newest
/// `TargetEstimate.timings.total_ms`); clones share it.
#[derive(Debug, Clone, Default)]
pub struct MeasuredLatency(Arc<Mutex<Option<Duration>>>);

impl MeasuredLatency {
    /// A new measurement, milliseconds (non-finite or negative ones are ignored).
    pub fn record_ms(&self, total_ms: f64) {
        if total_ms.is_finite() && total_ms >= 0.0 {
            *self.0.lock().unwrap_or_else(|p| p.into_inner()) = Some(Duration::from_secs_f64(
                total_ms.min(MAX_VIRTUAL_LATENCY_MS) / 1e3,
            ));
        }
    }

    /// The newest measurement.
    pub fn latest(&self) -> Option<Duration> {
        *self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Longest virtual latency, milliseconds (longer than any estimate the
/// controller accepts).
pub const MAX_VIRTUAL_LATENCY_MS: f64 = 5000.0;

/// The perception latency a lock-step run puts in, in virtual time.
#[derive(Debug, Clone, Default)]
pub enum VirtualLatency {
    /// None: the estimate acts at its capture time (the old lock-step).
    #[default]
    Zero,
    /// A fixed latency.
    Fixed(Duration),
    /// The server's newest measured per-pair time (zero until the first).
    Measured(MeasuredLatency),
}

impl VirtualLatency {
    /// The latency for the next frame.
    pub fn current(&self) -> Duration {
        match self {
            VirtualLatency::Zero => Duration::ZERO,
            VirtualLatency::Fixed(d) => *d,
            VirtualLatency::Measured(m) => m.latest().unwrap_or(Duration::ZERO),
        }
    }
}

/// How the scene advances.
#[derive(Debug, Clone)]
pub enum Pacing {
    /// Frames on the wall clock at the scenario's rate.
    RealTime,
    /// Each frame waits for the previous one's estimate.
    LockStep(LockStepGate),
}

/// How many recent frames [`TruthLog::sequence_of`] remembers.
const RECENT_FRAMES: usize = 256;

/// What the run needs to know of the frames rendered so far, in bounded
/// memory: their count, the newest one's scenario time, the sequence
/// numbers of the last [`RECENT_FRAMES`] and the lock-step timeouts. The
/// whole truth goes to the recording ([`RunRecorder`]), not here.
#[derive(Debug, Clone, Default)]
pub struct TruthLog {
    state: Arc<Mutex<LogState>>,
}

#[derive(Debug, Default)]
struct LogState {
    frames: usize,
    latest_t_s: Option<f64>,
    /// `(capture_ns, sequence)` of the newest frames, oldest first.
    recent: VecDeque<(u64, u64)>,
    timeouts: u64,
}

impl TruthLog {
    fn state(&self) -> std::sync::MutexGuard<'_, LogState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn push(&self, capture_ns: u64, record: &FrameRecord) {
        let mut state = self.state();
        state.frames += 1;
        state.latest_t_s = Some(record.t_s);
        if state.recent.len() == RECENT_FRAMES {
            state.recent.pop_front();
        }
        state.recent.push_back((capture_ns, record.sequence));
    }

    /// How many frames were rendered so far.
    pub fn len(&self) -> usize {
        self.state().frames
    }

    /// Whether no frame was rendered yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Scenario time of the newest frame, seconds.
    pub fn latest_t_s(&self) -> Option<f64> {
        self.state().latest_t_s
    }

    /// The frame captured at `capture_ns`, if it is one of the last
    /// [`RECENT_FRAMES`] rendered here.
    pub fn sequence_of(&self, capture_ns: u64) -> Option<u64> {
        self.state()
            .recent
            .iter()
            .rev()
            .find(|(ns, _)| *ns == capture_ns)
            .map(|(_, sequence)| *sequence)
    }

    /// Lock-step waits that ran into the timeout.
    pub fn lockstep_timeouts(&self) -> u64 {
        self.state().timeouts
    }
}

/// The simulated stereo camera.
pub struct SimStereoSource {
    world: Arc<World>,
    robot: Box<dyn PoseProvider>,
    pacing: Pacing,
    truth: TruthLog,
    next_frame: u64,
    start: Option<Instant>,
    last_capture_ns: Option<u64>,
    recorder: Option<RunRecorder>,
    /// Lock-step on a clock: virtual time of frame 0, and the stamp of the
    /// frame about to be rendered.
    virtual_origin: Option<Duration>,
    virtual_capture_ns: Option<u64>,
    /// Virtual time of the frame about to be rendered.
    virtual_capture_elapsed: Option<Duration>,
    /// Virtual time the last frame was handed on (capture + its latency).
    virtual_release_elapsed: Option<Duration>,
    extra_pause: Duration,
    latency: VirtualLatency,
}

impl std::fmt::Debug for SimStereoSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimStereoSource")
            .field("scenario", &self.world.scenario().name)
            .field("pacing", &self.pacing)
            .field("next_frame", &self.next_frame)
            .finish_non_exhaustive()
    }
}

impl SimStereoSource {
    /// A camera in `world` on the robot `robot`, advancing by `pacing`.
    pub fn new(world: Arc<World>, robot: Box<dyn PoseProvider>, pacing: Pacing) -> Self {
        Self {
            world,
            robot,
            pacing,
            truth: TruthLog::default(),
            next_frame: 0,
            start: None,
            last_capture_ns: None,
            recorder: None,
            virtual_origin: None,
            virtual_capture_ns: None,
            virtual_capture_elapsed: None,
            virtual_release_elapsed: None,
            extra_pause: Duration::ZERO,
            latency: VirtualLatency::Zero,
        }
    }

    /// Lock-step on a clock: each frame reaches the server `latency` of
    /// virtual time after its capture (module docs).
    pub fn with_virtual_latency(mut self, latency: VirtualLatency) -> Self {
        self.latency = latency;
        self
    }

    /// Lock-step on a clock: after pausing for each frame, waits this much
    /// wall time more (a stand-in for a slower machine: the closed loop
    /// must not notice).
    pub fn with_extra_pause(mut self, pause: Duration) -> Self {
        self.extra_pause = pause;
        self
    }

    /// Also records every frame's truth ([`TruthLine`]) in the run's
    /// recording.
    pub fn with_recorder(mut self, recorder: RunRecorder) -> Self {
        self.recorder = Some(recorder);
        self
    }

    /// The truth log this source fills.
    pub fn truth_log(&self) -> TruthLog {
        self.truth.clone()
    }

    /// The frame to render next and its scenario time; sleeps (real time)
    /// or waits for the previous estimate (lock-step) first.
    fn advance(&mut self) -> (u64, f64) {
        let period_s = self.world.scenario().frame_period_s();
        match &self.pacing {
            Pacing::RealTime => {
                // Real time is the wall clock, as on a robot's webcams.
                let start = *self.start.get_or_insert_with(sf_shared::monotonic_now);
                // A consumer that falls behind misses frames, as with webcams
                // (the newest frame whose time has come is the one taken).
                let due = (start.elapsed().as_secs_f64() / period_s).floor() as u64;
                let frame = self.next_frame.max(due);
                let at = start + Duration::from_secs_f64(frame as f64 * period_s);
                if let Some(wait) = at.checked_duration_since(sf_shared::monotonic_now()) {
                    std::thread::sleep(wait);
                }
                (frame, frame as f64 * period_s)
            }
            Pacing::LockStep(gate) => {
                let mut answered = true;
                if let Some(previous) = self.last_capture_ns {
                    if !gate.wait_for(previous) {
                        answered = false;
                        self.truth.state().timeouts += 1;
                    }
                }
                let mut frame = self.next_frame;
                if let Some(clock) = gate.clock() {
                    if !answered {
                        gate.give_up_on_frame(clock);
                    }
                    let origin = *self.virtual_origin.get_or_insert_with(|| clock.elapsed());
                    // A latency longer than a period: the slots that passed
                    // meanwhile are skipped (the server takes the newest).
                    // Counted from the virtual release time, not from now,
                    // so a slow wake-up on a busy machine skips nothing.
                    if let Some(released) = self.virtual_release_elapsed {
                        frame =
                            frame.max(first_slot_from(released.saturating_sub(origin), period_s));
                    }
                    if frame < self.world.scenario().frame_count() {
                        let slot = origin + Duration::from_secs_f64(frame as f64 * period_s);
                        self.virtual_capture_ns = Some(gate.pause_for_frame(clock, slot));
                        self.virtual_capture_elapsed = Some(slot);
                        if !self.extra_pause.is_zero() {
                            std::thread::sleep(self.extra_pause);
                        }
                    }
                }
                (frame, frame as f64 * period_s)
            }
        }
    }
}

impl StereoSource for SimStereoSource {
    fn next_pair(&mut self) -> Result<CapturedPair, CaptureError> {
        let (frame, t_s) = self.advance();
        if frame >= self.world.scenario().frame_count() {
            return Err(CaptureError::EndOfStream(self.describe()));
        }
        let robot = self.robot.robot_truth();
        let turn_rad_per_s = self.robot.turn_rate_rad_per_s();
        let pair = self
            .world
            .render_moving(robot.pose, robot.speed_mps, turn_rad_per_s, t_s, frame)
            .map_err(|err| CaptureError::Grab {
                what: self.describe(),
                detail: err.to_string(),
            })?;
        let wall_ns = unix_time_ns();
        let left_capture_ns = self.virtual_capture_ns.take().unwrap_or(wall_ns);
        let capture_elapsed = self.virtual_capture_elapsed.take();
        let virtual_latency = match (&self.pacing, capture_elapsed) {
            (Pacing::LockStep(gate), Some(_)) if gate.clock().is_some() => {
                Some(self.latency.current())
            }
            _ => None,
        };
        let skew_ns = (self.world.scenario().camera.right_skew_s * 1e9) as i64;
        let right_capture_ns = left_capture_ns.saturating_add_signed(skew_ns);
        let record = frame_record(&self.world, frame, t_s, robot, &pair.truth);
        self.truth.push(left_capture_ns, &record);
        if let Some(recorder) = &self.recorder {
            let line = TruthLine {
                capture_ns: left_capture_ns,
                wall_ns: Some(wall_ns),
                virtual_latency_ms: virtual_latency.map(|d| d.as_secs_f64() * 1e3),
                frame: record,
            };
            recorder.truth(&line, wall_ns);
        }
        self.next_frame = frame + 1;
        self.last_capture_ns = Some(left_capture_ns);
        // The frame goes out only after its latency has passed in virtual time.
        if let (Pacing::LockStep(gate), Some(latency)) = (&self.pacing, virtual_latency) {
            if let (Some(clock), Some(at)) = (gate.clock(), capture_elapsed) {
                gate.run_latency(clock, at, latency);
                self.virtual_release_elapsed = Some(at + latency);
            }
        }
        Ok(CapturedPair {
            left: pair.left,
            right: pair.right,
            left_capture_ns,
            right_capture_ns,
        })
    }

    fn describe(&self) -> String {
        let pacing = match self.pacing {
            Pacing::RealTime => "real time",
            Pacing::LockStep(_) => "lock-step",
        };
        format!("sim scenario {} ({pacing})", self.world.scenario().name)
    }

    fn is_live(&self) -> bool {
        // It paces itself in both modes.
        true
    }
}

/// The first frame slot at or after `elapsed` (frame `n` is due at `n *
/// period_s`); a hair of rounding does not skip a slot.
fn first_slot_from(elapsed: Duration, period_s: f64) -> u64 {
    if period_s.is_nan() || period_s <= 0.0 {
        return 0;
    }
    let k = elapsed.as_secs_f64() / period_s;
    (k - 1e-6).ceil().max(0.0) as u64
}

/// The report's record of one rendered frame.
pub fn frame_record(
    world: &World,
    sequence: u64,
    t_s: f64,
    robot: RobotTruth,
    truth: &[sf_test_kit::render::PersonTruth],
) -> FrameRecord {
    let people = world
        .people()
        .iter()
        .zip(truth)
        .enumerate()
        .map(|(person, (p, truth))| {
            let (x_m, y_m) = p.spec.position_at(t_s);
            PersonFrame {
                person,
                x_m,
                y_m,
                range_m: truth.range_m,
                left_m: truth.left_m,
                distance_m: truth.distance_m,
                visible: truth.visible(),
                walking: p.spec.is_walking_at(t_s),
            }
        })
        .collect();
    FrameRecord {
        sequence,
        t_s,
        robot_x_m: robot.pose.x_m,
        robot_y_m: robot.pose.y_m,
        robot_heading_rad: robot.pose.heading_rad,
        robot_speed_mps: robot.speed_mps,
        people,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gate_releases_on_answer_and_times_out_without() {
        let gate = LockStepGate::new(Duration::from_millis(20));
        assert!(!gate.wait_for(5));
        gate.answered(7);
        assert!(gate.wait_for(5));
        assert!(gate.wait_for(7));
        assert!(!gate.wait_for(8));
        // An older answer does not move it back.
        gate.answered(3);
        assert!(gate.wait_for(7));
    }

    #[test]
    fn a_clocked_gate_pauses_per_frame_and_only_that_frames_answer_resumes() {
        let clock = SimClock::new();
        let gate = LockStepGate::new(Duration::from_millis(20)).with_clock(clock.clone());
        let first = gate.pause_for_frame(&clock, clock.elapsed());
        assert!(clock.is_paused());
        assert_eq!(
            clock.now_ns(),
            first,
            "the frame's stamp is the frozen time"
        );
        gate.answered(first);
        assert!(!clock.is_paused());
        let slot = clock.elapsed() + Duration::from_millis(5);
        let second = gate.pause_for_frame(&clock, slot);
        assert_eq!(clock.elapsed(), slot, "paused at the slot itself");
        assert!(second > first);
        // A late answer to the first frame must not let time run on.
        gate.answered(first);
        assert!(clock.is_paused());
        assert!(!gate.wait_for(second), "not answered: the timeout passes");
        gate.give_up_on_frame(&clock);
        assert!(!clock.is_paused());
        assert_eq!(clock.pauses(), 2);
    }

    #[test]
    fn a_frame_that_cannot_be_answered_releases_the_clock_at_once() {
        let clock = SimClock::new();
        let gate = LockStepGate::new(Duration::from_secs(30)).with_clock(clock.clone());
        let capture = gate.pause_for_frame(&clock, clock.elapsed());
        gate.unanswerable();
        assert!(!clock.is_paused());
        // The next frame does not wait the 30 s timeout for it.
        assert!(gate.wait_for(capture));
        // Only the frame paused for is released: nothing else is pending.
        gate.unanswerable();
        assert!(!clock.is_paused());
        assert_eq!(clock.pauses(), 1);
    }

    #[test]
    fn a_virtual_latency_runs_the_clock_on_then_pauses_for_the_same_frame() {
        let clock = SimClock::new();
        let gate = LockStepGate::new(Duration::from_millis(20)).with_clock(clock.clone());
        let capture_elapsed = clock.elapsed();
        let capture = gate.pause_for_frame(&clock, capture_elapsed);
        gate.run_latency(&clock, capture_elapsed, Duration::from_millis(30));
        assert!(clock.is_paused(), "paused again after the latency");
        let paused_at = clock.elapsed();
        // Exactly the latency ran, however late the sleeping thread woke.
        assert_eq!(paused_at - capture_elapsed, Duration::from_millis(30));
        std::thread::sleep(Duration::from_millis(10));
        assert_eq!(clock.elapsed(), paused_at, "time moved while paused");
        assert!(clock.now_ns() >= capture);
        // The frame's own answer resumes it.
        gate.answered(capture);
        assert!(!clock.is_paused());
    }

    #[test]
    fn slots_skipped_by_a_long_latency_are_the_ones_passed() {
        let ms = Duration::from_millis;
        assert_eq!(first_slot_from(ms(0), 0.2), 0);
        assert_eq!(first_slot_from(ms(200), 0.2), 1);
        assert_eq!(first_slot_from(ms(201), 0.2), 2);
        assert_eq!(first_slot_from(ms(350), 0.2), 2);
        assert_eq!(first_slot_from(ms(350), 0.0), 0);
    }

    #[test]
    fn the_measured_latency_is_the_newest_sane_one() {
        let m = MeasuredLatency::default();
        assert_eq!(
            VirtualLatency::Measured(m.clone()).current(),
            Duration::ZERO
        );
        m.record_ms(120.0);
        m.record_ms(f64::NAN);
        m.record_ms(-3.0);
        assert_eq!(m.latest(), Some(Duration::from_millis(120)));
        m.record_ms(1e9);
        assert_eq!(
            VirtualLatency::Measured(m).current(),
            Duration::from_secs(5)
        );
        assert_eq!(
            VirtualLatency::Fixed(Duration::from_millis(150)).current(),
            Duration::from_millis(150)
        );
    }

    #[test]
    fn gate_wakes_a_waiting_thread() {
        let gate = LockStepGate::new(Duration::from_secs(30));
        let waiter = {
            let gate = gate.clone();
            std::thread::Builder::new()
                .name("gate-waiter".into())
                .spawn(move || gate.wait_for(42))
                .expect("spawn")
        };
        gate.answered(42);
        assert!(waiter.join().expect("join"));
    }
}
