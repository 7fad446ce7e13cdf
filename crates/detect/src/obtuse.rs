//! Obtuse-edge detection (Clift et al. 2022, sections 2.3.2 and 3.3): where a flat face of the
//! workpiece starts to curve away, as in a cylinder tangent to the face.
//!
//! 1. The dominant flat face is fitted to the organised point cloud: RANSAC on a grid subsample
//!    with every sample drawn near the image centre (where the paper takes its reference
//!    depth), then least squares on the inliers. The face may have any orientation.
//! 2. Each sampled column is walked upward from the bottom (as the paper scans): the walk first
//!    has to be on the face for a while, then it leaves the face where the mean residual of a
//!    few rows exceeds a threshold. That coarse point is only the bracket for step 3.
//! 3. The start is located to sub-sample precision by fitting the hinged quadratic of
//!    [`crate::hinge`] to every row around it, flat rows below and curved rows above.
//! 4. The face is refitted on the flat rows below the starts only, and steps 2–3 rerun.
//! 5. Across columns the start line is continuous: outlying columns are dropped against a
//!    running median and the rest smoothed by a local linear fit. The smoothed starts are
//!    intersected with the fitted face to give camera-frame points.

use edgetrace_optics::Intrinsics;
use nalgebra::{Point3, Vector3};
use serde::Deserialize;

use crate::hinge::fit_hinge;
use crate::plane::{Plane, SplitMix64, fit_least_squares, ransac};
use crate::{DetectError, ImageView};

/// Parameters of [`detect_obtuse`]. Missing fields deserialize to the defaults.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default)]
pub struct ObtuseConfig {
    /// Every this many pixel columns one is walked (the first at half the step).
    pub column_step_px: u32,
    /// Grid step (px) of the point subsample RANSAC works on.
    pub ransac_grid_px: u32,
    /// RANSAC hypotheses.
    pub ransac_iterations: u32,
    /// RANSAC seed: the same frame and seed give the same edge.
    pub seed: u64,
    /// A point within this distance (m) of the face plane is on the face (RANSAC inliers, the
    /// walk's face rows). About 3 sigma of the depth noise at the working distance.
    pub plane_inlier_m: f64,
    /// The walk leaves the face where the mean residual of `leave_window_px` rows exceeds this
    /// (m): a coarse bracket only, the start itself comes from the hinge fit.
    pub leave_threshold_m: f64,
    /// Rows averaged by the leave test and the curve-cap test.
    pub leave_window_px: u32,
    /// Consecutive face rows needed before the walk may leave the face.
    pub min_face_px: u32,
    /// Length (m, along the face) of flat face below the leave point included in the fit.
    pub fit_below_m: f64,
    /// The fit's curved part ends where the mean residual of `leave_window_px` rows exceeds
    /// this (m); the quadratic model holds while the curve is still close to the face.
    pub fit_cap_m: f64,
    /// Rows beyond the fitted start needed to accept a column.
    pub min_curve_px: u32,
    /// Half-width, in sampled columns, of the across-column median and local linear fit.
    pub smooth_columns: u32,
    /// Fewer accepted columns than this is no edge.
    pub min_columns: usize,
}

impl Default for ObtuseConfig {
    fn default() -> Self {
        Self {
            column_step_px: 2,
            ransac_grid_px: 8,
            ransac_iterations: 200,
            seed: 0x0b7e_5eed,
            plane_inlier_m: 0.012,
            leave_threshold_m: 0.008,
            leave_window_px: 6,
            min_face_px: 15,
            fit_below_m: 0.08,
            fit_cap_m: 0.02,
            min_curve_px: 8,
            smooth_columns: 60,
            min_columns: 10,
        }
    }
}

