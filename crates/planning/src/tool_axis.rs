//! The tool axis along a stretch of edge as a smooth function of arc length, so that following
//! the surface normal does not jerk the wrist. The fused normals still carry the detector's noise
//! from one map vertex to the next, and interpolating between vertices bends the axis at every
//! vertex: at 20 mm/s a wobble of a fraction of a degree per vertex is enough to break a small
//! arm's wrist acceleration limits. So the axes wanted along the path (each along a capped
//! normal, or the fixed axis) are averaged over a window of arc length, and the turn is then
//! limited per metre of path, starting from the axis the arm already has where a stretch is
//! spliced onto a running motion. The windowed mean of axes inside the tilt cap stays inside it
//! (the cap is a convex cone). Cones the axis must be kept within at places along the path
//! (where the planner found the normal-following axis too near a joint limit, see
//! `crate::edge_trajectory`) are met by turning into them early enough, within the rate. Also: the
//! angles a traced tool axis makes, for the result. Pure geometry.

use nalgebra::{Point3, Unit, UnitQuaternion, Vector3};

/// Spacing of the profile's stations along the path, metres.
const STATION_M: f64 = 0.001;

/// A cone the tool axis is to be kept within at one place along a path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kept {
    /// Arc length from the path's start, metres.
    pub at_m: f64,
    /// The cone's axis (unit).
    pub centre: Vector3<f64>,
    /// Its half-angle, radians.
    pub radius_rad: f64,
}

/// How the tool axis may turn along the path (`[trace] normal_window_m` and
/// `max_turn_deg_per_m`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Turning {
    /// Length of path the wanted axes are averaged over, metres (0: no averaging).
    pub window_m: f64,
    /// Largest turn of the tool axis per metre of path, radians per metre.
    pub max_turn_rad_per_m: f64,
    /// Largest turn of the tool axis from the fixed one, radians (`[trace] max_tilt_deg`): the
    /// normals followed are capped to it, and a tilt the planner picks instead stays within it.
    pub max_tilt_rad: f64,
}

/// The tool axis (unit, pointing into the surface) every [`STATION_M`] of arc length from the
/// start of a path.
#[derive(Debug, Clone)]
pub struct AxisProfile {
    axes: Vec<Vector3<f64>>,
}

impl AxisProfile {
    /// The profile along `path`: `wanted` gives the axis wanted at a point; it is averaged over
    /// [`Turning::window_m`] of arc length (read beyond the path's ends along its end
    /// directions, so a stretch's ends are averaged like its middle), then followed from
    /// `start` (the axis at the path's first point when the motion so far fixes it, else the
    /// averaged axis there) turning at most [`Turning::max_turn_rad_per_m`]. `None` for an
    /// empty path.
    pub fn new(
        path: &[Point3<f64>],
        wanted: &dyn Fn(&Point3<f64>) -> Vector3<f64>,
        start: Option<Vector3<f64>>,
        turning: &Turning,
    ) -> Option<Self> {
        Self::keeping(path, wanted, start, turning, &[])
    }

