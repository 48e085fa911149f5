//! The byte transport under the driver and the simulator.
//!
//! [`RobotLink`] is all either side needs from a serial line: timed reads,
//! writes, a baud switch and an input flush. [`SerialLink`] is the real port
//! (`serialport`). The simulated Pioneer (`sf_sim_pioneer`) serves the other
//! end of a pseudo-terminal whose slave side the driver opens with
//! [`SerialLink`] as if it were the robot's serial port.

use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A full-duplex byte link to a robot.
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

#[cfg(test)]
mod tests {
    use super::*;
    use sf_sim_pioneer::pty::open_pty;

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
