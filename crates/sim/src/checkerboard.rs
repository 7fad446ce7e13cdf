//! A printed checkerboard calibration target and what a camera sees of it: the board's inner
//! corners in its own frame (the ground truth a detector is judged by) and an anti-aliased RGB
//! rendering through librealsense-style intrinsics, alone or standing in a rendered scene, for
//! hand-eye calibration.
//!
//! Board frame: origin at the first inner corner, x along a row of corners, y down the
//! columns, z = 0 on the printed face (the camera looks at it from -z). Squares have integer
//! indices (i, j) with square (0, 0) the one at x, y in (-s, 0); a square is black when i + j
//! is even. With an odd number of inner corners one way and an even number the other, the two
//! diagonal end squares differ in colour, so a detector can tell the board's 180° turn apart.

use edgetrace_optics::Intrinsics;
use nalgebra::{Isometry3, Point3, Vector3};

use crate::SimError;
use crate::render::{PixelGeometry, RenderedFrame};

/// Grey levels of the print and of everything around the board.
const BLACK: f64 = 20.0;
const WHITE: f64 = 235.0;
const BACKGROUND: f64 = 90.0;
/// Samples per pixel side (the colour is the mean of SUPERSAMPLE² rays).
const SUPERSAMPLE: usize = 4;

/// A checkerboard: inner corners per row and per column, square side (m), and the white
/// margin around the squares (in squares), which detectors need to find the outer corners.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkerboard {
    cols: u32,
    rows: u32,
    square_m: f64,
    margin_squares: f64,
}

impl Checkerboard {
    /// A board with `cols` × `rows` inner corners; at least 3 each way, one odd and one even
    /// (so its orientation is unambiguous), and a positive finite square size.
    pub fn new(cols: u32, rows: u32, square_m: f64) -> Result<Self, SimError> {
        if cols < 3 || rows < 3 || (cols + rows).is_multiple_of(2) {
            return Err(SimError::BadTarget(format!(
                "{cols} x {rows} inner corners: need at least 3 each way, one odd and one even"
            )));
        }
        if !(square_m.is_finite() && square_m > 0.0) {
            return Err(SimError::BadTarget(format!(
                "square size {square_m} m must be positive"
            )));
        }
        Ok(Self {
            cols,
            rows,
            square_m,
            margin_squares: 1.0,
        })
    }

    /// Inner corners per row.
    pub fn cols(&self) -> u32 {
        self.cols
    }

    /// Inner corners per column.
    pub fn rows(&self) -> u32 {
        self.rows
    }

    /// Square side (m).
    pub fn square_m(&self) -> f64 {
        self.square_m
    }

    /// The inner corners in the board frame, row by row (x fastest).
    pub fn corners(&self) -> Vec<Point3<f64>> {
        (0..self.rows)
            .flat_map(|r| (0..self.cols).map(move |c| (c, r)))
            .map(|(c, r)| {
                Point3::new(
                    f64::from(c) * self.square_m,
                    f64::from(r) * self.square_m,
                    0.0,
                )
            })
            .collect()
    }

    /// Whether the board point (x, y) is black; `None` off the board (margin included).
    pub fn is_black(&self, x: f64, y: f64) -> Option<bool> {
        // Squares 0..=cols across and 0..=rows down, square 0 starting at -s.
        let (squares_x, squares_y) = (f64::from(self.cols + 1), f64::from(self.rows + 1));
        let (i, j) = (
            (x / self.square_m).floor() + 1.0,
            (y / self.square_m).floor() + 1.0,
        );
        let m = self.margin_squares;
        let on_board = |k: f64, squares: f64| k >= -m && k < squares + m;
        if !on_board(i, squares_x) || !on_board(j, squares_y) {
            return None;
        }
        let on_squares = (0.0..squares_x).contains(&i) && (0.0..squares_y).contains(&j);
        Some(on_squares && (i + j) % 2.0 == 0.0)
    }

