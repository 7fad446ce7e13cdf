//! The physical workpieces (section 3.4), traced end to end: the 600 x 170 mm plywood
//! aerostructure, the 400 x 200 mm concave Perspex cutout and the curved MDF sheet, each by a
//! whole simulated cell (separate processes over Zenoh, a job over HTTP) with D435 depth noise.
//! The paper traced them to 5 mm.

use crate::{EvalOptions, Row};

/// Target RMS of each trace, millimetres.
pub const TARGET_RMS_MM: f64 = 1.5;
/// Each trace must cover this fraction of the true edge (within 5 mm).
pub const TARGET_COVERAGE: f64 = 0.9;
/// The workpieces: scene name and what the paper calls it.
pub const WORKPIECES: [(&str, &str); 3] = [
    ("aerostructure-600", "plywood aerostructure 600 x 170 mm"),
    ("perspex-400", "concave Perspex 400 x 200 mm"),
    ("mdf-curved", "curved MDF sheet"),
];

/// How an end-to-end trace went, as the demo reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceOutcome {
    pub succeeded: bool,
    pub rms_mm: Option<f64>,
    pub max_mm: Option<f64>,
    pub coverage: Option<f64>,
    pub error: Option<String>,
}

/// Runs one whole trace of a scene with depth noise on.
pub type Tracer<'a> = &'a dyn Fn(&str) -> anyhow::Result<TraceOutcome>;

/// The row for one outcome.
pub fn row(scene: &str, name: &str, outcome: &anyhow::Result<TraceOutcome>) -> Row {
    let (ours, pass) = match outcome {
        Ok(o) => {
            let pass = o.succeeded
                && o.rms_mm.is_some_and(|r| r <= TARGET_RMS_MM)
                && o.coverage.is_some_and(|c| c >= TARGET_COVERAGE);
            let figures = format!(
                "RMS {} mm, max {} mm, coverage {}",
                o.rms_mm.map_or("-".into(), |v| format!("{v:.2}")),
                o.max_mm.map_or("-".into(), |v| format!("{v:.2}")),
                o.coverage.map_or("-".into(), |v| format!("{v:.3}")),
            );
            match &o.error {
                Some(e) if !o.succeeded => (format!("failed: {e}; {figures}"), pass),
                _ => (figures, pass),
            }
        }
        Err(e) => (format!("could not run: {e:#}"), false),
    };
    Row {
        experiment: format!("Physical workpiece traced end to end: {name} ({scene}, 3.4)"),
        paper: "5 mm".into(),
        ours,
        target: format!("RMS ≤ {TARGET_RMS_MM} mm with depth noise, coverage ≥ {TARGET_COVERAGE}"),
        pass,
    }
}

pub fn run(options: &EvalOptions, progress: &dyn Fn(&str)) -> anyhow::Result<Vec<Row>> {
    let Some(tracer) = options.tracer else {
        return Ok(Vec::new());
    };
    let workpieces = if options.quick {
        &WORKPIECES[..1]
    } else {
        &WORKPIECES[..]
    };
    Ok(workpieces
        .iter()
        .map(|(scene, name)| {
            progress(&format!("tracing the {name} end to end"));
            row(scene, name, &tracer(scene))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(rms: f64, coverage: f64) -> anyhow::Result<TraceOutcome> {
        Ok(TraceOutcome {
            succeeded: true,
            rms_mm: Some(rms),
            max_mm: Some(rms * 2.0),
            coverage: Some(coverage),
            error: None,
        })
    }

    #[test]
    fn a_row_passes_only_within_both_bars() {
        assert!(row("s", "n", &outcome(1.0, 0.95)).pass);
        assert!(!row("s", "n", &outcome(1.6, 0.95)).pass);
        assert!(!row("s", "n", &outcome(1.0, 0.5)).pass);
        let failed = Ok(TraceOutcome {
            succeeded: false,
            error: Some("lost the edge".into()),
            ..outcome(1.0, 0.95).unwrap()
        });
        let r = row("s", "n", &failed);
        assert!(!r.pass && r.ours.contains("lost the edge"));
        assert!(!row("s", "n", &Err(anyhow::anyhow!("no binary"))).pass);
    }
}
