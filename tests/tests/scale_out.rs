//! Scale-out: two perception servers, three simulated robots, on loopback.
//!
//! Each server declares `follow/_servers/alive/<id>`, keeps a `FleetWatch`
//! of the live servers and answers a robot's frames (with its telemetry on
//! `follow/<robot>/telemetry/<server>`) only while rendezvous hashing makes
//! it that robot's owner. The robots only stream frames and note who answers.
//! Once both servers see each other, every robot must be answered by exactly
//! the owner `assignment::assign` names; when one server's session closes,
//! the survivor must take over every robot, and the test prints how long
//! that took.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sf_shared::assignment;
use sf_shared::config::ZenohSettings;
use sf_shared::fleet::FleetWatch;
use sf_shared::keys::{self, RobotKeys};
use sf_shared::publish::{declare_server_alive, StreamPublisher};
use sf_shared::wire::{self, CameraSettings, StereoFrame, StereoImages, Telemetry};

/// Chosen so that each server owns at least one robot (checked below):
/// ws-a owns p3at-1 and p3at-3, ws-b owns p3at-2.
const ROBOTS: [&str; 3] = ["p3at-1", "p3at-2", "p3at-3"];
const SERVERS: [&str; 2] = ["ws-a", "ws-b"];
const DEADLINE: Duration = Duration::from_secs(30);

/// Which servers answered each robot since the last reset.
type Answers = Arc<Mutex<BTreeMap<String, BTreeSet<String>>>>;

fn frame(robot: &str, sequence: u64) -> StereoFrame {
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
            jpeg_quality: 80,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg: vec![0xFF, 0xD8, 1],
            right_jpeg: vec![0xFF, 0xD8, 2],
        },
    }
}

fn client(endpoint: &str) -> ZenohSettings {
    ZenohSettings {
        mode: Some("client".into()),
        ..ZenohSettings::connecting(endpoint)
    }
}

/// A stand-in perception server: the real assignment logic, no perception.
struct Server {
    session: zenoh::Session,
    view: Arc<Mutex<BTreeSet<String>>>,
    task: tokio::task::JoinHandle<()>,
}

async fn start_server(id: &'static str, endpoint: &str) -> Server {
    let session = sf_shared::session::open(&client(endpoint))
        .await
        .expect("open server session");
    let token = declare_server_alive(&session, id)
        .await
        .expect("server token");
    let mut fleet = FleetWatch::declare(&session).await.expect("fleet watch");
    let frames = session
        .declare_subscriber(keys::all_stereo())
        .await
        .expect("frame subscriber");
    let view = Arc::new(Mutex::new(BTreeSet::new()));
    let task_view = Arc::clone(&view);
    let task_session = session.clone();
    let task = tokio::spawn(async move {
        let _token = token;
        let mut telemetry: BTreeMap<String, StreamPublisher<Telemetry>> = BTreeMap::new();
        while let Ok(sample) = frames.recv_async().await {
            fleet.drain();
            *task_view.lock().expect("view lock") = fleet.live().ids().clone();
            let Ok(frame) = wire::decode::<StereoFrame>(&sample.payload().to_bytes()) else {
                continue;
            };
            if !fleet.live().serves(id, &frame.robot_id) {
                continue;
            }
            let Ok(robot) = RobotKeys::new(&frame.robot_id) else {
                continue;
            };
            if !telemetry.contains_key(&frame.robot_id) {
                let key = robot.telemetry(id).expect("telemetry key");
                let publisher = StreamPublisher::declare(&task_session, &key)
                    .await
                    .expect("telemetry stream");
                telemetry.insert(frame.robot_id.clone(), publisher);
            }
            if let Some(publisher) = telemetry.get_mut(&frame.robot_id) {
                let report = Telemetry {
                    node: id.into(),
                    robot_id: frame.robot_id.clone(),
                    stamp_ns: sf_shared::unix_time_ns(),
                    counters: [("last_frame".to_string(), frame.sequence)].into(),
                    gauges: BTreeMap::new(),
                };
                if publisher.put(&report).await.is_err() {
                    break;
                }
            }
        }
    });
    Server {
        session,
        view,
        task,
    }
}

