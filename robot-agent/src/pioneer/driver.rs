//! The ARCOS client: handshake, state reflection, SIP decoding, shutdown.
//!
//! [`Pioneer`] is a blocking, poll-driven driver: the caller states what it
//! wants ([`Pioneer::set_motion`], [`Pioneer::enable_motors`]) and calls
//! [`Pioneer::service`] often (every 10–50 ms); `service` reads SIPs and sends
//! whatever the robot needs, like ARIA's state reflector: VEL/RVEL when they
//! change and every `refresh_ms` anyway, PULSE while idle. A lost link is
//! reported from `service` and retried there. For async programs,
//! [`super::PioneerHandle`] runs this on its own thread.
//!
//! Two safety rules shape the byte stream:
//! * A robot whose watchdog stopped it revives at its LAST speed on the next
//!   packet, so after any silence near the watchdog time, and at the start
//!   of every session, VEL 0 and RVEL 0 go out first.
//! * SYNC0 is byte-identical to PULSE, so sending it to a robot a dead client
//!   left open would revive that robot. The driver therefore listens before
//!   SYNC0: SIPs mean "left open", answered by VEL 0, RVEL 0, CLOSE.
//! * Unpowered motors do not brake. Turning the motors off while moving
//!   (an operator e-stop, shutdown) first commands VEL 0 / RVEL 0 with the
//!   braking deceleration (`brake_decel_mm_per_s2`), and sends ENABLE 0 only
//!   once a SIP shows the robot at rest (or `brake_timeout_ms` passed).
//! * The firmware caps speed too: SETV / SETRV with the configured limits go
//!   out at every connect. A pressed hardware e-stop cancels the motors
//!   request; after its release only a new `enable_motors(true)` (an
//!   operator's StartFollowing) powers them again.

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Isometry2, Vector2};
use sf_shared::config::{ConfigError, Validate};
use sf_shared::se2::wrap_angle_rad;

use super::config::PioneerConfig;
use super::link::{LinkOpener, RobotLink};
use super::status::PioneerStatus;
use crate::clock::{ControlTime, SharedClock, SystemClock};
use sf_arcos::info::CONFIG_PACKET;
use sf_arcos::sip::{SIP_MOVING, SIP_STOPPED};
use sf_arcos::{
    Command, ConvFactors, DecodeStats, Decoder, OdomPose, OdometryTracker, Packet,
    RobotConfigPacket, RobotIdentity, Sip,
};

/// Why the driver could not talk to the robot.
#[derive(Debug, thiserror::Error)]
pub enum PioneerError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The serial port could not be opened.
    #[error("cannot open robot port {port}: {source}")]
    Open {
        /// The port.
        port: String,
        /// The OS error.
        source: io::Error,
    },
    /// Reading or writing the port failed.
    #[error("serial I/O on {port} failed: {source}")]
    Io {
        /// The port.
        port: String,
        /// The OS error.
        source: io::Error,
    },
    /// Nothing completed the SYNC handshake.
    #[error(
        "no ARCOS robot completed the handshake on {port} (tried {bauds:?} baud{}); \
         is the robot on and the cable in?",
        if *saw_sips { ", it kept streaming SIPs after CLOSE" } else { "" }
    )]
    NoRobot {
        /// The port.
        port: String,
        /// Baud rates tried.
        bauds: Vec<u32>,
        /// SIPs were seen, but CLOSE did not stop them.
        saw_sips: bool,
    },
    /// The subclass has no known DistConvFactor.
    #[error(
        "robot subclass `{subclass}` has no known DistConvFactor (p3at: 0.465, p3at-sh: 1.0); \
         set pioneer.dist_mm_per_unit"
    )]
    UnknownSubclass {
        /// Subclass from the SYNC2 reply.
        subclass: String,
    },
    /// The session opened but no SIP came.
    #[error("robot on {port} accepted OPEN but sent no SIP within {waited_ms} ms")]
    NoSips {
        /// The port.
        port: String,
        /// How long the driver waited.
        waited_ms: u64,
    },
    /// An open link went quiet or failed; the driver will reconnect.
    #[error("link to the robot on {port} lost: {reason}")]
    LinkLost {
        /// The port.
        port: String,
        /// What happened.
        reason: String,
    },
    /// [`Pioneer::shutdown`] was called.
    #[error("the Pioneer driver was shut down")]
    ShutDown,
}

/// An open byte link plus its frame decoder.
struct Connection {
    link: Box<dyn RobotLink>,
    clock: SharedClock,
    decoder: Decoder,
    baud: u32,
}

impl Connection {
    fn send(&mut self, commands: &[Command]) -> io::Result<()> {
        let bytes: Vec<u8> = commands.iter().flat_map(|c| c.to_frame()).collect();
        self.link.write_all(&bytes)
    }

