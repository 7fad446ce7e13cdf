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
//! edgetrace/cell/{cell}/base/state         BaseState (a simulated mobile base)
//! edgetrace/cell/{cell}/base/command       BaseCommand
//! edgetrace/cell/{cell}/trace/start        queryable: TraceStart -> Ack
//! edgetrace/cell/{cell}/trace/cancel       queryable: TraceCancel -> Ack
//! edgetrace/cell/{cell}/info               queryable: (any) -> CellInfo
//! edgetrace/cell/{cell}/trace/progress     TraceProgress
//! edgetrace/cell/{cell}/trace/result       TraceResult
//! edgetrace/cell/{cell}/alive/{service}    liveliness token per running service
//! ```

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

fn cell_key(cell: &str, suffix: &str) -> String {
    format!("{ROOT}/cell/{cell}/{suffix}")
}

pub fn camera_info(cell: &str) -> String {
    cell_key(cell, "camera/info")
}
pub fn camera_frame(cell: &str) -> String {
    cell_key(cell, "camera/frame")
}
pub fn ground_truth(cell: &str) -> String {
    cell_key(cell, "camera/ground_truth")
}
pub fn detector_edge(cell: &str) -> String {
    cell_key(cell, "detector/edge")
}
pub fn detector_method(cell: &str) -> String {
    cell_key(cell, "detector/method")
}
pub fn arm_state(cell: &str) -> String {
    cell_key(cell, "arm/state")
}
pub fn arm_command(cell: &str) -> String {
    cell_key(cell, "arm/command")
}
pub fn base_state(cell: &str) -> String {
    cell_key(cell, "base/state")
}
pub fn base_command(cell: &str) -> String {
    cell_key(cell, "base/command")
}
pub fn trace_start(cell: &str) -> String {
    cell_key(cell, "trace/start")
}
pub fn trace_cancel(cell: &str) -> String {
    cell_key(cell, "trace/cancel")
}
pub fn trace_progress(cell: &str) -> String {
    cell_key(cell, "trace/progress")
}
pub fn trace_result(cell: &str) -> String {
    cell_key(cell, "trace/result")
}
pub fn cell_info(cell: &str) -> String {
    cell_key(cell, "info")
}
pub fn alive(cell: &str, service: &str) -> String {
    cell_key(cell, &format!("alive/{service}"))
}
/// Matches every liveliness token of every cell.
pub const ALL_ALIVE: &str = "edgetrace/cell/*/alive/*";

/// Splits a liveliness key `edgetrace/cell/{cell}/alive/{service}` into (cell, service).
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
        (Some(ROOT), Some("cell"), Some(cell), Some("alive"), Some(service), None) => {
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
        let key = alive("cell-1", "camera");
        assert_eq!(key, "edgetrace/cell/cell-1/alive/camera");
        assert_eq!(parse_alive(&key), Some(("cell-1", "camera")));
        assert_eq!(parse_alive("edgetrace/cell/c/arm/state"), None);
        assert_eq!(parse_alive("edgetrace/cell/c/alive/x/y"), None);
    }

    #[test]
    fn names_that_would_break_keys_are_rejected() {
        assert!(validate_name("cell", "cell-1").is_ok());
        for bad in ["", "a/b", "*", "a b", "cell$", &"x".repeat(65)] {
            assert!(validate_name("cell", bad).is_err(), "{bad:?} accepted");
        }
    }
}
