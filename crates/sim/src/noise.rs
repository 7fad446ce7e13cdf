//! Sensor noise for rendered frames: the Intel RealSense D435's depth errors (disparity noise
//! growing with z², dropouts at depth discontinuities and at grazing angles, millimetre
//! quantisation) and the paper's additive Gaussian colour noise (Table 2), drawn from a
//! deterministic RNG so a seed reproduces a frame.
//!
//! Noise is drawn per block of 16 image rows from its own RNG seeded by the
//! frame seed and the block index, so blocks can be filled in parallel and the result does
//! not depend on the number of threads ([`crate::gaussian`]).

use edgetrace_optics::Intrinsics;
use nalgebra::Isometry3;

use crate::checkerboard::{Checkerboard, paint_board};
use crate::gaussian::{Gaussian, block_seed};
use crate::render::{PixelGeometry, RenderedFrame, is_behind, render, render_with_geometry};
use crate::scene::Scene;
use crate::stereo::{StereoFrame, StereoNoise, stereo_depth};

/// Rows per independently seeded noise block.
const NOISE_BLOCK_ROWS: usize = 16;

/// D435 depth noise (Intel's D400 tuning paper, FACTS.md).
///
/// * RMS depth error `z² · subpixel / (fx · baseline)`, Gaussian, added to the exact depth of
///   every valid pixel (fx of the rendering intrinsics, in pixels).
/// * Discontinuity dropout: an *occluding pixel* is one whose depth is smaller than a
///   4-neighbour's by more than max(5 % of the farther depth, 1 cm). Every pixel within
///   `discontinuity_gap_px` pixels (Chebyshev distance) of an occluding pixel and farther
///   than it by that same threshold gets no depth: a band `discontinuity_gap_px` wide on the
///   far side of every occluding edge, whatever its direction; the near surface keeps its
///   depth. 0 disables the band. (The real stereo shadow lies only to the left of near
///   objects and is as wide as the disparity difference; this fixed, symmetric band is a
///   simpler stand-in with the same effect on edge finding.)
/// * Grazing dropout: no depth where the viewing ray is more than `grazing_limit_deg` from
///   the surface normal.
/// * Quantisation: the millimetre output rounds the noisy depth.
///
/// With `stereo` set, the [`StereoNoise`] model replaces the Gaussian error, the dropout band
/// and the quantisation (`subpixel` and `discontinuity_gap_px` are then not used); the
/// baseline and the grazing dropout still apply.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthNoise {
    /// Stereo matching subpixel accuracy (pixels RMS).
    pub subpixel: f64,
    /// Stereo baseline (m).
    pub baseline_m: f64,
    /// Surfaces seen more than this far from their normal (degrees) give no depth.
    pub grazing_limit_deg: f64,
    /// Width of the dropout band on the far side of an occluding edge (pixels).
    pub discontinuity_gap_px: u32,
    /// The stereo depth model instead of the simple one (see above); None: the simple one.
    pub stereo: Option<StereoNoise>,
}

impl Default for DepthNoise {
    /// The D435: subpixel 0.08, baseline 50 mm, grazing limit 80°, a 3-pixel dropout band.
    fn default() -> Self {
        Self {
            subpixel: 0.08,
            baseline_m: 0.050,
            grazing_limit_deg: 80.0,
            discontinuity_gap_px: 3,
            stereo: None,
        }
    }
}

/// Colour noise as in the paper's Table 2: Gaussian with this mean and variance (grey levels,
/// 0..255 scale) added independently to every channel of every pixel, then rounded and
/// clamped to 0..255. A negative variance counts as 0. Before the noise, the image may be
/// blurred by a Gaussian of `blur_sigma_px` (lens and demosaicing; 0: none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorNoise {
    pub mean: f64,
    pub variance: f64,
    pub blur_sigma_px: f64,
}

impl ColorNoise {
    /// The D435's RGB camera (an OV2740 rolling-shutter sensor, 1.4 µm pixels) in an indoor
    /// cell. FACTS.md has no measured figure, so these are chosen: a temporal noise of
    /// σ = 3 grey levels (about 1 % of full scale, typical of a small-pixel CMOS sensor at
    /// moderate indoor gain) on every channel of every pixel, after a Gaussian blur of
    /// σ = 0.7 px (the lens and the Bayer demosaicing soften a sharp edge over about two
    /// pixels). No mean shift: exposure is automatic.
    pub fn d435_rgb() -> Self {
        Self {
            mean: 0.0,
            variance: 9.0,
            blur_sigma_px: 0.7,
        }
    }
}