    /// The next checked packet, waiting until `deadline`.
    fn next_packet(&mut self, deadline: ControlTime) -> io::Result<Option<Packet>> {
        let mut buf = [0u8; 512];
        loop {
            if let Some(p) = self.decoder.next_packet() {
                return Ok(Some(p));
            }
            let now = self.clock.now();
            if now >= deadline {
                return Ok(None);
            }
            let wait = self
                .clock
                .wall_span(deadline.saturating_duration_since(now));
            let n = self.link.read_timeout(&mut buf, wait)?;
            self.decoder.push(&buf[..n]);
        }
    }

    /// Reads and discards for `duration`, then flushes the port's input.
    fn drain(&mut self, duration: Duration) -> io::Result<()> {
        let deadline = self.clock.now() + duration;
        while self.next_packet(deadline)?.is_some() {}
        self.link.clear_input()?;
        self.decoder.clear();
        Ok(())
    }
}

/// What one handshake attempt found.
enum SyncOutcome {
    Synced(RobotIdentity),
    LeftOpen,
    NoReply,
    OutOfStep,
}

fn is_sip(p: &Packet) -> bool {
    p.id == SIP_STOPPED || p.id == SIP_MOVING
}

/// Closes a robot that streams SIPs for a client that is gone. VEL 0 and
/// RVEL 0 lead, in the same write, because this first packet also clears a
/// tripped watchdog.
fn close_left_open(conn: &mut Connection) -> io::Result<()> {
    conn.send(&[Command::Vel(0), Command::Rvel(0), Command::Close])?;
    // p2os waits 400 ms after CLOSE before re-syncing; SIPs already in
    // flight are discarded with the flush.
    conn.drain(Duration::from_millis(400))
}

fn sync_once(conn: &mut Connection, cfg: &PioneerConfig) -> io::Result<SyncOutcome> {
    let listen_until = conn.clock.now() + cfg.listen();
    while let Some(p) = conn.next_packet(listen_until)? {
        if is_sip(&p) {
            close_left_open(conn)?;
            return Ok(SyncOutcome::LeftOpen);
        }
    }
    for (step, cmd) in [Command::Sync0, Command::Sync1, Command::Sync2]
        .into_iter()
        .enumerate()
    {
        conn.send(&[cmd])?;
        let deadline = conn.clock.now() + cfg.sync_timeout();
        loop {
            let Some(p) = conn.next_packet(deadline)? else {
                return Ok(SyncOutcome::NoReply);
            };
            if is_sip(&p) {
                close_left_open(conn)?;
                return Ok(SyncOutcome::LeftOpen);
            }
            if usize::from(p.id) == step {
                if step == 2 {
                    return Ok(match RobotIdentity::parse(&p.payload) {
                        Ok(id) => SyncOutcome::Synced(id),
                        Err(err) => {
                            tracing::warn!("pioneer: bad SYNC2 reply: {err}");
                            SyncOutcome::OutOfStep
                        }
                    });
                }
                break;
            }
            if p.id <= 2 {
                // An echo from an earlier attempt or a robot mid-sequence:
                // ARCOS restarts the handshake, so do we.
                return Ok(SyncOutcome::OutOfStep);
            }
            // Anything else (a late CONFIG, a stray packet) is ignored.
        }
    }
    Ok(SyncOutcome::OutOfStep)
}

/// Runs the SYNC handshake, trying each configured baud.
fn handshake(
    conn: &mut Connection,
    cfg: &PioneerConfig,
    port: &str,
    recoveries: &mut u64,
    abort: &AtomicBool,
) -> Result<RobotIdentity, PioneerError> {
    let io_err = |source| PioneerError::Io {
        port: port.to_string(),
        source,
    };
    let mut saw_sips = false;
    let bauds = cfg.bauds();
    for &baud in &bauds {
        conn.link.set_baud(baud).map_err(io_err)?;
        conn.baud = baud;
        conn.link.clear_input().map_err(io_err)?;
        conn.decoder.clear();
        for _ in 0..cfg.sync_tries_per_baud {
            if abort.load(Ordering::SeqCst) {
                return Err(PioneerError::ShutDown);
            }
            match sync_once(conn, cfg).map_err(io_err)? {
                SyncOutcome::Synced(id) => return Ok(id),
                SyncOutcome::LeftOpen => {
                    *recoveries += 1;
                    saw_sips = true;
                    tracing::warn!("pioneer: robot on {port} was left open; closed it, re-syncing");
                }
                SyncOutcome::NoReply => {
                    // A robot synced but never opened ignores SYNC0 (it is
                    // PULSE to it); CLOSE returns it to the wait state.
                    conn.send(&[Command::Close]).map_err(io_err)?;
                    conn.drain(Duration::from_millis(50)).map_err(io_err)?;
                }
                SyncOutcome::OutOfStep => {
                    conn.drain(Duration::from_millis(50)).map_err(io_err)?;
                }
            }
        }
    }
    Err(PioneerError::NoRobot {
        port: port.to_string(),
        bauds,
        saw_sips,
    })
}

