//! Scale-out with the real server: two `perception-server run` processes
//! (`[server] id` ws-a and ws-b, scale-out on) and three simulated robots,
//! all clients of one zenoh router (an in-process router session here, as
//! `deploy/zenoh/router.json5` in a deployment).
//!
//! The robots are this test: each streams real stereo pairs of its own
//! scene (the beige-coat person of bus.jpg at 2, 3 or 4 m, a bystander in
//! a black coat off to the side) at 4 Hz, and listens to its
//! `follow/<robot>/target` and to the liveliness its agent would watch,
//! `follow/<robot>/alive/perception-server`. The servers share one template
//! folder (a template made by `perception-server enroll` for every robot).
//!
//! Checked: once both servers are up, every robot is served by exactly the
//! server rendezvous hashing names (its `follow/_servers/serving/<id>/<robot>`
//! token, and no frame answered twice), with ranges that match its scene.
//! Then the owner of two robots is SIGKILLed: each of its robots must see
//! its `alive/perception-server` token go and come back (the survivor's),
//! and get estimates from the survivor, which also keeps serving its own
//! robot. The test prints the handover times; the only timed bound is a
//! generous 10 s for the survivor's first estimate of each moved robot.
//!
//! Needs `bash deploy/setup.sh` and the workspace binaries.
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use e2e_tests::{loopback_endpoint, server_binary, workspace_root, ServerFixture, BACKGROUND};
use opencv::prelude::*;
use sf_shared::assignment;
use sf_shared::config::ZenohSettings;
use sf_shared::keys::RobotKeys;
use sf_shared::wire::{
    self, CameraSettings, StereoFrame, StereoImages, TargetEstimate, TrackState,
};
use sf_test_kit::stereo::{
    encode_jpeg, PersonCrop, Placement, Scene, BUS_BEIGE_COAT, BUS_BLACK_COAT,
};
use zenoh::sample::SampleKind;

/// ws-a owns p3at-1 and p3at-3, ws-b owns p3at-2 (checked below).
const SERVERS: [&str; 2] = ["ws-a", "ws-b"];
const ROBOTS: [(&str, f64); 3] = [("p3at-1", 2.0), ("p3at-2", 3.0), ("p3at-3", 4.0)];
/// Range bound on tracked estimates (the fusion tests' bounds are 3-6 %).
const RANGE_BOUND: f64 = 0.06;
const HANDOVER_BOUND: Duration = Duration::from_secs(10);

fn read(path: &Path) -> opencv::core::Mat {
    let image = opencv::imgcodecs::imread(path, opencv::imgcodecs::IMREAD_COLOR).expect("imread");
    assert!(image.cols() > 0, "{} did not decode", path.display());
    image
}

/// Each robot's left and right JPEG.
fn scenes() -> BTreeMap<&'static str, (Vec<u8>, Vec<u8>)> {
    let photo = read(&workspace_root().join("test-data/bus.jpg"));
    let cut = |(_, rect, height_m, bottom_m): (&str, [i32; 4], f64, f64)| {
        PersonCrop::cut(&photo, rect, height_m, bottom_m).expect("crop")
    };
    let (target, other) = (cut(BUS_BEIGE_COAT), cut(BUS_BLACK_COAT));
    let rig = sf_shared::geometry::PinholeRig::paper();
    let scene = Scene::new(rig, 1.0, &read(Path::new(BACKGROUND))).expect("scene");
    ROBOTS
        .iter()
        .map(|(robot, z)| {
            let (left, right) = scene
                .render(&[
                    (&target, Placement::at_bearing(&rig, *z, 0.03)),
                    (&other, Placement::at_bearing(&rig, z + 2.0, -0.3)),
                ])
                .expect("render");
            (
                *robot,
                (
                    encode_jpeg(&left, 90).expect("jpeg"),
                    encode_jpeg(&right, 90).expect("jpeg"),
                ),
            )
        })
        .collect()
}

fn frame(robot: &str, sequence: u64, jpegs: &(Vec<u8>, Vec<u8>)) -> StereoFrame {
    let now = sf_shared::unix_time_ns();
    StereoFrame {
        robot_id: robot.into(),
        run_id: 1,
        sequence,
        left_capture_ns: now,
        right_capture_ns: now,
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 4.0,
            jpeg_quality: 90,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg: jpegs.0.clone(),
            right_jpeg: jpegs.1.clone(),
        },
    }
}

fn client(endpoint: &str) -> ZenohSettings {
    ZenohSettings {
        mode: Some("client".into()),
        ..ZenohSettings::connecting(endpoint)
    }
}

