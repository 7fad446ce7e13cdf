//! Brown-Conrady distortion on normalised image coordinates (`x = X/Z`, `y = Y/Z`), written
//! after librealsense 2.56 (`src/rs.cpp`). Coefficients are `[k1, k2, p1, p2, k3]`.
//!
//! Two forward variants exist there: the plain one applies the tangential terms to the
//! undistorted `x, y`; the other (used for `MODIFIED_` and `INVERSE_BROWN_CONRADY`) applies them
//! to the radially scaled point. Each has a matching 10-step fixed-point inverse.

/// Fixed-point iterations librealsense uses to invert the distortion ("determined empirically").
const UNDISTORT_ITERATIONS: usize = 10;

/// librealsense skips distortion when every coefficient is below `FLT_EPSILON`.
pub(crate) fn is_zero(c: &[f64; 5]) -> bool {
    c.iter().all(|k| k.abs() < f64::from(f32::EPSILON))
}

/// Radial factor `1 + k1 r2 + k2 r2^2 + k3 r2^3`.
fn radial(c: &[f64; 5], r2: f64) -> f64 {
    1.0 + ((c[4] * r2 + c[1]) * r2 + c[0]) * r2
}

/// Tangential offsets `(2 p1 x y + p2 (r2 + 2 x^2), 2 p2 x y + p1 (r2 + 2 y^2))`.
fn tangential(c: &[f64; 5], x: f64, y: f64, r2: f64) -> (f64, f64) {
    (
        2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x),
        2.0 * c[3] * x * y + c[2] * (r2 + 2.0 * y * y),
    )
}

/// Plain Brown-Conrady forward map: tangential terms from the undistorted point.
pub(crate) fn distort_plain(c: &[f64; 5], x: f64, y: f64) -> (f64, f64) {
    let r2 = x * x + y * y;
    let f = radial(c, r2);
    let (dx, dy) = tangential(c, x, y, r2);
    (x * f + dx, y * f + dy)
}

/// Forward map with the tangential terms taken from the radially scaled point (`r2` stays the
/// undistorted radius), as librealsense projects `INVERSE_BROWN_CONRADY`.
pub(crate) fn distort_scaled(c: &[f64; 5], x: f64, y: f64) -> (f64, f64) {
    let r2 = x * x + y * y;
    let f = radial(c, r2);
    let (xs, ys) = (x * f, y * f);
    let (dx, dy) = tangential(c, xs, ys, r2);
    (xs + dx, ys + dy)
}

/// Inverts [`distort_plain`] by fixed-point iteration.
pub(crate) fn undistort_plain(c: &[f64; 5], xd: f64, yd: f64) -> (f64, f64) {
    let (mut x, mut y) = (xd, yd);
    for _ in 0..UNDISTORT_ITERATIONS {
        let r2 = x * x + y * y;
        let inv_f = 1.0 / radial(c, r2);
        let (dx, dy) = tangential(c, x, y, r2);
        x = (xd - dx) * inv_f;
        y = (yd - dy) * inv_f;
    }
    (x, y)
}

/// Inverts [`distort_scaled`] by fixed-point iteration.
pub(crate) fn undistort_scaled(c: &[f64; 5], xd: f64, yd: f64) -> (f64, f64) {
    let (mut x, mut y) = (xd, yd);
    for _ in 0..UNDISTORT_ITERATIONS {
        let r2 = x * x + y * y;
        let f = radial(c, r2);
        let (dx, dy) = tangential(c, x * f, y * f, r2);
        x = (xd - dx) / f;
        y = (yd - dy) / f;
    }
    (x, y)
}
