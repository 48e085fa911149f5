//! Bench: one message per stereo pair, or two halves paired on the server,
//! over a lossy link. The numbers behind `sf_shared::pairing`'s default
//! budget; see `docs/transport.md`.
//!
//! Streams real 640x480 JPEG pairs (made by `make_stereo_jpegs.py`) at 15 Hz
//! from a "robot" zenoh session to a "server" session, both on 127.0.0.1
//! with multicast scouting off, through a userspace lossy link
//! ([`lossy_link`]). For each link condition and each mode it prints the
//! complete pairs delivered, pair latency from publish to completion, and
//! the bytes that crossed the link.
//!
//! ```text
//! cargo bench -p e2e-tests --bench pair_transport -- [--seconds 8] [--quality 80] [--only tcp]
//! ```
#![allow(clippy::disallowed_methods, reason = "test code measures wall time")]

mod lossy_link;

use std::{
    net::SocketAddr,
    path::{Path, PathBuf},
    sync::{Arc, Mutex},
    time::Duration,
};

use anyhow::{bail, Context as _};
use clap::Parser;
use lossy_link::{Impairment, LossyLink};
use sf_shared::{
    config::ZenohSettings,
    keys::{self, RobotKeys},
    pairing::{encode_for_transport, FramePairer, PairerStats, HALF_BATCH_BUDGET_BYTES},
    session,
    wire::{self, CameraSettings, MessageKind, StereoFrame, StereoImages},
};
use zenoh::{
    qos::{CongestionControl, Priority},
    Wait as _,
};

const FRAME_RATE_HZ: f64 = 15.0;
const ROBOT: &str = "bench-robot";

#[derive(Debug, Parser)]
struct Args {
    /// Folder written by make_stereo_jpegs.py (holds q80/, q90/).
    #[arg(long, default_value = "target/bench-data")]
    data: PathBuf,
    /// JPEG quality subfolder to stream.
    #[arg(long, default_value_t = 80)]
    quality: u8,
    /// Measured seconds per condition and mode.
    #[arg(long, default_value_t = 8.0)]
    seconds: f64,
    /// Run only the conditions whose name contains this.
    #[arg(long)]
    only: Option<String>,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Transport {
    Udp,
    Tcp,
}

#[derive(Debug, Clone, Copy)]
struct Condition {
    name: &'static str,
    transport: Transport,
    impairment: Impairment,
}

#[derive(Debug, Clone, Copy)]
struct Mode {
    name: &'static str,
    max_message_bytes: usize,
}

const MODES: [Mode; 2] = [
    Mode {
        name: "one message",
        max_message_bytes: usize::MAX,
    },
    Mode {
        name: "two halves",
        max_message_bytes: 0,
    },
];

fn conditions() -> Vec<Condition> {
    let ms = Duration::from_millis;
    let udp = |name, packet_loss| Condition {
        name,
        transport: Transport::Udp,
        impairment: Impairment {
            packet_loss,
            delay: ms(5),
            ..Impairment::default()
        },
    };
    let tcp = |name, rate_mb: f64, stall| Condition {
        name,
        transport: Transport::Tcp,
        impairment: Impairment {
            delay: ms(10),
            rate_bytes_per_s: Some(rate_mb * 1e6),
            stall,
            ..Impairment::default()
        },
    };
    vec![
        udp("udp clean, 5 ms", 0.0),
        udp("udp 0.2% pkt loss", 0.002),
        udp("udp 1% pkt loss", 0.01),
        tcp("tcp 3 MB/s, 10 ms", 3.0, None),
        tcp("tcp 1.2 MB/s (congested)", 1.2, None),
        tcp(
            "tcp 3 MB/s, 250 ms stall/2 s",
            3.0,
            Some((ms(2000), ms(250))),
        ),
    ]
}

/// One left/right JPEG pair from disk.
#[derive(Debug, Clone)]
struct JpegPair {
    left: Vec<u8>,
    right: Vec<u8>,
}

fn load_pairs(folder: &Path) -> anyhow::Result<Vec<JpegPair>> {
    let mut pairs = Vec::new();
    for index in 0.. {
        let left = folder.join(format!("{index:03}_left.jpg"));
        let right = folder.join(format!("{index:03}_right.jpg"));
        if !left.is_file() {
            break;
        }
        pairs.push(JpegPair {
            left: std::fs::read(&left).with_context(|| format!("reading {}", left.display()))?,
            right: std::fs::read(&right).with_context(|| format!("reading {}", right.display()))?,
        });
    }
    if pairs.is_empty() {
        bail!(
            "no JPEG pairs in {}: run `python3 tests/benches/make_stereo_jpegs.py {}` first (see its header for the venv)",
            folder.display(),
            folder.parent().unwrap_or(folder).display()
        );
    }
    Ok(pairs)
}

fn sizes_line(folder: &Path) -> Option<String> {
    let pairs = load_pairs(folder).ok()?;
    let mut singles: Vec<usize> = pairs
        .iter()
        .flat_map(|p| [p.left.len(), p.right.len()])
        .collect();
    singles.sort_unstable();
    let mut both: Vec<usize> = pairs.iter().map(|p| p.left.len() + p.right.len()).collect();
    both.sort_unstable();
    Some(format!(
        "{}: {} pairs, JPEG bytes min {} median {} max {}, pair median {} max {}",
        folder.display(),
        pairs.len(),
        singles[0],
        singles[singles.len() / 2],
        singles[singles.len() - 1],
        both[both.len() / 2],
        both[both.len() - 1]
    ))
}

fn frame(sequence: u64, jpegs: &JpegPair, quality: u8) -> StereoFrame {
    let now = sf_shared::unix_time_ns();
    StereoFrame {
        robot_id: ROBOT.to_string(),
        run_id: 1,
        sequence,
        left_capture_ns: now,
        right_capture_ns: now,
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: FRAME_RATE_HZ as f32,
            jpeg_quality: quality,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg: jpegs.left.clone(),
            right_jpeg: jpegs.right.clone(),
        },
    }
}

