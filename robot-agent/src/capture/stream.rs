//! The capture loop: its own thread, paced, publishing over zenoh.
//!
//! Each pair is captured (always, so a live camera's queue never holds an
//! old frame), then, only while a subscriber matches the stereo key, encoded
//! and published. The publisher uses congestion control `Drop`: on a slow
//! link zenoh drops the frame instead of queueing it behind older ones, which
//! would only add latency to every frame after it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::clock::{Clock, SharedClock, SystemClock};

use sf_shared::keys::RobotKeys;
use sf_shared::pairing::encode_for_transport;
use sf_shared::wire::MessageKind;
use zenoh::Wait as _;

use super::{CaptureConfig, CaptureError, CaptureStats, JpegEncoder, StereoSource};

/// Where encoded frames go: the loop asks whether anyone listens first.
pub trait FrameSink: Send {
    /// Whether encoding is worth it (a subscriber matches).
    fn wants_frames(&self) -> bool;
    /// Publishes one encoded payload.
    fn publish(&mut self, payload: Vec<u8>) -> Result<(), String>;
}

/// The zenoh publisher of `follow/<robot>/stereo`.
#[derive(Debug)]
pub struct ZenohFrameSink {
    publisher: zenoh::pubsub::Publisher<'static>,
    matching: Arc<AtomicBool>,
}

impl ZenohFrameSink {
    /// Declares the publisher (Drop, DataHigh) and a matching listener.
    pub fn declare(session: &zenoh::Session, keys: &RobotKeys) -> zenoh::Result<Self> {
        Self::declare_with(session, keys, zenoh::qos::CongestionControl::Drop)
    }

    /// [`Self::declare`] with another congestion control: a lock-step
    /// simulation waits for every frame anyway, and a frame zenoh drops on a
    /// loaded machine would cost it a timeout, so it blocks instead.
    pub fn declare_with(
        session: &zenoh::Session,
        keys: &RobotKeys,
        congestion: zenoh::qos::CongestionControl,
    ) -> zenoh::Result<Self> {
        let publisher = session
            .declare_publisher(keys.stereo())
            .encoding(zenoh::bytes::Encoding::from(
                MessageKind::StereoFrame.encoding(),
            ))
            .congestion_control(congestion)
            .priority(zenoh::qos::Priority::DataHigh)
            .wait()?;
        let matching = Arc::new(AtomicBool::new(
            publisher.matching_status().wait()?.matching(),
        ));
        let flag = Arc::clone(&matching);
        publisher
            .matching_listener()
            .callback(move |status| flag.store(status.matching(), Ordering::Relaxed))
            .background()
            .wait()?;
        Ok(Self {
            publisher,
            matching,
        })
    }
}

impl FrameSink for ZenohFrameSink {
    fn wants_frames(&self) -> bool {
        self.matching.load(Ordering::Relaxed)
    }

    fn publish(&mut self, payload: Vec<u8>) -> Result<(), String> {
        self.publisher
            .put(payload)
            .wait()
            .map_err(|e| e.to_string())
    }
}

/// Why the capture loop ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LoopEnd {
    /// Asked to stop.
    Stopped,
    /// A finite source ran out.
    EndOfStream(String),
}

/// The running capture thread.
#[derive(Debug)]
pub struct Streamer {
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<CaptureStats>>,
    thread: Option<JoinHandle<LoopEnd>>,
    description: String,
}

impl Streamer {
    /// Starts capturing from `source` into `sink` on a named thread, paced
    /// by the robot's clock.
    pub fn spawn(
        robot_id: &str,
        cfg: CaptureConfig,
        source: Box<dyn StereoSource>,
        sink: Box<dyn FrameSink>,
    ) -> std::io::Result<Self> {
        Self::spawn_with_clock(robot_id, cfg, source, sink, Arc::new(SystemClock))
    }

    /// [`Self::spawn`], a source that is not live paced by `clock`.
    pub fn spawn_with_clock(
        robot_id: &str,
        cfg: CaptureConfig,
        source: Box<dyn StereoSource>,
        sink: Box<dyn FrameSink>,
        clock: SharedClock,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Mutex::new(CaptureStats::default()));
        let description = source.describe();
        let thread = {
            let stop = Arc::clone(&stop);
            let stats = Arc::clone(&stats);
            let robot_id = robot_id.to_string();
            std::thread::Builder::new()
                .name("stereo-capture".into())
                .spawn(move || {
                    run_loop(&robot_id, &cfg, source, sink, &stop, &stats, clock.as_ref())
                })?
        };
        Ok(Self {
            stop,
            stats,
            thread: Some(thread),
            description,
        })
    }

    /// What is being captured.
    pub fn description(&self) -> &str {
        &self.description
    }

    /// A copy of the statistics so far.
    pub fn stats(&self) -> CaptureStats {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// True once the loop has ended on its own (end of a finite source).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Stops the loop and waits for it.
    pub fn stop(mut self) -> LoopEnd {
        self.shutdown()
    }

    fn shutdown(&mut self) -> LoopEnd {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take() {
            Some(t) => t.join().unwrap_or(LoopEnd::Stopped),
            None => LoopEnd::Stopped,
        }
    }
}

