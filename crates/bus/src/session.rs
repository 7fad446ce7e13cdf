//! A service's Zenoh session with typed protobuf publishers, subscribers and queries.
//!
//! Large messages (camera frames) go through Zenoh's shared memory between processes on one
//! host: a publisher encodes such a message straight into a buffer of the session's SHM
//! provider, and a subscriber on the same host reads it where it lies (the payload is one
//! contiguous SHM slice, decoded in place: the message's byte fields are slices of it). A peer
//! on another host, or one with shared memory off (`[bus] shared_memory = false`), gets the
//! same message over the network: Zenoh falls back by itself when its SHM probe of the link
//! fails.

use crate::keys::{self, CellId, Service, Topic};
use crate::{clock, config::BusConfig};
use edgetrace_proto::v1;
use prost::Message;
use prost::bytes::Bytes;
use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;
use thiserror::Error;
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::handlers::{FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::ConsolidationMode;
use zenoh::sample::Sample;
use zenoh::shm::{GarbageCollect, ZShmMut};

/// Messages at least this large are encoded into shared memory when the session has it.
const SHM_MIN_BYTES: usize = 64 * 1024;
/// Each session's SHM pool, bytes: room for a dozen 848x480 RGB-D frames (2.0 MB each) held by
/// slow readers at once. Zenoh maps it when the session first puts a large message.
const SHM_POOL_BYTES: usize = 32 << 20;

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
    /// The session that holds this service's liveliness token, when `[bus] presence_connect`
    /// opened one; else the token is on `session`.
    presence: Option<zenoh::Session>,
    cell: CellId,
    decode_errors: Arc<AtomicU64>,
    shm_received: Arc<AtomicU64>,
    foreign_keys: Arc<AtomicU64>,
}

/// Keeps a service visible in the fleet registry while it lives.
pub struct LiveToken {
    _token: zenoh::liveliness::LivelinessToken,
}

impl Bus {
    /// Opens a session for `cell`. Fails with the config field at fault before touching the network.
    pub async fn open(config: &BusConfig, cell: &CellId) -> Result<Self, BusError> {
        let mut zenoh_config = config.to_zenoh()?;
        shared_memory(&mut zenoh_config, config.shared_memory)?;
        config.check_tls_files()?;
        let presence_config = match config.presence_session() {
            Some(presence) => {
                let mut zenoh_config = presence.to_zenoh()?;
                shared_memory(&mut zenoh_config, false)?;
                Some(zenoh_config)
            }
            None => None,
        };
        let session = zenoh::open(zenoh_config).await.map_err(zerr)?;
        let presence = match presence_config {
            Some(config) => Some(zenoh::open(config).await.map_err(zerr)?),
            None => None,
        };
        Ok(Self {
            session,
            presence,
            cell: cell.clone(),
            decode_errors: Arc::new(AtomicU64::new(0)),
            shm_received: Arc::new(AtomicU64::new(0)),
            foreign_keys: Arc::new(AtomicU64::new(0)),
        })
    }

    pub fn cell(&self) -> &CellId {
        &self.cell
    }

