//! The person's motion in the odometry frame: a constant-velocity Kalman
//! filter over the positions the perception server measures.
//!
//! Each measured estimate (range and bearing at its capture time) becomes a
//! point in the odometry frame through the robot's pose at that capture
//! time, so the robot's own motion is already taken out: what is left is
//! the person's. The filter runs one independent position/velocity pair per
//! axis (the cross-covariance of a range/bearing fix is small next to the
//! walking noise), with white-acceleration process noise. The pursuit law
//! reads the velocity and its standard deviation; a fix that falls far
//! behind the prediction along the direction of travel (the person brakes)
//! opens the velocity's variance at once, so a stop shows in one or two
//! fixes instead of the filter's settling time.
//!
//! Pure: every input carries its own time.

/// Tuning of [`TargetMotion`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionTuning {
    /// Spectral density of the person's acceleration, (m/s^2)^2 * s: how fast
    /// a walker may change speed.
    pub accel_noise_m2_per_s3: f64,
    /// Floor of a fix's standard deviation per axis, metres (the server's
    /// sigmas can be optimistic).
    pub min_sigma_m: f64,
    /// Normalised innovation (squared, per axis) above which the fix counts
    /// as a manoeuvre: the velocity variance is reopened.
    pub manoeuvre_nis: f64,
    /// Velocity variance added at a manoeuvre, (m/s)^2.
    pub manoeuvre_velocity_var: f64,
    /// A gap between fixes longer than this restarts the filter, seconds.
    pub max_gap_s: f64,
    /// Fastest plausible walking speed, m/s; faster velocity is clamped.
    pub max_speed_m_per_s: f64,
}

impl Default for MotionTuning {
    fn default() -> Self {
        Self {
            accel_noise_m2_per_s3: 0.1,
            min_sigma_m: 0.03,
            manoeuvre_nis: 2.5,
            manoeuvre_velocity_var: 0.16,
            max_gap_s: 1.5,
            max_speed_m_per_s: 2.5,
        }
    }
}

/// One axis: position and velocity with their 2x2 covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    p: f64,
    v: f64,
    /// Covariance [[pp, pv], [pv, vv]].
    pp: f64,
    pv: f64,
    vv: f64,
}

/// Velocity variance of a fresh track, (m/s)^2: nothing is known yet.
const INITIAL_VELOCITY_VAR: f64 = 1.0;

impl Axis {
    fn new(p: f64, var: f64) -> Self {
        Self {
            p,
            v: 0.0,
            pp: var,
            pv: 0.0,
            vv: INITIAL_VELOCITY_VAR,
        }
    }

    /// The state `dt_s` later (constant velocity, white acceleration `q`).
    fn predicted(&self, dt_s: f64, q: f64) -> Self {
        let dt = dt_s.max(0.0);
        let (dt2, dt3) = (dt * dt, dt * dt * dt);
        Self {
            p: self.p + self.v * dt,
            v: self.v,
            pp: self.pp + 2.0 * dt * self.pv + dt2 * self.vv + q * dt3 / 3.0,
            pv: self.pv + dt * self.vv + q * dt2 / 2.0,
            vv: self.vv + q * dt,
        }
    }

    /// Normalised innovation squared of a fix `z` with variance `r`.
    fn nis(&self, z: f64, r: f64) -> f64 {
        let s = self.pp + r;
        let y = z - self.p;
        if s > 0.0 {
            y * y / s
        } else {
            0.0
        }
    }

    fn update(&mut self, z: f64, r: f64) {
        let s = self.pp + r;
        if s.is_nan() || s <= 0.0 {
            return;
        }
        let y = z - self.p;
        let (kp, kv) = (self.pp / s, self.pv / s);
        self.p += kp * y;
        self.v += kv * y;
        let (pp, pv, vv) = (self.pp, self.pv, self.vv);
        self.pp = (1.0 - kp) * pp;
        self.pv = (1.0 - kp) * pv;
        self.vv = vv - kv * pv;
        // Keep the covariance positive after rounding.
        self.pp = self.pp.max(1e-9);
        self.vv = self.vv.max(1e-9);
    }
}

/// The filtered motion at some time, in the odometry frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionState {
    /// Position, metres.
    pub x_m: f64,
    /// Position, metres.
    pub y_m: f64,
    /// Velocity, m/s.
    pub vx_m_per_s: f64,
    /// Velocity, m/s.
    pub vy_m_per_s: f64,
    /// Standard deviation of the velocity (the larger axis), m/s.
    pub sigma_v_m_per_s: f64,
    /// Seconds since the last fix.
    pub age_s: f64,
    /// Fixes folded in since the filter (re)started.
    pub fixes: u32,
    /// The last fix was a manoeuvre (the person changed speed sharply).
    pub manoeuvre: bool,
}

