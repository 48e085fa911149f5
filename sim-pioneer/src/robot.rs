//! A simulated Pioneer P3-AT speaking ARCOS, as a pure state machine.
//!
//! Time is passed in (`now`, since an arbitrary origin), so the same model
//! runs against a wall clock behind a pty and in virtual time inside a
//! closed-loop simulation. It keeps the TRUE pose (where the robot really is)
//! apart from its odometry (which SETO and new sessions reset).

use std::collections::VecDeque;
use std::time::Duration;

use rand::{Rng as _, SeedableRng};
use rand_chacha::ChaCha8Rng;

use sf_arcos::command::{num, ClientCommand};
use sf_arcos::info::{RobotConfigPacket, RobotIdentity};
use sf_arcos::packet::Decoder;
use sf_arcos::sip::{ConvFactors, Sip, SipIo, SonarReading};
use sf_shared::se2::wrap_angle_rad;
use sf_shared::wire::Pose2D;

/// FLASH-like settings of the simulated robot.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Reported in the SYNC2 reply; the subclass picks the DistConvFactor.
    pub identity: RobotIdentity,
    /// SIP period (ARCOS default 100 ms).
    pub sip_period: Duration,
    /// Watchdog (ARCOS default 2 s).
    pub watchdog: Duration,
    /// Absolute translational speed limit, mm/s.
    pub trans_vel_top_mm_per_s: u16,
    /// Absolute rotational speed limit, deg/s.
    pub rot_vel_top_deg_per_s: u16,
    /// Default translational acceleration, mm/s².
    pub trans_accel_mm_per_s2: u16,
    /// Default translational deceleration, mm/s².
    pub trans_decel_mm_per_s2: u16,
    /// Default rotational acceleration, deg/s².
    pub rot_accel_deg_per_s2: u16,
    /// Default rotational deceleration, deg/s².
    pub rot_decel_deg_per_s2: u16,
    /// Battery, decivolts.
    pub battery_dv: u8,
    /// Range every sonar disc reports without a [`SonarScene`], and the
    /// range of a disc that hears no echo in one, mm.
    pub sonar_range_mm: u16,
    /// How the odometry and the true motion differ (perfect by default; the
    /// closed-loop simulation uses [`OdometryErrors::pioneer_3at`]).
    pub odometry: OdometryErrors,
    /// Seed of the fault-injection random stream.
    pub seed: u64,
    /// Deceleration of a robot whose motors are unpowered (ENABLE 0, the
    /// red e-stop button), mm/s²: nothing brakes it but friction, so it
    /// coasts. A modelling choice, not a measurement of a P3-AT; kept below
    /// the driver's braking deceleration, so a stop that relies on cutting
    /// power is the slower one.
    pub coast_decel_mm_per_s2: u16,
    /// The same for turning, deg/s².
    pub coast_decel_deg_per_s2: u16,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            identity: RobotIdentity {
                name: "sf-sim".into(),
                class: "Pioneer".into(),
                subclass: "p3at".into(),
            },
            sip_period: Duration::from_millis(100),
            watchdog: Duration::from_millis(2000),
            trans_vel_top_mm_per_s: 1200,
            rot_vel_top_deg_per_s: 300,
            trans_accel_mm_per_s2: 300,
            trans_decel_mm_per_s2: 300,
            rot_accel_deg_per_s2: 100,
            rot_decel_deg_per_s2: 100,
            battery_dv: 130,
            sonar_range_mm: 5000,
            odometry: OdometryErrors::perfect(),
            seed: 0x5EED_F011_0A11,
            coast_decel_mm_per_s2: 500,
            coast_decel_deg_per_s2: 150,
        }
    }
}

/// A skid-steer robot's odometry errors: the wheels (and so the encoders,
/// the odometry and the SIP's wheel speeds) do what the controller asks,
/// the body does not quite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryErrors {
    /// Yaw slip per rad/s of turn rate: the body turns `1 - k·|ω|` of the
    /// turn the wheels make (4-wheel skid steering scrubs its wheels
    /// sideways in every turn, more the faster it turns).
    pub slip_per_rad_per_s: f64,
    /// Largest slip fraction.
    pub max_slip: f64,
    /// Heading drift of the odometry per metre driven, degrees (unequal
    /// wheel diameters, tyre pressure); its sign comes from `seed`.
    pub heading_drift_deg_per_m: f64,
    /// Random walk of the odometry heading, degrees per square root of a
    /// metre driven.
    pub heading_noise_deg_per_sqrt_m: f64,
    /// Seed of the drift sign and the random walk (same seed, same run).
    pub seed: u64,
}

impl OdometryErrors {
    /// Odometry exactly the true motion (the protocol tests).
    pub fn perfect() -> Self {
        Self {
            slip_per_rad_per_s: 0.0,
            max_slip: 0.0,
            heading_drift_deg_per_m: 0.0,
            heading_noise_deg_per_sqrt_m: 0.0,
            seed: 1,
        }
    }

    /// The simulation's Pioneer 3-AT: 15 % of yaw lost per rad/s of turn
    /// rate (at most 40 %), 0.5 degree of heading drift per metre and a
    /// 0.3 degree/sqrt(m) random walk. A modelling choice of plausible
    /// size for a skid-steer base, not a measurement of a P3-AT.
    pub fn pioneer_3at(seed: u64) -> Self {
        Self {
            slip_per_rad_per_s: 0.15,
            max_slip: 0.4,
            heading_drift_deg_per_m: 0.5,
            heading_noise_deg_per_sqrt_m: 0.3,
            seed,
        }
    }

    /// The body's yaw rate when the wheels turn at `wheel_rad_per_s`.
    pub fn true_turn_rate(&self, wheel_rad_per_s: f64) -> f64 {
        let slip = (self.slip_per_rad_per_s * wheel_rad_per_s.abs()).clamp(0.0, self.max_slip);
        wheel_rad_per_s * (1.0 - slip)
    }
}

/// What the sonar can hear, world frame (the frame of the true pose),
/// metres: the simulation passes the walls and the people it knows of.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SonarScene {
    /// Wall segments, end to end.
    pub walls: Vec<[(f64, f64); 2]>,
    /// People's floor positions (centres).
    pub people: Vec<(f64, f64)>,
    /// A person's radius as the sonar sees them.
    pub person_radius_m: f64,
}

/// The P3-AT's 16 sonar discs: position on the robot (x forward, y left,
/// mm) and facing (degrees, positive left), as in ARIA's p3at parameters.
pub const P3AT_SONAR: [(f64, f64, f64); 16] = [
    (147.0, 136.0, 90.0),
    (193.0, 119.0, 50.0),
    (227.0, 79.0, 30.0),
    (245.0, 27.0, 10.0),
    (245.0, -27.0, -10.0),
    (227.0, -79.0, -30.0),
    (193.0, -119.0, -50.0),
    (147.0, -136.0, -90.0),
    (-144.0, -136.0, -90.0),
    (-189.0, -119.0, -130.0),
    (-223.0, -79.0, -150.0),
    (-241.0, -27.0, -170.0),
    (-241.0, 27.0, 170.0),
    (-223.0, 79.0, 150.0),
    (-189.0, 119.0, 130.0),
    (-144.0, 136.0, 90.0),
];

/// Half the opening of a sonar disc's beam, degrees.
pub const SONAR_HALF_BEAM_DEG: f64 = 12.5;

