//! [`PioneerHandle`]: the driver on its own thread, for async programs.
//!
//! Requests travel in a `watch` channel (latest value wins, so a slow driver
//! thread never queues stale motion); the status comes back the same way.
//! The thread owns the blocking serial port and services it every 20 ms.
//! Should the thread die (a panic), [`PioneerHandle::driver_death`] says so
//! and the status reports the link down: nothing will reconnect it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use tokio::sync::watch;

use super::config::PioneerConfig;
use super::driver::{Pioneer, PioneerError};
use super::link::LinkOpener;
use super::status::PioneerStatus;
use crate::clock::{ControlTime, SharedClock, SystemClock};

#[derive(Debug, Clone, Copy, Default)]
struct Intent {
    vel_mm_per_s: f64,
    rvel_deg_per_s: f64,
    motion_at: Option<ControlTime>,
    motors_on: bool,
    motors_seq: u64,
    shutdown: bool,
}

/// A running driver thread. Dropping the handle shuts the robot down.
#[derive(Debug)]
pub struct PioneerHandle {
    intent: watch::Sender<Intent>,
    status: watch::Receiver<PioneerStatus>,
    abort: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    /// Why the thread ended on its own, once that was seen.
    death: Option<String>,
    /// The driver's clock, which stamps requests.
    clock: SharedClock,
}

/// How long the thread waits in the driver per loop (control time).
const LOOP: Duration = Duration::from_millis(20);

impl PioneerHandle {
    /// Starts the driver thread; it connects (and reconnects) on its own.
    /// Only an invalid configuration fails here; watch the status for
    /// `link_up` and `last_error`.
    pub fn spawn(opener: Box<dyn LinkOpener>, cfg: &PioneerConfig) -> Result<Self, PioneerError> {
        Self::spawn_with_clock(opener, cfg, Arc::new(SystemClock))
    }

    /// [`Self::spawn`], the driver on `clock` (see [`Pioneer::new_with_clock`]).
    pub fn spawn_with_clock(
        opener: Box<dyn LinkOpener>,
        cfg: &PioneerConfig,
        clock: SharedClock,
    ) -> Result<Self, PioneerError> {
        let driver = Pioneer::new_with_clock(opener, cfg, Arc::clone(&clock))?;
        let abort = driver.abort_flag();
        let (intent_tx, intent_rx) = watch::channel(Intent::default());
        let (status_tx, status_rx) = watch::channel(driver.status().clone());
        let thread = std::thread::Builder::new()
            .name("pioneer-driver".into())
            .spawn(move || run(driver, intent_rx, status_tx))
            .map_err(|source| PioneerError::Io {
                port: "driver thread".into(),
                source,
            })?;
        Ok(Self {
            intent: intent_tx,
            status: status_rx,
            abort,
            thread: Some(thread),
            death: None,
            clock,
        })
    }

    /// Why the driver thread ended without being asked to (it panicked, say),
    /// or `None` while it runs. A dead driver never reconnects: whoever holds
    /// the handle must give up.
    pub fn driver_death(&mut self) -> Option<String> {
        if self.death.is_none() && self.thread.as_ref().is_some_and(|t| t.is_finished()) {
            let why = match self.thread.take().map(JoinHandle::join) {
                Some(Err(panic)) => {
                    let text = panic
                        .downcast_ref::<&str>()
                        .map(|s| (*s).to_string())
                        .or_else(|| panic.downcast_ref::<String>().cloned())
                        .unwrap_or_else(|| "no message".into());
                    format!("the Pioneer driver thread panicked: {text}")
                }
                _ => "the Pioneer driver thread ended".to_string(),
            };
            tracing::error!("{why}");
            self.death = Some(why);
        }
        self.death.clone()
    }

    /// See [`Pioneer::set_motion`]: mm/s and deg/s, renewed at least every
    /// `setpoint_timeout_ms` or the robot stops.
    pub fn set_motion(&self, vel_mm_per_s: f64, rvel_deg_per_s: f64) {
        let at = self.clock.now();
        self.intent.send_modify(|i| {
            i.vel_mm_per_s = vel_mm_per_s;
            i.rvel_deg_per_s = rvel_deg_per_s;
            i.motion_at = Some(at);
        });
    }