/// The constant-velocity filter of the person's motion.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetMotion {
    tuning: MotionTuning,
    state: Option<(u64, Axis, Axis)>,
    fixes: u32,
    manoeuvre: bool,
}

impl TargetMotion {
    /// An empty filter.
    pub fn new(tuning: MotionTuning) -> Self {
        Self {
            tuning,
            state: None,
            fixes: 0,
            manoeuvre: false,
        }
    }

    /// Forgets the track (target lost, odometry restarted).
    pub fn reset(&mut self) {
        self.state = None;
        self.fixes = 0;
        self.manoeuvre = false;
    }

    /// Folds in a fix at `capture_ns`: position in the odometry frame and
    /// the fix's standard deviation along and across the line of sight,
    /// whose direction (from the robot to the person, odometry frame) is
    /// `los_rad`. Fixes older than the newest are ignored; non-finite ones
    /// too.
    pub fn update(
        &mut self,
        capture_ns: u64,
        x_m: f64,
        y_m: f64,
        sigma_along_m: f64,
        sigma_across_m: f64,
        los_rad: f64,
    ) {
        if !(x_m.is_finite() && y_m.is_finite() && los_rad.is_finite()) {
            return;
        }
        let floor = self.tuning.min_sigma_m;
        let clean = |s: f64| {
            if s.is_finite() {
                s.abs().max(floor)
            } else {
                1.0
            }
        };
        let (sa, sc) = (clean(sigma_along_m), clean(sigma_across_m));
        let (sin, cos) = los_rad.sin_cos();
        // Per-axis variance of the rotated fix covariance (diagonal kept).
        let rx = (sa * cos).powi(2) + (sc * sin).powi(2);
        let ry = (sa * sin).powi(2) + (sc * cos).powi(2);
        let q = self.tuning.accel_noise_m2_per_s3;
        let restart = match self.state {
            None => true,
            Some((t, _, _)) => {
                capture_ns <= t || (capture_ns - t) as f64 / 1e9 > self.tuning.max_gap_s
            }
        };
        if let Some((t, _, _)) = self.state {
            if capture_ns <= t {
                return;
            }
        }
        if restart {
            self.state = Some((capture_ns, Axis::new(x_m, rx), Axis::new(y_m, ry)));
            self.fixes = 1;
            self.manoeuvre = false;
            return;
        }
        let Some((t, ax, ay)) = self.state else {
            return;
        };
        let dt_s = (capture_ns - t) as f64 / 1e9;
        let (mut ax, mut ay) = (ax.predicted(dt_s, q), ay.predicted(dt_s, q));
        // A manoeuvre (a stop, a start, a sharp turn) shows as a fix far from
        // the prediction: reopen the velocity so the filter follows it now.
        let manoeuvre =
            self.fixes >= 3 && ax.nis(x_m, rx) + ay.nis(y_m, ry) > 2.0 * self.tuning.manoeuvre_nis;
        if manoeuvre {
            for a in [&mut ax, &mut ay] {
                a.vv += self.tuning.manoeuvre_velocity_var;
            }
        }
        ax.update(x_m, rx);
        ay.update(y_m, ry);
        let speed = ax.v.hypot(ay.v);
        let max = self.tuning.max_speed_m_per_s;
        if speed > max {
            ax.v *= max / speed;
            ay.v *= max / speed;
        }
        self.state = Some((capture_ns, ax, ay));
        self.fixes = self.fixes.saturating_add(1);
        self.manoeuvre = manoeuvre;
    }

    /// The motion predicted to `at_ns` (no later than the last fix: the
    /// state at the fix), if there is a track.
    pub fn state_at(&self, at_ns: u64) -> Option<MotionState> {
        let (t, ax, ay) = self.state?;
        let dt_s = at_ns.saturating_sub(t) as f64 / 1e9;
        let q = self.tuning.accel_noise_m2_per_s3;
        let (px, py) = (ax.predicted(dt_s, q), ay.predicted(dt_s, q));
        Some(MotionState {
            x_m: px.p,
            y_m: py.p,
            vx_m_per_s: px.v,
            vy_m_per_s: py.v,
            sigma_v_m_per_s: px.vv.max(py.vv).sqrt(),
            age_s: dt_s,
            fixes: self.fixes,
            manoeuvre: self.manoeuvre,
        })
    }

