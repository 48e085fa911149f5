//! Client-to-robot commands: numbers, argument encoding and parsing.
//!
//! Ints travel as `3B lo hi` (positive) or `1B lo hi` (negative, magnitude
//! sent); strings as `2B len bytes…`. The driver builds commands with
//! [`Command::to_frame`]; the simulator reads them back with
//! [`ClientCommand::parse`].

use super::packet::{encode_frame, EncodeError, Packet};

/// Argument type byte: positive integer.
pub const ARG_INT: u8 = 0x3B;
/// Argument type byte: negative integer (magnitude follows).
pub const ARG_NEG_INT: u8 = 0x1B;
/// Argument type byte: length-prefixed string.
pub const ARG_STR: u8 = 0x2B;

/// Command numbers used by this driver and simulator.
pub mod num {
    /// PULSE, also SYNC0.
    pub const PULSE: u8 = 0;
    /// OPEN, also SYNC1.
    pub const OPEN: u8 = 1;
    /// CLOSE, also SYNC2.
    pub const CLOSE: u8 = 2;
    /// ENABLE motors (1) or disable (0).
    pub const ENABLE: u8 = 4;
    /// Translational (de)acceleration, mm/s².
    pub const SETA: u8 = 5;
    /// Maximum translational velocity, mm/s.
    pub const SETV: u8 = 6;
    /// Reset odometry.
    pub const SETO: u8 = 7;
    /// Maximum rotational velocity, deg/s.
    pub const SETRV: u8 = 10;
    /// Translational velocity, mm/s.
    pub const VEL: u8 = 11;
    /// Request a CONFIG packet.
    pub const CONFIG: u8 = 18;
    /// Rotational velocity, deg/s, + counter-clockwise.
    pub const RVEL: u8 = 21;
    /// Rotational (de)acceleration, deg/s².
    pub const SETRA: u8 = 23;
    /// Sonar on (1) / off (0).
    pub const SONAR: u8 = 28;
    /// Stop, motors stay enabled.
    pub const STOP: u8 = 29;
    /// Independent wheel velocities.
    pub const VEL2: u8 = 32;
    /// Host serial baud code.
    pub const HOSTBAUD: u8 = 50;
    /// Emergency stop at maximum deceleration.
    pub const E_STOP: u8 = 55;
}

/// A command the driver sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// SYNC0 / PULSE (same bytes).
    Sync0,
    /// SYNC1 / OPEN without argument (same bytes).
    Sync1,
    /// SYNC2 / CLOSE without argument (same bytes).
    Sync2,
    /// Keep-alive.
    Pulse,
    /// OPEN with int 1, as ARIA sends it.
    Open,
    /// CLOSE with int 1, as ARIA sends it.
    Close,
    /// Motors on or off.
    Enable(bool),
    /// Translational velocity, mm/s.
    Vel(i16),
    /// Rotational velocity, deg/s, + counter-clockwise.
    Rvel(i16),
    /// Wheel velocities in Vel2Divisor units (left, right).
    Vel2 {
        /// Left wheel, units of Vel2Divisor mm/s.
        left: i8,
        /// Right wheel, units of Vel2Divisor mm/s.
        right: i8,
    },
    /// Translational acceleration (+) or deceleration (−), mm/s².
    SetA(i16),
    /// Rotational acceleration (+) or deceleration (−), deg/s².
    SetRa(i16),
    /// Maximum translational velocity, mm/s.
    SetV(i16),
    /// Maximum rotational velocity, deg/s.
    SetRv(i16),
    /// Reset odometry to 0,0,0.
    SetO,
    /// Stop, motors stay enabled.
    Stop,
    /// Emergency stop.
    EStop,
    /// Sonar on or off.
    Sonar(bool),
    /// Request one CONFIG packet.
    Config,
}

impl Command {
    /// The frame that carries this command.
    pub fn to_frame(self) -> Vec<u8> {
        let (cmd, arg) = self.parts();
        let mut payload = Vec::with_capacity(3);
        if let Some(v) = arg {
            push_int(&mut payload, v);
        }
        // At most 3 payload bytes: far below the frame limit.
        encode_frame(cmd, &payload).unwrap_or_default()
    }

