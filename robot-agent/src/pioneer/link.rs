//! The byte transport under the driver and the simulator.
//!
//! [`RobotLink`] is all either side needs from a serial line: timed reads,
//! writes, a baud switch and an input flush. [`SerialLink`] is the real port
//! (`serialport`); [`PtyMaster`] is the simulator's end of a pseudo-terminal
//! whose slave side a driver opens as if it were the robot's serial port.

use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::time::Duration;

use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};

/// A full-duplex byte link to a robot (or, for the simulator, to a client).
pub trait RobotLink: Send {
    /// Reads what is available, waiting up to `timeout` for the first byte.
    /// `Ok(0)` means nothing arrived in time.
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize>;
    /// Writes all of `bytes`.
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// Switches the line speed (a no-op where speed has no meaning).
    fn set_baud(&mut self, baud: u32) -> io::Result<()>;
    /// Discards received bytes not yet read.
    fn clear_input(&mut self) -> io::Result<()>;
}

/// Opens a link at a given baud; the driver reopens after a lost port.
pub trait LinkOpener: Send {
    /// Opens the port.
    fn open(&mut self, baud: u32) -> io::Result<Box<dyn RobotLink>>;
    /// What is being opened, for messages.
    fn describe(&self) -> String;
}

/// A real serial port, 8N1, raw, no flow control.
#[derive(Debug)]
pub struct SerialLink {
    port: serialport::TTYPort,
}

impl SerialLink {
    /// Opens `path` at `baud`.
    pub fn open(path: &Path, baud: u32) -> io::Result<Self> {
        let port = serialport::new(path.to_string_lossy(), baud)
            .timeout(Duration::from_millis(100))
            // Non-exclusive: TIOCEXCL would outlive our close on a pty whose
            // other end keeps it open, locking out the next (non-root) client.
            .exclusive(false)
            .open_native()
            .map_err(|e| io::Error::other(format!("cannot open {}: {e}", path.display())))?;
        Ok(Self { port })
    }
}

impl RobotLink for SerialLink {
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        use serialport::SerialPort as _;
        self.port
            .set_timeout(timeout.max(Duration::from_millis(1)))
            .map_err(io::Error::other)?;
        match self.port.read(buf) {
            Ok(0) => Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "serial port closed",
            )),
            Ok(n) => Ok(n),
            Err(e) if e.kind() == io::ErrorKind::TimedOut => Ok(0),
            Err(e) => Err(e),
        }
    }

    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        Write::write_all(&mut self.port, bytes)?;
        self.port.flush()
    }

    fn set_baud(&mut self, baud: u32) -> io::Result<()> {
        use serialport::SerialPort as _;
        self.port.set_baud_rate(baud).map_err(io::Error::other)
    }

    fn clear_input(&mut self) -> io::Result<()> {
        use serialport::SerialPort as _;
        self.port
            .clear(serialport::ClearBuffer::Input)
            .map_err(io::Error::other)
    }
}

/// Opens a serial device path (a real port or a simulator's pty symlink).
#[derive(Debug, Clone)]
pub struct SerialOpener {
    /// Device path.
    pub path: PathBuf,
}

impl LinkOpener for SerialOpener {
    fn open(&mut self, baud: u32) -> io::Result<Box<dyn RobotLink>> {
        Ok(Box::new(SerialLink::open(&self.path, baud)?))
    }
    fn describe(&self) -> String {
        self.path.display().to_string()
    }
}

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

impl RobotLink for PtyMaster {
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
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
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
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

    fn set_baud(&mut self, _baud: u32) -> io::Result<()> {
        Ok(())
    }

    fn clear_input(&mut self) -> io::Result<()> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serial_link_talks_through_a_pty() {
        let (mut master, _slave, path) = open_pty().unwrap();
        let mut link = SerialLink::open(&path, 9600).unwrap();
        link.write_all(b"\xFA\xFB\x03\x00\x00\x00").unwrap();
        let mut buf = [0u8; 16];
        let mut got = Vec::new();
        while got.len() < 6 {
            let n = master
                .read_timeout(&mut buf, Duration::from_secs(5))
                .unwrap();
            assert!(n > 0, "nothing arrived");
            got.extend_from_slice(&buf[..n]);
        }
        assert_eq!(got, b"\xFA\xFB\x03\x00\x00\x00");
        master.write_all(b"hello").unwrap();
        let n = link.read_timeout(&mut buf, Duration::from_secs(5)).unwrap();
        assert_eq!(&buf[..n], &b"hello"[..n]);
        assert_eq!(
            link.read_timeout(&mut buf, Duration::from_millis(20))
                .unwrap(),
            0
        );
        link.set_baud(38400).unwrap();
    }

    #[test]
    fn missing_port_is_an_error_not_a_panic() {
        let err = SerialLink::open(Path::new("/nonexistent/ttyP3"), 9600).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/ttyP3"), "{err}");
    }
}
