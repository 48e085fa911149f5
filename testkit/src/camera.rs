//! Imperfect cameras: what two cheap webcams add to the ideal pinhole pair.
//!
//! Each eye has its own photometric response (gain, gamma, white balance,
//! sensor noise), drawn once per run from a seeded ChaCha8 stream so that
//! the two eyes differ slightly, and drifting slowly over the run; the
//! exposure time smears what moves (the people's own image motion, and the
//! whole frame while the robot turns); and the rig the images are rendered
//! with is off the configured one by a small calibration error. The
//! compositor ([`crate::render`]) applies what [`FrameCameras`] says; with
//! `perfect = true` there is none of it and the pixels are the ideal
//! renderer's, bit for bit.
//!
//! The default magnitudes are those of cheap USB webcams of the paper's
//! kind (640x480, auto exposure and auto white balance that cannot be
//! locked to each other), from the reasons given at each constant.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, key_path, ConfigError, Validate};
use sf_shared::geometry::PinholeRig;

use crate::geometry::Eye;
use crate::lens::RadialDistortion;

/// The scenario's `[cameras]` table: how imperfect the two cameras are.
/// Every key is optional; a file without the table gets these defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraImperfections {
    /// Ideal cameras: identical eyes, no blur, exactly the configured rig
    /// (the renderer as it was before this model; `[camera] noise_sigma`
    /// is then the noise of both eyes).
    pub perfect: bool,
    /// Each eye's gain is drawn uniformly in `1 +- gain_spread`. Two
    /// webcams' auto exposure settles a few per cent apart on the same
    /// scene (the same model's sensitivity varies by about as much).
    pub gain_spread: f64,
    /// Each eye's tone curve exponent is drawn in `1 +- gamma_spread`
    /// (applied after the scene's lighting): the firmware's gamma and
    /// contrast settings differ a little from unit to unit.
    pub gamma_spread: f64,
    /// Each eye's blue, green and red gains are drawn in
    /// `1 +- white_balance_spread`: auto white balance of two cameras on
    /// the same scene typically ends a few per cent apart per channel.
    pub white_balance_spread: f64,
    /// Each eye's sensor noise, standard deviation in digital numbers (of
    /// 255), drawn uniformly in this range: 2-3 DN is what a cheap 640x480
    /// sensor shows in indoor light before JPEG.
    pub noise_sigma_dn: [f64; 2],
    /// Gain, gamma and white balance drift slowly (auto exposure and white
    /// balance hunting, sensor warm-up): each follows a sine of a period
    /// drawn in this range, seconds, with a random phase...
    pub drift_period_s: [f64; 2],
    /// ...and an amplitude of this fraction of its spread.
    pub drift_fraction: f64,
    /// Exposure time, seconds: what moves during it is smeared (a webcam
    /// indoors exposes 10-30 ms). 0: no motion blur.
    pub exposure_s: f64,
    /// The rendering rig against the configured one.
    pub rig_error: RigError,
    /// Radial lens distortion `k1` of both eyes (OpenCV's model; a wide
    /// webcam lens is barrel-shaped, `k1` about -0.1 to -0.3). 0 with `k2`
    /// 0: pinhole lenses. Off even in [`Self::realistic`]: the server
    /// undoes it only with a calibration file (`[server] calibration`).
    pub lens_k1: f64,
    /// Radial lens distortion `k2` of both eyes.
    pub lens_k2: f64,
}

/// Whether a scenario without `perfect` in its `[cameras]` table (or
/// without the table) gets ideal cameras.
pub const PERFECT_BY_DEFAULT: bool = true;

impl Default for CameraImperfections {
    /// [`Self::realistic`], off when [`PERFECT_BY_DEFAULT`].
    fn default() -> Self {
        Self {
            perfect: PERFECT_BY_DEFAULT,
            ..Self::realistic()
        }
    }
}

impl CameraImperfections {
    /// The realistic magnitudes, on.
    pub fn realistic() -> Self {
        Self {
            perfect: false,
            gain_spread: 0.05,
            gamma_spread: 0.05,
            white_balance_spread: 0.03,
            noise_sigma_dn: [2.0, 3.0],
            drift_period_s: [40.0, 120.0],
            drift_fraction: 0.5,
            exposure_s: 0.02,
            rig_error: RigError::default(),
            lens_k1: 0.0,
            lens_k2: 0.0,
        }
    }
}