    /// The Zenoh session, for the bus's own modules ([`crate::liveliness`]).
    pub(crate) fn zenoh_session(&self) -> &zenoh::Session {
        &self.session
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
            .presence
            .as_ref()
            .unwrap_or(&self.session)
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

    /// Samples and queries this session's subscribers and queryables dropped since it opened
    /// because they came on a key other than the one declared: a put or query on a key
    /// expression (`…/arm/comm$*`, `…/*/command`) that the router should have refused.
    pub fn foreign_keys(&self) -> u64 {
        self.foreign_keys.load(Ordering::Relaxed)
    }

    /// Messages this session's subscribers received in shared memory, since it opened.
    pub fn shm_received(&self) -> u64 {
        self.shm_received.load(Ordering::Relaxed)
    }

    /// Every message delivered (a job's result): when a link's queue is full the put waits for
    /// room rather than dropping the message, as Zenoh's default would after 1 ms. The router
    /// forwards it the same way, so a reader whose link has stalled (a gateway cut off the
    /// network) holds up everything else this session sends through the router until Zenoh
    /// gives up on that reader (`wait_before_close`, 5 s): only for rare messages that must
    /// arrive, never for a stream that something is waiting on.
    pub async fn publisher<M: Message>(&self, topic: Topic<M>) -> Result<Publisher<M>, BusError> {
        self.declare_publisher(topic, CongestionControl::Block, Priority::Data, false)
            .await
    }

    /// Only the newest message matters (states at a fixed rate, edges, progress): under
    /// congestion a message is dropped rather than holding up the next one.
    pub async fn publisher_latest<M: Message>(
        &self,
        topic: Topic<M>,
    ) -> Result<Publisher<M>, BusError> {
        self.declare_publisher(topic, CongestionControl::Drop, Priority::Data, false)
            .await
    }

    /// Camera frames: latest-only like [`Self::publisher_latest`], and in a lower-priority queue,
    /// so that on a link they share (the router to a recording gateway) megabytes of frames
    /// wait behind the small messages instead of ahead of them.
    pub async fn publisher_frames<M: Message>(
        &self,
        topic: Topic<M>,
    ) -> Result<Publisher<M>, BusError> {
        self.declare_publisher(topic, CongestionControl::Drop, Priority::DataLow, false)
            .await
    }

    /// Commands to a device (arm trajectories, keep-alives, stops, base moves): the highest
    /// priority, sent at once without batching, and dropped rather than waited for where a
    /// queue is full, so that a stalled reader elsewhere (a recorder) never delays the device.
    /// A lost command is what the driver's watchdog and the sender's deadlines already handle.
    pub async fn publisher_commands<M: Message>(
        &self,
        topic: Topic<M>,
    ) -> Result<Publisher<M>, BusError> {
        self.declare_publisher(topic, CongestionControl::Drop, Priority::RealTime, true)
            .await
    }

    async fn declare_publisher<M: Message>(
        &self,
        topic: Topic<M>,
        congestion_control: CongestionControl,
        priority: Priority,
        express: bool,
    ) -> Result<Publisher<M>, BusError> {
        let publisher = self
            .session
            .declare_publisher(topic.as_str().to_string())
            .congestion_control(congestion_control)
            .priority(priority)
            .express(express)
            .await
            .map_err(zerr)?;
        Ok(Publisher {
            publisher,
            session: self.session.clone(),
            _message: PhantomData,
        })
    }

    /// Every message, in order (for commands and events).
    pub async fn subscribe<M: Message + Default>(
        &self,
        topic: Topic<M>,
    ) -> Result<Subscriber<M, FifoChannelHandler<Sample>>, BusError> {
        let key = topic.as_str().to_string();
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .await
            .map_err(zerr)?;
        Ok(Subscriber::new(subscriber, key, self.counters()))
    }

    /// Only the newest message (for frames and state, where a stale one is worthless).
    pub async fn subscribe_latest<M: Message + Default>(
        &self,
        topic: Topic<M>,
    ) -> Result<Subscriber<M, RingChannelHandler<Sample>>, BusError> {
        self.subscribe_newest(topic, 1).await
    }

    /// Only the newest `depth` messages, oldest first: for a reader that must take every one of
    /// a stream while it keeps up (a detector and its frames), so that two arriving together
    /// (a host too busy for a moment to run the reader, or the sender, between them) cost
    /// none, while a reader that falls behind still skips to the newest.
    pub async fn subscribe_newest<M: Message + Default>(
        &self,
        topic: Topic<M>,
        depth: usize,
    ) -> Result<Subscriber<M, RingChannelHandler<Sample>>, BusError> {
        let key = topic.as_str().to_string();
        let subscriber = self
            .session
            .declare_subscriber(key.clone())
            .with(RingChannel::new(depth))
            .await
            .map_err(zerr)?;
        Ok(Subscriber::new(subscriber, key, self.counters()))
    }

    fn counters(&self) -> Counters {
        Counters {
            decode_errors: self.decode_errors.clone(),
            shm_received: self.shm_received.clone(),
            foreign_keys: self.foreign_keys.clone(),
            foreign_logged: Arc::new(AtomicBool::new(false)),
        }
    }

    /// Sends `request` as a query on `service` and decodes the first reply on that very key, as
    /// soon as it comes: no consolidation, which would hold every reply back until all the
    /// queryables had answered, so a queryable of a process that died and whose session the
    /// router has not dropped yet (over UDP, until its lease runs out) would delay the live
    /// one's answer to the timeout. A reply on another key is dropped and counted.
    pub async fn query<Q: Message, R: Message + Default>(
        &self,
        service: &Service<Q, R>,
        request: &Q,
        timeout: Duration,
    ) -> Result<R, BusError> {
        let key = service.as_str().to_string();
        let replies = self
            .session
            .get(key.clone())
            .consolidation(ConsolidationMode::None)
            .payload(request.encode_to_vec())
            .timeout(timeout)
            .await
            .map_err(zerr)?;
        let reply = loop {
            let reply = replies.recv_async().await.map_err(|_| BusError::NoReply {
                key: key.clone(),
                timeout,
            })?;
            match reply.result() {
                Ok(sample) if sample.key_expr().as_str() != key => {
                    let n = self.foreign_keys.fetch_add(1, Ordering::Relaxed) + 1;
                    tracing::warn!(%key, on = %sample.key_expr(), "dropped a reply on another key; {n} so far");
                }
                _ => break reply,
            }
        };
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

    /// Serves queries on `service`.
    pub async fn queryable<Q, R>(
        &self,
        service: Service<Q, R>,
    ) -> Result<Queryable<Q, R>, BusError> {
        let key = service.as_str().to_string();
        let queryable = self
            .session
            .declare_queryable(key.clone())
            .await
            .map_err(zerr)?;
        Ok(Queryable {
            queryable,
            key,
            counters: self.counters(),
            _messages: PhantomData,
        })
    }

    /// Closes the session, then the presence session and with it the service's token: what the
    /// service sent last (a kinematics' "shut down" result) goes out before the others learn
    /// that it has gone, and so is not taken for a crash.
    pub async fn close(self) {
        if let Err(e) = self.session.close().await {
            tracing::warn!("closing the zenoh session: {e}");
        }
        if let Some(presence) = self.presence
            && let Err(e) = presence.close().await
        {
            tracing::warn!("closing the presence zenoh session: {e}");
        }
    }
}

/// Turns Zenoh's shared memory on or off for the session (on: Zenoh's default, with a pool
/// sized for frames). Links to peers on other hosts fall back to the network either way.
fn shared_memory(config: &mut zenoh::Config, enabled: bool) -> Result<(), BusError> {
    let mut set = |key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| BusError::Zenoh(format!("{key}: {e}")))
    };
    set("transport/shared_memory/enabled", enabled.to_string())?;
    if enabled {
        set(
            "transport/shared_memory/transport_optimization/pool_size",
            SHM_POOL_BYTES.to_string(),
        )?;
    }
    Ok(())
}

