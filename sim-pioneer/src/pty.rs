//! The simulated Pioneer's end of a pseudo-terminal: the driver opens the
//! slave side as if it were the robot's serial port (the same `SerialLink`
//! code path as on the robot), the simulator reads and writes the master.

use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::PathBuf;
use std::time::Duration;

use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};

/// Waits up to `timeout` until `fd` is readable; false on timeout.
fn wait_readable(fd: &impl AsFd, timeout: Duration) -> io::Result<bool> {
    let ms = u16::try_from(timeout.as_millis()).unwrap_or(u16::MAX);
    let mut fds = [PollFd::new(fd.as_fd(), PollFlags::POLLIN)];
    match poll(&mut fds, PollTimeout::from(ms)) {
        Ok(0) => Ok(false),
        Ok(_) => Ok(true),
        Err(nix::errno::Errno::EINTR) => Ok(false),
        Err(e) => Err(io::Error::from(e)),
    }
}

/// The master side of a pseudo-terminal: the simulator's serial cable end.
#[derive(Debug)]
pub struct PtyMaster {
    file: File,
    /// Output bytes dropped because nobody was reading the slave side.
    pub overflow_bytes: u64,
}

impl PtyMaster {
    /// Wraps a pty master fd; writes become non-blocking so a client that
    /// stopped reading (a dead process) cannot stall the simulator.
    pub fn new(master: OwnedFd) -> io::Result<Self> {
        fcntl(
            std::os::fd::AsRawFd::as_raw_fd(&master),
            FcntlArg::F_SETFL(OFlag::O_NONBLOCK),
        )
        .map_err(io::Error::from)?;
        Ok(Self {
            file: File::from(master),
            overflow_bytes: 0,
        })
    }
}

impl PtyMaster {
    /// Reads what is available, waiting up to `timeout` for the first byte.
    /// `Ok(0)` means nothing arrived in time.
    pub fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        if !wait_readable(&self.file, timeout)? {
            return Ok(0);
        }
        match self.file.read(buf) {
            Ok(n) => Ok(n),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(0),
            // EIO: no slave open right now; the simulator keeps waiting.
            Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => {
                std::thread::sleep(timeout.min(Duration::from_millis(20)));
                Ok(0)
            }
            Err(e) => Err(e),
        }
    }

    /// Best effort, like a UART: bytes nobody reads are lost, never queued forever.
    pub fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        let mut rest = bytes;
        while !rest.is_empty() {
            match self.file.write(rest) {
                Ok(0) => break,
                Ok(n) => rest = &rest[n..],
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => break,
                Err(e) => return Err(e),
            }
        }
        self.overflow_bytes += rest.len() as u64;
        Ok(())
    }

    /// Discards received bytes not yet read.
    pub fn clear_input(&mut self) -> io::Result<()> {
        let mut scratch = [0u8; 512];
        while self.read_timeout(&mut scratch, Duration::ZERO)? > 0 {}
        Ok(())
    }
}

/// A fresh pseudo-terminal in raw mode: its master and the slave's path.
/// The slave fd is returned too: holding it open keeps the master readable
/// while no client has the port open, as a real cable would.
pub fn open_pty() -> io::Result<(PtyMaster, OwnedFd, PathBuf)> {
    use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
    let pty = nix::pty::openpty(None, None).map_err(io::Error::from)?;
    let mut t = tcgetattr(&pty.slave).map_err(io::Error::from)?;
    cfmakeraw(&mut t);
    tcsetattr(&pty.slave, SetArg::TCSANOW, &t).map_err(io::Error::from)?;
    let path = nix::unistd::ttyname(&pty.slave).map_err(io::Error::from)?;
    Ok((PtyMaster::new(pty.master)?, pty.slave, path))
}
