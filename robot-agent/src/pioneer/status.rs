//! What the driver knows about the robot, decoded from SIPs into units.

use crate::clock::ControlTime;

use sf_shared::wire::{ControllerState, Pose2D, RobotStatus, Twist2D};

use sf_arcos::{DecodeStats, OdomPose, RobotConfigPacket, RobotIdentity};

/// The driver's view of the robot, updated with every SIP.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PioneerStatus {
    /// A session is open (handshake done, SIPs flowing).
    pub link_up: bool,
    /// Name, class and subclass from the last SYNC2 reply.
    pub identity: Option<RobotIdentity>,
    /// The last CONFIG packet, if the robot sent one.
    pub robot_config: Option<RobotConfigPacket>,
    /// Baud rate of the open session.
    pub baud: Option<u32>,
    /// Odometry pose, continuous across reconnects (each new session's
    /// odometry restarts at zero and is composed onto the last pose).
    pub pose: OdomPose,
    /// Measured forward speed, mm/s.
    pub vel_mm_per_s: f64,
    /// Measured turn rate, deg/s, counter-clockwise.
    pub rvel_deg_per_s: f64,
    /// Left wheels, mm/s.
    pub left_wheel_mm_per_s: f64,
    /// Right wheels, mm/s.
    pub right_wheel_mm_per_s: f64,
    /// Battery, volts.
    pub battery_v: f64,
    /// Left wheels stalled.
    pub stall_left: bool,
    /// Right wheels stalled.
    pub stall_right: bool,
    /// Front bumper segments pressed, one bit each.
    pub front_bumpers: u8,
    /// Rear bumper segments pressed, one bit each.
    pub rear_bumpers: u8,
    /// Motors powered, as the robot reports it (FLAGS bit 0).
    pub motors_enabled: bool,
    /// Red e-stop button engaged (FLAGS bit 5).
    pub estop: bool,
    /// Latest range per sonar disc, mm (index = disc number).
    pub sonar_mm: Vec<Option<f64>>,
    /// VEL last sent, mm/s.
    pub commanded_vel_mm_per_s: i16,
    /// RVEL last sent, deg/s.
    pub commanded_rvel_deg_per_s: i16,
    /// The caller wants the motors on.
    pub motors_requested: bool,
    /// Brakes to rest before the motors went off (e-stop, stop, shutdown).
    pub brakes: u64,
    /// Times the hardware e-stop was seen pressed; each cancels the motors
    /// request, so only a new [`super::Pioneer::enable_motors`] powers them again.
    pub hardware_estops: u64,
    /// SIPs decoded since the driver was created.
    pub sips: u64,
    /// When the last SIP arrived, in the driver's control time.
    pub last_sip_at: Option<ControlTime>,
    /// Sessions opened (1 after the first connect; more after reconnects).
    pub sessions: u64,
    /// Times a robot left open by an earlier client was closed and re-synced.
    pub left_open_recoveries: u64,
    /// Times an open link was lost (I/O error or silence).
    pub link_losses: u64,
    /// Times VEL 0 / RVEL 0 went out first after a silence long enough for
    /// the robot's watchdog to have tripped.
    pub watchdog_guards: u64,
    /// Framing counters over all sessions.
    pub decode: DecodeStats,
    /// SIP-typed packets that failed to parse.
    pub bad_sips: u64,
    /// The last error (connect failure, lost link), cleared on reconnect.
    pub last_error: Option<String>,
}

impl PioneerStatus {
    /// The wire message, for publishing.
    pub fn to_robot_status(
        &self,
        robot_id: &str,
        stamp_ns: u64,
        controller: ControllerState,
    ) -> RobotStatus {
        RobotStatus {
            robot_id: robot_id.to_string(),
            run_id: sf_shared::wire::process_run_id(),
            stamp_ns,
            pose: Pose2D {
                x_m: self.pose.x_mm / 1000.0,
                y_m: self.pose.y_mm / 1000.0,
                theta_rad: self.pose.theta_rad,
            },
            velocity: Twist2D {
                linear_m_per_s: self.vel_mm_per_s / 1000.0,
                angular_rad_per_s: self.rvel_deg_per_s.to_radians(),
            },
            commanded: Twist2D {
                linear_m_per_s: f64::from(self.commanded_vel_mm_per_s) / 1000.0,
                angular_rad_per_s: f64::from(self.commanded_rvel_deg_per_s).to_radians(),
            },
            battery_v: self.battery_v,
            stall_left: self.stall_left,
            stall_right: self.stall_right,
            bumpers: u16::from(self.front_bumpers) | (u16::from(self.rear_bumpers) << 8),
            motors_enabled: self.motors_enabled,
            hardware_estop: self.estop,
            link_up: self.link_up,
            controller,
            // The controller's business; the agent fills it in.
            stop_reason: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_status_converts_units_and_packs_bumpers() {
        let s = PioneerStatus {
            link_up: true,
            pose: OdomPose {
                x_mm: 1500.0,
                y_mm: -250.0,
                theta_rad: 0.5,
                theta_unwrapped_rad: 0.5,
            },
            vel_mm_per_s: 200.0,
            rvel_deg_per_s: 90.0,
            commanded_vel_mm_per_s: 250,
            front_bumpers: 0b11,
            rear_bumpers: 0b100,
            battery_v: 12.9,
            ..PioneerStatus::default()
        };
        let w = s.to_robot_status("r1", 7, ControllerState::Idle);
        assert_eq!((w.pose.x_m, w.pose.y_m), (1.5, -0.25));
        assert_eq!(w.velocity.linear_m_per_s, 0.2);
        assert!((w.velocity.angular_rad_per_s - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(w.commanded.linear_m_per_s, 0.25);
        assert_eq!(w.bumpers, 0x0403);
        assert!(w.link_up && !w.motors_enabled);
    }
}