    /// Capture time of the last fix.
    pub fn last_fix_ns(&self) -> Option<u64> {
        self.state.map(|(t, _, _)| t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;
    const T0: u64 = 1_700_000_000 * S;

    /// Deterministic noise in [-1, 1].
    fn noise(i: u64) -> f64 {
        let x = (i.wrapping_mul(2_654_435_761) % 10_007) as f64 / 10_007.0;
        2.0 * x - 1.0
    }

    fn walk(
        m: &mut TargetMotion,
        from_s: f64,
        to_s: f64,
        period_s: f64,
        pos: impl Fn(f64) -> (f64, f64),
    ) {
        let n = ((to_s - from_s) / period_s).round() as u64;
        for i in 0..n {
            let t = from_s + i as f64 * period_s;
            let (x, y) = pos(t);
            let k = (t * 1000.0) as u64;
            m.update(
                T0 + (t * 1e9) as u64,
                x + 0.02 * noise(k),
                y + 0.02 * noise(k + 7),
                0.03,
                0.03,
                0.0,
            );
        }
    }

    #[test]
    fn a_steady_walker_gives_its_velocity_with_a_small_sigma() {
        let mut m = TargetMotion::new(MotionTuning::default());
        walk(&mut m, 0.0, 5.0, 0.2, |t| (2.0 + 0.5 * t, 0.1 * t));
        let s = m.state_at(T0 + 5 * S).expect("track");
        assert!((s.vx_m_per_s - 0.5).abs() < 0.05, "{s:?}");
        assert!((s.vy_m_per_s - 0.1).abs() < 0.08, "{s:?}");
        assert!(s.sigma_v_m_per_s < 0.25, "{s:?}");
        assert!((s.x_m - 4.5).abs() < 0.1, "{s:?}");
    }

    #[test]
    fn a_fresh_track_is_uncertain() {
        let mut m = TargetMotion::new(MotionTuning::default());
        m.update(T0, 3.0, 0.0, 0.05, 0.05, 0.0);
        let s = m.state_at(T0).expect("track");
        assert_eq!(s.fixes, 1);
        assert!(s.sigma_v_m_per_s >= 0.9, "{s:?}");
    }

    #[test]
    fn a_stop_is_seen_within_a_few_fixes() {
        let stop_s = 5.0;
        let pos = |t: f64| (2.0 + 0.5 * t.min(stop_s), 0.0);
        let run = |tuning: MotionTuning| {
            let mut m = TargetMotion::new(tuning);
            walk(&mut m, 0.0, stop_s + 0.8, 0.2, pos);
            m.state_at(T0 + ((stop_s + 0.6) * 1e9) as u64)
                .expect("track")
        };
        let with = run(MotionTuning::default());
        let without = run(MotionTuning {
            manoeuvre_nis: f64::INFINITY,
            ..MotionTuning::default()
        });
        eprintln!(
            "0.6 s after a stop from 0.5 m/s: speed {:.3} m/s with manoeuvre detection, {:.3} m/s without",
            with.vx_m_per_s, without.vx_m_per_s
        );
        assert!(with.vx_m_per_s < 0.2, "{with:?}");
        assert!(with.vx_m_per_s <= without.vx_m_per_s + 1e-12);
    }

    #[test]
    fn a_long_gap_restarts_and_old_or_broken_fixes_are_ignored() {
        let mut m = TargetMotion::new(MotionTuning::default());
        walk(&mut m, 0.0, 2.0, 0.2, |t| (2.0 + 0.5 * t, 0.0));
        let before = m.state_at(T0 + 2 * S).expect("track");
        m.update(T0, 9.0, 9.0, 0.03, 0.03, 0.0);
        m.update(T0 + 2 * S, f64::NAN, 0.0, 0.03, 0.03, 0.0);
        assert_eq!(m.state_at(T0 + 2 * S).expect("track").fixes, before.fixes);
        m.update(T0 + 10 * S, 8.0, 1.0, 0.03, 0.03, 0.0);
        let after = m.state_at(T0 + 10 * S).expect("track");
        assert_eq!(after.fixes, 1);
        assert_eq!(after.vx_m_per_s, 0.0);
        m.reset();
        assert!(m.state_at(T0 + 10 * S).is_none());
    }

    #[test]
    fn speed_is_clamped_to_a_walkers() {
        let mut m = TargetMotion::new(MotionTuning::default());
        walk(&mut m, 0.0, 2.0, 0.2, |t| (2.0 + 10.0 * t, 0.0));
        let s = m.state_at(T0 + 2 * S).expect("track");
        assert!(s.vx_m_per_s.hypot(s.vy_m_per_s) <= 2.5 + 1e-9);
    }
}
