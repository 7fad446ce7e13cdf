//! `detect_obtuse` on synthetic organised depth images ray-cast from analytic geometry: a flat
//! face with a tangent cylinder (R = 0.25 m) on top, 1 m from the camera, its tangent line
//! 0.3 m above the camera, with a floor and a far wall, optionally turned 30° about the
//! vertical, with the D435's depth noise (RMS z² · 0.08 / (f · 0.05 m)) added.

use edgetrace_detect::{DetectError, ImageView, ObtuseConfig, detect_obtuse};
use edgetrace_optics::Intrinsics;
use nalgebra::{Point3, Rotation3, Vector3};

const RADIUS: f64 = 0.25;
/// Half the workpiece's width along the tangent line.
const HALF_WIDTH: f64 = 0.5;
/// Face height below the tangent line (down to the floor).
const FACE_HEIGHT: f64 = 0.6;
/// Camera-frame y of the floor (0.3 m below the camera) and z of the far wall.
const FLOOR_Y: f64 = 0.3;
const WALL_Z: f64 = 3.0;
const SUBPIXEL: f64 = 0.08;
const BASELINE_M: f64 = 0.05;

/// The workpiece frame in the camera frame: origin on the tangent line straight ahead of the
/// camera, x along the tangent line, y down the face, z into the face.
struct Workpiece {
    rotation: Rotation3<f64>,
    origin: Vector3<f64>,
    /// Face plane only, no curve.
    flat: bool,
}

impl Workpiece {
    fn new(turn_deg: f64, flat: bool) -> Self {
        Self {
            rotation: Rotation3::from_axis_angle(&Vector3::y_axis(), turn_deg.to_radians()),
            origin: Vector3::new(0.0, -0.3, 1.0),
            flat,
        }
    }

    /// Nearest hit (camera frame) of the camera ray with direction `d`.
    fn cast(&self, d: &Vector3<f64>) -> Option<Point3<f64>> {
        let o = self.rotation.inverse() * -self.origin;
        let dw = self.rotation.inverse() * d;
        let mut best = f64::INFINITY;
        let on_width = |t: f64| (o.x + t * dw.x).abs() <= HALF_WIDTH;
        // The face z = 0, from the tangent line (or the top when flat) down to the floor.
        let t = -o.z / dw.z;
        let y = o.y + t * dw.y;
        let top = if self.flat { -RADIUS } else { 0.0 };
        if t > 0.0 && on_width(t) && (top..=FACE_HEIGHT).contains(&y) {
            best = best.min(t);
        }
        // The cylinder (y - 0)^2 + (z - R)^2 = R^2 above the tangent line.
        if !self.flat {
            let (a, b, c) = (
                dw.y * dw.y + dw.z * dw.z,
                2.0 * (o.y * dw.y + (o.z - RADIUS) * dw.z),
                o.y * o.y + (o.z - RADIUS).powi(2) - RADIUS * RADIUS,
            );
            let disc = b * b - 4.0 * a * c;
            if disc >= 0.0 {
                let t = (-b - disc.sqrt()) / (2.0 * a);
                if t > 0.0 && on_width(t) && o.y + t * dw.y <= 0.0 {
                    best = best.min(t);
                }
            }
        }
        if d.y > 0.0 {
            best = best.min(FLOOR_Y / d.y);
        }
        best = best.min(WALL_Z / d.z);
        best.is_finite().then(|| Point3::from(d * best))
    }

    /// The analytic tangent line: a point on it and its direction, camera frame.
    fn tangent_line(&self) -> (Point3<f64>, Vector3<f64>) {
        (Point3::from(self.origin), self.rotation * Vector3::x())
    }

    fn distance_to_tangent(&self, p: &Point3<f64>) -> f64 {
        let (a, dir) = self.tangent_line();
        (p - a).cross(&dir).norm()
    }
}

/// Standard normal draws (Box-Muller on SplitMix64), reproducible.
struct Gauss(u64);

impl Gauss {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

struct Frame {
    intrinsics: Intrinsics,
    color: Vec<u8>,
    depth: Vec<u16>,
}

impl Frame {
    /// Depth in mm (rounded) with D435 noise when `noise_seed` is given.
    fn render(workpiece: &Workpiece, noise_seed: Option<u64>) -> Self {
        let intrinsics = Intrinsics::d435_848x480();
        let (w, h) = (intrinsics.width, intrinsics.height);
        let mut gauss = noise_seed.map(Gauss);
        let mut depth = Vec::with_capacity((w * h) as usize);
        for v in 0..h {
            for u in 0..w {
                let d = intrinsics.deproject([u as f64, v as f64], 1.0).coords;
                let z = workpiece.cast(&d).map_or(0.0, |p| p.z);
                let sigma = z * z * SUBPIXEL / (intrinsics.fx * BASELINE_M);
                let noisy = z + gauss.as_mut().map_or(0.0, |g| sigma * g.normal());
                depth.push((noisy * 1000.0).round().clamp(0.0, 65535.0) as u16);
            }
        }
        Self {
            intrinsics,
            color: vec![128; (w * h * 3) as usize],
            depth,
        }
    }

