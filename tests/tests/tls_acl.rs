//! The secure deployment (deploy/zenoh/secure/*.json5) on loopback: a router
//! with mutual TLS and access control, the robot, the perception server and
//! an operator as its clients, each with its certificate from
//! deploy/tls/make-certs.sh (run at test time into a temp dir).
//!
//! While the authorised nodes exchange frames, targets and commands, a
//! client with a certificate our CA signed for another common name
//! (`intruder`) publishes commands and subscribes to everything; it must
//! receive nothing and none of its commands may reach the robot. The robot
//! must not be able to spoof targets, and a client without a certificate must
//! not even connect. Only the paths and the port of the shipped files are
//! replaced, so this tests the files operators deploy.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use e2e_tests::workspace_root;
use sf_shared::keys::RobotKeys;
use sf_shared::publish::StreamPublisher;
use sf_shared::wire::{
    self, CameraSettings, Command as RobotCommand, CommandAction, RangeMethod, StageTimings,
    StereoFrame, StereoImages, TargetEstimate, TrackState,
};

/// Robot A: the one whose certificate tries to act as robot B.
const ROBOT: &str = "tls-r1";
/// Robot B.
const OTHER_ROBOT: &str = "tls-r2";
/// `jpeg_quality` of the frames robot A forges for robot B.
const FORGED_QUALITY: u8 = 13;
const DEADLINE: Duration = Duration::from_secs(30);

