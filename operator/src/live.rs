//! The bus side: zenoh subscriptions feed the console's state and the
//! Foxglove channels; commands go out on the robot's command key.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use foxglove::messages::{CompressedImage, FrameTransforms, ImageAnnotations, SceneUpdate};
use foxglove::{Channel, Context, RawChannel, Schema};
use serde_json::{json, Value};
use sf_shared::geometry::PinholeRig;
use sf_shared::keys::RobotKeys;
use sf_shared::people::{self, PeopleFrame};
use sf_shared::publish::StreamPublisher;
use sf_shared::tap::{self, JsonView};
use sf_shared::wire::{
    self, Command, CommandAction, RobotStatus, StereoFrame, StereoImages, TargetEstimate, Telemetry,
};
use zenoh::sample::SampleKind;
use zenoh::Session;

use crate::scene::{self, SceneInput};
use crate::state::{action_name, ConsoleState};

/// The console's node name (liveliness, telemetry, the ACL's certificate).
pub const NODE: &str = "operator-console";

/// Foxglove topics, in the order the layout shows them (docs/operator.md).
pub mod topics {
    /// Left camera, `foxglove.CompressedImage`.
    pub const LEFT_IMAGE: &str = "/camera/left/image";
    /// Right camera, `foxglove.CompressedImage`.
    pub const RIGHT_IMAGE: &str = "/camera/right/image";
    /// People on the left image, `foxglove.ImageAnnotations`.
    pub const LEFT_ANNOTATIONS: &str = "/camera/left/annotations";
    /// The 3-D scene, `foxglove.SceneUpdate`.
    pub const SCENE: &str = "/scene";
    /// Transforms, `foxglove.FrameTransforms`.
    pub const TF: &str = "/tf";
    /// JSON topics: the messages' JSON views (docs/taps.md).
    pub const TARGET: &str = "/target";
    /// Robot status, JSON view.
    pub const STATUS: &str = "/status";
    /// People of each frame, JSON.
    pub const PEOPLE: &str = "/people";
    /// Every node's telemetry, JSON view.
    pub const TELEMETRY: &str = "/telemetry";
    /// Liveliness of the robot's nodes, JSON.
    pub const NODES: &str = "/nodes";
    /// Every operator command on the bus, JSON view (the audit trail).
    pub const COMMANDS: &str = "/cmd";
}

/// What the bus tasks share.
#[derive(Debug, Clone)]
pub struct Shared {
    /// The console's view.
    pub state: Arc<Mutex<ConsoleState>>,
    /// Outgoing commands.
    pub commands: Arc<tokio::sync::Mutex<StreamPublisher<Command>>>,
    /// The robot's keys.
    pub keys: RobotKeys,
    /// Operator name written into commands.
    pub operator: String,
}

impl Shared {
    /// Locks the state (a panicked holder left plain data: keep going).
    pub fn lock(&self) -> MutexGuard<'_, ConsoleState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sends `action` to the robot through the normal command path.
    pub async fn send(&self, action: CommandAction) -> anyhow::Result<()> {
        let command = Command {
            robot_id: self.keys.robot_id().to_string(),
            operator: self.operator.clone(),
            issued_ns: sf_shared::unix_time_ns(),
            action,
        };
        self.commands
            .lock()
            .await
            .put(&command)
            .await
            .map_err(|e| anyhow::anyhow!("sending {}: {e}", action_name(&command.action)))?;
        tracing::info!(action = action_name(&command.action), "command sent");
        self.lock().on_command_sent(&command.action);
        Ok(())
    }
}

/// A small JSON schema naming the fields a plot panel offers.
fn json_schema(title: &str, fields: &[&str]) -> Vec<u8> {
    let properties: serde_json::Map<String, Value> = fields
        .iter()
        .map(|f| ((*f).to_string(), json!({})))
        .collect();
    serde_json::to_vec(&json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
    }))
    .unwrap_or_default()
}