impl ObtuseConfig {
    /// Checks every field's range; the error names the field.
    pub fn validate(&self) -> Result<(), DetectError> {
        let bad = |msg: String| Err(DetectError::BadConfig(msg));
        let positive = |x: f64| x.is_finite() && x > 0.0;
        for (name, value) in [
            ("column_step_px", self.column_step_px),
            ("ransac_grid_px", self.ransac_grid_px),
            ("ransac_iterations", self.ransac_iterations),
            ("leave_window_px", self.leave_window_px),
            ("min_face_px", self.min_face_px),
            ("min_curve_px", self.min_curve_px),
        ] {
            if value == 0 {
                return bad(format!("{name} must be at least 1"));
            }
        }
        for (name, value) in [
            ("plane_inlier_m", self.plane_inlier_m),
            ("leave_threshold_m", self.leave_threshold_m),
            ("fit_below_m", self.fit_below_m),
            ("fit_cap_m", self.fit_cap_m),
        ] {
            if !positive(value) {
                return bad(format!("{name} {value} must be positive and finite"));
            }
        }
        if self.fit_cap_m <= self.leave_threshold_m {
            return bad(format!(
                "fit_cap_m {} must exceed leave_threshold_m {}",
                self.fit_cap_m, self.leave_threshold_m
            ));
        }
        if self.min_columns == 0 {
            return bad("min_columns must be at least 1".to_string());
        }
        Ok(())
    }
}

/// One detected obtuse edge: the line where the flat face starts to curve.
#[derive(Debug, Clone, PartialEq)]
pub struct ObtuseEdge {
    /// Subpixel (u, v) of the curve start, one per accepted sampled column, left to right.
    pub pixels: Vec<[f64; 2]>,
    /// The same starts on the fitted face, camera optical frame, metres; same length.
    pub points_camera: Vec<Point3<f64>>,
    /// Unit normal of the fitted flat face `normal · p = plane_offset_m` (camera frame),
    /// pointing away from the camera.
    pub plane_normal: Vector3<f64>,
    /// Offset of the fitted flat face (m): its distance from the camera centre.
    pub plane_offset_m: f64,
    /// The first accepted column is the image's first sampled column: the edge continues
    /// beyond the view.
    pub starts_at_border: bool,
    /// The last accepted column is the image's last sampled column.
    pub ends_at_border: bool,
}

/// One frame's depth with the camera ray of every pixel used.
struct Cloud<'a> {
    width: usize,
    height: usize,
    depth: &'a [u16],
    scale: f64,
    intrinsics: &'a Intrinsics,
}

impl Cloud<'_> {
    /// Ray through pixel (u, v), scaled to z = 1.
    fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        self.intrinsics.deproject([u, v], 1.0).coords
    }

    fn depth_m(&self, u: usize, v: usize) -> Option<f64> {
        let d = self.depth[v * self.width + u];
        (d != 0).then(|| f64::from(d) * self.scale)
    }
}

/// A column's curve start before smoothing.
struct ColumnStart {
    u: f64,
    v: f64,
    /// Fitted curvature coefficient of the hinge.
    a: f64,
    /// Face points of the column below the start (for the refit).
    face: Vec<Point3<f64>>,
}