impl Drop for Streamer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Pause after a failed grab before trying again.
const GRAB_RETRY: Duration = Duration::from_millis(100);

/// The loop body; public for benchmarks and tests that run it inline. A
/// source that is not live is paced at the frame rate of `clock`'s control
/// time; a failed grab waits on it too.
pub fn run_loop(
    robot_id: &str,
    cfg: &CaptureConfig,
    mut source: Box<dyn StereoSource>,
    mut sink: Box<dyn FrameSink>,
    stop: &AtomicBool,
    stats: &Mutex<CaptureStats>,
    clock: &dyn Clock,
) -> LoopEnd {
    let mut encoder = JpegEncoder::new(cfg.jpeg_quality);
    let camera = cfg.camera_settings();
    let period = Duration::from_nanos(cfg.period_ns());
    let mut sequence = 0u64;
    let mut next_due = clock.now();
    let mut consecutive_errors = 0u32;
    let with_stats = |f: &mut dyn FnMut(&mut CaptureStats)| {
        if let Ok(mut s) = stats.lock() {
            f(&mut s);
        }
    };
    while !stop.load(Ordering::Relaxed) {
        if !source.is_live() {
            let now = clock.now();
            if next_due > now {
                clock.sleep_until(next_due);
            } else if now.saturating_duration_since(next_due) > period {
                // Far behind (a stall): restart the schedule instead of bursting.
                next_due = now;
            }
            next_due += period;
        }
        let pair = match source.next_pair() {
            Ok(pair) => {
                consecutive_errors = 0;
                pair
            }
            Err(CaptureError::EndOfStream(what)) => return LoopEnd::EndOfStream(what),
            Err(err) => {
                consecutive_errors += 1;
                with_stats(&mut |s| {
                    s.grab_errors += 1;
                    s.break_sequence();
                });
                // Log the first failure and then every 50th, not every frame.
                if consecutive_errors == 1 || consecutive_errors.is_multiple_of(50) {
                    tracing::warn!(
                        "capture from {} failed ({consecutive_errors} in a row): {err}",
                        source.describe()
                    );
                }
                clock.sleep(GRAB_RETRY);
                continue;
            }
        };
        sequence += 1;
        let period_ns = cfg.period_ns();
        with_stats(&mut |s| {
            s.record_capture(pair.left_capture_ns, pair.right_capture_ns, period_ns)
        });
        if !sink.wants_frames() {
            with_stats(&mut |s| s.skipped_no_subscriber += 1);
            continue;
        }
        // The encoder's cost, on the machine's clock (a measurement).
        let started = sf_shared::monotonic_now();
        let frame = match encoder.encode_pair(robot_id, sequence, &pair, &camera) {
            Ok(frame) => frame,
            Err(err) => {
                tracing::warn!("pair {sequence} not sent: {err}");
                continue;
            }
        };
        let jpeg_bytes = frame.images.jpeg_bytes() as u64;
        let outgoing = encode_for_transport(frame, cfg.max_message_bytes);
        let encode_ns = started.elapsed().as_nanos() as u64;
        let payloads: Vec<Vec<u8>> = match outgoing {
            sf_shared::pairing::Outgoing::Whole(bytes) => vec![bytes],
            sf_shared::pairing::Outgoing::Halves { left, right } => vec![left, right],
        };
        let mut sent = true;
        for payload in payloads {
            if let Err(err) = sink.publish(payload) {
                tracing::warn!("publishing pair {sequence} failed: {err}");
                sent = false;
            }
        }
        with_stats(&mut |s| {
            if sent {
                s.published += 1;
            }
            s.last_jpeg_bytes = jpeg_bytes;
            s.last_encode_ns = encode_ns;
        });
    }
    LoopEnd::Stopped
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::CapturedPair;
    use opencv::core::{Mat, Scalar, CV_8UC3};
    use sf_shared::wire::{decode, StereoFrame};

    /// A source of `n` flat grey pairs.
    struct Synthetic {
        left: usize,
    }

    impl StereoSource for Synthetic {
        fn next_pair(&mut self) -> Result<CapturedPair, CaptureError> {
            if self.left == 0 {
                return Err(CaptureError::EndOfStream("synthetic".into()));
            }
            self.left -= 1;
            let image = |v: f64| {
                Mat::new_rows_cols_with_default(48, 64, CV_8UC3, Scalar::all(v))
                    .map_err(crate::capture::cv("alloc"))
            };
            let now = sf_shared::unix_time_ns();
            Ok(CapturedPair {
                left: image(100.0)?,
                right: image(150.0)?,
                left_capture_ns: now,
                right_capture_ns: now + 1_000,
            })
        }
        fn describe(&self) -> String {
            "synthetic".into()
        }
        fn is_live(&self) -> bool {
            true
        }
    }

    struct Collect {
        wanted: Arc<AtomicBool>,
        got: Arc<Mutex<Vec<Vec<u8>>>>,
    }

    impl FrameSink for Collect {
        fn wants_frames(&self) -> bool {
            self.wanted.load(Ordering::Relaxed)
        }
        fn publish(&mut self, payload: Vec<u8>) -> Result<(), String> {
            self.got.lock().map_err(|e| e.to_string())?.push(payload);
            Ok(())
        }
    }

    fn run(
        n: usize,
        wanted: bool,
        max_message_bytes: usize,
    ) -> (LoopEnd, CaptureStats, Vec<Vec<u8>>) {
        let got = Arc::new(Mutex::new(Vec::new()));
        let sink = Collect {
            wanted: Arc::new(AtomicBool::new(wanted)),
            got: Arc::clone(&got),
        };
        let cfg = CaptureConfig {
            width_px: 64,
            height_px: 48,
            max_message_bytes,
            ..CaptureConfig::default()
        };
        let stats = Mutex::new(CaptureStats::default());
        let end = run_loop(
            "r1",
            &cfg,
            Box::new(Synthetic { left: n }),
            Box::new(sink),
            &AtomicBool::new(false),
            &stats,
            &SystemClock,
        );
        let stats = stats.lock().expect("stats").clone();
        let got = got.lock().expect("got").clone();
        (end, stats, got)
    }

    /// [`Synthetic`], but paced by the loop (a file or a test pattern).
    struct Unpaced(Synthetic);

    impl StereoSource for Unpaced {
        fn next_pair(&mut self) -> Result<CapturedPair, CaptureError> {
            self.0.next_pair()
        }
        fn describe(&self) -> String {
            "unpaced".into()
        }
        fn is_live(&self) -> bool {
            false
        }
    }

    #[test]
    fn a_source_that_is_not_live_is_paced_on_the_injected_clock() {
        let clock = crate::clock::ManualClock::starting_at(1_000_000_000_000);
        let start = clock.now();
        let got = Arc::new(Mutex::new(Vec::new()));
        let sink = Collect {
            wanted: Arc::new(AtomicBool::new(true)),
            got: Arc::clone(&got),
        };
        let cfg = CaptureConfig {
            width_px: 64,
            height_px: 48,
            frame_rate_hz: 10.0,
            ..CaptureConfig::default()
        };
        let stats = Mutex::new(CaptureStats::default());
        let wall = sf_shared::monotonic_now();
        let end = run_loop(
            "r1",
            &cfg,
            Box::new(Unpaced(Synthetic { left: 20 })),
            Box::new(sink),
            &AtomicBool::new(false),
            &stats,
            &clock,
        );
        assert!(matches!(end, LoopEnd::EndOfStream(_)), "{end:?}");
        assert_eq!(got.lock().expect("got").len(), 20);
        // 20 pairs and the end of the stream at 10 Hz: 2 s of the clock's
        // time, none of the wall's (it never slept).
        assert_eq!(
            clock.now().saturating_duration_since(start),
            Duration::from_secs(2)
        );
        assert!(
            wall.elapsed() < Duration::from_secs(2),
            "{:?}",
            wall.elapsed()
        );
    }

    #[test]
    fn every_pair_is_published_as_one_frame_with_rising_sequence() {
        let (end, stats, got) = run(5, true, usize::MAX);
        assert!(matches!(end, LoopEnd::EndOfStream(_)));
        assert_eq!(stats.pairs, 5);
        assert_eq!(stats.published, 5);
        assert_eq!(stats.max_abs_skew_ns, 1_000);
        let sequences: Vec<u64> = got
            .iter()
            .map(|p| decode::<StereoFrame>(p).expect("decodes").sequence)
            .collect();
        assert_eq!(sequences, vec![1, 2, 3, 4, 5]);
    }

    #[test]
    fn nothing_is_encoded_without_a_subscriber() {
        let (_, stats, got) = run(4, false, usize::MAX);
        assert_eq!(stats.pairs, 4);
        assert_eq!(stats.skipped_no_subscriber, 4);
        assert_eq!(stats.published, 0);
        assert!(got.is_empty());
    }

    #[test]
    fn large_pairs_go_as_two_halves() {
        let (_, stats, got) = run(2, true, 0);
        assert_eq!(stats.published, 2);
        assert_eq!(got.len(), 4);
    }
}
