//! Opening zenoh sessions from our settings.
//!
//! A node either names a zenoh JSON5 file or relies on the defaults; the
//! listen/connect lists and scouting switch in [`ZenohSettings`] are applied
//! on top either way. Multicast scouting is off unless asked for, so tests on
//! loopback and nodes on a shared robot network never find strangers.

use crate::config::ZenohSettings;

/// The largest message a session reassembles from fragments
/// (`transport/link/rx/max_message_size`), bytes. zenoh's default is 1 GiB,
/// which lets any peer make every link of ours buffer a gigabyte. Our
/// largest message is a stereo pair: two 640x480 JPEGs, ~50-120 KB at
/// quality 80 and 1.2 MB at quality 100 of pure noise (docs/deploy.md,
/// measured by tests/tests/deploy_configs.rs); 4 MiB leaves more than three
/// times that. Larger messages are dropped by zenoh, the
/// link stays up. Every shipped config in deploy/zenoh/ sets the same value
/// (tests/tests/deploy_configs.rs).
pub const MAX_MESSAGE_BYTES: usize = 4 * 1024 * 1024;

/// The receive buffer of each link (`transport/link/rx/buffer_size`), bytes:
/// one batch (zenoh's `transport/link/tx/batch_size`, 65535), zenoh's
/// default, set explicitly beside [`MAX_MESSAGE_BYTES`] so that both bounds
/// of what a link may buffer are written down.
pub const RX_BUFFER_BYTES: usize = 65_535;

/// zenoh 1.10's own `max_message_size`: a file that leaves it gets ours.
const ZENOH_DEFAULT_MAX_MESSAGE_BYTES: usize = 1 << 30;

/// Why a session could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The zenoh config file or an override was rejected.
    #[error("zenoh config: {0}")]
    Config(String),
    /// zenoh refused to open (a port in use, an unreachable router in client mode, ...).
    #[error("cannot open zenoh session: {0}")]
    Open(String),
    /// A listener without authentication on an address other than loopback,
    /// and no `[zenoh] insecure_open_lan = true`.
    #[error(
        "refusing to listen without authentication on {0:?}: anyone on that network could drive the robot \
         and read its cameras. Use the secure layout (mutual TLS, deploy/zenoh/secure, docs/deploy.md), \
         listen on loopback, or opt in with [zenoh] insecure_open_lan = true"
    )]
    OpenLan(Vec<String>),
}

/// Builds the zenoh config the settings describe.
pub fn zenoh_config(settings: &ZenohSettings) -> Result<zenoh::Config, SessionError> {
    let mut config = match &settings.config_file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| SessionError::Config(format!("{}: {e}", path.display())))?,
        None => zenoh::Config::default(),
    };
    let set = |config: &mut zenoh::Config, key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| SessionError::Config(format!("{key} = {value}: {e}")))
    };
    if let Some(mode) = &settings.mode {
        set(&mut config, "mode", format!("{mode:?}"))?;
    }
    // A file that sets scouting keeps its choice unless the settings turn it on.
    if settings.config_file.is_none() || settings.multicast_scouting {
        set(
            &mut config,
            "scouting/multicast/enabled",
            settings.multicast_scouting.to_string(),
        )?;
    }
    let list = |endpoints: &[String]| {
        serde_json::to_string(endpoints).unwrap_or_else(|_| "[]".to_string())
    };
    if !settings.listen.is_empty() {
        set(&mut config, "listen/endpoints", list(&settings.listen))?;
    } else if settings.config_file.is_none() {
        // No accidental listener on every interface.
        set(&mut config, "listen/endpoints", "[]".into())?;
    }
    if !settings.connect.is_empty() {
        set(&mut config, "connect/endpoints", list(&settings.connect))?;
    }
    let rx = "transport/link/rx";
    let file_max = config
        .get_json(&format!("{rx}/max_message_size"))
        .ok()
        .and_then(|v| v.parse::<usize>().ok());
    if file_max.is_none_or(|max| max == ZENOH_DEFAULT_MAX_MESSAGE_BYTES) {
        set(
            &mut config,
            &format!("{rx}/max_message_size"),
            MAX_MESSAGE_BYTES.to_string(),
        )?;
        set(
            &mut config,
            &format!("{rx}/buffer_size"),
            RX_BUFFER_BYTES.to_string(),
        )?;
    }
    Ok(config)
}