/// Finds the obtuse edge in `image`: the line where the dominant flat face starts to curve.
///
/// Errors: [`DetectError::BadFrame`] / [`DetectError::BadConfig`] for unusable input,
/// [`DetectError::NoEdge`] when no flat face is found near the image centre or fewer than
/// `cfg.min_columns` columns leave it along a curve.
pub fn detect_obtuse(
    image: &ImageView,
    intrinsics: &Intrinsics,
    cfg: &ObtuseConfig,
) -> Result<ObtuseEdge, DetectError> {
    cfg.validate()?;
    image.validate_with(intrinsics)?;
    let cloud = Cloud {
        width: image.width as usize,
        height: image.height as usize,
        depth: image.depth,
        scale: image.depth_scale_m,
        intrinsics,
    };
    let mut plane = fit_face(&cloud, cfg).ok_or(DetectError::NoEdge)?;
    let columns: Vec<usize> = (cfg.column_step_px as usize / 2..cloud.width)
        .step_by(cfg.column_step_px as usize)
        .collect();
    let scan = |plane: &Plane, fixed_a: Option<f64>| -> Vec<ColumnStart> {
        columns
            .iter()
            .filter_map(|&u| scan_column(&cloud, plane, u, cfg, fixed_a))
            .collect()
    };
    let mut starts = scan(&plane, None);
    if let Some(refit) = fit_least_squares(starts.iter().flat_map(|s| s.face.iter())) {
        plane = refit;
        starts = scan(&plane, None);
    }
    // The curvature varies slowly along the edge: fixing it to the neighbours' median leaves
    // t0 (and the face offset) as the only free parameters of each column's fit.
    let reach = f64::from(cfg.smooth_columns * cfg.column_step_px) + 0.5;
    let curvature = |u: f64| {
        let near: Vec<f64> = starts
            .iter()
            .filter(|s| (s.u - u).abs() <= reach)
            .map(|s| s.a)
            .collect();
        (!near.is_empty()).then(|| median(near))
    };
    let starts: Vec<ColumnStart> = columns
        .iter()
        .filter_map(|&u| scan_column(&cloud, &plane, u, cfg, Some(curvature(u as f64)?)))
        .collect();
    let smoothed = smooth_starts(&starts, cfg);
    if smoothed.len() < cfg.min_columns {
        return Err(DetectError::NoEdge);
    }
    let mut pixels = Vec::with_capacity(smoothed.len());
    let mut points_camera = Vec::with_capacity(smoothed.len());
    for [u, v] in smoothed {
        if let Some(p) = plane.intersect_ray(&cloud.ray(u, v)) {
            pixels.push([u, v]);
            points_camera.push(p);
        }
    }
    if pixels.len() < cfg.min_columns {
        return Err(DetectError::NoEdge);
    }
    let step = f64::from(cfg.column_step_px);
    Ok(ObtuseEdge {
        starts_at_border: pixels[0][0] < step,
        ends_at_border: pixels[pixels.len() - 1][0] + step >= cloud.width as f64,
        pixels,
        points_camera,
        plane_normal: plane.normal,
        plane_offset_m: plane.offset,
    })
}

/// RANSAC on a grid subsample, hypotheses drawn from its central half (in each direction).
fn fit_face(cloud: &Cloud, cfg: &ObtuseConfig) -> Option<Plane> {
    let grid = cfg.ransac_grid_px as usize;
    let (w, h) = (cloud.width, cloud.height);
    let mut points = Vec::new();
    let mut seeds = Vec::new();
    for v in (grid / 2..h).step_by(grid) {
        for u in (grid / 2..w).step_by(grid) {
            if let Some(z) = cloud.depth_m(u, v) {
                if (w / 4..w - w / 4).contains(&u) && (h / 4..h - h / 4).contains(&v) {
                    seeds.push(points.len());
                }
                points.push(Point3::from(cloud.ray(u as f64, v as f64) * z));
            }
        }
    }
    let mut rng = SplitMix64::new(cfg.seed);
    ransac(
        &points,
        &seeds,
        cfg.plane_inlier_m,
        cfg.ransac_iterations,
        &mut rng,
    )
}

/// Mean of the first `n` values, `None` if there are fewer.
fn mean_of(values: &[f64], n: usize) -> Option<f64> {
    (values.len() >= n).then(|| values[..n].iter().sum::<f64>() / n as f64)
}

