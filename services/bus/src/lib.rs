//! The bus every edgetrace service talks on: the Zenoh key space, the session configuration
//! they share, and typed protobuf publish/subscribe/query on top of Zenoh.
//!
//! A payload that fails to decode is counted (see [`Bus::decode_errors`]) and logged, never a
//! crash: subscribers skip it and wait for the next message.

pub mod clock;
pub mod config;
pub mod keys;
mod session;

pub use config::{BusConfig, ConfigError};
pub use session::{
    Bus, BusError, Header, LiveToken, Publisher, Queryable, Query, Subscriber,
};
