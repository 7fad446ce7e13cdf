//! The wire enums by the names users, configs and the gateway's JSON write them: "acute" and
//! "obtuse" for a trace mode, "approaching", "tracing", "moving_base" and "finishing" for a
//! trace's phase.

use crate::v1::{TraceMode, TracePhase};

/// A name that is not one of an enum's.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} {name:?} is not known; valid: {valid}")]
pub struct UnknownName {
    pub what: &'static str,
    pub name: String,
    pub valid: String,
}

impl TraceMode {
    /// Every mode a trace may ask for.
    pub const ALL: [TraceMode; 2] = [TraceMode::Acute, TraceMode::Obtuse];

    /// "acute", "obtuse" ("unspecified" for the wire's default).
    pub fn name(self) -> &'static str {
        match self {
            TraceMode::Unspecified => "unspecified",
            TraceMode::Acute => "acute",
            TraceMode::Obtuse => "obtuse",
        }
    }

    /// The mode of that name.
    pub fn parse(name: &str) -> Result<Self, UnknownName> {
        Self::ALL
            .into_iter()
            .find(|mode| mode.name() == name)
            .ok_or_else(|| UnknownName {
                what: "trace mode",
                name: name.to_string(),
                valid: quoted(Self::ALL.iter().map(|m| m.name())),
            })
    }

    /// The mode a message carries, refusing the unset default and unknown numbers.
    pub fn of_wire(value: i32) -> Result<Self, UnknownName> {
        match TraceMode::try_from(value) {
            Ok(TraceMode::Unspecified) | Err(_) => Err(UnknownName {
                what: "trace mode",
                name: value.to_string(),
                valid: quoted(Self::ALL.iter().map(|m| m.name())),
            }),
            Ok(mode) => Ok(mode),
        }
    }
}

impl TracePhase {
    /// "approaching", "tracing", "moving_base", "finishing" ("unspecified" for the default).
    pub fn name(self) -> &'static str {
        match self {
            TracePhase::Unspecified => "unspecified",
            TracePhase::Approaching => "approaching",
            TracePhase::Tracing => "tracing",
            TracePhase::MovingBase => "moving_base",
            TracePhase::Finishing => "finishing",
        }
    }
}

fn quoted<'a>(names: impl Iterator<Item = &'a str>) -> String {
    names
        .map(|n| format!("{n:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_round_trip_by_name_and_refuse_the_rest() {
        for mode in TraceMode::ALL {
            assert_eq!(TraceMode::parse(mode.name()), Ok(mode));
            assert_eq!(TraceMode::of_wire(mode as i32), Ok(mode));
        }
        let e = TraceMode::parse("round").unwrap_err();
        assert_eq!(
            e.to_string(),
            "trace mode \"round\" is not known; valid: \"acute\", \"obtuse\""
        );
        assert!(TraceMode::of_wire(0).is_err());
        assert!(TraceMode::of_wire(99).is_err());
    }

    /// A mode added to the proto and left out of `ALL` would be refused by every parser and
    /// missing from the dashboard: every mode the wire knows is in `ALL`.
    #[test]
    fn every_mode_the_wire_knows_is_in_all() {
        for value in 1..256 {
            if let Ok(mode) = TraceMode::try_from(value) {
                assert!(TraceMode::ALL.contains(&mode), "{mode:?} is not in ALL");
            }
        }
    }
}