/// Every Foxglove channel of the console.
#[derive(Debug)]
pub struct Channels {
    left_image: Channel<CompressedImage>,
    right_image: Channel<CompressedImage>,
    annotations: Channel<ImageAnnotations>,
    scene: Channel<SceneUpdate>,
    tf: Channel<FrameTransforms>,
    target: Arc<RawChannel>,
    status: Arc<RawChannel>,
    people: Arc<RawChannel>,
    telemetry: Arc<RawChannel>,
    nodes: Arc<RawChannel>,
    commands: Arc<RawChannel>,
}

impl Channels {
    /// Declares every channel on `ctx`.
    pub fn declare(ctx: &Arc<Context>) -> anyhow::Result<Self> {
        let raw = |topic: &str, schema: &str, fields: &[&str]| {
            ctx.channel_builder(topic)
                .message_encoding("json")
                .schema(Schema::new(
                    schema,
                    "jsonschema",
                    json_schema(schema, fields),
                ))
                .build_raw()
                .map_err(|e| anyhow::anyhow!("Foxglove channel {topic}: {e}"))
        };
        Ok(Self {
            left_image: ctx.channel_builder(topics::LEFT_IMAGE).build(),
            right_image: ctx.channel_builder(topics::RIGHT_IMAGE).build(),
            annotations: ctx.channel_builder(topics::LEFT_ANNOTATIONS).build(),
            scene: ctx.channel_builder(topics::SCENE).build(),
            tf: ctx.channel_builder(topics::TF).build(),
            target: raw(
                topics::TARGET,
                "sf.TargetEstimate",
                &[
                    "state",
                    "range_m",
                    "bearing_rad",
                    "sigma_range_m",
                    "sigma_bearing_rad",
                    "similarity",
                    "ambiguous",
                    "frame_sequence",
                ],
            )?,
            status: raw(
                topics::STATUS,
                "sf.RobotStatus",
                &[
                    "controller",
                    "stop_reason",
                    "battery_v",
                    "commanded",
                    "velocity",
                    "pose",
                    "link_up",
                ],
            )?,
            people: raw(
                topics::PEOPLE,
                "sf.PeopleFrame",
                &["frame_sequence", "people", "target_index", "template_rgb"],
            )?,
            telemetry: raw(
                topics::TELEMETRY,
                "sf.Telemetry",
                &["node", "counters", "gauges"],
            )?,
            nodes: raw(
                topics::NODES,
                "sf.Nodes",
                &["alive", "server_alive", "agent_alive"],
            )?,
            commands: raw(
                topics::COMMANDS,
                "sf.Command",
                &["operator", "issued_ns", "action"],
            )?,
        })
    }
}

fn log_json(channel: &RawChannel, value: &Value) {
    if let Ok(bytes) = serde_json::to_vec(value) {
        channel.log(&bytes);
    }
}

/// Settings of the bus side.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Camera images to Foxglove at most this often, per camera.
    pub image_hz: f64,
    /// Follow distance drawn as the ring, metres.
    pub follow_distance_m: f64,
    /// The rig (frustums, bearing rays).
    pub rig: PinholeRig,
}

struct Live {
    shared: Shared,
    channels: Channels,
    options: LiveOptions,
    next_image: [Instant; 2],
    next_scene: Instant,
    last: LastSeen,
}

#[derive(Default)]
struct LastSeen {
    status: Option<RobotStatus>,
    target: Option<TargetEstimate>,
    people: Option<PeopleFrame>,
}

impl Live {
    fn image_due(&mut self, side: usize, now: Instant) -> bool {
        if self.options.image_hz <= 0.0 || now < self.next_image[side] {
            return false;
        }
        self.next_image[side] = now + Duration::from_secs_f64(1.0 / self.options.image_hz);
        true
    }