/// The listeners of `config` that accept peers without authentication on an
/// address other than loopback. Authenticated: `tls/` and `quic/` with
/// `transport/link/tls/enable_mtls` on (the peer must show a certificate our
/// CA signed). Local only: loopback addresses, `localhost`, Unix sockets.
/// Everything else (plain `tcp/0.0.0.0:7447`, a LAN address, a host name,
/// `udp/`, `ws/`, TLS without client certificates) is open to the network.
pub fn open_lan_listeners(config: &zenoh::Config) -> Vec<String> {
    let mtls = config
        .get_json("transport/link/tls/enable_mtls")
        .is_ok_and(|v| v.trim() == "true");
    // zenoh's default mode is peer.
    let mode = config
        .get_json("mode")
        .ok()
        .and_then(|v| serde_json::from_str::<String>(&v).ok())
        .unwrap_or_else(|| "peer".to_string());
    let mut endpoints = Vec::new();
    if let Ok(json) = config.get_json("listen/endpoints") {
        if let Ok(value) = serde_json::from_str::<serde_json::Value>(&json) {
            // One list, or one per mode (zenoh's default: `{ router:
            // ["tcp/[::]:7447"], peer: ["tcp/[::]:0"] }`): this node's mode's.
            let value = match &value {
                serde_json::Value::Object(per_mode) => {
                    per_mode.get(&mode).cloned().unwrap_or_default()
                }
                _ => value,
            };
            if let serde_json::Value::Array(items) = value {
                endpoints.extend(items.iter().filter_map(|v| v.as_str().map(str::to_string)));
            }
        }
    }
    endpoints
        .into_iter()
        .filter(|endpoint| !endpoint_is_authenticated_or_local(endpoint, mtls))
        .collect()
}

fn endpoint_is_authenticated_or_local(endpoint: &str, mtls: bool) -> bool {
    let Some((protocol, rest)) = endpoint.split_once('/') else {
        return false;
    };
    if protocol.starts_with("unixsock") {
        return true;
    }
    if mtls && (protocol == "tls" || protocol == "quic") {
        return true;
    }
    // Address up to zenoh's metadata (`?`) or config (`#`) part.
    let address = rest.split(['?', '#']).next().unwrap_or_default();
    let host = match address.rsplit_once(':') {
        Some((host, _port)) => host,
        None => address,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.eq_ignore_ascii_case("localhost") {
        return true;
    }
    host.parse::<std::net::IpAddr>()
        .is_ok_and(|ip| ip.is_loopback())
}

/// Opens a session. zenoh needs a multi-threaded tokio runtime.
///
/// A listener open to the network without authentication
/// ([`open_lan_listeners`]) is refused unless `settings.insecure_open_lan`,
/// which then logs a warning naming it.
pub async fn open(settings: &ZenohSettings) -> Result<zenoh::Session, SessionError> {
    let config = zenoh_config(settings)?;
    let open_lan = open_lan_listeners(&config);
    if !open_lan.is_empty() {
        if !settings.insecure_open_lan {
            return Err(SessionError::OpenLan(open_lan));
        }
        tracing::warn!(
            endpoints = ?open_lan,
            "insecure_open_lan: listening WITHOUT authentication; anyone on this network can drive the robot and read its cameras (use the secure layout, docs/deploy.md)"
        );
    }
    zenoh::open(config)
        .await
        .map_err(|e| SessionError::Open(e.to_string()))
}

/// A free TCP port on 127.0.0.1 for a test listener. The port is released
/// before zenoh binds it, so a parallel test could in principle take it; the
/// kernel hands out ports in rotation, which makes that unlikely.
pub fn free_loopback_port() -> std::io::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(listener.local_addr()?.port())
}

