//! The bus side: zenoh subscriptions feed the console's state and the
//! Foxglove channels; commands go out on the robot's command key.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use foxglove::{Context, RawChannel};
use sf_foxglove_view::{Sink, View, ViewOptions};
use sf_shared::keys::RobotKeys;
use sf_shared::people::{self, PeopleFrame};
use sf_shared::publish::StreamPublisher;
use sf_shared::tap;
use sf_shared::wire::{
    self, Command, CommandAction, RobotStatus, StereoFrame, StereoImages, TargetEstimate, Telemetry,
};
use zenoh::sample::SampleKind;
use zenoh::Session;

use crate::state::{action_name, ConsoleState};

/// The console's node name (liveliness, telemetry, the ACL's certificate).
pub const NODE: &str = "operator-console";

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

/// Every Foxglove channel of the console: one per view topic
/// ([`sf_foxglove_view::channels`], the list a recording uses too).
#[derive(Debug)]
pub struct Channels {
    by_topic: HashMap<&'static str, Arc<RawChannel>>,
}

impl Channels {
    /// Declares every view channel on `ctx`.
    pub fn declare(ctx: &Arc<Context>) -> anyhow::Result<Self> {
        let mut by_topic = HashMap::new();
        for spec in sf_foxglove_view::channels() {
            let channel = ctx
                .channel_builder(spec.topic)
                .message_encoding(spec.message_encoding.as_str())
                .schema(spec.schema)
                .build_raw()
                .map_err(|e| anyhow::anyhow!("Foxglove channel {}: {e}", spec.topic))?;
            by_topic.insert(spec.topic, channel);
        }
        Ok(Self { by_topic })
    }
}

impl Sink for Channels {
    type Error = std::convert::Infallible;

    /// Live: logged now (the message's own stamp is inside it).
    fn log(
        &mut self,
        topic: &'static str,
        data: &[u8],
        _publish_ns: u64,
    ) -> Result<(), Self::Error> {
        match self.by_topic.get(topic) {
            Some(channel) => channel.log(data),
            None => tracing::debug!(topic, "no such Foxglove channel"),
        }
        Ok(())
    }
}

/// Settings of the bus side.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// What the view draws, and how often.
    pub view: ViewOptions,
}

struct Live {
    shared: Shared,
    channels: Channels,
    view: View,
}

impl Live {
    fn on_stereo(&mut self, frame: StereoFrame) {
        let _ = self
            .view
            .on_stereo(&mut self.channels, &frame, sf_shared::unix_time_ns());
        let left = match frame.images {
            StereoImages::Pair { left_jpeg, .. } | StereoImages::Left(left_jpeg) => left_jpeg,
            StereoImages::Right(_) => return,
        };
        self.shared.lock().on_left_jpeg(frame.sequence, left);
    }

    fn on_status(&mut self, status: RobotStatus, now: Instant) {
        let _ = self
            .view
            .on_status(&mut self.channels, &status, sf_shared::unix_time_ns());
        self.shared.lock().on_status(status, now);
    }

    fn on_target(&mut self, estimate: TargetEstimate, now: Instant) {
        let _ = self
            .view
            .on_target(&mut self.channels, &estimate, sf_shared::unix_time_ns());
        self.shared.lock().on_target(estimate, now);
    }

    fn on_people(&mut self, frame: PeopleFrame, now: Instant) {
        let _ = self.view.on_people(&mut self.channels, &frame);
        self.shared.lock().on_people(frame, now);
    }

    fn on_alive(&mut self, node: &str, alive: bool) {
        self.shared.lock().on_alive(node, alive);
        let _ = self
            .view
            .on_alive(&mut self.channels, node, alive, sf_shared::unix_time_ns());
    }

    fn publish_nodes(&mut self) {
        let _ = self
            .view
            .publish_nodes(&mut self.channels, sf_shared::unix_time_ns());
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
    let mut live = Live {
        shared,
        channels,
        view: View::new(options.view),
    };
    let mut nodes_tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = nodes_tick.tick() => live.publish_nodes(),
            sample = stereo.recv_async() => {
                let Ok(sample) = sample else { break };
                if let Ok(frame) = wire::decode::<StereoFrame>(&sample.payload().to_bytes()) {
                    live.on_stereo(frame);
                }
            }
            sample = target.recv_async() => {
                let Ok(sample) = sample else { break };
                if let Ok(estimate) = wire::decode::<TargetEstimate>(&sample.payload().to_bytes()) {
                    live.on_target(estimate, sf_shared::monotonic_now());
                }
            }
            sample = status.recv_async() => {
                let Ok(sample) = sample else { break };
                if let Ok(s) = wire::decode::<RobotStatus>(&sample.payload().to_bytes()) {
                    live.on_status(s, sf_shared::monotonic_now());
                }
            }
            sample = people_sub.recv_async() => {
                let Ok(sample) = sample else { break };
                match people::decode(&sample.payload().to_bytes()) {
                    Ok(frame) => live.on_people(frame, sf_shared::monotonic_now()),
                    Err(err) => tracing::debug!("people payload refused: {err}"),
                }
            }
            sample = cmd.recv_async() => {
                let Ok(sample) = sample else { break };
                let encoding = sample.encoding().to_string();
                if let Ok((command, _)) = tap::decode_command(&sample.payload().to_bytes(), &encoding) {
                    let _ = live.view.on_command(&mut live.channels, &command);
                }
            }
            sample = telemetry.recv_async() => {
                let Ok(sample) = sample else { break };
                if let Ok(t) = wire::decode::<Telemetry>(&sample.payload().to_bytes()) {
                    let _ = live.view.on_telemetry(&mut live.channels, &t);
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
    use serde_json::Value;
    use sf_foxglove_view::topics;

    /// The shipped layout shows only topics the console publishes.
    #[test]
    fn the_shipped_layout_names_only_our_topics() {
        let all: Vec<&str> = sf_foxglove_view::channels()
            .iter()
            .map(|c| c.topic)
            .collect();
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
            assert!(all.contains(&topic.as_str()), "layout names {topic}");
        }
        for must in [topics::LEFT_IMAGE, topics::LEFT_ANNOTATIONS, topics::SCENE] {
            assert!(named.iter().any(|t| t == must), "layout lacks {must}");
        }
    }
}
