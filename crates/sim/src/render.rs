//! Ray-cast RGB-D rendering of a scene through librealsense-style intrinsics: anti-aliased
//! colour and centre-ray depth in millimetres, rows split across threads.
//!
//! Colour is a 5-tap filter: the pixel-centre ray (weight 1/2, the same ray gives the depth)
//! and the four pixel corners (1/8 each), each corner shared by four pixels. A corner is
//! ray-cast only where the four pixel centres around it disagree (different surface or
//! normal); elsewhere it lies on the same flat, evenly shaded face and takes their colour.
//! So a frame costs about one ray per pixel plus a few along edges.

use edgetrace_optics::Intrinsics;
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use crate::ray::Ray;
use crate::scene::Scene;

/// Hits farther than this camera-frame depth (m) give no depth data.
const MAX_DEPTH_M: f64 = 6.0;
/// Colour where a ray hits nothing.
const BACKGROUND: [f64; 3] = [0.0; 3];
/// Colour weights of the centre ray and of each corner ray.
const CENTRE_WEIGHT: f64 = 0.5;
const CORNER_WEIGHT: f64 = 0.125;

/// One rendered RGB-D frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedFrame {
    pub width: u32,
    pub height: u32,
    /// Row-major RGB8.
    pub color_rgb: Vec<u8>,
    /// Row-major camera-frame z in millimetres (depth scale 0.001), 0 = no data.
    pub depth_mm: Vec<u16>,
}

/// Exact geometry seen by one pixel-centre ray, for the noise models.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PixelGeometry {
    /// Camera-frame z of the hit (m); infinite where the ray hits nothing.
    pub depth_m: f64,
    /// |cos| of the angle between the viewing ray and the surface normal (0 where no hit).
    pub cos_incidence: f64,
}

/// Ray-cast colour and depth of the scene seen by a camera with these intrinsics at pose
/// T_world_camera (camera optical frame: x right, y down, z forward). Ray through pixel (u,v)
/// = `intrinsics.deproject([u, v], 1.0)` direction.
pub fn render(
    scene: &Scene,
    intrinsics: &Intrinsics,
    t_world_camera: &Isometry3<f64>,
) -> RenderedFrame {
    render_frame(scene, intrinsics, t_world_camera, false).0
}

/// Like [`render`], also returning each pixel's exact [`PixelGeometry`] (row-major).
pub(crate) fn render_with_geometry(
    scene: &Scene,
    intrinsics: &Intrinsics,
    t_world_camera: &Isometry3<f64>,
) -> (RenderedFrame, Vec<PixelGeometry>) {
    render_frame(scene, intrinsics, t_world_camera, true)
}

/// The renderer; the geometry buffer is empty unless `with_geometry`.
fn render_frame(
    scene: &Scene,
    intrinsics: &Intrinsics,
    t_world_camera: &Isometry3<f64>,
    with_geometry: bool,
) -> (RenderedFrame, Vec<PixelGeometry>) {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let mut color_rgb = vec![0u8; w * h * 3];
    let mut depth_mm = vec![0u16; w * h];
    let mut geometry = if with_geometry {
        vec![
            PixelGeometry {
                depth_m: f64::INFINITY,
                cos_incidence: 0.0,
            };
            w * h
        ]
    } else {
        Vec::new()
    };
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let rows_per_chunk = h.div_ceil(threads * 4).max(1);
    let camera = Camera {
        scene,
        intrinsics,
        origin: t_world_camera.translation.vector.into(),
        rotation: t_world_camera.rotation.to_rotation_matrix().into_inner(),
    };
    if w > 0 {
        let chunks = color_rgb
            .chunks_mut(rows_per_chunk * w * 3)
            .zip(depth_mm.chunks_mut(rows_per_chunk * w))
            .zip(
                geometry
                    .chunks_mut(rows_per_chunk * w)
                    .map(Some)
                    .chain(std::iter::repeat_with(|| None)),
            )
            .enumerate();
        let next = parking_lot::Mutex::new(chunks);
        std::thread::scope(|s| {
            for _ in 0..threads {
                s.spawn(|| {
                    loop {
                        let job = next.lock().next();
                        let Some((i, ((color, depth), geometry))) = job else {
                            break;
                        };
                        camera.render_rows(i * rows_per_chunk, w, color, depth, geometry);
                    }
                });
            }
        });
    }
    let frame = RenderedFrame {
        width: intrinsics.width,
        height: intrinsics.height,
        color_rgb,
        depth_mm,
    };
    (frame, geometry)
}