    /// [`Self::new`], the axis also kept within each cone of `keep` where it is along the path:
    /// every station is held within the cone from which all the kept cones after it can be met
    /// at the turn rate, so the axis turns into a kept cone early enough and is inside it
    /// there. Where it cannot be (`start`, the axis held at a join, is too far from the kept
    /// cones ahead for the rate), it turns towards the cone at the rate instead. `None` for an
    /// empty path.
    pub fn keeping(
        path: &[Point3<f64>],
        wanted: &dyn Fn(&Point3<f64>) -> Vector3<f64>,
        start: Option<Vector3<f64>>,
        turning: &Turning,
        keep: &[Kept],
    ) -> Option<Self> {
        if path.is_empty() {
            return None;
        }
        let cumulative = crate::path::arc_lengths(path);
        let length = cumulative[cumulative.len() - 1];
        let stations = (length / STATION_M).ceil() as usize + 1;
        let half = (turning.window_m / 2.0 / STATION_M).round() as usize;
        // Wanted axes from `half` stations before the start to `half` after the end.
        let raw: Vec<Vector3<f64>> = (0..stations + 2 * half)
            .map(|k| {
                let s = (k as f64 - half as f64) * STATION_M;
                wanted(&crate::path::point_at_length(path, &cumulative, s)).normalize()
            })
            .collect();
        let smoothed = (0..stations).map(|k| {
            let sum: Vector3<f64> = raw[k..=k + 2 * half].iter().sum();
            sum.try_normalize(1e-9).unwrap_or(raw[k + half])
        });
        let step = turning.max_turn_rad_per_m * STATION_M;
        let cones = kept_cones(keep, stations, step);
        let mut axes: Vec<Vector3<f64>> = Vec::with_capacity(stations);
        for (target, cone) in smoothed.zip(&cones) {
            let next = match (axes.last(), start) {
                (Some(previous), _) => {
                    let free = turn_towards(previous, &target, step);
                    match cone {
                        None => free,
                        Some((centre, radius)) => {
                            let within = turn_towards(centre, &free, *radius);
                            if within.angle(previous) <= step * (1.0 + 1e-9) {
                                within
                            } else {
                                let nearest = turn_towards(centre, previous, *radius);
                                turn_towards(previous, &nearest, step)
                            }
                        }
                    }
                }
                (None, Some(held)) => held.normalize(),
                (None, None) => cone.as_ref().map_or(target, |(centre, radius)| {
                    turn_towards(centre, &target, *radius)
                }),
            };
            axes.push(next);
        }
        Some(Self { axes })
    }

    /// The axis at arc length `s` from the path's start (clamped to the path), interpolated
    /// between stations.
    pub fn at(&self, s: f64) -> Vector3<f64> {
        let last = self.axes.len() - 1;
        let x = (s / STATION_M).clamp(0.0, last as f64);
        let i = (x.floor() as usize).min(last.saturating_sub(1));
        let f = x - i as f64;
        let j = (i + 1).min(last);
        (self.axes[i] * (1.0 - f) + self.axes[j] * f)
            .try_normalize(1e-9)
            .unwrap_or(self.axes[i])
    }
}

/// For each of `stations` stations, the cone (centre, half-angle) the axis must be within to
/// be inside every cone of `keep` at or after it, turning at most `step` per station; `None`
/// after the last kept cone. Each is the kept cone there (if any) and the one after widened by
/// `step`, intersected; where they do not meet, the kept cone there alone (a later one is
/// then out of reach at the rate from here).
fn kept_cones(keep: &[Kept], stations: usize, step: f64) -> Vec<Option<(Vector3<f64>, f64)>> {
    let mut kept: Vec<Option<(Vector3<f64>, f64)>> = vec![None; stations];
    for k in keep {
        if let Some(centre) = k.centre.try_normalize(1e-9)
            && k.at_m.is_finite()
            && k.radius_rad >= 0.0
        {
            let i = (k.at_m / STATION_M)
                .round()
                .clamp(0.0, (stations - 1) as f64) as usize;
            let cone = (centre, k.radius_rad);
            kept[i] = Some(match kept[i] {
                Some(other) => intersect(&other, &cone).unwrap_or(cone),
                None => cone,
            });
        }
    }
    let mut cones = vec![None; stations];
    let mut after: Option<(Vector3<f64>, f64)> = None;
    for i in (0..stations).rev() {
        let widened = after.map(|(centre, radius)| (centre, radius + step));
        let cone = match (kept[i], widened) {
            (Some(here), Some(later)) => Some(intersect(&here, &later).unwrap_or(here)),
            (here, later) => here.or(later),
        };
        cones[i] = cone;
        after = cone;
    }
    cones
}