    /// See [`Pioneer::enable_motors`].
    pub fn enable_motors(&self, on: bool) {
        self.intent.send_modify(|i| {
            i.motors_on = on;
            i.motors_seq += 1;
        });
    }

    /// The latest status; the link counts as down once the thread is dead
    /// (its last status may still say up).
    pub fn status(&self) -> PioneerStatus {
        let mut status = self.status.borrow().clone();
        if self.death.is_some() || self.thread.as_ref().is_none_or(|t| t.is_finished()) {
            status.link_up = false;
        }
        status
    }

    /// A receiver that wakes on every status change (each SIP).
    pub fn subscribe(&self) -> watch::Receiver<PioneerStatus> {
        self.status.clone()
    }

    /// Waits until a session is open, or `timeout` passes (then the last
    /// connection error, if any, is returned).
    pub async fn wait_for_link(&self, timeout: Duration) -> Result<PioneerStatus, PioneerError> {
        let mut rx = self.status.clone();
        let linked = tokio::time::timeout(timeout, async {
            rx.wait_for(|s| s.link_up).await.map(|s| s.clone())
        })
        .await;
        match linked {
            Ok(Ok(s)) => Ok(s),
            _ => {
                let s = self.status();
                Err(PioneerError::LinkLost {
                    port: "robot".into(),
                    reason: s
                        .last_error
                        .unwrap_or_else(|| format!("not connected after {timeout:?}")),
                })
            }
        }
    }

    /// Stops the robot (VEL 0, RVEL 0, ENABLE 0, CLOSE) and joins the thread
    /// (blocks for about 150 ms; from async code prefer [`Self::shutdown_async`]).
    pub fn shutdown(mut self) -> PioneerStatus {
        self.stop_thread();
        self.status()
    }

    /// [`Self::shutdown`] without blocking the async runtime.
    pub async fn shutdown_async(self) -> PioneerStatus {
        tokio::task::spawn_blocking(move || self.shutdown())
            .await
            .unwrap_or_default()
    }

    fn stop_thread(&mut self) {
        self.intent.send_modify(|i| i.shutdown = true);
        // Cut short a reconnect that is probing for an absent robot.
        self.abort.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::error!("pioneer: driver thread panicked");
            }
        }
    }
}

impl Drop for PioneerHandle {
    fn drop(&mut self) {
        self.stop_thread();
    }
}

fn run(
    mut driver: Pioneer,
    mut intent: watch::Receiver<Intent>,
    status: watch::Sender<PioneerStatus>,
) {
    let mut seen_motion_at = None;
    let mut seen_motors_seq = 0;
    let mut last_error: Option<String> = None;
    loop {
        // A dropped sender (handle gone without shutdown) also stops the robot.
        let closed = intent.has_changed().is_err();
        let want = *intent.borrow_and_update();
        if want.shutdown || closed {
            if let Err(err) = driver.shutdown() {
                tracing::warn!("pioneer: shutdown: {err}");
            }
            status.send_replace(driver.status().clone());
            return;
        }
        if want.motion_at != seen_motion_at {
            if let Some(at) = want.motion_at {
                driver.set_motion_at(want.vel_mm_per_s, want.rvel_deg_per_s, at);
            }
            seen_motion_at = want.motion_at;
        }
        if want.motors_seq != seen_motors_seq {
            driver.enable_motors(want.motors_on);
            seen_motors_seq = want.motors_seq;
        }
        match driver.service(LOOP) {
            Ok(_) => last_error = None,
            Err(err) => {
                let text = err.to_string();
                // Log each distinct failure once, not every retry.
                if last_error.as_deref() != Some(text.as_str()) {
                    tracing::warn!("pioneer: {text}");
                    last_error = Some(text);
                }
            }
        }
        let now = driver.status();
        status.send_if_modified(|s| {
            if s != now {
                *s = now.clone();
                true
            } else {
                false
            }
        });
    }
}
