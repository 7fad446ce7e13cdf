//! The key space. Every key edgetrace uses is built here, nowhere else.
//!
//! ```text
//! edgetrace/cell/{cell}/camera/info        CameraInfo
//! edgetrace/cell/{cell}/camera/frame       RgbdFrame
//! edgetrace/cell/{cell}/camera/ground_truth  queryable: GroundTruth (simulated scenes only)
//! edgetrace/cell/{cell}/detector/edge      EdgeObservation
//! edgetrace/cell/{cell}/detector/method    queryable: DetectorMethod -> Ack
//! edgetrace/cell/{cell}/arm/state          ArmState
//! edgetrace/cell/{cell}/arm/command        ArmCommand (trajectory | stop | keep-alive)
//! edgetrace/cell/{cell}/arm/estop          EmergencyStop (the gateway's; the driver only stops)
//! edgetrace/cell/{cell}/base/state         BaseState (a simulated mobile base)
//! edgetrace/cell/{cell}/base/command       BaseCommand
//! edgetrace/cell/{cell}/trace/start        queryable: TraceStart -> Ack
//! edgetrace/cell/{cell}/trace/cancel       queryable: TraceCancel -> Ack
//! edgetrace/cell/{cell}/info               queryable: (any) -> CellInfo
//! edgetrace/cell/{cell}/trace/progress     TraceProgress
//! edgetrace/cell/{cell}/trace/result       TraceResult
//! edgetrace/cell/{cell}/trace/status       queryable: (any) -> TraceStatus
//! edgetrace/cell/{cell}/alive/{service}    liveliness token per running service
//! ```

use edgetrace_proto::v1;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::marker::PhantomData;
use std::str::FromStr;
use thiserror::Error;

pub const ROOT: &str = "edgetrace";

#[derive(Debug, Error, PartialEq)]
#[error("invalid {what} {value:?}: use 1-64 characters from a-z, A-Z, 0-9, '-' and '_'")]
pub struct InvalidName {
    pub what: &'static str,
    pub value: String,
}

/// Checks a cell or service name is safe to put in a key (no '/', '*', '$', '?', '#', spaces).
pub fn validate_name(what: &'static str, value: &str) -> Result<(), InvalidName> {
    let ok = !value.is_empty()
        && value.len() <= 64
        && value
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(InvalidName {
            what,
            value: value.to_string(),
        })
    }
}

/// A cell's name, checked once where it enters (a cell file, a request, a key) so that every
/// key built from it is a plain, single-segment key.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct CellId(String);

impl CellId {
    pub fn new(name: impl Into<String>) -> Result<Self, InvalidName> {
        let name = name.into();
        validate_name("cell", &name)?;
        Ok(Self(name))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl FromStr for CellId {
    type Err = InvalidName;
    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Self::new(name)
    }
}

impl TryFrom<String> for CellId {
    type Error = InvalidName;
    fn try_from(name: String) -> Result<Self, Self::Error> {
        Self::new(name)
    }
}

impl From<CellId> for String {
    fn from(cell: CellId) -> Self {
        cell.0
    }
}

/// A cell id reads as the plain name it is.
impl std::ops::Deref for CellId {
    type Target = str;
    fn deref(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for CellId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl PartialEq<str> for CellId {
    fn eq(&self, other: &str) -> bool {
        self.0 == other
    }
}

impl PartialEq<CellId> for String {
    fn eq(&self, other: &CellId) -> bool {
        *self == other.0
    }
}

impl PartialEq<CellId> for str {
    fn eq(&self, other: &CellId) -> bool {
        *self == other.0
    }
}

impl PartialEq<&str> for CellId {
    fn eq(&self, other: &&str) -> bool {
        self.0 == *other
    }
}

/// Which cells a key names: one [`CellId`], or [`AnyCell`] for a subscriber that listens to
/// every cell (the gateway's fleet view).
pub trait Cells {
    fn segment(&self) -> &str;
}

impl Cells for CellId {
    fn segment(&self) -> &str {
        &self.0
    }
}

/// Every cell: the `*` segment of a subscriber's key.
pub struct AnyCell;

impl Cells for AnyCell {
    fn segment(&self) -> &str {
        "*"
    }
}

/// A published key whose every message is an `M`.
pub struct Topic<M> {
    key: String,
    _message: PhantomData<fn() -> M>,
}

/// A queryable key: requests are `Q`, replies `R`.
pub struct Service<Q, R> {
    key: String,
    _messages: PhantomData<fn(Q) -> R>,
}

impl<M> Topic<M> {
    fn new(key: String) -> Self {
        Self {
            key,
            _message: PhantomData,
        }
    }

    pub fn as_str(&self) -> &str {
        &self.key
    }
}

impl<Q, R> Service<Q, R> {
    fn new(key: String) -> Self {
        Self {
            key,
            _messages: PhantomData,
        }
    }

    pub fn as_str(&self) -> &str {
        &self.key
    }
}

impl<M> Clone for Topic<M> {
    fn clone(&self) -> Self {
        Self::new(self.key.clone())
    }
}

impl<Q, R> Clone for Service<Q, R> {
    fn clone(&self) -> Self {
        Self::new(self.key.clone())
    }
}

impl<M> fmt::Display for Topic<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.key)
    }
}

