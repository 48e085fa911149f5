//! `sf-sim run` ends on Ctrl-C (SIGINT) as it does at its backstop: the
//! robot is stopped, the summary printed and the recording finished. (It
//! used to die of the signal, its MCAP file without a summary: nothing
//! listened for SIGINT.)
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use sf_shared::test_support::workspace_root;

#[test]
fn sigint_ends_a_run_with_its_recording_finished() {
    let dir = tempfile::tempdir().expect("temp dir");
    let recording = dir.path().join("run.mcap");
    // A real-time run of a shipped 24 s scenario, no perception server.
    let mut child = Command::new(env!("CARGO_BIN_EXE_sf-sim"))
        .args(["run", "--scenario"])
        .arg(workspace_root().join("deploy/scenarios/crossing.toml"))
        .arg("--record")
        .arg(&recording)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn sf-sim run");
    std::thread::sleep(Duration::from_secs(4));
    assert!(
        child.try_wait().expect("poll").is_none(),
        "sf-sim run ended before the signal"
    );
    let pid = Pid::from_raw(i32::try_from(child.id()).expect("pid"));
    kill(pid, Signal::SIGINT).expect("SIGINT");
    let signalled = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("poll") {
            break status;
        }
        if signalled.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("sf-sim run still running 10 s after SIGINT");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().expect("stderr"), &mut stderr)
        .expect("stderr");
    assert!(status.success(), "{status}\n{stderr}");
    assert!(stderr.contains("sf-sim run: stopped in"), "{stderr}");
    // A finished MCAP file ends with the magic after its footer; every
    // message in it reads back.
    let bytes = std::fs::read(&recording).expect("recording");
    assert!(bytes.ends_with(b"\x89MCAP0\r\n"), "recording not finished");
    let entries = sf_recording::Recording::open(&recording)
        .expect("open")
        .entries()
        .expect("entries");
    let mut read = 0;
    for entry in entries {
        entry.expect("a message");
        read += 1;
    }
    assert!(read > 0, "an empty recording");
}
