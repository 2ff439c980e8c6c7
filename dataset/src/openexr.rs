//! OpenEXR in memory, through the `exr` crate: reading images of any
//! compression and sample type (env maps from Poly Haven are ZIP or PIZ
//! half floats; the simulator writes uncompressed floats), and writing
//! linear float images for the export.
//!
//! Every read checks the header before the crate sizes anything from it:
//! the `exr` crate reads the header and the offset tables incrementally,
//! but then allocates the whole layer from the header's `dataWindow`, so a
//! 100-byte file claiming 20000 x 20000 pixels would reserve gigabytes.
//! [`check_header`] refuses a data window beyond [`MAX_SIDE`] or
//! [`MAX_PIXELS`], a layer without channels, and pixel data larger than the
//! file could hold under its compression ([`max_expansion`]).

use std::io::Cursor;

use exr::compression::Compression;
use exr::meta::MetaData;
use exr::meta::header::Header;
use exr::prelude::{
    Encoding, Image, ReadChannels, ReadLayers, SpecificChannels, WritableImage, read,
};

/// Widest and tallest data window read (a 32k env map is 32768 x 16384).
pub const MAX_SIDE: u64 = 32_768;
/// Most pixels per layer: 2^28, the HDR reader's limit too.
pub const MAX_PIXELS: u64 = 1 << 28;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OpenExrError {
    #[error("OpenEXR: {0}")]
    Decode(String),
    #[error("OpenEXR: cannot encode: {0}")]
    Encode(String),
    #[error("OpenEXR image {width} x {height}: both sides must be >= 1")]
    Empty { width: usize, height: usize },
    #[error("{got} pixels for {width} x {height}")]
    Size {
        got: usize,
        width: usize,
        height: usize,
    },
    /// A header value beyond what the reader accepts, checked before any
    /// allocation sized by it.
    #[error("OpenEXR layer {layer}: `{field}` is {found}, the limit is {limit}")]
    Limit {
        layer: usize,
        field: &'static str,
        found: u64,
        limit: String,
    },
}

/// An image as channels by name, each `width * height` samples row-major
/// (top row first), converted to f32 whatever the file's sample type.
#[derive(Debug, Clone, PartialEq)]
pub struct ExrChannels {
    pub width: usize,
    pub height: usize,
    pub channels: Vec<(String, Vec<f32>)>,
}

impl ExrChannels {
    pub fn channel(&self, name: &str) -> Option<&[f32]> {
        self.channels
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_slice())
    }
}

/// An RGB image of linear f32 samples, row-major, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[f32; 3]>,
}

/// The most bytes of pixel data one byte of a chunk can decode to under
/// `compression`: a true upper bound from each codec's densest encoding,
/// so a file that passes holds at least `data / max_expansion` bytes.
pub fn max_expansion(compression: Compression) -> u64 {
    match compression {
        Compression::Uncompressed => 1,
        // A run: a count byte and a value byte give at most 128 bytes.
        Compression::RLE => 64,
        // Deflate's densest stream: 258-byte matches at under 2 bits each.
        Compression::ZIP1 | Compression::ZIP16 => 1032,
        // Deflate over floats cut to 24 bits.
        Compression::PXR24 => 1032 * 4 / 3 + 1,
        // Huffman codes of >= 1 bit, runs of <= 255 16-bit values per code
        // and 8-bit count: 4080 bits from 9.
        Compression::PIZ => 454,
        // 14 bytes per 4x4 block of halves (B44A: 3 for a flat block).
        Compression::B44 => 3,
        Compression::B44A => 11,
        // DWA and anything newer: deflate over run-length codes.
        _ => 1032 * 64,
    }
}

fn limit(layer: usize, field: &'static str, found: u64, limit: String) -> OpenExrError {
    OpenExrError::Limit {
        layer,
        field,
        found,
        limit,
    }
}

/// Bytes the layer's samples take in the file before compression.
fn sample_bytes(header: &Header, width: u64, height: u64) -> u64 {
    header
        .channels
        .list
        .iter()
        .map(|c| {
            let (sx, sy) = (c.sampling.x().max(1) as u64, c.sampling.y().max(1) as u64);
            width.div_ceil(sx) * height.div_ceil(sy) * c.sample_type.bytes_per_sample() as u64
        })
        .sum()
}

fn check_layer(layer: usize, header: &Header, file_len: u64) -> Result<(), OpenExrError> {
    let channels = header.channels.list.len() as u64;
    if channels == 0 {
        return Err(limit(layer, "channels", 0, "at least 1".into()));
    }
    if channels > 1024 {
        return Err(limit(layer, "channels", channels, "1024".into()));
    }
    let (w, h) = (header.layer_size.x() as u64, header.layer_size.y() as u64);
    if w > MAX_SIDE {
        return Err(limit(layer, "dataWindow width", w, format!("{MAX_SIDE}")));
    }
    if h > MAX_SIDE {
        return Err(limit(layer, "dataWindow height", h, format!("{MAX_SIDE}")));
    }
    if w * h > MAX_PIXELS {
        return Err(limit(
            layer,
            "dataWindow pixels",
            w * h,
            format!("{MAX_PIXELS}"),
        ));
    }
    let data = sample_bytes(header, w, h);
    let ratio = max_expansion(header.compression);
    if data > file_len.saturating_mul(ratio) {
        return Err(limit(
            layer,
            "pixel data bytes",
            data,
            format!(
                "{ratio} x the file's {file_len} bytes under {} compression",
                header.compression
            ),
        ));
    }
    Ok(())
}

