//! Splitting a fleet job's edge among its cells by reach. The edge is given as the straight line
//! from its approximate start to its approximate end (world frame); a position on it is `s`, the
//! distance from the start along that line. A fixed cell reaches the stretch of the line within
//! its edge reach of its shoulder; a mobile base, which drives on along the workpiece when the
//! edge leaves reach, reaches its travel further on. The cells are ordered along the line, each
//! neighbouring pair is cut in the middle of the stretch both reach, and each part runs on past
//! the cut by the overlap margin (within what its cell reaches) so the stitched edge has no seam
//! gap. Whatever no cell reaches is a planned gap.

use nalgebra::{Point3, Vector3};
use thiserror::Error;

/// What the split needs to know of a cell.
#[derive(Debug, Clone, PartialEq)]
pub struct CellReach {
    pub cell: String,
    /// Where its reach is measured from, world frame.
    pub shoulder: Point3<f64>,
    /// How far from the shoulder it can trace an edge point, metres.
    pub edge_reach_m: f64,
    /// How far a mobile base may drive on along the edge; 0 for a fixed base, metres.
    pub travel_m: f64,
}

/// One cell's share of the edge: from `from_m` to `to_m` along the line, and those points.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    pub cell: String,
    pub from_m: f64,
    pub to_m: f64,
    pub start: Point3<f64>,
    pub end: Point3<f64>,
}

/// A stretch of the line no chosen cell reaches, metres along it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Span {
    pub from_m: f64,
    pub to_m: f64,
}

/// The parts, ordered along the line, and what none of them covers.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    pub length_m: f64,
    pub parts: Vec<Part>,
    pub gaps: Vec<Span>,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum SplitError {
    #[error("the region's start and end are {0:.4} m apart; they must be distinct points")]
    DegenerateRegion(f64),
    #[error("the region has a coordinate that is not a finite number")]
    NotFinite,
    #[error("the overlap margin must be finite and not negative, not {0}")]
    BadMargin(f64),
    #[error("no cells to split the edge among")]
    NoCells,
    #[error("cell {cell} has a non-finite or negative reach or travel")]
    BadReach { cell: String },
    #[error("no cell reaches any part of the region (cells: {0})")]
    NothingReached(String),
}

/// The stretch of the line `start + s u` (`s` in 0..=`length`) a cell reaches, if any.
fn reached(
    cell: &CellReach,
    start: &Point3<f64>,
    u: &Vector3<f64>,
    length: f64,
) -> Option<(f64, f64)> {
    let to_shoulder = cell.shoulder - start;
    let along = to_shoulder.dot(u);
    let off2 = (to_shoulder - u * along).norm_squared();
    let r2 = cell.edge_reach_m * cell.edge_reach_m;
    if off2 > r2 {
        return None;
    }
    let half = (r2 - off2).sqrt();
    let lo = (along - half).max(0.0);
    let hi = (along + half + cell.travel_m).min(length);
    (hi > lo).then_some((lo, hi))
}

