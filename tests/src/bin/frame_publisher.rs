//! Test peer: publishes payloads on `follow/<robot>/stereo` from a separate
//! process, for the two-process wire tests.
//!
//! Sends, in order: the `--garbage` payloads (raw bytes, our encoding string,
//! so the subscriber must reject them itself), then one `StereoFrame` built
//! from the two image files.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::Parser;
use sf_shared::{
    config::ZenohSettings,
    keys::RobotKeys,
    wire::{self, CameraSettings, MessageKind, StereoFrame, StereoImages},
};

#[derive(Debug, Parser)]
struct Args {
    /// Endpoint of the subscriber to connect to.
    #[arg(long)]
    connect: String,
    /// Robot id.
    #[arg(long, default_value = "test-robot")]
    robot: String,
    /// Left JPEG file.
    #[arg(long)]
    left: PathBuf,
    /// Right JPEG file.
    #[arg(long)]
    right: PathBuf,
    /// Corruptions to send before the real frame: truncated, foreign, version, trailing.
    #[arg(long, value_delimiter = ',')]
    garbage: Vec<String>,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let left_jpeg =
        std::fs::read(&args.left).with_context(|| format!("reading {}", args.left.display()))?;
    let right_jpeg =
        std::fs::read(&args.right).with_context(|| format!("reading {}", args.right.display()))?;
    let frame = StereoFrame {
        robot_id: args.robot.clone(),
        run_id: 1,
        sequence: 1,
        left_capture_ns: sf_shared::unix_time_ns(),
        right_capture_ns: sf_shared::unix_time_ns(),
        camera: CameraSettings {
            width_px: 640,
            height_px: 480,
            frame_rate_hz: 15.0,
            jpeg_quality: 90,
            exposure: None,
        },
        images: StereoImages::Pair {
            left_jpeg,
            right_jpeg,
        },
    };
    let good = wire::encode(&frame);
    let keys = RobotKeys::new(&args.robot)?;
    let session = sf_shared::session::open(&ZenohSettings::connecting(&args.connect)).await?;
    // Block, not the stream's usual Drop: the five payloads leave in one
    // burst and each must arrive (a loaded machine's queue otherwise drops
    // the tail of the burst, and the test sees only the first ones).
    let publisher = session
        .declare_publisher(keys.stereo())
        .encoding(MessageKind::StereoFrame.encoding().as_str())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    for kind in &args.garbage {
        let payload = match kind.as_str() {
            "truncated" => good[..good.len() / 2].to_vec(),
            "foreign" => std::fs::read(&args.left)?,
            "version" => {
                let mut bad = good.clone();
                bad[4] = 0x7F;
                bad
            }
            "trailing" => {
                let mut bad = good.clone();
                bad.push(0);
                bad
            }
            other => anyhow::bail!("unknown garbage kind {other}"),
        };
        publisher
            .put(payload)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    publisher
        .put(good)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // Let the batch leave before the session closes.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}
