//! Server information packets (SIP, types 0x32/0x33), parsed by length.
//!
//! Fields after DIGOUT exist only on newer firmware, so each one is read only
//! if bytes remain. Raw values stay in robot units here; [`ConvFactors`]
//! converts them and [`OdometryTracker`] unwraps the 15-bit positions and the
//! 4096-units-per-turn heading into a continuous pose.

use std::f64::consts::PI;

use super::packet::{encode_frame, EncodeError, Packet};

/// SIP type while the motors are stopped.
pub const SIP_STOPPED: u8 = 0x32;
/// SIP type while the robot is moving.
pub const SIP_MOVING: u8 = 0x33;

/// Why a packet is not a usable SIP.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SipError {
    /// Not type 0x32/0x33.
    #[error("packet type 0x{id:02X} is not a SIP")]
    NotASip {
        /// The type byte.
        id: u8,
    },
    /// Ends before a mandatory field.
    #[error("SIP truncated: {len} payload bytes, the {field} field needs {need}")]
    Truncated {
        /// Payload bytes present.
        len: usize,
        /// Bytes needed to read the field.
        need: usize,
        /// The field.
        field: &'static str,
    },
}

/// One sonar reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SonarReading {
    /// Disc number, 0–31.
    pub index: u8,
    /// Range in robot units (× RangeConvFactor = mm).
    pub range_raw: u16,
}

/// User I/O block after the sonar readings (absent on very old firmware).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SipIo {
    /// Gripper state bits.
    pub grip_state: u8,
    /// Analog port selected with ADSEL.
    pub anport: u8,
    /// Analog reading, 0–255 = 0–5 V.
    pub analog: u8,
    /// User digital inputs.
    pub digin: u8,
    /// User digital outputs.
    pub digout: u8,
}

/// A decoded standard SIP, raw robot units.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sip {
    /// Type 0x33 (moving) rather than 0x32.
    pub moving: bool,
    /// XPOS, 15 significant bits.
    pub x_raw: u16,
    /// YPOS, 15 significant bits.
    pub y_raw: u16,
    /// THPOS, 4096 units per turn.
    pub th_raw: i16,
    /// Left wheel velocity (× VelConvFactor = mm/s).
    pub left_vel_raw: i16,
    /// Right wheel velocity.
    pub right_vel_raw: i16,
    /// Battery, decivolts.
    pub battery_dv: u8,
    /// Stall and bumper bits: bit 0 left stall, 1–7 rear bumpers, 8 right stall, 9–15 front bumpers.
    pub stall_bumpers: u16,
    /// Heading servo setpoint, THPOS units.
    pub control_raw: i16,
    /// FLAGS: bit 0 motors enabled, 1–4 sonar arrays, 5 e-stop.
    pub flags: u16,
    /// Compass, 2-degree units.
    pub compass_raw: u8,
    /// Sonar readings new since the last SIP.
    pub sonar: Vec<SonarReading>,
    /// Gripper / analog / digital I/O.
    pub io: Option<SipIo>,
    /// Battery, decivolts, 2-byte version.
    pub battery_x10_dv: Option<u16>,
    /// Charge state (255 unknown).
    pub charge_state: Option<u8>,
    /// Rotational velocity, 0.1 deg/s.
    pub rot_vel_decideg_per_s: Option<i16>,
    /// Internal fault flags.
    pub fault_flags: Option<u16>,
    /// Lateral velocity, mm/s (Seekur; MobileSim always sends 0).
    pub lat_vel_mm_per_s: Option<i16>,
    /// Temperature, °C (−127 unknown).
    pub temperature_c: Option<i8>,
    /// Battery state of charge, percent.
    pub state_of_charge_pct: Option<u8>,
}