/// Composes a session pose onto the pose where the previous session ended
/// (millimetres, so nalgebra's isometry directly; the heading wrapped the
/// one way, `sf_shared::se2`'s).
fn compose(base: &OdomPose, local: &OdomPose) -> OdomPose {
    let iso = |p: &OdomPose| Isometry2::new(Vector2::new(p.x_mm, p.y_mm), p.theta_rad);
    let p = iso(base) * iso(local);
    OdomPose {
        x_mm: p.translation.vector.x,
        y_mm: p.translation.vector.y,
        theta_rad: wrap_angle_rad(p.rotation.angle()),
        theta_unwrapped_rad: base.theta_unwrapped_rad + local.theta_unwrapped_rad,
    }
}

/// How often an unconfirmed ENABLE is repeated, and how many times.
const ENABLE_RETRY: Duration = Duration::from_millis(1000);
const ENABLE_TRIES: u32 = 3;
/// Longest single read inside [`Pioneer::service`], so sends stay on time.
const SERVICE_SLICE: Duration = Duration::from_millis(20);

/// Below these measured speeds the robot counts as at rest.
const REST_MM_PER_S: f64 = 10.0;
const REST_DEG_PER_S: f64 = 2.0;

/// A stop in progress before the motors go off.
#[derive(Debug, Clone, Copy)]
struct Braking {
    started: ControlTime,
    sent: bool,
}

/// An ENABLE the robot has not yet confirmed in a SIP.
#[derive(Debug, Clone, Copy)]
struct PendingEnable {
    on: bool,
    sent: u32,
    last_at: Option<ControlTime>,
}

/// The Pioneer driver. See the module docs.
pub struct Pioneer {
    cfg: PioneerConfig,
    opener: Box<dyn LinkOpener>,
    port: String,
    conn: Option<Connection>,
    conv: ConvFactors,
    odom: OdometryTracker,
    pose_base: OdomPose,
    status: PioneerStatus,
    decode_base: DecodeStats,
    watchdog: Duration,
    want_motors: bool,
    pending_enable: Option<PendingEnable>,
    braking: Option<Braking>,
    /// The decelerations (translation, rotation) of normal driving, restored
    /// when the motors come on again after a brake; unknown: not restored.
    normal_decel: (Option<u16>, Option<u16>),
    /// A brake changed the decelerations since the last restore.
    decel_overridden: bool,
    setpoint: (i16, i16),
    setpoint_at: Option<ControlTime>,
    sent_motion: Option<(i16, i16)>,
    last_motion_tx: ControlTime,
    last_tx: ControlTime,
    last_rx: ControlTime,
    next_reconnect: ControlTime,
    shut_down: bool,
    abort: Arc<AtomicBool>,
    clock: SharedClock,
}

impl std::fmt::Debug for Pioneer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pioneer")
            .field("port", &self.port)
            .field("link_up", &self.status.link_up)
            .finish_non_exhaustive()
    }
}

impl Pioneer {
    /// A driver that connects on its first [`Self::service`] call, on the
    /// robot's clock ([`SystemClock`]).
    pub fn new(opener: Box<dyn LinkOpener>, cfg: &PioneerConfig) -> Result<Self, PioneerError> {
        Self::new_with_clock(opener, cfg, Arc::new(SystemClock))
    }

    /// [`Self::new`] on `clock`: every read timeout, command cadence,
    /// watchdog guard, link timeout and sleep of the driver is in its
    /// control time (a simulation's virtual time, say).
    pub fn new_with_clock(
        opener: Box<dyn LinkOpener>,
        cfg: &PioneerConfig,
        clock: SharedClock,
    ) -> Result<Self, PioneerError> {
        cfg.validate("pioneer")?;
        let now = clock.now();
        Ok(Self {
            port: opener.describe(),
            cfg: cfg.clone(),
            opener,
            conn: None,
            conv: ConvFactors::with_dist(1.0),
            odom: OdometryTracker::new(),
            pose_base: OdomPose::default(),
            status: PioneerStatus::default(),
            decode_base: DecodeStats::default(),
            watchdog: Duration::from_millis(cfg.robot_watchdog_ms),
            want_motors: false,
            pending_enable: None,
            braking: None,
            normal_decel: (None, None),
            decel_overridden: false,
            setpoint: (0, 0),
            setpoint_at: None,
            sent_motion: None,
            last_motion_tx: now,
            last_tx: now,
            last_rx: now,
            next_reconnect: now,
            shut_down: false,
            abort: Arc::new(AtomicBool::new(false)),
            clock,
        })
    }

    /// Connects now: handshake, OPEN, CONFIG. Motors stay off until
    /// [`Self::enable_motors`].
    pub fn connect(opener: Box<dyn LinkOpener>, cfg: &PioneerConfig) -> Result<Self, PioneerError> {
        Self::connect_with_clock(opener, cfg, Arc::new(SystemClock))
    }