/// What one rendering thread needs.
struct Camera<'a> {
    scene: &'a Scene,
    intrinsics: &'a Intrinsics,
    origin: Point3<f64>,
    rotation: Matrix3<f64>,
}

/// What a pixel-centre ray saw.
#[derive(Clone, Copy)]
struct Sample {
    surface: Option<usize>,
    normal: Vector3<f64>,
    depth: f64,
    /// |cos| of the angle between the ray and the normal.
    cos_incidence: f64,
    colour: [f64; 3],
}

impl Camera<'_> {
    /// Renders consecutive rows starting at `first_row` into the given buffers.
    fn render_rows(
        &self,
        first_row: usize,
        width: usize,
        color: &mut [u8],
        depth: &mut [u16],
        mut geometry: Option<&mut [PixelGeometry]>,
    ) {
        let rows = depth.len() / width;
        let height = self.intrinsics.height as usize;
        // Centre samples of the chunk's rows plus one row either side (inside the image).
        let lo = first_row.saturating_sub(1);
        let hi = (first_row + rows + 1).min(height);
        let centres: Vec<Sample> = (lo..hi)
            .flat_map(|v| (0..width).map(move |u| (u, v)))
            .map(|(u, v)| self.centre_sample(u as f64, v as f64))
            .collect();
        let centre = |u: usize, v: usize| &centres[(v - lo) * width + u];
        // Corner row k lies at v = k - 0.5, between centre rows k - 1 and k.
        let corner_row = |k: usize| -> Vec<[f64; 3]> {
            let (above, below) = (k.saturating_sub(1), k.min(height - 1));
            (0..=width)
                .map(|i| {
                    let (left, right) = (i.saturating_sub(1), i.min(width - 1));
                    let around = [
                        centre(left, above),
                        centre(right, above),
                        centre(left, below),
                        centre(right, below),
                    ];
                    self.corner_colour(i as f64 - 0.5, k as f64 - 0.5, around)
                })
                .collect()
        };
        let mut upper = corner_row(first_row);
        for (r, (crow, drow)) in color
            .chunks_mut(width * 3)
            .zip(depth.chunks_mut(width))
            .enumerate()
        {
            let v = first_row + r;
            let lower = corner_row(v + 1);
            for (u, (rgb, d)) in crow.chunks_mut(3).zip(drow.iter_mut()).enumerate() {
                let s = centre(u, v);
                if let Some(g) = geometry.as_deref_mut() {
                    g[r * width + u] = PixelGeometry {
                        depth_m: s.depth,
                        cos_incidence: s.cos_incidence,
                    };
                }
                *d = if s.depth <= MAX_DEPTH_M {
                    (s.depth * 1000.0).round().min(65535.0) as u16
                } else {
                    0
                };
                for (c, out) in rgb.iter_mut().enumerate() {
                    let corners = upper[u][c] + upper[u + 1][c] + lower[u][c] + lower[u + 1][c];
                    let value = CENTRE_WEIGHT * s.colour[c] + CORNER_WEIGHT * corners;
                    *out = value.round().clamp(0.0, 255.0) as u8;
                }
            }
            upper = lower;
        }
    }

    fn centre_sample(&self, u: f64, v: f64) -> Sample {
        let ray = self.ray(u, v);
        match self.scene.trace(&ray) {
            Some((i, hit)) => Sample {
                surface: Some(i),
                normal: hit.normal,
                depth: hit.t,
                cos_incidence: (hit.normal.dot(&ray.dir) / ray.dir.norm()).abs(),
                colour: self.scene.shade(i, &hit),
            },
            None => Sample {
                surface: None,
                normal: Vector3::zeros(),
                depth: f64::INFINITY,
                cos_incidence: 0.0,
                colour: BACKGROUND,
            },
        }
    }

    /// Colour at a pixel corner given the four pixel centres around it.
    fn corner_colour(&self, u: f64, v: f64, around: [&Sample; 4]) -> [f64; 3] {
        let first = around[0];
        let uniform = around[1..]
            .iter()
            .all(|s| s.surface == first.surface && s.normal == first.normal);
        if uniform {
            return first.colour;
        }
        match self.scene.trace(&self.ray(u, v)) {
            Some((i, hit)) => self.scene.shade(i, &hit),
            None => BACKGROUND,
        }
    }

    /// World ray through pixel coordinates (u, v); its parameter is the camera-frame z.
    fn ray(&self, u: f64, v: f64) -> Ray {
        let dir = self.intrinsics.deproject([u, v], 1.0).coords;
        Ray {
            origin: self.origin,
            dir: self.rotation * Vector3::new(dir.x, dir.y, 1.0),
        }
    }
}