/// The largest cone inside both cones `a` and `b` (centred on the arc between their centres),
/// or `None` if they do not overlap.
fn intersect(a: &(Vector3<f64>, f64), b: &(Vector3<f64>, f64)) -> Option<(Vector3<f64>, f64)> {
    let ((ca, ra), (cb, rb)) = (a, b);
    let d = ca.angle(cb);
    // Along the arc from `ca` towards `cb`: `a` spans [-ra, ra], `b` [d - rb, d + rb].
    let (from, to) = ((-ra).max(d - rb), ra.min(d + rb));
    if from > to {
        return None;
    }
    let middle = (from + to) / 2.0;
    let centre = match ca.cross(cb).try_normalize(1e-12) {
        Some(about) => UnitQuaternion::from_axis_angle(&Unit::new_unchecked(about), middle) * ca,
        // The same centre (the arc is any): the middle is on it.
        None => *ca,
    };
    Some((centre, (to - from) / 2.0))
}

/// `from` turned towards `to` by at most `max_angle` radians, about the axis perpendicular to
/// both.
fn turn_towards(from: &Vector3<f64>, to: &Vector3<f64>, max_angle: f64) -> Vector3<f64> {
    let angle = from.angle(to);
    if angle <= max_angle {
        return *to;
    }
    match from.cross(to).try_normalize(1e-12) {
        Some(about) => {
            UnitQuaternion::from_axis_angle(&Unit::new_unchecked(about), max_angle) * from
        }
        None => *to,
    }
}

/// The angles a tool axis makes along a motion: the largest turn from the fixed axis, and the
/// mean angle from the surface normal where one is known.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AxisAngles {
    largest_turn_rad: f64,
    off_sum_rad: f64,
    off_count: u32,
}

impl AxisAngles {
    /// Records the tool axis `axis` against the fixed axis `fixed` and the surface normal
    /// `normal` (pointing out of the material) there, if one is known.
    pub fn record(
        &mut self,
        axis: &Vector3<f64>,
        fixed: &Vector3<f64>,
        normal: Option<&Vector3<f64>>,
    ) {
        self.largest_turn_rad = self.largest_turn_rad.max(axis.angle(fixed));
        if let Some(n) = normal {
            self.off_sum_rad += axis.angle(&-n);
            self.off_count += 1;
        }
    }

    /// The largest turn from the fixed axis, degrees.
    pub fn largest_turn_deg(&self) -> f64 {
        self.largest_turn_rad.to_degrees()
    }