/// A private directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> Self {
        let path = std::env::temp_dir().join(format!(
            "sf-tls-acl-{}-{}",
            std::process::id(),
            sf_shared::unix_time_ns()
        ));
        std::fs::create_dir_all(&path).expect("create temp dir");
        Self(path)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Makes the certificates `names` with a new CA in `dir`, or `None` (and a
/// loud SKIP) without openssl.
fn make_certs(dir: &Path, names: &[&str]) -> Option<()> {
    if Command::new("openssl").arg("version").output().is_err() {
        eprintln!("SKIP: openssl CLI not installed (apt-get install openssl)");
        return None;
    }
    let script = workspace_root().join("deploy/tls/make-certs.sh");
    let output = Command::new("bash")
        .arg(&script)
        .arg(dir)
        .args(names)
        .output()
        .expect("run make-certs.sh");
    assert!(
        output.status.success(),
        "make-certs.sh failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    Some(())
}

/// The secure router config make-acl.sh writes for the two test robots.
fn generated_router_config(dir: &Path) -> zenoh::Config {
    let path = dir.join("router.json5");
    let script = workspace_root().join("deploy/zenoh/secure/make-acl.sh");
    let output = Command::new("bash")
        .arg(&script)
        .arg("-o")
        .arg(&path)
        .args([ROBOT, OTHER_ROBOT])
        .output()
        .expect("run make-acl.sh");
    assert!(
        output.status.success(),
        "make-acl.sh failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    zenoh::Config::from_file(&path)
        .unwrap_or_else(|e| panic!("make-acl.sh wrote an invalid zenoh 1.10 config: {e}"))
}

fn robot_cn(robot: &str) -> String {
    format!("robot-agent-{robot}")
}

fn secure_config(name: &str) -> zenoh::Config {
    let path = workspace_root().join("deploy/zenoh/secure").join(name);
    zenoh::Config::from_file(&path)
        .unwrap_or_else(|e| panic!("{} is not a valid zenoh 1.10 config: {e}", path.display()))
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) {
    config
        .insert_json5(key, value)
        .unwrap_or_else(|e| panic!("{key} = {value}: {e}"));
}

fn quoted(path: &Path) -> String {
    serde_json::to_string(&path.to_string_lossy()).expect("path as JSON")
}

fn router_config(dir: &Path, certs: &Path, port: u16) -> zenoh::Config {
    let mut config = generated_router_config(dir);
    set(
        &mut config,
        "listen/endpoints",
        &format!(r#"["tls/127.0.0.1:{port}"]"#),
    );
    let tls = "transport/link/tls";
    set(
        &mut config,
        &format!("{tls}/root_ca_certificate"),
        &quoted(&certs.join("ca.pem")),
    );
    set(
        &mut config,
        &format!("{tls}/listen_certificate"),
        &quoted(&certs.join("router.pem")),
    );
    set(
        &mut config,
        &format!("{tls}/listen_private_key"),
        &quoted(&certs.join("router.key")),
    );
    config
}

/// A client from the shipped `file`, presenting `cn`'s certificate (or none).
fn client_config(file: &str, certs: &Path, cn: Option<&str>, port: u16) -> zenoh::Config {
    let mut config = secure_config(file);
    // `localhost` is in the router certificate, so name verification stays on.
    set(
        &mut config,
        "connect/endpoints",
        &format!(r#"["tls/localhost:{port}"]"#),
    );
    let tls = "transport/link/tls";
    set(
        &mut config,
        &format!("{tls}/root_ca_certificate"),
        &quoted(&certs.join("ca.pem")),
    );
    let (cert, key) = match cn {
        Some(cn) => (
            quoted(&certs.join(format!("{cn}.pem"))),
            quoted(&certs.join(format!("{cn}.key"))),
        ),
        None => {
            // A plain TLS client: trusts our CA, presents nothing.
            set(&mut config, &format!("{tls}/enable_mtls"), "false");
            ("null".to_string(), "null".to_string())
        }
    };
    set(&mut config, &format!("{tls}/connect_certificate"), &cert);
    set(&mut config, &format!("{tls}/connect_private_key"), &key);
    config
}

fn frame(robot: &str, sequence: u64, jpeg_quality: u8) -> StereoFrame {
    StereoFrame {
        robot_id: robot.into(),
        sequence,
        left_capture_ns: sequence,
        right_capture_ns: sequence,
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 20.0,
            jpeg_quality,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg: [&[0xFF, 0xD8][..], &[0x11; 1000]].concat(),
            right_jpeg: [&[0xFF, 0xD8][..], &[0x22; 1000]].concat(),
        },
    }
}
        run_id: 1,

fn target(robot: &str, sequence: u64, similarity: f64) -> TargetEstimate {
    TargetEstimate {
        robot_id: robot.into(),
        frame_sequence: sequence,
        capture_ns: sequence,
        state: TrackState::Tracking,
        range_m: 2.0,
        bearing_rad: 0.0,
        sigma_range_m: 0.1,
        sigma_bearing_rad: 0.01,
        // Marks who sent it: 1.0 the server, 0.0 the robot's spoof.
        similarity,
        ambiguous: false,
        range_method: RangeMethod::Centre,
        timings: StageTimings::default(),
    }
}

fn command(robot: &str, operator: &str, issued_ns: u64) -> RobotCommand {
        run_id: 1,
    RobotCommand {
        robot_id: robot.into(),
        operator: operator.into(),
        issued_ns,
        action: CommandAction::EStop,
    }
}

/// Counts samples on `key` whose decoded message satisfies `count_it`.
async fn count<M: wire::WireMessage + Send + 'static>(
    session: &zenoh::Session,
    key: &str,
    count_it: impl Fn(&M) -> bool + Send + 'static,
) -> (Arc<AtomicU64>, tokio::task::JoinHandle<()>) {
    let subscriber = session
        .declare_subscriber(key.to_string())
        .await
        .unwrap_or_else(|e| panic!("subscribe {key}: {e}"));
    let counter = Arc::new(AtomicU64::new(0));
    let task_counter = Arc::clone(&counter);
    let task = tokio::spawn(async move {
        while let Ok(sample) = subscriber.recv_async().await {
            if wire::decode::<M>(&sample.payload().to_bytes()).is_ok_and(|m| count_it(&m)) {
                task_counter.fetch_add(1, Ordering::Relaxed);
            }
        }
    });
    (counter, task)
}

/// Waits until `counter` moves past `before` (one more message arrived).
async fn arrives(counter: &AtomicU64, before: u64, what: &str) {
    let start = Instant::now();
    while counter.load(Ordering::Relaxed) == before {
        assert!(start.elapsed() < DEADLINE, "{what} lost");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn drain(
    subscriber: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
) -> Vec<String> {
    let mut keys = Vec::new();
    while let Ok(Some(sample)) = subscriber.try_recv() {
        keys.push(sample.key_expr().to_string());
    }
    keys
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_authorised_certificates_exchange_frames_targets_and_commands() {
    // TLS and ACL failures are only explained in zenoh's log (RUST_LOG=zenoh=debug).
    zenoh::init_log_from_env_or("error");
    let dir = TempDir::new();
    let certs: PathBuf = dir.0.join("tls");
    let robot_a_cn = robot_cn(ROBOT);
    let robot_b_cn = robot_cn(OTHER_ROBOT);
    let roles = [
        "router",
        &robot_a_cn,
        &robot_b_cn,
        "perception-server",
        "operator",
        "intruder",
    ];
    if make_certs(&certs, &roles).is_none() {
        return;
    }
    // An "operator" certificate from some other CA.
    let rogue = dir.0.join("rogue");
    make_certs(&rogue, &["operator"]).expect("openssl was there a moment ago");
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let router = zenoh::open(router_config(&dir.0, &certs, port))
        .await
        .expect("open the secure router");
    let open_client = |file: &'static str, cn: Option<&str>| {
        let config = client_config(file, &certs, cn, port);
        async move { zenoh::open(config).await }
    };
    let robot = open_client("robot.json5", Some(&robot_a_cn))
        .await
        .expect("robot A connects with its certificate");
    // Robot A's certificate on a second session, listening to robot B's keys,
    // so that nothing it hears can be its own forgeries delivered locally.
    let robot_ears = open_client("robot.json5", Some(&robot_a_cn))
        .await
        .expect("a second robot A session");
    let other_robot = open_client("robot.json5", Some(&robot_b_cn))
        .await
        .expect("robot B connects with its certificate");
    let server = open_client("workstation.json5", Some("perception-server"))
        .await
        .expect("server connects with its certificate");
    let operator = open_client("operator.json5", Some("operator"))
        .await
        .expect("operator connects with its certificate");
    // The intruder listens on one session and talks on another, for the same reason.
    let intruder = open_client("operator.json5", Some("intruder"))
        .await
        .expect("a CA-signed intruder still gets a TLS link");
    let intruder_ears = open_client("operator.json5", Some("intruder"))
        .await
        .expect("a second intruder session");
    let router_zid = router.zid();
    for session in [&intruder, &intruder_ears, &robot, &robot_ears] {
        assert!(
            session
                .info()
                .routers_zid()
                .await
                .any(|zid| zid == router_zid),
            "a denied client is not connected, so its failures would prove nothing"
        );
    }
    let no_cert = open_client("operator.json5", None).await;
    assert!(
        no_cert.is_err(),
        "a client without a certificate connected under mTLS"
    );
    let mut rogue_config = client_config("operator.json5", &certs, Some("operator"), port);
    let tls = "transport/link/tls";
    set(
        &mut rogue_config,
        &format!("{tls}/connect_certificate"),
        &quoted(&rogue.join("operator.pem")),
    );
    set(
        &mut rogue_config,
        &format!("{tls}/connect_private_key"),
        &quoted(&rogue.join("operator.key")),
    );
    assert!(
        zenoh::open(rogue_config).await.is_err(),
        "an operator certificate from another CA connected"
    );

    let keys = RobotKeys::new(ROBOT).expect("robot id");
    let other_keys = RobotKeys::new(OTHER_ROBOT).expect("robot id");
    let (operator_cmds_at_robot, t1) =
        count::<RobotCommand>(&robot, &keys.cmd(), |c| c.operator == "operator").await;
    let (intruder_cmds_at_robot, t2) =
        count::<RobotCommand>(&robot, &keys.cmd(), |c| c.operator == "intruder").await;
    let (frames_at_server, t3) = count::<StereoFrame>(&server, &keys.stereo(), |_| true).await;
    let (server_targets_at_operator, t4) =
        count::<TargetEstimate>(&operator, &keys.target(), |t| t.similarity == 1.0).await;
    let (spoofed_targets_at_operator, t5) =
        count::<TargetEstimate>(&operator, &keys.target(), |t| t.similarity == 0.0).await;
    let (other_frames_at_server, t6) = count::<StereoFrame>(&server, &other_keys.stereo(), |f| {
        f.camera.jpeg_quality != FORGED_QUALITY
    })
    .await;
    let (forged_frames_at_server, t7) = count::<StereoFrame>(&server, &other_keys.stereo(), |f| {
        f.camera.jpeg_quality == FORGED_QUALITY
    })
    .await;
    let (operator_cmds_at_other_robot, t8) =
        count::<RobotCommand>(&other_robot, &other_keys.cmd(), |c| {
            c.operator == "operator"
        })
        .await;
    let (targets_at_other_robot, t9) =
        count::<TargetEstimate>(&other_robot, &other_keys.target(), |t| t.similarity == 1.0).await;
    let intruder_sees = intruder_ears
        .declare_subscriber("follow/**")
        .await
        .expect("intruder subscribes (locally)");
    let robot_sees_other = robot_ears
        .declare_subscriber(format!("follow/{OTHER_ROBOT}/**"))
        .await
        .expect("robot A subscribes to robot B's keys");

    let mut robot_frames = StreamPublisher::<StereoFrame>::declare(&robot, &keys.stereo())
        .await
        .expect("robot stereo stream");
    let mut robot_spoof = StreamPublisher::<TargetEstimate>::declare(&robot, &keys.target())
        .await
        .expect("robot target stream (to spoof)");
    let mut robot_forged_frames =
        StreamPublisher::<StereoFrame>::declare(&robot, &other_keys.stereo())
            .await
            .expect("robot A's stream on robot B's key (local declaration)");
    let mut other_robot_frames =
        StreamPublisher::<StereoFrame>::declare(&other_robot, &other_keys.stereo())
            .await
            .expect("robot B stereo stream");
    let mut server_targets = StreamPublisher::<TargetEstimate>::declare(&server, &keys.target())
        .await
        .expect("server target stream");
    let mut server_other_targets =
        StreamPublisher::<TargetEstimate>::declare(&server, &other_keys.target())
            .await
            .expect("server target stream for robot B");
    let mut operator_cmds = StreamPublisher::<RobotCommand>::declare(&operator, &keys.cmd())
        .await
        .expect("operator cmd stream");
    let mut operator_other_cmds =
        StreamPublisher::<RobotCommand>::declare(&operator, &other_keys.cmd())
            .await
            .expect("operator cmd stream for robot B");
    let mut intruder_cmds = StreamPublisher::<RobotCommand>::declare(&intruder, &keys.cmd())
        .await
        .expect("intruder cmd stream (local declaration)");

    // Authorised and unauthorised traffic interleaved, until every
    // authorised flow has delivered at least ten messages.
    let start = Instant::now();
    let mut sequence = 0u64;
    let enough = |c: &AtomicU64| c.load(Ordering::Relaxed) >= 10;
    while !(enough(&operator_cmds_at_robot)
        && enough(&frames_at_server)
        && enough(&server_targets_at_operator)
        && enough(&other_frames_at_server)
        && enough(&operator_cmds_at_other_robot)
        && enough(&targets_at_other_robot))
    {
        assert!(
            start.elapsed() < DEADLINE,
            "authorised traffic did not flow within {DEADLINE:?}: robot A {} commands, server {} A / {} B frames, operator {} targets, robot B {} commands / {} targets",
            operator_cmds_at_robot.load(Ordering::Relaxed),
            frames_at_server.load(Ordering::Relaxed),
            other_frames_at_server.load(Ordering::Relaxed),
            server_targets_at_operator.load(Ordering::Relaxed),
            operator_cmds_at_other_robot.load(Ordering::Relaxed),
            targets_at_other_robot.load(Ordering::Relaxed),
        );
        sequence += 1;
        intruder_cmds
            .put(&command(ROBOT, "intruder", sequence))
            .await
            .expect("intruder put (dropped by the router, not refused locally)");
        robot_spoof
            .put(&target(ROBOT, sequence, 0.0))
            .await
            .expect("robot spoof put");
        robot_forged_frames
            .put(&frame(OTHER_ROBOT, sequence, FORGED_QUALITY))
            .await
            .expect("robot A's forged frame put (dropped by the router)");
        robot_frames
            .put(&frame(ROBOT, sequence, 80))
            .await
            .expect("frame put");
        other_robot_frames
            .put(&frame(OTHER_ROBOT, sequence, 80))
            .await
            .expect("robot B frame put");
        server_targets
            .put(&target(ROBOT, sequence, 1.0))
            .await
            .expect("target put");
        server_other_targets
            .put(&target(OTHER_ROBOT, sequence, 1.0))
            .await
            .expect("target put for robot B");
        operator_cmds
            .put(&command(ROBOT, "operator", sequence))
            .await
            .expect("command put");
        operator_other_cmds
            .put(&command(OTHER_ROBOT, "operator", sequence))
            .await
            .expect("command put for robot B");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // One more round of the denied traffic after the allowed traffic got
    // through, then one allowed message on each path it would race.
    intruder_cmds
        .put(&command(ROBOT, "intruder", 0))
        .await
        .expect("intruder put");
    robot_spoof
        .put(&target(ROBOT, 0, 0.0))
        .await
        .expect("spoof put");
    robot_forged_frames
        .put(&frame(OTHER_ROBOT, 0, FORGED_QUALITY))
        .await
        .expect("forged frame put");
    let before = [
        operator_cmds_at_robot.load(Ordering::Relaxed),
        other_frames_at_server.load(Ordering::Relaxed),
        operator_cmds_at_other_robot.load(Ordering::Relaxed),
    ];
    operator_cmds
        .put(&command(ROBOT, "operator", 0))
        .await
        .expect("command put");
    other_robot_frames
        .put(&frame(OTHER_ROBOT, 0, 80))
        .await
        .expect("robot B frame put");
    operator_other_cmds
        .put(&command(OTHER_ROBOT, "operator", 0))
        .await
        .expect("command put for robot B");
    arrives(&operator_cmds_at_robot, before[0], "last operator command").await;
    arrives(&other_frames_at_server, before[1], "last robot B frame").await;
    arrives(
        &operator_cmds_at_other_robot,
        before[2],
        "last command for robot B",
    )
    .await;

    let intruder_samples = drain(&intruder_sees);
    let robot_a_heard_of_b = drain(&robot_sees_other);
    eprintln!(
        "tls+acl: {sequence} rounds in {:.0} ms; robot A got {} operator / {} intruder commands, server {} A frames / {} B frames / {} forged B frames, operator {} server / {} spoofed targets, robot B {} commands / {} targets, intruder {} samples, robot A {} samples of B",
        start.elapsed().as_secs_f64() * 1e3,
        operator_cmds_at_robot.load(Ordering::Relaxed),
        intruder_cmds_at_robot.load(Ordering::Relaxed),
        frames_at_server.load(Ordering::Relaxed),
        other_frames_at_server.load(Ordering::Relaxed),
        forged_frames_at_server.load(Ordering::Relaxed),
        server_targets_at_operator.load(Ordering::Relaxed),
        spoofed_targets_at_operator.load(Ordering::Relaxed),
        operator_cmds_at_other_robot.load(Ordering::Relaxed),
        targets_at_other_robot.load(Ordering::Relaxed),
        intruder_samples.len(),
        robot_a_heard_of_b.len(),
    );
    assert_eq!(
        intruder_cmds_at_robot.load(Ordering::Relaxed),
        0,
        "an intruder's command reached the robot"
    );
    assert!(
        intruder_samples.is_empty(),
        "the intruder received {intruder_samples:?}"
    );
    assert_eq!(
        spoofed_targets_at_operator.load(Ordering::Relaxed),
        0,
        "a robot published a target"
    );
    assert_eq!(
        forged_frames_at_server.load(Ordering::Relaxed),
        0,
        "robot A's certificate published frames as robot B"
    );
    assert!(
        robot_a_heard_of_b.is_empty(),
        "robot A's certificate received robot B's traffic: {robot_a_heard_of_b:?}"
    );

    for task in [t1, t2, t3, t4, t5, t6, t7, t8, t9] {
        task.abort();
    }
    for session in [
        intruder_ears,
        intruder,
        operator,
        server,
        other_robot,
        robot_ears,
        robot,
        router,
    ] {
        session.close().await.expect("close");
    }
}