/// Which noise [`render_noisy`] adds; `None` parts add nothing.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NoiseModel {
    pub depth: Option<DepthNoise>,
    pub color: Option<ColorNoise>,
}

impl NoiseModel {
    /// No noise: [`render_noisy`] then equals [`render`].
    pub fn none() -> Self {
        Self::default()
    }

    /// The D435's depth noise ([`DepthNoise::default`]), no colour noise.
    pub fn d435() -> Self {
        Self {
            depth: Some(DepthNoise::default()),
            color: None,
        }
    }

    /// The D435's depth as its stereo matcher makes it ([`StereoNoise::d435`]: correlated
    /// disparity noise, 1/32-pixel disparity levels, shadow bands, mixed pixels, an invalid
    /// left border and holes), baseline 50 mm and grazing limit 80° as in [`Self::d435`]; no
    /// colour noise.
    pub fn d435_stereo() -> Self {
        Self {
            depth: Some(DepthNoise {
                stereo: Some(StereoNoise::d435()),
                ..DepthNoise::default()
            }),
            color: None,
        }
    }

    /// This model with Gaussian colour noise of the given mean and variance (no blur).
    pub fn with_color(self, mean: f64, variance: f64) -> Self {
        self.with_color_noise(ColorNoise {
            mean,
            variance,
            blur_sigma_px: 0.0,
        })
    }

    /// This model with the given colour noise.
    pub fn with_color_noise(self, color: ColorNoise) -> Self {
        Self {
            color: Some(color),
            ..self
        }
    }
}

/// Like `render`, with noise drawn from a deterministic RNG seeded by `seed` (same seed, same
/// frame).
pub fn render_noisy(
    scene: &Scene,
    intrinsics: &Intrinsics,
    t_world_camera: &Isometry3<f64>,
    noise: &NoiseModel,
    seed: u64,
) -> RenderedFrame {
    render_noisy_with_board(scene, None, intrinsics, t_world_camera, noise, seed)
}

/// Like [`render_noisy`], with a checkerboard target standing in the world at T_world_board
/// (when given): painted over the scene wherever it is nearer, before the noise is added, so
/// its image and depth get the same noise as the scene's.
pub fn render_noisy_with_board(
    scene: &Scene,
    board: Option<(&Checkerboard, &Isometry3<f64>)>,
    intrinsics: &Intrinsics,
    t_world_camera: &Isometry3<f64>,
    noise: &NoiseModel,
    seed: u64,
) -> RenderedFrame {
    let (mut frame, mut geometry) = match noise.depth {
        Some(_) => render_with_geometry(scene, intrinsics, t_world_camera),
        None => (render(scene, intrinsics, t_world_camera), Vec::new()),
    };
    if let Some((board, t_world_board)) = board {
        let geometry = (!geometry.is_empty()).then_some(geometry.as_mut_slice());
        let t_board_camera = t_world_board.inverse() * t_world_camera;
        paint_board(board, &mut frame, geometry, intrinsics, &t_board_camera);
    }
    add_noise(&mut frame, &geometry, intrinsics.fx, noise, seed);
    frame
}

