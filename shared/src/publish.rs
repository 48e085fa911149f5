//! Publishing a stream: bincode on its key, its JSON view on the mirror key.
//!
//! Nodes publish every message through a [`StreamPublisher`], declared once
//! per stream and kept:
//!
//! ```text
//! follow/<robot>/<stream>        application/x-bincode;<Kind>/v2   the real stream
//! follow/<robot>/json/<stream>   application/json                  tap::JsonView of it
//! ```
//!
//! The mirror exists for generic taps (zenoh-cli `--decoder json`, the REST
//! plugin); nodes never read it. Mirroring frames at camera rate would only
//! cost CPU on the robot, so a [`MirrorRate`] can cap it: the default for
//! `StereoFrame` is at most 5 lines a second, every other kind is mirrored in
//! full. Quality of service follows the kind ([`StreamOptions::for_kind`]):
//! frames drop under congestion, operator commands block rather than vanish.

use std::marker::PhantomData;
use std::time::{Duration, Instant};

use zenoh::bytes::Encoding;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait as _};

use crate::keys::{self, InvalidName, RobotKeys};
use crate::tap::JsonView;
use crate::wire::{self, MessageKind};

/// Why a stream could not be declared or a message not be published.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// The key has no JSON mirror (outside `follow/<robot>/...`) or a name is invalid.
    #[error("cannot publish on {key:?}: {reason}")]
    BadKey {
        /// The key asked for.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// zenoh refused a declaration.
    #[error("declaring {what} on {key}: {detail}")]
    Declare {
        /// `publisher` or `liveliness token`.
        what: &'static str,
        /// The key expression.
        key: String,
        /// zenoh's message.
        detail: String,
    },
    /// The message does not encode (over the wire's size limit).
    #[error("encoding for {key}: {cause}")]
    Encode {
        /// The key expression.
        key: String,
        /// Why.
        cause: wire::WireError,
    },
    /// zenoh refused a put (session closed, ...).
    #[error("publishing on {key}: {detail}")]
    Put {
        /// The key expression.
        key: String,
        /// zenoh's message.
        detail: String,
    },
}

impl From<InvalidName> for PublishError {
    fn from(err: InvalidName) -> Self {
        PublishError::BadKey {
            key: err.name.clone(),
            reason: err.to_string(),
        }
    }
}

/// How often the JSON mirror gets a line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MirrorRate {
    /// Every message.
    Every,
    /// At most one message per interval (the first after the interval passes).
    AtMostEvery(Duration),
    /// No mirror at all.
    Off,
}

/// Decides which messages go to the mirror; pure, so it is tested with
/// made-up instants.
#[derive(Debug, Clone)]
pub struct MirrorGate {
    rate: MirrorRate,
    last: Option<Instant>,
}

impl MirrorGate {
    /// A gate for `rate`.
    pub fn new(rate: MirrorRate) -> Self {
        Self { rate, last: None }
    }

    /// Whether a message arriving at `now` is mirrored (and, if so, counts as the last one).
    pub fn admit(&mut self, now: Instant) -> bool {
        let admitted = match self.rate {
            MirrorRate::Every => true,
            MirrorRate::Off => false,
            MirrorRate::AtMostEvery(interval) => self
                .last
                .is_none_or(|last| now.saturating_duration_since(last) >= interval),
        };
        if admitted {
            self.last = Some(now);
        }
        admitted
    }
}

/// Quality of service and mirroring of one stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamOptions {
    /// zenoh priority of the binary stream (the mirror goes one step lower).
    pub priority: Priority,
    /// What a put does when the link is congested.
    pub congestion_control: CongestionControl,
    /// Send without batching (lower latency for small, urgent messages).
    pub express: bool,
    /// JSON mirror rate.
    pub mirror: MirrorRate,
}