    /// [`Self::connect`] on `clock` (see [`Self::new_with_clock`]).
    pub fn connect_with_clock(
        opener: Box<dyn LinkOpener>,
        cfg: &PioneerConfig,
        clock: SharedClock,
    ) -> Result<Self, PioneerError> {
        let mut driver = Self::new_with_clock(opener, cfg, clock)?;
        driver.open_session()?;
        Ok(driver)
    }

    /// The clock the driver runs on.
    pub fn clock(&self) -> &SharedClock {
        &self.clock
    }

    /// A flag that, once set (from any thread), makes a handshake in
    /// progress give up at its next attempt with [`PioneerError::ShutDown`],
    /// so a shutdown need not wait for every baud to time out.
    pub fn abort_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.abort)
    }

    /// The latest status.
    pub fn status(&self) -> &PioneerStatus {
        &self.status
    }

    /// Unit conversions of the connected robot.
    pub fn conv(&self) -> ConvFactors {
        self.conv
    }

    /// Asks for a forward speed (mm/s, positive forward) and turn rate
    /// (deg/s, positive counter-clockwise), clamped to the configured limits.
    /// The request holds for `setpoint_timeout_ms`; renew it or the robot stops.
    pub fn set_motion(&mut self, vel_mm_per_s: f64, rvel_deg_per_s: f64) {
        let now = self.clock.now();
        self.set_motion_at(vel_mm_per_s, rvel_deg_per_s, now);
    }

    /// [`Self::set_motion`] for a request made at `at`.
    pub fn set_motion_at(&mut self, vel_mm_per_s: f64, rvel_deg_per_s: f64, at: ControlTime) {
        let clamp = |v: f64, max: f64| -> i16 {
            if v.is_finite() {
                // |max| <= 1200, so the rounded value fits an i16.
                v.clamp(-max, max).round() as i16
            } else {
                0
            }
        };
        self.setpoint = (
            clamp(vel_mm_per_s, self.cfg.max_vel_mm_per_s),
            clamp(rvel_deg_per_s, self.cfg.max_rvel_deg_per_s),
        );
        self.setpoint_at = Some(at);
    }

    /// Stops at once (VEL 0 / RVEL 0 on the next service).
    pub fn stop(&mut self) {
        self.setpoint = (0, 0);
        self.setpoint_at = None;
    }

    /// Motors on or off. Sent on the next service and repeated (up to three
    /// times) until a SIP confirms it; a later change on the robot (MOTORS
    /// button, e-stop) is reported, not overridden.
    ///
    /// Off while moving brakes first (see the module docs): the robot is
    /// commanded to rest with the braking deceleration, and ENABLE 0 waits
    /// for a SIP at rest.
    pub fn enable_motors(&mut self, on: bool) {
        self.want_motors = on;
        self.status.motors_requested = on;
        if on {
            self.braking = None;
        } else if self.conn.is_some() && self.status.motors_enabled {
            self.stop();
            if self.braking.is_none() {
                self.braking = Some(Braking {
                    started: self.clock.now(),
                    sent: false,
                });
            }
        }
        self.pending_enable = Some(PendingEnable {
            on,
            sent: 0,
            last_at: None,
        });
    }

    fn effective_setpoint(&self, now: ControlTime) -> (i16, i16) {
        if self.braking.is_some() {
            return (0, 0);
        }
        match self.setpoint_at {
            Some(at) if now.saturating_duration_since(at) <= self.cfg.setpoint_timeout() => {
                self.setpoint
            }
            _ => (0, 0),
        }
    }

    /// Reads SIPs and sends what is due for about `wait` of control time;
    /// reconnects a lost link when its retry is due (which can take longer
    /// than `wait`). While the clock stands still (a lock-step pause) it
    /// returns after one slice, so the caller's new requests are seen.
    /// Errors report a link lost or a reconnect failed in this call; the
    /// driver stays usable and keeps retrying.
    pub fn service(&mut self, wait: Duration) -> Result<&PioneerStatus, PioneerError> {
        if self.shut_down {
            return Err(PioneerError::ShutDown);
        }
        let end = self.clock.now() + wait;
        loop {
            self.service_slice(end)?;
            if self.clock.now() >= end || self.clock.is_paused() {
                return Ok(&self.status);
            }
        }
    }

    fn service_slice(&mut self, end: ControlTime) -> Result<(), PioneerError> {
        let now = self.clock.now();
        let slice = end.saturating_duration_since(now).min(SERVICE_SLICE);
        if self.conn.is_none() {
            if now < self.next_reconnect {
                let wait = slice.min(self.next_reconnect.saturating_duration_since(now));
                self.clock.sleep(wait);
                return Ok(());
            }
            return match self.open_session() {
                Ok(()) => Ok(()),
                Err(err) => {
                    self.next_reconnect = self.clock.now() + self.cfg.reconnect_interval();
                    self.status.last_error = Some(err.to_string());
                    Err(err)
                }
            };
        }
        let until = self.clock.now() + slice;
        if let Err(source) = self.pump(until) {
            return Err(self.lose_link(format!("read failed: {source}")));
        }
        let silent = self.clock.now().saturating_duration_since(self.last_rx);
        if silent > self.cfg.link_timeout() {
            return Err(self.lose_link(format!("no valid packet for {} ms", silent.as_millis())));
        }
        let now = self.clock.now();
        if let Err(source) = self.reflect(now) {
            return Err(self.lose_link(format!("write failed: {source}")));
        }
        Ok(())
    }

    /// Reads until `deadline` or the first read that returns bytes, and
    /// handles every packet they complete.
    fn pump(&mut self, deadline: ControlTime) -> io::Result<()> {
        let Some(conn) = self.conn.as_mut() else {
            return Ok(());
        };
        let mut buf = [0u8; 512];
        let now = self.clock.now();
        let wait = self
            .clock
            .wall_span(deadline.saturating_duration_since(now));
        let n = conn.link.read_timeout(&mut buf, wait)?;
        conn.decoder.push(&buf[..n]);
        let mut packets = Vec::new();
        while let Some(p) = conn.decoder.next_packet() {
            packets.push(p);
        }
        let stats = conn.decoder.stats();
        for p in packets {
            self.handle_packet(&p);
        }
        self.status.decode = add_stats(self.decode_base, stats);
        Ok(())
    }

    fn handle_packet(&mut self, p: &Packet) {
        let now = self.clock.now();
        self.last_rx = now;
        if is_sip(p) {
            match Sip::parse(p) {
                Ok(sip) => self.on_sip(&sip, now),
                Err(err) => {
                    self.status.bad_sips += 1;
                    tracing::debug!("pioneer: unusable SIP: {err}");
                }
            }
        } else if p.id == CONFIG_PACKET {
            match RobotConfigPacket::parse(p) {
                Ok(cfg) => {
                    // Trust only plausible values: a firmware with another
                    // CONFIG layout must not make every write look late.
                    if (500..=60_000).contains(&cfg.watchdog_ms) {
                        self.watchdog = self
                            .watchdog
                            .min(Duration::from_millis(u64::from(cfg.watchdog_ms)));
                    }
                    self.status.robot_config = Some(cfg);
                }
                Err(err) => tracing::debug!("pioneer: unusable CONFIG: {err}"),
            }
        }
    }

    fn on_sip(&mut self, sip: &Sip, now: ControlTime) {
        let conv = self.conv;
        let local = self.odom.update(sip, &conv);
        let s = &mut self.status;
        s.pose = compose(&self.pose_base, &local);
        s.vel_mm_per_s = conv.linear_mm_per_s(sip);
        s.rvel_deg_per_s = conv.angular_rad_per_s(sip).to_degrees();
        s.left_wheel_mm_per_s = f64::from(sip.left_vel_raw) * conv.vel_mm_s_per_unit;
        s.right_wheel_mm_per_s = f64::from(sip.right_vel_raw) * conv.vel_mm_s_per_unit;
        s.battery_v = sip.battery_v();
        s.stall_left = sip.left_stalled();
        s.stall_right = sip.right_stalled();
        s.front_bumpers = sip.front_bumpers();
        s.rear_bumpers = sip.rear_bumpers();
        s.motors_enabled = sip.motors_enabled();
        let estop_pressed = sip.estop() && !s.estop;
        s.estop = sip.estop();
        for r in &sip.sonar {
            let i = usize::from(r.index);
            if s.sonar_mm.len() <= i {
                s.sonar_mm.resize(i + 1, None);
            }
            s.sonar_mm[i] = Some(f64::from(r.range_raw) * conv.range_mm_per_unit);
        }
        s.sips += 1;
        s.last_sip_at = Some(now);
        if estop_pressed {
            // The button cut motor power. Releasing it must not bring the
            // motors back on its own: forget the request (and any ENABLE 1
            // still being retried, and the re-enable after a reconnect).
            s.hardware_estops += 1;
            s.motors_requested = false;
            self.want_motors = false;
            self.braking = None;
            if self.pending_enable.is_some_and(|p| p.on) {
                self.pending_enable = None;
            }
            tracing::warn!(
                "pioneer: hardware e-stop pressed; motors stay off until an operator enables them"
            );
        }
        if let Some(p) = self.pending_enable {
            if p.sent > 0 && s.motors_enabled == p.on {
                self.pending_enable = None;
            }
        }
    }

    /// Sends what the robot needs now (ARIA's state reflection).
    fn reflect(&mut self, now: ControlTime) -> io::Result<()> {
        if self.conn.is_none() {
            return Ok(());
        }
        let mut out = Vec::new();
        let guard = self.watchdog * 3 / 4;
        if now.saturating_duration_since(self.last_tx) >= guard {
            // The robot may have stopped on its watchdog; whatever we send
            // next revives it at its last speed unless that is zero first.
            out.extend([Command::Vel(0), Command::Rvel(0)]);
            self.sent_motion = Some((0, 0));
            self.status.watchdog_guards += 1;
            tracing::warn!(
                "pioneer: {} ms without sending; zeroing motion first",
                now.saturating_duration_since(self.last_tx).as_millis()
            );
        }
        if let Some(b) = &mut self.braking {
            if !b.sent {
                b.sent = true;
                self.status.brakes += 1;
                self.decel_overridden = true;
                out.extend(brake_commands(&self.cfg));
                self.sent_motion = Some((0, 0));
                self.last_motion_tx = now;
            }
            let started = b.started;
            if self.at_rest_since(started)
                || now.saturating_duration_since(started) >= self.cfg.brake_timeout()
            {
                self.braking = None;
            }
        }
        let braking = self.braking.is_some();
        // ENABLE 0 waits while the robot brakes.
        if let Some(p) = self.pending_enable.as_mut().filter(|p| !braking || p.on) {
            let due = p
                .last_at
                .is_none_or(|t| now.saturating_duration_since(t) >= ENABLE_RETRY);
            if p.sent >= ENABLE_TRIES {
                tracing::warn!(
                    "pioneer: robot did not confirm ENABLE {} after {} tries{}",
                    u8::from(p.on),
                    p.sent,
                    if self.status.estop {
                        " (e-stop engaged)"
                    } else {
                        ""
                    }
                );
                self.pending_enable = None;
            } else if due {
                if p.on && self.decel_overridden {
                    // Back to the decelerations of normal driving.
                    self.decel_overridden = false;
                    if let Some(d) = self.normal_decel.0 {
                        out.push(Command::SetA(-clamp_i16(d)));
                    }
                    if let Some(d) = self.normal_decel.1 {
                        out.push(Command::SetRa(-clamp_i16(d)));
                    }
                }
                out.push(Command::Enable(p.on));
                p.sent += 1;
                p.last_at = Some(now);
            }
        }
        let target = self.effective_setpoint(now);
        let motion_active = self.want_motors || target != (0, 0);
        let refresh_due = now.saturating_duration_since(self.last_motion_tx) >= self.cfg.refresh();
        if self.sent_motion != Some(target) || (refresh_due && motion_active) {
            out.extend([Command::Vel(target.0), Command::Rvel(target.1)]);
            self.sent_motion = Some(target);
            self.last_motion_tx = now;
        }
        if out.is_empty() && now.saturating_duration_since(self.last_tx) >= self.cfg.refresh() {
            out.push(Command::Pulse);
        }
        let Some(conn) = self.conn.as_mut() else {
            return Ok(());
        };
        if out.is_empty() {
            return Ok(());
        }
        conn.send(&out)?;
        self.last_tx = now;
        self.status.commanded_vel_mm_per_s = self.sent_motion.map_or(0, |m| m.0);
        self.status.commanded_rvel_deg_per_s = self.sent_motion.map_or(0, |m| m.1);
        Ok(())
    }

    fn lose_link(&mut self, reason: String) -> PioneerError {
        if let Some(conn) = self.conn.take() {
            self.decode_base = add_stats(self.decode_base, conn.decoder.stats());
        }
        self.status.link_up = false;
        self.status.link_losses += 1;
        let err = PioneerError::LinkLost {
            port: self.port.clone(),
            reason,
        };
        self.status.last_error = Some(err.to_string());
        self.next_reconnect = self.clock.now() + self.cfg.reconnect_interval();
        err
    }

    /// Opens the port and runs the whole session start; on failure no
    /// half-open connection is left behind.
    fn open_session(&mut self) -> Result<(), PioneerError> {
        let result = self.start_session();
        if result.is_err() {
            if let Some(conn) = self.conn.take() {
                self.decode_base = add_stats(self.decode_base, conn.decoder.stats());
            }
            self.status.link_up = false;
        }
        result
    }

    fn start_session(&mut self) -> Result<(), PioneerError> {
        if let Some(old) = self.conn.take() {
            self.decode_base = add_stats(self.decode_base, old.decoder.stats());
        }
        let port = self.port.clone();
        let io_err = |source| PioneerError::Io {
            port: port.clone(),
            source,
        };
        let link = self
            .opener
            .open(self.cfg.baud)
            .map_err(|source| PioneerError::Open {
                port: port.clone(),
                source,
            })?;
        let mut conn = Connection {
            link,
            clock: std::sync::Arc::clone(&self.clock),
            decoder: Decoder::new(),
            baud: self.cfg.baud,
        };
        let identity = handshake(
            &mut conn,
            &self.cfg,
            &port,
            &mut self.status.left_open_recoveries,
            &self.abort,
        )?;
        let conv = match self.cfg.dist_mm_per_unit {
            Some(d) => ConvFactors::with_dist(d),
            None => match ConvFactors::for_subclass(&identity.subclass) {
                Some(c) => c,
                None => {
                    // Synced but not open: CLOSE puts it back to waiting.
                    let _ = conn.send(&[Command::Close]);
                    return Err(PioneerError::UnknownSubclass {
                        subclass: identity.subclass,
                    });
                }
            },
        };
        tracing::info!(
            "pioneer: connected to {} ({} {}) on {port} at {} baud",
            identity.name,
            identity.class,
            identity.subclass,
            conn.baud
        );
        // ARIA waits one SIP cycle between SYNC2 and OPEN.
        self.clock.sleep(Duration::from_millis(100));
        conn.send(&[Command::Open, Command::Sonar(self.cfg.sonar)])
            .map_err(io_err)?;
        // A new session's odometry starts at zero: continue from here.
        if self.status.sessions > 0 {
            self.pose_base = self.status.pose;
        }
        self.odom.reset();
        self.conv = conv;
        self.status.identity = Some(identity);
        self.status.baud = Some(conn.baud);
        self.conn = Some(conn);
        let sips_before = self.status.sips;
        let had_config = self.status.robot_config.take();
        let start = self.clock.now();
        let config_deadline = start + self.cfg.config_timeout();
        let mut next_request = start;
        while self.status.robot_config.is_none() && self.clock.now() < config_deadline {
            if self.clock.now() >= next_request {
                if let Some(c) = self.conn.as_mut() {
                    c.send(&[Command::Config]).map_err(io_err)?;
                }
                next_request = self.clock.now() + Duration::from_millis(300);
            }
            self.pump(next_request.min(config_deadline))
                .map_err(io_err)?;
        }
        if self.status.robot_config.is_none() {
            tracing::warn!("pioneer: no CONFIG reply; using configured limits");
            self.status.robot_config = had_config;
        }
        let sip_deadline =
            self.clock.now() + self.cfg.sync_timeout().max(Duration::from_millis(500));
        while self.status.sips == sips_before && self.clock.now() < sip_deadline {
            self.pump(sip_deadline).map_err(io_err)?;
        }
        if self.status.sips == sips_before {
            let waited_ms = self
                .clock
                .now()
                .saturating_duration_since(start)
                .as_millis() as u64;
            if let Some(mut c) = self.conn.take() {
                let _ = c.send(&[Command::Close]);
            }
            return Err(PioneerError::NoSips {
                port: port.clone(),
                waited_ms,
            });
        }
        // The firmware caps speed too (SETV / SETRV), so a request that got
        // past the driver's clamp still cannot exceed the configured limits.
        let mut first = vec![
            Command::Vel(0),
            Command::Rvel(0),
            Command::SetV(limit_i16(self.cfg.max_vel_mm_per_s)),
            Command::SetRv(limit_i16(self.cfg.max_rvel_deg_per_s)),
        ];
        let robot = self.status.robot_config.as_ref();
        self.normal_decel = (
            self.cfg
                .trans_decel_mm_per_s2
                .or(robot.map(|c| c.trans_decel)),
            self.cfg.rot_decel_deg_per_s2.or(robot.map(|c| c.rot_decel)),
        );
        self.decel_overridden = false;
        self.braking = None;
        if let Some(a) = self.cfg.trans_accel_mm_per_s2 {
            first.push(Command::SetA(clamp_i16(a)));
        }
        if let Some(d) = self.cfg.trans_decel_mm_per_s2 {
            first.push(Command::SetA(-clamp_i16(d)));
        }
        if let Some(a) = self.cfg.rot_accel_deg_per_s2 {
            first.push(Command::SetRa(clamp_i16(a)));
        }
        if let Some(d) = self.cfg.rot_decel_deg_per_s2 {
            first.push(Command::SetRa(-clamp_i16(d)));
        }
        if let Some(c) = self.conn.as_mut() {
            c.send(&first).map_err(io_err)?;
        }
        let now = self.clock.now();
        self.sent_motion = Some((0, 0));
        // A fresh session must not resume an old request.
        self.setpoint = (0, 0);
        self.setpoint_at = None;
        self.last_tx = now;
        self.last_motion_tx = now;
        self.last_rx = now;
        // Motors are off after every OPEN; re-enable only if asked before.
        self.pending_enable = self.want_motors.then_some(PendingEnable {
            on: true,
            sent: 0,
            last_at: None,
        });
        self.status.link_up = true;
        self.status.sessions += 1;
        self.status.last_error = None;
        self.status.commanded_vel_mm_per_s = 0;
        self.status.commanded_rvel_deg_per_s = 0;
        Ok(())
    }

    /// Stops the robot and ends the session: VEL 0, RVEL 0, ENABLE 0,
    /// CLOSE. Later calls to [`Self::service`] return
    /// [`PioneerError::ShutDown`]. Dropping the driver does the same.
    pub fn shutdown(&mut self) -> Result<(), PioneerError> {
        self.shut_down = true;
        self.want_motors = false;
        self.stop();
        if self.conn.is_some() && self.status.motors_enabled && self.moving() {
            if let Err(err) = self.brake_to_rest() {
                tracing::warn!("pioneer: braking before shutdown: {err}");
            }
        }
        let Some(mut conn) = self.conn.take() else {
            return Ok(());
        };
        self.status.link_up = false;
        let port = self.port.clone();
        let io_err = |source| PioneerError::Io { port, source };
        let clock = &self.clock;
        let result = conn
            .send(&[Command::Vel(0), Command::Rvel(0), Command::Enable(false)])
            .and_then(|()| {
                // ARIA leaves the robot 100 ms between ENABLE 0 and CLOSE.
                clock.sleep(Duration::from_millis(100));
                conn.send(&[Command::Close])
            });
        self.status.commanded_vel_mm_per_s = 0;
        self.status.commanded_rvel_deg_per_s = 0;
        result.map_err(io_err)
    }
}

