//! OpenEXR in memory, through the `exr` crate: reading RGB images of any
//! compression and sample type (env maps from Poly Haven are ZIP or PIZ
//! half floats), and writing linear float images for the export.

use std::io::Cursor;

use exr::prelude::{
    Encoding, Image, ReadChannels, ReadLayers, SpecificChannels, WritableImage, read,
};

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
}

/// An RGB image of linear f32 samples, row-major, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[f32; 3]>,
}

/// Reads the first layer with `R`, `G` and `B` channels (any sample type,
/// any compression); alpha, if present, is ignored.
pub fn decode_rgb(bytes: &[u8]) -> Result<RgbImage, OpenExrError> {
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
