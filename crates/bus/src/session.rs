//! A service's Zenoh session with typed protobuf publishers, subscribers and queries.

use crate::{clock, config::BusConfig, keys};
use edgetrace_proto::v1;
use prost::Message;
use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use thiserror::Error;
use zenoh::handlers::{FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

#[derive(Debug, Error)]
pub enum BusError {
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Name(#[from] keys::InvalidName),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("no reply to the query on {key} within {timeout:?}")]
    NoReply { key: String, timeout: Duration },
    #[error("the query on {key} was answered with an error: {message}")]
    ReplyError { key: String, message: String },
    #[error("could not decode the {kind} on {key}: {message}")]
    Decode {
        kind: &'static str,
        key: String,
        message: String,
    },
    #[error("the subscription on {0} was closed")]
    Closed(String),
}

fn zerr(e: impl std::fmt::Display) -> BusError {
    BusError::Zenoh(e.to_string())
}

/// Stamps headers for one publisher: the cell id and a sequence number that increases by one.
pub struct Header {
    cell: String,
    sequence: AtomicU64,
}

impl Header {
    pub fn new(cell: &str) -> Self {
        Self {
            cell: cell.to_string(),
            sequence: AtomicU64::new(0),
        }
    }

    /// The next header, for data captured at `stamp_ns`.
    pub fn next(&self, stamp_ns: u64) -> v1::Header {
        v1::Header {
            cell_id: self.cell.clone(),
            sequence: self.sequence.fetch_add(1, Ordering::Relaxed) + 1,
            stamp_ns,
        }
    }

    /// The next header stamped now.
    pub fn now(&self) -> v1::Header {
        self.next(clock::now_ns())
    }
}

/// One service's connection to the bus. Cheap to clone.
#[derive(Clone)]
pub struct Bus {
    session: zenoh::Session,
    cell: String,
    decode_errors: Arc<AtomicU64>,
}

/// Keeps a service visible in the fleet registry while it lives.
pub struct LiveToken {
    _token: zenoh::liveliness::LivelinessToken,
}

impl Bus {
    /// Opens a session for `cell`. Fails with the config field at fault before touching the network.
    pub async fn open(config: &BusConfig, cell: &str) -> Result<Self, BusError> {
        keys::validate_name("cell", cell)?;
        let zenoh_config = config.to_zenoh()?;
        config.check_tls_files()?;
        let session = zenoh::open(zenoh_config).await.map_err(zerr)?;
        Ok(Self {
            session,
            cell: cell.to_string(),
            decode_errors: Arc::new(AtomicU64::new(0)),
        })
    }

    pub fn cell(&self) -> &str {
        &self.cell
    }

    /// The locators this session listens on, with the ports it actually got (a listener on
    /// port 0 gets one from the system).
    pub async fn listening(&self) -> Vec<String> {
        self.session
            .info()
            .locators()
            .await
            .iter()
            .map(ToString::to_string)
            .collect()
    }

    /// Declares `edgetrace/cell/{cell}/alive/{service}` for as long as the token is held.
    pub async fn announce(&self, service: &str) -> Result<LiveToken, BusError> {
        keys::validate_name("service", service)?;
        let token = self
            .session
            .liveliness()
            .declare_token(keys::alive(&self.cell, service))
            .await
            .map_err(zerr)?;
        Ok(LiveToken { _token: token })
    }

    /// The (cell, service) pairs currently alive on the bus.
    pub async fn alive_services(
        &self,
        timeout: Duration,
    ) -> Result<Vec<(String, String)>, BusError> {
        let replies = self
            .session
            .liveliness()
            .get(keys::ALL_ALIVE)
            .timeout(timeout)
            .await
            .map_err(zerr)?;
        let mut found = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result()
                && let Some((cell, service)) = keys::parse_alive(sample.key_expr().as_str())
            {
                found.push((cell.to_string(), service.to_string()));
            }
        }
        found.sort();
        found.dedup();
        Ok(found)
    }

    /// Payloads that failed to decode on this session's subscribers, since it opened.
    pub fn decode_errors(&self) -> u64 {
        self.decode_errors.load(Ordering::Relaxed)
    }

    /// Every message delivered (commands, progress, results): when the link's queue is full the
    /// put waits for room rather than dropping the message, as Zenoh's default would after 1 ms.
    pub async fn publisher<M: Message>(&self, key: String) -> Result<Publisher<M>, BusError> {
        self.declare_publisher(key, CongestionControl::Block).await
    }

    /// Only the newest message matters (frames, state at a fixed rate): under congestion a
    /// message is dropped rather than holding up the next one.
    pub async fn publisher_latest<M: Message>(
        &self,
        key: String,
    ) -> Result<Publisher<M>, BusError> {
        self.declare_publisher(key, CongestionControl::Drop).await
    }

    async fn declare_publisher<M: Message>(
        &self,
        key: String,
        congestion_control: CongestionControl,
    ) -> Result<Publisher<M>, BusError> {
        let publisher = self
            .session
            .declare_publisher(key)
            .congestion_control(congestion_control)
            .await
            .map_err(zerr)?;
        Ok(Publisher {
            publisher,
            _message: PhantomData,
        })
    }

    /// Every message, in order (for commands and events).
    pub async fn subscribe<M: Message + Default>(
        &self,
        key: String,
    ) -> Result<Subscriber<M, FifoChannelHandler<Sample>>, BusError> {
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .await
            .map_err(zerr)?;
        Ok(Subscriber::new(subscriber, key, self.decode_errors.clone()))
    }

    /// Only the newest message (for frames and state, where a stale one is worthless).
    pub async fn subscribe_latest<M: Message + Default>(
        &self,
        key: String,
    ) -> Result<Subscriber<M, RingChannelHandler<Sample>>, BusError> {
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .with(RingChannel::new(1))
            .await
            .map_err(zerr)?;
        Ok(Subscriber::new(subscriber, key, self.decode_errors.clone()))
    }

    /// Sends `request` as a query on `key` and decodes the first reply.
    pub async fn query<Q: Message, R: Message + Default>(
        &self,
        key: String,
        request: &Q,
        timeout: Duration,
    ) -> Result<R, BusError> {
        let replies = self
            .session
            .get(key.clone())
            .payload(request.encode_to_vec())
            .timeout(timeout)
            .await
            .map_err(zerr)?;
        let reply = replies.recv_async().await.map_err(|_| BusError::NoReply {
            key: key.clone(),
            timeout,
        })?;
        match reply.result() {
            Ok(sample) => R::decode(&*sample.payload().to_bytes()).map_err(|e| BusError::Decode {
                kind: "reply",
                key,
                message: e.to_string(),
            }),
            Err(err) => Err(BusError::ReplyError {
                key,
                message: String::from_utf8_lossy(&err.payload().to_bytes()).into_owned(),
            }),
        }
    }

    /// Serves queries on `key`.
    pub async fn queryable(&self, key: String) -> Result<Queryable, BusError> {
        let queryable = self
            .session
            .declare_queryable(key.clone())
            .await
            .map_err(zerr)?;
        Ok(Queryable {
            queryable,
            key,
            decode_errors: self.decode_errors.clone(),
        })
    }

    pub async fn close(self) {
        if let Err(e) = self.session.close().await {
            tracing::warn!("closing the zenoh session: {e}");
        }
    }
}

pub struct Publisher<M> {
    publisher: zenoh::pubsub::Publisher<'static>,
    _message: PhantomData<fn(M)>,
}

impl<M: Message> Publisher<M> {
    pub async fn put(&self, message: &M) -> Result<(), BusError> {
        self.publisher
            .put(message.encode_to_vec())
            .await
            .map_err(zerr)
    }
}

/// Receiving end of a subscription; the handler decides whether every message or only the
/// newest is kept.
pub struct Subscriber<M, H> {
    subscriber: zenoh::pubsub::Subscriber<H>,
    key: String,
    decode_errors: Arc<AtomicU64>,
    _message: PhantomData<fn() -> M>,
}

impl<M: Message + Default, H> Subscriber<M, H> {
    fn new(
        subscriber: zenoh::pubsub::Subscriber<H>,
        key: String,
        decode_errors: Arc<AtomicU64>,
    ) -> Self {
        Self {
            subscriber,
            key,
            decode_errors,
            _message: PhantomData,
        }
    }

    /// Decodes one sample, counting and logging (not returning) a payload that is not an `M`.
    fn decode(&self, sample: &Sample) -> Option<M> {
        match M::decode(&*sample.payload().to_bytes()) {
            Ok(message) => Some(message),
            Err(e) => {
                let n = self.decode_errors.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::warn!(key = %sample.key_expr(), "dropped an undecodable payload ({e}); {n} so far");
                None
            }
        }
    }
}

/// The two ways a subscription keeps samples: every one in order, or only the newest.
pub trait SampleChannel {
    /// The next sample; `None` when the subscription is closed.
    fn next(&self) -> impl std::future::Future<Output = Option<Sample>> + Send;
}

impl SampleChannel for FifoChannelHandler<Sample> {
    async fn next(&self) -> Option<Sample> {
        self.recv_async().await.ok()
    }
}

impl SampleChannel for RingChannelHandler<Sample> {
    async fn next(&self) -> Option<Sample> {
        self.recv_async().await.ok()
    }
}

impl<M: Message + Default, H: SampleChannel> Subscriber<M, H> {
    /// The next message that decodes (with a latest-only subscription: the newest).
    pub async fn recv(&self) -> Result<M, BusError> {
        loop {
            let sample = self
                .subscriber
                .handler()
                .next()
                .await
                .ok_or_else(|| BusError::Closed(self.key.clone()))?;
            if let Some(message) = self.decode(&sample) {
                return Ok(message);
            }
        }
    }
}

/// Serves queries with typed requests and replies.
pub struct Queryable {
    queryable: zenoh::query::Queryable<FifoChannelHandler<zenoh::query::Query>>,
    key: String,
    decode_errors: Arc<AtomicU64>,
}

/// One received query, decoded.
pub struct Query<Q> {
    pub request: Q,
    query: zenoh::query::Query,
}

impl<Q> Query<Q> {
    pub async fn reply<R: Message>(&self, reply: &R) -> Result<(), BusError> {
        self.query
            .reply(self.query.key_expr().clone(), reply.encode_to_vec())
            .await
            .map_err(zerr)
    }
}

impl Queryable {
    /// The next query whose payload decodes as `Q`; one that does not is answered with an
    /// error reply, counted and logged.
    pub async fn recv<Q: Message + Default>(&self) -> Result<Query<Q>, BusError> {
        loop {
            let query = self
                .queryable
                .recv_async()
                .await
                .map_err(|_| BusError::Closed(self.key.clone()))?;
            let bytes = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            match Q::decode(&*bytes) {
                Ok(request) => return Ok(Query { request, query }),
                Err(e) => {
                    let n = self.decode_errors.fetch_add(1, Ordering::Relaxed) + 1;
                    tracing::warn!(key = %self.key, "answered an undecodable query ({e}); {n} so far");
                    let message = format!("could not decode the request: {e}");
                    if let Err(e) = query.reply_err(message).await {
                        tracing::warn!("replying to a bad query: {e}");
                    }
                }
            }
        }
    }
}