/// How far the true rig (what the images are rendered with) is from the
/// configured one (what the perception server computes with): what a good
/// checkerboard calibration still leaves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigError {
    /// True baseline minus the configured one, millimetres.
    pub baseline_mm: f64,
    /// True focal length against the configured one, per cent (both eyes).
    pub focal_percent: f64,
    /// The right image sits this much lower than the configured rig says,
    /// pixels (a residual row misalignment after rectification).
    pub right_vertical_px: f64,
    /// The right camera is rolled by this much about its optical axis,
    /// degrees.
    pub right_roll_deg: f64,
}

impl Default for RigError {
    fn default() -> Self {
        Self {
            baseline_mm: 0.5,
            focal_percent: 0.5,
            right_vertical_px: 0.3,
            right_roll_deg: 0.05,
        }
    }
}

impl Validate for CameraImperfections {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "gain_spread", self.gain_spread, 0.0, 0.5)?;
        check_range(prefix, "gamma_spread", self.gamma_spread, 0.0, 0.5)?;
        check_range(
            prefix,
            "white_balance_spread",
            self.white_balance_spread,
            0.0,
            0.5,
        )?;
        check_pair(prefix, "noise_sigma_dn", self.noise_sigma_dn, 0.0, 50.0)?;
        check_pair(prefix, "drift_period_s", self.drift_period_s, 1.0, 1e5)?;
        check_range(prefix, "drift_fraction", self.drift_fraction, 0.0, 1.0)?;
        check_range(prefix, "exposure_s", self.exposure_s, 0.0, 0.2)?;
        check_range(prefix, "lens_k1", self.lens_k1, -1.0, 1.0)?;
        check_range(prefix, "lens_k2", self.lens_k2, -1.0, 1.0)?;
        let at = key_path(prefix, "rig_error");
        let e = &self.rig_error;
        check_range(&at, "baseline_mm", e.baseline_mm, -20.0, 20.0)?;
        check_range(&at, "focal_percent", e.focal_percent, -10.0, 10.0)?;
        check_range(&at, "right_vertical_px", e.right_vertical_px, -20.0, 20.0)?;
        check_range(&at, "right_roll_deg", e.right_roll_deg, -5.0, 5.0)
    }
}

/// `[low, high]` with both in `min..=max` and `low <= high`.
fn check_pair(
    prefix: &str,
    key: &str,
    pair: [f64; 2],
    min: f64,
    max: f64,
) -> Result<(), ConfigError> {
    check_range(prefix, key, pair[0], min, max)?;
    check_range(prefix, key, pair[1], pair[0], max)
}

impl CameraImperfections {
    /// The true rig the images are drawn with, from the configured `rig`.
    pub fn true_rig(&self, rig: &PinholeRig) -> PinholeRig {
        if self.perfect {
            return *rig;
        }
        PinholeRig {
            focal_px: rig.focal_px * (1.0 + self.rig_error.focal_percent / 100.0),
            baseline_m: rig.baseline_m + self.rig_error.baseline_mm / 1000.0,
            ..*rig
        }
    }
}

/// One eye's photometric response at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeResponse {
    /// Linear gain.
    pub gain: f64,
    /// Tone curve exponent, `out = (gain * wb * in)^gamma` on 0..1.
    pub gamma: f64,
    /// Blue, green and red gains (OpenCV's channel order).
    pub white_balance: [f64; 3],
    /// Sensor noise, standard deviation, digital numbers.
    pub noise_sigma: f64,
}

/// One slowly drifting value: `base + amplitude * sin(2 pi t / period + phase)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Drifting {
    base: f64,
    amplitude: f64,
    period_s: f64,
    phase_rad: f64,
}

impl Drifting {
    fn draw(rng: &mut ChaCha8Rng, spread: f64, settings: &CameraImperfections) -> Self {
        let [p0, p1] = settings.drift_period_s;
        Self {
            base: 1.0 + spread * rng.gen_range(-1.0..=1.0),
            amplitude: spread * settings.drift_fraction,
            period_s: if p1 > p0 { rng.gen_range(p0..=p1) } else { p0 },
            phase_rad: rng.gen_range(0.0..std::f64::consts::TAU),
        }
    }

    fn at(&self, t_s: f64) -> f64 {
        self.base
            + self.amplitude * (std::f64::consts::TAU * t_s / self.period_s + self.phase_rad).sin()
    }
}

/// One eye of the run: its drawn response and its noise stream.
#[derive(Debug, Clone, PartialEq)]
struct EyeCamera {
    gain: Drifting,
    gamma: Drifting,
    white_balance: [Drifting; 3],
    noise_sigma: f64,
}