/// Walks column `u` upward from the bottom row and fits the hinge at the place where it
/// leaves the face; `None` when it never does along a curve.
fn scan_column(
    cloud: &Cloud,
    plane: &Plane,
    u: usize,
    cfg: &ObtuseConfig,
    fixed_a: Option<f64>,
) -> Option<ColumnStart> {
    let h = cloud.height;
    // Rows bottom-up: t (distance along the face of the ray-face intersections), v, residual
    // and point of the rows with depth. Stops where the rays no longer meet the face.
    let mut t = Vec::with_capacity(h);
    let mut vs = Vec::with_capacity(h);
    let mut res = Vec::with_capacity(h);
    let mut pts = Vec::with_capacity(h);
    let mut shift = Vec::with_capacity(h);
    let mut along = 0.0;
    let mut last: Option<Point3<f64>> = None;
    let mut up = Vector3::zeros();
    for v in (0..h).rev() {
        let ray = cloud.ray(u as f64, v as f64);
        let Some(q) = plane.intersect_ray(&ray) else {
            break;
        };
        if let Some(prev) = last {
            let step = q - prev;
            along += step.norm();
            up = step.normalize();
        }
        last = Some(q);
        if let Some(z) = cloud.depth_m(u, v) {
            let p = Point3::from(ray * z);
            t.push(along);
            // Foot shift along the face per metre of residual along this ray.
            shift.push(ray.dot(&up) / plane.normal.dot(&ray));
            vs.push(v as f64);
            res.push(plane.residual(&p));
            pts.push(p);
        }
    }
    // Abscissa of each point's foot on the face rather than of its ray's face intersection: a
    // receding point seen along an oblique ray lies above its ray's intersection, which would
    // bend the quadratic. The shift uses the residual averaged over a few rows so that depth
    // noise does not leak into the abscissa.
    let half = cfg.leave_window_px as usize / 2;
    let t: Vec<f64> = (0..t.len())
        .map(|j| {
            let (a, b) = (j.saturating_sub(half), (j + half + 1).min(res.len()));
            let local = res[a..b].iter().sum::<f64>() / (b - a) as f64;
            t[j] + shift[j] * local
        })
        .collect();
    let win = cfg.leave_window_px as usize;
    // On the face for min_face_px rows, then leave it.
    let (mut run, mut face_start) = (0usize, 0usize);
    let mut leave = None;
    for j in 0..res.len() {
        if run < cfg.min_face_px as usize {
            if res[j].abs() < cfg.plane_inlier_m {
                if run == 0 {
                    face_start = j;
                }
                run += 1;
            } else {
                run = 0;
            }
        } else if mean_of(&res[j..], win)?.abs() > cfg.leave_threshold_m {
            leave = Some(j);
            break;
        }
    }
    let leave = leave?;
    let lo = (face_start..leave)
        .find(|&j| t[j] >= t[leave] - cfg.fit_below_m)
        .unwrap_or(leave);
    let hi = (leave..res.len())
        .find(|&j| mean_of(&res[j..], win).is_none_or(|m| m.abs() > cfg.fit_cap_m))
        .unwrap_or(res.len());
    let keep: Vec<usize> = (lo..hi)
        .filter(|&j| res[j].abs() <= 2.0 * cfg.fit_cap_m)
        .collect();
    let ft: Vec<f64> = keep.iter().map(|&j| t[j]).collect();
    let fr: Vec<f64> = keep.iter().map(|&j| res[j]).collect();
    let min_curve = cfg.min_curve_px as usize;
    let hinge = fit_hinge(&ft, &fr, min_curve, min_curve, fixed_a)?;
    let leave_sign = mean_of(&res[leave..], win)?.signum();
    // The curve must be real: reach the leave threshold within the fit, on the leave's side.
    let rise = hinge.a * (ft[ft.len() - 1] - hinge.t0).max(0.0).powi(2);
    if hinge.beyond < min_curve
        || hinge.a.signum() != leave_sign
        || hinge.t0 > t[leave]
        || rise.abs() < cfg.leave_threshold_m
    {
        return None;
    }
    // Sub-row v of t0, between the two rows with depth around it.
    let k = t.partition_point(|&x| x <= hinge.t0).clamp(1, t.len() - 1);
    let f = ((hinge.t0 - t[k - 1]) / (t[k] - t[k - 1])).clamp(0.0, 1.0);
    let v = vs[k - 1] + f * (vs[k] - vs[k - 1]);
    let face = (face_start..k)
        .filter(|&j| res[j].abs() < cfg.plane_inlier_m)
        .map(|j| pts[j])
        .collect();
    Some(ColumnStart {
        u: u as f64,
        v,
        a: hinge.a,
        face,
    })
}

