//! The bus every edgetrace service talks on: the Zenoh key space, the session configuration
//! they share, typed protobuf publish/subscribe/query on top of Zenoh, and who is on the bus
//! as it changes ([`liveliness`]).
//!
//! A payload that fails to decode is counted (see [`Bus::decode_errors`]) and logged, never a
//! crash: subscribers skip it and wait for the next message. So is a sample or query that
//! arrives on a key other than the one declared (a wildcard put, a query on `…/trace/star$*`):
//! see [`Bus::foreign_keys`]. Who may use which key is [`access`]'s table.

pub mod access;
pub mod clock;
pub mod config;
pub mod keys;
pub mod liveliness;
pub mod ready;
mod session;
pub mod shutdown;

pub use config::{BusConfig, ConfigError, TlsConfig, set_service_name};
pub use keys::{AnyCell, CellId};
pub use liveliness::{AliveChange, AliveWatch};
pub use ready::{Endpoints, ReadyError, ReadyFile};
pub use shutdown::Shutdown;
/// A subscription that keeps every message, in order.
pub type Every<M> = Subscriber<M, zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;
/// A subscription that keeps only the newest message.
pub type Latest<M> = Subscriber<M, zenoh::handlers::RingChannelHandler<zenoh::sample::Sample>>;

pub use session::{Bus, BusError, Header, LiveToken, Publisher, Query, Queryable, Subscriber};
