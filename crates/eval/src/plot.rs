//! The evaluation's pictures (PNG).

use plotters::prelude::*;
use std::path::Path;
use std::sync::{Arc, OnceLock};

/// The font every edgetrace plot draws its text with (Debian's fonts-dejavu-core).
pub const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Why [`FONT`] could not be registered; cached, so every later call gets the same error.
#[derive(Debug, Clone)]
pub enum FontError {
    /// The font file could not be read.
    Read(Arc<std::io::Error>),
    /// The file is not a font plotters can use.
    Unusable,
}

impl std::fmt::Display for FontError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Read(_) => write!(f, "reading the font {FONT} (apt package fonts-dejavu-core)"),
            Self::Unusable => write!(f, "{FONT} is not a usable font"),
        }
    }
}

impl std::error::Error for FontError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Read(e) => Some(&**e),
            Self::Unusable => None,
        }
    }
}

/// The error at one grid position of a heat map; `None` when the target is not (wholly) in view.
#[derive(Debug, Clone, PartialEq)]
pub struct GridCell {
    pub lateral_mm: i32,
    pub vertical_mm: i32,
    pub error_mm: Option<f64>,
}

/// Registers [`FONT`] as plotters' "sans-serif", once per process.
pub fn ensure_font() -> Result<(), FontError> {
    static REGISTERED: OnceLock<Result<(), FontError>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let bytes = std::fs::read(FONT).map_err(|e| FontError::Read(Arc::new(e)))?;
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                .map_err(|_| FontError::Unusable)
        })
        .clone()
}

/// A grid of errors as coloured cells with their values; cells out of view are grey.
pub fn heatmap(cells: &[GridCell], title: &str, png: &Path) -> anyhow::Result<()> {
    ensure_font()?;
    let mut laterals: Vec<i32> = cells.iter().map(|c| c.lateral_mm).collect();
    let mut verticals: Vec<i32> = cells.iter().map(|c| c.vertical_mm).collect();
    for v in [&mut laterals, &mut verticals] {
        v.sort_unstable();
        v.dedup();
    }
    let max = cells
        .iter()
        .filter_map(|c| c.error_mm)
        .fold(0.0f64, f64::max)
        .max(1e-9);
    let root = BitMapBackend::new(png, (900, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{title}, max {max:.2} mm"), ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0..laterals.len() as i32, 0..verticals.len() as i32)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(laterals.len())
        .y_labels(verticals.len())
        .x_label_formatter(&|i| {
            laterals
                .get(*i as usize)
                .map_or(String::new(), |v| v.to_string())
        })
        .y_label_formatter(&|i| {
            verticals
                .get(*i as usize)
                .map_or(String::new(), |v| v.to_string())
        })
        .x_desc("lateral offset (mm)")
        .y_desc("vertical offset (mm)")
        .draw()?;
    for cell in cells {
        let x = laterals.binary_search(&cell.lateral_mm).unwrap_or(0) as i32;
        let y = verticals.binary_search(&cell.vertical_mm).unwrap_or(0) as i32;
        let colour = match cell.error_mm {
            Some(e) => HSLColor(0.66 * (1.0 - e / max), 0.8, 0.55).to_rgba(),
            None => RGBColor(200, 200, 200).to_rgba(),
        };
        chart.draw_series(std::iter::once(Rectangle::new(
            [(x, y), (x + 1, y + 1)],
            colour.filled(),
        )))?;
        let label = cell.error_mm.map_or("-".to_string(), |e| format!("{e:.2}"));
        chart.draw_series(std::iter::once(Text::new(
            label,
            (x, y + 1),
            ("sans-serif", 13),
        )))?;
    }
    root.present()?;
    Ok(())
}

/// RMS error (mm) per noise experiment as bars; `None`, a failed detection, is marked.
pub fn noise_bars(rms_mm: &[(usize, Option<f64>)], png: &Path) -> anyhow::Result<()> {
    ensure_font()?;
    let top = rms_mm
        .iter()
        .filter_map(|(_, rms)| *rms)
        .fold(1.0f64, f64::max)
        * 1.2;
    let root = BitMapBackend::new(png, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "RMS error of the detected edge per noise experiment (Table 2)",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0..17, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc("experiment")
        .y_desc("RMS (mm)")
        .draw()?;
    for &(experiment, rms) in rms_mm {
        let x = experiment as i32;
        match rms {
            Some(rms) => {
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x, 0.0), (x + 1, rms)],
                    BLUE.mix(0.7).filled(),
                )))?;
            }
            None => {
                chart.draw_series(std::iter::once(Text::new(
                    "no edge",
                    (x, top * 0.05),
                    ("sans-serif", 14).into_font().color(&RED),
                )))?;
            }
        }
    }
    root.present()?;
    Ok(())
}