/// Median of a non-empty list.
fn median(mut x: Vec<f64>) -> f64 {
    x.sort_by(f64::total_cmp);
    let n = x.len();
    (x[(n - 1) / 2] + x[n / 2]) / 2.0
}

/// Drops columns far from their neighbours' running median, then replaces each remaining start
/// by a local linear fit over its neighbours (within `smooth_columns` sampled columns).
fn smooth_starts(starts: &[ColumnStart], cfg: &ObtuseConfig) -> Vec<[f64; 2]> {
    let reach = f64::from(cfg.smooth_columns * cfg.column_step_px) + 0.5;
    let neighbours = |pts: &[[f64; 2]], u: f64| -> Vec<[f64; 2]> {
        pts.iter()
            .filter(|p| (p[0] - u).abs() <= reach)
            .copied()
            .collect()
    };
    let all: Vec<[f64; 2]> = starts.iter().map(|s| [s.u, s.v]).collect();
    let inliers: Vec<[f64; 2]> = all
        .iter()
        .filter(|p| {
            let vs: Vec<f64> = neighbours(&all, p[0]).iter().map(|q| q[1]).collect();
            let m = median(vs.clone());
            let mad = median(vs.iter().map(|v| (v - m).abs()).collect());
            (p[1] - m).abs() <= (3.0 * 1.4826 * mad).max(1.0)
        })
        .copied()
        .collect();
    inliers
        .iter()
        .map(|p| {
            let near = neighbours(&inliers, p[0]);
            let n = near.len() as f64;
            let (mu, mv) = near
                .iter()
                .fold((0.0, 0.0), |(a, b), q| (a + q[0] / n, b + q[1] / n));
            let (suv, suu) = near.iter().fold((0.0, 0.0), |(a, b), q| {
                (a + (q[0] - mu) * (q[1] - mv), b + (q[0] - mu).powi(2))
            });
            let slope = if suu > 0.0 { suv / suu } else { 0.0 };
            [p[0], mv + slope * (p[0] - mu)]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_missing_fields_take_defaults() {
        ObtuseConfig::default().validate().unwrap();
        let cfg: ObtuseConfig = serde_json::from_str(r#"{"column_step_px": 2}"#).unwrap();
        assert_eq!(
            cfg,
            ObtuseConfig {
                column_step_px: 2,
                ..Default::default()
            }
        );
    }

    #[test]
    fn bad_values_are_named() {
        let cases = [
            (
                ObtuseConfig {
                    column_step_px: 0,
                    ..Default::default()
                },
                "column_step_px",
            ),
            (
                ObtuseConfig {
                    plane_inlier_m: f64::NAN,
                    ..Default::default()
                },
                "plane_inlier_m",
            ),
            (
                ObtuseConfig {
                    fit_cap_m: 0.005,
                    ..Default::default()
                },
                "fit_cap_m",
            ),
            (
                ObtuseConfig {
                    min_columns: 0,
                    ..Default::default()
                },
                "min_columns",
            ),
        ];
        for (cfg, field) in cases {
            let msg = cfg.validate().unwrap_err().to_string();
            assert!(msg.contains(field), "{msg}");
        }
    }

    #[test]
    fn smoothing_drops_an_outlier_and_keeps_a_line() {
        let cfg = ObtuseConfig::default();
        let starts: Vec<ColumnStart> = (0..40)
            .map(|k| ColumnStart {
                u: 1.0 + 2.0 * k as f64,
                v: if k == 17 {
                    200.0
                } else {
                    100.0 + 0.1 * k as f64
                },
                a: 2.0,
                face: Vec::new(),
            })
            .collect();
        let out = smooth_starts(&starts, &cfg);
        assert_eq!(out.len(), 39);
        for p in &out {
            let k = (p[0] - 1.0) / 2.0;
            assert!((p[1] - (100.0 + 0.1 * k)).abs() < 1e-9, "{p:?}");
        }
    }
}