impl<Q, R> fmt::Display for Service<Q, R> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.key)
    }
}

fn cell_key(cell: &impl Cells, suffix: &str) -> String {
    format!("{ROOT}/cell/{}/{suffix}", cell.segment())
}

pub fn camera_info(cell: &impl Cells) -> Topic<v1::CameraInfo> {
    Topic::new(cell_key(cell, "camera/info"))
}
pub fn camera_frame(cell: &impl Cells) -> Topic<v1::RgbdFrame> {
    Topic::new(cell_key(cell, "camera/frame"))
}
/// Simulated scenes only: the workpiece's true edge.
pub fn ground_truth(cell: &impl Cells) -> Service<v1::Header, v1::GroundTruth> {
    Service::new(cell_key(cell, "camera/ground_truth"))
}
pub fn detector_edge(cell: &impl Cells) -> Topic<v1::EdgeObservation> {
    Topic::new(cell_key(cell, "detector/edge"))
}
/// The same key, read for each observation's header, timing and error only.
pub fn detector_edge_summary(cell: &impl Cells) -> Topic<v1::EdgeObservationSummary> {
    Topic::new(cell_key(cell, "detector/edge"))
}
pub fn detector_method(cell: &impl Cells) -> Service<v1::DetectorMethod, v1::Ack> {
    Service::new(cell_key(cell, "detector/method"))
}
pub fn arm_state(cell: &impl Cells) -> Topic<v1::ArmState> {
    Topic::new(cell_key(cell, "arm/state"))
}
/// A trajectory, a stop or a keep-alive.
pub fn arm_command(cell: &impl Cells) -> Topic<v1::ArmCommand> {
    Topic::new(cell_key(cell, "arm/command"))
}
/// The gateway's e-stop: the driver treats every message on it as a stop.
pub fn arm_estop(cell: &impl Cells) -> Topic<v1::EmergencyStop> {
    Topic::new(cell_key(cell, "arm/estop"))
}
pub fn base_state(cell: &impl Cells) -> Topic<v1::BaseState> {
    Topic::new(cell_key(cell, "base/state"))
}
pub fn base_command(cell: &impl Cells) -> Topic<v1::BaseCommand> {
    Topic::new(cell_key(cell, "base/command"))
}
pub fn trace_start(cell: &impl Cells) -> Service<v1::TraceStart, v1::Ack> {
    Service::new(cell_key(cell, "trace/start"))
}
pub fn trace_cancel(cell: &impl Cells) -> Service<v1::TraceCancel, v1::Ack> {
    Service::new(cell_key(cell, "trace/cancel"))
}
pub fn trace_progress(cell: &impl Cells) -> Topic<v1::TraceProgress> {
    Topic::new(cell_key(cell, "trace/progress"))
}
pub fn trace_result(cell: &impl Cells) -> Topic<v1::TraceResult> {
    Topic::new(cell_key(cell, "trace/result"))
}
/// The running job, its latest progress and the cell's last results.
pub fn trace_status(cell: &impl Cells) -> Service<v1::Header, v1::TraceStatus> {
    Service::new(cell_key(cell, "trace/status"))
}
pub fn cell_info(cell: &impl Cells) -> Service<v1::Header, v1::CellInfo> {
    Service::new(cell_key(cell, "info"))
}
/// A liveliness token's key (liveliness, not a topic: it carries no messages).
pub fn alive(cell: &CellId, service: &str) -> String {
    cell_key(cell, &format!("alive/{service}"))
}
/// Matches every liveliness token of every cell.
pub const ALL_ALIVE: &str = "edgetrace/cell/*/alive/*";