impl StreamOptions {
    /// The options each kind is published with unless a node overrides them.
    pub fn for_kind(kind: MessageKind) -> Self {
        let (priority, congestion_control, express, mirror) = match kind {
            MessageKind::StereoFrame => (
                Priority::DataHigh,
                CongestionControl::Drop,
                false,
                MirrorRate::AtMostEvery(Duration::from_millis(200)),
            ),
            MessageKind::TargetEstimate => (
                Priority::InteractiveHigh,
                CongestionControl::Drop,
                true,
                MirrorRate::Every,
            ),
            MessageKind::Command => (
                Priority::InteractiveHigh,
                CongestionControl::Block,
                true,
                MirrorRate::Every,
            ),
            MessageKind::RobotStatus => (
                Priority::Data,
                CongestionControl::Drop,
                false,
                MirrorRate::Every,
            ),
            MessageKind::Telemetry => (
                Priority::DataLow,
                CongestionControl::Drop,
                false,
                MirrorRate::Every,
            ),
        };
        Self {
            priority,
            congestion_control,
            express,
            mirror,
        }
    }

    /// The same options with another mirror rate.
    pub fn with_mirror(self, mirror: MirrorRate) -> Self {
        Self { mirror, ..self }
    }
}

/// What one [`StreamPublisher::put`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PutReport {
    /// Bytes of the binary payload (envelope included).
    pub binary_bytes: usize,
    /// Bytes of the JSON line, when the message was mirrored.
    pub mirrored_bytes: Option<usize>,
}

/// One stream of messages of type `M`: bincode on its key, JSON on its mirror.
#[derive(Debug)]
pub struct StreamPublisher<M> {
    binary: Publisher<'static>,
    mirror: Option<Publisher<'static>>,
    gate: MirrorGate,
    key: String,
    _message: PhantomData<fn(&M)>,
}

impl<M: JsonView> StreamPublisher<M> {
    /// Declares the stream on `key` (built with [`RobotKeys`]) with the kind's
    /// default options.
    pub async fn declare(session: &Session, key: &str) -> Result<Self, PublishError> {
        Self::declare_blocking(session, key)
    }

    /// Declares the stream with explicit options.
    pub async fn declare_with(
        session: &Session,
        key: &str,
        options: StreamOptions,
    ) -> Result<Self, PublishError> {
        Self::declare_with_blocking(session, key, options)
    }

    /// [`Self::declare`] for threads outside an async runtime (the perception
    /// server's worker). zenoh 1.x resolves declarations and puts
    /// synchronously either way (its futures are `ready(self.wait())`), so the
    /// async methods are thin wrappers over these.
    pub fn declare_blocking(session: &Session, key: &str) -> Result<Self, PublishError> {
        Self::declare_with_blocking(session, key, StreamOptions::for_kind(M::KIND))
    }

    /// [`Self::declare_with`] for threads outside an async runtime.
    pub fn declare_with_blocking(
        session: &Session,
        key: &str,
        options: StreamOptions,
    ) -> Result<Self, PublishError> {
        let mirror_key = keys::json_mirror(key).ok_or_else(|| PublishError::BadKey {
            key: key.to_string(),
            reason: "not a stream key of the form follow/<robot>/<stream>".into(),
        })?;
        let declare_error = |key: &str, err: zenoh::Error| PublishError::Declare {
            what: "publisher",
            key: key.to_string(),
            detail: err.to_string(),
        };
        let binary = session
            .declare_publisher(key.to_string())
            .encoding(Encoding::from(M::KIND.encoding()))
            .priority(options.priority)
            .congestion_control(options.congestion_control)
            .express(options.express)
            .wait()
            .map_err(|e| declare_error(key, e))?;
        let mirror = if options.mirror == MirrorRate::Off {
            None
        } else {
            Some(
                session
                    .declare_publisher(mirror_key.clone())
                    .encoding(Encoding::APPLICATION_JSON)
                    .priority(lower(options.priority))
                    .congestion_control(CongestionControl::Drop)
                    .wait()
                    .map_err(|e| declare_error(&mirror_key, e))?,
            )
        };
        Ok(Self {
            binary,
            mirror,
            gate: MirrorGate::new(options.mirror),
            key: key.to_string(),
            _message: PhantomData,
        })
    }

    /// The binary stream's key.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Publishes `message` in bincode and, when the gate admits it, its JSON view.
    pub async fn put(&mut self, message: &M) -> Result<PutReport, PublishError> {
        self.put_blocking(message)
    }