impl Pioneer {
    /// The last SIP showed the robot moving.
    fn moving(&self) -> bool {
        self.status.vel_mm_per_s.abs() >= REST_MM_PER_S
            || self.status.rvel_deg_per_s.abs() >= REST_DEG_PER_S
    }

    /// A SIP that arrived after `since` shows the robot at rest.
    fn at_rest_since(&self, since: ControlTime) -> bool {
        self.status.last_sip_at.is_some_and(|at| at > since) && !self.moving()
    }

    /// Brakes to rest and waits for it (at most `brake_timeout_ms`), blocking.
    fn brake_to_rest(&mut self) -> io::Result<()> {
        let started = self.clock.now();
        self.status.brakes += 1;
        if let Some(c) = self.conn.as_mut() {
            c.send(&brake_commands(&self.cfg))?;
        }
        self.last_tx = started;
        let deadline = started + self.cfg.brake_timeout();
        while self.clock.now() < deadline && !self.at_rest_since(started) {
            self.pump((self.clock.now() + SERVICE_SLICE).min(deadline))?;
            let now = self.clock.now();
            if now.saturating_duration_since(self.last_tx) >= self.cfg.refresh() {
                // Keep the watchdog fed while waiting.
                if let Some(c) = self.conn.as_mut() {
                    c.send(&[Command::Pulse])?;
                }
                self.last_tx = now;
            }
        }
        Ok(())
    }
}

