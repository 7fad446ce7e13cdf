//! `detect_acute` end to end (OpenCV Canny included) on synthetic RGB-D frames with known edges.

use edgetrace_detect::{DetectError, DetectorConfig, ImageView, detect_acute};
use edgetrace_optics::Intrinsics;

const W: u32 = 848;
const H: u32 = 480;
const FG_DEPTH: u16 = 500;
const BG_DEPTH: u16 = 1500;

/// A frame where `inside(u, v)` is a bright foreground face at 0.5 m on a dark background at
/// 1.5 m.
struct Frame {
    color: Vec<u8>,
    depth: Vec<u16>,
}

impl Frame {
    fn new(inside: impl Fn(f64, f64) -> bool) -> Self {
        let mut color = Vec::with_capacity((W * H * 3) as usize);
        let mut depth = Vec::with_capacity((W * H) as usize);
        for v in 0..H {
            for u in 0..W {
                let fg = inside(u as f64, v as f64);
                let (grey, d) = if fg { (200, FG_DEPTH) } else { (40, BG_DEPTH) };
                color.extend_from_slice(&[grey, grey, grey]);
                depth.push(d);
            }
        }
        Self { color, depth }
    }

    fn view(&self) -> ImageView<'_> {
        ImageView {
            width: W,
            height: H,
            color_rgb: &self.color,
            depth: &self.depth,
            depth_scale_m: 0.001,
        }
    }

    fn detect(&self) -> Result<edgetrace_detect::AcuteEdge, DetectError> {
        detect_acute(
            &self.view(),
            &Intrinsics::d435_848x480(),
            &DetectorConfig::default(),
        )
    }
}

fn assert_left_to_right(pixels: &[[u32; 2]]) {
    for w in pixels.windows(2) {
        assert!(w[1][0] >= w[0][0], "not ordered left to right at {w:?}");
    }
}

/// Every pixel lies within `tol` rows of the boundary `v = f(u)` (the boundary between rows
/// `floor` and `ceil`, so the edge pixel may be on either side).
fn assert_on_curve(pixels: &[[u32; 2]], f: impl Fn(f64) -> f64, tol: f64) {
    for p in pixels {
        let expected = f(p[0] as f64) - 0.5;
        assert!(
            (p[1] as f64 - expected).abs() <= tol,
            "pixel {p:?} is off the boundary (expected row {expected:.1})"
        );
    }
}

#[test]
fn horizontal_step_edge_spans_the_width() {
    let frame = Frame::new(|_, v| v >= 240.0);
    let edge = frame.detect().unwrap();
    assert!(edge.pixels.len() >= 840, "{}", edge.pixels.len());
    assert!(edge.pixels[0][0] <= 2, "{:?}", edge.pixels[0]);
    assert!(edge.pixels.last().unwrap()[0] >= W - 3);
    assert_left_to_right(&edge.pixels);
    assert_on_curve(&edge.pixels, |_| 240.0, 1.5);
    assert!(edge.starts_at_border && edge.ends_at_border);
    assert_eq!(edge.dropped_pixels, 0);
    // Median: 240 dark rows and 240 bright rows -> (40 + 200) / 2 = 120.
    let (lo, hi) = edge.canny_thresholds;
    assert!((lo - 0.67 * 120.0).abs() < 1e-9 && (hi - 1.33 * 120.0).abs() < 1e-9);
    // Every point is on the foreground face at 0.5 m and projects back to its pixel.
    let intr = Intrinsics::d435_848x480();
    assert_eq!(edge.points_camera.len(), edge.pixels.len());
    for (p, px) in edge.points_camera.iter().zip(&edge.pixels) {
        assert!((p.z - 0.5).abs() < 1e-9, "{p:?}");
        let x_expected = (px[0] as f64 - intr.ppx) / intr.fx * 0.5;
        assert!((p.x - x_expected).abs() < 1e-9);
        let back = intr.project(p).unwrap();
        assert!((back[0] - px[0] as f64).abs() < 1e-6 && (back[1] - px[1] as f64).abs() < 1e-6);
    }
}

#[test]
fn sloped_edge_is_followed() {
    let f = |u: f64| 330.0 - 0.25 * u;
    let frame = Frame::new(move |u, v| v >= f(u));
    let edge = frame.detect().unwrap();
    assert!(edge.pixels[0][0] <= 2);
    assert!(edge.pixels.last().unwrap()[0] >= W - 3);
    assert_left_to_right(&edge.pixels);
    assert_on_curve(&edge.pixels, f, 1.5);
}