    /// [`Self::put`] for threads outside an async runtime.
    pub fn put_blocking(&mut self, message: &M) -> Result<PutReport, PublishError> {
        let bytes = wire::try_encode(message).map_err(|cause| PublishError::Encode {
            key: self.key.clone(),
            cause,
        })?;
        let binary_bytes = bytes.len();
        self.binary
            .put(bytes)
            .wait()
            .map_err(|e| PublishError::Put {
                key: self.key.clone(),
                detail: e.to_string(),
            })?;
        let mut mirrored_bytes = None;
        if let Some(mirror) = &self.mirror {
            if self.gate.admit(crate::monotonic_now()) {
                let line = message.json_view().to_string();
                mirrored_bytes = Some(line.len());
                mirror.put(line).wait().map_err(|e| PublishError::Put {
                    key: mirror.key_expr().to_string(),
                    detail: e.to_string(),
                })?;
            }
        }
        Ok(PutReport {
            binary_bytes,
            mirrored_bytes,
        })
    }
}

/// The perception server's annotated preview: JPEGs on `follow/<robot>/preview`
/// with the encoding `image/jpeg`, so any tap can save or show them, at a low
/// rate set by the caller (every frame would cost the link as much as the
/// stereo stream itself).
#[derive(Debug)]
pub struct PreviewPublisher {
    publisher: Publisher<'static>,
    gate: MirrorGate,
    key: String,
}

impl PreviewPublisher {
    /// Declares the preview of `robot`, sending at most one image per `interval`.
    pub async fn declare(
        session: &Session,
        robot: &RobotKeys,
        interval: Duration,
    ) -> Result<Self, PublishError> {
        let key = robot.preview();
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(Encoding::IMAGE_JPEG)
            .priority(Priority::DataLow)
            .congestion_control(CongestionControl::Drop)
            .await
            .map_err(|e| PublishError::Declare {
                what: "publisher",
                key: key.clone(),
                detail: e.to_string(),
            })?;
        Ok(Self {
            publisher,
            gate: MirrorGate::new(MirrorRate::AtMostEvery(interval)),
            key,
        })
    }

    /// Whether an image made now would be sent: ask before spending time
    /// drawing and encoding it.
    pub fn due(&self, now: Instant) -> bool {
        self.gate.clone().admit(now)
    }

    /// Sends `jpeg` if the interval has passed since the last one; `true` if sent.
    pub async fn offer(&mut self, jpeg: Vec<u8>) -> Result<bool, PublishError> {
        if !self.gate.admit(crate::monotonic_now()) {
            return Ok(false);
        }
        self.publisher
            .put(jpeg)
            .await
            .map_err(|e| PublishError::Put {
                key: self.key.clone(),
                detail: e.to_string(),
            })?;
        Ok(true)
    }
}

/// One step less urgent than `priority` (the mirror never competes with its stream).
fn lower(priority: Priority) -> Priority {
    match priority {
        Priority::RealTime => Priority::InteractiveHigh,
        Priority::InteractiveHigh => Priority::InteractiveLow,
        Priority::InteractiveLow => Priority::DataHigh,
        Priority::DataHigh => Priority::Data,
        Priority::Data => Priority::DataLow,
        Priority::DataLow | Priority::Background => Priority::Background,
    }
}

/// Declares the node's liveliness token `follow/<robot>/alive/<node>`. Keep
/// it for the life of the node: dropping it tells everyone the node is gone.
pub async fn declare_alive(
    session: &Session,
    robot: &RobotKeys,
    node: &str,
) -> Result<LivelinessToken, PublishError> {
    let key = robot.alive(node)?;
    declare_token(session, key).await
}

/// Declares a perception server's token `follow/_servers/alive/<server>`
/// (see [`crate::assignment`]).
pub async fn declare_server_alive(
    session: &Session,
    server_id: &str,
) -> Result<LivelinessToken, PublishError> {
    let key = keys::server_alive(server_id)?;
    declare_token(session, key).await
}

async fn declare_token(session: &Session, key: String) -> Result<LivelinessToken, PublishError> {
    session
        .liveliness()
        .declare_token(key.clone())
        .await
        .map_err(|e| PublishError::Declare {
            what: "liveliness token",
            key,
            detail: e.to_string(),
        })
}

