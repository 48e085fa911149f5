//! Identity and configuration packets: the SYNC2 reply and CONFIG (0x20).
//!
//! Both carry NUL-terminated strings and little-endian ints. Missing trailing
//! CONFIG fields read as zero, as in ARIA, so shorter firmware replies parse.

use super::packet::{encode_frame, EncodeError, Packet};

/// CONFIG packet type.
pub const CONFIG_PACKET: u8 = 0x20;

/// Why an identity or CONFIG packet was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InfoError {
    /// The SYNC2 reply lacks one of its three strings.
    #[error("SYNC2 reply has no NUL-terminated {field} string")]
    MissingString {
        /// Which string.
        field: &'static str,
    },
    /// Not a CONFIG packet.
    #[error("packet type 0x{id:02X} is not CONFIG (0x20)")]
    NotConfig {
        /// The type byte.
        id: u8,
    },
}

/// Name, class and subclass from the SYNC2 reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotIdentity {
    /// FLASH-stored robot name.
    pub name: String,
    /// Class, typically `Pioneer`.
    pub class: String,
    /// Subclass, e.g. `p3at` or `p3at-sh`.
    pub subclass: String,
}

struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn string(&mut self) -> Option<String> {
        let rest = self.buf.get(self.pos..)?;
        let end = rest.iter().position(|&b| b == 0)?;
        self.pos += end + 1;
        Some(String::from_utf8_lossy(&rest[..end]).into_owned())
    }
    fn u8(&mut self) -> u8 {
        let v = self.buf.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        v
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }
}

impl RobotIdentity {
    /// Parses the payload of the SYNC2 reply (packet id 2).
    pub fn parse(payload: &[u8]) -> Result<Self, InfoError> {
        let mut c = Cursor {
            buf: payload,
            pos: 0,
        };
        let name = c
            .string()
            .ok_or(InfoError::MissingString { field: "name" })?;
        let class = c
            .string()
            .ok_or(InfoError::MissingString { field: "class" })?;
        let subclass = c
            .string()
            .ok_or(InfoError::MissingString { field: "subclass" })?;
        Ok(Self {
            name,
            class,
            subclass,
        })
    }

    /// The SYNC2 reply frame carrying this identity.
    pub fn to_sync2_frame(&self) -> Result<Vec<u8>, EncodeError> {
        let mut p = Vec::new();
        for s in [&self.name, &self.class, &self.subclass] {
            p.extend_from_slice(s.as_bytes());
            p.push(0);
        }
        encode_frame(2, &p)
    }
}

/// The CONFIG fields this driver uses, in ARIA's order up to `ResetBaud`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RobotConfigPacket {
    /// Robot class.
    pub robot_type: String,
    /// Subclass.
    pub subtype: String,
    /// Serial number.
    pub serial: String,
    /// Absolute max rotational velocity, deg/s.
    pub rot_vel_top: u16,
    /// Absolute max translational velocity, mm/s.
    pub trans_vel_top: u16,
    /// Absolute max rotational acceleration, deg/s².
    pub rot_accel_top: u16,
    /// Absolute max translational acceleration, mm/s².
    pub trans_accel_top: u16,
    /// Robot name.
    pub name: String,
    /// SIP period, ms.
    pub sip_cycle_ms: u8,
    /// Host baud code (0 = 9600 … 4 = 115200).
    pub host_baud: u8,
    /// Watchdog, ms.
    pub watchdog_ms: u16,
    /// Working max rotational velocity, deg/s.
    pub rot_vel_max: u16,
    /// Working max translational velocity, mm/s.
    pub trans_vel_max: u16,
    /// Rotational acceleration, deg/s².
    pub rot_accel: u16,
    /// Rotational deceleration, deg/s².
    pub rot_decel: u16,
    /// Translational acceleration, mm/s².
    pub trans_accel: u16,
    /// Translational deceleration, mm/s².
    pub trans_decel: u16,
    /// 2 when the client may switch baud with HOSTBAUD.
    pub reset_baud: u8,
}