impl SonarScene {
    /// Range heard by disc `index` of a robot at `pose`, metres: the
    /// nearest echo inside the beam, `None` when nothing is within
    /// `max_m` (or the index is not a disc).
    pub fn range_m(&self, pose: &Pose2D, index: usize, max_m: f64) -> Option<f64> {
        let (sx, sy, facing_deg) = *P3AT_SONAR.get(index)?;
        let origin = pose.transform_point(sx / 1000.0, sy / 1000.0);
        let rays = 9;
        (0..rays)
            .filter_map(|i| {
                let offset =
                    -SONAR_HALF_BEAM_DEG + 2.0 * SONAR_HALF_BEAM_DEG * i as f64 / (rays - 1) as f64;
                let heading = pose.theta_rad + (facing_deg + offset).to_radians();
                self.ray_m(origin, (heading.cos(), heading.sin()))
            })
            .filter(|r| *r <= max_m)
            .min_by(f64::total_cmp)
    }

    /// Distance along the ray `origin + t·dir` (unit `dir`) to the nearest
    /// wall or person.
    fn ray_m(&self, origin: (f64, f64), dir: (f64, f64)) -> Option<f64> {
        let walls = self.walls.iter().filter_map(|[a, b]| {
            let e = (b.0 - a.0, b.1 - a.1);
            let denom = dir.0 * e.1 - dir.1 * e.0;
            if denom.abs() < 1e-12 {
                return None;
            }
            let w = (a.0 - origin.0, a.1 - origin.1);
            let t = (w.0 * e.1 - w.1 * e.0) / denom;
            let u = (w.0 * dir.1 - w.1 * dir.0) / denom;
            (t >= 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
        });
        let r = self.person_radius_m;
        let people = self.people.iter().filter_map(|&(px, py)| {
            let w = (px - origin.0, py - origin.1);
            let along = w.0 * dir.0 + w.1 * dir.1;
            let off2 = w.0 * w.0 + w.1 * w.1 - along * along;
            if off2 > r * r {
                return None;
            }
            let t = along - (r * r - off2).sqrt();
            // Inside a person: the echo is immediate.
            (along >= 0.0 || t >= 0.0).then_some(t.max(0.0))
        });
        walls.chain(people).min_by(f64::total_cmp)
    }
}

/// Faults to inject, set at any time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// Probability that each byte the robot sends is lost.
    pub drop_byte_prob: f64,
    /// Probability that each byte, in either direction, gets bits flipped.
    pub corrupt_byte_prob: f64,
    /// Probability that each frame the robot sends has a wrong checksum.
    pub corrupt_checksum_prob: f64,
    /// Both wheels stalled: the robot cannot move and reports stall bits.
    pub stall: bool,
    /// Front bumper segments pressed (bits 0–6).
    pub front_bumpers: u8,
    /// Rear bumper segments pressed (bits 0–6).
    pub rear_bumpers: u8,
    /// Red e-stop button pressed: motors off, ENABLE refused, FLAGS bit 5.
    pub estop_button: bool,
    /// The robot sends nothing at all.
    pub silent: bool,
}

/// Where the robot is in the ARCOS connection sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimLinkState {
    /// Waiting for SYNC0.
    Wait,
    /// SYNC0 echoed.
    GotSync0,
    /// SYNC1 echoed.
    GotSync1,
    /// SYNC2 answered; waiting for OPEN.
    Synced,
    /// Servers running, SIPs streaming.
    Open,
}

/// Moves a pose (metres, radians, heading in (−π, π]) on by `dt_s` at
/// forward speed `v` and turn rate `w`, along the chord at the mid heading.
fn advance(pose: &mut Pose2D, v_m_per_s: f64, w_rad_per_s: f64, dt_s: f64) {
    let mid = pose.theta_rad + w_rad_per_s * dt_s / 2.0;
    pose.x_m += v_m_per_s * mid.cos() * dt_s;
    pose.y_m += v_m_per_s * mid.sin() * dt_s;
    pose.theta_rad = wrap_angle_rad(pose.theta_rad + w_rad_per_s * dt_s);
}

/// What tests and the closed-loop simulation can observe.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSnapshot {
    /// Simulation time of the last update.
    pub now: Duration,
    /// Connection state.
    pub state: SimLinkState,
    /// Where the robot really is.
    pub true_pose: Pose2D,
    /// The robot's own odometry, in its odometry frame.
    pub odom_pose: Pose2D,
    /// Actual forward speed, mm/s.
    pub speed_mm_per_s: f64,
    /// Actual turn rate, deg/s.
    pub turn_deg_per_s: f64,
    /// Commanded (setpoint) speed, mm/s.
    pub setpoint_mm_per_s: f64,
    /// Commanded turn rate, deg/s.
    pub setpoint_deg_per_s: f64,
    /// Motors powered.
    pub motors_enabled: bool,
    /// The watchdog has stopped the robot.
    pub watchdog_tripped: bool,
    /// Times a tripped watchdog was cleared by packets that left a non-zero
    /// pre-trip setpoint in force until the next physics step (5 ms): the
    /// real robot's revive-at-last-speed hazard.
    pub revivals: u32,
    /// Times the watchdog tripped.
    pub watchdog_trips: u32,
    /// Highest |speed| since [`SimRobot::reset_peak`], mm/s.
    pub peak_speed_mm_per_s: f64,
    /// Highest |turn rate| since [`SimRobot::reset_peak`], deg/s.
    pub peak_turn_deg_per_s: f64,
    /// Valid packets received.
    pub packets_received: u64,
    /// Received frames rejected for a bad checksum.
    pub bad_checksums: u64,
    /// SIPs sent.
    pub sips_sent: u64,
    /// Sessions opened.
    pub sessions: u64,
    /// Sessions ended by CLOSE.
    pub closes: u64,
    /// When the last valid packet arrived.
    pub last_packet_at: Duration,
    /// When the watchdog last tripped.
    pub last_trip_at: Option<Duration>,
    /// When the robot last came to rest (both speeds zero after moving).
    pub last_stop_at: Option<Duration>,
}

/// The fault and odometry draws: a seeded ChaCha8 stream (the same seed, the
/// same run), as everywhere else in the workspace.
#[derive(Debug, Clone)]
struct Rng(ChaCha8Rng);

impl Rng {
    fn seeded(seed: u64) -> Self {
        Self(ChaCha8Rng::seed_from_u64(seed))
    }
    fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.uniform() < p
    }
    fn coin(&mut self) -> bool {
        self.0.gen()
    }
    fn nonzero_mask(&mut self) -> u8 {
        self.0.gen_range(1..=u8::MAX)
    }
    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f64 {
        self.0.gen()
    }
    /// Standard normal (Box-Muller).
    fn gaussian(&mut self) -> f64 {
        // 1 - u lies in (0, 1], so the logarithm is finite.
        let radius = (-2.0 * (1.0 - self.uniform()).ln()).sqrt();
        radius * (std::f64::consts::TAU * self.uniform()).cos()
    }
}

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct SimRobot {
    cfg: SimConfig,
    conv: ConvFactors,
    /// Fault switches; change them freely.
    pub faults: Faults,
    rng: Rng,
    decoder: Decoder,
    out: Vec<u8>,
    state: SimLinkState,
    now: Duration,
    last_rx: Duration,
    next_sip: Duration,
    motors: bool,
    sonar_on: bool,
    next_sonar: u8,
    true_pose: Pose2D,
    odom: Pose2D,
    /// Odometry heading drift, rad per metre, its sign from the seed.
    drift_rad_per_m: f64,
    /// The random walk's own stream (the fault stream stays as it was).
    odom_rng: Rng,
    /// Distance driven since the random walk's last draw, metres.
    walk_travel_m: f64,
    sonar_scene: Option<SonarScene>,
    v_mm_s: f64,
    w_deg_s: f64,
    set_v: f64,
    set_w: f64,
    max_v: f64,
    max_w: f64,
    accel: f64,
    decel: f64,
    rot_accel: f64,
    rot_decel: f64,
    estopping: bool,
    tripped: bool,
    /// After a trip: which old non-zero setpoints (speed, turn) no packet has
    /// replaced yet. A physics step with one still pending is a revival.
    revive_pending: Option<(bool, bool)>,
    log: VecDeque<(Duration, ClientCommand)>,
    snap: SimSnapshot,
}