    fn parts(self) -> (u8, Option<i16>) {
        use num::*;
        match self {
            Command::Sync0 | Command::Pulse => (PULSE, None),
            Command::Sync1 => (OPEN, None),
            Command::Sync2 => (CLOSE, None),
            Command::Open => (OPEN, Some(1)),
            Command::Close => (CLOSE, Some(1)),
            Command::Enable(on) => (ENABLE, Some(i16::from(on))),
            Command::Vel(v) => (VEL, Some(v)),
            Command::Rvel(v) => (RVEL, Some(v)),
            // ARIA's com2Bytes: (left << 8) + (right & 0xff) as a short.
            Command::Vel2 { left, right } => (
                VEL2,
                Some(i16::from_be_bytes([
                    left.to_ne_bytes()[0],
                    right.to_ne_bytes()[0],
                ])),
            ),
            Command::SetA(v) => (SETA, Some(v)),
            Command::SetRa(v) => (SETRA, Some(v)),
            Command::SetV(v) => (SETV, Some(v)),
            Command::SetRv(v) => (SETRV, Some(v)),
            Command::SetO => (SETO, None),
            Command::Stop => (STOP, None),
            Command::EStop => (E_STOP, None),
            Command::Sonar(on) => (SONAR, Some(i16::from(on))),
            Command::Config => (CONFIG, Some(1)),
        }
    }
}

/// Appends an int argument: `3B` + value, or `1B` + magnitude when negative.
fn push_int(out: &mut Vec<u8>, v: i16) {
    let (ty, mag) = if v >= 0 {
        (ARG_INT, v.unsigned_abs())
    } else {
        (ARG_NEG_INT, v.unsigned_abs())
    };
    out.push(ty);
    out.extend_from_slice(&mag.to_le_bytes());
}

/// Builds a command with a string argument (`2B len bytes`, no NUL).
pub fn string_command(cmd: u8, text: &[u8]) -> Result<Vec<u8>, EncodeError> {
    let len = u8::try_from(text.len()).map_err(|_| EncodeError::TooLong {
        len: text.len() + 8,
    })?;
    let mut payload = vec![ARG_STR, len];
    payload.extend_from_slice(text);
    encode_frame(cmd, &payload)
}

/// The argument a client command carried.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Argument {
    /// No argument bytes.
    None,
    /// An int argument, sign applied.
    Int(i16),
    /// A string argument.
    Str(Vec<u8>),
    /// Bytes that follow no known argument type.
    Malformed,
}

/// A command as the robot receives it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClientCommand {
    /// Command number.
    pub cmd: u8,
    /// Its argument.
    pub arg: Argument,
}

impl ClientCommand {
    /// Reads a client packet. Ints decode like MobileSim: the two bytes as a
    /// signed LE i16, negated when the type byte is `1B`.
    pub fn parse(packet: &Packet) -> Self {
        let p = &packet.payload;
        let arg = match p.first() {
            None => Argument::None,
            Some(&ARG_INT) | Some(&ARG_NEG_INT) if p.len() >= 3 => {
                let v = i16::from_le_bytes([p[1], p[2]]);
                Argument::Int(if p[0] == ARG_NEG_INT {
                    v.wrapping_neg()
                } else {
                    v
                })
            }
            Some(&ARG_STR) if p.len() >= 2 && p.len() >= 2 + p[1] as usize => {
                Argument::Str(p[2..2 + p[1] as usize].to_vec())
            }
            Some(_) => Argument::Malformed,
        };
        Self {
            cmd: packet.id,
            arg,
        }
    }