#[test]
fn sine_edge_is_followed() {
    let f = |u: f64| 240.0 + 60.0 * (u * std::f64::consts::TAU / 424.0).sin();
    let frame = Frame::new(move |u, v| v >= f(u));
    let edge = frame.detect().unwrap();
    assert!(edge.pixels[0][0] <= 2);
    assert!(edge.pixels.last().unwrap()[0] >= W - 3);
    assert_left_to_right(&edge.pixels);
    assert_on_curve(&edge.pixels, f, 1.5);
    assert!(edge.points_camera.iter().all(|p| (p.z - 0.5).abs() < 1e-9));
}

#[test]
fn rectangle_in_view_gives_its_top_edge_up_to_the_corner() {
    let frame = Frame::new(|u, v| (200.0..600.0).contains(&u) && (150.0..350.0).contains(&v));
    let edge = frame.detect().unwrap();
    let (first, last) = (edge.pixels[0], *edge.pixels.last().unwrap());
    assert!(
        first[0].abs_diff(200) <= 2 && first[1].abs_diff(150) <= 2,
        "{first:?}"
    );
    assert!(
        last[0].abs_diff(599) <= 2 && last[1].abs_diff(150) <= 2,
        "{last:?}"
    );
    assert_left_to_right(&edge.pixels);
    // Canny rounds the corners by a few pixels; in between, the top row.
    assert_on_curve(&edge.pixels, |_| 150.0, 3.0);
    let n = edge.pixels.len();
    assert!(n >= 390, "{n}");
    assert_on_curve(&edge.pixels[4..n - 4], |_| 150.0, 1.5);
    assert!(!edge.starts_at_border && !edge.ends_at_border);
}