    /// Where a board-frame ray (origin, direction) meets the board's plane, if in front.
    fn hit(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<Point3<f64>> {
        if dir.z.abs() < 1e-12 {
            return None;
        }
        let t = -origin.z / dir.z;
        (t > 0.0).then(|| origin + dir * t)
    }

    /// Whether a point of the board's plane is on the board (margin included) or within
    /// `reach` of it.
    fn near(&self, p: &Point3<f64>, reach: f64) -> bool {
        let s = self.square_m;
        let m = self.margin_squares * s + reach;
        let (w, h) = (f64::from(self.cols) * s, f64::from(self.rows) * s);
        (-s - m..w + m).contains(&p.x) && (-s - m..h + m).contains(&p.y)
    }
}

/// Renders the board alone (grey background) as a camera with these intrinsics at pose
/// T_board_camera sees it: row-major RGB8 (grey), anti-aliased as [`paint_board`] does.
pub fn render_checkerboard(
    board: &Checkerboard,
    intrinsics: &Intrinsics,
    t_board_camera: &Isometry3<f64>,
) -> Vec<u8> {
    let pixels = intrinsics.width as usize * intrinsics.height as usize;
    let mut frame = RenderedFrame {
        width: intrinsics.width,
        height: intrinsics.height,
        color_rgb: vec![BACKGROUND as u8; pixels * 3],
        depth_mm: vec![0; pixels],
    };
    paint_board(board, &mut frame, None, intrinsics, t_board_camera);
    frame.color_rgb
}

/// Paints the board, standing at T_board_camera⁻¹ from the camera, over a rendered frame
/// wherever it is nearer than what the frame shows: colour, depth and (when given) the pixel
/// geometry the depth noise works from. A pixel whose centre ray meets the board, or passes
/// within a quarter square of it, takes the mean of a 4 × 4 grid of rays, those that miss the board
/// keeping the frame's colour, so the board's outline and squares are anti-aliased.
pub(crate) fn paint_board(
    board: &Checkerboard,
    frame: &mut RenderedFrame,
    mut geometry: Option<&mut [PixelGeometry]>,
    intrinsics: &Intrinsics,
    t_board_camera: &Isometry3<f64>,
) {
    let w = intrinsics.width as usize;
    let origin = Point3::from(t_board_camera.translation.vector);
    let rotation = t_board_camera.rotation.to_rotation_matrix();
    // The camera's view axis in the board frame, for converting ray lengths to camera z.
    let view_axis = rotation * Vector3::z();
    let step = 1.0 / SUPERSAMPLE as f64;
    let reach = 0.25 * board.square_m;
    for i in 0..frame.depth_mm.len() {
        let (u, v) = ((i % w) as f64, (i / w) as f64);
        let centre = rotation * intrinsics.deproject([u, v], 1.0).coords;
        let Some(hit) = board.hit(&origin, &centre) else {
            continue;
        };
        // Camera-frame z of the board at this pixel.
        let z = (hit - origin).dot(&view_axis);
        let scene_z = match &geometry {
            Some(g) => g[i].depth_m,
            None if frame.depth_mm[i] > 0 => f64::from(frame.depth_mm[i]) * 1e-3,
            None => f64::INFINITY,
        };
        if z >= scene_z || !board.near(&hit, reach) {
            continue;
        }
        let behind = [
            f64::from(frame.color_rgb[3 * i]),
            f64::from(frame.color_rgb[3 * i + 1]),
            f64::from(frame.color_rgb[3 * i + 2]),
        ];
        let mut sum = [0.0; 3];
        for a in 0..SUPERSAMPLE {
            for b in 0..SUPERSAMPLE {
                let su = u - 0.5 + (a as f64 + 0.5) * step;
                let sv = v - 0.5 + (b as f64 + 0.5) * step;
                let d = rotation * intrinsics.deproject([su, sv], 1.0).coords;
                let grey = board
                    .hit(&origin, &d)
                    .and_then(|p| board.is_black(p.x, p.y));
                for (s, behind) in sum.iter_mut().zip(behind) {
                    *s += match grey {
                        Some(true) => BLACK,
                        Some(false) => WHITE,
                        None => behind,
                    };
                }
            }
        }
        let n = (SUPERSAMPLE * SUPERSAMPLE) as f64;
        for (c, s) in frame.color_rgb[3 * i..3 * i + 3].iter_mut().zip(sum) {
            *c = (s / n).round() as u8;
        }
        if board.is_black(hit.x, hit.y).is_some() {
            frame.depth_mm[i] = (z * 1000.0).round().clamp(1.0, 65535.0) as u16;
            if let Some(g) = geometry.as_deref_mut() {
                g[i] = PixelGeometry {
                    depth_m: z,
                    cos_incidence: centre.z.abs() / centre.norm(),
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn board() -> Checkerboard {
        Checkerboard::new(9, 6, 0.025).unwrap()
    }

    #[test]
    fn rejects_ambiguous_or_empty_boards() {
        assert!(Checkerboard::new(8, 6, 0.025).is_err(), "both even");
        assert!(Checkerboard::new(9, 7, 0.025).is_err(), "both odd");
        assert!(Checkerboard::new(2, 5, 0.025).is_err(), "too few corners");
        assert!(Checkerboard::new(9, 6, 0.0).is_err(), "no size");
        assert!(Checkerboard::new(9, 6, f64::NAN).is_err(), "no size");
    }

    #[test]
    fn corners_are_a_grid_of_squares() {
        let b = board();
        let c = b.corners();
        assert_eq!(c.len(), 54);
        assert_eq!(c[0], Point3::origin());
        assert!((c[8] - Point3::new(0.2, 0.0, 0.0)).norm() < 1e-12);
        assert!((c[53] - Point3::new(0.2, 0.125, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn colours_alternate_and_the_diagonal_ends_differ() {
        let b = board();
        let s = b.square_m();
        // The square outside corner 0 and the one outside the last corner.
        assert_eq!(b.is_black(-s / 2.0, -s / 2.0), Some(true));
        assert_eq!(b.is_black(9.5 * s, 6.5 * s), Some(false));
        assert_eq!(b.is_black(s / 2.0, -s / 2.0), Some(false));
        // Margin is white, beyond it is off the board.
        assert_eq!(b.is_black(-1.5 * s, 0.0), Some(false));
        assert_eq!(b.is_black(-2.5 * s, 0.0), None);
    }

    #[test]
    fn each_corner_projects_where_the_colours_meet() {
        let b = board();
        let k = Intrinsics::d435_848x480();
        // Camera 0.4 m in front of the board centre, looking at it, turned a little.
        let centre = Point3::new(0.1, 0.0625, 0.0);
        let t_board_camera = Isometry3::from_parts(
            Translation3::new(centre.x + 0.03, centre.y - 0.02, -0.4),
            UnitQuaternion::from_euler_angles(0.05, -0.08, 0.3),
        );
        let image = render_checkerboard(&b, &k, &t_board_camera);
        let grey = |u: f64, v: f64| f64::from(image[3 * (v as usize * 848 + u as usize)]);
        for corner in b.corners() {
            let [u, v] = k
                .project(&t_board_camera.inverse_transform_point(&corner))
                .unwrap();
            // Around a corner, diagonal neighbours share a colour and adjacent ones differ.
            let d = 4.0;
            let (a, bb) = (grey(u - d, v - d), grey(u + d, v + d));
            let (c, e) = (grey(u + d, v - d), grey(u - d, v + d));
            assert!((a - bb).abs() < 30.0 && (c - e).abs() < 30.0, "{corner}");
            assert!((a - c).abs() > 150.0, "{corner}: {a} vs {c}");
        }
    }
}

#[cfg(test)]
mod in_scene {
    use super::*;
    use crate::{NoiseModel, render, render_noisy_with_board, scene_by_name};
    use nalgebra::{Translation3, UnitQuaternion};

    /// A camera at (0.2, 0, 0.3) looking along world +x, image x along -y, y along -z.
    fn camera() -> Isometry3<f64> {
        let r = nalgebra::Rotation3::from_basis_unchecked(&[
            -Vector3::y(),
            -Vector3::z(),
            Vector3::x(),
        ]);
        Isometry3::from_parts(
            Translation3::new(0.2, 0.0, 0.3),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    /// The board facing the camera, its corners' middle on the view axis `ahead` metres away.
    fn board_at(board: &Checkerboard, ahead: f64) -> Isometry3<f64> {
        let middle = Vector3::new(
            f64::from(board.cols() - 1) * board.square_m() / 2.0,
            f64::from(board.rows() - 1) * board.square_m() / 2.0,
            0.0,
        );
        camera() * Translation3::new(0.0, 0.0, ahead) * Translation3::from(-middle)
    }

    #[test]
    fn a_board_in_front_of_the_scene_is_seen_with_its_depth_and_one_behind_it_is_hidden() {
        let scene = scene_by_name("aerostructure-600").unwrap();
        let k = Intrinsics::d435_at(424, 240);
        let b = Checkerboard::new(9, 6, 0.02).unwrap();
        let front = board_at(&b, 0.2);
        let frame = render_noisy_with_board(
            &scene,
            Some((&b, &front)),
            &k,
            &camera(),
            &NoiseModel::none(),
            1,
        );
        let w = k.width as usize;
        let grey = |u: f64, v: f64| f64::from(frame.color_rgb[3 * (v as usize * w + u as usize)]);
        for corner in b.corners() {
            let p = front.inverse() * camera();
            let [u, v] = k.project(&p.inverse_transform_point(&corner)).unwrap();
            let d = 2.0;
            assert!(
                (grey(u - d, v - d) - grey(u + d, v - d)).abs() > 100.0,
                "{corner}"
            );
            let depth = frame.depth_mm[v.round() as usize * w + u.round() as usize];
            assert!((199..=201).contains(&depth), "{corner}: {depth} mm");
        }
        // Behind the back wall (2 m ahead of the robot): nothing of it shows.
        let hidden = board_at(&b, 2.5);
        let frame = render_noisy_with_board(
            &scene,
            Some((&b, &hidden)),
            &k,
            &camera(),
            &NoiseModel::none(),
            1,
        );
        assert_eq!(frame, render(&scene, &k, &camera()));
    }
}
