//! `sf-rest-router`: a zenoh router with the REST plugin linked in.
//!
//! The same as `zenohd -c CONFIG --rest-http-port ADDR` with a REST plugin
//! that needs no shared library: zenohd 1.10 loads plugins only with
//! `dlopen`, and a `libzenoh_plugin_rest.so` must be built by the very same
//! rustc and zenoh version as the zenohd that loads it.
//!
//! ```text
//! sf-rest-router [-c CONFIG.json5] [--listen ENDPOINT]... [--rest-http-port ADDR]
//! ```
//!
//! `--listen` replaces the config's listen endpoints, `--rest-http-port`
//! sets `plugins/rest/http_port` (default `127.0.0.1:8000`). Once the router
//! listens and the HTTP server is up it prints one line, `ready <ADDR>`, on
//! stdout; it runs until SIGINT or SIGTERM.

use anyhow::{bail, Context, Result};
use zenoh::internal::plugins::PluginsManager;
use zenoh::internal::runtime::RuntimeBuilder;
use zenoh::Config;

struct Args {
    config: Option<String>,
    listen: Vec<String>,
    http: String,
}

const USAGE: &str =
    "usage: sf-rest-router [-c CONFIG.json5] [--listen ENDPOINT]... [--rest-http-port ADDR]";

fn parse_args() -> Result<Args> {
    let mut args = Args {
        config: None,
        listen: Vec::new(),
        http: "127.0.0.1:8000".into(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| {
            it.next()
                .with_context(|| format!("{name} needs a value\n{USAGE}"))
        };
        match arg.as_str() {
            "-c" | "--config" => args.config = Some(value("-c")?),
            "--listen" | "-l" => args.listen.push(value("--listen")?),
            "--rest-http-port" => args.http = value("--rest-http-port")?,
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            other => bail!("unknown argument {other:?}\n{USAGE}"),
        }
    }
    Ok(args)
}

fn config(args: &Args) -> Result<Config> {
    let mut config = match &args.config {
        Some(path) => Config::from_file(path)
            .map_err(|e| anyhow::anyhow!("{path}: not a zenoh 1.10 config: {e}"))?,
        None => Config::default(),
    };
    let set = |config: &mut Config, key: &str, json5: String| {
        config
            .insert_json5(key, &json5)
            .map_err(|e| anyhow::anyhow!("{key} = {json5}: {e}"))
    };
    set(&mut config, "mode", r#""router""#.into())?;
    if !args.listen.is_empty() {
        let endpoints = format!("{:?}", args.listen);
        set(&mut config, "listen/endpoints", endpoints)?;
    }
    set(
        &mut config,
        "plugins/rest/http_port",
        format!("{:?}", args.http),
    )?;
    Ok(config)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    zenoh::init_log_from_env_or("error");
    let args = parse_args()?;
    let config = config(&args)?;
    let mut plugins = PluginsManager::static_plugins_only();
    // required: a REST plugin that fails to start (port taken) stops the router.
    plugins.declare_static_plugin::<zenoh_plugin_rest::RestPlugin, &str>("rest", true);
    let mut runtime = RuntimeBuilder::new(config)
        .plugins_manager(plugins)
        .build()
        .await
        .map_err(|e| anyhow::anyhow!("building the router: {e}"))?;
    runtime
        .start()
        .await
        .map_err(|e| anyhow::anyhow!("starting the router: {e}"))?;
    let session = zenoh::session::init(runtime.into())
        .await
        .map_err(|e| anyhow::anyhow!("router session: {e}"))?;
    let plugin_up = tokio::net::TcpStream::connect(&args.http).await.is_ok();
    if !plugin_up {
        bail!("the REST plugin is not listening on {}", args.http);
    }
    println!("ready {}", args.http);

    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("SIGTERM handler")?;
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing: {e}"))?;
    Ok(())
}