#[cfg(test)]
#[allow(clippy::disallowed_methods, reason = "test code measures wall time")]
mod tests {
    use super::*;

    #[test]
    fn defaults_turn_scouting_off_and_do_not_listen() {
        let config = zenoh_config(&ZenohSettings::default()).unwrap();
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
        assert!(config.get_json("listen/endpoints").unwrap().contains("[]"));
    }

    #[test]
    fn endpoints_are_applied() {
        let config = zenoh_config(&ZenohSettings::connecting("tcp/127.0.0.1:7447")).unwrap();
        assert!(config
            .get_json("connect/endpoints")
            .unwrap()
            .contains("tcp/127.0.0.1:7447"));
    }

    #[test]
    fn the_default_session_and_a_file_without_a_bound_reassemble_at_most_a_few_stereo_pairs() {
        let bounded = |config: &zenoh::Config| {
            assert_eq!(
                config
                    .get_json("transport/link/rx/max_message_size")
                    .unwrap(),
                MAX_MESSAGE_BYTES.to_string()
            );
            assert_eq!(
                config.get_json("transport/link/rx/buffer_size").unwrap(),
                RX_BUFFER_BYTES.to_string()
            );
        };
        bounded(&zenoh_config(&ZenohSettings::default()).unwrap());
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        std::fs::write(&file, r#"{ mode: "peer" }"#).unwrap();
        bounded(
            &zenoh_config(&ZenohSettings {
                config_file: Some(file.clone()),
                ..ZenohSettings::default()
            })
            .unwrap(),
        );
        // A file's own bound is kept.
        std::fs::write(
            &file,
            r#"{ transport: { link: { rx: { max_message_size: 100000 } } } }"#,
        )
        .unwrap();
        let config = zenoh_config(&ZenohSettings {
            config_file: Some(file),
            ..ZenohSettings::default()
        })
        .unwrap();
        assert_eq!(
            config
                .get_json("transport/link/rx/max_message_size")
                .unwrap(),
            "100000"
        );
    }

    #[test]
    fn only_unauthenticated_listeners_off_loopback_count_as_open_lan() {
        let listeners = |listen: &[&str], mtls: bool| {
            let mut config = zenoh_config(&ZenohSettings {
                listen: listen.iter().map(|s| s.to_string()).collect(),
                ..ZenohSettings::default()
            })
            .unwrap();
            if mtls {
                config
                    .insert_json5("transport/link/tls/enable_mtls", "true")
                    .unwrap();
            }
            open_lan_listeners(&config)
        };
        let local = [
            "tcp/127.0.0.1:7447",
            "tcp/127.0.0.2:7447",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
            "unixsock-stream//tmp/sf.sock",
        ];
        assert!(listeners(&local, false).is_empty());
        for open in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:7447",
            "tcp/192.168.1.10:7447",
            "tcp/robot.lan:7447",
            "udp/0.0.0.0:7447",
            "tls/0.0.0.0:7447",
        ] {
            assert_eq!(listeners(&[open], false), [open], "{open}");
        }
        // Mutual TLS: every peer shows a certificate our CA signed.
        assert!(listeners(&["tls/0.0.0.0:7447", "quic/[::]:7447"], true).is_empty());
        assert_eq!(
            listeners(&["tls/0.0.0.0:7447", "tcp/0.0.0.0:7448"], true),
            ["tcp/0.0.0.0:7448"]
        );
    }

