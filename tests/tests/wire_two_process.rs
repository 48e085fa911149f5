//! Two processes over zenoh on loopback: a publisher process sends corrupt
//! payloads and then a `StereoFrame` built from a real stereo pair; the
//! `robot-agent tap` process must report each corruption with its typed error,
//! keep running, and receive the frame intact (both JPEGs' fingerprints match).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use e2e_tests::{real_image, workspace_binary, KillOnDrop};

/// The tap's fingerprint of an image, as it prints it.
fn fnv1a(bytes: &[u8]) -> String {
    format!("{:016x}", sf_shared::fnv1a(bytes))
}

/// Lines of a child's stream, readable with a timeout.
fn lines_of(stream: impl std::io::Read + Send + 'static) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::sync_channel(64);
    std::thread::Builder::new()
        .name("child-lines".into())
        .spawn(move || {
            for line in BufReader::new(stream).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        })
        .expect("spawn reader thread");
    rx
}

#[test]
fn corrupt_payloads_are_reported_and_a_real_frame_arrives_intact() {
    let tap_bin = workspace_binary("robot-agent");
    assert!(
        tap_bin.is_file(),
        "{} missing: build the workspace binaries first (`cargo build --workspace --bins`; deploy/test.sh does)",
        tap_bin.display()
    );
    let left = real_image("left01.jpg");
    let right = real_image("right01.jpg");
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");

    let mut tap = KillOnDrop(
        Command::new(&tap_bin)
            .args(["tap", "follow/**", "--listen", &endpoint, "--count", "5"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start robot-agent tap"),
    );
    let stdout = lines_of(tap.0.stdout.take().expect("tap stdout"));
    let stderr = lines_of(tap.0.stderr.take().expect("tap stderr"));
    let ready = stderr
        .recv_timeout(Duration::from_secs(60))
        .expect("tap did not report its subscription within 60 s");
    assert!(
        ready.contains("subscribed"),
        "unexpected tap stderr: {ready}"
    );

    let status = Command::new(env!("CARGO_BIN_EXE_frame-publisher"))
        .args([
            "--connect",
            &endpoint,
            "--robot",
            "r1",
            "--garbage",
            "truncated,foreign,version,trailing",
        ])
        .arg("--left")
        .arg(&left)
        .arg("--right")
        .arg(&right)
        .status()
        .expect("run frame-publisher");
    assert!(status.success(), "frame-publisher failed: {status}");

    let mut lines = Vec::new();
    for _ in 0..5 {
        let line = stdout
            .recv_timeout(Duration::from_secs(30))
            .unwrap_or_else(|_| panic!("tap printed only {} lines: {lines:#?}", lines.len()));
        lines.push(serde_json::from_str::<serde_json::Value>(&line).expect("tap prints JSON"));
    }
    let errors: Vec<&str> = lines[..4]
        .iter()
        .map(|l| {
            l["error"]
                .as_str()
                .unwrap_or_else(|| panic!("expected an error: {l}"))
        })
        .collect();
    assert!(errors[0].contains("truncated"), "{}", errors[0]);
    assert!(errors[1].contains("foreign payload"), "{}", errors[1]);
    assert!(
        errors[2].contains("schema version mismatch"),
        "{}",
        errors[2]
    );
    assert!(errors[3].contains("trailing bytes"), "{}", errors[3]);

    let frame = &lines[4];
    assert_eq!(frame["key"], "follow/r1/stereo");
    assert_eq!(
        frame["encoding"],
        sf_shared::wire::MessageKind::StereoFrame.encoding()
    );
    let message = &frame["message"];
    assert_eq!(message["kind"], "StereoFrame");
    let left_bytes = std::fs::read(&left).expect("read left");
    let right_bytes = std::fs::read(&right).expect("read right");
    assert_eq!(message["left_jpeg_bytes"], left_bytes.len());
    assert_eq!(message["right_jpeg_bytes"], right_bytes.len());
    assert_eq!(message["left_jpeg_fnv1a"], fnv1a(&left_bytes));
    assert_eq!(message["right_jpeg_fnv1a"], fnv1a(&right_bytes));

    // The tap kept running through four bad payloads and exits cleanly after --count.
    let exit = tap.0.wait().expect("wait for tap");
    assert!(exit.success(), "tap exited with {exit}");
}