    fn on_stereo(&mut self, frame: StereoFrame, now: Instant) {
        let capture_ns = frame.capture_ns();
        let (left, right) = match frame.images {
            StereoImages::Pair {
                left_jpeg,
                right_jpeg,
            } => (Some(left_jpeg), Some(right_jpeg)),
            StereoImages::Left(jpeg) => (Some(jpeg), None),
            StereoImages::Right(jpeg) => (None, Some(jpeg)),
        };
        if let Some(jpeg) = left {
            if self.image_due(0, now) {
                self.channels.left_image.log(&scene::compressed_image(
                    jpeg.clone(),
                    capture_ns,
                    scene::LEFT_CAMERA_FRAME,
                ));
            }
            self.shared.lock().on_left_jpeg(frame.sequence, jpeg);
        }
        if let Some(jpeg) = right {
            if self.image_due(1, now) {
                self.channels.right_image.log(&scene::compressed_image(
                    jpeg,
                    frame.right_capture_ns,
                    scene::RIGHT_CAMERA_FRAME,
                ));
            }
        }
    }

    fn publish_scene(&mut self, now: Instant, force: bool) {
        // The scene follows the 10 Hz status; more would only cost the link.
        if !force && now < self.next_scene {
            return;
        }
        self.next_scene = now + Duration::from_millis(100);
        let update = scene::scene_update(&SceneInput {
            status: self.last.status.as_ref(),
            target: self.last.target.as_ref(),
            people: self.last.people.as_ref(),
            rig: &self.options.rig,
            follow_distance_m: self.options.follow_distance_m,
            stamp_ns: sf_shared::unix_time_ns(),
        });
        self.channels.scene.log(&update);
    }

    fn on_status(&mut self, status: RobotStatus, now: Instant) {
        log_json(&self.channels.status, &status.json_view());
        self.channels.tf.log(&FrameTransforms {
            transforms: scene::transforms(&status, self.options.rig.baseline_m),
        });
        self.shared.lock().on_status(status.clone(), now);
        self.last.status = Some(status);
        self.publish_scene(now, false);
    }

    fn on_target(&mut self, estimate: TargetEstimate, now: Instant) {
        log_json(&self.channels.target, &estimate.json_view());
        self.shared.lock().on_target(estimate.clone(), now);
        self.last.target = Some(estimate);
        self.publish_scene(now, true);
    }

    fn on_people(&mut self, frame: PeopleFrame, now: Instant) {
        if let Ok(value) = serde_json::to_value(&frame) {
            log_json(&self.channels.people, &value);
        }
        self.channels
            .annotations
            .log(&scene::image_annotations(&frame));
        self.shared.lock().on_people(frame.clone(), now);
        self.last.people = Some(frame);
    }

    fn on_alive(&mut self, node: &str, alive: bool) {
        self.shared.lock().on_alive(node, alive);
        self.publish_nodes();
    }

    /// The live nodes, on every change and once a second (Foxglove keeps no
    /// last value for a panel opened later).
    fn publish_nodes(&mut self) {
        let snapshot = self.shared.lock().snapshot(Instant::now());
        log_json(
            &self.channels.nodes,
            &json!({
                "alive": snapshot["alive"],
                "server_alive": snapshot["server_alive"],
                "agent_alive": snapshot["agent_alive"],
            }),
        );
    }
}

