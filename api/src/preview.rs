//! Camera preview thumbnails: a raw frame to a small RGB PNG.
//!
//! A full frame is 2668 x 4096; demosaicing all of it for a 256-pixel
//! thumbnail would be wasteful, so the mosaic is first binned by whole 2 x 2
//! cells (each colour averaged with its own kind, which keeps the Bayer
//! pattern), then demosaiced bilinearly, then box-filtered to the width.

use lightstage_dataset::demosaic::{DemosaicError, Method, demosaic};
use lightstage_schemas::PixelFormat;

use crate::service::PreviewFrame;

/// A PNG thumbnail.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Thumbnail {
    pub width: u32,
    pub height: u32,
    pub png: Vec<u8>,
}

#[derive(Debug, thiserror::Error)]
pub enum PreviewError {
    #[error("camera {camera}: unknown pixel format {name:?}")]
    UnknownFormat { camera: u32, name: String },
    #[error(
        "camera {camera}: frame holds {got} bytes, {width} x {height} {format:?} needs {expected}"
    )]
    Size {
        camera: u32,
        got: usize,
        width: u32,
        height: u32,
        format: PixelFormat,
        expected: usize,
    },
    #[error("camera {camera}: {source}")]
    Demosaic {
        camera: u32,
        #[source]
        source: DemosaicError,
    },
    #[error("PNG encoding: {0}")]
    Png(#[from] png::EncodingError),
}

/// The format named by its PFNC name (`BayerRG8`), as the schemas spell it.
pub fn pixel_format(name: &str) -> Option<PixelFormat> {
    serde_json::from_value(serde_json::Value::String(name.to_owned())).ok()
}

/// Makes a thumbnail at most `max_width` wide (and never wider than the
/// frame), keeping the frame's aspect ratio.
pub fn thumbnail(frame: &PreviewFrame, max_width: u32) -> Result<Thumbnail, PreviewError> {
    let camera = frame.camera;
    let format = pixel_format(&frame.pixel_format).ok_or_else(|| PreviewError::UnknownFormat {
        camera,
        name: frame.pixel_format.clone(),
    })?;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let expected = w * h * format.bytes_per_pixel();
    if frame.pixels.len() != expected || w == 0 || h == 0 {
        return Err(PreviewError::Size {
            camera,
            got: frame.pixels.len(),
            width: frame.width,
            height: frame.height,
            format,
            expected,
        });
    }
    let out_w = (max_width.max(1) as usize).min(w);
    let (rgb, sw, sh) = match format {
        PixelFormat::RGB8 => (
            frame
                .pixels
                .chunks_exact(3)
                .map(|p| [f32::from(p[0]), f32::from(p[1]), f32::from(p[2])])
                .collect(),
            w,
            h,
        ),
        PixelFormat::Mono8 => (
            frame.pixels.iter().map(|&v| [f32::from(v); 3]).collect(),
            w,
            h,
        ),
        _ => {
            if w < 2 || h < 2 {
                return Err(PreviewError::Demosaic {
                    camera,
                    source: DemosaicError::TooSmall {
                        width: w,
                        height: h,
                    },
                });
            }
            // Bin so that the mosaic stays at least twice the thumbnail's
            // width: the box filter then has at least two samples a pixel.
            let bin = (w / (2 * out_w)).max(1);
            let (raw, bw, bh) = bin_mosaic(&frame.pixels, w, h, bin);
            let rgb = demosaic(&raw, bw, bh, format, Method::Bilinear)
                .map_err(|source| PreviewError::Demosaic { camera, source })?;
            (rgb, bw, bh)
        }
    };
    let out_w = out_w.min(sw);
    let out_h = ((h as f64 * out_w as f64 / w as f64).round() as usize).clamp(1, sh);
    let pixels = box_resize(&rgb, sw, sh, out_w, out_h);
    let png = encode_png(&pixels, out_w as u32, out_h as u32)?;
    Ok(Thumbnail {
        width: out_w as u32,
        height: out_h as u32,
        png,
    })
}

/// Averages `bin x bin` blocks of 2 x 2 cells, colour by colour. The
/// result is a mosaic with the same pattern, `2 * floor(w / 2 / bin)` wide;
/// the few columns and rows past the last whole block are dropped.
fn bin_mosaic(raw: &[u8], w: usize, h: usize, bin: usize) -> (Vec<f32>, usize, usize) {
    let (cells_x, cells_y) = ((w / 2 / bin).max(1), (h / 2 / bin).max(1));
    let (bw, bh) = (2 * cells_x, 2 * cells_y);
    let scale = 1.0 / (bin * bin) as f32;
    let mut out = vec![0.0f32; bw * bh];
    for cy in 0..cells_y {
        for cx in 0..cells_x {
            for i in 0..2 {
                for j in 0..2 {
                    let mut sum = 0u32;
                    for ky in 0..bin {
                        let row = 2 * (cy * bin + ky) + i;
                        let start = row * w + 2 * cx * bin + j;
                        sum += raw[start..]
                            .iter()
                            .step_by(2)
                            .take(bin)
                            .map(|&v| u32::from(v))
                            .sum::<u32>();
                    }
                    out[(2 * cy + i) * bw + 2 * cx + j] = sum as f32 * scale;
                }
            }
        }
    }
    (out, bw, bh)
}