pub struct Publisher<M> {
    publisher: zenoh::pubsub::Publisher<'static>,
    session: zenoh::Session,
    _message: PhantomData<fn(M)>,
}

impl<M: Message> Publisher<M> {
    /// Publishes `message`: a large one encoded straight into shared memory when the session's
    /// SHM provider is up and has room, anything else (or then) encoded into a vector.
    pub async fn put(&self, message: &M) -> Result<(), BusError> {
        let len = message.encoded_len();
        if len >= SHM_MIN_BYTES
            && let Some(mut buffer) = self.shm_buffer(len)
        {
            let mut into: &mut [u8] = &mut buffer;
            message.encode(&mut into).map_err(zerr)?;
            return self.publisher.put(buffer).await.map_err(zerr);
        }
        self.publisher
            .put(message.encode_to_vec())
            .await
            .map_err(zerr)
    }

    /// A buffer of `len` bytes from the session's SHM provider; none while the provider starts,
    /// when shared memory is off, or when the pool is full (readers still hold its buffers).
    fn shm_buffer(&self, len: usize) -> Option<ZShmMut> {
        let provider = self.session.get_shm_provider().into_option()?;
        provider
            .alloc(len)
            .with_policy::<GarbageCollect>()
            .wait()
            .ok()
    }
}

/// Whether the `n`th of a kind of bad input is logged: the 1st, 10th, 100th, ..., so that a
/// flood (someone putting garbage at a high rate) neither fills the log nor goes unseen.
fn worth_logging(n: u64) -> bool {
    n > 0 && 10u64.pow(n.ilog10()) == n
}

/// What a session's subscribers and queryables count.
#[derive(Clone)]
struct Counters {
    decode_errors: Arc<AtomicU64>,
    shm_received: Arc<AtomicU64>,
    foreign_keys: Arc<AtomicU64>,
    /// Whether this subscriber or queryable has logged a foreign key yet (it logs the first).
    foreign_logged: Arc<AtomicBool>,
}

impl Counters {
    /// Whether `key` is one the subscription or queryable on `declared` takes; one that is
    /// not is counted, and the first of them logged.
    fn takes(&self, declared: &str, key: &str) -> bool {
        if keys::delivers(declared, key) {
            return true;
        }
        let n = self.foreign_keys.fetch_add(1, Ordering::Relaxed) + 1;
        if !self.foreign_logged.swap(true, Ordering::Relaxed) {
            tracing::warn!(
                declared,
                key,
                "dropped a message on a key other than the one declared (a key expression the router should have refused); {n} on this session so far, later ones counted only"
            );
        }
        false
    }
}

