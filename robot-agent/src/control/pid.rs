//! One PID loop: output limits, integrator clamping and conditional
//! integration (anti-windup), derivative of the error low-pass filtered.
//!
//! The estimates that drive the loops arrive at 5-15 Hz while the loop runs
//! faster, so a raw derivative would kick at every new estimate; the filter
//! time constant smooths that out.

use super::config::PidGains;

/// State of one PID loop.
#[derive(Debug, Clone)]
pub struct Pid {
    gains: PidGains,
    integral: f64,
    previous_error: Option<f64>,
    derivative: f64,
}

impl Pid {
    /// A loop at rest.
    pub fn new(gains: PidGains) -> Self {
        Self {
            gains,
            integral: 0.0,
            previous_error: None,
            derivative: 0.0,
        }
    }

    /// The gains in use.
    pub fn gains(&self) -> &PidGains {
        &self.gains
    }

    /// The integrator's current value (error x seconds).
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Forgets all history (integrator, derivative).
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.previous_error = None;
        self.derivative = 0.0;
    }

    /// One update: `error` now, `dt_s` since the previous update, output
    /// clamped to `[output_min, output_max]`. The integrator only grows when
    /// that does not push an already saturated output further (conditional
    /// integration) and is clamped to `gains.integral_limit`.
    pub fn update(&mut self, error: f64, dt_s: f64, output_min: f64, output_max: f64) -> f64 {
        if !error.is_finite() {
            return 0.0_f64.clamp(output_min, output_max);
        }
        let dt_s = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        if dt_s > 0.0 {
            if let Some(previous) = self.previous_error {
                let raw = (error - previous) / dt_s;
                let tau = self.gains.derivative_filter_s.max(0.0);
                let alpha = dt_s / (tau + dt_s);
                self.derivative += alpha * (raw - self.derivative);
            }
        }
        self.previous_error = Some(error);

        let g = &self.gains;
        let proportional = g.kp * error;
        let derivative = g.kd * self.derivative;
        let candidate_integral =
            (self.integral + error * dt_s).clamp(-g.integral_limit, g.integral_limit);
        let unsaturated = proportional + g.ki * candidate_integral + derivative;
        let saturated_high = unsaturated > output_max && error > 0.0;
        let saturated_low = unsaturated < output_min && error < 0.0;
        if !(saturated_high || saturated_low) {
            self.integral = candidate_integral;
        }
        let output = proportional + g.ki * self.integral + derivative;
        output.clamp(output_min, output_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gains(kp: f64, ki: f64, kd: f64) -> PidGains {
        PidGains {
            kp,
            ki,
            kd,
            integral_limit: 10.0,
            derivative_filter_s: 0.0,
        }
    }

    #[test]
    fn proportional_only_is_kp_times_error() {
        let mut pid = Pid::new(gains(2.0, 0.0, 0.0));
        assert!((pid.update(0.5, 0.1, -10.0, 10.0) - 1.0).abs() < 1e-12);
        assert!((pid.update(-0.25, 0.1, -10.0, 10.0) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn output_is_clamped_to_limits() {
        let mut pid = Pid::new(gains(100.0, 0.0, 0.0));
        assert_eq!(pid.update(1.0, 0.1, -0.5, 0.7), 0.7);
        assert_eq!(pid.update(-1.0, 0.1, -0.5, 0.7), -0.5);
    }

    #[test]
    fn integrator_accumulates_error_times_time() {
        let mut pid = Pid::new(gains(0.0, 1.0, 0.0));
        for _ in 0..10 {
            pid.update(0.5, 0.1, -10.0, 10.0);
        }
        assert!((pid.integral() - 0.5).abs() < 1e-9);
    }

    #[test]
    fn integrator_does_not_wind_up_while_saturated() {
        let mut pid = Pid::new(gains(1.0, 1.0, 0.0));
        // Saturated for a long time at a large error.
        for _ in 0..1000 {
            assert_eq!(pid.update(5.0, 0.05, -1.0, 1.0), 1.0);
        }
        // The integral stayed small, so the output leaves saturation as soon
        // as the error reverses instead of after a long unwinding.
        assert!(
            pid.integral() < 1.0,
            "integral wound up to {}",
            pid.integral()
        );
        let out = pid.update(-0.5, 0.05, -1.0, 1.0);
        assert!(
            out < 0.5,
            "output {out} still dominated by a wound-up integral"
        );
    }

    #[test]
    fn integral_is_clamped_to_its_limit() {
        let mut pid = Pid::new(PidGains {
            integral_limit: 0.2,
            ..gains(0.0, 1.0, 0.0)
        });
        for _ in 0..100 {
            pid.update(1.0, 0.1, -10.0, 10.0);
        }
        assert!((pid.integral() - 0.2).abs() < 1e-12);
    }

    #[test]
    fn derivative_reacts_to_error_change_and_is_filtered() {
        let mut raw = Pid::new(gains(0.0, 0.0, 1.0));
        raw.update(0.0, 0.1, -10.0, 10.0);
        let unfiltered = raw.update(1.0, 0.1, -10.0, 10.0);
        assert!((unfiltered - 10.0).abs() < 1e-9);
        let mut filtered = Pid::new(PidGains {
            derivative_filter_s: 0.4,
            ..gains(0.0, 0.0, 1.0)
        });
        filtered.update(0.0, 0.1, -10.0, 10.0);
        let smooth = filtered.update(1.0, 0.1, -10.0, 10.0);
        assert!(smooth > 0.0 && smooth < unfiltered / 2.0, "{smooth}");
    }

    #[test]
    fn non_finite_error_gives_zero_and_keeps_state() {
        let mut pid = Pid::new(gains(1.0, 1.0, 0.0));
        pid.update(1.0, 0.1, -10.0, 10.0);
        let before = pid.integral();
        assert_eq!(pid.update(f64::NAN, 0.1, -10.0, 10.0), 0.0);
        assert_eq!(pid.integral(), before);
    }

    #[test]
    fn reset_forgets_the_integral() {
        let mut pid = Pid::new(gains(0.0, 1.0, 0.0));
        pid.update(1.0, 1.0, -10.0, 10.0);
        pid.reset();
        assert_eq!(pid.integral(), 0.0);
    }
}