impl EyeCamera {
    fn draw(rng: &mut ChaCha8Rng, settings: &CameraImperfections) -> Self {
        let [n0, n1] = settings.noise_sigma_dn;
        Self {
            gain: Drifting::draw(rng, settings.gain_spread, settings),
            gamma: Drifting::draw(rng, settings.gamma_spread, settings),
            white_balance: [0; 3]
                .map(|_| Drifting::draw(rng, settings.white_balance_spread, settings)),
            noise_sigma: if n1 > n0 { rng.gen_range(n0..=n1) } else { n0 },
        }
    }

    fn at(&self, t_s: f64) -> EyeResponse {
        EyeResponse {
            gain: self.gain.at(t_s),
            gamma: self.gamma.at(t_s),
            white_balance: self.white_balance.map(|d| d.at(t_s)),
            noise_sigma: self.noise_sigma,
        }
    }
}

/// The two cameras of one run, drawn from a seed.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraPair {
    settings: CameraImperfections,
    eyes: [EyeCamera; 2],
    noise_seed: u64,
}

/// ChaCha8 stream of the eyes' parameters (the noise uses its own).
const PARAMETER_STREAM: u64 = 1;

impl CameraPair {
    /// The run's cameras, drawn from `seed` (the same seed, the same
    /// cameras); `None` for perfect cameras.
    pub fn draw(settings: &CameraImperfections, seed: u64) -> Option<Self> {
        if settings.perfect {
            return None;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(PARAMETER_STREAM);
        let left = EyeCamera::draw(&mut rng, settings);
        let right = EyeCamera::draw(&mut rng, settings);
        Some(Self {
            settings: settings.clone(),
            eyes: [left, right],
            noise_seed: rng.gen(),
        })
    }

    /// The settings they were drawn from.
    pub fn settings(&self) -> &CameraImperfections {
        &self.settings
    }

    /// `eye`'s response at `t_s` seconds into the run.
    pub fn response(&self, eye: Eye, t_s: f64) -> EyeResponse {
        self.eyes[eye_index(eye)].at(t_s)
    }

    /// The seed of `eye`'s noise in frame `frame_index`: one draw of the
    /// ChaCha8 stream of that frame and eye.
    pub fn noise_seed(&self, eye: Eye, frame_index: u64) -> u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(self.noise_seed);
        rng.set_stream(2 + 2 * frame_index + eye_index(eye) as u64);
        rng.gen()
    }

    /// Everything the compositor needs for one frame: the eyes' responses
    /// at `t_s`, their noise seeds for `frame_index`, and the turn blur of
    /// a robot turning at `turn_rad_per_s` (positive left) seen through a
    /// lens of `focal_px`.
    pub fn frame(
        &self,
        t_s: f64,
        frame_index: u64,
        turn_rad_per_s: f64,
        focal_px: f64,
    ) -> FrameCameras {
        let eye = |eye: Eye| FrameEye {
            response: self.response(eye, t_s),
            noise_seed: self.noise_seed(eye, frame_index),
        };
        let turn = if turn_rad_per_s.is_finite() {
            turn_rad_per_s
        } else {
            0.0
        };
        FrameCameras {
            left: eye(Eye::Left),
            right: eye(Eye::Right),
            // Things at infinity move by f * dtheta pixels: a turn at w rad/s
            // smears the frame over f * w * exposure pixels.
            turn_blur_px: focal_px * turn * self.settings.exposure_s,
            right_vertical_px: self.settings.rig_error.right_vertical_px,
            right_roll_rad: self.settings.rig_error.right_roll_deg.to_radians(),
            motion_blur: self.settings.exposure_s > 0.0,
            lens: RadialDistortion {
                k1: self.settings.lens_k1,
                k2: self.settings.lens_k2,
            },
        }
    }
}

fn eye_index(eye: Eye) -> usize {
    match eye {
        Eye::Left => 0,
        Eye::Right => 1,
    }
}

/// One eye in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameEye {
    /// Its photometric response.
    pub response: EyeResponse,
    /// Seed of its sensor noise (OpenCV's RNG fills the frame from it).
    pub noise_seed: u64,
}

/// What the imperfect cameras do to one rendered pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameCameras {
    /// The left eye.
    pub left: FrameEye,
    /// The right eye.
    pub right: FrameEye,
    /// Horizontal smear of the whole frame over the exposure, pixels (the
    /// robot's turn; its sign does not matter to a box blur).
    pub turn_blur_px: f64,
    /// The right image is drawn this much lower, pixels.
    pub right_vertical_px: f64,
    /// The right image is rolled by this much about its principal point,
    /// radians.
    pub right_roll_rad: f64,
    /// People are smeared along their image motion over the exposure (the
    /// motion each [`crate::render::PlacedPerson`] carries).
    pub motion_blur: bool,
    /// Both eyes' lens.
    pub lens: RadialDistortion,
}