/// What the server saw.
#[derive(Debug, Default)]
struct ServerLog {
    pairer: FramePairer,
    messages: u64,
    undecodable: u64,
    /// Sequence and publish-to-complete latency of each emitted pair.
    pairs: Vec<(u64, f64)>,
}

/// One row of the table.
#[derive(Debug)]
struct Row {
    condition: &'static str,
    mode: &'static str,
    sent_pairs: u64,
    sent_messages: u64,
    delivered: u64,
    latencies_ms: Vec<f64>,
    wire_bytes: u64,
    link_dropped_bytes: u64,
    orphans: u64,
    seconds: f64,
}

fn free_udp_port() -> std::io::Result<u16> {
    Ok(std::net::UdpSocket::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

async fn run_one(
    args: &Args,
    condition: &Condition,
    mode: &Mode,
    pairs: &[JpegPair],
    seed: u64,
) -> anyhow::Result<Row> {
    let (scheme, port) = match condition.transport {
        Transport::Udp => ("udp", free_udp_port()?),
        Transport::Tcp => ("tcp", session::free_loopback_port()?),
    };
    let upstream: SocketAddr = format!("127.0.0.1:{port}").parse()?;
    let link = match condition.transport {
        Transport::Udp => LossyLink::udp(upstream, condition.impairment, seed).await?,
        Transport::Tcp => LossyLink::tcp(upstream, condition.impairment).await?,
    };
    let server = session::open(&ZenohSettings::listening(&format!("{scheme}/{upstream}"))).await?;
    let log = Arc::new(Mutex::new(ServerLog::default()));
    let subscriber = server
        .declare_subscriber(keys::all_stereo())
        .await
        .map_err(|e| anyhow::anyhow!("subscriber: {e}"))?;
    let server_task = {
        let log = log.clone();
        tokio::spawn(async move {
            while let Ok(sample) = subscriber.recv_async().await {
                let payload = sample.payload().to_bytes();
                let now = sf_shared::unix_time_ns();
                let Ok(mut log) = log.lock() else { break };
                log.messages += 1;
                match wire::decode::<StereoFrame>(&payload) {
                    Ok(frame) => {
                        if let Some(pair) = log.pairer.accept(frame) {
                            let latency_ms = now.saturating_sub(pair.capture_ns()) as f64 / 1e6;
                            log.pairs.push((pair.sequence, latency_ms));
                        }
                    }
                    Err(_) => log.undecodable += 1,
                }
            }
        })
    };
    let robot = session::open(&ZenohSettings::connecting(&format!(
        "{scheme}/{}",
        link.addr
    )))
    .await?;
    let keys = RobotKeys::new(ROBOT)?;
    let publisher = robot
        .declare_publisher(keys.stereo())
        .encoding(MessageKind::StereoFrame.encoding())
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::DataHigh)
        .await
        .map_err(|e| anyhow::anyhow!("publisher: {e}"))?;

    let mut ticker = tokio::time::interval(Duration::from_secs_f64(1.0 / FRAME_RATE_HZ));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut sequence = 0u64;
    let publish = |sequence: u64| -> anyhow::Result<u64> {
        let out = encode_for_transport(
            frame(
                sequence,
                &pairs[sequence as usize % pairs.len()],
                args.quality,
            ),
            mode.max_message_bytes,
        );
        let mut messages = 0;
        for payload in out.payloads() {
            publisher
                .put(payload.to_vec())
                .wait()
                .map_err(|e| anyhow::anyhow!("put: {e}"))?;
            messages += 1;
        }
        Ok(messages)
    };

    // Warm up over the clean link until a pair gets through.
    let warm_deadline = tokio::time::Instant::now() + Duration::from_secs(15);
    loop {
        ticker.tick().await;
        publish(sequence)?;
        sequence += 1;
        let got = log.lock().map(|l| !l.pairs.is_empty()).unwrap_or(false);
        if got {
            break;
        }
        if tokio::time::Instant::now() > warm_deadline {
            bail!(
                "{}: no pair arrived over the clean link within 15 s",
                condition.name
            );
        }
    }
    // Let the warm-up frames drain before measuring.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let first_measured = sequence;
    link.enable();
    let stats_before = log.lock().map(|l| l.pairer.stats()).unwrap_or_default();

    let frames = (args.seconds * FRAME_RATE_HZ).round() as u64;
    let started = tokio::time::Instant::now();
    let mut sent_messages = 0;
    for _ in 0..frames {
        ticker.tick().await;
        sent_messages += publish(sequence)?;
        sequence += 1;
    }
    let seconds = started.elapsed().as_secs_f64();
    tokio::time::sleep(Duration::from_millis(1000)).await;

    let counters = link.counters();
    let wire_bytes = counters
        .forwarded_bytes
        .load(std::sync::atomic::Ordering::Relaxed);
    let link_dropped_bytes = counters
        .dropped_bytes
        .load(std::sync::atomic::Ordering::Relaxed);
    let (delivered, latencies_ms, orphans) = {
        let log = log
            .lock()
            .map_err(|_| anyhow::anyhow!("server log poisoned"))?;
        let measured: Vec<f64> = log
            .pairs
            .iter()
            .filter(|(seq, _)| *seq >= first_measured)
            .map(|(_, ms)| *ms)
            .collect();
        let after = log.pairer.stats();
        let orphan = |s: &PairerStats| s.dropped_stale + s.dropped_superseded;
        (
            measured.len() as u64,
            measured,
            orphan(&after) - orphan(&stats_before) + log.pairer.pending_halves() as u64,
        )
    };
    drop(publisher);
    let _ = robot.close().await;
    let _ = server.close().await;
    server_task.abort();
    drop(link);
    Ok(Row {
        condition: condition.name,
        mode: mode.name,
        sent_pairs: frames,
        sent_messages,
        delivered,
        latencies_ms,
        wire_bytes,
        link_dropped_bytes,
        orphans,
        seconds,
    })
}

fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let index = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted.get(index).copied()
}