    /// The mean angle between the tool axis and the inward normal, degrees (none if no normal
    /// was known anywhere).
    pub fn mean_off_normal_deg(&self) -> Option<f64> {
        (self.off_count > 0).then(|| (self.off_sum_rad / f64::from(self.off_count)).to_degrees())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(n: usize) -> Vec<Point3<f64>> {
        (0..=n)
            .map(|i| Point3::new(0.5, -0.005 * i as f64, 0.2))
            .collect()
    }

    /// Largest change of the axis's turn rate between stations, radians per metre.
    fn largest_rate_change(profile: &AxisProfile, length: f64) -> f64 {
        let at = |s: f64| profile.at(s);
        let mut previous_rate: Option<f64> = None;
        let mut largest: f64 = 0.0;
        let mut s = 0.0;
        while s + 2.0 * STATION_M <= length {
            let rate = at(s).angle(&at(s + STATION_M)) / STATION_M;
            if let Some(p) = previous_rate {
                largest = largest.max((rate - p).abs());
            }
            previous_rate = Some(rate);
            s += STATION_M;
        }
        largest
    }

    #[test]
    fn a_step_in_the_wanted_axis_becomes_a_turn_within_the_rate() {
        let path = straight(120); // 0.6 m
        let tilted = Vector3::new(1.0, 0.0, 10f64.to_radians().tan()).normalize();
        let wanted = |p: &Point3<f64>| if p.y > -0.15 { Vector3::x() } else { tilted };
        let turning = Turning {
            window_m: 0.04,
            max_turn_rad_per_m: 30f64.to_radians(),
            max_tilt_rad: 10f64.to_radians(),
        };
        let profile = AxisProfile::new(&path, &wanted, None, &turning).unwrap();
        assert!(profile.at(0.0).angle(&Vector3::x()) < 1e-9);
        // 10° at 30°/m: reached a third of a metre after the step (at 0.15 m).
        assert!(profile.at(0.4).angle(&tilted) > 1e-3, "turns gradually");
        assert!(
            profile.at(0.55).angle(&tilted) < 1e-9,
            "reaches the new axis"
        );
        let mut s = 0.0;
        while s + STATION_M <= 0.6 {
            let turn = profile.at(s).angle(&profile.at(s + STATION_M));
            assert!(
                turn <= turning.max_turn_rad_per_m * STATION_M * 1.001,
                "turns {:.4}° in 1 mm at {s:.3} m",
                turn.to_degrees()
            );
            s += STATION_M;
        }
    }

    #[test]
    fn a_splice_starts_from_the_arms_axis_and_noise_is_averaged_out() {
        let path = straight(40); // 0.2 m
        // The wanted axis jitters by ±1° from one 5 mm vertex to the next (the fused normals'
        // noise); the arm holds an axis 3° off at the join.
        let jitter = |p: &Point3<f64>| {
            let k = (-p.y / 0.005).round() as i64;
            let a = if k % 2 == 0 { 1f64 } else { -1.0 }.to_radians();
            Vector3::new(1.0, 0.0, a.tan()).normalize()
        };
        let held = Vector3::new(1.0, 3f64.to_radians().tan(), 0.0).normalize();
        let turning = Turning {
            window_m: 0.05,
            max_turn_rad_per_m: 30f64.to_radians(),
            max_tilt_rad: 10f64.to_radians(),
        };
        let profile = AxisProfile::new(&path, &jitter, Some(held), &turning).unwrap();
        assert!(AxisProfile::new(&[], &jitter, Some(held), &turning).is_none());
        assert!(
            profile.at(0.0).angle(&held) < 1e-12,
            "starts where the arm is"
        );
        // After the turn back (3° at 30°/m: 0.1 m), within 0.25° of the mean axis.
        for s in [0.12, 0.15, 0.2] {
            let off = profile.at(s).angle(&Vector3::x()).to_degrees();
            assert!(off < 0.25, "{off:.3}° off at {s} m");
        }
        let unsmoothed = AxisProfile::new(
            &path,
            &jitter,
            None,
            &Turning {
                window_m: 0.0,
                max_turn_rad_per_m: 1e3,
                max_tilt_rad: 10f64.to_radians(),
            },
        )
        .unwrap();
        // The unsmoothed profile bends at every vertex; the smoothed one much less.
        let rough = largest_rate_change(&unsmoothed, 0.2);
        let smooth = largest_rate_change(&profile, 0.2);
        assert!(smooth < 0.1 * rough, "{smooth} vs {rough} rad/m per mm");
    }

    #[test]
    fn the_angles_of_a_traced_axis_are_its_largest_turn_and_mean_offset() {
        let mut angles = AxisAngles::default();
        assert_eq!(angles.mean_off_normal_deg(), None);
        let fixed = Vector3::x();
        let tilted = |deg: f64| Vector3::new(1.0, deg.to_radians().tan(), 0.0).normalize();
        angles.record(&tilted(4.0), &fixed, Some(&-fixed));
        angles.record(&tilted(2.0), &fixed, Some(&-tilted(1.0)));
        angles.record(&tilted(-6.0), &fixed, None);
        assert!((angles.largest_turn_deg() - 6.0).abs() < 1e-9);
        assert!((angles.mean_off_normal_deg().unwrap() - 2.5).abs() < 1e-9);
    }
}