/// Subscribes to the robot's streams and runs until the session closes.
pub async fn run(
    session: &Session,
    shared: Shared,
    channels: Channels,
    options: LiveOptions,
) -> anyhow::Result<()> {
    let keys = shared.keys.clone();
    let declare = |key: String| {
        let session = session.clone();
        async move {
            session
                .declare_subscriber(key.clone())
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
        }
    };
    let stereo = declare(keys.stereo()).await?;
    let target = declare(keys.target()).await?;
    let status = declare(keys.status()).await?;
    let people_sub = declare(keys.people()).await?;
    let cmd = declare(keys.cmd()).await?;
    let telemetry = declare(format!("follow/{}/telemetry/*", keys.robot_id())).await?;
    let alive_key = format!("follow/{}/alive/*", keys.robot_id());
    let alive = session
        .liveliness()
        .declare_subscriber(alive_key.clone())
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("liveliness subscriber {alive_key}: {e}"))?;
    tracing::info!(robot = keys.robot_id(), "subscribed");
    let now = Instant::now();
    let mut live = Live {
        shared,
        channels,
        options,
        next_image: [now; 2],
        next_scene: now,
        last: LastSeen::default(),
    };
    let mut nodes_tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = nodes_tick.tick() => live.publish_nodes(),
            sample = stereo.recv_async() => {
                let Ok(sample) = sample else { break };
                if let Ok(frame) = wire::decode::<StereoFrame>(&sample.payload().to_bytes()) {
                    live.on_stereo(frame, Instant::now());
                }
            }
            sample = target.recv_async() => {
                let Ok(sample) = sample else { break };
                if let Ok(estimate) = wire::decode::<TargetEstimate>(&sample.payload().to_bytes()) {
                    live.on_target(estimate, Instant::now());
                }
            }
            sample = status.recv_async() => {
                let Ok(sample) = sample else { break };
                if let Ok(s) = wire::decode::<RobotStatus>(&sample.payload().to_bytes()) {
                    live.on_status(s, Instant::now());
                }
            }
            sample = people_sub.recv_async() => {
                let Ok(sample) = sample else { break };
                match people::decode(&sample.payload().to_bytes()) {
                    Ok(frame) => live.on_people(frame, Instant::now()),
                    Err(err) => tracing::debug!("people payload refused: {err}"),
                }
            }
            sample = cmd.recv_async() => {
                let Ok(sample) = sample else { break };
                let encoding = sample.encoding().to_string();
                if let Ok((command, _)) = tap::decode_command(&sample.payload().to_bytes(), &encoding) {
                    log_json(&live.channels.commands, &command.json_view());
                }
            }
            sample = telemetry.recv_async() => {
                let Ok(sample) = sample else { break };
                if let Ok(t) = wire::decode::<Telemetry>(&sample.payload().to_bytes()) {
                    log_json(&live.channels.telemetry, &t.json_view());
                    live.shared.lock().on_telemetry(t);
                }
            }
            sample = alive.recv_async() => {
                let Ok(sample) = sample else { break };
                let key = sample.key_expr().as_str();
                if let Some(node) = key.rsplit('/').next() {
                    live.on_alive(node, sample.kind() == SampleKind::Put);
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every topic the console publishes.
    const ALL: [&str; 11] = [
        topics::LEFT_IMAGE,
        topics::RIGHT_IMAGE,
        topics::LEFT_ANNOTATIONS,
        topics::SCENE,
        topics::TF,
        topics::TARGET,
        topics::STATUS,
        topics::PEOPLE,
        topics::TELEMETRY,
        topics::NODES,
        topics::COMMANDS,
    ];

    /// The shipped layout shows only topics the console publishes.
    #[test]
    fn the_shipped_layout_names_only_our_topics() {
        let layout: Value =
            serde_json::from_str(include_str!("../../deploy/foxglove/layout.json")).unwrap();
        let mut named = Vec::new();
        for (id, config) in layout["configById"].as_object().unwrap() {
            if let Some(t) = config["imageMode"]["imageTopic"].as_str() {
                named.push(t.to_string());
            }
            if let Some(o) = config["topics"].as_object() {
                named.extend(o.keys().cloned());
            }
            if let Some(o) = config["imageMode"]["annotations"].as_object() {
                named.extend(o.keys().cloned());
            }
            for path in config["paths"].as_array().into_iter().flatten() {
                let value = path["value"].as_str().unwrap();
                named.push(value.split('.').next().unwrap().to_string());
            }
            if let Some(t) = config["topicPath"].as_str() {
                named.push(t.to_string());
            }
            assert!(id.contains('!'), "panel id {id}");
        }
        assert!(named.len() >= 10, "{named:?}");
        for topic in &named {
            assert!(ALL.contains(&topic.as_str()), "layout names {topic}");
        }
        for must in [topics::LEFT_IMAGE, topics::LEFT_ANNOTATIONS, topics::SCENE] {
            assert!(named.iter().any(|t| t == must), "layout lacks {must}");
        }
    }

    #[test]
    fn json_schemas_name_their_fields() {
        let schema: Value =
            serde_json::from_slice(&json_schema("sf.X", &["range_m", "state"])).unwrap();
        assert_eq!(schema["title"], "sf.X");
        assert!(schema["properties"]["range_m"].is_object());
    }
}