impl RobotConfigPacket {
    /// Parses a CONFIG packet; fields past the end read as zero.
    pub fn parse(packet: &Packet) -> Result<Self, InfoError> {
        if packet.id != CONFIG_PACKET {
            return Err(InfoError::NotConfig { id: packet.id });
        }
        let mut c = Cursor {
            buf: &packet.payload,
            pos: 0,
        };
        let mut cfg = Self {
            robot_type: c.string().unwrap_or_default(),
            subtype: c.string().unwrap_or_default(),
            serial: c.string().unwrap_or_default(),
            ..Self::default()
        };
        let _four_mot = c.u8();
        cfg.rot_vel_top = c.u16();
        cfg.trans_vel_top = c.u16();
        cfg.rot_accel_top = c.u16();
        cfg.trans_accel_top = c.u16();
        let _pwm_max = c.u16();
        cfg.name = c.string().unwrap_or_default();
        cfg.sip_cycle_ms = c.u8();
        cfg.host_baud = c.u8();
        let _aux1_baud = c.u8();
        let _has_gripper = c.u16();
        let _front_sonar = c.u16();
        let _rear_sonar = c.u8();
        let _low_battery = c.u16();
        let _rev_count = c.u16();
        cfg.watchdog_ms = c.u16();
        let _normal_mpacs = c.u8();
        let _stall_val = c.u16();
        let _stall_count = c.u16();
        let _joy_vel = c.u16();
        let _joy_rot_vel = c.u16();
        cfg.rot_vel_max = c.u16();
        cfg.trans_vel_max = c.u16();
        cfg.rot_accel = c.u16();
        cfg.rot_decel = c.u16();
        let _rot_kp_kv_ki = (c.u16(), c.u16(), c.u16());
        cfg.trans_accel = c.u16();
        cfg.trans_decel = c.u16();
        let _trans_kp_kv_ki = (c.u16(), c.u16(), c.u16());
        let _bumps_charger_sonarcycle = (c.u8(), c.u8(), c.u8(), c.u8());
        cfg.reset_baud = c.u8();
        Ok(cfg)
    }

