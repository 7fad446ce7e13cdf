//! Who is on the bus, as it changes: every cell service's liveliness token as it comes and goes
//! ([`Bus::watch_alive`]), and whether this session reaches the bus at all ([`Bus::linked`]), so
//! a watcher can tell a service that went away from its own lost link.

use crate::{Bus, BusError, keys};
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::{Sample, SampleKind};

/// A cell service's token appeared (`alive`) or went away.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AliveChange {
    pub cell: String,
    pub service: String,
    pub alive: bool,
}

/// The tokens of every cell as they come and go, starting with those alive now.
pub struct AliveWatch {
    subscriber: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
}

impl AliveWatch {
    /// The next change of a well-formed `edgetrace/cell/{cell}/alive/{service}` token.
    pub async fn recv(&self) -> Result<AliveChange, BusError> {
        loop {
            let sample = self
                .subscriber
                .handler()
                .recv_async()
                .await
                .map_err(|_| BusError::Closed(keys::ALL_ALIVE.to_string()))?;
            if let Some((cell, service)) = keys::parse_alive(sample.key_expr().as_str()) {
                return Ok(AliveChange {
                    cell: cell.to_string(),
                    service: service.to_string(),
                    alive: sample.kind() == SampleKind::Put,
                });
            }
        }
    }
}

impl Bus {
    /// Watches every cell service's liveliness token; the tokens alive now come first.
    pub async fn watch_alive(&self) -> Result<AliveWatch, BusError> {
        let subscriber = self
            .zenoh_session()
            .liveliness()
            .declare_subscriber(keys::ALL_ALIVE)
            .history(true)
            .await
            .map_err(|e| BusError::Zenoh(e.to_string()))?;
        Ok(AliveWatch { subscriber })
    }

    /// Whether this session is connected to any router or peer right now: a client that lost
    /// its router (or a peer alone) is not.
    pub async fn linked(&self) -> bool {
        let info = self.zenoh_session().info();
        info.routers_zid().await.next().is_some() || info.peers_zid().await.next().is_some()
    }
}