/// Zero speed with the braking decelerations, in the order the robot needs
/// them: decelerations first, so VEL 0 already ramps with them.
fn brake_commands(cfg: &PioneerConfig) -> [Command; 4] {
    [
        Command::SetA(-clamp_i16(cfg.brake_decel_mm_per_s2)),
        Command::SetRa(-clamp_i16(cfg.brake_rot_decel_deg_per_s2)),
        Command::Vel(0),
        Command::Rvel(0),
    ]
}

/// A configured speed limit (validated to 0..=1200) as a command argument.
fn limit_i16(v: f64) -> i16 {
    if v.is_finite() {
        v.clamp(0.0, f64::from(i16::MAX)).round() as i16
    } else {
        0
    }
}

impl Drop for Pioneer {
    fn drop(&mut self) {
        if self.conn.is_some() {
            if let Err(err) = self.shutdown() {
                tracing::warn!("pioneer: shutdown on drop: {err}");
            }
        }
    }
}

fn clamp_i16(v: u16) -> i16 {
    i16::try_from(v).unwrap_or(i16::MAX)
}

fn add_stats(a: DecodeStats, b: DecodeStats) -> DecodeStats {
    DecodeStats {
        packets: a.packets + b.packets,
        bad_checksums: a.bad_checksums + b.bad_checksums,
        bad_counts: a.bad_counts + b.bad_counts,
        junk_bytes: a.junk_bytes + b.junk_bytes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_continues_from_the_previous_session() {
        let base = OdomPose {
            x_mm: 1000.0,
            y_mm: 0.0,
            theta_rad: std::f64::consts::FRAC_PI_2,
            theta_unwrapped_rad: std::f64::consts::FRAC_PI_2,
        };
        let local = OdomPose {
            x_mm: 500.0,
            y_mm: 0.0,
            theta_rad: 0.1,
            theta_unwrapped_rad: 0.1,
        };
        let p = compose(&base, &local);
        assert!((p.x_mm - 1000.0).abs() < 1e-9 && (p.y_mm - 500.0).abs() < 1e-9);
        assert!((p.theta_rad - (std::f64::consts::FRAC_PI_2 + 0.1)).abs() < 1e-12);
    }
}