    /// The CONFIG frame, with plausible P3-AT values for fields not modelled.
    pub fn to_frame(&self) -> Result<Vec<u8>, EncodeError> {
        let mut p = Vec::with_capacity(96);
        let s = |p: &mut Vec<u8>, v: &str| {
            p.extend_from_slice(v.as_bytes());
            p.push(0);
        };
        let w = |p: &mut Vec<u8>, v: u16| p.extend_from_slice(&v.to_le_bytes());
        s(&mut p, &self.robot_type);
        s(&mut p, &self.subtype);
        s(&mut p, &self.serial);
        p.push(1); // FourMot: an AT
        w(&mut p, self.rot_vel_top);
        w(&mut p, self.trans_vel_top);
        w(&mut p, self.rot_accel_top);
        w(&mut p, self.trans_accel_top);
        w(&mut p, 500); // PwmMax
        s(&mut p, &self.name);
        p.extend_from_slice(&[self.sip_cycle_ms, self.host_baud, 0]);
        w(&mut p, 0); // HasGripper
        w(&mut p, 1); // FrontSonar
        p.push(0); // RearSonar (one byte)
        w(&mut p, 110); // LowBattery, dV
        w(&mut p, 16570); // RevCount
        w(&mut p, self.watchdog_ms);
        p.push(0); // NormalMPacs
        w(&mut p, 200); // StallVal
        w(&mut p, 100); // StallCount
        w(&mut p, 300); // JoyVel
        w(&mut p, 50); // JoyRotVel
        w(&mut p, self.rot_vel_max);
        w(&mut p, self.trans_vel_max);
        w(&mut p, self.rot_accel);
        w(&mut p, self.rot_decel);
        for gain in [40, 20, 0] {
            w(&mut p, gain); // RotKP/KV/KI
        }
        w(&mut p, self.trans_accel);
        w(&mut p, self.trans_decel);
        for gain in [40, 20, 0] {
            w(&mut p, gain); // TransKP/KV/KI
        }
        p.extend_from_slice(&[0, 0, 0, 40, self.reset_baud]);
        encode_frame(CONFIG_PACKET, &p)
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
    fn sync2_reply_vectors() {
        let id = RobotIdentity {
            name: "Pioneer".into(),
            class: "Pioneer".into(),
            subclass: "p3at-sh".into(),
        };
        let frame = id.to_sync2_frame().unwrap();
        assert_eq!(
            frame,
            hex("FA FB 1B 02 50 69 6F 6E 65 65 72 00 50 69 6F 6E 65 65 72 00 70 33 61 74 2D 73 68 00 98 92")
        );
        let mobilesim = RobotIdentity {
            name: "MobileSim".into(),
            class: "Pioneer".into(),
            subclass: "p3at".into(),
        };
        let f = mobilesim.to_sync2_frame().unwrap();
        assert_eq!(&f[..4], &hex("FA FB 1A 02")[..]);
        assert_eq!(&f[f.len() - 2..], &hex("8F 42")[..]);
        let mut d = Decoder::new();
        d.push(&frame);
        assert_eq!(
            RobotIdentity::parse(&d.next_packet().unwrap().payload).unwrap(),
            id
        );
    }

    #[test]
    fn sync2_reply_without_strings_is_an_error() {
        assert_eq!(
            RobotIdentity::parse(b"Pioneer\0Pioneer\0p3at"),
            Err(InfoError::MissingString { field: "subclass" })
        );
    }

    #[test]
    fn real_config_dump_prefix_parses() {
        // First bytes of a real P3DX-SH CONFIG packet (AriaCoda issue 15).
        let mut payload = b"Pioneer\0p3dx-sh\0GJC_3156\0".to_vec();
        payload.extend_from_slice(&hex("00 68 01 E8 03 2C 01 D0 07 F4 01"));
        payload.extend_from_slice(b"FAPESP_3156\0");
        payload.extend_from_slice(&hex("64 00 00 00 00"));
        let cfg = RobotConfigPacket::parse(&Packet { id: 0x20, payload }).unwrap();
        assert_eq!(cfg.subtype, "p3dx-sh");
        assert_eq!((cfg.rot_vel_top, cfg.trans_vel_top), (360, 1000));
        assert_eq!((cfg.rot_accel_top, cfg.trans_accel_top), (300, 2000));
        assert_eq!(cfg.name, "FAPESP_3156");
        assert_eq!((cfg.sip_cycle_ms, cfg.host_baud), (100, 0));
        assert_eq!(cfg.watchdog_ms, 0); // past the end: zero, like ARIA
    }

    #[test]
    fn config_round_trip() {
        let cfg = RobotConfigPacket {
            robot_type: "Pioneer".into(),
            subtype: "p3at".into(),
            serial: "SIM".into(),
            rot_vel_top: 300,
            trans_vel_top: 1200,
            rot_accel_top: 300,
            trans_accel_top: 1000,
            name: "sim".into(),
            sip_cycle_ms: 100,
            host_baud: 0,
            watchdog_ms: 2000,
            rot_vel_max: 300,
            trans_vel_max: 1200,
            rot_accel: 100,
            rot_decel: 100,
            trans_accel: 300,
            trans_decel: 300,
            reset_baud: 2,
        };
        let frame = cfg.to_frame().unwrap();
        let mut d = Decoder::new();
        d.push(&frame);
        assert_eq!(
            RobotConfigPacket::parse(&d.next_packet().unwrap()).unwrap(),
            cfg
        );
        assert_eq!(
            RobotConfigPacket::parse(&Packet {
                id: 0x32,
                payload: vec![]
            }),
            Err(InfoError::NotConfig { id: 0x32 })
        );
    }
}
