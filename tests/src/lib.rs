//! Helpers for the end-to-end tests: locating the workspace's binaries and
//! the real test images that `deploy/setup.sh` installs, and child processes
//! that cannot outlive a failed test.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

pub use sf_shared::test_support::{
    missing_files, require_file, require_inputs, workspace_root, SETUP,
};

/// Debian's opencv-doc sample data (real images and video).
pub const OPENCV_SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

/// The real backdrop the server tests composite people onto (opencv-doc).
pub const BACKGROUND: &str = "/usr/share/doc/opencv-doc/examples/data/building.jpg";

/// What a test that runs the real network on composited real people needs
/// and lacks: the model, ONNX Runtime's path, the person photo and
/// [`BACKGROUND`]. Such a test calls [`require_inputs`] with these: a
/// failure in CI (and under `deploy/test.sh`), a loud skip otherwise.
pub fn missing_model_inputs() -> Vec<PathBuf> {
    let root = workspace_root();
    [
        root.join("models/openpose-mobilenet-thin.onnx"),
        root.join("models/onnxruntime.path"),
        root.join("test-data/bus.jpg"),
        PathBuf::from(BACKGROUND),
    ]
    .into_iter()
    .filter(|p| !p.is_file())
    .collect()
}

/// A spawned process that is killed and reaped when dropped, so a failing
/// test leaves no server or router behind.
#[derive(Debug)]
pub struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A real test image: from opencv-doc, or from the project's git-ignored
/// `test-data/` that setup fills. Panics with a message naming the setup
/// step when it is missing, so a test never silently passes without data.
pub fn real_image(name: &str) -> PathBuf {
    let candidates = [
        Path::new(OPENCV_SAMPLES).join(name),
        workspace_root().join("test-data").join(name),
    ];
    for candidate in &candidates {
        if candidate.is_file() {
            return candidate.clone();
        }
    }
    panic!(
        "test image {name} not found in {candidates:?}: run `bash deploy/setup.sh` (it installs opencv-doc and test-data/)"
    );
}

/// Path of a binary built from this workspace, in the same profile as the test.
pub fn workspace_binary(name: &str) -> PathBuf {
    // Integration tests live in target/<profile>/deps; binaries one level up.
    let exe = std::env::current_exe().unwrap_or_default();
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_default();
    dir.join(name)
}

/// The `perception-server` binary for a test that runs the real network:
/// `None` (after [`require_inputs`]'s SKIP line) when the model inputs are
/// missing; panics when the binary is not built.
pub fn server_binary(test: &str) -> Option<PathBuf> {
    let missing: Vec<String> = missing_model_inputs()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    if !require_inputs(test, &missing, SETUP) {
        return None;
    }
    let bin = workspace_binary("perception-server");
    assert!(
        bin.is_file(),
        "{} missing: build the workspace binaries first (`cargo build --workspace --bins`; deploy/test.sh does)",
        bin.display()
    );
    Some(bin)
}

/// A zenoh endpoint on a free loopback port: `tcp/127.0.0.1:<port>`.
pub fn loopback_endpoint() -> String {
    let port = sf_shared::session::free_loopback_port().expect("free port");
    format!("tcp/127.0.0.1:{port}")
}

/// One `perception-server run` process of a test: its config and log in
/// the test's folder, killed when dropped.
#[derive(Debug)]
pub struct ServerFixture {
    /// The process.
    pub process: KillOnDrop,
    /// Its config file.
    pub config: PathBuf,
    /// Its log (stderr, `RUST_LOG=info`).
    pub log_path: PathBuf,
}

impl ServerFixture {
    /// Writes `config_toml` to `<dir>/<name>.toml` and runs `bin run
    /// --config` on it with `args` and `envs`, logging to `<dir>/<name>.log`.
    pub fn start(
        bin: &Path,
        dir: &Path,
        name: &str,
        config_toml: &str,
        args: &[&str],
        envs: &[(&str, &str)],
    ) -> Self {
        let config = dir.join(format!("{name}.toml"));
        std::fs::write(&config, config_toml)
            .unwrap_or_else(|e| panic!("writing {}: {e}", config.display()));
        let log_path = dir.join(format!("{name}.log"));
        let log = std::fs::File::create(&log_path)
            .unwrap_or_else(|e| panic!("creating {}: {e}", log_path.display()));
        let child = Command::new(bin)
            .args(["run", "--config"])
            .arg(&config)
            .args(args)
            .env("RUST_LOG", "info")
            .envs(envs.iter().copied())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", bin.display()));
        Self {
            process: KillOnDrop(child),
            config,
            log_path,
        }
    }

    /// What it has logged so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log_path).unwrap_or_default()
    }

    /// [`ServerFixture::log`] as a closure that does not borrow the fixture
    /// (for assertion messages while the process is waited on).
    pub fn log_reader(&self) -> impl Fn() -> String + Clone {
        let path = self.log_path.clone();
        move || std::fs::read_to_string(&path).unwrap_or_default()
    }
}

/// Live liveliness tokens on `key` (a wildcard counts each).
pub async fn live_tokens(session: &zenoh::Session, key: &str) -> usize {
    let Ok(replies) = session
        .liveliness()
        .get(key)
        .timeout(Duration::from_secs(2))
        .await
    else {
        return 0;
    };
    let mut alive = 0;
    while let Ok(reply) = replies.recv_async().await {
        alive += usize::from(reply.result().is_ok());
    }
    alive
}