/// Receiving end of a subscription; the handler decides whether every message or only the
/// newest is kept.
pub struct Subscriber<M, H> {
    subscriber: zenoh::pubsub::Subscriber<H>,
    key: String,
    counters: Counters,
    _message: PhantomData<fn() -> M>,
}

impl<M: Message + Default, H> Subscriber<M, H> {
    fn new(subscriber: zenoh::pubsub::Subscriber<H>, key: String, counters: Counters) -> Self {
        Self {
            subscriber,
            key,
            counters,
            _message: PhantomData,
        }
    }

    /// Decodes one sample, counting and logging (not returning) a payload that is not an `M`
    /// or that came on a key this subscription did not declare. A payload in shared memory is
    /// one slice, read in place.
    fn decode(&self, sample: &Sample) -> Option<M> {
        if !self.counters.takes(&self.key, sample.key_expr().as_str()) {
            return None;
        }
        let payload = sample.payload();
        if payload.as_shm().is_some() {
            self.counters.shm_received.fetch_add(1, Ordering::Relaxed);
        }
        match M::decode(payload_bytes(payload)) {
            Ok(message) => Some(message),
            Err(e) => {
                let n = self.counters.decode_errors.fetch_add(1, Ordering::Relaxed) + 1;
                if worth_logging(n) {
                    tracing::warn!(key = %sample.key_expr(), "dropped an undecodable payload ({e}); {n} on this session so far (logged at 1, 10, 100, ...)");
                }
                None
            }
        }
    }
}

impl<M: Message + Default> Subscriber<M, RingChannelHandler<Sample>> {
    /// The newest message of a latest-only subscription if one has come since the last taken,
    /// without waiting: a reader that wants only some of a stream (a recorder keeping one
    /// frame a second) decodes only those it takes.
    pub fn take_newest(&self) -> Result<Option<M>, BusError> {
        let sample = self
            .subscriber
            .handler()
            .try_recv()
            .map_err(|_| BusError::Closed(self.key.clone()))?;
        Ok(sample.and_then(|sample| self.decode(&sample)))
    }
}

/// A payload as `Bytes` that a message's byte fields (a frame's images) are decoded out of as
/// shared slices, not copies: a payload in one piece (a shared-memory buffer, or a message that
/// came in one batch) is kept alive by them; one in pieces is joined once.
fn payload_bytes(payload: &ZBytes) -> Bytes {
    if payload.slices().nth(1).is_none() {
        Bytes::from_owner(OnePiece(payload.clone()))
    } else {
        Bytes::from(payload.to_bytes().into_owned())
    }
}

/// A payload in one piece, lent as that piece.
struct OnePiece(ZBytes);

