//! stereo-follow's bus as Foxglove topics, in one place: the live Foxglove
//! server (`operator-console`) and the MCAP recorder (`perception-server
//! record`) both turn the robot's messages into these topics through
//! [`View`], so a recorded run and a live run look alike (docs/operator.md).
//!
//! [`channels`] is the list of every topic with its message encoding and
//! schema (the SDK's protobuf schemas for the well-known messages, a small
//! JSON schema naming the plottable fields for the JSON views). The live
//! server declares exactly these channels; the recorder declares each the
//! first time [`View`] writes on it.
//!
//! View topics start with `/`; bus keys (`follow/<r>/...`) never do, which
//! is how a reader of a recording tells the two apart.

use std::collections::BTreeSet;

use foxglove::messages::{CompressedImage, FrameTransforms, ImageAnnotations, SceneUpdate};
use foxglove::{Encode, Schema};
use serde_json::{json, Value};
use sf_shared::geometry::PinholeRig;
use sf_shared::people::PeopleFrame;
use sf_shared::tap::JsonView;
use sf_shared::wire::{Command, RobotStatus, StereoFrame, TargetEstimate, Telemetry};

pub mod scene;

use scene::SceneInput;

/// Node name of the perception server (liveliness `follow/<r>/alive/<node>`).
pub const SERVER_NODE: &str = "perception-server";
/// Node name of the robot agent.
pub const AGENT_NODE: &str = "robot-agent";

/// The view's topics, in the order the layout shows them (docs/operator.md).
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

/// One view topic: what a Foxglove server advertises and an MCAP channel holds.
#[derive(Debug, Clone)]
pub struct ChannelSpec {
    /// The topic.
    pub topic: &'static str,
    /// `protobuf` (well-known schemas) or `json`.
    pub message_encoding: String,
    /// Name, encoding and data of the schema.
    pub schema: Schema,
}