fn print_table(rows: &mut [Row]) {
    println!();
    println!(
        "| condition | mode | msgs/pair | pairs sent | complete pairs | fraction | pairs/s | latency p50 ms | latency p95 ms | orphan halves | link MB/s delivered | link MB dropped |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for row in rows.iter_mut() {
        row.latencies_ms.sort_by(f64::total_cmp);
        let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
        println!(
            "| {} | {} | {} | {} | {} | {:.3} | {:.1} | {} | {} | {} | {:.2} | {:.2} |",
            row.condition,
            row.mode,
            row.sent_messages as f64 / row.sent_pairs.max(1) as f64,
            row.sent_pairs,
            row.delivered,
            row.delivered as f64 / row.sent_pairs.max(1) as f64,
            row.delivered as f64 / row.seconds,
            fmt(percentile(&row.latencies_ms, 0.5)),
            fmt(percentile(&row.latencies_ms, 0.95)),
            row.orphans,
            row.wire_bytes as f64 / 1e6 / row.seconds,
            row.link_dropped_bytes as f64 / 1e6,
        );
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    zenoh::init_log_from_env_or("error");
    let args = Args::parse();
    if let Err(err) = run(args).await {
        eprintln!("pair_transport: {err:#}");
        std::process::exit(2);
    }
}

async fn run(args: Args) -> anyhow::Result<()> {
    // cargo runs benches from the package directory; the data folder is
    // relative to the workspace root.
    let data = if args.data.is_relative() {
        e2e_tests::workspace_root().join(&args.data)
    } else {
        args.data.clone()
    };
    let folder = data.join(format!("q{}", args.quality));
    let pairs = load_pairs(&folder)?;
    for quality in [80, 90] {
        if let Some(line) = sizes_line(&data.join(format!("q{quality}"))) {
            println!("{line}");
        }
    }
    let sample = wire::encode(&frame(0, &pairs[0], args.quality)).len();
    println!(
        "streaming q{} at {FRAME_RATE_HZ} Hz, {} s per run; encoded pair message {sample} B (split budget: {HALF_BATCH_BUDGET_BYTES} B, zenoh batch 65535 B)",
        args.quality, args.seconds
    );
    let mut rows = Vec::new();
    for (index, condition) in conditions().iter().enumerate() {
        if let Some(only) = &args.only {
            if !condition.name.contains(only.as_str()) {
                continue;
            }
        }
        for mode in &MODES {
            let row = run_one(&args, condition, mode, &pairs, 0x5EED + index as u64).await?;
            eprintln!(
                "  {:<32} {:<12} {}/{} complete",
                row.condition, row.mode, row.delivered, row.sent_pairs
            );
            rows.push(row);
        }
    }
    print_table(&mut rows);
    Ok(())
}