/// Splits the edge from `start` to `end` among `cells` with parts overlapping by `margin_m` at
/// each cut. Cells reaching none of it are left out (see [`unreached`]); a cell whose whole reach
/// lies inside its neighbours' is left out too, as it would add a seam and no coverage.
pub fn split(
    start: &Point3<f64>,
    end: &Point3<f64>,
    cells: &[CellReach],
    margin_m: f64,
) -> Result<Split, SplitError> {
    if !(start.coords.iter().chain(end.coords.iter())).all(|c| c.is_finite()) {
        return Err(SplitError::NotFinite);
    }
    if !(margin_m.is_finite() && margin_m >= 0.0) {
        return Err(SplitError::BadMargin(margin_m));
    }
    if cells.is_empty() {
        return Err(SplitError::NoCells);
    }
    if let Some(bad) = cells.iter().find(|c| {
        !(c.edge_reach_m.is_finite()
            && c.edge_reach_m >= 0.0
            && c.travel_m.is_finite()
            && c.travel_m >= 0.0
            && c.shoulder.coords.iter().all(|x| x.is_finite()))
    }) {
        return Err(SplitError::BadReach {
            cell: bad.cell.clone(),
        });
    }
    let length = (end - start).norm();
    if !length.is_finite() {
        return Err(SplitError::NotFinite);
    }
    if length < 1e-3 {
        return Err(SplitError::DegenerateRegion(length));
    }
    let u = (end - start) / length;
    let mut spans: Vec<(String, f64, f64)> = cells
        .iter()
        .filter_map(|c| reached(c, start, &u, length).map(|(lo, hi)| (c.cell.clone(), lo, hi)))
        .collect();
    if spans.is_empty() {
        let names: Vec<&str> = cells.iter().map(|c| c.cell.as_str()).collect();
        return Err(SplitError::NothingReached(names.join(", ")));
    }
    spans.sort_by(|a, b| a.1.total_cmp(&b.1).then(b.2.total_cmp(&a.2)));
    // Leave out cells whose reach a cell before them already spans entirely.
    let mut kept: Vec<(String, f64, f64)> = Vec::new();
    for span in spans {
        if kept.last().is_some_and(|last| span.2 <= last.2) {
            continue;
        }
        kept.push(span);
    }
    // Leave out a cell whose neighbours overlap each other: it adds nothing.
    let mut i = 1;
    while i + 1 < kept.len() {
        if kept[i + 1].1 <= kept[i - 1].2 {
            kept.remove(i);
        } else {
            i += 1;
        }
    }
    // Cut each neighbouring pair in the middle of what both reach.
    let point = |s: f64| start + u * s;
    let mut gaps = Vec::new();
    if kept[0].1 > 0.0 {
        gaps.push(Span {
            from_m: 0.0,
            to_m: kept[0].1,
        });
    }
    let mut cuts = Vec::new();
    for pair in kept.windows(2) {
        let (a_hi, b_lo) = (pair[0].2, pair[1].1);
        if b_lo <= a_hi {
            cuts.push(((a_hi + b_lo) / 2.0, true));
        } else {
            gaps.push(Span {
                from_m: a_hi,
                to_m: b_lo,
            });
            cuts.push((f64::NAN, false));
        }
    }
    let last_hi = kept[kept.len() - 1].2;
    if last_hi < length {
        gaps.push(Span {
            from_m: last_hi,
            to_m: length,
        });
    }
    let parts = kept
        .iter()
        .enumerate()
        .map(|(i, (cell, lo, hi))| {
            let from = match i.checked_sub(1).map(|j| cuts[j]) {
                Some((cut, true)) => (cut - margin_m).max(*lo),
                _ => *lo,
            };
            let to = match cuts.get(i) {
                Some((cut, true)) => (cut + margin_m).min(*hi),
                _ => *hi,
            };
            Part {
                cell: cell.clone(),
                from_m: from,
                to_m: to,
                start: point(from),
                end: point(to),
            }
        })
        .collect();
    Ok(Split {
        length_m: length,
        parts,
        gaps,
    })
}