/// Commands kept in the received-command log.
const LOG_LEN: usize = 512;
/// Physics sub-step.
const STEP: Duration = Duration::from_millis(5);
/// The odometry's heading walk takes one draw per this much distance
/// driven, not one per physics step: the serve loop cuts the same drive into
/// different steps on every run (it wakes on serial bytes and on a
/// wall-paced tick), and only draws tied to distance give the same walk,
/// so the same run, for the same seed.
const WALK_CELL_M: f64 = 0.05;

impl SimRobot {
    /// A robot in the wait state, at the world origin.
    pub fn new(cfg: SimConfig) -> Self {
        let conv = ConvFactors::for_subclass(&cfg.identity.subclass)
            .unwrap_or_else(|| ConvFactors::with_dist(1.0));
        let rng = Rng::seeded(cfg.seed);
        // Its own stream, so fault draws never shift the odometry's walk.
        let mut odom_rng = Rng::seeded(cfg.odometry.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let drift_sign = if odom_rng.coin() { 1.0 } else { -1.0 };
        let drift_rad_per_m = drift_sign * cfg.odometry.heading_drift_deg_per_m.to_radians();
        let mut robot = Self {
            conv,
            faults: Faults::default(),
            rng,
            decoder: Decoder::new(),
            out: Vec::new(),
            state: SimLinkState::Wait,
            now: Duration::ZERO,
            last_rx: Duration::ZERO,
            next_sip: Duration::ZERO,
            motors: false,
            sonar_on: true,
            next_sonar: 0,
            true_pose: Pose2D::default(),
            odom: Pose2D::default(),
            drift_rad_per_m,
            odom_rng,
            walk_travel_m: 0.0,
            sonar_scene: None,
            v_mm_s: 0.0,
            w_deg_s: 0.0,
            set_v: 0.0,
            set_w: 0.0,
            max_v: 0.0,
            max_w: 0.0,
            accel: 0.0,
            decel: 0.0,
            rot_accel: 0.0,
            rot_decel: 0.0,
            estopping: false,
            tripped: false,
            revive_pending: None,
            log: VecDeque::new(),
            snap: SimSnapshot {
                now: Duration::ZERO,
                state: SimLinkState::Wait,
                true_pose: Pose2D::default(),
                odom_pose: Pose2D::default(),
                speed_mm_per_s: 0.0,
                turn_deg_per_s: 0.0,
                setpoint_mm_per_s: 0.0,
                setpoint_deg_per_s: 0.0,
                motors_enabled: false,
                watchdog_tripped: false,
                revivals: 0,
                watchdog_trips: 0,
                peak_speed_mm_per_s: 0.0,
                peak_turn_deg_per_s: 0.0,
                packets_received: 0,
                bad_checksums: 0,
                sips_sent: 0,
                sessions: 0,
                closes: 0,
                last_packet_at: Duration::ZERO,
                last_trip_at: None,
                last_stop_at: None,
            },
            cfg,
        };
        robot.revert_params();
        robot
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Unit conversions of this robot's subclass.
    pub fn conv(&self) -> ConvFactors {
        self.conv
    }

    /// Parameters fall back to their FLASH values at each new session.
    fn revert_params(&mut self) {
        self.max_v = f64::from(self.cfg.trans_vel_top_mm_per_s);
        self.max_w = f64::from(self.cfg.rot_vel_top_deg_per_s);
        self.accel = f64::from(self.cfg.trans_accel_mm_per_s2);
        self.decel = f64::from(self.cfg.trans_decel_mm_per_s2);
        self.rot_accel = f64::from(self.cfg.rot_accel_deg_per_s2);
        self.rot_decel = f64::from(self.cfg.rot_decel_deg_per_s2);
    }

    /// Puts the robot in the state a crashed client leaves it in: open,
    /// streaming SIPs, motors enabled, still commanded to move.
    pub fn leave_open(&mut self, speed_mm_per_s: i16, turn_deg_per_s: i16) {
        self.begin_session();
        self.motors = true;
        self.set_v = f64::from(speed_mm_per_s);
        self.set_w = f64::from(turn_deg_per_s);
        self.last_rx = self.now;
    }

    /// Places the robot in the world (the odometry is not affected).
    pub fn set_true_pose(&mut self, pose: Pose2D) {
        self.true_pose = pose;
        self.refresh_snapshot();
    }

    /// What the sonar hears from now on (`None`: every disc reports
    /// `sonar_range_mm`, the old behaviour).
    pub fn set_sonar_scene(&mut self, scene: Option<SonarScene>) {
        self.sonar_scene = scene;
    }

    /// Restarts the peak-speed record.
    pub fn reset_peak(&mut self) {
        self.snap.peak_speed_mm_per_s = self.v_mm_s.abs();
        self.snap.peak_turn_deg_per_s = self.w_deg_s.abs();
    }

    /// What can be observed now.
    pub fn snapshot(&self) -> SimSnapshot {
        self.snap.clone()
    }

    /// Commands received, oldest first, with their arrival times.
    pub fn command_log(&self) -> impl Iterator<Item = &(Duration, ClientCommand)> {
        self.log.iter()
    }

    /// Bytes from the client, arriving at `now`.
    pub fn receive(&mut self, now: Duration, bytes: &[u8]) {
        self.advance(now);
        if self.faults.corrupt_byte_prob > 0.0 {
            let mut copy = bytes.to_vec();
            for b in &mut copy {
                if self.rng.chance(self.faults.corrupt_byte_prob) {
                    *b ^= self.rng.nonzero_mask();
                }
            }
            self.decoder.push(&copy);
        } else {
            self.decoder.push(bytes);
        }
        while let Some(packet) = self.decoder.next_packet() {
            self.snap.packets_received += 1;
            self.handle(ClientCommand::parse(&packet));
        }
        self.snap.bad_checksums = self.decoder.stats().bad_checksums;
        self.refresh_snapshot();
    }

    /// Bytes the robot sends, with output faults applied.
    pub fn take_output(&mut self) -> Vec<u8> {
        let raw = std::mem::take(&mut self.out);
        if self.faults.silent {
            return Vec::new();
        }
        let mut out = Vec::with_capacity(raw.len());
        for &b in &raw {
            if self.rng.chance(self.faults.drop_byte_prob) {
                continue;
            }
            let mut b = b;
            if self.rng.chance(self.faults.corrupt_byte_prob) {
                b ^= self.rng.nonzero_mask();
            }
            out.push(b);
        }
        out
    }

    fn send(&mut self, frame: Vec<u8>) {
        let mut frame = frame;
        if frame.len() >= 2 && self.rng.chance(self.faults.corrupt_checksum_prob) {
            let last = frame.len() - 1;
            frame[last] ^= 0x5A;
        }
        self.out.extend_from_slice(&frame);
    }

    fn begin_session(&mut self) {
        self.state = SimLinkState::Open;
        self.motors = false;
        self.sonar_on = true;
        self.set_v = 0.0;
        self.set_w = 0.0;
        self.tripped = false;
        self.estopping = false;
        self.odom = Pose2D::default();
        self.revert_params();
        self.next_sip = self.now + self.cfg.sip_period;
        self.snap.sessions += 1;
    }

    fn end_session(&mut self) {
        // Like MobileSim's disconnect: stop, motors off, odometry to zero.
        if self.v_mm_s != 0.0 || self.w_deg_s != 0.0 {
            self.snap.last_stop_at = Some(self.now);
        }
        self.state = SimLinkState::Wait;
        self.motors = false;
        self.set_v = 0.0;
        self.set_w = 0.0;
        self.v_mm_s = 0.0;
        self.w_deg_s = 0.0;
        self.tripped = false;
        self.odom = Pose2D::default();
        self.snap.closes += 1;
    }

    fn handle(&mut self, c: ClientCommand) {
        self.last_rx = self.now;
        self.snap.last_packet_at = self.now;
        if self.log.len() == LOG_LEN {
            self.log.pop_front();
        }
        self.log.push_back((self.now, c.clone()));
        use SimLinkState::*;
        match (self.state, c.cmd) {
            (Wait, num::PULSE) | (GotSync0, num::PULSE) | (GotSync1, num::PULSE) => {
                self.send(sf_arcos::Command::Sync0.to_frame());
                self.state = GotSync0;
            }
            (GotSync0, num::OPEN) => {
                self.send(sf_arcos::Command::Sync1.to_frame());
                self.state = GotSync1;
            }
            (GotSync1, num::CLOSE) => {
                if let Ok(f) = self.cfg.identity.to_sync2_frame() {
                    self.send(f);
                }
                self.state = Synced;
            }
            // ARCOS restarts the handshake on an out-of-sequence packet.
            (Wait, _) | (GotSync0, _) | (GotSync1, _) => self.state = Wait,
            (Synced, num::OPEN) => self.begin_session(),
            (Synced, num::CLOSE) => self.state = Wait,
            (Synced, _) => {}
            (Open, _) => {
                if self.tripped {
                    self.tripped = false;
                    self.revive_pending = Some((self.set_v != 0.0, self.set_w != 0.0));
                }
                self.command(&c);
                if let Some((v, w)) = self.revive_pending {
                    let (v, w) = match c.cmd {
                        num::VEL => (false, w),
                        num::RVEL => (v, false),
                        num::VEL2 | num::STOP | num::E_STOP | num::CLOSE | num::ENABLE => {
                            (false, false)
                        }
                        _ => (v, w),
                    };
                    self.revive_pending = (v || w).then_some((v, w));
                }
            }
        }
    }

    fn command(&mut self, c: &ClientCommand) {
        let arg = c.int();
        let motion_locked = self.estopping;
        match c.cmd {
            num::CLOSE => self.end_session(),
            num::ENABLE => {
                let on = arg.unwrap_or(0) != 0;
                self.motors = on && !self.faults.estop_button;
                if !self.motors {
                    self.set_v = 0.0;
                    self.set_w = 0.0;
                }
            }
            num::SETA => match arg {
                Some(a) if a > 0 => self.accel = f64::from(a),
                Some(a) if a < 0 => self.decel = f64::from(a).abs(),
                _ => {}
            },
            num::SETRA => match arg {
                Some(a) if a > 0 => self.rot_accel = f64::from(a),
                Some(a) if a < 0 => self.rot_decel = f64::from(a).abs(),
                _ => {}
            },
            num::SETV => {
                if let Some(v) = arg {
                    self.max_v =
                        f64::from(v.unsigned_abs()).min(f64::from(self.cfg.trans_vel_top_mm_per_s));
                }
            }
            num::SETRV => {
                if let Some(v) = arg {
                    self.max_w =
                        f64::from(v.unsigned_abs()).min(f64::from(self.cfg.rot_vel_top_deg_per_s));
                }
            }
            num::SETO => self.odom = Pose2D::default(),
            num::VEL if !motion_locked => {
                if let Some(v) = arg {
                    self.set_v = f64::from(v).clamp(-self.max_v, self.max_v);
                }
            }
            num::RVEL if !motion_locked => {
                if let Some(w) = arg {
                    self.set_w = f64::from(w).clamp(-self.max_w, self.max_w);
                }
            }
            num::VEL2 if !motion_locked => {
                if let Some(v) = arg {
                    // Low byte right wheel, high byte left, × Vel2Divisor; ARCOS
                    // recomposes them into translation and rotation.
                    let [left, right] = v.to_be_bytes();
                    let l = f64::from(i8::from_ne_bytes([left])) * self.conv.vel2_divisor;
                    let r = f64::from(i8::from_ne_bytes([right])) * self.conv.vel2_divisor;
                    self.set_v = ((l + r) / 2.0).clamp(-self.max_v, self.max_v);
                    self.set_w = ((r - l) / 2.0 * self.conv.diff_conv)
                        .to_degrees()
                        .clamp(-self.max_w, self.max_w);
                }
            }
            num::STOP if !motion_locked => {
                self.set_v = 0.0;
                self.set_w = 0.0;
            }
            num::E_STOP => {
                self.set_v = 0.0;
                self.set_w = 0.0;
                self.estopping = true;
            }
            num::CONFIG => {
                let cfg = self.config_packet();
                if let Ok(f) = cfg.to_frame() {
                    self.send(f);
                }
            }
            num::SONAR => self.sonar_on = arg.unwrap_or(0) != 0,
            // PULSE, OPEN while open, HOSTBAUD (no meaning on a pty) and the
            // rest: the watchdog was reset above; nothing else to do.
            _ => {}
        }
    }

    fn config_packet(&self) -> RobotConfigPacket {
        let clamp16 = |v: f64| v.clamp(0.0, f64::from(u16::MAX)) as u16;
        RobotConfigPacket {
            robot_type: self.cfg.identity.class.clone(),
            subtype: self.cfg.identity.subclass.clone(),
            serial: "SIM".into(),
            rot_vel_top: self.cfg.rot_vel_top_deg_per_s,
            trans_vel_top: self.cfg.trans_vel_top_mm_per_s,
            rot_accel_top: 300,
            trans_accel_top: 1000,
            name: self.cfg.identity.name.clone(),
            sip_cycle_ms: u8::try_from(self.cfg.sip_period.as_millis()).unwrap_or(u8::MAX),
            host_baud: 0,
            watchdog_ms: u16::try_from(self.cfg.watchdog.as_millis()).unwrap_or(u16::MAX),
            rot_vel_max: clamp16(self.max_w),
            trans_vel_max: clamp16(self.max_v),
            rot_accel: clamp16(self.rot_accel),
            rot_decel: clamp16(self.rot_decel),
            trans_accel: clamp16(self.accel),
            trans_decel: clamp16(self.decel),
            reset_baud: 2,
        }
    }

    /// Moves time forward to `now`: watchdog, kinematics, SIPs.
    pub fn advance(&mut self, now: Duration) {
        while self.now < now {
            let dt = (now - self.now).min(STEP);
            self.now += dt;
            self.step(dt.as_secs_f64());
            if self.state == SimLinkState::Open && self.now >= self.next_sip {
                self.emit_sip();
                self.next_sip += self.cfg.sip_period;
                if self.next_sip <= self.now {
                    self.next_sip = self.now + self.cfg.sip_period;
                }
            }
        }
        self.refresh_snapshot();
    }

    /// Sends a SIP of the state as it is, without moving time (while the
    /// simulation's clock is paused the link must still look alive).
    pub fn emit_held_sip(&mut self) {
        if self.state == SimLinkState::Open {
            self.emit_sip();
            self.refresh_snapshot();
        }
    }

    fn step(&mut self, dt: f64) {
        if self.state == SimLinkState::Open
            && !self.tripped
            && self.now.saturating_sub(self.last_rx) > self.cfg.watchdog
        {
            self.tripped = true;
            self.snap.watchdog_trips += 1;
            self.snap.last_trip_at = Some(self.now);
        }
        if self.revive_pending.take().is_some() {
            // A packet cleared the trip but left an old setpoint in force:
            // the real robot now accelerates back to it.
            self.snap.revivals += 1;
        }
        if self.faults.estop_button {
            // The red button cuts motor power; ENABLE is needed after release.
            self.motors = false;
        }
        let was_moving = self.v_mm_s != 0.0 || self.w_deg_s != 0.0;
        let can_move = self.state == SimLinkState::Open
            && self.motors
            && !self.tripped
            && !self.faults.stall
            && !self.faults.estop_button;
        let (tv, tw) = if can_move {
            (self.set_v, self.set_w)
        } else {
            (0.0, 0.0)
        };
        if self.faults.stall {
            // Stalled wheels stop the robot outright.
            self.v_mm_s = 0.0;
            self.w_deg_s = 0.0;
        } else if !self.motors {
            // Unpowered motors do not brake: the robot coasts to rest.
            let coast = f64::from(self.cfg.coast_decel_mm_per_s2);
            let coast_rot = f64::from(self.cfg.coast_decel_deg_per_s2);
            self.v_mm_s = approach(self.v_mm_s, 0.0, coast, coast, dt);
            self.w_deg_s = approach(self.w_deg_s, 0.0, coast_rot, coast_rot, dt);
        } else if self.estopping {
            let hard = f64::from(self.cfg.trans_decel_mm_per_s2).max(1000.0) * 4.0;
            let hard_rot = f64::from(self.cfg.rot_decel_deg_per_s2).max(300.0) * 4.0;
            self.v_mm_s = approach(self.v_mm_s, 0.0, hard, hard, dt);
            self.w_deg_s = approach(self.w_deg_s, 0.0, hard_rot, hard_rot, dt);
            if self.v_mm_s == 0.0 && self.w_deg_s == 0.0 {
                self.estopping = false;
            }
        } else {
            self.v_mm_s = approach(self.v_mm_s, tv, self.accel, self.decel, dt);
            self.w_deg_s = approach(self.w_deg_s, tw, self.rot_accel, self.rot_decel, dt);
        }
        if was_moving && self.v_mm_s == 0.0 && self.w_deg_s == 0.0 {
            self.snap.last_stop_at = Some(self.now);
        }
        // The wheels run at v, w (the encoders count that); the body slips.
        let v = self.v_mm_s / 1000.0;
        let w = self.w_deg_s.to_radians();
        advance(
            &mut self.true_pose,
            v,
            self.cfg.odometry.true_turn_rate(w),
            dt,
        );
        let driven_m = v.abs() * dt;
        let noise = self.cfg.odometry.heading_noise_deg_per_sqrt_m;
        let mut walk_rad = 0.0;
        if noise > 0.0 {
            self.walk_travel_m += driven_m;
            // At most a few cells a step: a step drives millimetres.
            while self.walk_travel_m >= WALK_CELL_M {
                self.walk_travel_m -= WALK_CELL_M;
                walk_rad += noise.to_radians() * WALK_CELL_M.sqrt() * self.odom_rng.gaussian();
            }
        }
        let odom_w = w + (self.drift_rad_per_m * driven_m + walk_rad) / dt;
        advance(&mut self.odom, v, odom_w, dt);
        self.snap.peak_speed_mm_per_s = self.snap.peak_speed_mm_per_s.max(self.v_mm_s.abs());
        self.snap.peak_turn_deg_per_s = self.snap.peak_turn_deg_per_s.max(self.w_deg_s.abs());
    }

    fn emit_sip(&mut self) {
        let conv = self.conv;
        let w_rad = self.w_deg_s.to_radians();
        // right − left = 2ω / DiffConvFactor
        let half_diff = w_rad / conv.diff_conv;
        let left = (self.v_mm_s - half_diff).round();
        let right = (self.v_mm_s + half_diff).round();
        let units =
            |mm: f64| ((mm / conv.dist_mm_per_unit).round() as i64).rem_euclid(1 << 15) as u16;
        let th_units = (self.odom.theta_rad / conv.angle_rad_per_unit).round() as i64;
        let th_raw = ((th_units + 2048).rem_euclid(4096) - 2048) as i16;
        let stall = (u16::from(self.faults.stall) * 0x0101)
            | (u16::from(self.faults.rear_bumpers & 0x7F) << 1)
            | (u16::from(self.faults.front_bumpers & 0x7F) << 9);
        let flags = u16::from(self.motors)
            | if self.sonar_on { 0x1E } else { 0 }
            | if self.faults.estop_button { 0x20 } else { 0 };
        let mut sonar = Vec::new();
        if self.sonar_on {
            // Four new readings per SIP: a 40 ms sonar cycle against a 100 ms SIP.
            for _ in 0..4 {
                let max_mm = self.cfg.sonar_range_mm;
                let range_raw = match &self.sonar_scene {
                    Some(scene) => scene
                        .range_m(
                            &self.true_pose,
                            usize::from(self.next_sonar),
                            f64::from(max_mm) / 1000.0,
                        )
                        .map_or(max_mm, |m| (m * 1000.0).round() as u16),
                    None => max_mm,
                };
                sonar.push(SonarReading {
                    index: self.next_sonar,
                    range_raw,
                });
                self.next_sonar = (self.next_sonar + 1) % 16;
            }
        }
        let clamp_i16 = |v: f64| v.clamp(-32767.0, 32767.0) as i16;
        let sip = Sip {
            moving: left != 0.0 || right != 0.0,
            x_raw: units(self.odom.x_m * 1000.0),
            y_raw: units(self.odom.y_m * 1000.0),
            th_raw,
            left_vel_raw: clamp_i16(left),
            right_vel_raw: clamp_i16(right),
            battery_dv: self.cfg.battery_dv,
            stall_bumpers: stall,
            control_raw: 0,
            flags,
            compass_raw: 0,
            sonar,
            io: Some(SipIo {
                digin: 0xFF,
                digout: 0xFF,
                ..SipIo::default()
            }),
            battery_x10_dv: Some(u16::from(self.cfg.battery_dv)),
            charge_state: Some(0),
            rot_vel_decideg_per_s: Some(clamp_i16(self.w_deg_s * 10.0)),
            fault_flags: None,
            lat_vel_mm_per_s: None,
            temperature_c: None,
            state_of_charge_pct: None,
        };
        if let Ok(frame) = sip.to_frame() {
            self.send(frame);
            self.snap.sips_sent += 1;
        }
    }

    fn refresh_snapshot(&mut self) {
        let s = &mut self.snap;
        s.now = self.now;
        s.state = self.state;
        s.true_pose = self.true_pose;
        s.odom_pose = self.odom;
        s.speed_mm_per_s = self.v_mm_s;
        s.turn_deg_per_s = self.w_deg_s;
        s.setpoint_mm_per_s = self.set_v;
        s.setpoint_deg_per_s = self.set_w;
        s.motors_enabled = self.motors;
        s.watchdog_tripped = self.tripped;
    }
}

/// Moves `v` toward `target` by at most `accel·dt` when speeding up and
/// `decel·dt` when slowing down (a trapezoidal profile).
fn approach(v: f64, target: f64, accel: f64, decel: f64, dt: f64) -> f64 {
    let speeding_up = target.abs() > v.abs() && (v == 0.0 || v.signum() == target.signum());
    let rate = if speeding_up { accel } else { decel };
    let step = rate * dt;
    if (target - v).abs() <= step {
        target
    } else {
        v + step * (target - v).signum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_arcos::{Command, Decoder, OdometryTracker, Sip};

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    /// Drives the pure robot through a handshake; returns the received packets.
    fn connect(robot: &mut SimRobot, t: &mut Duration) -> Vec<sf_arcos::Packet> {
        let mut d = Decoder::new();
        let mut out = Vec::new();
        for c in [
            Command::Sync0,
            Command::Sync1,
            Command::Sync2,
            Command::Open,
        ] {
            robot.receive(*t, &c.to_frame());
            *t += ms(10);
            d.push(&robot.take_output());
            while let Some(p) = d.next_packet() {
                out.push(p);
            }
        }
        out
    }

    #[test]
    fn handshake_echoes_and_identity() {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        let got = connect(&mut robot, &mut t);
        let ids: Vec<u8> = got.iter().map(|p| p.id).collect();
        assert_eq!(ids, vec![0, 1, 2]);
        let id = RobotIdentity::parse(&got[2].payload).unwrap();
        assert_eq!(id.subclass, "p3at");
        assert_eq!(robot.snapshot().state, SimLinkState::Open);
        assert!(!robot.snapshot().motors_enabled);
    }

    #[test]
    fn junk_and_bad_checksums_are_ignored() {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut bad = Command::Sync0.to_frame();
        bad[5] ^= 1;
        robot.receive(ms(1), b"WMS2\r");
        robot.receive(ms(2), &bad);
        assert!(robot.take_output().is_empty());
        assert_eq!(robot.snapshot().bad_checksums, 1);
        robot.receive(ms(3), &Command::Sync0.to_frame());
        assert_eq!(robot.take_output(), Command::Sync0.to_frame());
    }

    #[test]
    fn out_of_sequence_sync_restarts() {
        let mut robot = SimRobot::new(SimConfig::default());
        robot.receive(ms(1), &Command::Sync0.to_frame());
        robot.receive(ms(2), &Command::Sync2.to_frame());
        assert_eq!(robot.snapshot().state, SimLinkState::Wait);
    }

    #[test]
    fn sips_stream_every_period_and_motors_need_enable() {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        connect(&mut robot, &mut t);
        robot.receive(t, &Command::Vel(300).to_frame());
        robot.advance(t + ms(1000));
        assert_eq!(
            robot.snapshot().speed_mm_per_s,
            0.0,
            "moved with motors off"
        );
        let sips = robot.snapshot().sips_sent;
        assert!((9..=11).contains(&sips), "{sips} SIPs in 1 s");
        t += ms(1000);
        robot.receive(t, &Command::Enable(true).to_frame());
        robot.receive(t, &Command::Vel(300).to_frame());
        robot.advance(t + ms(500));
        // 300 mm/s² for 0.5 s: 150 mm/s, trapezoidal.
        assert!((robot.snapshot().speed_mm_per_s - 150.0).abs() < 2.0);
        robot.advance(t + ms(1500));
        assert_eq!(robot.snapshot().speed_mm_per_s, 300.0);
    }

    #[test]
    fn seta_changes_the_ramp() {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        connect(&mut robot, &mut t);
        for c in [
            Command::Enable(true),
            Command::SetA(600),
            Command::SetA(-1200),
            Command::Vel(600),
        ] {
            robot.receive(t, &c.to_frame());
        }
        robot.advance(t + ms(500));
        assert!((robot.snapshot().speed_mm_per_s - 300.0).abs() < 4.0);
        t += ms(1000);
        robot.receive(t, &Command::Vel(0).to_frame());
        robot.advance(t + ms(250));
        assert!((robot.snapshot().speed_mm_per_s - 300.0).abs() < 4.0);
    }

    #[test]
    fn watchdog_stops_and_any_packet_revives() {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        connect(&mut robot, &mut t);
        robot.receive(t, &Command::Enable(true).to_frame());
        robot.receive(t, &Command::Vel(200).to_frame());
        robot.advance(t + ms(4000));
        let s = robot.snapshot();
        assert!(s.watchdog_tripped && s.speed_mm_per_s == 0.0);
        assert_eq!(s.state, SimLinkState::Open, "the session survives a trip");
        robot.receive(t + ms(4000), &Command::Pulse.to_frame());
        robot.advance(t + ms(5000));
        let s = robot.snapshot();
        assert_eq!(s.revivals, 1);
        assert!(s.speed_mm_per_s > 100.0, "real robots resume the old speed");
        // Zeroing first (in the same burst) is not a revival.
        robot.advance(t + ms(8000));
        let mut burst = Command::Vel(0).to_frame();
        burst.extend(Command::Rvel(0).to_frame());
        robot.receive(t + ms(8000), &burst);
        robot.advance(t + ms(9000));
        assert_eq!(robot.snapshot().revivals, 1);
        assert_eq!(robot.snapshot().speed_mm_per_s, 0.0);
    }

    #[test]
    fn revival_means_a_step_on_an_old_setpoint() {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        connect(&mut robot, &mut t);
        robot.receive(t, &Command::Enable(true).to_frame());
        robot.receive(t, &Command::Vel(200).to_frame());
        robot.receive(t, &Command::Rvel(20).to_frame());
        robot.advance(t + ms(3000));
        assert_eq!(robot.snapshot().watchdog_trips, 1);
        // A fresh request replacing both setpoints is a new command, not a revival.
        let mut burst = Command::Vel(150).to_frame();
        burst.extend(Command::Rvel(-10).to_frame());
        robot.receive(t + ms(3000), &burst);
        robot.advance(t + ms(6000));
        assert_eq!(robot.snapshot().revivals, 0);
        assert_eq!(robot.snapshot().watchdog_trips, 2);
        // VEL 0 alone leaves the old turn in force until the next step.
        robot.receive(t + ms(6000), &Command::Vel(0).to_frame());
        robot.advance(t + ms(6100));
        assert_eq!(robot.snapshot().revivals, 1);
        assert!(
            robot.snapshot().turn_deg_per_s < 0.0,
            "resumed the old turn"
        );
    }

    #[test]
    fn close_returns_to_wait_and_stops() {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        connect(&mut robot, &mut t);
        robot.receive(t, &Command::Enable(true).to_frame());
        robot.receive(t, &Command::Vel(200).to_frame());
        robot.advance(t + ms(1000));
        robot.receive(t + ms(1000), &Command::Close.to_frame());
        let s = robot.snapshot();
        assert_eq!(
            (s.state, s.speed_mm_per_s, s.motors_enabled),
            (SimLinkState::Wait, 0.0, false)
        );
        robot.take_output();
        robot.advance(t + ms(2000));
        assert!(robot.take_output().is_empty(), "SIPs after CLOSE");
    }

    #[test]
    fn vel2_estop_stall_bumpers_seto_and_config() {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        connect(&mut robot, &mut t);
        robot.receive(t, &Command::Enable(true).to_frame());
        robot.receive(
            t,
            &Command::Vel2 {
                left: 10,
                right: 10,
            }
            .to_frame(),
        );
        robot.advance(t + ms(2000));
        assert_eq!(robot.snapshot().speed_mm_per_s, 200.0);
        t += ms(2000);
        robot.receive(t, &Command::EStop.to_frame());
        robot.receive(t, &Command::Vel(300).to_frame()); // ignored until at rest
        robot.advance(t + ms(100));
        assert_eq!(robot.snapshot().speed_mm_per_s, 0.0);
        assert_eq!(robot.snapshot().setpoint_mm_per_s, 0.0);
        t += ms(100);
        robot.receive(t, &Command::SetO.to_frame());
        assert_eq!(robot.snapshot().odom_pose, Pose2D::default());
        assert!(robot.snapshot().true_pose.x_m > 0.2);
        robot.faults.stall = true;
        robot.faults.front_bumpers = 0b1;
        robot.take_output();
        robot.receive(t, &Command::Config.to_frame());
        robot.advance(t + ms(150));
        let mut d = Decoder::new();
        d.push(&robot.take_output());
        let mut saw_config = false;
        let mut saw_sip = false;
        while let Some(p) = d.next_packet() {
            if p.id == 0x20 {
                let cfg = RobotConfigPacket::parse(&p).unwrap();
                assert_eq!((cfg.watchdog_ms, cfg.sip_cycle_ms), (2000, 100));
                saw_config = true;
            } else if let Ok(sip) = Sip::parse(&p) {
                assert!(sip.left_stalled() && sip.right_stalled());
                assert_eq!(sip.front_bumpers(), 1);
                saw_sip = true;
            }
        }
        assert!(saw_config && saw_sip);
    }

    #[test]
    fn unpowered_motors_coast_to_rest_instead_of_stopping_dead() {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        connect(&mut robot, &mut t);
        robot.receive(t, &Command::Enable(true).to_frame());
        robot.receive(t, &Command::Vel(500).to_frame());
        // PULSE within the watchdog, or it stops the robot.
        for _ in 0..5 {
            t += ms(500);
            robot.receive(t, &Command::Pulse.to_frame());
        }
        assert_eq!(robot.snapshot().speed_mm_per_s, 500.0);
        robot.receive(t, &Command::Enable(false).to_frame());
        t += ms(100);
        robot.advance(t);
        let coast = f64::from(SimConfig::default().coast_decel_mm_per_s2);
        let v = robot.snapshot().speed_mm_per_s;
        assert!((v - (500.0 - coast * 0.1)).abs() < 1.0, "{v}");
        t += ms(1000);
        robot.advance(t);
        assert_eq!(robot.snapshot().speed_mm_per_s, 0.0);
        // The red button cuts power the same way.
        robot.receive(t, &Command::Enable(true).to_frame());
        robot.receive(t, &Command::Vel(400).to_frame());
        for _ in 0..5 {
            t += ms(500);
            robot.receive(t, &Command::Pulse.to_frame());
        }
        robot.faults.estop_button = true;
        t += ms(100);
        robot.advance(t);
        let v = robot.snapshot().speed_mm_per_s;
        assert!(v > 300.0 && v < 400.0, "{v}");
    }

    #[test]
    fn odometry_survives_the_15_bit_wrap_in_virtual_time() {
        // 20 m straight on a p3at (wraps at 15.24 m), decoded by the driver's tracker.
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        connect(&mut robot, &mut t);
        robot.receive(t, &Command::Enable(true).to_frame());
        let mut d = Decoder::new();
        let mut odo = OdometryTracker::new();
        let conv = robot.conv();
        let mut last = None;
        for _ in 0..200 {
            robot.receive(t, &Command::Vel(1200).to_frame());
            t += ms(200);
            robot.advance(t);
            d.push(&robot.take_output());
            while let Some(p) = d.next_packet() {
                if let Ok(sip) = Sip::parse(&p) {
                    last = Some(odo.update(&sip, &conv));
                }
            }
        }
        let pose = last.unwrap();
        let truth = robot.snapshot().odom_pose;
        assert!(truth.x_m > 20.0, "{truth:?}");
        assert!(
            (pose.x_mm / 1000.0 - truth.x_m).abs() < 0.13,
            "{pose:?} vs {truth:?}"
        );
    }

    #[test]
    fn left_open_streams_sips_and_trips() {
        let mut robot = SimRobot::new(SimConfig::default());
        robot.leave_open(200, 0);
        robot.advance(ms(3000));
        let s = robot.snapshot();
        assert!(s.sips_sent >= 25 && s.watchdog_tripped);
        assert_eq!(s.speed_mm_per_s, 0.0);
    }

    #[test]
    fn faults_damage_output() {
        let mut robot = SimRobot::new(SimConfig::default());
        robot.faults.drop_byte_prob = 0.5;
        robot.leave_open(0, 0);
        robot.advance(ms(1000));
        let out = robot.take_output();
        let full = 10 * 40;
        assert!(out.len() < full, "{} bytes", out.len());
        robot.faults.silent = true;
        robot.advance(ms(2000));
        assert!(robot.take_output().is_empty());
    }

    /// Drives `robot` (connected, motors on) at `mm_per_s` and `deg_per_s`
    /// for `s` seconds, refreshing the setpoints every 200 ms.
    fn drive(robot: &mut SimRobot, t: &mut Duration, mm_per_s: i16, deg_per_s: i16, s: u64) {
        for _ in 0..s * 5 {
            robot.receive(*t, &Command::Vel(mm_per_s).to_frame());
            robot.receive(*t, &Command::Rvel(deg_per_s).to_frame());
            *t += ms(200);
            robot.advance(*t);
            robot.take_output();
        }
    }

    fn enabled(cfg: SimConfig) -> (SimRobot, Duration) {
        let mut robot = SimRobot::new(cfg);
        let mut t = Duration::ZERO;
        connect(&mut robot, &mut t);
        robot.receive(t, &Command::Enable(true).to_frame());
        (robot, t)
    }

    fn heading_change(from: Pose2D, to: Pose2D) -> f64 {
        sf_shared::se2::angle_between_rad(from.theta_rad, to.theta_rad)
    }

    #[test]
    fn a_turn_slips_in_proportion_to_its_rate_and_the_odometry_does_not_know() {
        let slipping = SimConfig {
            odometry: OdometryErrors {
                heading_drift_deg_per_m: 0.0,
                heading_noise_deg_per_sqrt_m: 0.0,
                ..OdometryErrors::pioneer_3at(7)
            },
            ..SimConfig::default()
        };
        for (deg_per_s, cfg) in [
            (20, slipping.clone()),
            (40, slipping.clone()),
            (40, SimConfig::default()),
        ] {
            let (mut robot, mut t) = enabled(cfg.clone());
            let before = robot.snapshot();
            drive(&mut robot, &mut t, 200, deg_per_s, 3);
            let after = robot.snapshot();
            let odom = heading_change(before.odom_pose, after.odom_pose);
            let truth = heading_change(before.true_pose, after.true_pose);
            assert!(odom > 0.5, "{odom}");
            let lost = 1.0 - truth / odom;
            // Most of the run at the set rate (the ramp turns slower and
            // slips less): close to k * omega.
            let expected = cfg.odometry.slip_per_rad_per_s * f64::from(deg_per_s).to_radians();
            if cfg.odometry.slip_per_rad_per_s == 0.0 {
                assert!(lost.abs() < 1e-9, "perfect odometry lost {lost}");
            } else {
                assert!(
                    lost > 0.7 * expected && lost <= expected + 1e-9,
                    "{deg_per_s} deg/s: lost {lost}, expected about {expected}"
                );
            }
        }
        // Twice the rate, twice the slip (below the cap).
        let model = OdometryErrors::pioneer_3at(1);
        let slip = |w: f64| 1.0 - model.true_turn_rate(w) / w;
        assert!((slip(0.8) - 2.0 * slip(0.4)).abs() < 1e-12);
        assert!((slip(-0.8) - slip(0.8)).abs() < 1e-12);
        assert!((slip(10.0) - model.max_slip).abs() < 1e-12);
    }

    #[test]
    fn the_seeded_draws_repeat_and_have_the_moments_they_claim() {
        let draws = |seed| {
            let mut rng = Rng::seeded(seed);
            (0..20_000).map(|_| rng.gaussian()).collect::<Vec<f64>>()
        };
        let a = draws(7);
        assert_eq!(a, draws(7));
        assert_ne!(a, draws(8));
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        let var = a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / a.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
        // Tails beyond 3 sigma exist (a sum of 12 uniforms would still have
        // them, a clipped or uniform stand-in would not): about 0.27 %.
        let tails = a.iter().filter(|x| x.abs() > 3.0).count();
        assert!((20..110).contains(&tails), "{tails}");
        let mut rng = Rng::seeded(7);
        let hits = (0..10_000).filter(|_| rng.chance(0.1)).count();
        assert!((850..1150).contains(&hits), "{hits}");
        assert!((0..1000).all(|_| rng.nonzero_mask() != 0));
        assert!(!Rng::seeded(1).chance(0.0));
    }

    #[test]
    fn the_odometry_heading_drifts_on_a_straight_run_as_its_seed_says() {
        let straight = |seed: u64| {
            let (mut robot, mut t) = enabled(SimConfig {
                odometry: OdometryErrors::pioneer_3at(seed),
                ..SimConfig::default()
            });
            drive(&mut robot, &mut t, 500, 0, 10);
            robot.snapshot()
        };
        let a = straight(3);
        // The body drove straight: the true heading did not move.
        assert_eq!(a.true_pose.theta_rad, 0.0);
        assert!(a.true_pose.x_m > 4.5, "{:?}", a.true_pose);
        // The odometry's heading drifted: 0.5 deg/m over ~4.7 m, plus a
        // 0.3 deg/sqrt(m) walk.
        let drift_deg = a.odom_pose.theta_rad.to_degrees();
        assert!(
            (0.3..6.0).contains(&drift_deg.abs()),
            "drift {drift_deg} deg"
        );
        // Seeded: the same seed drifts the same, others differently.
        assert_eq!(straight(3).odom_pose, a.odom_pose);
        let others: Vec<f64> = (10..14).map(|s| straight(s).odom_pose.theta_rad).collect();
        assert!(others.iter().all(|&th| th != a.odom_pose.theta_rad));
        assert!(
            others
                .iter()
                .any(|&th| th.signum() != a.odom_pose.theta_rad.signum()),
            "{others:?}"
        );
    }

    #[test]
    fn the_odometry_walk_does_not_depend_on_how_time_is_cut_into_steps() {
        // The same drive, advanced on the 5 ms grid, or with extra wake-ups
        // in between (as serial bytes cause in the serve loop): the heading
        // walk is drawn per distance, so the odometry ends the same.
        let run = |extra_wakeups: bool| {
            let (mut robot, mut t) = enabled(SimConfig {
                odometry: OdometryErrors::pioneer_3at(5),
                ..SimConfig::default()
            });
            robot.receive(t, &Command::Vel(500).to_frame());
            for step in 0..2_000u32 {
                if extra_wakeups && step % 7 == 3 {
                    robot.advance(t + Duration::from_micros(1_700));
                }
                t += STEP;
                robot.advance(t);
                robot.take_output();
            }
            robot.snapshot()
        };
        let (grid, cut) = (run(false), run(true));
        assert!(grid.odom_pose.theta_rad != 0.0);
        assert!(
            (grid.odom_pose.theta_rad - cut.odom_pose.theta_rad).abs() < 1e-9,
            "{} vs {} rad",
            grid.odom_pose.theta_rad,
            cut.odom_pose.theta_rad
        );
    }

    #[test]
    fn sonar_discs_hear_the_nearest_person_or_wall_in_their_beam() {
        let scene = SonarScene {
            // A wall 3 m behind the robot, across its whole width.
            walls: vec![[(-3.0, -5.0), (-3.0, 5.0)]],
            // A person 2 m straight ahead.
            people: vec![(2.0, 0.0)],
            person_radius_m: 0.2,
        };
        let pose = Pose2D::default();
        // Discs 3 and 4 face +-10 degrees from (245, +-27) mm: the person's
        // near side is 2 - 0.2 - 0.245 m away.
        for disc in [3, 4] {
            let r = scene.range_m(&pose, disc, 5.0).expect("echo");
            assert!((r - 1.555).abs() < 0.02, "disc {disc}: {r}");
        }
        // Rear discs 11 and 12 (+-170 degrees, 241 mm back) hear the wall.
        for disc in [11, 12] {
            let r = scene.range_m(&pose, disc, 5.0).expect("echo");
            assert!((r - 2.76).abs() < 0.05, "disc {disc}: {r}");
        }
        // The side discs hear nothing within 5 m.
        assert_eq!(scene.range_m(&pose, 0, 5.0), None);
        assert_eq!(scene.range_m(&pose, 7, 5.0), None);
        assert_eq!(scene.range_m(&pose, 99, 5.0), None);
        // Turned to face the wall, the front discs hear it instead.
        let turned = Pose2D {
            theta_rad: std::f64::consts::PI,
            ..pose
        };
        let r = scene.range_m(&turned, 3, 5.0).expect("echo");
        assert!((r - 2.755).abs() < 0.05, "{r}");

        // Through the protocol: the SIPs carry these ranges, in mm.
        let (mut robot, mut t) = enabled(SimConfig::default());
        robot.set_sonar_scene(Some(scene));
        let mut d = Decoder::new();
        let mut ranges = [None; 16];
        for _ in 0..10 {
            t += ms(100);
            robot.advance(t);
            d.push(&robot.take_output());
            while let Some(p) = d.next_packet() {
                if let Ok(sip) = Sip::parse(&p) {
                    for reading in sip.sonar {
                        ranges[usize::from(reading.index)] = Some(reading.range_raw);
                    }
                }
            }
        }
        let front = ranges[3].expect("disc 3 reported");
        assert!((1535..=1575).contains(&front), "{front} mm");
        assert_eq!(ranges[0], Some(5000));
        let rear = ranges[11].expect("disc 11 reported");
        assert!((2710..=2810).contains(&rear), "{rear} mm");
        // Without a scene: the configured constant, as before.
        robot.set_sonar_scene(None);
        t += ms(500);
        robot.advance(t);
        d.push(&robot.take_output());
        while let Some(p) = d.next_packet() {
            if let Ok(sip) = Sip::parse(&p) {
                assert!(sip.sonar.iter().all(|r| r.range_raw == 5000));
            }
        }
    }
}