impl FrameCameras {
    /// `eye`'s part.
    pub fn eye(&self, eye: Eye) -> &FrameEye {
        match eye {
            Eye::Left => &self.left,
            Eye::Right => &self.right,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_draws_the_same_cameras_and_the_eyes_differ() {
        let settings = CameraImperfections::realistic();
        let a = CameraPair::draw(&settings, 7).expect("imperfect");
        let b = CameraPair::draw(&settings, 7).expect("imperfect");
        let c = CameraPair::draw(&settings, 8).expect("imperfect");
        assert_eq!(a, b);
        assert_ne!(a, c);
        let (l, r) = (a.response(Eye::Left, 0.0), a.response(Eye::Right, 0.0));
        assert_ne!(l, r);
        // Drawn within the spread, plus half of it in drift.
        for eye in [l, r] {
            assert!((eye.gain - 1.0).abs() <= 0.075 + 1e-12, "{eye:?}");
            assert!((eye.gamma - 1.0).abs() <= 0.075 + 1e-12, "{eye:?}");
            for wb in eye.white_balance {
                assert!((wb - 1.0).abs() <= 0.045 + 1e-12, "{eye:?}");
            }
            assert!((2.0..=3.0).contains(&eye.noise_sigma), "{eye:?}");
        }
        assert_eq!(a.noise_seed(Eye::Left, 3), b.noise_seed(Eye::Left, 3));
        assert_ne!(a.noise_seed(Eye::Left, 3), a.noise_seed(Eye::Right, 3));
        assert_ne!(a.noise_seed(Eye::Left, 3), a.noise_seed(Eye::Left, 4));
    }

    #[test]
    fn the_response_drifts_slowly_within_its_amplitude() {
        let a = CameraPair::draw(&CameraImperfections::realistic(), 3).expect("imperfect");
        let start = a.response(Eye::Left, 0.0);
        let later = a.response(Eye::Left, 15.0);
        assert_ne!(start.gain, later.gain, "it drifts");
        // Amplitude 2.5 %, period >= 40 s: at most 2 pi * 0.025 / 40 per s.
        let next_frame = a.response(Eye::Left, 0.1);
        assert!(
            (next_frame.gain - start.gain).abs()
                < 0.025 * std::f64::consts::TAU / 40.0 * 0.1 + 1e-12
        );
        for t in [0.0, 10.0, 33.0, 80.0] {
            let r = a.response(Eye::Right, t);
            assert!((r.gain - 1.0).abs() <= 0.075 + 1e-12, "{r:?}");
        }
    }

    #[test]
    fn perfect_cameras_are_none_and_keep_the_rig() {
        let perfect = CameraImperfections {
            perfect: true,
            ..CameraImperfections::realistic()
        };
        assert!(CameraPair::draw(&perfect, 1).is_none());
        let rig = PinholeRig::paper();
        assert_eq!(perfect.true_rig(&rig), rig);
        let off = CameraImperfections::realistic().true_rig(&rig);
        assert!((off.baseline_m - rig.baseline_m - 0.0005).abs() < 1e-12);
        assert!((off.focal_px / rig.focal_px - 1.005).abs() < 1e-12);
        assert_eq!((off.cx_px, off.cy_px), (rig.cx_px, rig.cy_px));
    }

    #[test]
    fn the_turn_blur_is_focal_times_rate_times_exposure() {
        let a = CameraPair::draw(&CameraImperfections::realistic(), 1).expect("imperfect");
        let frame = a.frame(0.0, 0, 0.5, 628.0);
        assert!((frame.turn_blur_px - 628.0 * 0.5 * 0.02).abs() < 1e-9);
        assert_eq!(a.frame(0.0, 0, f64::NAN, 628.0).turn_blur_px, 0.0);
    }

    #[test]
    fn validation_names_the_key() {
        let bad = CameraImperfections {
            noise_sigma_dn: [3.0, 2.0],
            ..CameraImperfections::realistic()
        };
        let err = bad.validate("cameras").expect_err("low above high");
        assert!(err.to_string().contains("cameras.noise_sigma_dn"), "{err}");
        let bad = CameraImperfections {
            rig_error: RigError {
                right_roll_deg: 9.0,
                ..RigError::default()
            },
            ..CameraImperfections::realistic()
        };
        let err = bad.validate("cameras").expect_err("roll");
        assert!(
            err.to_string().contains("cameras.rig_error.right_roll_deg"),
            "{err}"
        );
        CameraImperfections::realistic()
            .validate("cameras")
            .expect("defaults valid");
    }
}