#[cfg(test)]
#[allow(clippy::disallowed_methods, reason = "test code measures wall time")]
mod tests {
    use super::*;
    use crate::wire::{TargetEstimate, Telemetry};

    #[test]
    fn every_message_passes_an_every_gate_and_none_an_off_gate() {
        let now = Instant::now();
        let mut every = MirrorGate::new(MirrorRate::Every);
        let mut off = MirrorGate::new(MirrorRate::Off);
        for _ in 0..3 {
            assert!(every.admit(now));
            assert!(!off.admit(now));
        }
    }

    #[test]
    fn a_capped_gate_admits_one_message_per_interval() {
        let start = Instant::now();
        let mut gate = MirrorGate::new(MirrorRate::AtMostEvery(Duration::from_millis(200)));
        // 30 Hz for one second: 5 admitted (t = 0, 200, 400, 600, 800 ms, rounded up to the next frame).
        let admitted = (0..30u64)
            .filter(|i| gate.admit(start + Duration::from_micros(i * 33_334)))
            .count();
        assert_eq!(admitted, 5);
    }

    #[test]
    fn frames_are_capped_and_other_kinds_mirrored_in_full_by_default() {
        assert_eq!(
            StreamOptions::for_kind(MessageKind::StereoFrame).mirror,
            MirrorRate::AtMostEvery(Duration::from_millis(200))
        );
        for kind in [
            MessageKind::TargetEstimate,
            MessageKind::RobotStatus,
            MessageKind::Command,
            MessageKind::Telemetry,
        ] {
            assert_eq!(StreamOptions::for_kind(kind).mirror, MirrorRate::Every);
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn previews_arrive_as_image_jpeg_at_most_once_per_interval() {
        let port = crate::session::free_loopback_port().unwrap();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let a = crate::session::open(&crate::config::ZenohSettings::listening(&endpoint))
            .await
            .unwrap();
        let b = crate::session::open(&crate::config::ZenohSettings::connecting(&endpoint))
            .await
            .unwrap();
        let robot = RobotKeys::new("pv").unwrap();
        let subscriber = b.declare_subscriber(robot.preview()).await.unwrap();
        let mut preview = PreviewPublisher::declare(&a, &robot, Duration::from_secs(3600))
            .await
            .unwrap();
        // The subscription reaches the publisher a moment after it is declared.
        let deadline = Instant::now() + Duration::from_secs(10);
        while !preview
            .publisher
            .matching_status()
            .await
            .unwrap()
            .matching()
        {
            assert!(Instant::now() < deadline, "subscriber never matched");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        assert!(preview.due(Instant::now()));
        assert!(preview.offer(vec![0xFF, 0xD8, 1]).await.unwrap());
        // The hour has not passed: refused without sending.
        assert!(!preview.due(Instant::now()));
        assert!(!preview.offer(vec![0xFF, 0xD8, 2]).await.unwrap());
        let sample = tokio::time::timeout(Duration::from_secs(10), subscriber.recv_async())
            .await
            .expect("no preview within 10 s")
            .unwrap();
        assert_eq!(sample.encoding(), &Encoding::IMAGE_JPEG);
        assert_eq!(sample.payload().to_bytes().as_ref(), &[0xFF, 0xD8, 1]);
        assert!(subscriber.try_recv().unwrap().is_none());
        a.close().await.unwrap();
        b.close().await.unwrap();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_key_outside_the_key_space_is_refused() {
        let session = zenoh::open(crate::session::zenoh_config(&Default::default()).unwrap())
            .await
            .unwrap();
        let err = StreamPublisher::<Telemetry>::declare(&session, "elsewhere/x")
            .await
            .unwrap_err();
        assert!(matches!(err, PublishError::BadKey { .. }), "{err}");
        let err = StreamPublisher::<TargetEstimate>::declare(&session, "follow/r1/json/target")
            .await
            .unwrap_err();
        assert!(matches!(err, PublishError::BadKey { .. }), "{err}");
        session.close().await.unwrap();
    }
}