    /// The int argument, if it has one.
    pub fn int(&self) -> Option<i16> {
        match self.arg {
            Argument::Int(v) => Some(v),
            _ => None,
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

    #[test]
    fn fact_sheet_command_vectors() {
        let cases: &[(Command, &str)] = &[
            (Command::Sync0, "FA FB 03 00 00 00"),
            (Command::Pulse, "FA FB 03 00 00 00"),
            (Command::Sync1, "FA FB 03 01 00 01"),
            (Command::Sync2, "FA FB 03 02 00 02"),
            (Command::Open, "FA FB 06 01 3B 01 00 02 3B"),
            (Command::Close, "FA FB 06 02 3B 01 00 03 3B"),
            (Command::Enable(true), "FA FB 06 04 3B 01 00 05 3B"),
            (Command::Enable(false), "FA FB 06 04 3B 00 00 04 3B"),
            (Command::Vel(200), "FA FB 06 0B 3B C8 00 D3 3B"),
            (Command::Vel(-200), "FA FB 06 0B 1B C8 00 D3 1B"),
            (Command::Vel(0), "FA FB 06 0B 3B 00 00 0B 3B"),
            (Command::Rvel(30), "FA FB 06 15 3B 1E 00 33 3B"),
            (Command::Rvel(-30), "FA FB 06 15 1B 1E 00 33 1B"),
            (Command::Rvel(0), "FA FB 06 15 3B 00 00 15 3B"),
            (Command::SetV(1200), "FA FB 06 06 3B B0 04 B6 3F"),
            (Command::SetRv(300), "FA FB 06 0A 3B 2C 01 36 3C"),
            (Command::SetA(300), "FA FB 06 05 3B 2C 01 31 3C"),
            (Command::SetA(-300), "FA FB 06 05 1B 2C 01 31 1C"),
            (Command::SetRa(100), "FA FB 06 17 3B 64 00 7B 3B"),
            (
                Command::Vel2 { left: 10, right: 5 },
                "FA FB 06 20 3B 05 0A 25 45",
            ),
            (Command::Stop, "FA FB 03 1D 00 1D"),
            (Command::EStop, "FA FB 03 37 00 37"),
            (Command::SetO, "FA FB 03 07 00 07"),
            (Command::Sonar(true), "FA FB 06 1C 3B 01 00 1D 3B"),
            (Command::Sonar(false), "FA FB 06 1C 3B 00 00 1C 3B"),
            (Command::Config, "FA FB 06 12 3B 01 00 13 3B"),
        ];
        for (cmd, bytes) in cases {
            assert_eq!(cmd.to_frame(), hex(bytes), "{cmd:?}");
        }
    }

    #[test]
    fn other_fact_sheet_int_vectors() {
        let frame = |cmd: u8, v: i16| {
            let mut p = Vec::new();
            push_int(&mut p, v);
            encode_frame(cmd, &p).unwrap()
        };
        assert_eq!(frame(12, 90), hex("FA FB 06 0C 3B 5A 00 66 3B")); // HEAD 90
        assert_eq!(frame(13, -45), hex("FA FB 06 0D 1B 2D 00 3A 1B")); // DHEAD -45
        assert_eq!(frame(19, 2), hex("FA FB 06 13 3B 02 00 15 3B")); // ENCODER 2
        assert_eq!(frame(19, 0), hex("FA FB 06 13 3B 00 00 13 3B"));
        assert_eq!(frame(40, 2), hex("FA FB 06 28 3B 02 00 2A 3B")); // IOREQUEST 2
        assert_eq!(frame(num::HOSTBAUD, 2), hex("FA FB 06 32 3B 02 00 34 3B"));
        assert_eq!(frame(num::HOSTBAUD, 3), hex("FA FB 06 32 3B 03 00 35 3B"));
        assert_eq!(frame(44, 0), hex("FA FB 06 2C 3B 00 00 2C 3B")); // BUMPSTALL 0
        assert_eq!(
            string_command(42, b"TEST").unwrap(),
            hex("FA FB 09 2A 2B 04 54 45 53 54 73 86")
        );
    }

    fn parse(frame: &[u8]) -> ClientCommand {
        let mut d = Decoder::new();
        d.push(frame);
        ClientCommand::parse(&d.next_packet().unwrap())
    }

    #[test]
    fn parse_round_trips_ints_and_vel2() {
        for v in [0i16, 1, -1, 200, -200, i16::MAX, -i16::MAX] {
            assert_eq!(parse(&Command::Vel(v).to_frame()).int(), Some(v));
        }
        // ARIA sends a negative left byte as 1B + magnitude; splitting the
        // negated short recovers both wheels.
        let c = parse(&Command::Vel2 { left: -5, right: 5 }.to_frame());
        let [left, right] = c.int().unwrap().to_be_bytes();
        assert_eq!((left as i8, right as i8), (-5, 5));
        assert_eq!(parse(&Command::Stop.to_frame()).arg, Argument::None);
        assert_eq!(
            parse(&string_command(42, b"TEST").unwrap()).arg,
            Argument::Str(b"TEST".to_vec())
        );
        assert_eq!(
            parse(&encode_frame(11, &[0x3B, 1]).unwrap()).arg,
            Argument::Malformed
        );
    }
}