/// The cells of `cells` that reach no part of the line from `start` to `end`.
pub fn unreached(start: &Point3<f64>, end: &Point3<f64>, cells: &[CellReach]) -> Vec<String> {
    let length = (end - start).norm();
    if length < 1e-3 {
        return Vec::new();
    }
    let u = (end - start) / length;
    cells
        .iter()
        .filter(|c| reached(c, start, &u, length).is_none())
        .map(|c| c.cell.clone())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixed(cell: &str, x: f64, y: f64, reach: f64) -> CellReach {
        CellReach {
            cell: cell.into(),
            shoulder: Point3::new(x, y, 0.0),
            edge_reach_m: reach,
            travel_m: 0.0,
        }
    }

    const START: Point3<f64> = Point3::new(0.0, 0.0, 0.0);
    const END: Point3<f64> = Point3::new(3.0, 0.0, 0.0);

    #[test]
    fn three_fixed_cells_share_a_line_with_overlaps_at_the_cuts() {
        // Shoulders 0.3 m off the line: each reaches sqrt(0.7² - 0.3²) = 0.632 m either side.
        let cells = [
            fixed("c", 2.5, 0.3, 0.7),
            fixed("a", 0.5, 0.3, 0.7),
            fixed("b", 1.5, 0.3, 0.7),
        ];
        let split = split(&START, &END, &cells, 0.02).unwrap();
        let names: Vec<&str> = split.parts.iter().map(|p| p.cell.as_str()).collect();
        assert_eq!(names, ["a", "b", "c"]);
        // a's reach ends at 1.132, b's begins at 0.868: the cut is at 1.0.
        let p = &split.parts;
        assert!(p[0].from_m.abs() < 1e-12);
        assert!((p[0].to_m - 1.02).abs() < 1e-12, "{}", p[0].to_m);
        assert!((p[1].from_m - 0.98).abs() < 1e-12);
        assert!((p[1].to_m - 2.02).abs() < 1e-12);
        assert!((p[2].from_m - 1.98).abs() < 1e-12);
        assert!((p[2].to_m - 3.0).abs() < 1e-12);
        assert!((p[1].start - Point3::new(0.98, 0.0, 0.0)).norm() < 1e-12);
        assert!(split.gaps.is_empty(), "{:?}", split.gaps);
        // Every part lies within its cell's reach.
        for part in p {
            let cell = cells.iter().find(|c| c.cell == part.cell).unwrap();
            for q in [part.start, part.end] {
                assert!((q - cell.shoulder).norm() <= cell.edge_reach_m + 1e-9);
            }
        }
    }

    #[test]
    fn the_margin_never_takes_a_part_past_its_cells_reach() {
        // Overlap only 0.01 m wide: a 0.05 m margin is clipped to it.
        let cells = [fixed("a", 0.0, 0.0, 1.005), fixed("b", 2.0, 0.0, 1.005)];
        let split = split(&START, &Point3::new(2.0, 0.0, 0.0), &cells, 0.05).unwrap();
        assert!((split.parts[0].to_m - 1.005).abs() < 1e-12);
        assert!((split.parts[1].from_m - 0.995).abs() < 1e-12);
    }

    #[test]
    fn a_mobile_base_covers_more_than_the_same_arm_fixed() {
        let mut mobile = fixed("m", 0.3, 0.3, 0.6);
        mobile.travel_m = 1.5;
        let fixed_only = split(&START, &END, &[fixed("m", 0.3, 0.3, 0.6)], 0.0).unwrap();
        let with_base = split(&START, &END, &[mobile], 0.0).unwrap();
        assert!((fixed_only.parts[0].to_m - (0.3 + 0.27f64.sqrt())).abs() < 1e-12);
        assert!((with_base.parts[0].to_m - (0.3 + 0.27f64.sqrt() + 1.5)).abs() < 1e-12);
        // What the base does not reach either is a planned gap to the end.
        let gap = with_base.gaps[0];
        assert!((gap.from_m - with_base.parts[0].to_m).abs() < 1e-12);
        assert!((gap.to_m - 3.0).abs() < 1e-12);
    }

    #[test]
    fn what_no_cell_reaches_is_a_gap_and_redundant_cells_are_left_out() {
        let cells = [
            fixed("a", 0.5, 0.0, 0.5),
            fixed("inside-a", 0.5, 0.0, 0.3),
            fixed("b", 2.5, 0.0, 0.5),
        ];
        let split = split(&START, &END, &cells, 0.02).unwrap();
        let names: Vec<&str> = split.parts.iter().map(|p| p.cell.as_str()).collect();
        assert_eq!(names, ["a", "b"]);
        assert_eq!(
            split.gaps,
            [Span {
                from_m: 1.0,
                to_m: 2.0
            }]
        );
        // No margin across a gap: each part ends where its cell's reach does.
        assert!((split.parts[0].to_m - 1.0).abs() < 1e-12);
        assert!((split.parts[1].from_m - 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_cell_its_neighbours_make_redundant_is_left_out() {
        let cells = [
            fixed("a", 0.5, 0.0, 1.0),
            fixed("mid", 1.5, 0.0, 0.3),
            fixed("b", 2.2, 0.0, 1.0),
        ];
        let split = split(&START, &END, &cells, 0.0).unwrap();
        let names: Vec<&str> = split.parts.iter().map(|p| p.cell.as_str()).collect();
        assert_eq!(names, ["a", "b"]);
    }

    #[test]
    fn bad_input_is_refused_with_the_reason() {
        let a = [fixed("a", 0.0, 0.0, 1.0)];
        assert!(matches!(
            split(&START, &START, &a, 0.0),
            Err(SplitError::DegenerateRegion(_))
        ));
        assert_eq!(
            split(&START, &Point3::new(f64::NAN, 0.0, 0.0), &a, 0.0),
            Err(SplitError::NotFinite)
        );
        // Finite corners too far apart to measure.
        assert_eq!(
            split(
                &Point3::new(-1e308, 0.0, 0.0),
                &Point3::new(1e308, 0.0, 0.0),
                &a,
                0.0
            ),
            Err(SplitError::NotFinite)
        );
        assert_eq!(
            split(&START, &END, &a, -1.0),
            Err(SplitError::BadMargin(-1.0))
        );
        assert_eq!(split(&START, &END, &[], 0.0), Err(SplitError::NoCells));
        let far = [fixed("far", 1.0, 5.0, 1.0)];
        assert_eq!(
            split(&START, &END, &far, 0.0),
            Err(SplitError::NothingReached("far".into()))
        );
        assert_eq!(unreached(&START, &END, &far), ["far"]);
        let mut bad = fixed("bad", 0.0, 0.0, 1.0);
        bad.travel_m = f64::INFINITY;
        assert!(matches!(
            split(&START, &END, &[bad], 0.0),
            Err(SplitError::BadReach { .. })
        ));
    }
}
