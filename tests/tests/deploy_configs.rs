//! The zenoh configs shipped in `deploy/zenoh/` are valid for zenoh 1.10.2
//! (its parser rejects unknown keys and bad values), say what the deployment
//! needs (no multicast scouting, the right mode and endpoints), and the robot
//! and workstation pair really talk once their endpoints point at loopback.

use std::time::Duration;

use e2e_tests::workspace_root;
use sf_shared::config::ZenohSettings;

fn deploy_config(name: &str) -> std::path::PathBuf {
    workspace_root().join("deploy/zenoh").join(name)
}

fn load(name: &str) -> zenoh::Config {
    let path = deploy_config(name);
    zenoh::Config::from_file(&path)
        .unwrap_or_else(|e| panic!("{} is not a valid zenoh 1.10 config: {e}", path.display()))
}

fn json(config: &zenoh::Config, key: &str) -> serde_json::Value {
    let text = config
        .get_json(key)
        .unwrap_or_else(|e| panic!("key {key} missing: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("key {key} = {text}: {e}"))
}

#[test]
fn every_deploy_config_loads_and_turns_multicast_scouting_off() {
    for (name, mode) in [
        ("robot.json5", "peer"),
        ("workstation.json5", "peer"),
        ("router.json5", "router"),
    ] {
        let config = load(name);
        assert_eq!(json(&config, "mode"), serde_json::json!(mode), "{name}");
        assert_eq!(
            json(&config, "scouting/multicast/enabled"),
            serde_json::json!(false),
            "{name}"
        );
    }
}

#[test]
fn robot_and_router_listen_on_7447_and_the_workstation_dials_the_robot() {
    let listen = serde_json::json!(["tcp/0.0.0.0:7447"]);
    assert_eq!(json(&load("robot.json5"), "listen/endpoints"), listen);
    assert_eq!(json(&load("router.json5"), "listen/endpoints"), listen);
    let workstation = load("workstation.json5");
    assert_eq!(
        json(&workstation, "listen/endpoints"),
        serde_json::json!([])
    );
    assert_eq!(
        json(&workstation, "connect/endpoints"),
        serde_json::json!(["tcp/ROBOT_IP:7447"])
    );
}

/// Guards the test above: if zenoh accepted unknown keys, loading our files
/// would prove nothing.
#[test]
fn a_misspelt_key_in_a_deploy_config_is_rejected() {
    let text = std::fs::read_to_string(deploy_config("robot.json5")).expect("read robot.json5");
    let typo = text.replace("enabled: false", "enabld: false");
    assert_ne!(typo, text, "robot.json5 no longer sets multicast enabled");
    let error =
        zenoh::Config::from_json5(&typo).expect_err("zenoh accepted the misspelt key `enabld`");
    assert!(error.to_string().contains("enabld"), "{error}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_and_workstation_configs_connect_over_loopback() {
    let port = sf_shared::session::free_loopback_port().expect("free port");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // The files' own endpoints (every interface, a placeholder robot address)
    // are replaced by loopback, as a node's TOML overrides do.
    let robot = ZenohSettings {
        config_file: Some(deploy_config("robot.json5")),
        listen: vec![endpoint.clone()],
        ..ZenohSettings::default()
    };
    let workstation = ZenohSettings {
        config_file: Some(deploy_config("workstation.json5")),
        connect: vec![endpoint],
        ..ZenohSettings::default()
    };
    let robot = sf_shared::session::open(&robot)
        .await
        .expect("open the robot session");
    let workstation = sf_shared::session::open(&workstation)
        .await
        .expect("open the workstation session");

    let key = "follow/deploy-config-test/probe";
    let subscriber = workstation
        .declare_subscriber(key)
        .await
        .expect("declare subscriber");
    // The subscription may reach the robot a moment after the link is up.
    let mut received = None;
    for _ in 0..50 {
        robot.put(key, "hello").await.expect("put");
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(100), subscriber.recv_async()).await
        {
            received = Some(sample.payload().to_bytes().to_vec());
            break;
        }
    }
    assert_eq!(received.as_deref(), Some(&b"hello"[..]));
}
