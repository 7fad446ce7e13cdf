//! The job model, typed: what kind a job is, where it runs and in which trace mode (the proto's
//! [`TraceMode`]). A request is parsed into these once ([`crate::request`]); strings exist only
//! where a job meets JSON (the names below, and the API's view of a job in [`crate::store`])
//! and SQLite ([`crate::store`] maps them to and from columns).

use edgetrace_bus::CellId;
use edgetrace_bus::keys::InvalidName;
pub use edgetrace_proto::v1::TraceMode;
use utoipa::ToSchema;
use utoipa::openapi::RefOr;
use utoipa::openapi::schema::{ObjectBuilder, Schema, Type};

/// What a job is: a trace on one cell, or an edge split among cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobKind {
    /// Runs on one cell (a part of a fleet job too).
    Cell,
    /// Split among cells; its parts are cell jobs.
    Fleet,
}

impl JobKind {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Cell => "cell",
            Self::Fleet => "fleet",
        }
    }

    /// The kind of that name.
    pub fn parse(name: &str) -> Option<Self> {
        [Self::Cell, Self::Fleet]
            .into_iter()
            .find(|k| k.as_str() == name)
    }
}

/// Where a job runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// On this cell.
    Cell(CellId),
    /// Split among these cells, one part each.
    Fleet(Vec<CellId>),
}

impl Target {
    pub fn kind(&self) -> JobKind {
        match self {
            Self::Cell(_) => JobKind::Cell,
            Self::Fleet(_) => JobKind::Fleet,
        }
    }

    /// How the API and the store name it: the cell, or the fleet job's cells joined by commas
    /// (a cell's name has none).
    pub fn label(&self) -> String {
        match self {
            Self::Cell(cell) => cell.to_string(),
            Self::Fleet(cells) => cells
                .iter()
                .map(CellId::as_str)
                .collect::<Vec<_>>()
                .join(","),
        }
    }

    /// The target a job of `kind` labelled `label` ([`Target::label`]) has.
    pub fn from_label(kind: JobKind, label: &str) -> Result<Self, InvalidName> {
        Ok(match kind {
            JobKind::Cell => Self::Cell(label.parse()?),
            JobKind::Fleet if label.is_empty() => Self::Fleet(Vec::new()),
            JobKind::Fleet => {
                Self::Fleet(label.split(',').map(str::parse).collect::<Result<_, _>>()?)
            }
        })
    }

    /// The cell of a cell job.
    pub fn cell(&self) -> Option<&CellId> {
        match self {
            Self::Cell(cell) => Some(cell),
            Self::Fleet(_) => None,
        }
    }
}

/// The OpenAPI schema of a trace mode as the API writes it: its name. Describes
/// [`TraceMode`] in the document; never a value.
pub enum TraceModeName {}

impl utoipa::PartialSchema for TraceModeName {
    fn schema() -> RefOr<Schema> {
        ObjectBuilder::new()
            .schema_type(Type::String)
            .enum_values(Some(TraceMode::ALL.map(TraceMode::name)))
            .description(Some(
                "The trace mode: \"acute\" (a sharp edge, found in the colour image) or \"obtuse\" (where a flat face starts to curve, found in depth).",
            ))
            .into()
    }
}

impl ToSchema for TraceModeName {
    fn name() -> std::borrow::Cow<'static, str> {
        "TraceMode".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_target_is_named_as_before_and_read_back() {
        let cell = Target::Cell("cell-1".parse().unwrap());
        assert_eq!(cell.label(), "cell-1");
        assert_eq!(Target::from_label(JobKind::Cell, "cell-1"), Ok(cell));
        let fleet = Target::Fleet(vec!["a".parse().unwrap(), "b".parse().unwrap()]);
        assert_eq!(fleet.label(), "a,b");
        assert_eq!(fleet.kind(), JobKind::Fleet);
        assert_eq!(Target::from_label(JobKind::Fleet, "a,b"), Ok(fleet));
        assert_eq!(
            Target::from_label(JobKind::Fleet, ""),
            Ok(Target::Fleet(vec![]))
        );
        assert!(Target::from_label(JobKind::Cell, "a,b").is_err());
        assert_eq!(JobKind::parse("fleet"), Some(JobKind::Fleet));
        assert_eq!(JobKind::parse("cells"), None);
    }
}
