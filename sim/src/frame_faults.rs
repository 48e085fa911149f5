//! Camera frames damaged on their way to the perception server, for fault
//! runs: a [`FrameSink`] wrapper that corrupts chosen frames before they are
//! published, so the server meets exactly what a flaky link or a broken
//! encoder would send it.
//!
//! Two kinds of damage, alternating over the chosen frames:
//! [`FrameDamage::Jpeg`] keeps the message valid and wipes the start of both
//! JPEGs (their SOI marker and headers), so the server decodes the message
//! and then fails on the images; [`FrameDamage::Truncated`] cuts the
//! encoded message in half, so it fails the envelope/body check.

use std::ops::Range;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use sf_shared::wire::{self, StereoFrame, StereoImages};

use robot_agent::capture::stream::FrameSink;

use crate::scene::source::LockStepGate;

/// What is done to one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameDamage {
    /// The JPEGs' first bytes are zeroed; the message still decodes.
    Jpeg,
    /// The encoded message is cut in half.
    Truncated,
}

/// Bytes zeroed at the start of each JPEG: the SOI marker and the headers
/// that follow, so no decoder can make an image of what is left.
const JPEG_WIPE_BYTES: usize = 64;

/// Damages one encoded `StereoFrame` payload. A payload that does not
/// decode is cut in half whatever was asked (it cannot be corrupted "more
/// validly").
pub fn damage(payload: &[u8], how: FrameDamage) -> Vec<u8> {
    let truncated = || payload[..payload.len() / 2].to_vec();
    match how {
        FrameDamage::Truncated => truncated(),
        FrameDamage::Jpeg => match wire::decode::<StereoFrame>(payload) {
            Ok(mut frame) => {
                let wipe = |jpeg: &mut Vec<u8>| {
                    let n = jpeg.len().min(JPEG_WIPE_BYTES);
                    jpeg[..n].fill(0);
                };
                match &mut frame.images {
                    StereoImages::Pair {
                        left_jpeg,
                        right_jpeg,
                    } => {
                        wipe(left_jpeg);
                        wipe(right_jpeg);
                    }
                    StereoImages::Left(jpeg) | StereoImages::Right(jpeg) => wipe(jpeg),
                }
                wire::encode(&frame)
            }
            Err(_) => truncated(),
        },
    }
}

/// Which published frames to damage: the `n`-th frame the sink publishes
/// (from 0) is damaged when `n` is in `frames`; even positions within the
/// range get [`FrameDamage::Jpeg`], odd ones [`FrameDamage::Truncated`].
#[derive(Debug, Clone)]
pub struct CorruptFrames {
    frames: Range<u64>,
    published: Arc<AtomicU64>,
    damaged: Arc<AtomicU64>,
    /// Lock-step: told that a damaged frame will get no answer.
    gate: Option<LockStepGate>,
}

impl CorruptFrames {
    /// Damages the published frames numbered `frames`.
    pub fn new(frames: Range<u64>) -> Self {
        Self {
            frames,
            published: Arc::new(AtomicU64::new(0)),
            damaged: Arc::new(AtomicU64::new(0)),
            gate: None,
        }
    }

    /// In a lock-step run: a damaged frame releases `gate` as soon as it is
    /// sent (no decoder can answer it), instead of costing a lock-step
    /// timeout of wall time; in virtual time the run is the same.
    pub fn with_gate(mut self, gate: LockStepGate) -> Self {
        self.gate = Some(gate);
        self
    }

    /// The damage for the `n`-th published frame, if any.
    pub fn damage_for(&self, n: u64) -> Option<FrameDamage> {
        self.frames.contains(&n).then(|| {
            if (n - self.frames.start).is_multiple_of(2) {
                FrameDamage::Jpeg
            } else {
                FrameDamage::Truncated
            }
        })
    }

    /// Frames damaged so far.
    pub fn damaged(&self) -> u64 {
        self.damaged.load(Ordering::Relaxed)
    }

    /// Wraps `sink` so the chosen frames reach it damaged.
    pub fn wrap(&self, sink: Box<dyn FrameSink>) -> Box<dyn FrameSink> {
        Box::new(CorruptingSink {
            plan: self.clone(),
            inner: sink,
        })
    }
}

struct CorruptingSink {
    plan: CorruptFrames,
    inner: Box<dyn FrameSink>,
}

