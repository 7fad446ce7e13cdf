//! The dashboard's camera snapshot: one colour frame of a cell as a PNG with the edge the
//! detector found in that frame drawn over it (a polyline through its ordered pixels). Pure
//! logic; fetching the frame and edge off the bus is in [`crate::dashboard`].

use edgetrace_proto::v1::{EdgeObservation, RgbdFrame};
use thiserror::Error;

/// Colour of the drawn edge: magenta, which the simulated scenes and real parts rarely show.
pub const EDGE_RGB: [u8; 3] = [255, 0, 255];
/// Half the drawn line's width, pixels.
const LINE_RADIUS: i64 = 1;

#[derive(Debug, Error, PartialEq)]
pub enum SnapshotError {
    #[error("the frame is {width}x{height} but carries {bytes} colour bytes (expected {expected})")]
    BadFrame {
        width: u32,
        height: u32,
        bytes: usize,
        expected: usize,
    },
    #[error("the frame is empty (0 pixels)")]
    Empty,
    #[error("encoding the PNG: {0}")]
    Encode(String),
}

/// The frame's colour image with `edge`'s pixels joined by a line, encoded as an RGB8 PNG.
/// Edge pixels outside the image are clipped, not an error.
pub fn render_png(
    frame: &RgbdFrame,
    edge: Option<&EdgeObservation>,
) -> Result<Vec<u8>, SnapshotError> {
    let (width, height) = (frame.width, frame.height);
    if width == 0 || height == 0 {
        return Err(SnapshotError::Empty);
    }
    let expected = width as usize * height as usize * 3;
    if frame.color_rgb8.len() != expected {
        return Err(SnapshotError::BadFrame {
            width,
            height,
            bytes: frame.color_rgb8.len(),
            expected,
        });
    }
    let mut rgb = frame.color_rgb8.to_vec();
    if let Some(edge) = edge {
        let pixels: Vec<(i64, i64)> = edge
            .pixels
            .iter()
            .map(|p| (i64::from(p.u), i64::from(p.v)))
            .collect();
        draw_polyline(&mut rgb, width, height, &pixels, EDGE_RGB);
    }
    encode(&rgb, width, height)
}

/// Draws straight segments between consecutive points (a single point is drawn as a dot).
fn draw_polyline(rgb: &mut [u8], width: u32, height: u32, points: &[(i64, i64)], colour: [u8; 3]) {
    let mut plot = |x: i64, y: i64| {
        for dy in -LINE_RADIUS..=LINE_RADIUS {
            for dx in -LINE_RADIUS..=LINE_RADIUS {
                let (px, py) = (x + dx, y + dy);
                if px >= 0 && py >= 0 && px < i64::from(width) && py < i64::from(height) {
                    let i = (py as usize * width as usize + px as usize) * 3;
                    rgb[i..i + 3].copy_from_slice(&colour);
                }
            }
        }
    };
    match points {
        [] => {}
        [only] => plot(only.0, only.1),
        _ => {
            for pair in points.windows(2) {
                let ((x0, y0), (x1, y1)) = (pair[0], pair[1]);
                let steps = (x1 - x0).abs().max((y1 - y0).abs()).max(1);
                for s in 0..=steps {
                    plot(x0 + (x1 - x0) * s / steps, y0 + (y1 - y0) * s / steps);
                }
            }
        }
    }
}

fn encode(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, SnapshotError> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder
        .write_header()
        .map_err(|e| SnapshotError::Encode(e.to_string()))?;
    writer
        .write_image_data(rgb)
        .map_err(|e| SnapshotError::Encode(e.to_string()))?;
    writer
        .finish()
        .map_err(|e| SnapshotError::Encode(e.to_string()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_proto::v1::Pixel;

    fn grey_frame(width: u32, height: u32) -> RgbdFrame {
        RgbdFrame {
            width,
            height,
            color_rgb8: vec![100; (width * height * 3) as usize].into(),
            ..Default::default()
        }
    }

    fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    fn at(rgb: &[u8], width: u32, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * width + x) * 3) as usize;
        [rgb[i], rgb[i + 1], rgb[i + 2]]
    }

    #[test]
    fn the_edge_is_drawn_through_its_pixels_and_nothing_else_changes() {
        let frame = grey_frame(40, 30);
        // A diagonal and then a vertical segment, the last point off the image (clipped).
        let edge = EdgeObservation {
            pixels: [(5, 5), (15, 15), (15, 40)]
                .iter()
                .map(|&(u, v)| Pixel { u, v })
                .collect(),
            ..Default::default()
        };
        let (w, h, rgb) = decode(&render_png(&frame, Some(&edge)).unwrap());
        assert_eq!((w, h), (40, 30));
        for (x, y) in [(5, 5), (10, 10), (15, 15), (15, 22), (15, 29)] {
            assert_eq!(at(&rgb, w, x, y), EDGE_RGB, "({x}, {y})");
        }
        for (x, y) in [(0, 0), (20, 10), (5, 15), (30, 29)] {
            assert_eq!(at(&rgb, w, x, y), [100; 3], "({x}, {y})");
        }
        // Without an edge the image comes back as it was.
        let (_, _, plain) = decode(&render_png(&frame, None).unwrap());
        assert_eq!(plain, frame.color_rgb8);
    }

    #[test]
    fn a_frame_whose_bytes_do_not_match_its_size_is_refused() {
        let mut frame = grey_frame(4, 3);
        frame.color_rgb8.truncate(frame.color_rgb8.len() - 1);
        assert_eq!(
            render_png(&frame, None),
            Err(SnapshotError::BadFrame {
                width: 4,
                height: 3,
                bytes: 35,
                expected: 36
            })
        );
        assert_eq!(
            render_png(&grey_frame(0, 3), None),
            Err(SnapshotError::Empty)
        );
    }
}
