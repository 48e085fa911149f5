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
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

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
fn temp_dir() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("sf-tls-acl-")
        .tempdir()
        .expect("create temp dir")
}

/// Makes the certificates `names` with a new CA in `dir`, or `None` (and a
/// loud SKIP) without openssl.
fn make_certs(dir: &Path, names: &[&str]) -> Option<()> {
    if Command::new("openssl").arg("version").output().is_err()
        && !e2e_tests::require_inputs(
            "tls_acl",
            &["the openssl CLI".to_string()],
            "apt-get install openssl",
        )
    {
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

/// The CA's certificate, in make-certs.sh's `OUT/ca/` (its key stays there).
fn ca_pem(certs: &Path) -> PathBuf {
    certs.join("ca/ca.pem")
}

/// `cn`'s certificate (`ext` "pem") or key ("key") in its node folder
/// `OUT/<cn>/`; a robot's pair is named robot-agent.{pem,key} there.
fn node_file(certs: &Path, cn: &str, ext: &str) -> PathBuf {
    let name = if cn.starts_with("robot-agent-") {
        "robot-agent"
    } else {
        cn
    };
    certs.join(cn).join(format!("{name}.{ext}"))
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
        &quoted(&ca_pem(certs)),
    );
    set(
        &mut config,
        &format!("{tls}/listen_certificate"),
        &quoted(&node_file(certs, "router", "pem")),
    );
    set(
        &mut config,
        &format!("{tls}/listen_private_key"),
        &quoted(&node_file(certs, "router", "key")),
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
        &quoted(&ca_pem(certs)),
    );
    let (cert, key) = match cn {
        Some(cn) => (
            quoted(&node_file(certs, cn, "pem")),
            quoted(&node_file(certs, cn, "key")),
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
        run_id: 1,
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

fn target(robot: &str, sequence: u64, similarity: f64) -> TargetEstimate {
    TargetEstimate {
        robot_id: robot.into(),
        run_id: 1,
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
    let dir = temp_dir();
    let certs: PathBuf = dir.path().join("tls");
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
    let rogue = dir.path().join("rogue");
    make_certs(&rogue, &["operator"]).expect("openssl was there a moment ago");
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let router = zenoh::open(router_config(dir.path(), &certs, port))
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
        &quoted(&node_file(&rogue, "operator", "pem")),
    );
    set(
        &mut rogue_config,
        &format!("{tls}/connect_private_key"),
        &quoted(&node_file(&rogue, "operator", "key")),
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

/// `openssl x509 -text` of a certificate.
fn certificate_text(cert: &Path) -> String {
    let output = Command::new("openssl")
        .args(["x509", "-noout", "-text", "-in"])
        .arg(cert)
        .output()
        .expect("run openssl x509");
    assert!(output.status.success(), "openssl x509 {}", cert.display());
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// `openssl verify -purpose PURPOSE` of `cert` against the CA.
fn verifies_for(certs: &Path, cert: &Path, purpose: &str) -> bool {
    Command::new("openssl")
        .args(["verify", "-purpose", purpose, "-CAfile"])
        .arg(ca_pem(certs))
        .arg(cert)
        .output()
        .expect("run openssl verify")
        .status
        .success()
}

fn mode_of(path: &Path) -> u32 {
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::metadata(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .permissions()
        .mode()
        & 0o777
}

/// The user every shipped systemd unit runs as.
fn service_user() -> String {
    let dir = workspace_root().join("deploy/systemd");
    let mut users = std::collections::BTreeSet::new();
    for unit in [
        "robot-agent.service",
        "perception-server.service",
        "zenohd.service",
    ] {
        let text = std::fs::read_to_string(dir.join(unit)).expect("read unit");
        let user = text
            .lines()
            .find_map(|l| l.trim().strip_prefix("User="))
            .unwrap_or_else(|| panic!("{unit} has no User="));
        users.insert(user.to_string());
    }
    assert_eq!(
        users.len(),
        1,
        "the units run as different users: {users:?}"
    );
    users.into_iter().next().unwrap_or_default()
}

/// `runuser -u USER -- cat FILE` succeeds.
fn readable_by(user: &str, file: &Path) -> bool {
    Command::new("runuser")
        .args(["-u", user, "--", "cat"])
        .arg(file)
        .output()
        .is_ok_and(|o| o.status.success())
}

/// make-certs.sh (issue 17, item 13): only router certificates are server
/// certificates; every other one is a client certificate without names; every
/// key is created 0600; no node's folder holds the CA key; install-node.sh
/// gives the key to the units' service user alone.
#[test]
fn make_certs_gives_only_routers_server_certificates_and_keeps_every_key_private() {
    let dir = temp_dir();
    let certs = dir.path().join("tls");
    // The documented command with its default set of nodes.
    if make_certs(&certs, &[]).is_none() {
        return;
    }
    let router = node_file(&certs, "router", "pem");
    let text = certificate_text(&router);
    assert!(text.contains("TLS Web Server Authentication"), "{text}");
    assert!(!text.contains("TLS Web Client Authentication"), "{text}");
    assert!(
        text.contains("DNS:localhost") && text.contains("IP Address:127.0.0.1"),
        "{text}"
    );
    assert!(verifies_for(&certs, &router, "sslserver"));
    let clients = [
        "perception-server",
        "operator",
        "operator-console",
        "robot-agent-p3at-1",
        "robot-agent-p3at-2",
    ];
    for cn in clients {
        let cert = node_file(&certs, cn, "pem");
        let text = certificate_text(&cert);
        assert!(text.contains(&format!("CN = {cn}")), "{cn}: {text}");
        assert!(
            text.contains("TLS Web Client Authentication"),
            "{cn}: {text}"
        );
        assert!(
            !text.contains("Server Authentication") && !text.contains("Subject Alternative Name"),
            "{cn} could pose as a server: {text}"
        );
        assert!(verifies_for(&certs, &cert, "sslclient"), "{cn}");
        assert!(
            !verifies_for(&certs, &cert, "sslserver"),
            "{cn}'s certificate is a valid server certificate"
        );
    }
    // Keys 0600 and folders 0700 from the start; the CA key only in ca/.
    assert_eq!(mode_of(&certs), 0o700);
    assert_eq!(mode_of(&certs.join("ca/ca.key")), 0o600);
    for cn in std::iter::once("router").chain(clients) {
        let folder = certs.join(cn);
        assert_eq!(mode_of(&folder), 0o700, "{cn}");
        assert_eq!(mode_of(&node_file(&certs, cn, "key")), 0o600, "{cn}");
        let mut files: Vec<String> = std::fs::read_dir(&folder)
            .expect("node folder")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        let name = node_file(&certs, cn, "pem");
        let stem = name
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default()
            .to_string();
        let mut expected = vec![
            "ca.pem".to_string(),
            format!("{stem}.key"),
            format!("{stem}.pem"),
        ];
        expected.sort();
        assert_eq!(
            files, expected,
            "{cn}'s folder holds more than its node needs"
        );
    }

    // install-node.sh: the key belongs to the service user of the shipped
    // units (its default --owner), mode 0600, and nobody else reads it.
    let user = service_user();
    let script = workspace_root().join("deploy/tls/install-node.sh");
    let text = std::fs::read_to_string(&script).expect("read install-node.sh");
    assert!(
        text.lines().any(|l| l.trim() == format!("owner={user}")),
        "install-node.sh's default owner is not the units' User={user}"
    );
    if !Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| o.stdout.starts_with(b"0\n"))
    {
        eprintln!("SKIP the install-node.sh part: not root (it chowns)");
        return;
    }
    // `stereo-follow` does not exist on a build machine: `nobody` stands in.
    let dest = dir.path().join("etc/stereo-follow/tls");
    let install = |from: &Path| {
        Command::new("bash")
            .arg(&script)
            .arg(from)
            .arg(&dest)
            .args(["--owner", "nobody"])
            .output()
            .expect("run install-node.sh")
    };
    let refused = install(&certs.join("ca"));
    assert!(
        !refused.status.success(),
        "install-node.sh installed the CA's folder"
    );
    let output = install(&certs.join("robot-agent-p3at-1"));
    assert!(
        output.status.success(),
        "install-node.sh failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let key = dest.join("robot-agent.key");
    assert_eq!(mode_of(&key), 0o600);
    assert!(
        readable_by("nobody", &key),
        "the service user cannot read its key"
    );
    assert!(!readable_by("daemon", &key), "another user reads the key");
    assert!(readable_by("nobody", &dest.join("robot-agent.pem")));
    assert!(!dest.join("ca.key").exists());
}

/// A client certificate (a robot's, stolen) put on a router: clients refuse
/// it, because it is no server certificate (issue 17, item 13). The same
/// client connects to a router with the router's certificate.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stolen_robot_key_cannot_pose_as_the_router() {
    zenoh::init_log_from_env_or("error");
    let dir = temp_dir();
    let certs: PathBuf = dir.path().join("tls");
    let robot_a_cn = robot_cn(ROBOT);
    if make_certs(&certs, &["router", &robot_a_cn, "operator"]).is_none() {
        return;
    }
    let genuine_port = sf_shared::session::free_loopback_port().expect("free port");
    let genuine = zenoh::open(router_config(dir.path(), &certs, genuine_port))
        .await
        .expect("open the genuine router");
    let client = zenoh::open(client_config(
        "operator.json5",
        &certs,
        Some("operator"),
        genuine_port,
    ))
    .await
    .expect("the operator connects to the genuine router");
    client.close().await.expect("close");

    let port = sf_shared::session::free_loopback_port().expect("free port");
    let mut fake = router_config(dir.path(), &certs, port);
    let tls = "transport/link/tls";
    set(
        &mut fake,
        &format!("{tls}/listen_certificate"),
        &quoted(&node_file(&certs, &robot_a_cn, "pem")),
    );
    set(
        &mut fake,
        &format!("{tls}/listen_private_key"),
        &quoted(&node_file(&certs, &robot_a_cn, "key")),
    );
    let fake = zenoh::open(fake)
        .await
        .expect("a router opens with any key pair");
    let fooled = zenoh::open(client_config(
        "operator.json5",
        &certs,
        Some("operator"),
        port,
    ))
    .await;
    assert!(
        fooled.is_err(),
        "the operator connected to a router presenting robot A's certificate"
    );
    fake.close().await.expect("close");
    genuine.close().await.expect("close");
}

/// What an installed node's TOML names: `/etc/stereo-follow/zenoh/<file>` is
/// the shipped `deploy/zenoh/secure/<file>` (docs/deploy.md, "Services").
/// Returns the node's zenoh settings with that file copied into `dir`,
/// certificate paths pointing into `node_certs` (the node's make-certs.sh
/// folder), the router at `localhost:<port>`, and every listener the TOML
/// names moved to a free port on its own host.
fn installed_settings(
    mut settings: sf_shared::config::ZenohSettings,
    dir: &Path,
    node_certs: &Path,
    port: u16,
) -> sf_shared::config::ZenohSettings {
    if let Some(file) = settings.config_file.take() {
        let name = file
            .strip_prefix("/etc/stereo-follow/zenoh")
            .unwrap_or_else(|_| panic!("{} is not an installed config", file.display()));
        let shipped = workspace_root().join("deploy/zenoh/secure").join(name);
        let text = std::fs::read_to_string(&shipped)
            .unwrap_or_else(|e| panic!("{}: {e}", shipped.display()));
        let text = text
            .replace(
                "/etc/stereo-follow/tls/",
                &format!("{}/", node_certs.display()),
            )
            .replace("ROUTER_HOST:7447", &format!("localhost:{port}"));
        let copy = dir.join(format!("{}-{}", port, name.display()));
        std::fs::write(&copy, text).expect("write the config copy");
        settings.config_file = Some(copy);
    }
    settings.listen = settings
        .listen
        .iter()
        .map(|endpoint| {
            let (host, _) = endpoint.rsplit_once(':').expect("endpoint with a port");
            let free = sf_shared::session::free_loopback_port().expect("free port");
            format!("{host}:{free}")
        })
        .collect();
    settings
}

/// The endpoint a peer on this machine dials to reach `listener`.
fn on_loopback(listener: &str) -> (String, String) {
    let (protocol, rest) = listener.split_once('/').expect("protocol/address");
    let (_, port) = rest.rsplit_once(':').expect("port");
    (protocol.to_string(), format!("127.0.0.1:{port}"))
}

/// Issue 17, item 12: with the shipped default (deploy/config/agent.toml and
/// server.toml, the secure configs they name, the shipped secure router and
/// the certificates of the documented `make-certs.sh DIR`), a peer on
/// loopback without a certificate can neither command robot p3at-1 nor give
/// it targets nor watch its cameras, over any endpoint the deployment
/// listens on, as a zenoh client or peer, plain or over TLS, while the robot
/// and the server exchange frames and targets.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_the_shipped_default_an_unauthenticated_peer_can_neither_command_nor_watch_a_robot() {
    use perception_server::server::config::ServerConfig;
    use robot_agent::agent::AgentConfig;
    use sf_shared::config::ZenohSettings;

    zenoh::init_log_from_env_or("error");
    let dir = temp_dir();
    let certs: PathBuf = dir.path().join("tls");
    if make_certs(&certs, &[]).is_none() {
        return;
    }
    let root = workspace_root();
    let agent: AgentConfig = sf_shared::config::load_toml(&root.join("deploy/config/agent.toml"))
        .expect("deploy/config/agent.toml loads");
    let server =
        ServerConfig::load(&root.join("deploy/config/server.toml")).expect("server.toml loads");
    let robot_id = agent.robot_id.clone();
    assert!(
        server.server.robots.contains(&robot_id),
        "server.toml does not serve {robot_id}"
    );

    // The shipped secure router, only its paths and port replaced.
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let text = std::fs::read_to_string(root.join("deploy/zenoh/secure/router.json5"))
        .expect("read secure/router.json5")
        .replace(
            "/etc/stereo-follow/tls/",
            &format!("{}/", certs.join("router").display()),
        )
        .replace("tls/0.0.0.0:7447", &format!("tls/127.0.0.1:{port}"));
    let router = zenoh::open(zenoh::Config::from_json5(&text).expect("router config"))
        .await
        .expect("open the secure router");
    let robot_settings = installed_settings(
        agent.zenoh.clone(),
        dir.path(),
        &certs.join(format!("robot-agent-{robot_id}")),
        port,
    );
    let server_settings = installed_settings(
        server.zenoh.clone(),
        dir.path(),
        &certs.join("perception-server"),
        port,
    );
    let robot = sf_shared::session::open(&robot_settings)
        .await
        .expect("the robot opens its session with the shipped settings");
    let server_session = sf_shared::session::open(&server_settings)
        .await
        .expect("the server opens its session with the shipped settings");

    // Every endpoint the deployment listens on, as a neighbour dials it.
    let mut listeners = vec![format!("tls/127.0.0.1:{port}")];
    listeners.extend(robot_settings.listen.iter().cloned());
    listeners.extend(server_settings.listen.iter().cloned());
    let mut attackers = Vec::new();
    for listener in &listeners {
        let (_, address) = on_loopback(listener);
        for mode in ["client", "peer"] {
            for protocol in ["tcp", "tls"] {
                let mut config = sf_shared::session::zenoh_config(&ZenohSettings {
                    mode: Some(mode.into()),
                    connect: vec![format!("{protocol}/{address}")],
                    ..ZenohSettings::default()
                })
                .expect("attacker config");
                // TLS that trusts our CA, without a certificate of its own.
                set(
                    &mut config,
                    "transport/link/tls/root_ca_certificate",
                    &quoted(&ca_pem(&certs)),
                );
                if let Ok(session) = zenoh::open(config).await {
                    attackers.push(session);
                }
            }
        }
    }
    eprintln!(
        "listeners {listeners:?}: {} attacker sessions opened (peers open unconnected)",
        attackers.len()
    );

    let keys = RobotKeys::new(&robot_id).expect("robot id");
    let (attacker_cmds_at_robot, t1) =
        count::<RobotCommand>(&robot, &keys.cmd(), |c| c.operator == "attacker").await;
    let (attacker_targets_at_robot, t2) =
        count::<TargetEstimate>(&robot, &keys.target(), |t| t.similarity == 0.0).await;
    let (server_targets_at_robot, t3) =
        count::<TargetEstimate>(&robot, &keys.target(), |t| t.similarity == 1.0).await;
    let (frames_at_server, t4) =
        count::<StereoFrame>(&server_session, &keys.stereo(), |_| true).await;
    let mut attacker_ears = Vec::new();
    let mut attacker_cmds = Vec::new();
    let mut attacker_targets = Vec::new();
    for session in &attackers {
        attacker_ears.push(
            session
                .declare_subscriber(keys.stereo())
                .await
                .expect("attacker subscribes"),
        );
        attacker_cmds.push(
            StreamPublisher::<RobotCommand>::declare(session, &keys.cmd())
                .await
                .expect("attacker cmd stream"),
        );
        attacker_targets.push(
            StreamPublisher::<TargetEstimate>::declare(session, &keys.target())
                .await
                .expect("attacker target stream"),
        );
    }
    let mut frames = StreamPublisher::<StereoFrame>::declare(&robot, &keys.stereo())
        .await
        .expect("robot stereo stream");
    let mut targets = StreamPublisher::<TargetEstimate>::declare(&server_session, &keys.target())
        .await
        .expect("server target stream");

    let start = Instant::now();
    let mut sequence = 0u64;
    while frames_at_server.load(Ordering::Relaxed) < 10
        || server_targets_at_robot.load(Ordering::Relaxed) < 10
    {
        assert!(
            start.elapsed() < DEADLINE,
            "the shipped default does not carry the robot's own traffic: server {} frames, robot {} targets",
            frames_at_server.load(Ordering::Relaxed),
            server_targets_at_robot.load(Ordering::Relaxed),
        );
        sequence += 1;
        for publisher in &mut attacker_cmds {
            let _ = publisher
                .put(&command(&robot_id, "attacker", sequence))
                .await;
        }
        for publisher in &mut attacker_targets {
            let _ = publisher.put(&target(&robot_id, sequence, 0.0)).await;
        }
        frames
            .put(&frame(&robot_id, sequence, 80))
            .await
            .expect("frame put");
        targets
            .put(&target(&robot_id, sequence, 1.0))
            .await
            .expect("target put");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // The denied traffic once more, then one allowed message behind it.
    for publisher in &mut attacker_cmds {
        let _ = publisher.put(&command(&robot_id, "attacker", 0)).await;
    }
    let before = server_targets_at_robot.load(Ordering::Relaxed);
    targets
        .put(&target(&robot_id, 0, 1.0))
        .await
        .expect("target put");
    arrives(&server_targets_at_robot, before, "last server target").await;

    let seen: usize = attacker_ears.iter().map(|ears| drain(ears).len()).sum();
    eprintln!(
        "shipped default: {sequence} rounds; robot got {} server / {} attacker targets, {} attacker commands; server {} frames; attackers saw {seen} frames",
        server_targets_at_robot.load(Ordering::Relaxed),
        attacker_targets_at_robot.load(Ordering::Relaxed),
        attacker_cmds_at_robot.load(Ordering::Relaxed),
        frames_at_server.load(Ordering::Relaxed),
    );
    assert_eq!(
        attacker_cmds_at_robot.load(Ordering::Relaxed),
        0,
        "an unauthenticated peer commanded the robot"
    );
    assert_eq!(
        attacker_targets_at_robot.load(Ordering::Relaxed),
        0,
        "an unauthenticated peer gave the robot targets"
    );
    assert_eq!(
        seen, 0,
        "an unauthenticated peer watched the robot's cameras"
    );

    for task in [t1, t2, t3, t4] {
        task.abort();
    }
    drop(attacker_ears);
    for session in attackers {
        session.close().await.expect("close");
    }
    for session in [server_session, robot, router] {
        session.close().await.expect("close");
    }
}
