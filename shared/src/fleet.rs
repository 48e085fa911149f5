//! A perception server's live view of the other servers, over zenoh liveliness.
//!
//! Each server declares `follow/_servers/alive/<id>`
//! ([`crate::publish::declare_server_alive`]) and keeps a [`FleetWatch`]; it
//! then processes a robot's frames only while
//! `watch.live().serves(my_id, robot)` ([`crate::assignment`]). A server that
//! exits or crashes loses its token within milliseconds (its TCP link
//! closes); one that freezes or is cut off loses it after the zenoh lease
//! (`transport/link/tx/lease`, 10 s by default). Its robots then belong to
//! the survivors, which take them over at their next [`FleetWatch::drain`].

use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

use crate::assignment::LiveServers;
use crate::keys;
use crate::publish::PublishError;

/// The set of live servers, kept current from liveliness events.
#[derive(Debug)]
pub struct FleetWatch {
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    live: LiveServers,
}

impl FleetWatch {
    /// Subscribes to server liveliness, with the tokens that already exist.
    pub async fn declare(session: &Session) -> Result<Self, PublishError> {
        let key = keys::all_servers_alive();
        let subscriber = session
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .await
            .map_err(|e| PublishError::Declare {
                what: "liveliness subscriber",
                key,
                detail: e.to_string(),
            })?;
        Ok(Self {
            subscriber,
            live: LiveServers::new(),
        })
    }

    /// The servers alive as far as the events seen so far tell.
    pub fn live(&self) -> &LiveServers {
        &self.live
    }

    /// Applies every pending event without waiting; `true` if the set changed.
    pub fn drain(&mut self) -> bool {
        let mut changed = false;
        while let Ok(Some(sample)) = self.subscriber.try_recv() {
            changed |= self.apply(&sample);
        }
        changed
    }

    /// Waits for the next event that changes the set and applies it; `None`
    /// once the session is closed.
    pub async fn changed(&mut self) -> Option<&LiveServers> {
        loop {
            let sample = self.subscriber.recv_async().await.ok()?;
            if self.apply(&sample) {
                return Some(&self.live);
            }
        }
    }

    fn apply(&mut self, sample: &Sample) -> bool {
        // A foreign token under our prefix with an invalid id is ignored.
        let Some(id) = keys::server_of(sample.key_expr().as_str()) else {
            return false;
        };
        match sample.kind() {
            SampleKind::Put => self.live.up(id),
            SampleKind::Delete => self.live.down(id),
        }
    }
}
