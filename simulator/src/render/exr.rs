//! A minimal OpenEXR writer: single-part scanline files, no compression,
//! FLOAT channels. It follows the layout of the OpenEXR file format
//! document: magic and version, header attributes ended by a null byte, a
//! line offset table, then one chunk per scanline (`y`, byte count, each
//! channel's samples in alphabetical channel order).
//!
//! There is no reader here: every EXR is read through the `exr` crate by
//! `lightstage_dataset::openexr`, which checks the header against limits
//! and the file's size before anything is allocated.

use thiserror::Error;

const MAGIC: u32 = 20_000_630;
const PIXEL_FLOAT: i32 = 2;

#[derive(Debug, Error)]
pub enum ExrError {
    #[error("unsupported OpenEXR feature: {0}")]
    Unsupported(String),
    #[error("malformed OpenEXR file: {0}")]
    Malformed(String),
    #[error("{channel}: {got} samples, expected {expected} (width x height)")]
    ChannelSize {
        channel: String,
        got: usize,
        expected: usize,
    },
}

/// Channels by name, each `width * height` samples in row-major order.
#[derive(Debug, Clone, PartialEq)]
pub struct ExrImage {
    pub width: u32,
    pub height: u32,
    pub channels: Vec<(String, Vec<f32>)>,
}

impl ExrImage {
    pub fn channel(&self, name: &str) -> Option<&[f32]> {
        self.channels
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_slice())
    }
}

fn attr(out: &mut Vec<u8>, name: &str, ty: &str, value: &[u8]) {
    out.extend_from_slice(name.as_bytes());
    out.push(0);
    out.extend_from_slice(ty.as_bytes());
    out.push(0);
    out.extend_from_slice(&(value.len() as i32).to_le_bytes());
    out.extend_from_slice(value);
}

/// Encodes an image. Channels are sorted by name, as the format requires.
pub fn encode(image: &ExrImage) -> Result<Vec<u8>, ExrError> {
    let (w, h) = (image.width as usize, image.height as usize);
    if w == 0 || h == 0 || w > i32::MAX as usize || h > i32::MAX as usize {
        return Err(ExrError::Unsupported(format!("size {w}x{h}")));
    }
    let mut channels: Vec<&(String, Vec<f32>)> = image.channels.iter().collect();
    channels.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, data) in &channels {
        if data.len() != w * h {
            return Err(ExrError::ChannelSize {
                channel: name.clone(),
                got: data.len(),
                expected: w * h,
            });
        }
        if name.is_empty() || name.len() > 255 || name.contains('\0') {
            return Err(ExrError::Unsupported(format!("channel name {name:?}")));
        }
    }
    let mut out = Vec::with_capacity(w * h * 4 * channels.len() + 512);
    out.extend_from_slice(&MAGIC.to_le_bytes());
    out.extend_from_slice(&2u32.to_le_bytes());
    let mut chlist = Vec::new();
    for (name, _) in &channels {
        chlist.extend_from_slice(name.as_bytes());
        chlist.push(0);
        chlist.extend_from_slice(&PIXEL_FLOAT.to_le_bytes());
        chlist.extend_from_slice(&[0, 0, 0, 0]); // pLinear, reserved
        chlist.extend_from_slice(&1i32.to_le_bytes());
        chlist.extend_from_slice(&1i32.to_le_bytes());
    }
    chlist.push(0);
    attr(&mut out, "channels", "chlist", &chlist);
    attr(&mut out, "compression", "compression", &[0]);
    let mut window = Vec::new();
    for v in [0i32, 0, w as i32 - 1, h as i32 - 1] {
        window.extend_from_slice(&v.to_le_bytes());
    }
    attr(&mut out, "dataWindow", "box2i", &window);
    attr(&mut out, "displayWindow", "box2i", &window);
    attr(&mut out, "lineOrder", "lineOrder", &[0]);
    attr(&mut out, "pixelAspectRatio", "float", &1f32.to_le_bytes());
    let mut centre = Vec::new();
    centre.extend_from_slice(&0f32.to_le_bytes());
    centre.extend_from_slice(&0f32.to_le_bytes());
    attr(&mut out, "screenWindowCenter", "v2f", &centre);
    attr(&mut out, "screenWindowWidth", "float", &1f32.to_le_bytes());
    out.push(0);
    let line_bytes = w * 4 * channels.len();
    let table_start = out.len();
    let first_chunk = table_start + 8 * h;
    for y in 0..h {
        let offset = (first_chunk + y * (8 + line_bytes)) as u64;
        out.extend_from_slice(&offset.to_le_bytes());
    }
    for y in 0..h {
        out.extend_from_slice(&(y as i32).to_le_bytes());
        out.extend_from_slice(&(line_bytes as i32).to_le_bytes());
        for (_, data) in &channels {
            for v in &data[y * w..(y + 1) * w] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_dataset::openexr::decode_channels;

    #[test]
    fn the_exr_crate_reads_what_we_write_channels_in_any_order() {
        let img = ExrImage {
            width: 3,
            height: 2,
            channels: vec![
                ("R".into(), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.5]),
                ("B".into(), vec![-1.0, 0.0, f32::MAX, 1e-30, 7.0, 8.0]),
                ("G".into(), vec![0.25; 6]),
            ],
        };
        let bytes = encode(&img).unwrap();
        assert_eq!(&bytes[..4], &[0x76, 0x2f, 0x31, 0x01]);
        let back = decode_channels(&bytes).unwrap();
        assert_eq!((back.width, back.height), (3, 2));
        for (name, data) in &img.channels {
            assert_eq!(back.channel(name).unwrap(), data.as_slice());
        }
    }

    #[test]
    fn sizes_that_do_not_match_are_refused() {
        let img = ExrImage {
            width: 2,
            height: 2,
            channels: vec![("Y".into(), vec![1.0; 3])],
        };
        assert!(matches!(
            encode(&img),
            Err(ExrError::ChannelSize { got: 3, .. })
        ));
    }
}