impl AsRef<[u8]> for OnePiece {
    fn as_ref(&self) -> &[u8] {
        self.0.slices().next().unwrap_or_default()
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
    /// The next sample, whatever it holds.
    async fn next_sample(&self) -> Result<Sample, BusError> {
        self.subscriber
            .handler()
            .next()
            .await
            .ok_or_else(|| BusError::Closed(self.key.clone()))
    }

    /// The next message that decodes (with a latest-only subscription: the newest).
    pub async fn recv(&self) -> Result<M, BusError> {
        loop {
            if let Some(message) = self.decode(&self.next_sample().await?) {
                return Ok(message);
            }
        }
    }

    /// The next message that decodes, with the cell its key names: for a subscription of every
    /// cell ([`keys::AnyCell`]), where the cell comes from the key the router delivered it on,
    /// never from the message's own header.
    pub async fn recv_from_cell(&self) -> Result<(CellId, M), BusError> {
        loop {
            let sample = self.next_sample().await?;
            if let Some(message) = self.decode(&sample)
                && let Some(cell) = keys::cell_of(sample.key_expr().as_str())
            {
                return Ok((cell, message));
            }
        }
    }
}

/// Serves queries with typed requests (`Q`) and replies (`R`).
pub struct Queryable<Q, R> {
    queryable: zenoh::query::Queryable<FifoChannelHandler<zenoh::query::Query>>,
    key: String,
    counters: Counters,
    _messages: PhantomData<fn(Q) -> R>,
}

/// One received query, decoded, to be answered with an `R`.
pub struct Query<Q, R> {
    pub request: Q,
    query: zenoh::query::Query,
    _reply: PhantomData<fn() -> R>,
}

impl<Q, R: Message> Query<Q, R> {
    pub async fn reply(&self, reply: &R) -> Result<(), BusError> {
        self.query
            .reply(self.query.key_expr().clone(), reply.encode_to_vec())
            .await
            .map_err(zerr)
    }
}

impl<Q: Message + Default, R> Queryable<Q, R> {
    /// The next query on the declared key whose payload decodes as `Q`; one that does not
    /// decode is answered with an error reply, counted and logged; one on a key expression
    /// (`…/trace/star$*`) is dropped unanswered and counted.
    pub async fn recv(&self) -> Result<Query<Q, R>, BusError> {
        loop {
            let query = self
                .queryable
                .recv_async()
                .await
                .map_err(|_| BusError::Closed(self.key.clone()))?;
            if !self.counters.takes(&self.key, query.key_expr().as_str()) {
                continue;
            }
            let bytes = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            match Q::decode(&*bytes) {
                Ok(request) => {
                    return Ok(Query {
                        request,
                        query,
                        _reply: PhantomData,
                    });
                }
                Err(e) => {
                    let n = self.counters.decode_errors.fetch_add(1, Ordering::Relaxed) + 1;
                    if worth_logging(n) {
                        tracing::warn!(key = %self.key, "answered an undecodable query ({e}); {n} on this session so far (logged at 1, 10, 100, ...)");
                    }
                    let message = format!("could not decode the request: {e}");
                    if let Err(e) = query.reply_err(message).await {
                        tracing::warn!("replying to a bad query: {e}");
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keys::AnyCell;

    /// A frame of `width` x `height` with a pattern in both images.
    fn frame(width: u32, height: u32) -> v1::RgbdFrame {
        let pixels = (width * height) as usize;
        v1::RgbdFrame {
            header: Some(Header::new("test").now()),
            width,
            height,
            color_rgb8: (0..pixels * 3)
                .map(|i| (i * 7 % 251) as u8)
                .collect::<Vec<u8>>()
                .into(),
            depth_u16le: (0..pixels * 2)
                .map(|i| (i * 13 % 253) as u8)
                .collect::<Vec<u8>>()
                .into(),
            depth_scale_m: 0.001,
            t_base_camera: None,
        }
    }

    /// Sends `sent` from one session to another on loopback (both with `shared_memory`) until ten
    /// copies arrived; the last and how many the receiver got in shared memory.
    async fn deliver(sent: &v1::RgbdFrame, shared_memory: bool) -> (v1::RgbdFrame, u64) {
        let config = |connect: Vec<String>| BusConfig {
            connect,
            shared_memory,
            ..Default::default()
        };
        let cell: CellId = "test".parse().unwrap();
        let publisher_bus = Bus::open(&config(vec![]), &cell).await.unwrap();
        let endpoint = publisher_bus.listening().await[0].clone();
        let subscriber_bus = Bus::open(&config(vec![endpoint]), &cell).await.unwrap();
        let frames = subscriber_bus
            .subscribe_latest(keys::camera_frame(&cell))
            .await
            .unwrap();
        let publisher = publisher_bus
            .publisher_frames(keys::camera_frame(&cell))
            .await
            .unwrap();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
        // Put until the subscription is matched and ten frames are through (the first may go
        // before the publisher's SHM provider is up).
        let mut received = Vec::new();
        while received.len() < 10 {
            assert!(
                tokio::time::Instant::now() < deadline,
                "{} frames arrived within 20 s",
                received.len()
            );
            publisher.put(sent).await.unwrap();
            if let Ok(frame) = tokio::time::timeout(Duration::from_millis(300), frames.recv()).await
            {
                received.push(frame.unwrap());
            }
        }
        let received = received.pop().expect("ten frames");
        let in_shm = subscriber_bus.shm_received();
        subscriber_bus.close().await;
        publisher_bus.close().await;
        (received, in_shm)
    }

    /// A session of a service (`cell-1`) and a raw Zenoh session of someone else's on loopback,
    /// connected to it, with no router between them to refuse anything.
    async fn service_and_raw_session() -> (Bus, zenoh::Session) {
        let cell: CellId = "cell-1".parse().unwrap();
        let bus = Bus::open(&BusConfig::default(), &cell).await.unwrap();
        let endpoint = bus.listening().await[0].clone();
        let mut config = zenoh::Config::default();
        config
            .insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
            .unwrap();
        config
            .insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        (bus, zenoh::open(config).await.unwrap())
    }

    #[test]
    fn bad_input_is_logged_at_powers_of_ten() {
        let logged: Vec<u64> = (0..2000).filter(|&n| worth_logging(n)).collect();
        assert_eq!(logged, vec![1, 10, 100, 1000]);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn samples_and_queries_on_key_expressions_are_dropped_and_counted() {
        let (bus, raw) = service_and_raw_session().await;
        let cell = bus.cell().clone();
        let commands = bus.subscribe(keys::arm_command(&cell)).await.unwrap();
        let every = bus.subscribe(keys::trace_result(&AnyCell)).await.unwrap();
        let starts = bus.queryable(keys::trace_start(&cell)).await.unwrap();
        let stop = |reason: &str| v1::ArmCommand {
            header: Some(Header::new("cell-1").now()),
            command: Some(v1::arm_command::Command::Stop(v1::Stop {
                reason: reason.into(),
            })),
        };
        let result = |job: &str| v1::TraceResult {
            job_id: job.into(),
            ..Default::default()
        };
        let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
        // Forged first, then the real keys, over and over until both real ones have arrived
        // (the raw session learns of each subscription on its own time): whatever came
        // through before them must be the real ones.
        let (mut exact, mut first) = (None, None);
        while exact.is_none() || first.is_none() {
            assert!(
                tokio::time::Instant::now() < deadline,
                "within 20 s: arm command {exact:?}, trace result {first:?}"
            );
            for forged in [
                "edgetrace/cell/cell-1/arm/comm$*",
                "edgetrace/cell/cell-1/*/command",
                "edgetrace/cell/cell-1/arm/**",
            ] {
                raw.put(forged, stop("forged").encode_to_vec())
                    .await
                    .unwrap();
            }
            raw.put(
                "edgetrace/cell/*/trace/result",
                result("forged").encode_to_vec(),
            )
            .await
            .unwrap();
            raw.put(
                "edgetrace/cell/cell-2/trace/result",
                result("real").encode_to_vec(),
            )
            .await
            .unwrap();
            raw.put(
                keys::arm_command(&cell).as_str(),
                stop("real").encode_to_vec(),
            )
            .await
            .unwrap();
            let wait = Duration::from_millis(300);
            if exact.is_none()
                && let Ok(command) = tokio::time::timeout(wait, commands.recv()).await
            {
                exact = Some(command.unwrap());
            }
            if first.is_none()
                && let Ok(received) = tokio::time::timeout(wait, every.recv_from_cell()).await
            {
                first = Some(received.unwrap());
            }
        }
        let (exact, (from, first)) = (exact.unwrap(), first.unwrap());
        assert_eq!(exact.command, stop("real").command);
        assert_eq!((from.as_str(), first.job_id.as_str()), ("cell-2", "real"));
        assert!(bus.foreign_keys() >= 4, "{} dropped", bus.foreign_keys());
        // A query on a key expression that covers trace/start is not served; the exact one is.
        let replies = raw
            .get("edgetrace/cell/cell-1/trace/star$*")
            .timeout(Duration::from_millis(500))
            .await
            .unwrap();
        let served = tokio::spawn(async move {
            let query = starts.recv().await.unwrap();
            query.reply(&v1::Ack::default()).await.unwrap();
            query.request
        });
        assert!(
            replies.recv_async().await.is_err(),
            "the forged query got a reply"
        );
        let replies = raw
            .get(keys::trace_start(&cell).as_str())
            .payload(v1::TraceStart::default().encode_to_vec())
            .timeout(Duration::from_secs(5))
            .await
            .unwrap();
        assert!(replies.recv_async().await.unwrap().result().is_ok());
        assert_eq!(served.await.unwrap(), v1::TraceStart::default());
        raw.close().await.unwrap();
        bus.close().await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn frames_between_local_sessions_go_through_shared_memory_only_when_it_is_on() {
        let sent = frame(848, 480);
        let (received, in_shm) = deliver(&sent, true).await;
        assert_eq!(received, sent);
        assert!(in_shm >= 1, "no frame arrived in shared memory");
        let (received, in_shm) = deliver(&sent, false).await;
        assert_eq!(received, sent);
        assert_eq!(in_shm, 0, "shared memory off, yet a frame arrived in it");
        // A message too small for shared memory goes as it always did.
        let small = frame(4, 3);
        let (received, in_shm) = deliver(&small, true).await;
        assert_eq!(received, small);
        assert_eq!(in_shm, 0, "a small message arrived in shared memory");
    }
}