/// Blurs row-major RGB8 by a separable Gaussian of `sigma` pixels (kernel cut at 3 σ; edges
/// repeat the border pixel).
fn blur(rgb: &mut [u8], width: usize, sigma: f64) {
    let height = rgb.len() / (3 * width);
    let radius = (3.0 * sigma).ceil() as isize;
    let mut kernel: Vec<f64> = (-radius..=radius)
        .map(|k| (-0.5 * (k as f64 / sigma).powi(2)).exp())
        .collect();
    let total: f64 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= total);
    let pass = |src: &[f64], dst: &mut [f64], along_rows: bool| {
        for v in 0..height {
            for u in 0..width {
                for c in 0..3 {
                    let mut sum = 0.0;
                    for (k, weight) in kernel.iter().enumerate() {
                        let o = k as isize - radius;
                        let (su, sv) = if along_rows {
                            ((u as isize + o).clamp(0, width as isize - 1) as usize, v)
                        } else {
                            (u, (v as isize + o).clamp(0, height as isize - 1) as usize)
                        };
                        sum += weight * src[3 * (sv * width + su) + c];
                    }
                    dst[3 * (v * width + u) + c] = sum;
                }
            }
        }
    };
    let original: Vec<f64> = rgb.iter().map(|&c| f64::from(c)).collect();
    let mut across = vec![0.0; original.len()];
    pass(&original, &mut across, true);
    let mut down = vec![0.0; original.len()];
    pass(&across, &mut down, false);
    for (c, b) in rgb.iter_mut().zip(down) {
        *c = b.round().clamp(0.0, 255.0) as u8;
    }
}

/// Adds the noise to a frame rendered with `geometry` (needed only for depth noise); `fx` is
/// the focal length in pixels.
fn add_noise(
    frame: &mut RenderedFrame,
    geometry: &[PixelGeometry],
    fx: f64,
    noise: &NoiseModel,
    seed: u64,
) {
    let width = frame.width as usize;
    if width == 0 || (noise.depth.is_none() && noise.color.is_none()) {
        return;
    }
    if let Some(d) = &noise.depth
        && let Some(stereo) = &d.stereo
    {
        let input = StereoFrame {
            geometry,
            depth_mm: &frame.depth_mm,
            width,
            fx_baseline: fx * d.baseline_m,
            min_cos: d.grazing_limit_deg.to_radians().cos(),
        };
        frame.depth_mm = stereo_depth(stereo, &input, seed);
    }
    let simple_depth = noise.depth.as_ref().filter(|d| d.stereo.is_none());
    let depth = simple_depth.map(|d| DepthParams {
        sigma_per_z2: d.subpixel / (fx * d.baseline_m),
        min_cos: d.grazing_limit_deg.to_radians().cos(),
        band: discontinuity_band(
            geometry,
            width,
            frame.height as usize,
            d.discontinuity_gap_px as usize,
        ),
        geometry,
    });
    let colour = noise.color.map(|c| (c.mean, c.variance.max(0.0).sqrt()));
    if let Some(c) = noise.color
        && c.blur_sigma_px > 0.0
    {
        blur(&mut frame.color_rgb, width, c.blur_sigma_px);
    }

    let block = NOISE_BLOCK_ROWS * width;
    let blocks = frame
        .color_rgb
        .chunks_mut(block * 3)
        .zip(frame.depth_mm.chunks_mut(block))
        .enumerate();
    let next = parking_lot::Mutex::new(blocks);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let job = next.lock().next();
                    let Some((i, (rgb, mm))) = job else {
                        break;
                    };
                    let mut normal = Gaussian::new(block_seed(seed, i));
                    if let Some(d) = &depth {
                        d.apply(&mut normal, i * block, mm);
                    }
                    if let Some((mean, std)) = colour {
                        for c in rgb.iter_mut() {
                            let z = normal.draw();
                            *c = (f64::from(*c) + mean + std * z).round().clamp(0.0, 255.0) as u8;
                        }
                    }
                }
            });
        }
    });
}

/// Depth noise prepared for one frame.
struct DepthParams<'a> {
    /// RMS error divided by z² (1/m).
    sigma_per_z2: f64,
    /// Cosine of the grazing limit.
    min_cos: f64,
    /// Pixels in a discontinuity dropout band.
    band: Vec<bool>,
    geometry: &'a [PixelGeometry],
}

impl DepthParams<'_> {
    /// Noisy depths for the pixels `first..first + mm.len()`; pixels without depth stay 0.
    fn apply(&self, normal: &mut Gaussian, first: usize, mm: &mut [u16]) {
        for (k, d) in mm.iter_mut().enumerate() {
            if *d == 0 {
                continue;
            }
            let i = first + k;
            let g = &self.geometry[i];
            if self.band[i] || g.cos_incidence < self.min_cos {
                *d = 0;
                continue;
            }
            let z = g.depth_m;
            let noisy = z + self.sigma_per_z2 * z * z * normal.draw();
            *d = (noisy * 1000.0).round().clamp(1.0, 65535.0) as u16;
        }
    }
}