/// A small JSON schema naming the fields a plot panel offers.
pub fn json_schema(title: &str, fields: &[&str]) -> Vec<u8> {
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

fn well_known<T: Encode>(topic: &'static str) -> Option<ChannelSpec> {
    Some(ChannelSpec {
        topic,
        message_encoding: T::get_message_encoding(),
        schema: T::get_schema()?,
    })
}

fn json_channel(topic: &'static str, schema: &str, fields: &[&str]) -> ChannelSpec {
    ChannelSpec {
        topic,
        message_encoding: "json".to_string(),
        schema: Schema::new(schema, "jsonschema", json_schema(schema, fields)),
    }
}

/// Every view topic with its encoding and schema: the live server
/// advertises exactly these, a recording holds those it had messages for.
pub fn channels() -> Vec<ChannelSpec> {
    let mut out: Vec<ChannelSpec> = [
        well_known::<CompressedImage>(topics::LEFT_IMAGE),
        well_known::<CompressedImage>(topics::RIGHT_IMAGE),
        well_known::<ImageAnnotations>(topics::LEFT_ANNOTATIONS),
        well_known::<SceneUpdate>(topics::SCENE),
        well_known::<FrameTransforms>(topics::TF),
    ]
    .into_iter()
    .flatten()
    .collect();
    out.extend([
        json_channel(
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
        ),
        json_channel(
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
        ),
        json_channel(
            topics::PEOPLE,
            "sf.PeopleFrame",
            &["frame_sequence", "people", "target_index", "template_rgb"],
        ),
        json_channel(
            topics::TELEMETRY,
            "sf.Telemetry",
            &["node", "counters", "gauges"],
        ),
        json_channel(
            topics::NODES,
            "sf.Nodes",
            &["alive", "server_alive", "agent_alive"],
        ),
        json_channel(
            topics::COMMANDS,
            "sf.Command",
            &["operator", "issued_ns", "action"],
        ),
    ]);
    out
}

/// The spec of `topic`, if it is a view topic.
pub fn channel(topic: &str) -> Option<ChannelSpec> {
    channels().into_iter().find(|c| c.topic == topic)
}

/// Where [`View`] writes: a Foxglove server's channels or an MCAP file.
pub trait Sink {
    /// What writing can fail with.
    type Error;
    /// Writes one encoded message on `topic` (a [`channels`] topic),
    /// stamped `publish_ns` (the message's own time, ns since the epoch).
    fn log(&mut self, topic: &'static str, data: &[u8], publish_ns: u64)
        -> Result<(), Self::Error>;
}

fn encoded<T: Encode>(message: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(message.encoded_len().unwrap_or(256));
    // A Vec grows: encoding into it cannot run out of room.
    let _ = message.encode(&mut buf);
    buf
}

fn json_bytes(value: &Value) -> Vec<u8> {
    serde_json::to_vec(value).unwrap_or_default()
}

/// Settings of the view.
#[derive(Debug, Clone)]
pub struct ViewOptions {
    /// Camera images at most this often, per camera (0: none).
    pub image_hz: f64,
    /// Follow distance drawn as the ring, metres.
    pub follow_distance_m: f64,
    /// The rig (frustums, bearing rays, camera transforms).
    pub rig: PinholeRig,
}

/// The newest messages the scene is drawn from.
#[derive(Debug, Default)]
struct LastSeen {
    status: Option<RobotStatus>,
    target: Option<TargetEstimate>,
    people: Option<PeopleFrame>,
}

/// One robot's bus turned into the view topics. Feed it every message
/// with the time it arrived (`now_ns`, ns since the epoch: the images'
/// rate limit and the scene's stamp use it).
#[derive(Debug)]
pub struct View {
    options: ViewOptions,
    next_image_ns: [u64; 2],
    next_scene_ns: u64,
    last: LastSeen,
    alive: BTreeSet<String>,
}

/// The scene is drawn at most this often (the status's 10 Hz) between estimates.
const SCENE_PERIOD_NS: u64 = 100_000_000;

impl View {
    /// A view with nothing seen yet.
    pub fn new(options: ViewOptions) -> Self {
        Self {
            options,
            next_image_ns: [0; 2],
            next_scene_ns: 0,
            last: LastSeen::default(),
            alive: BTreeSet::new(),
        }
    }

    fn image_due(&mut self, side: usize, now_ns: u64) -> bool {
        let hz = self.options.image_hz;
        if hz.is_nan() || hz <= 0.0 || now_ns < self.next_image_ns[side] {
            return false;
        }
        // At least 1 ns: an absurd rate cannot stall the limit.
        let period_ns = (1e9 / hz).clamp(1.0, 1e18) as u64;
        self.next_image_ns[side] = now_ns.saturating_add(period_ns);
        true
    }

    /// A stereo frame: its JPEGs on the image topics (rate limited).
    pub fn on_stereo<S: Sink>(
        &mut self,
        sink: &mut S,
        frame: &StereoFrame,
        now_ns: u64,
    ) -> Result<(), S::Error> {
        let (left, right) = frame.images.views();
        if let Some(jpeg) = left {
            if self.image_due(0, now_ns) {
                let image = scene::compressed_image(
                    jpeg.to_vec(),
                    frame.left_capture_ns,
                    scene::LEFT_CAMERA_FRAME,
                );
                sink.log(topics::LEFT_IMAGE, &encoded(&image), frame.left_capture_ns)?;
            }
        }
        if let Some(jpeg) = right {
            if self.image_due(1, now_ns) {
                let image = scene::compressed_image(
                    jpeg.to_vec(),
                    frame.right_capture_ns,
                    scene::RIGHT_CAMERA_FRAME,
                );
                sink.log(
                    topics::RIGHT_IMAGE,
                    &encoded(&image),
                    frame.right_capture_ns,
                )?;
            }
        }
        Ok(())
    }

    fn publish_scene<S: Sink>(
        &mut self,
        sink: &mut S,
        now_ns: u64,
        force: bool,
    ) -> Result<(), S::Error> {
        if !force && now_ns < self.next_scene_ns {
            return Ok(());
        }
        self.next_scene_ns = now_ns.saturating_add(SCENE_PERIOD_NS);
        let update = scene::scene_update(&SceneInput {
            status: self.last.status.as_ref(),
            target: self.last.target.as_ref(),
            people: self.last.people.as_ref(),
            rig: &self.options.rig,
            follow_distance_m: self.options.follow_distance_m,
            stamp_ns: now_ns,
        });
        sink.log(topics::SCENE, &encoded(&update), now_ns)
    }

    /// A robot status: `/status`, `/tf` and (at most 10 Hz) `/scene`.
    pub fn on_status<S: Sink>(
        &mut self,
        sink: &mut S,
        status: &RobotStatus,
        now_ns: u64,
    ) -> Result<(), S::Error> {
        sink.log(
            topics::STATUS,
            &json_bytes(&status.json_view()),
            status.stamp_ns,
        )?;
        let transforms = FrameTransforms {
            transforms: scene::transforms(status, self.options.rig.baseline_m),
        };
        sink.log(topics::TF, &encoded(&transforms), status.stamp_ns)?;
        self.last.status = Some(status.clone());
        self.publish_scene(sink, now_ns, false)
    }

    /// A target estimate: `/target` and `/scene`.
    pub fn on_target<S: Sink>(
        &mut self,
        sink: &mut S,
        estimate: &TargetEstimate,
        now_ns: u64,
    ) -> Result<(), S::Error> {
        sink.log(
            topics::TARGET,
            &json_bytes(&estimate.json_view()),
            estimate.capture_ns,
        )?;
        self.last.target = Some(estimate.clone());
        self.publish_scene(sink, now_ns, true)
    }

    /// One frame's people: `/people` and the annotations on the left image.
    pub fn on_people<S: Sink>(
        &mut self,
        sink: &mut S,
        frame: &PeopleFrame,
    ) -> Result<(), S::Error> {
        if let Ok(value) = serde_json::to_value(frame) {
            sink.log(topics::PEOPLE, &json_bytes(&value), frame.capture_ns)?;
        }
        let annotations = scene::image_annotations(frame);
        sink.log(
            topics::LEFT_ANNOTATIONS,
            &encoded(&annotations),
            frame.capture_ns,
        )?;
        self.last.people = Some(frame.clone());
        Ok(())
    }

    /// A node's telemetry: `/telemetry`.
    pub fn on_telemetry<S: Sink>(
        &mut self,
        sink: &mut S,
        telemetry: &Telemetry,
    ) -> Result<(), S::Error> {
        sink.log(
            topics::TELEMETRY,
            &json_bytes(&telemetry.json_view()),
            telemetry.stamp_ns,
        )
    }

    /// A command seen on the bus: `/cmd` (the audit trail).
    pub fn on_command<S: Sink>(&mut self, sink: &mut S, command: &Command) -> Result<(), S::Error> {
        sink.log(
            topics::COMMANDS,
            &json_bytes(&command.json_view()),
            command.issued_ns,
        )
    }

    /// A node's liveliness changed: `/nodes`.
    pub fn on_alive<S: Sink>(
        &mut self,
        sink: &mut S,
        node: &str,
        alive: bool,
        now_ns: u64,
    ) -> Result<(), S::Error> {
        if alive {
            self.alive.insert(node.to_string());
        } else {
            self.alive.remove(node);
        }
        self.publish_nodes(sink, now_ns)
    }

    /// The live nodes (on every change, and once a second from the caller:
    /// Foxglove keeps no last value for a panel opened later).
    pub fn publish_nodes<S: Sink>(&mut self, sink: &mut S, now_ns: u64) -> Result<(), S::Error> {
        let nodes = json!({
            "alive": self.alive,
            "server_alive": self.alive.contains(SERVER_NODE),
            "agent_alive": self.alive.contains(AGENT_NODE),
        });
        sink.log(topics::NODES, &json_bytes(&nodes), now_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sf_shared::wire::StereoImages;
    use std::collections::BTreeMap;

    /// Collects what the view writes.
    #[derive(Default)]
    struct Collect(BTreeMap<&'static str, Vec<Vec<u8>>>);

    impl Sink for Collect {
        type Error = std::convert::Infallible;
        fn log(&mut self, topic: &'static str, data: &[u8], _: u64) -> Result<(), Self::Error> {
            self.0.entry(topic).or_default().push(data.to_vec());
            Ok(())
        }
    }

    #[test]
    fn every_topic_has_one_spec_with_a_schema() {
        let specs = channels();
        assert_eq!(specs.len(), 11);
        let topics: BTreeSet<&str> = specs.iter().map(|c| c.topic).collect();
        assert_eq!(topics.len(), specs.len(), "topics are unique");
        for spec in &specs {
            assert!(spec.topic.starts_with('/'), "{}", spec.topic);
            assert!(!spec.schema.data.is_empty(), "{}", spec.topic);
            match spec.message_encoding.as_str() {
                "protobuf" => assert!(spec.schema.name.starts_with("foxglove.")),
                "json" => assert_eq!(spec.schema.encoding, "jsonschema"),
                other => panic!("{}: encoding {other}", spec.topic),
            }
        }
        assert_eq!(
            channel(topics::TF).unwrap().schema.name,
            "foxglove.FrameTransforms"
        );
    }

    /// docs/operator.md lists every channel with its schema and encoding,
    /// and nothing else.
    #[test]
    fn the_operator_doc_lists_exactly_these_channels() {
        let doc = include_str!("../../docs/operator.md");
        let listed: BTreeSet<(String, String, String)> = doc
            .lines()
            .filter(|l| l.starts_with("| `/"))
            .map(|l| {
                let cells: Vec<&str> = l.split('|').map(str::trim).collect();
                let topic = cells[1].trim_matches('`').to_string();
                let encoding = if cells[2].starts_with("JSON ") {
                    "json"
                } else {
                    "protobuf"
                };
                let schema = cells[2].split('`').nth(1).unwrap_or_default().to_string();
                (topic, schema, encoding.to_string())
            })
            .collect();
        let code: BTreeSet<(String, String, String)> = channels()
            .into_iter()
            .map(|c| (c.topic.to_string(), c.schema.name, c.message_encoding))
            .collect();
        assert_eq!(
            listed, code,
            "docs/operator.md's channel table vs channels()"
        );
    }

    #[test]
    fn json_schemas_name_their_fields() {
        let schema: Value =
            serde_json::from_slice(&json_schema("sf.X", &["range_m", "state"])).unwrap();
        assert_eq!(schema["title"], "sf.X");
        assert!(schema["properties"]["range_m"].is_object());
    }

    #[test]
    fn images_are_rate_limited_per_camera_and_liveliness_is_a_set() {
        let rig = sf_shared::config::RigConfig::default().pinhole();
        let mut view = View::new(ViewOptions {
            image_hz: 5.0,
            follow_distance_m: 2.0,
            rig,
        });
        let frame = StereoFrame {
            robot_id: "r1".into(),
            run_id: 1,
            sequence: 1,
            left_capture_ns: 10,
            right_capture_ns: 11,
            camera: sf_shared::wire::CameraSettings {
                width_px: 640,
                height_px: 480,
                frame_rate_hz: 15.0,
                jpeg_quality: 80,
                exposure: None,
            },
            images: StereoImages::Pair {
                left_jpeg: vec![0xFF, 0xD8],
                right_jpeg: vec![0xFF, 0xD8],
            },
        };
        let mut sink = Collect::default();
        // 15 frames over one second at 5 Hz: 5 per camera.
        for i in 0..15u64 {
            view.on_stereo(&mut sink, &frame, 1_000_000_000 + i * 66_666_667)
                .unwrap();
        }
        assert_eq!(sink.0[topics::LEFT_IMAGE].len(), 5);
        assert_eq!(sink.0[topics::RIGHT_IMAGE].len(), 5);
        view.on_alive(&mut sink, SERVER_NODE, true, 0).unwrap();
        view.on_alive(&mut sink, AGENT_NODE, true, 0).unwrap();
        view.on_alive(&mut sink, AGENT_NODE, false, 0).unwrap();
        let last: Value = serde_json::from_slice(sink.0[topics::NODES].last().unwrap()).unwrap();
        assert_eq!(last["server_alive"], true);
        assert_eq!(last["agent_alive"], false);
        assert_eq!(last["alive"], json!([SERVER_NODE]));
    }
}