/// Whether a sample or query on `key` is one a subscriber or queryable declared on `declared`
/// may take: the very key, or, where `declared` has `*` chunks (a subscriber of every cell),
/// a key with a valid name in each of them. A key with a wildcard in it (`$*`, `*`, `**`) is
/// never one: someone put or queried on a key expression, not on a key.
pub fn delivers(declared: &str, key: &str) -> bool {
    let (mut declared, mut key) = (declared.split('/'), key.split('/'));
    loop {
        match (declared.next(), key.next()) {
            (None, None) => return true,
            (Some("*"), Some(chunk)) if validate_name("key chunk", chunk).is_ok() => {}
            (Some(want), Some(chunk)) if want == chunk && !chunk.contains('*') => {}
            _ => return false,
        }
    }
}

/// The cell a concrete key `edgetrace/cell/{cell}/...` names.
pub fn cell_of(key: &str) -> Option<CellId> {
    let mut parts = key.split('/');
    match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(ROOT), Some("cell"), Some(cell), Some(_)) => cell.parse().ok(),
        _ => None,
    }
}

/// Splits a liveliness key `edgetrace/cell/{cell}/alive/{service}` into (cell, service), both
/// valid names (a token declared on a key expression names no cell).
pub fn parse_alive(key: &str) -> Option<(&str, &str)> {
    let mut parts = key.split('/');
    match (
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
    ) {
        (Some(ROOT), Some("cell"), Some(cell), Some("alive"), Some(service), None)
            if validate_name("cell", cell).is_ok() && validate_name("service", service).is_ok() =>
        {
            Some((cell, service))
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alive_keys_round_trip() {
        let key = alive(&CellId::new("cell-1").unwrap(), "camera");
        assert_eq!(key, "edgetrace/cell/cell-1/alive/camera");
        assert_eq!(parse_alive(&key), Some(("cell-1", "camera")));
        assert_eq!(parse_alive("edgetrace/cell/c/arm/state"), None);
        assert_eq!(parse_alive("edgetrace/cell/c/alive/x/y"), None);
    }

    #[test]
    fn only_the_declared_key_or_concrete_keys_of_its_pattern_are_delivered() {
        let exact = "edgetrace/cell/cell-1/arm/command";
        assert!(delivers(exact, exact));
        for forged in [
            "edgetrace/cell/cell-1/arm/comm$*",
            "edgetrace/cell/cell-1/*/command",
            "edgetrace/cell/cell-1/arm/**",
            "edgetrace/cell/cell-1/**",
            "edgetrace/cell/*/arm/command",
            "edgetrace/**",
            "edgetrace/cell/cell-1/arm/command/x",
            "edgetrace/cell/cell-1/arm",
        ] {
            assert!(!delivers(exact, forged), "{forged}");
        }
        let any = "edgetrace/cell/*/trace/result";
        assert!(delivers(any, "edgetrace/cell/cell-2/trace/result"));
        for forged in [
            "edgetrace/cell/*/trace/result",
            "edgetrace/cell/c$*/trace/result",
            "edgetrace/cell/**/trace/result",
            "edgetrace/cell/cell-2/trace/res$*",
        ] {
            assert!(!delivers(any, forged), "{forged}");
        }
        assert_eq!(
            cell_of("edgetrace/cell/cell-2/trace/result").unwrap(),
            "cell-2"
        );
        assert_eq!(cell_of("edgetrace/cell/*/trace/result"), None);
        assert_eq!(parse_alive("edgetrace/cell/*/alive/kinematics"), None);
        assert_eq!(parse_alive("edgetrace/cell/cell-1/alive/$*"), None);
    }

    #[test]
    fn names_that_would_break_keys_are_rejected() {
        assert!(validate_name("cell", "cell-1").is_ok());
        for bad in ["", "a/b", "*", "a b", "cell$", &"x".repeat(65)] {
            assert!(validate_name("cell", bad).is_err(), "{bad:?} accepted");
            assert!(bad.parse::<CellId>().is_err(), "{bad:?} accepted as a cell");
        }
    }

    #[test]
    fn a_cell_id_is_checked_when_deserialized() {
        let ok: CellId = serde_json::from_str("\"cell-2\"").unwrap();
        assert_eq!(ok.as_str(), "cell-2");
        let err = serde_json::from_str::<CellId>("\"cell/2\"").unwrap_err();
        assert!(err.to_string().contains("invalid cell"), "{err}");
    }

    #[test]
    fn keys_name_one_cell_or_every_cell() {
        let cell: CellId = "cell-1".parse().unwrap();
        assert_eq!(
            arm_command(&cell).as_str(),
            "edgetrace/cell/cell-1/arm/command"
        );
        assert_eq!(
            trace_progress(&AnyCell).as_str(),
            "edgetrace/cell/*/trace/progress"
        );
        assert_eq!(
            trace_start(&cell).to_string(),
            "edgetrace/cell/cell-1/trace/start"
        );
    }
}