#[test]
fn side_rising_from_the_bottom_border_is_skipped() {
    // A workpiece rising out of the bottom border: tilted left side from (100, 480) up to the
    // corner (130, 300), top edge to (700, 280), right side back down to (720, 480).
    let lerp = |a: [f64; 2], b: [f64; 2], v: f64| a[0] + (v - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
    let top = |u: f64| 300.0 + (u - 130.0) * (280.0 - 300.0) / (700.0 - 130.0);
    let frame = Frame::new(move |u, v| {
        u >= lerp([100.0, 480.0], [130.0, 300.0], v)
            && u <= lerp([720.0, 480.0], [700.0, 280.0], v)
            && v >= top(u)
    });
    let edge = frame.detect().unwrap();
    let (first, last) = (edge.pixels[0], *edge.pixels.last().unwrap());
    assert!(
        first[0].abs_diff(130) <= 3 && first[1].abs_diff(300) <= 3,
        "{first:?}"
    );
    assert!(
        last[0].abs_diff(700) <= 3 && last[1].abs_diff(280) <= 3,
        "{last:?}"
    );
    assert_left_to_right(&edge.pixels);
    assert_on_curve(&edge.pixels, top, 1.5);
    assert!(!edge.starts_at_border && !edge.ends_at_border);
}

#[test]
fn uniform_image_has_no_edge() {
    let frame = Frame::new(|_, _| false);
    assert!(matches!(frame.detect(), Err(DetectError::NoEdge)));
}

#[test]
fn depth_holes_on_the_edge() {
    let mut frame = Frame::new(|_, v| v >= 240.0);
    // A small hole right on the edge: the window still finds the foreground.
    for v in 238..243 {
        for u in 100..105 {
            frame.depth[(v * W + u) as usize] = 0;
        }
    }
    // A big hole: no valid depth within 3 px of the edge for u in 403..=496.
    for v in 200..280 {
        for u in 400..500 {
            frame.depth[(v * W + u) as usize] = 0;
        }
    }
    let edge = frame.detect().unwrap();
    assert_eq!(edge.dropped_pixels, 94, "dropped");
    assert!(edge.pixels.iter().all(|p| !(403..=496).contains(&p[0])));
    assert!(edge.pixels.iter().any(|p| (100..105).contains(&p[0])));
    assert!(edge.points_camera.iter().all(|p| (p.z - 0.5).abs() < 1e-9));
}

#[test]
fn an_edge_in_the_invalid_left_band_does_not_start_the_trace() {
    // The D435 leaves no depth along its left border. An edge seen only there (a bright
    // stripe) could be anything; the workpiece's edge (row 240) starts where depth does and
    // runs on into the band, out of sight.
    let mut frame = Frame::new(|u, v| v >= 240.0 || (u < 90.0 && (100.0..110.0).contains(&v)));
    for v in 0..H {
        for u in 0..100 {
            frame.depth[(v * W + u) as usize] = 0;
        }
    }
    let edge = frame.detect().unwrap();
    assert_on_curve(&edge.pixels, |_| 240.0, 1.5);
    assert!(edge.pixels[0][0] <= 100, "{:?}", edge.pixels[0]);
    assert!(edge.starts_at_border, "the band reaches the border");
    assert!(edge.ends_at_border);
}

#[test]
fn bad_frames_name_the_problem() {
    let frame = Frame::new(|_, v| v >= 240.0);
    let cfg = DetectorConfig::default();
    let intr = Intrinsics::d435_848x480();
    let bad = |view: ImageView, intr: &Intrinsics| match detect_acute(&view, intr, &cfg) {
        Err(DetectError::BadFrame(msg)) => msg,
        other => panic!("expected BadFrame, got {other:?}"),
    };
    let short = ImageView {
        color_rgb: &frame.color[..100],
        ..frame.view()
    };
    assert!(bad(short, &intr).contains("colour buffer"));
    let short = ImageView {
        depth: &frame.depth[..100],
        ..frame.view()
    };
    assert!(bad(short, &intr).contains("depth buffer"));
    let empty = ImageView {
        width: 0,
        height: 0,
        color_rgb: &[],
        depth: &[],
        depth_scale_m: 0.001,
    };
    assert!(bad(empty, &intr).contains("empty"));
    let msg = bad(frame.view(), &Intrinsics::d435_at(640, 480));
    assert!(msg.contains("848x480") && msg.contains("640x480"), "{msg}");
    let scale = ImageView {
        depth_scale_m: -1.0,
        ..frame.view()
    };
    assert!(bad(scale, &intr).contains("depth_scale_m"));
}

/// A box seen from above and to the left: its front face (grey 200) in rows 250..400 at
/// 0.5 m, its top face (grey 150) above, a parallelogram leaning right (0.2 px per row) up to row 150 and
/// receding to 0.7 m, continuous in depth with the front face across the crease at row 250;
/// the background (grey 40) at 1.5 m.
fn box_with_top_face() -> (Vec<u8>, Vec<u16>) {
    let mut color = Vec::with_capacity((W * H * 3) as usize);
    let mut depth = Vec::with_capacity((W * H) as usize);
    for v in 0..H {
        for u in 0..W {
            let (u, vf) = (u as f64, v as f64);
            let front = (200.0..650.0).contains(&u) && (250.0..400.0).contains(&vf);
            let shift = (250.0 - vf) * 0.2;
            let top = (150.0..250.0).contains(&vf) && (200.0 + shift..650.0 + shift).contains(&u);
            let (grey, d) = if front {
                (200, 500.0)
            } else if top {
                (150, 500.0 + (250.0 - vf) * 2.0)
            } else {
                (40, 1500.0)
            };
            color.extend_from_slice(&[grey, grey, grey]);
            depth.push(d as u16);
        }
    }
    (color, depth)
}

#[test]
fn silhouette_cue_traces_the_outline_not_the_crease() {
    let (color, depth) = box_with_top_face();
    let view = ImageView {
        width: W,
        height: H,
        color_rgb: &color,
        depth: &depth,
        depth_scale_m: 0.001,
    };
    let intr = Intrinsics::d435_848x480();
    let with_cue = DetectorConfig {
        silhouette_only: true,
        ..Default::default()
    };
    let edge = detect_acute(&view, &intr, &with_cue).unwrap();
    // The outline: up the top face's leaning left side (Canny rounds its corner with the top
    // edge, so the trace may turn there without a corner stop), then along the top edge.
    let last = *edge.pixels.last().unwrap();
    assert!(
        last[0].abs_diff(669) <= 3 && last[1].abs_diff(150) <= 3,
        "{last:?}"
    );
    assert_left_to_right(&edge.pixels);
    let top: Vec<[u32; 2]> = edge
        .pixels
        .iter()
        .filter(|p| (230..660).contains(&p[0]))
        .copied()
        .collect();
    assert!(top.len() >= 420, "{}", top.len());
    assert_on_curve(&top, |_| 150.0, 1.5);
    let side = |u: f64| 250.0 - (u - 200.0) * 5.0;
    let leaning: Vec<[u32; 2]> = edge.pixels.iter().filter(|p| p[0] < 218).copied().collect();
    assert_on_curve(&leaning, side, 3.0);
    assert!(
        edge.pixels.iter().all(|p| p[1] < 245 || p[0] < 205),
        "crease traced"
    );
    assert!(
        edge.points_camera
            .iter()
            .zip(&edge.pixels)
            .filter(|(_, px)| px[0] >= 230)
            .all(|(p, _)| (p.z - 0.7).abs() < 0.01)
    );
}
