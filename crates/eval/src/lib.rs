//! The paper's experiments (Clift et al. 2022, sections 3 and 4) as reproducible simulated
//! scenarios. Each experiment measures edgetrace against the scene's ground truth and gives one
//! or more [`Row`]s: the experiment, the paper's figure, ours, our target, and whether we met it.
//! `edgetrace eval` runs them, shows progress, prints the table and writes plots.

pub mod acute_robustness;
pub mod deprojection;
pub mod fusion;
pub mod librealsense;
pub mod noise;
pub mod obtuse;
pub mod physical;
pub mod plot;
pub mod report;
pub mod rig;

pub use report::{Row, markdown};

use std::path::PathBuf;

/// What to run and where plots go.
pub struct EvalOptions<'a> {
    /// A subset small enough for CI.
    pub quick: bool,
    /// Folder for the PNG plots.
    pub out: PathBuf,
    /// Runs a whole simulated cell on a scene, for the end-to-end rows; none skips them.
    pub tracer: Option<physical::Tracer<'a>>,
    /// librealsense's own deprojection, for the row that compares ours with it; none fails it.
    pub librealsense: Option<librealsense::Reference<'a>>,
}

/// Runs every experiment, reporting each step to `progress`.
pub fn run_all(options: &EvalOptions, progress: &dyn Fn(&str)) -> anyhow::Result<Vec<Row>> {
    std::fs::create_dir_all(&options.out)?;
    let mut rows = Vec::new();
    rows.extend(acute_robustness::run(options, progress)?);
    rows.extend(deprojection::run(options, progress)?);
    rows.extend(librealsense::run(options, progress)?);
    rows.extend(noise::run(options, progress)?);
    rows.extend(obtuse::run(options, progress)?);
    rows.extend(physical::run(options, progress)?);
    Ok(rows)
}