/// Box filter: each output pixel is the mean of the source pixels it
/// covers (at least one).
fn box_resize(src: &[[f32; 3]], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<u8> {
    let span = |i: usize, s: usize, d: usize| {
        let a = i * s / d;
        (a, ((i + 1) * s / d).max(a + 1).min(s))
    };
    let mut out = Vec::with_capacity(dw * dh * 3);
    for y in 0..dh {
        let (y0, y1) = span(y, sh, dh);
        for x in 0..dw {
            let (x0, x1) = span(x, sw, dw);
            let mut sum = [0.0f32; 3];
            for row in src[y0 * sw..y1 * sw].chunks_exact(sw) {
                for px in &row[x0..x1] {
                    for c in 0..3 {
                        sum[c] += px[c];
                    }
                }
            }
            let n = ((y1 - y0) * (x1 - x0)) as f32;
            out.extend(sum.map(|v| (v / n).round().clamp(0.0, 255.0) as u8));
        }
    }
    out
}

fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, png::EncodingError> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_dataset::demosaic::mosaic;

    /// A frame whose left half is `left` and right half `right`, mosaiced.
    fn split_frame(
        w: usize,
        h: usize,
        format: PixelFormat,
        left: [f32; 3],
        right: [f32; 3],
    ) -> PreviewFrame {
        let rgb: Vec<[f32; 3]> = (0..w * h)
            .map(|i| if i % w < w / 2 { left } else { right })
            .collect();
        let raw = mosaic(&rgb, w, h, format).unwrap();
        PreviewFrame {
            camera: 7,
            frame: 1,
            width: w as u32,
            height: h as u32,
            pixel_format: format!("{format:?}"),
            pixels: raw.iter().map(|&v| v as u8).collect(),
        }
    }

    fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    #[test]
    fn every_bayer_pattern_keeps_its_colours_and_sides() {
        let (red, blue) = ([200.0, 40.0, 10.0], [10.0, 60.0, 220.0]);
        for format in [
            PixelFormat::BayerRG8,
            PixelFormat::BayerGR8,
            PixelFormat::BayerGB8,
            PixelFormat::BayerBG8,
        ] {
            let frame = split_frame(96, 64, format, red, blue);
            let t = thumbnail(&frame, 24).unwrap();
            let (w, h, px) = decode(&t.png);
            assert_eq!((w, h, t.width, t.height), (24, 16, 24, 16), "{format:?}");
            let at = |x: usize, y: usize| &px[(y * 24 + x) * 3..(y * 24 + x) * 3 + 3];
            // Away from the seam, where bilinear mixes the halves.
            assert_eq!(at(2, 8), &[200, 40, 10], "{format:?} left");
            assert_eq!(at(21, 8), &[10, 60, 220], "{format:?} right");
        }
    }

    #[test]
    fn a_full_size_frame_keeps_its_aspect_ratio() {
        let frame = PreviewFrame {
            camera: 0,
            frame: 0,
            width: 2668,
            height: 4096,
            pixel_format: "BayerRG8".into(),
            pixels: vec![128; 2668 * 4096],
        };
        let t = thumbnail(&frame, 256).unwrap();
        assert_eq!((t.width, t.height), (256, 393));
        let (_, _, px) = decode(&t.png);
        assert!(px.iter().all(|&v| v == 128));
    }

    #[test]
    fn never_wider_than_the_frame_and_mono_and_rgb_pass_through() {
        let mono = PreviewFrame {
            camera: 1,
            frame: 0,
            width: 10,
            height: 6,
            pixel_format: "Mono8".into(),
            pixels: (0..60).collect(),
        };
        let t = thumbnail(&mono, 1000).unwrap();
        let (w, h, px) = decode(&t.png);
        assert_eq!((w, h), (10, 6));
        assert_eq!(&px[..6], &[0, 0, 0, 1, 1, 1]);
        let rgb = PreviewFrame {
            pixel_format: "RGB8".into(),
            pixels: vec![9; 180],
            ..mono
        };
        assert_eq!(decode(&thumbnail(&rgb, 5).unwrap().png).0, 5);
    }

    #[test]
    fn bad_frames_are_errors_not_panics() {
        let frame = PreviewFrame {
            camera: 3,
            frame: 0,
            width: 4,
            height: 4,
            pixel_format: "BayerRG8".into(),
            pixels: vec![0; 15],
        };
        assert!(matches!(
            thumbnail(&frame, 2),
            Err(PreviewError::Size { expected: 16, .. })
        ));
        let odd = PreviewFrame {
            pixel_format: "YUV422".into(),
            pixels: vec![0; 16],
            ..frame.clone()
        };
        assert!(matches!(
            thumbnail(&odd, 2),
            Err(PreviewError::UnknownFormat { .. })
        ));
        let thin = PreviewFrame {
            width: 1,
            height: 16,
            pixels: vec![0; 16],
            ..frame
        };
        assert!(matches!(
            thumbnail(&thin, 2),
            Err(PreviewError::Demosaic { .. })
        ));
        let empty = PreviewFrame {
            width: 0,
            height: 0,
            pixels: vec![],
            ..thin
        };
        assert!(thumbnail(&empty, 2).is_err());
    }
}