/// Reads the header alone (the crate reads it in bounded steps) and checks
/// every layer against the limits and the file's size.
pub fn check_header(bytes: &[u8]) -> Result<(), OpenExrError> {
    let meta = MetaData::read_from_buffered(Cursor::new(bytes), false)
        .map_err(|e| OpenExrError::Decode(e.to_string()))?;
    for (i, header) in meta.headers.iter().enumerate() {
        check_layer(i, header, bytes.len() as u64)?;
    }
    Ok(())
}

/// Reads the first layer with `R`, `G` and `B` channels (any sample type,
/// any compression); alpha, if present, is ignored.
pub fn decode_rgb(bytes: &[u8]) -> Result<RgbImage, OpenExrError> {
    check_header(bytes)?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgba_channels(
            |size, _| RgbImage {
                width: size.width(),
                height: size.height(),
                pixels: vec![[0.0; 3]; size.width() * size.height()],
            },
            |img: &mut RgbImage, pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                let i = pos.y() * img.width + pos.x();
                img.pixels[i] = [r, g, b];
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| OpenExrError::Decode(e.to_string()))?;
    let img = image.layer_data.channel_data.pixels;
    if img.width == 0 || img.height == 0 {
        return Err(OpenExrError::Empty {
            width: img.width,
            height: img.height,
        });
    }
    Ok(img)
}

/// Reads every channel of the first layer (any sample type, any
/// compression), by name, as f32.
pub fn decode_channels(bytes: &[u8]) -> Result<ExrChannels, OpenExrError> {
    check_header(bytes)?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| OpenExrError::Decode(e.to_string()))?;
    let layer = image.layer_data;
    let (width, height) = (layer.size.width(), layer.size.height());
    if width == 0 || height == 0 {
        return Err(OpenExrError::Empty { width, height });
    }
    let channels = layer
        .channel_data
        .list
        .into_iter()
        .map(|c| (c.name.to_string(), c.sample_data.values_as_f32().collect()))
        .collect();
    Ok(ExrChannels {
        width,
        height,
        channels,
    })
}

fn check_size(got: usize, width: usize, height: usize) -> Result<(), OpenExrError> {
    if width == 0 || height == 0 {
        return Err(OpenExrError::Empty { width, height });
    }
    if got != width * height {
        return Err(OpenExrError::Size { got, width, height });
    }
    Ok(())
}

/// `R`, `G`, `B` FLOAT channels, ZIP-compressed scanlines (lossless).
pub fn encode_rgb(image: &RgbImage) -> Result<Vec<u8>, OpenExrError> {
    encode_rgb_as(image, Encoding::SMALL_LOSSLESS)
}

/// `R`, `G`, `B` FLOAT channels, uncompressed scanlines: what the
/// simplest readers (the simulator's among them) understand.
pub fn encode_rgb_uncompressed(image: &RgbImage) -> Result<Vec<u8>, OpenExrError> {
    encode_rgb_as(image, Encoding::UNCOMPRESSED)
}

fn encode_rgb_as(image: &RgbImage, encoding: Encoding) -> Result<Vec<u8>, OpenExrError> {
    check_size(image.pixels.len(), image.width, image.height)?;
    let w = image.width;
    let channels = SpecificChannels::rgb(|pos: exr::math::Vec2<usize>| {
        let p = image.pixels[pos.y() * w + pos.x()];
        (p[0], p[1], p[2])
    });
    let exr = Image::from_encoded_channels((image.width, image.height), encoding, channels);
    let mut out = Cursor::new(Vec::new());
    exr.write()
        .non_parallel()
        .to_buffered(&mut out)
        .map_err(|e| OpenExrError::Encode(e.to_string()))?;
    Ok(out.into_inner())
}

/// One `Y` FLOAT channel, uncompressed: an undemosaiced mosaic.
pub fn encode_y_uncompressed(
    samples: &[f32],
    width: usize,
    height: usize,
) -> Result<Vec<u8>, OpenExrError> {
    check_size(samples.len(), width, height)?;
    let channels = SpecificChannels::build()
        .with_channel("Y")
        .with_pixel_fn(|pos: exr::math::Vec2<usize>| (samples[pos.y() * width + pos.x()],));
    let exr = Image::from_encoded_channels((width, height), Encoding::UNCOMPRESSED, channels);
    let mut out = Cursor::new(Vec::new());
    exr.write()
        .non_parallel()
        .to_buffered(&mut out)
        .map_err(|e| OpenExrError::Encode(e.to_string()))?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_round_trips_exactly_and_garbage_is_an_error() {
        let image = RgbImage {
            width: 3,
            height: 2,
            pixels: (0..6)
                .map(|i| [i as f32 * 0.25, 1e6 + i as f32, -0.5])
                .collect(),
        };
        let bytes = encode_rgb(&image).unwrap();
        assert_eq!(decode_rgb(&bytes).unwrap(), image);
        assert!(matches!(
            decode_rgb(b"not an exr"),
            Err(OpenExrError::Decode(_))
        ));
        assert!(matches!(
            encode_y_uncompressed(&[0.0; 5], 3, 2),
            Err(OpenExrError::Size { got: 5, .. })
        ));
    }
}