/// Waits until `key` has at least `count` live tokens; panics after
/// `within` with `log()` (the server's log) in the message.
pub async fn wait_for_tokens(
    session: &zenoh::Session,
    key: &str,
    count: usize,
    within: Duration,
    log: impl Fn() -> String,
) {
    let deadline = sf_shared::monotonic_now() + within;
    while live_tokens(session, key).await < count {
        assert!(
            sf_shared::monotonic_now() < deadline,
            "fewer than {count} liveliness tokens on {key} after {within:?}; the server's log:\n{}",
            log()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Plausible messages of every stream kind, for the tap tests that check a
/// generic tool (zenoh-cli, the REST plugin) reads each one.
pub mod tap_samples {
    use sf_shared::keys::RobotKeys;
    use sf_shared::publish::StreamPublisher;
    use sf_shared::wire::{
        CameraSettings, Command, CommandAction, RangeMethod, RobotStatus, StageTimings,
        StereoFrame, StereoImages, TargetEstimate, Telemetry, TrackState,
    };

    /// One publisher for each of a robot's five streams that have a JSON
    /// mirror, so a tap test can put one sample on every stream a round.
    #[allow(
        missing_debug_implementations,
        reason = "zenoh's publishers are not Debug"
    )]
    pub struct RobotStreams {
        robot_id: String,
        operator: String,
        stereo: StreamPublisher<StereoFrame>,
        target: StreamPublisher<TargetEstimate>,
        status: StreamPublisher<RobotStatus>,
        cmd: StreamPublisher<Command>,
        telemetry: StreamPublisher<Telemetry>,
    }

    impl RobotStreams {
        /// Declares the streams of `robot_id`; commands carry `operator`.
        pub async fn declare(
            session: &zenoh::Session,
            robot_id: &str,
            operator: &str,
        ) -> anyhow::Result<Self> {
            use anyhow::Context as _;
            let keys = RobotKeys::new(robot_id).context("robot id")?;
            let telemetry_key = keys.telemetry("robot-agent").context("telemetry key")?;
            Ok(Self {
                robot_id: robot_id.into(),
                operator: operator.into(),
                stereo: StreamPublisher::declare(session, &keys.stereo())
                    .await
                    .context("stereo stream")?,
                target: StreamPublisher::declare(session, &keys.target())
                    .await
                    .context("target stream")?,
                status: StreamPublisher::declare(session, &keys.status())
                    .await
                    .context("status stream")?,
                cmd: StreamPublisher::declare(session, &keys.cmd())
                    .await
                    .context("cmd stream")?,
                telemetry: StreamPublisher::declare(session, &telemetry_key)
                    .await
                    .context("telemetry stream")?,
            })
        }

        /// Puts round `sequence` on every stream: a frame of
        /// `left_bytes`/`right_bytes`, an estimate, a status, a
        /// `StartFollowing` command and the agent's telemetry.
        pub async fn publish_round(
            &mut self,
            sequence: u64,
            left_bytes: usize,
            right_bytes: usize,
        ) -> anyhow::Result<()> {
            use anyhow::Context as _;
            let robot = self.robot_id.as_str();
            self.stereo
                .put(&frame(robot, sequence, left_bytes, right_bytes))
                .await
                .context("put frame")?;
            self.target
                .put(&estimate(robot, sequence))
                .await
                .context("put target")?;
            self.status
                .put(&status(robot))
                .await
                .context("put status")?;
            self.cmd
                .put(&Command {
                    robot_id: robot.into(),
                    operator: self.operator.clone(),
                    issued_ns: sequence,
                    action: CommandAction::StartFollowing,
                })
                .await
                .context("put cmd")?;
            self.telemetry
                .put(&Telemetry {
                    node: "robot-agent".into(),
                    robot_id: robot.into(),
                    stamp_ns: sequence,
                    counters: [("frames_sent".to_string(), sequence)].into(),
                    gauges: [("frame_rate_hz".to_string(), 15.0)].into(),
                })
                .await
                .context("put telemetry")?;
            Ok(())
        }
    }

    /// A stereo frame whose "JPEGs" are a JPEG start marker followed by
    /// filler, `left_bytes`/`right_bytes` long in all.
    pub fn frame(
        robot_id: &str,
        sequence: u64,
        left_bytes: usize,
        right_bytes: usize,
    ) -> StereoFrame {
        let fake_jpeg = |fill: u8, bytes: usize| {
            let mut jpeg = vec![0xFF, 0xD8, 0xFF, 0xE0];
            jpeg.resize(bytes.max(jpeg.len()), fill);
            jpeg
        };
        StereoFrame {
            robot_id: robot_id.into(),
            run_id: 1,
            sequence,
            left_capture_ns: 1_700_000_000_000_000_000 + sequence,
            right_capture_ns: 1_700_000_000_000_400_000 + sequence,
            camera: CameraSettings {
                width_px: 640,
                height_px: 480,
                frame_rate_hz: 15.0,
                jpeg_quality: 80,
                exposure: None,
            },
            images: StereoImages::Pair {
                left_jpeg: fake_jpeg(0x5A, left_bytes),
                right_jpeg: fake_jpeg(0xA5, right_bytes),
            },
        }
    }

    /// A tracking estimate at 2.25 m, -0.125 rad.
    pub fn estimate(robot_id: &str, sequence: u64) -> TargetEstimate {
        TargetEstimate {
            robot_id: robot_id.into(),
            run_id: 1,
            frame_sequence: sequence,
            capture_ns: 1,
            state: TrackState::Tracking,
            range_m: 2.25,
            bearing_rad: -0.125,
            sigma_range_m: 0.05,
            sigma_bearing_rad: 0.01,
            similarity: 0.9,
            ambiguous: false,
            range_method: RangeMethod::Centre,
            timings: StageTimings::default(),
        }
    }

    /// A following robot's status (the one fixture, shared with the
    /// recording and report tests).
    pub use sf_shared::test_support::robot_status as status;
}
