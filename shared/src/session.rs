//! Opening zenoh sessions from our settings.
//!
//! A node either names a zenoh JSON5 file or relies on the defaults; the
//! listen/connect lists and scouting switch in [`ZenohSettings`] are applied
//! on top either way. Multicast scouting is off unless asked for, so tests on
//! loopback and nodes on a shared robot network never find strangers.

use crate::config::ZenohSettings;

/// Why a session could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The zenoh config file or an override was rejected.
    #[error("zenoh config: {0}")]
    Config(String),
    /// zenoh refused to open (a port in use, an unreachable router in client mode, ...).
    #[error("cannot open zenoh session: {0}")]
    Open(String),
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
    Ok(config)
}

/// Opens a session. zenoh needs a multi-threaded tokio runtime.
pub async fn open(settings: &ZenohSettings) -> Result<zenoh::Session, SessionError> {
    let config = zenoh_config(settings)?;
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
