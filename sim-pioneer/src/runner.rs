//! Runs a [`SimRobot`] on the master side of a pseudo-terminal
//! ([`PtyMaster`]) whose slave a driver opens, against a [`SimClock`]: the
//! wall clock unless someone pauses it (lock-step simulation).
//!
//! While the clock is paused the robot does not move, but it keeps sending
//! SIPs of its frozen state at its SIP period of wall time, so a driver on
//! the wall clock (another process) does not take a long pause for a lost
//! link. With a time scale the loop wakes that much more often, so SIPs and
//! physics keep their virtual timing.

use std::io;
use std::os::fd::OwnedFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::clock::SimClock;
use super::pty::{open_pty, PtyMaster};
use super::robot::{SimConfig, SimRobot, SimSnapshot};

/// Shared access to a running simulator's robot.
#[derive(Debug, Clone)]
pub struct SimHandle {
    robot: Arc<Mutex<SimRobot>>,
}

impl SimHandle {
    /// Locks the robot to inspect it or change its faults.
    pub fn lock(&self) -> MutexGuard<'_, SimRobot> {
        // A panic in the sim thread poisons the lock; the state is still usable.
        self.robot.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// What can be observed now.
    pub fn snapshot(&self) -> SimSnapshot {
        self.lock().snapshot()
    }
}

/// A simulator thread serving one link.
#[derive(Debug)]
pub struct SimRunner {
    handle: SimHandle,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<io::Result<()>>>,
}

/// How often the loop wakes without input: the physics and SIP clock.
const TICK: Duration = Duration::from_millis(5);

impl SimRunner {
    /// Starts serving `link` with a robot built from `cfg`, on the wall clock.
    pub fn spawn(cfg: SimConfig, link: PtyMaster) -> io::Result<Self> {
        Self::spawn_with_clock(cfg, link, SimClock::new())
    }

    /// Starts serving `link` with a robot built from `cfg`, its physics and
    /// SIP schedule on `clock`.
    pub fn spawn_with_clock(cfg: SimConfig, link: PtyMaster, clock: SimClock) -> io::Result<Self> {
        let handle = SimHandle {
            robot: Arc::new(Mutex::new(SimRobot::new(cfg))),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let handle = handle.clone();
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("sim-pioneer".into())
                .spawn(move || serve(&handle, link, &stop, &clock))?
        };
        Ok(Self {
            handle,
            stop,
            thread: Some(thread),
        })
    }

    /// The robot.
    pub fn handle(&self) -> &SimHandle {
        &self.handle
    }

    /// Stops the thread; returns the error that ended it early, if any.
    pub fn stop(mut self) -> io::Result<()> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> io::Result<()> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take() {
            Some(t) => t
                .join()
                .unwrap_or_else(|_| Err(io::Error::other("simulator thread panicked"))),
            None => Ok(()),
        }
    }
}

impl Drop for SimRunner {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

fn serve(
    handle: &SimHandle,
    mut link: PtyMaster,
    stop: &AtomicBool,
    clock: &SimClock,
) -> io::Result<()> {
    let mut buf = [0u8; 1024];
    // Wall instant of the next SIP of the frozen state while paused.
    let mut held_sip_due: Option<Instant> = None;
    while !stop.load(Ordering::SeqCst) {
        let n = link.read_timeout(&mut buf, clock.wall_span(TICK))?;
        let out = {
            let mut robot = handle.lock();
            let now = clock.elapsed();
            if n > 0 {
                robot.receive(now, &buf[..n]);
            } else {
                robot.advance(now);
            }
            if clock.is_paused() {
                let period = robot.config().sip_period;
                let wall = sf_shared::monotonic_now();
                let due = *held_sip_due.get_or_insert(wall + period);
                if wall >= due {
                    robot.emit_held_sip();
                    // Behind by more than a period (a busy machine): no burst.
                    let next = due + period;
                    held_sip_due = Some(if next <= wall { wall + period } else { next });
                }
            } else {
                held_sip_due = None;
            }
            robot.take_output()
        };
        if !out.is_empty() {
            link.write_all(&out)?;
        }
    }
    Ok(())
}

/// A simulated Pioneer on a pseudo-terminal, optionally behind a symlink.
#[derive(Debug)]
pub struct PtySim {
    runner: SimRunner,
    slave_path: PathBuf,
    link_path: Option<PathBuf>,
    _slave: OwnedFd,
}

impl PtySim {
    /// Opens a pty, starts the robot on its master side and, when `link` is
    /// given, points that symlink at the slave (replacing a stale one).
    pub fn spawn(cfg: SimConfig, link: Option<&Path>) -> io::Result<Self> {
        Self::spawn_with_clock(cfg, link, SimClock::new())
    }

    /// [`Self::spawn`], the robot's physics and SIPs on `clock`.
    pub fn spawn_with_clock(
        cfg: SimConfig,
        link: Option<&Path>,
        clock: SimClock,
    ) -> io::Result<Self> {
        let (master, slave, slave_path) = open_pty()?;
        if let Some(link) = link {
            match std::fs::symlink_metadata(link) {
                Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)?,
                Ok(_) => {
                    return Err(io::Error::new(
                        io::ErrorKind::AlreadyExists,
                        format!("{} exists and is not a symlink", link.display()),
                    ))
                }
                Err(_) => {}
            }
            std::os::unix::fs::symlink(&slave_path, link)?;
        }
        let runner = SimRunner::spawn_with_clock(cfg, master, clock)?;
        Ok(Self {
            runner,
            slave_path,
            link_path: link.map(Path::to_path_buf),
            _slave: slave,
        })
    }

    /// The pty slave device a driver opens.
    pub fn slave_path(&self) -> &Path {
        &self.slave_path
    }

    /// The robot.
    pub fn handle(&self) -> &SimHandle {
        self.runner.handle()
    }
}

impl Drop for PtySim {
    fn drop(&mut self) {
        if let Some(link) = &self.link_path {
            let _ = std::fs::remove_file(link);
        }
    }
}