    fn view(&self) -> ImageView<'_> {
        ImageView {
            width: self.intrinsics.width,
            height: self.intrinsics.height,
            color_rgb: &self.color,
            depth: &self.depth,
            depth_scale_m: 0.001,
        }
    }
}

/// Detects, checks the shape of the result and returns the RMS distance (m) of the detected
/// points to the analytic tangent line.
fn rms_error(workpiece: &Workpiece, noise_seed: Option<u64>) -> f64 {
    let frame = Frame::render(workpiece, noise_seed);
    let edge = detect_obtuse(&frame.view(), &frame.intrinsics, &ObtuseConfig::default()).unwrap();
    assert_eq!(edge.pixels.len(), edge.points_camera.len());
    for w in edge.pixels.windows(2) {
        assert!(w[1][0] > w[0][0], "not left to right: {w:?}");
    }
    // The fitted face is the workpiece's face.
    let normal = workpiece.rotation * Vector3::z();
    assert!(
        edge.plane_normal.dot(&normal) > 0.9999,
        "{:?}",
        edge.plane_normal
    );
    let offset = normal.dot(&workpiece.origin);
    assert!(
        (edge.plane_offset_m - offset).abs() < 0.003,
        "{}",
        edge.plane_offset_m
    );
    // Most of the workpiece's columns found: it spans these image columns on the tangent line.
    let (a, dir) = workpiece.tangent_line();
    let u_of = |s: f64| frame.intrinsics.project(&(a + dir * s)).unwrap()[0];
    let (u_left, u_right) = (u_of(-HALF_WIDTH), u_of(HALF_WIDTH));
    let step = f64::from(ObtuseConfig::default().column_step_px);
    let covered = edge.pixels.len() as f64 * step / (u_right - u_left);
    let errors: Vec<f64> = edge
        .points_camera
        .iter()
        .map(|p| workpiece.distance_to_tangent(p))
        .collect();
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let max = errors.iter().copied().fold(0.0, f64::max);
    println!(
        "{} columns ({:.0}% of the workpiece's), RMS {:.2} mm, max {:.2} mm",
        edge.pixels.len(),
        covered * 100.0,
        rms * 1000.0,
        max * 1000.0
    );
    assert!(covered > 0.8, "covered {covered}");
    assert!(!edge.starts_at_border && !edge.ends_at_border);
    for (px, p) in edge.pixels.iter().zip(&edge.points_camera) {
        let back = frame.intrinsics.project(p).unwrap();
        assert!((back[0] - px[0]).abs() < 1e-6 && (back[1] - px[1]).abs() < 1e-6);
    }
    rms
}

#[test]
fn parallel_face_without_noise() {
    let rms = rms_error(&Workpiece::new(0.0, false), None);
    assert!(rms < 0.0015, "RMS {rms}");
}

#[test]
fn parallel_face_with_d435_noise() {
    let rms = rms_error(&Workpiece::new(0.0, false), Some(1));
    assert!(rms < 0.003, "RMS {rms}");
}

#[test]
fn face_turned_30_degrees_with_d435_noise() {
    for seed in [2, 3] {
        let rms = rms_error(&Workpiece::new(30.0, false), Some(seed));
        assert!(rms < 0.003, "seed {seed}: RMS {rms}");
    }
    let rms = rms_error(&Workpiece::new(-30.0, false), Some(4));
    assert!(rms < 0.003, "turned the other way: RMS {rms}");
}

#[test]
fn flat_face_without_curve_is_no_edge() {
    let frame = Frame::render(&Workpiece::new(0.0, true), Some(5));
    let result = detect_obtuse(&frame.view(), &frame.intrinsics, &ObtuseConfig::default());
    assert!(matches!(result, Err(DetectError::NoEdge)), "{result:?}");
}

#[test]
fn frame_without_depth_is_no_edge() {
    let mut frame = Frame::render(&Workpiece::new(0.0, false), None);
    frame.depth.fill(0);
    let result = detect_obtuse(&frame.view(), &frame.intrinsics, &ObtuseConfig::default());
    assert!(matches!(result, Err(DetectError::NoEdge)), "{result:?}");
}

#[test]
fn bad_input_names_the_problem() {
    let frame = Frame::render(&Workpiece::new(0.0, false), None);
    let cfg = ObtuseConfig::default();
    let msg = |r: Result<_, DetectError>| match r {
        Err(DetectError::BadFrame(m)) | Err(DetectError::BadConfig(m)) => m,
        other => panic!("expected a bad-input error, got {other:?}"),
    };
    let short = ImageView {
        depth: &frame.depth[..10],
        ..frame.view()
    };
    assert!(msg(detect_obtuse(&short, &frame.intrinsics, &cfg)).contains("depth buffer"));
    let other_size = Intrinsics::d435_at(640, 480);
    let m = msg(detect_obtuse(&frame.view(), &other_size, &cfg));
    assert!(m.contains("848x480") && m.contains("640x480"), "{m}");
    let bad_cfg = ObtuseConfig {
        leave_threshold_m: -1.0,
        ..Default::default()
    };
    let m = msg(detect_obtuse(&frame.view(), &frame.intrinsics, &bad_cfg));
    assert!(m.contains("leave_threshold_m"), "{m}");
}