/// Polls `condition` every 50 ms until it holds; panics with `what` after [`DEADLINE`].
async fn wait_for(what: &str, mut condition: impl FnMut() -> bool) -> Duration {
    let start = Instant::now();
    while !condition() {
        assert!(
            start.elapsed() < DEADLINE,
            "not within {DEADLINE:?}: {what}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    start.elapsed()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_robot_has_one_live_server_and_a_dead_servers_robots_move_within_seconds() {
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // Several servers need a router between them and the robots: zenoh peers
    // do not forward for each other (routing/peer/mode peer_to_peer), so a
    // server dialling a robot never hears the other server's token through
    // it. Everyone is a client of one router, as in deploy/zenoh/router.json5.
    let router = sf_shared::session::open(&ZenohSettings {
        mode: Some("router".into()),
        ..ZenohSettings::listening(&endpoint)
    })
    .await
    .expect("open the router");
    let mut robot_sessions = Vec::new();
    for _ in ROBOTS {
        robot_sessions.push(
            sf_shared::session::open(&client(&endpoint))
                .await
                .expect("open robot"),
        );
    }

    let answers: Answers = Arc::default();
    let mut robot_tasks = Vec::new();
    for (robot, session) in ROBOTS.iter().zip(&robot_sessions) {
        let keys = RobotKeys::new(robot).expect("robot id");
        let mut stereo = StreamPublisher::<StereoFrame>::declare(session, &keys.stereo())
            .await
            .expect("stereo stream");
        let replies = session
            .declare_subscriber(format!("follow/{robot}/telemetry/*"))
            .await
            .expect("telemetry subscriber");
        let answers_in = Arc::clone(&answers);
        let robot_id = robot.to_string();
        robot_tasks.push(tokio::spawn(async move {
            while let Ok(sample) = replies.recv_async().await {
                if let Ok(t) = wire::decode::<Telemetry>(&sample.payload().to_bytes()) {
                    answers_in
                        .lock()
                        .expect("answers lock")
                        .entry(robot_id.clone())
                        .or_default()
                        .insert(t.node);
                }
            }
        }));
        let robot_id = robot.to_string();
        robot_tasks.push(tokio::spawn(async move {
            for sequence in 0u64.. {
                if stereo.put(&frame(&robot_id, sequence)).await.is_err() {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }));
    }

    let mut servers = BTreeMap::new();
    for id in SERVERS {
        servers.insert(id, start_server(id, &endpoint).await);
    }
    let all: BTreeSet<String> = SERVERS.iter().map(|s| s.to_string()).collect();
    let views = || -> Vec<BTreeSet<String>> {
        servers
            .values()
            .map(|s| s.view.lock().expect("view lock").clone())
            .collect()
    };
    let converged = wait_for("both servers see both tokens", || {
        views().iter().all(|v| *v == all)
    });
    if tokio::time::timeout(DEADLINE, converged).await.is_err() {
        panic!("servers never saw each other: views {:?}", views());
    }

    // Converged: from now on each robot hears from its owner only.
    let expected = assignment::assign(ROBOTS, &all);
    for server in SERVERS {
        assert!(
            expected.values().any(|s| *s == server),
            "test robots give {server} nothing to serve: {expected:?}"
        );
    }
    answers.lock().expect("answers lock").clear();
    wait_for("every robot answered after convergence", || {
        answers.lock().expect("answers lock").len() == ROBOTS.len()
    })
    .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    {
        let answers = answers.lock().expect("answers lock");
        for robot in ROBOTS {
            let heard: Vec<&str> = answers[robot].iter().map(String::as_str).collect();
            assert_eq!(heard, [expected[robot]], "{robot} is served by {heard:?}");
        }
    }

    // Kill the owner of the first robot; the other must take over everything.
    let victim = expected[ROBOTS[0]];
    let survivor = SERVERS
        .into_iter()
        .find(|s| *s != victim)
        .expect("two servers");
    let moved: Vec<&str> = ROBOTS
        .into_iter()
        .filter(|r| expected[r] == victim)
        .collect();
    let dead = servers.remove(victim).expect("victim server");
    dead.task.abort();
    dead.session.close().await.expect("close victim");
    let killed_at = Instant::now();
    answers.lock().expect("answers lock").clear();
    let survivor_view = Arc::clone(&servers[survivor].view);
    let takeover = wait_for("the survivor serves every robot", || {
        let answers = answers.lock().expect("answers lock");
        ROBOTS
            .iter()
            .all(|r| answers.get(*r).is_some_and(|s| s.contains(survivor)))
    })
    .await;
    assert_eq!(
        *survivor_view.lock().expect("view lock"),
        BTreeSet::from([survivor.to_string()]),
        "the survivor still lists the dead server"
    );
    eprintln!(
        "scale-out: {victim} closed, {} robot(s) {moved:?} moved to {survivor} in {:.0} ms (first answer from it for every robot {:.0} ms after the close)",
        moved.len(),
        takeover.as_secs_f64() * 1e3,
        killed_at.elapsed().as_secs_f64() * 1e3,
    );

    for task in robot_tasks {
        task.abort();
    }
    for (_, server) in servers {
        server.task.abort();
        server.session.close().await.expect("close survivor");
    }
    for session in robot_sessions {
        session.close().await.expect("close robot");
    }
    router.close().await.expect("close router");
}