/// Depth discontinuity threshold: neighbouring depths differ by more than this fraction of
/// the farther depth ...
const DISCONTINUITY_REL: f64 = 0.05;
/// ... and by at least this much (m).
const DISCONTINUITY_MIN_M: f64 = 0.01;

/// Whether `far` lies beyond `near` by more than the discontinuity threshold (never for an
/// infinite `far`, a ray that hit nothing).
pub(crate) fn is_behind(near: f64, far: f64) -> bool {
    far - near > (DISCONTINUITY_REL * far).max(DISCONTINUITY_MIN_M)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene_by_name;
    use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};

    /// Camera at `position` looking along world +x, image right = world -y, image down = -z,
    /// then turned by `yaw` about world z.
    fn looking_along_x(position: [f64; 3], yaw: f64) -> Isometry3<f64> {
        let axes = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
            * Rotation3::from_matrix_unchecked(axes);
        Isometry3::from_parts(
            Translation3::from(Vector3::from(position)),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    fn pixel(frame: &RenderedFrame, u: usize, v: usize) -> ([u8; 3], u16) {
        let i = v * frame.width as usize + u;
        let c = &frame.color_rgb[3 * i..3 * i + 3];
        ([c[0], c[1], c[2]], frame.depth_mm[i])
    }

    /// Shading of a face whose normal is world -x under the scenes' light (ambient 0.35,
    /// diffuse 0.65, light towards (-0.6, 0.25, 1)).
    fn front_lit(albedo: [f64; 3]) -> [f64; 3] {
        let k = 0.35 + 0.65 * 0.6 / (0.36_f64 + 0.0625 + 1.0).sqrt();
        albedo.map(|a| a * k)
    }

    fn close(c: [u8; 3], expected: [f64; 3], tol: f64) -> bool {
        c.iter()
            .zip(expected)
            .all(|(&c, e)| (f64::from(c) - e).abs() <= tol)
    }

    #[test]
    fn frame_has_the_intrinsics_size() {
        let scene = scene_by_name("panel-1000x500").unwrap();
        let k = Intrinsics::d435_at(64, 36);
        let f = render(&scene, &k, &looking_along_x([0.2, 0.0, 0.3], 0.0));
        assert_eq!((f.width, f.height), (64, 36));
        assert_eq!(
            (f.color_rgb.len(), f.depth_mm.len()),
            (64 * 36 * 3, 64 * 36)
        );
    }

    #[test]
    fn centre_depth_is_the_analytic_distance_to_the_face() {
        let scene = scene_by_name("aerostructure-600").unwrap();
        let k = Intrinsics::d435_848x480();
        for yaw in [0.0, 0.15, -0.2] {
            let pose = looking_along_x([0.2, 0.02, 0.15], yaw);
            let f = render(&scene, &k, &pose);
            let (u, v) = (424, 240);
            // Ray through (u, v): world direction R (x, y, 1); it meets x = 0.5 at t, and t is
            // the camera-frame depth because the camera-frame direction has z = 1.
            let d =
                pose.rotation * Vector3::new((424.0 - 421.4) / 426.8, (240.0 - 240.9) / 426.8, 1.0);
            let t = (0.5 - 0.2) / d.x;
            let (_, depth) = pixel(&f, u, v);
            assert!(
                (f64::from(depth) - t * 1000.0).abs() <= 1.0,
                "yaw {yaw}: {depth} vs {t}"
            );
        }
    }

    #[test]
    fn true_top_edge_separates_plywood_from_wall() {
        let scene = scene_by_name("aerostructure-600").unwrap();
        let truth = scene.ground_truth().unwrap();
        let k = Intrinsics::d435_848x480();
        let pose = looking_along_x([0.2, 0.0, 0.15], 0.0);
        let f = render(&scene, &k, &pose);
        let plywood = front_lit([200.0, 170.0, 120.0]);
        let wall = front_lit([60.0, 70.0, 80.0]);
        let mut checked = 0;
        for p in truth.iter().step_by(50) {
            let [ue, ve] = k.project(&pose.inverse_transform_point(p)).unwrap();
            let (u, v) = (ue.round() as usize, ve.round() as usize);
            if !(2..846).contains(&u) {
                continue;
            }
            let (above, d_above) = pixel(&f, u, v - 3);
            let (below, d_below) = pixel(&f, u, v + 3);
            assert!(close(above, wall, 1.0), "above edge at {u},{v}: {above:?}");
            assert!(
                close(below, plywood, 1.0),
                "below edge at {u},{v}: {below:?}"
            );
            assert_eq!((d_above, d_below), (1800, 300));
            // The red channel crosses half-way between wall and plywood within a pixel of
            // the projected edge.
            let half = (wall[0] + plywood[0]) / 2.0;
            let crossing = (v - 3..v + 3)
                .find(|&r| f64::from(pixel(&f, u, r + 1).0[0]) >= half)
                .unwrap();
            assert!(
                (crossing as f64 + 0.5 - ve).abs() <= 1.0,
                "{crossing} vs {ve}"
            );
            checked += 1;
        }
        assert!(checked > 15);
    }

    #[test]
    fn beyond_the_panel_is_wall() {
        let scene = scene_by_name("panel-1000x500").unwrap();
        let k = Intrinsics::d435_848x480();
        let pose = looking_along_x([0.2, 0.0, 0.45], 0.0);
        let f = render(&scene, &k, &pose);
        // Top rows look over the panel's top edge (z = 0.5) to the wall at x = 2.
        let (c, d) = pixel(&f, 424, 10);
        assert!(close(c, front_lit([60.0, 70.0, 80.0]), 1.0), "{c:?}");
        assert_eq!(d, 1800);
        // Lower rows see the panel face at x = 0.6.
        let (c, d) = pixel(&f, 424, 400);
        assert!(close(c, front_lit([225.0, 220.0, 210.0]), 1.0), "{c:?}");
        assert_eq!(d, 400);
    }

    #[test]
    fn no_hit_or_far_hit_gives_no_depth() {
        let scene = scene_by_name("panel-1000x500").unwrap();
        let k = Intrinsics::d435_at(85, 48);
        // Looking straight up from 1 m: the centre ray never meets the wall; rays leaning
        // slightly towards +x meet it farther than 6 m.
        let up = Matrix3::from_columns(&[-Vector3::y(), Vector3::x(), Vector3::z()]);
        let pose = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.0),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(up)),
        );
        let f = render(&scene, &k, &pose);
        // ppy = 24.09: rows above it (and all their subsamples) lean away from the wall.
        assert!(k.deproject([42.0, 20.25], 1.0).y < 0.0);
        assert_eq!(pixel(&f, 42, 20), ([0, 0, 0], 0));
        // Row 30 leans towards +x by (30 - 24.09) / 42.68: the wall is ~14 m away.
        let (c, d) = pixel(&f, 42, 30);
        assert_eq!(d, 0);
        assert!(c[2] > 0, "far wall still has colour");
    }
}
