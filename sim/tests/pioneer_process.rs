//! The `sf-sim pioneer` process: it prints its pty and link, a driver gets
//! SIPs through the link, SIGTERM ends it cleanly with its summary and the
//! link removed.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::io::{BufRead as _, BufReader, Read as _};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use robot_agent::pioneer::{Pioneer, PioneerConfig, SerialOpener};

#[test]
fn pioneer_on_a_link_serves_a_driver_and_exits_on_sigterm() {
    let dir = tempfile::tempdir().expect("temp dir");
    let link = dir.path().join("pioneer.tty");
    let mut child = Command::new(env!("CARGO_BIN_EXE_sf-sim"))
        .args(["pioneer", "--status-every", "0s", "--link"])
        .arg(&link)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn sf-sim pioneer");
    let mut out = BufReader::new(child.stdout.take().expect("stdout"));
    let mut first = String::new();
    out.read_line(&mut first)
        .expect("the simulator prints its pty");
    assert!(
        first.starts_with("sf-sim pioneer: ")
            && first.contains("/dev/pts/")
            && first.contains("pioneer.tty"),
        "{first}"
    );
    assert!(link.exists());

    let cfg = PioneerConfig {
        port: link.clone(),
        ..PioneerConfig::default()
    };
    let mut driver = Pioneer::connect(Box::new(SerialOpener { path: link.clone() }), &cfg)
        .expect("the driver connects through the link");
    let end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < end {
        driver
            .service(Duration::from_millis(20))
            .expect("service the link");
    }
    assert!(driver.status().sips > 5, "{:?}", driver.status());
    drop(driver);

    kill(
        Pid::from_raw(i32::try_from(child.id()).expect("pid fits")),
        Signal::SIGTERM,
    )
    .expect("SIGTERM");
    let status = child.wait().expect("wait");
    assert!(status.success(), "sf-sim pioneer: {status}");
    let mut rest = String::new();
    let _ = out.read_to_string(&mut rest);
    assert!(
        rest.contains("exiting") && rest.contains("sessions=1"),
        "{rest}"
    );
    assert!(!link.exists(), "the link was left behind");
}