impl FrameSink for CorruptingSink {
    fn wants_frames(&self) -> bool {
        self.inner.wants_frames()
    }

    fn publish(&mut self, payload: Vec<u8>) -> Result<(), String> {
        let n = self.plan.published.fetch_add(1, Ordering::Relaxed);
        match self.plan.damage_for(n) {
            Some(how) => {
                self.plan.damaged.fetch_add(1, Ordering::Relaxed);
                tracing::info!("fault injection: frame {n} sent damaged ({how:?})");
                let sent = self.inner.publish(damage(&payload, how));
                if let Some(gate) = &self.plan.gate {
                    gate.unanswerable();
                }
                sent
            }
            None => self.inner.publish(payload),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::wire::{CameraSettings, WireError};
    use std::sync::Mutex;

    fn frame() -> Vec<u8> {
        let jpeg = |fill: u8| {
            let mut bytes = vec![0xFF, 0xD8, 0xFF, 0xE0];
            bytes.resize(300, fill);
            bytes
        };
        wire::encode(&StereoFrame {
            robot_id: "r".into(),
            run_id: 1,
            sequence: 7,
            left_capture_ns: 1,
            right_capture_ns: 2,
            camera: CameraSettings {
                width_px: 640,
                height_px: 480,
                frame_rate_hz: 5.0,
                jpeg_quality: 80,
                exposure: None,
            },
            images: StereoImages::Pair {
                left_jpeg: jpeg(1),
                right_jpeg: jpeg(2),
            },
        })
    }

    #[test]
    fn jpeg_damage_keeps_the_message_and_wipes_the_markers() {
        let damaged = damage(&frame(), FrameDamage::Jpeg);
        let decoded: StereoFrame = wire::decode(&damaged).expect("still a valid message");
        assert_eq!(decoded.sequence, 7);
        let StereoImages::Pair {
            left_jpeg,
            right_jpeg,
        } = decoded.images
        else {
            panic!("a pair stays a pair");
        };
        for jpeg in [&left_jpeg, &right_jpeg] {
            assert_eq!(jpeg.len(), 300);
            assert!(jpeg[..JPEG_WIPE_BYTES].iter().all(|b| *b == 0));
        }
        assert_eq!(left_jpeg[JPEG_WIPE_BYTES], 1);
    }

    #[test]
    fn truncation_fails_the_wire_check() {
        let damaged = damage(&frame(), FrameDamage::Truncated);
        let err = wire::decode::<StereoFrame>(&damaged).expect_err("cut in half");
        assert!(!matches!(err, WireError::BadMagic { .. }), "{err:?}");
        // Garbage that is no message at all is truncated too, not a panic.
        assert_eq!(damage(&[1, 2, 3, 4], FrameDamage::Jpeg), vec![1, 2]);
    }

    #[derive(Clone, Default)]
    struct Collect(Arc<Mutex<Vec<Vec<u8>>>>);

    impl FrameSink for Collect {
        fn wants_frames(&self) -> bool {
            true
        }
        fn publish(&mut self, payload: Vec<u8>) -> Result<(), String> {
            self.0.lock().expect("lock").push(payload);
            Ok(())
        }
    }

    #[test]
    fn only_the_chosen_frames_are_damaged_alternating_kinds() {
        let plan = CorruptFrames::new(2..5);
        let got = Collect::default();
        let mut sink = plan.wrap(Box::new(got.clone()));
        for _ in 0..7 {
            sink.publish(frame()).expect("publish");
        }
        let got = got.0.lock().expect("lock").clone();
        let ok: Vec<bool> = got
            .iter()
            .map(|p| {
                wire::decode::<StereoFrame>(p).is_ok_and(|f| match f.images {
                    StereoImages::Pair { left_jpeg, .. } => left_jpeg[0] == 0xFF,
                    _ => false,
                })
            })
            .collect();
        assert_eq!(ok, vec![true, true, false, false, false, true, true]);
        assert_eq!(plan.damaged(), 3);
        assert_eq!(plan.damage_for(2), Some(FrameDamage::Jpeg));
        assert_eq!(plan.damage_for(3), Some(FrameDamage::Truncated));
        assert_eq!(plan.damage_for(5), None);
        assert!(wire::decode::<StereoFrame>(&got[3]).is_err());
    }
}