/// The discontinuity dropout mask (see [`DepthNoise`]), row-major.
fn discontinuity_band(
    geometry: &[PixelGeometry],
    width: usize,
    height: usize,
    gap: usize,
) -> Vec<bool> {
    let mut band = vec![false; geometry.len()];
    if gap == 0 {
        return band;
    }
    let z = |u: usize, v: usize| geometry[v * width + u].depth_m;
    // Each pair of 4-neighbours once: to the right and below.
    let mut occluders = Vec::new();
    for v in 0..height {
        let row = &geometry[v * width..(v + 1) * width];
        let below = geometry.get((v + 1) * width..(v + 2) * width);
        for u in 0..width {
            let here = row[u].depth_m;
            if let Some(right) = row.get(u + 1) {
                let there = right.depth_m;
                if is_behind(here, there) {
                    occluders.push((u, v));
                } else if is_behind(there, here) {
                    occluders.push((u + 1, v));
                }
            }
            if let Some(below) = below {
                let there = below[u].depth_m;
                if is_behind(here, there) {
                    occluders.push((u, v));
                } else if is_behind(there, here) {
                    occluders.push((u, v + 1));
                }
            }
        }
    }
    for (u, v) in occluders {
        let near = z(u, v);
        for pv in v.saturating_sub(gap)..(v + gap + 1).min(height) {
            for pu in u.saturating_sub(gap)..(u + gap + 1).min(width) {
                if is_behind(near, z(pu, pv)) {
                    band[pv * width + pu] = true;
                }
            }
        }
    }
    band
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Surface;
    use crate::scene_by_name;
    use crate::shapes::Shape;
    use nalgebra::{Matrix3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};

    /// Camera at `position` looking along world +x, image right = world -y, image down = -z.
    fn looking_along_x(position: [f64; 3]) -> Isometry3<f64> {
        let axes = Matrix3::from_columns(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
        Isometry3::from_parts(
            Translation3::from(Vector3::from(position)),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes)),
        )
    }

    /// Surfaces lit by ambient light only, so each shows exactly its albedo.
    fn flat_lit_scene(surfaces: Vec<Surface>) -> Scene {
        Scene::flat_lit("test", surfaces)
    }

    /// A plane through (x, 0, 0) whose normal is -x turned by `angle_deg` about z.
    fn plane(x: f64, angle_deg: f64) -> Surface {
        let a = angle_deg.to_radians();
        Surface {
            shape: Shape::Plane {
                point: Point3::new(x, 0.0, 0.0),
                normal: Unit::new_normalize(Vector3::new(-a.cos(), a.sin(), 0.0)),
            },
            albedo: [128.0; 3],
        }
    }

    fn depth_only(gap: u32) -> NoiseModel {
        NoiseModel {
            depth: Some(DepthNoise {
                discontinuity_gap_px: gap,
                ..DepthNoise::default()
            }),
            color: None,
        }
    }

    #[test]
    fn depth_rms_follows_the_d435_formula() {
        let k = Intrinsics::d435_848x480();
        for z in [0.5, 1.0] {
            let scene = flat_lit_scene(vec![plane(z, 0.0)]);
            let f = render_noisy(
                &scene,
                &k,
                &looking_along_x([0.0; 3]),
                &NoiseModel::d435(),
                7,
            );
            assert!(f.depth_mm.iter().all(|&d| d > 0), "flat face has dropouts");
            let sum2: f64 = f
                .depth_mm
                .iter()
                .map(|&d| (f64::from(d) - z * 1000.0).powi(2))
                .sum();
            let rms = (sum2 / f.depth_mm.len() as f64).sqrt();
            let formula = z * z * 0.08 / (k.fx * 0.050) * 1000.0;
            // Rounding to whole millimetres adds 1/12 mm² of variance.
            let quantised = (formula * formula + 1.0 / 12.0).sqrt();
            assert!(
                (rms / formula - 1.0).abs() < 0.10,
                "z {z}: {rms} vs {formula}"
            );
            assert!(
                (rms / quantised - 1.0).abs() < 0.02,
                "z {z}: {rms} vs {quantised}"
            );
        }
    }

    #[test]
    fn occluding_edge_leaves_a_band_without_depth_on_the_far_side() {
        let k = Intrinsics::d435_848x480();
        let pose = looking_along_x([0.0; 3]);
        // A box covering the image's right half (world y < 0) at 0.5 m, a wall at 1.5 m.
        let block = Surface {
            shape: Shape::oriented_box(
                &Isometry3::translation(0.55, -1.0, 0.0),
                Vector3::new(0.05, 1.0, 1.0),
            ),
            albedo: [200.0; 3],
        };
        let scene = flat_lit_scene(vec![plane(1.5, 0.0), block]);
        let f = render_noisy(&scene, &k, &pose, &depth_only(3), 1);
        let ue = k
            .project(&pose.inverse_transform_point(&Point3::new(0.5, 0.0, 0.0)))
            .unwrap()[0];
        let first_box = ue.ceil() as usize;
        let w = f.width as usize;
        for v in [10, 100, 240, 470] {
            let d = |u: usize| f.depth_mm[v * w + u];
            for u in first_box - 3..first_box {
                assert_eq!(d(u), 0, "row {v} column {u} (box from {first_box})");
            }
            assert!((1400..1600).contains(&d(first_box - 4)));
            assert!((first_box..w).all(|u| (480..520).contains(&d(u))));
            assert!((0..first_box - 3).all(|u| d(u) > 0));
        }
        // No band without the discontinuity rule.
        let f = render_noisy(&scene, &k, &pose, &depth_only(0), 1);
        assert!(f.depth_mm.iter().all(|&d| d > 0));
    }

    #[test]
    fn blur_softens_a_step_over_a_few_pixels_and_keeps_flat_grey() {
        let width = 20;
        let mut rgb: Vec<u8> = (0..width * 5)
            .flat_map(|i| [if i % width < 10 { 20 } else { 230 }; 3])
            .collect();
        blur(&mut rgb, width, ColorNoise::d435_rgb().blur_sigma_px);
        let row: Vec<u8> = (0..width).map(|u| rgb[3 * (2 * width + u)]).collect();
        assert_eq!((row[0], row[width - 1]), (20, 230), "{row:?}");
        // The edge between columns 9 and 10 is spread over the columns next to it.
        assert!(row[9] > 40 && row[10] < 210, "{row:?}");
        assert!(row[7] < 25 && row[12] > 225, "{row:?}");
        assert!(row.windows(2).all(|p| p[0] <= p[1]), "{row:?}");
    }

    #[test]
    fn grazing_faces_give_no_depth() {
        let k = Intrinsics::d435_848x480();
        let pose = looking_along_x([0.0; 3]);
        let centre_depths = |angle: f64| {
            let scene = flat_lit_scene(vec![plane(1.0, angle)]);
            let f = render_noisy(&scene, &k, &pose, &NoiseModel::d435(), 3);
            (235..246)
                .flat_map(|v| (416..427).map(move |u| (u, v)))
                .map(|(u, v)| f.depth_mm[v * 848 + u])
                .collect::<Vec<_>>()
        };
        assert!(centre_depths(85.0).iter().all(|&d| d == 0));
        assert!(centre_depths(75.0).iter().all(|&d| d > 0));
    }

    #[test]
    fn colour_noise_has_the_requested_mean_and_variance() {
        let k = Intrinsics::d435_848x480();
        let pose = looking_along_x([0.0; 3]);
        let scene = flat_lit_scene(vec![plane(1.0, 0.0)]);
        let clean = render(&scene, &k, &pose);
        assert!(clean.color_rgb.iter().all(|&c| c == 128));
        let (mean, variance) = (5.0, 16.0);
        let noisy = render_noisy(
            &scene,
            &k,
            &pose,
            &NoiseModel::none().with_color(mean, variance),
            11,
        );
        assert_eq!(noisy.depth_mm, clean.depth_mm);
        let diffs: Vec<f64> = noisy
            .color_rgb
            .iter()
            .map(|&c| f64::from(c) - 128.0)
            .collect();
        let n = diffs.len() as f64;
        let m = diffs.iter().sum::<f64>() / n;
        let var = diffs.iter().map(|d| (d - m).powi(2)).sum::<f64>() / n;
        assert!((m - mean).abs() < 0.03, "mean {m}");
        // Rounding to whole grey levels adds 1/12.
        assert!(
            (var / (variance + 1.0 / 12.0) - 1.0).abs() < 0.02,
            "variance {var}"
        );
    }

    #[test]
    fn seeds_reproduce_and_differ() {
        let scene = scene_by_name("aerostructure-600").unwrap();
        let k = Intrinsics::d435_at(212, 120);
        let pose = looking_along_x([0.2, 0.0, 0.15]);
        let model = NoiseModel::d435().with_color(2.0, 9.0);
        let a = render_noisy(&scene, &k, &pose, &model, 42);
        let b = render_noisy(&scene, &k, &pose, &model, 42);
        let c = render_noisy(&scene, &k, &pose, &model, 43);
        assert_eq!(a, b);
        assert_ne!(a.color_rgb, c.color_rgb);
        assert_ne!(a.depth_mm, c.depth_mm);
    }

    #[test]
    fn no_noise_is_the_plain_render() {
        let scene = scene_by_name("aerostructure-600").unwrap();
        let k = Intrinsics::d435_at(212, 120);
        let pose = looking_along_x([0.2, 0.0, 0.15]);
        let plain = render(&scene, &k, &pose);
        assert_eq!(
            render_noisy(&scene, &k, &pose, &NoiseModel::none(), 5),
            plain
        );
        let zero = NoiseModel::none().with_color(0.0, 0.0);
        assert_eq!(render_noisy(&scene, &k, &pose, &zero, 5), plain);
    }

    /// Prints how long the noise takes on a full-resolution frame (`cargo test --release -p
    /// edgetrace-sim noise_overhead -- --ignored --nocapture`): the best of 20 runs each of
    /// the plain render, the render with geometry, and adding D435 depth plus colour noise.
    #[test]
    #[ignore = "timing, run by hand"]
    fn noise_overhead() {
        let scene = scene_by_name("aerostructure-600").unwrap();
        let k = Intrinsics::d435_848x480();
        let pose = looking_along_x([0.2, 0.0, 0.15]);
        let model = NoiseModel::d435().with_color(5.0, 16.0);
        let best = |f: &mut dyn FnMut() -> std::time::Duration| {
            (0..20)
                .map(|_| f().as_secs_f64() * 1000.0)
                .fold(f64::INFINITY, f64::min)
        };
        let timed = |f: &mut dyn FnMut()| {
            let t = std::time::Instant::now();
            f();
            t.elapsed()
        };
        let plain = best(&mut || timed(&mut || drop(render(&scene, &k, &pose))));
        let with_geometry =
            best(&mut || timed(&mut || drop(render_with_geometry(&scene, &k, &pose))));
        let (frame, geometry) = render_with_geometry(&scene, &k, &pose);
        let noise = best(&mut || {
            let mut f = frame.clone();
            timed(&mut || add_noise(&mut f, &geometry, k.fx, &model, 1))
        });
        println!(
            "render {plain:.2} ms, with geometry {with_geometry:.2} ms, adding noise {noise:.2} ms"
        );
    }

    /// Prints how long the stereo depth model takes against the simple one on a 640x480 frame
    /// of the office scene (`cargo test --release -p edgetrace-sim stereo_noise_overhead --
    /// --ignored --nocapture`): the best of 20 runs of adding each model's depth noise.
    #[test]
    #[ignore = "timing, run by hand"]
    fn stereo_noise_overhead() {
        let scene = crate::office::office_scene();
        let k = Intrinsics::d435_at(640, 480);
        let pose = crate::office::office_camera();
        let (frame, geometry) = render_with_geometry(&scene, &k, &pose);
        let cost = |model: &NoiseModel| {
            (0..20)
                .map(|_| {
                    let mut f = frame.clone();
                    let t = std::time::Instant::now();
                    add_noise(&mut f, &geometry, k.fx, model, 1);
                    t.elapsed().as_secs_f64() * 1000.0
                })
                .fold(f64::INFINITY, f64::min)
        };
        let (simple, stereo) = (cost(&NoiseModel::d435()), cost(&NoiseModel::d435_stereo()));
        println!(
            "d435 {simple:.2} ms, d435_stereo {stereo:.2} ms ({:.2}x)",
            stereo / simple
        );
    }
}