/// What the robots saw, shared with the listening tasks.
#[derive(Debug, Default)]
struct Seen {
    /// Per robot: the servers whose `serving` token is up.
    serving: BTreeMap<String, BTreeSet<String>>,
    /// Per robot: `alive/perception-server` events (up?, when).
    alive: BTreeMap<String, Vec<(bool, Instant)>>,
    /// Per robot: estimates (frame sequence, state, range, when received).
    estimates: BTreeMap<String, Vec<(u64, TrackState, f64, Instant)>>,
    /// Per robot: the last frame sequence published.
    published: BTreeMap<String, u64>,
}

type Shared = Arc<Mutex<Seen>>;

fn lock(seen: &Shared) -> std::sync::MutexGuard<'_, Seen> {
    seen.lock().unwrap_or_else(|e| e.into_inner())
}

/// Polls `condition` every 50 ms until it holds, or panics after `limit`
/// with `what` and the servers' logs.
async fn wait_for(
    what: &str,
    limit: Duration,
    logs: &dyn Fn() -> String,
    mut condition: impl FnMut() -> bool,
) -> Duration {
    let start = Instant::now();
    while !condition() {
        assert!(
            start.elapsed() < limit,
            "not within {limit:?}: {what}\n{}",
            logs()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    start.elapsed()
}

/// Tracked estimates of `robot` received after `since`, with their ranges.
fn tracked_since(seen: &Seen, robot: &str, since: Instant) -> Vec<f64> {
    seen.estimates
        .get(robot)
        .map(|list| {
            list.iter()
                .filter(|(_, state, _, at)| *state == TrackState::Tracking && *at >= since)
                .map(|(_, _, range, _)| *range)
                .collect()
        })
        .unwrap_or_default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_real_servers_share_three_robots_and_the_survivor_takes_over_a_killed_ones() {
    let Some(server_bin) = server_binary("scale_out_server") else {
        return;
    };
    let all: BTreeSet<String> = SERVERS.iter().map(|s| s.to_string()).collect();
    let expected = assignment::assign(ROBOTS.iter().map(|(r, _)| *r), &all);
    assert_eq!(
        expected.values().copied().collect::<BTreeSet<_>>().len(),
        2,
        "the test robots must give both servers something: {expected:?}"
    );
    let scenes = Arc::new(scenes());

    // One template (the 2 m scene's target) for every robot, in the folder
    // both servers read: the survivor loads a moved robot's template from it.
    let dir = tempfile::tempdir().expect("temp dir");
    let templates = dir.path().join("templates");
    std::fs::create_dir_all(&templates).expect("templates dir");
    let left_path = dir.path().join("enrol-left.jpg");
    std::fs::write(&left_path, &scenes[ROBOTS[0].0].0).expect("write left image");
    let first_template = templates.join(format!("{}.json", ROBOTS[0].0));
    let enrol = Command::new(&server_bin)
        .args(["enroll", "--image"])
        .arg(&left_path)
        .arg("--out")
        .arg(&first_template)
        .output()
        .expect("run perception-server enroll");
    assert!(
        enrol.status.success(),
        "enroll failed: {}",
        String::from_utf8_lossy(&enrol.stderr)
    );
    for (robot, _) in &ROBOTS[1..] {
        std::fs::copy(&first_template, templates.join(format!("{robot}.json")))
            .expect("copy template");
    }

    let endpoint = loopback_endpoint();
    let router = sf_shared::session::open(&ZenohSettings {
        mode: Some("router".into()),
        ..ZenohSettings::listening(&endpoint)
    })
    .await
    .expect("open the router");

    // The robots' side: listeners first, so nothing is missed.
    let seen: Shared = Arc::default();
    let listener = sf_shared::session::open(&client(&endpoint))
        .await
        .expect("listener session");
    let serving = listener
        .liveliness()
        .declare_subscriber("follow/_servers/serving/**")
        .history(true)
        .await
        .expect("serving subscriber");
    let alive = listener
        .liveliness()
        .declare_subscriber("follow/*/alive/perception-server")
        .history(true)
        .await
        .expect("alive subscriber");
    let targets = listener
        .declare_subscriber("follow/*/target")
        .await
        .expect("target subscriber");
    let mut tasks = Vec::new();
    let seen_in = seen.clone();
    tasks.push(tokio::spawn(async move {
        while let Ok(sample) = serving.recv_async().await {
            // follow/_servers/serving/<server>/<robot>
            let parts: Vec<&str> = sample.key_expr().as_str().split('/').collect();
            let [_, _, _, server, robot] = parts[..] else {
                continue;
            };
            let mut seen = lock(&seen_in);
            let set = seen.serving.entry(robot.to_string()).or_default();
            match sample.kind() {
                SampleKind::Put => set.insert(server.to_string()),
                SampleKind::Delete => set.remove(server),
            };
        }
    }));
    let seen_in = seen.clone();
    tasks.push(tokio::spawn(async move {
        while let Ok(sample) = alive.recv_async().await {
            let Some(robot) = sf_shared::keys::robot_of(sample.key_expr().as_str()) else {
                continue;
            };
            lock(&seen_in)
                .alive
                .entry(robot.to_string())
                .or_default()
                .push((sample.kind() == SampleKind::Put, Instant::now()));
        }
    }));
    let seen_in = seen.clone();
    tasks.push(tokio::spawn(async move {
        while let Ok(sample) = targets.recv_async().await {
            let Ok(e) = wire::decode::<TargetEstimate>(&sample.payload().to_bytes()) else {
                continue;
            };
            lock(&seen_in)
                .estimates
                .entry(e.robot_id.clone())
                .or_default()
                .push((e.frame_sequence, e.state, e.range_m, Instant::now()));
        }
    }));

    // Three robots, one session each, 4 Hz.
    let mut robot_sessions = Vec::new();
    for (robot, _) in ROBOTS {
        let session = sf_shared::session::open(&client(&endpoint))
            .await
            .expect("robot session");
        robot_sessions.push(session.clone());
        let scenes = scenes.clone();
        let seen_in = seen.clone();
        tasks.push(tokio::spawn(async move {
            let key = RobotKeys::new(robot).expect("robot id").stereo();
            for sequence in 1u64.. {
                let payload = wire::encode(&frame(robot, sequence, &scenes[robot]));
                if session.put(key.clone(), payload).await.is_err() {
                    break;
                }
                lock(&seen_in).published.insert(robot.to_string(), sequence);
                tokio::time::sleep(Duration::from_millis(250)).await;
            }
        }));
    }

    // The two servers.
    let mut servers = BTreeMap::new();
    let mut log_paths = Vec::new();
    for id in SERVERS {
        let server = ServerFixture::start(
            &server_bin,
            dir.path(),
            id,
            &format!(
                "[server]\nid = \"{id}\"\nscale_out = true\nrobots = [\"p3at-1\", \"p3at-2\", \"p3at-3\"]\ntemplate_dir = \"templates\"\ntelemetry_period_s = 0.5\npreview_hz = 0.0\n\n[zenoh]\nmode = \"client\"\nconnect = [\"{endpoint}\"]\n"
            ),
            &[],
            &[],
        );
        log_paths.push(server.log_path.clone());
        servers.insert(id, server);
    }
    let logs = move || {
        log_paths
            .iter()
            .map(|p| {
                format!(
                    "--- {}:\n{}",
                    p.display(),
                    std::fs::read_to_string(p).unwrap_or_default()
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    };

    // Converged: every robot served by its owner only.
    let owners_match = |seen: &Seen| {
        expected.iter().all(|(robot, owner)| {
            seen.serving
                .get(*robot)
                .is_some_and(|s| s.len() == 1 && s.contains(*owner))
        })
    };
    wait_for(
        "each robot served by exactly its rendezvous owner",
        Duration::from_secs(180),
        &logs,
        || owners_match(&lock(&seen)),
    )
    .await;
    let converged_at = Instant::now();
    wait_for(
        "three tracked estimates per robot after convergence",
        Duration::from_secs(180),
        &logs,
        || {
            let seen = lock(&seen);
            ROBOTS
                .iter()
                .all(|(r, _)| tracked_since(&seen, r, converged_at).len() >= 3)
        },
    )
    .await;
    {
        let seen = lock(&seen);
        assert!(owners_match(&seen), "ownership moved: {:?}", seen.serving);
        for (robot, z) in ROBOTS {
            let ranges = tracked_since(&seen, robot, converged_at);
            for range in &ranges {
                assert!(
                    ((range - z) / z).abs() < RANGE_BOUND,
                    "{robot}: range {range:.3} m, truth {z} m"
                );
            }
            // One server answers each frame: no sequence is answered twice.
            let mut sequences: Vec<u64> = seen.estimates[robot]
                .iter()
                .filter(|(_, _, _, at)| *at >= converged_at)
                .map(|(s, _, _, _)| *s)
                .collect();
            let answered = sequences.len();
            sequences.sort_unstable();
            sequences.dedup();
            assert_eq!(
                sequences.len(),
                answered,
                "{robot}: some frames were answered twice"
            );
            println!(
                "{robot}: served by {} before the kill; tracked ranges {:?}",
                expected[robot],
                ranges.iter().map(|r| format!("{r:.3}")).collect::<Vec<_>>()
            );
        }
    }

    // SIGKILL the server with two robots.
    let victim = expected[ROBOTS[0].0];
    let survivor = SERVERS.into_iter().find(|s| *s != victim).expect("two");
    let moved: Vec<&str> = ROBOTS
        .iter()
        .map(|(r, _)| *r)
        .filter(|r| expected[r] == victim)
        .collect();
    let mut dead = servers.remove(victim).expect("victim");
    dead.process.0.kill().expect("SIGKILL the victim");
    let killed_at = Instant::now();
    let _ = dead.process.0.wait();
    // Frames published from now on can only be answered by the survivor
    // (an estimate received just after the kill may still be the victim's).
    let after_kill: BTreeMap<String, u64> = lock(&seen).published.clone();

    wait_for(
        "the survivor serves every robot, alone",
        HANDOVER_BOUND,
        &logs,
        || {
            let seen = lock(&seen);
            ROBOTS.iter().all(|(r, _)| {
                seen.serving
                    .get(*r)
                    .is_some_and(|s| s.len() == 1 && s.contains(survivor))
            })
        },
    )
    .await;
    // Each moved robot: its token went away and came back, then estimates.
    for robot in &moved {
        let first_new = after_kill.get(*robot).copied().unwrap_or(0);
        let survivors_estimate = |seen: &Seen| {
            seen.estimates.get(*robot).and_then(|l| {
                l.iter()
                    .find(|(sequence, ..)| *sequence > first_new)
                    .map(|(.., at)| *at)
            })
        };
        wait_for(
            &format!("an estimate of {robot} from the survivor"),
            HANDOVER_BOUND.saturating_sub(killed_at.elapsed()),
            &logs,
            || survivors_estimate(&lock(&seen)).is_some(),
        )
        .await;
        let seen = lock(&seen);
        let first_estimate = survivors_estimate(&seen).map_or(Duration::ZERO, |at| at - killed_at);
        let events: Vec<(bool, f64)> = seen.alive[*robot]
            .iter()
            .filter(|(_, at)| *at >= killed_at)
            .map(|(up, at)| (*up, (*at - killed_at).as_secs_f64() * 1e3))
            .collect();
        let lost = events.iter().position(|(up, _)| !up);
        let back = events.iter().rposition(|(up, _)| *up);
        assert!(
            matches!((lost, back), (Some(l), Some(b)) if l < b),
            "{robot}: alive/perception-server after the kill: {events:?} (want down, then up)"
        );
        println!(
            "handover {robot} ({victim} -> {survivor}): alive token down {:.0} ms, up again {:.0} ms, first estimate {:.0} ms after the SIGKILL",
            events[lost.unwrap_or(0)].1,
            events[back.unwrap_or(0)].1,
            first_estimate.as_secs_f64() * 1e3
        );
    }
    // Tracked again by the survivor (the template comes from the shared folder).
    wait_for(
        "tracked estimates of every robot from the survivor",
        Duration::from_secs(120),
        &logs,
        || {
            let seen = lock(&seen);
            ROBOTS
                .iter()
                .all(|(r, _)| tracked_since(&seen, r, killed_at).len() >= 3)
        },
    )
    .await;
    let tracked_after = killed_at.elapsed();
    {
        let seen = lock(&seen);
        for (robot, z) in ROBOTS {
            for range in tracked_since(&seen, robot, killed_at) {
                assert!(
                    ((range - z) / z).abs() < RANGE_BOUND,
                    "{robot} after the handover: range {range:.3} m, truth {z} m"
                );
            }
        }
        // The survivor's own robot never lost its token.
        for (robot, _) in ROBOTS.iter().filter(|(r, _)| !moved.contains(r)) {
            assert!(
                seen.alive[*robot]
                    .iter()
                    .filter(|(_, at)| *at >= killed_at)
                    .all(|(up, _)| *up),
                "{robot} lost its server though its owner lives"
            );
        }
    }
    println!(
        "every robot tracked (3 estimates) by {survivor} {:.1} s after the SIGKILL of {victim}",
        tracked_after.as_secs_f64()
    );

    for task in tasks {
        task.abort();
    }
    drop(servers);
    for session in robot_sessions {
        let _ = session.close().await;
    }
    let _ = listener.close().await;
    let _ = router.close().await;
}
