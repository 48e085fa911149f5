//! Acceleration limiting of a commanded velocity.

/// Moves `current` towards `target` by at most `accel * dt_s` while the
/// speed grows and `decel * dt_s` while it shrinks. A reversal first
/// decelerates to zero (and stops there for this step).
pub fn slew(current: f64, target: f64, accel: f64, decel: f64, dt_s: f64) -> f64 {
    let target = if target.is_finite() { target } else { 0.0 };
    let dt_s = if dt_s.is_finite() { dt_s.max(0.0) } else { 0.0 };
    let reversing = current != 0.0 && target != 0.0 && target.signum() != current.signum();
    let goal = if reversing { 0.0 } else { target };
    let limit = if goal.abs() > current.abs() {
        accel * dt_s
    } else {
        decel * dt_s
    };
    current + (goal - current).clamp(-limit, limit)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn acceleration_is_bounded() {
        assert!((slew(0.0, 1.0, 0.5, 2.0, 0.1) - 0.05).abs() < 1e-12);
        assert!((slew(0.0, -1.0, 0.5, 2.0, 0.1) + 0.05).abs() < 1e-12);
    }

    #[test]
    fn deceleration_uses_its_own_bound() {
        assert!((slew(1.0, 0.0, 0.5, 2.0, 0.1) - 0.8).abs() < 1e-12);
        assert!((slew(-1.0, 0.0, 0.5, 2.0, 0.1) + 0.8).abs() < 1e-12);
    }

    #[test]
    fn reaches_the_target_without_overshoot() {
        assert_eq!(slew(0.98, 1.0, 0.5, 2.0, 0.1), 1.0);
        assert_eq!(slew(0.05, 0.0, 0.5, 2.0, 0.1), 0.0);
    }

    #[test]
    fn reversal_stops_at_zero_first() {
        assert_eq!(slew(0.1, -1.0, 0.5, 2.0, 0.1), 0.0);
        assert!((slew(0.5, -1.0, 0.5, 2.0, 0.1) - 0.3).abs() < 1e-12);
        assert!((slew(0.0, -1.0, 0.5, 2.0, 0.1) + 0.05).abs() < 1e-12);
    }

    #[test]
    fn non_finite_target_decelerates_to_zero() {
        assert!((slew(1.0, f64::NAN, 0.5, 2.0, 0.1) - 0.8).abs() < 1e-12);
    }
}
