//! The demo's picture: the traced edge against the ground truth (height along the edge), and
//! each traced point's error, as a PNG.

use anyhow::bail;
use edgetrace_accuracy::distance_to_polyline;
use nalgebra::{Point3, Vector3};
use plotters::prelude::*;
use serde_json::Value;
use std::path::Path;

fn points(value: &Value) -> Vec<Point3<f64>> {
    value
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|p| Some(Point3::new(p[0].as_f64()?, p[1].as_f64()?, p[2].as_f64()?)))
                .collect()
        })
        .unwrap_or_default()
}

/// Draws the job's traced points against its ground truth into `png`.
pub fn draw_trace(job: &Value, png: &Path) -> anyhow::Result<()> {
    let result = &job["result"];
    let truth = points(&result["ground_truth_world"]);
    let traced = points(&result["traced_points_world"]);
    if truth.len() < 2 {
        bail!("the job has no ground truth to draw against");
    }
    edgetrace_eval::plot::ensure_font()?;
    // Horizontal axis: distance along the edge's chord; vertical: height.
    let origin = truth[0];
    let chord = truth[truth.len() - 1] - origin;
    let along = Vector3::new(chord.x, chord.y, 0.0).normalize();
    let u = |p: &Point3<f64>| (p - origin).dot(&along) * 1e3;
    let z = |p: &Point3<f64>| p.z * 1e3;
    let all = truth.iter().chain(&traced);
    let (umin, umax) = all
        .clone()
        .map(u)
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let (zmin, zmax) = all
        .map(z)
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let errors: Vec<(f64, f64)> = traced
        .iter()
        .map(|p| (u(p), distance_to_polyline(p, &truth) * 1e3))
        .collect();
    let emax = errors.iter().map(|e| e.1).fold(1.0, f64::max) * 1.1;

    let root = BitMapBackend::new(png, (1200, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(520);
    let title = format!(
        "{} — {} — RMS {} mm, max {} mm, coverage {}",
        result["scene"].as_str().unwrap_or("trace"),
        job["state"].as_str().unwrap_or("?"),
        fmt(&result["accuracy"]["rms_mm"], 2),
        fmt(&result["accuracy"]["max_mm"], 2),
        fmt(&result["accuracy"]["coverage"], 3),
    );
    let pad = 10.0;
    let mut chart = ChartBuilder::on(&top)
        .caption(title, ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(umin - pad..umax + pad, zmin - pad..zmax + pad)?;
    chart
        .configure_mesh()
        .x_desc("along the edge (mm)")
        .y_desc("height (mm)")
        .draw()?;
    chart
        .draw_series(
            traced
                .iter()
                .map(|p| Circle::new((u(p), z(p)), 2, RED.filled())),
        )?
        .label("traced (tool point less stand-off)")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, RED.filled()));
    chart
        .draw_series(LineSeries::new(
            truth.iter().map(|p| (u(p), z(p))),
            BLACK.stroke_width(1),
        ))?
        .label("ground truth")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(1)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;

    let mut chart = ChartBuilder::on(&bottom)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(umin - pad..umax + pad, 0.0..emax)?;
    chart
        .configure_mesh()
        .x_desc("along the edge (mm)")
        .y_desc("error (mm)")
        .draw()?;
    chart.draw_series(LineSeries::new(errors, BLUE.stroke_width(1)))?;
    root.present()?;
    Ok(())
}

fn fmt(v: &Value, digits: usize) -> String {
    v.as_f64().map_or("-".into(), |x| format!("{x:.digits$}"))
}