/// A little-endian reader that tracks what is left.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }
    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], SipError> {
        if self.remaining() < n {
            return Err(SipError::Truncated {
                len: self.buf.len(),
                need: self.pos + n,
                field,
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self, field: &'static str) -> Result<u8, SipError> {
        Ok(self.take(1, field)?[0])
    }
    fn u16(&mut self, field: &'static str) -> Result<u16, SipError> {
        let b = self.take(2, field)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn i16(&mut self, field: &'static str) -> Result<i16, SipError> {
        let b = self.take(2, field)?;
        Ok(i16::from_le_bytes([b[0], b[1]]))
    }
    /// An optional trailing field: present only if all its bytes remain.
    fn opt_u8(&mut self) -> Option<u8> {
        (self.remaining() >= 1).then(|| self.u8("").ok()).flatten()
    }
    fn opt_u16(&mut self) -> Option<u16> {
        (self.remaining() >= 2).then(|| self.u16("").ok()).flatten()
    }
    fn opt_i16(&mut self) -> Option<i16> {
        (self.remaining() >= 2).then(|| self.i16("").ok()).flatten()
    }
}

impl Sip {
    /// Parses a checked packet of type 0x32/0x33.
    pub fn parse(packet: &Packet) -> Result<Self, SipError> {
        if packet.id != SIP_STOPPED && packet.id != SIP_MOVING {
            return Err(SipError::NotASip { id: packet.id });
        }
        let mut r = Reader {
            buf: &packet.payload,
            pos: 0,
        };
        let x_raw = r.u16("XPOS")? & 0x7FFF;
        let y_raw = r.u16("YPOS")? & 0x7FFF;
        let th_raw = r.i16("THPOS")?;
        let left_vel_raw = r.i16("L VEL")?;
        let right_vel_raw = r.i16("R VEL")?;
        let battery_dv = r.u8("BATTERY")?;
        let stall_bumpers = r.u16("STALL AND BUMPERS")?;
        let control_raw = r.i16("CONTROL")?;
        let flags = r.u16("FLAGS")?;
        let compass_raw = r.u8("COMPASS")?;
        let n = r.u8("SONAR COUNT")?;
        let mut sonar = Vec::with_capacity(n as usize);
        for _ in 0..n {
            let index = r.u8("sonar NUMBER")?;
            let range_raw = r.u16("sonar RANGE")?;
            sonar.push(SonarReading { index, range_raw });
        }
        let io = if r.remaining() >= 5 {
            let b = r.take(5, "IO")?;
            Some(SipIo {
                grip_state: b[0],
                anport: b[1],
                analog: b[2],
                digin: b[3],
                digout: b[4],
            })
        } else {
            None
        };
        let battery_x10_dv = r.opt_u16();
        let charge_state = r.opt_u8();
        let rot_vel_decideg_per_s = r.opt_i16();
        let fault_flags = r.opt_u16();
        let lat_vel_mm_per_s = r.opt_i16();
        let temperature_c = r.opt_u8().map(|t| i8::from_ne_bytes([t]));
        let state_of_charge_pct = r.opt_u8();
        Ok(Self {
            moving: packet.id == SIP_MOVING,
            x_raw,
            y_raw,
            th_raw,
            left_vel_raw,
            right_vel_raw,
            battery_dv,
            stall_bumpers,
            control_raw,
            flags,
            compass_raw,
            sonar,
            io,
            battery_x10_dv,
            charge_state,
            rot_vel_decideg_per_s,
            fault_flags,
            lat_vel_mm_per_s,
            temperature_c,
            state_of_charge_pct,
        })
    }

    /// The SIP as a frame. Optional fields are written in order up to the
    /// first `None` (a later field cannot be present without the earlier ones).
    pub fn to_frame(&self) -> Result<Vec<u8>, EncodeError> {
        let mut p = Vec::with_capacity(48);
        p.extend_from_slice(&(self.x_raw & 0x7FFF).to_le_bytes());
        p.extend_from_slice(&(self.y_raw & 0x7FFF).to_le_bytes());
        p.extend_from_slice(&self.th_raw.to_le_bytes());
        p.extend_from_slice(&self.left_vel_raw.to_le_bytes());
        p.extend_from_slice(&self.right_vel_raw.to_le_bytes());
        p.push(self.battery_dv);
        p.extend_from_slice(&self.stall_bumpers.to_le_bytes());
        p.extend_from_slice(&self.control_raw.to_le_bytes());
        p.extend_from_slice(&self.flags.to_le_bytes());
        p.push(self.compass_raw);
        let n = u8::try_from(self.sonar.len()).map_err(|_| EncodeError::TooLong {
            len: 3 * self.sonar.len(),
        })?;
        p.push(n);
        for s in &self.sonar {
            p.push(s.index);
            p.extend_from_slice(&s.range_raw.to_le_bytes());
        }
        'opt: {
            let Some(io) = self.io else { break 'opt };
            p.extend_from_slice(&[io.grip_state, io.anport, io.analog, io.digin, io.digout]);
            let Some(b) = self.battery_x10_dv else {
                break 'opt;
            };
            p.extend_from_slice(&b.to_le_bytes());
            let Some(c) = self.charge_state else {
                break 'opt;
            };
            p.push(c);
            let Some(rv) = self.rot_vel_decideg_per_s else {
                break 'opt;
            };
            p.extend_from_slice(&rv.to_le_bytes());
            let Some(f) = self.fault_flags else {
                break 'opt;
            };
            p.extend_from_slice(&f.to_le_bytes());
            let Some(lv) = self.lat_vel_mm_per_s else {
                break 'opt;
            };
            p.extend_from_slice(&lv.to_le_bytes());
            let Some(t) = self.temperature_c else {
                break 'opt;
            };
            p.extend_from_slice(&t.to_le_bytes());
            let Some(soc) = self.state_of_charge_pct else {
                break 'opt;
            };
            p.push(soc);
        }
        let id = if self.moving { SIP_MOVING } else { SIP_STOPPED };
        encode_frame(id, &p)
    }

    /// Left wheel stalled.
    pub fn left_stalled(&self) -> bool {
        self.stall_bumpers & 0x0001 != 0
    }
    /// Right wheel stalled.
    pub fn right_stalled(&self) -> bool {
        self.stall_bumpers & 0x0100 != 0
    }
    /// Rear bumper ring, one bit per segment.
    pub fn rear_bumpers(&self) -> u8 {
        ((self.stall_bumpers >> 1) & 0x7F) as u8
    }
    /// Front bumper ring, one bit per segment.
    pub fn front_bumpers(&self) -> u8 {
        ((self.stall_bumpers >> 9) & 0x7F) as u8
    }
    /// Motors enabled (FLAGS bit 0).
    pub fn motors_enabled(&self) -> bool {
        self.flags & 0x0001 != 0
    }
    /// Sonar arrays on (FLAGS bits 1–4).
    pub fn sonar_arrays(&self) -> u8 {
        ((self.flags >> 1) & 0x0F) as u8
    }
    /// Hardware e-stop engaged (FLAGS bit 5, as ARIA reads it).
    pub fn estop(&self) -> bool {
        self.flags & 0x0020 != 0
    }
    /// Battery voltage, preferring the 2-byte field when present.
    pub fn battery_v(&self) -> f64 {
        f64::from(self.battery_x10_dv.unwrap_or(u16::from(self.battery_dv))) / 10.0
    }
}

/// Robot-unit conversions for one robot subclass (ARIA's parameter files).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConvFactors {
    /// mm per XPOS/YPOS unit.
    pub dist_mm_per_unit: f64,
    /// rad per THPOS unit (2π/4096).
    pub angle_rad_per_unit: f64,
    /// mm/s per wheel velocity unit.
    pub vel_mm_s_per_unit: f64,
    /// mm per sonar range unit.
    pub range_mm_per_unit: f64,
    /// rad/s of rotation per mm/s of wheel velocity difference (ARIA DiffConvFactor).
    pub diff_conv: f64,
    /// mm/s per VEL2 unit.
    pub vel2_divisor: f64,
}

/// THPOS units per revolution.
pub const ANGLE_UNITS_PER_TURN: i64 = 4096;

impl ConvFactors {
    /// Factors for a subclass as the SYNC2 reply names it (case-insensitive).
    /// `p3at` reports positions in 0.465 mm units; the SH (ARCOS) variants in mm.
    pub fn for_subclass(subclass: &str) -> Option<Self> {
        let dist = match subclass.to_ascii_lowercase().as_str() {
            "p3at" => 0.465,
            "p3at-sh" | "p3atiw-sh" => 1.0,
            _ => return None,
        };
        Some(Self::with_dist(dist))
    }

    /// P3-AT factors with the given DistConvFactor.
    pub fn with_dist(dist_mm_per_unit: f64) -> Self {
        Self {
            dist_mm_per_unit,
            angle_rad_per_unit: 2.0 * PI / ANGLE_UNITS_PER_TURN as f64,
            vel_mm_s_per_unit: 1.0,
            range_mm_per_unit: 1.0,
            diff_conv: 0.0034,
            vel2_divisor: 20.0,
        }
    }

    /// Forward speed from the wheel velocities, mm/s.
    pub fn linear_mm_per_s(&self, sip: &Sip) -> f64 {
        (f64::from(sip.left_vel_raw) + f64::from(sip.right_vel_raw)) / 2.0 * self.vel_mm_s_per_unit
    }

    /// Turn rate, rad/s counter-clockwise: ROTVEL when the firmware sends it,
    /// else ARIA's `(R − L)/2 × DiffConvFactor`.
    pub fn angular_rad_per_s(&self, sip: &Sip) -> f64 {
        match sip.rot_vel_decideg_per_s {
            Some(rv) => (f64::from(rv) / 10.0).to_radians(),
            None => {
                (f64::from(sip.right_vel_raw) - f64::from(sip.left_vel_raw)) / 2.0
                    * self.vel_mm_s_per_unit
                    * self.diff_conv
            }
        }
    }
}

/// Odometry pose unwrapped from SIP raw values.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OdomPose {
    /// mm.
    pub x_mm: f64,
    /// mm.
    pub y_mm: f64,
    /// Heading, (−π, π].
    pub theta_rad: f64,
    /// Heading accumulated without wrapping (turns add 2π).
    pub theta_unwrapped_rad: f64,
}

/// Turns the wrapping SIP positions into a continuous pose.
#[derive(Debug, Clone, Default)]
pub struct OdometryTracker {
    last: Option<(u16, u16, i16)>,
    x_units: i64,
    y_units: i64,
    th_units: i64,
}

/// Signed 15-bit difference, mapped into [−2^14, 2^14).
fn delta15(cur: u16, prev: u16) -> i64 {
    let d = (i64::from(cur) - i64::from(prev)).rem_euclid(1 << 15);
    if d >= 1 << 14 {
        d - (1 << 15)
    } else {
        d
    }
}

/// A heading count wrapped into (−2048, 2048] THPOS units, the (−π, π] of
/// the wrapped heading. The protocol's heading is an integer count, so it is
/// wrapped in its own units, exactly, like [`delta_heading`]; angles in
/// radians are wrapped by `sf_shared::se2`, which this crate does not
/// depend on.
fn wrap_heading_units(units: i64) -> i64 {
    let r = units.rem_euclid(ANGLE_UNITS_PER_TURN);
    if r > ANGLE_UNITS_PER_TURN / 2 {
        r - ANGLE_UNITS_PER_TURN
    } else {
        r
    }
}

/// Signed heading difference in [−2048, 2048).
fn delta_heading(cur: i16, prev: i16) -> i64 {
    let d = (i64::from(cur) - i64::from(prev)).rem_euclid(ANGLE_UNITS_PER_TURN);
    if d >= ANGLE_UNITS_PER_TURN / 2 {
        d - ANGLE_UNITS_PER_TURN
    } else {
        d
    }
}

/// A 15-bit value read as signed, so a start just below zero stays negative.
fn signed15(v: u16) -> i64 {
    let v = i64::from(v & 0x7FFF);
    if v >= 1 << 14 {
        v - (1 << 15)
    } else {
        v
    }
}

impl OdometryTracker {
    /// A tracker that takes its first SIP as absolute.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets history (after a reconnect the robot's odometry restarts).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Folds one SIP in and returns the pose.
    pub fn update(&mut self, sip: &Sip, conv: &ConvFactors) -> OdomPose {
        match self.last {
            None => {
                self.x_units = signed15(sip.x_raw);
                self.y_units = signed15(sip.y_raw);
                self.th_units = i64::from(sip.th_raw);
            }
            Some((x, y, th)) => {
                self.x_units += delta15(sip.x_raw, x);
                self.y_units += delta15(sip.y_raw, y);
                self.th_units += delta_heading(sip.th_raw, th);
            }
        }
        self.last = Some((sip.x_raw, sip.y_raw, sip.th_raw));
        self.pose(conv)
    }

    /// The current pose.
    pub fn pose(&self, conv: &ConvFactors) -> OdomPose {
        OdomPose {
            x_mm: self.x_units as f64 * conv.dist_mm_per_unit,
            y_mm: self.y_units as f64 * conv.dist_mm_per_unit,
            theta_rad: wrap_heading_units(self.th_units) as f64 * conv.angle_rad_per_unit,
            theta_unwrapped_rad: self.th_units as f64 * conv.angle_rad_per_unit,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::packet::Decoder;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    fn decode(bytes: &[u8]) -> Packet {
        let mut d = Decoder::new();
        d.push(bytes);
        d.next_packet().expect("a valid frame")
    }

    const WORKED: &str =
        "FA FB 2C 33 E8 03 06 FF 00 04 96 00 FA 00 81 00 00 00 00 1F 00 00 02 00 DC 05 01 EF 10 \
        00 00 00 FF FF 81 00 00 61 00 00 00 00 00 81 00 32 6E";

    #[test]
    fn worked_example_sip_decodes() {
        let sip = Sip::parse(&decode(&hex(WORKED))).unwrap();
        assert!(sip.moving);
        assert_eq!(sip.x_raw, 1000);
        assert_eq!(sip.y_raw, 0x7F06); // -250 masked to 15 bits
        assert_eq!(sip.th_raw, 1024);
        assert_eq!((sip.left_vel_raw, sip.right_vel_raw), (150, 250));
        assert_eq!(sip.battery_dv, 129);
        assert_eq!(sip.flags, 0x1F);
        assert!(sip.motors_enabled());
        assert_eq!(sip.sonar_arrays(), 0x0F);
        assert!(!sip.estop());
        assert_eq!(
            sip.sonar,
            vec![
                SonarReading {
                    index: 0,
                    range_raw: 1500
                },
                SonarReading {
                    index: 1,
                    range_raw: 4335
                }
            ]
        );
        assert_eq!(sip.io.unwrap().digin, 0xFF);
        assert_eq!(sip.battery_x10_dv, Some(129));
        assert_eq!(sip.charge_state, Some(0));
        assert_eq!(sip.rot_vel_decideg_per_s, Some(97));
        assert_eq!(sip.fault_flags, Some(0));
        let conv = ConvFactors::for_subclass("p3at-sh").unwrap();
        assert!((conv.angular_rad_per_s(&sip).to_degrees() - 9.7).abs() < 1e-9);
        assert!((conv.linear_mm_per_s(&sip) - 200.0).abs() < 1e-9);
        let pose = OdometryTracker::new().update(&sip, &conv);
        assert_eq!((pose.x_mm, pose.y_mm), (1000.0, -250.0));
        assert!((pose.theta_rad - PI / 2.0).abs() < 1e-9);
    }

    #[test]
    fn minimal_p2os_sip_ends_at_digout_or_earlier() {
        let sip = Sip::parse(&decode(&hex(
            "FA FB 1B 32 00 00 00 00 00 00 00 00 00 00 82 00 00 00 00 00 00 00 00 00 00 00 00 00 32 82",
        )))
        .unwrap();
        assert!(!sip.moving);
        assert!(!sip.motors_enabled());
        assert_eq!(sip.battery_v(), 13.0);
        assert!(sip.sonar.is_empty());
        assert!(sip.io.is_some());
        assert_eq!(sip.battery_x10_dv, None);
        // ROTVEL absent: the turn rate falls back to DiffConvFactor.
        let mut moving = sip.clone();
        moving.left_vel_raw = -100;
        moving.right_vel_raw = 100;
        let w = ConvFactors::with_dist(1.0).angular_rad_per_s(&moving);
        assert!((w - 0.34).abs() < 1e-12);
    }

    #[test]
    fn round_trip_keeps_every_field() {
        let sip = Sip::parse(&decode(&hex(WORKED))).unwrap();
        let again = Sip::parse(&decode(&sip.to_frame().unwrap())).unwrap();
        assert_eq!(sip, again);
        // Byte-exact except YPOS, which the encoder masks to 15 bits like ARCOS.
        let mut expected = hex(WORKED);
        expected[7] = 0x7F;
        let frame = sip.to_frame().unwrap();
        assert_eq!(&frame[..frame.len() - 2], &expected[..expected.len() - 2]);
        assert_eq!(sip.temperature_c, Some(-127));
    }

    #[test]
    fn truncated_and_foreign_packets_are_typed_errors() {
        let err = Sip::parse(&Packet {
            id: 0x32,
            payload: vec![0; 10],
        })
        .unwrap_err();
        assert!(
            matches!(
                err,
                SipError::Truncated {
                    field: "BATTERY",
                    ..
                }
            ),
            "{err}"
        );
        // Sonar count promises more readings than present.
        let mut p = vec![0u8; 19];
        p[18] = 3;
        p.extend_from_slice(&[0, 1, 0]);
        let err = Sip::parse(&Packet {
            id: 0x33,
            payload: p,
        })
        .unwrap_err();
        assert!(
            matches!(
                err,
                SipError::Truncated {
                    field: "sonar NUMBER",
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(
            Sip::parse(&Packet {
                id: 0x20,
                payload: vec![]
            }),
            Err(SipError::NotASip { id: 0x20 })
        );
    }

    #[test]
    fn stall_and_bumper_bits() {
        let mut sip = Sip::parse(&decode(&hex(WORKED))).unwrap();
        sip.stall_bumpers = 0x0001 | (0b101 << 1) | 0x0100 | (0b11 << 9);
        assert!(sip.left_stalled() && sip.right_stalled());
        assert_eq!(sip.rear_bumpers(), 0b101);
        assert_eq!(sip.front_bumpers(), 0b11);
        sip.flags = 0x20;
        assert!(sip.estop() && !sip.motors_enabled());
    }

    #[test]
    fn subclass_selects_dist_conv() {
        assert_eq!(
            ConvFactors::for_subclass("p3at").unwrap().dist_mm_per_unit,
            0.465
        );
        assert_eq!(
            ConvFactors::for_subclass("P3AT-SH")
                .unwrap()
                .dist_mm_per_unit,
            1.0
        );
        assert!(ConvFactors::for_subclass("p3dx-sh-lms").is_none());
        let conv = ConvFactors::for_subclass("p3at").unwrap();
        assert!((conv.angle_rad_per_unit - 0.001534).abs() < 1e-6);
    }

    fn sip_at(x: u16, y: u16, th: i16) -> Sip {
        let mut sip = Sip::parse(&decode(&hex(WORKED))).unwrap();
        sip.x_raw = x & 0x7FFF;
        sip.y_raw = y & 0x7FFF;
        sip.th_raw = th;
        sip
    }

    #[test]
    fn odometry_unwraps_15_bit_positions() {
        let conv = ConvFactors::for_subclass("p3at").unwrap();
        let mut t = OdometryTracker::new();
        // Drive +x through the 15-bit wrap in 1000-unit steps, and -y below zero.
        let mut x: u32 = 10_000;
        let mut y: i32 = 500;
        t.update(&sip_at(x as u16, y as u16, 0), &conv);
        for _ in 0..10 {
            x += 3000;
            y -= 300;
            let p = t.update(
                &sip_at((x % 32768) as u16, (y.rem_euclid(32768)) as u16, 0),
                &conv,
            );
            assert!((p.x_mm - f64::from(x) * 0.465).abs() < 1e-6);
            assert!((p.y_mm - f64::from(y) * 0.465).abs() < 1e-6);
        }
    }

    #[test]
    fn odometry_unwraps_heading_across_turns() {
        let conv = ConvFactors::with_dist(1.0);
        let mut t = OdometryTracker::new();
        let mut units: i64 = 2000;
        t.update(&sip_at(0, 0, units as i16), &conv);
        // Three full turns CCW in 300-unit steps; the robot reports th in [-2048, 2048).
        for _ in 0..41 {
            units += 300;
            let reported = ((units + 2048).rem_euclid(4096) - 2048) as i16;
            let p = t.update(&sip_at(0, 0, reported), &conv);
            assert!((p.theta_unwrapped_rad - units as f64 * 2.0 * PI / 4096.0).abs() < 1e-9);
            assert!(p.theta_rad > -PI && p.theta_rad <= PI);
        }
    }

    #[test]
    fn wrapped_heading_is_half_open_at_the_edges() {
        assert_eq!(wrap_heading_units(2048), 2048);
        assert_eq!(wrap_heading_units(-2048), 2048);
        assert_eq!(wrap_heading_units(2049), -2047);
        assert_eq!(wrap_heading_units(-2047), -2047);
        assert_eq!(wrap_heading_units(3 * 4096 + 5), 5);
        assert_eq!(wrap_heading_units(-3 * 4096 - 5), -5);
        let conv = ConvFactors::with_dist(1.0);
        let mut t = OdometryTracker::new();
        let p = t.update(&sip_at(0, 0, 2048), &conv);
        assert_eq!(p.theta_rad, PI);
        let p = t.update(&sip_at(0, 0, -2048), &conv);
        assert_eq!(p.theta_rad, PI);
        let p = t.update(&sip_at(0, 0, -2047), &conv);
        assert!(p.theta_rad > -PI && (p.theta_rad + PI - 2.0 * PI / 4096.0).abs() < 1e-12);
    }
}
