//! The mobile base behind a small trait: command a velocity, read the latest
//! odometry and safety flags. [`PioneerHandle`] (the ARCOS driver thread) is
//! the real implementation.

use sf_shared::wire::{ControllerState, Pose2D, RobotStatus, Twist2D};

use crate::control::BaseFeedback;
use crate::pioneer::{PioneerHandle, PioneerStatus};

/// What the base reports at one moment.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseReport {
    /// The serial link is up (a session is open).
    pub link_up: bool,
    /// The newest feedback, if the link is up and a status has arrived.
    pub feedback: Option<BaseFeedback>,
    /// Identifies the feedback sample (increases with each new one).
    pub sample_count: u64,
    /// The last connection error, for the log.
    pub last_error: Option<String>,
    /// The driver itself is gone (its thread died): nothing will ever
    /// reconnect, the agent must end.
    pub dead: Option<String>,
}

/// A mobile base.
pub trait MobileBase: Send {
    /// Commands a body velocity; the base clamps it to its own limits too.
    /// Must be renewed every control tick (the driver lets a stale request decay).
    fn set_velocity(&mut self, command: Twist2D);
    /// Powers the motors on or off.
    fn enable_motors(&mut self, on: bool);
    /// The latest odometry and flags, stamped in the control time of the
    /// clock the base runs on (the agent's).
    fn report(&mut self) -> BaseReport;
    /// The wire status message stamped `stamp_ns`, for publishing.
    fn robot_status(
        &mut self,
        robot_id: &str,
        controller: ControllerState,
        stamp_ns: u64,
    ) -> RobotStatus;
}

/// Converts a driver status into controller feedback, stamped in the
/// driver's control time (the driver runs on the agent's clock).
pub fn feedback_of(status: &PioneerStatus) -> Option<BaseFeedback> {
    if !status.link_up {
        return None;
    }
    let stamp_ns = status.last_sip_at.map(|at| at.as_ns())?;
    Some(BaseFeedback {
        stamp_ns,
        pose: Pose2D {
            x_m: status.pose.x_mm / 1000.0,
            y_m: status.pose.y_mm / 1000.0,
            // The unwrapped heading keeps interpolation across +-pi simple.
            theta_rad: status.pose.theta_unwrapped_rad,
        },
        velocity: Twist2D {
            linear_m_per_s: status.vel_mm_per_s / 1000.0,
            angular_rad_per_s: status.rvel_deg_per_s.to_radians(),
        },
        stall_left: status.stall_left,
        stall_right: status.stall_right,
        bumpers: u16::from(status.front_bumpers) | (u16::from(status.rear_bumpers) << 8),
        motors_enabled: status.motors_enabled,
        hardware_estop: status.estop,
        battery_v: status.battery_v,
    })
}

impl MobileBase for PioneerHandle {
    fn set_velocity(&mut self, command: Twist2D) {
        let v = if command.linear_m_per_s.is_finite() {
            command.linear_m_per_s * 1000.0
        } else {
            0.0
        };
        let w = if command.angular_rad_per_s.is_finite() {
            command.angular_rad_per_s.to_degrees()
        } else {
            0.0
        };
        self.set_motion(v, w);
    }

    fn enable_motors(&mut self, on: bool) {
        PioneerHandle::enable_motors(self, on);
    }

    fn report(&mut self) -> BaseReport {
        let dead = self.driver_death();
        let status = self.status();
        BaseReport {
            link_up: status.link_up,
            feedback: feedback_of(&status),
            sample_count: status.sips,
            last_error: status.last_error.clone(),
            dead,
        }
    }

    fn robot_status(
        &mut self,
        robot_id: &str,
        controller: ControllerState,
        stamp_ns: u64,
    ) -> RobotStatus {
        self.status()
            .to_robot_status(robot_id, stamp_ns, controller)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ControlTime;
    use sf_arcos::OdomPose;

    #[test]
    fn feedback_converts_units_and_needs_a_link() {
        let mut status = PioneerStatus {
            link_up: true,
            last_sip_at: Some(ControlTime::from_ns(7_000_000_123)),
            pose: OdomPose {
                x_mm: 1500.0,
                y_mm: -200.0,
                theta_rad: 0.1,
                theta_unwrapped_rad: 0.1 + std::f64::consts::TAU,
            },
            vel_mm_per_s: 300.0,
            rvel_deg_per_s: 90.0,
            front_bumpers: 1,
            ..PioneerStatus::default()
        };
        let fb = feedback_of(&status).expect("link up");
        assert_eq!(fb.pose.x_m, 1.5);
        assert!((fb.pose.theta_rad - (0.1 + std::f64::consts::TAU)).abs() < 1e-12);
        assert_eq!(fb.velocity.linear_m_per_s, 0.3);
        assert_eq!(fb.bumpers, 1);
        assert_eq!(fb.stamp_ns, 7_000_000_123);
        status.link_up = false;
        assert!(feedback_of(&status).is_none());
    }
}
