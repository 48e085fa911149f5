//! The truth a simulated run records: per rendered frame, where every person
//! and the robot really were. The types are the recording format's
//! ([`sf_recording::truth`]): the scene produces them, the report reads them
//! back through the one recording reader ([`sf_recording::Recording`]). The
//! report depends on the scene, never the other way round.
//!
//! [`RunRecorder`] is the run's MCAP file, the same format
//! `perception-server record` writes: the truth of every frame on
//! `follow/<robot>/truth`, and the bus samples the run hands it (its
//! estimates and statuses) as the recorder would have recorded them. It is
//! streamed to the file: memory does not grow with the run's length.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use sf_recording::{McapWriter, RecordingError};

pub use sf_recording::truth::{FrameRecord, PersonFrame, TruthLine};

/// The recording is flushed to disk every this many frames' truth (about a
/// second at the cameras' rate: a killed run loses at most that much of its
/// end; each flush closes an MCAP chunk, so not every frame).
const FLUSH_EVERY_FRAMES: u64 = 16;

/// The recording of a simulated run, shared by the camera (truth) and the
/// bus subscribers (estimates, statuses). A write that fails is logged once
/// and ends the recording; the run goes on.
#[derive(Debug, Clone)]
pub struct RunRecorder {
    inner: Arc<Mutex<Inner>>,
    robot: Arc<str>,
}

#[derive(Debug)]
struct Inner {
    writer: Option<McapWriter<BufWriter<File>>>,
    path: PathBuf,
    frames: u64,
}

impl RunRecorder {
    /// Creates (or truncates) `path` for the run of `robot`.
    pub fn create(path: &Path, robot: &str) -> Result<Self, RecordingError> {
        let writer = McapWriter::create(path)?;
        Ok(Self {
            inner: Arc::new(Mutex::new(Inner {
                writer: Some(writer),
                path: path.to_path_buf(),
                frames: 0,
            })),
            robot: robot.into(),
        })
    }

    fn with_writer(
        &self,
        frame: bool,
        f: impl FnOnce(&mut McapWriter<BufWriter<File>>) -> Result<(), RecordingError>,
    ) {
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let inner = &mut *inner;
        let Some(writer) = inner.writer.as_mut() else {
            return;
        };
        let mut result = f(writer);
        if frame {
            inner.frames += 1;
            if result.is_ok() && inner.frames.is_multiple_of(FLUSH_EVERY_FRAMES) {
                result = writer.flush();
            }
        }
        if let Err(err) = result {
            // The run goes on; only its report will lack the rest.
            tracing::warn!(
                "cannot write the recording {}: {err}; recording stopped",
                inner.path.display()
            );
            inner.writer = None;
        }
    }

    /// Records the truth of one rendered frame.
    pub fn truth(&self, line: &TruthLine, log_ns: u64) {
        let robot = Arc::clone(&self.robot);
        self.with_writer(true, |w| w.write_truth(&robot, line, log_ns));
    }

    /// Records a zenoh sample as `perception-server record` does.
    pub fn sample(&self, key: &str, encoding: &str, payload: &[u8], log_ns: u64) {
        self.with_writer(false, |w| {
            w.record_sample(key, encoding, payload, log_ns).map(drop)
        });
    }

    /// Writes the summary and closes the file; later writes are dropped.
    pub fn finish(&self) -> Result<(), RecordingError> {
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        match inner.writer.take() {
            Some(writer) => writer.finish().map(drop),
            None => Ok(()),
        }
    }
}