    #[test]
    fn a_file_without_listen_endpoints_gets_zenohs_per_mode_default() {
        // zenoh's peer default listens on every interface; a client's on nothing.
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        for (mode, open) in [("peer", vec!["tcp/[::]:0"]), ("client", vec![])] {
            std::fs::write(&file, format!(r#"{{ mode: "{mode}" }}"#)).unwrap();
            let config = zenoh_config(&ZenohSettings {
                config_file: Some(file.clone()),
                ..ZenohSettings::default()
            })
            .unwrap();
            assert_eq!(open_lan_listeners(&config), open, "{mode}");
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_open_lan_listener_needs_the_opt_in() {
        let port = free_loopback_port().unwrap();
        let endpoint = format!("tcp/0.0.0.0:{port}");
        let err = open(&ZenohSettings::listening(&endpoint))
            .await
            .expect_err("listened on every interface without the opt-in");
        assert!(
            matches!(&err, SessionError::OpenLan(e) if e == std::slice::from_ref(&endpoint)),
            "{err}"
        );
        assert!(err.to_string().contains("insecure_open_lan"), "{err}");
        let session = open(&ZenohSettings {
            insecure_open_lan: true,
            ..ZenohSettings::listening(&endpoint)
        })
        .await
        .expect("the opt-in opens it");
        session.close().await.unwrap();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_oversize_message_is_dropped_and_the_link_keeps_delivering() {
        let port = free_loopback_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let a = open(&ZenohSettings::listening(&endpoint)).await.unwrap();
        let b = open(&ZenohSettings::connecting(&endpoint)).await.unwrap();
        let key = "follow/test/oversize";
        let sub = a.declare_subscriber(key).await.unwrap();
        let put = |payload: Vec<u8>| {
            let b = b.clone();
            async move {
                // Block, so that the sender's queue never drops it instead.
                b.put(key, payload)
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .await
                    .unwrap();
            }
        };
        // The subscription reaches the other side a moment after the link.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        loop {
            put(b"probe".to_vec()).await;
            if let Ok(Ok(_)) =
                tokio::time::timeout(std::time::Duration::from_millis(200), sub.recv_async()).await
            {
                break;
            }
            assert!(std::time::Instant::now() < deadline, "no probe within 10 s");
        }
        while sub.try_recv().ok().flatten().is_some() {}
        let sizes = [MAX_MESSAGE_BYTES + 1024, 100_000, MAX_MESSAGE_BYTES / 2];
        for (i, size) in sizes.iter().enumerate() {
            let mut payload = vec![0u8; *size];
            payload[0] = u8::try_from(i).unwrap();
            put(payload).await;
        }
        put(b"last".to_vec()).await;
        let mut received = Vec::new();
        loop {
            let sample = tokio::time::timeout(std::time::Duration::from_secs(10), sub.recv_async())
                .await
                .expect("the link stopped delivering after the oversize message")
                .unwrap();
            let payload = sample.payload().to_bytes();
            if payload.as_ref() == b"last" {
                break;
            }
            received.push(payload.len());
        }
        assert_eq!(
            received,
            [100_000, MAX_MESSAGE_BYTES / 2],
            "the oversize message was delivered, or a message after it was lost"
        );
    }

    #[test]
    fn a_bad_endpoint_is_a_config_error() {
        let err = zenoh_config(&ZenohSettings::connecting("nonsense")).unwrap_err();
        assert!(matches!(err, SessionError::Config(_)), "{err}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn two_sessions_on_loopback_exchange_a_sample() {
        let port = free_loopback_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let a = open(&ZenohSettings::listening(&endpoint)).await.unwrap();
        let b = open(&ZenohSettings::connecting(&endpoint)).await.unwrap();
        let sub = a.declare_subscriber("follow/test/x").await.unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let sample = loop {
            b.put("follow/test/x", "hello").await.unwrap();
            if let Ok(Ok(s)) =
                tokio::time::timeout(std::time::Duration::from_millis(200), sub.recv_async()).await
            {
                break s;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "no sample within 10 s"
            );
        };
        assert_eq!(sample.payload().to_bytes().as_ref(), b"hello");
    }
}
