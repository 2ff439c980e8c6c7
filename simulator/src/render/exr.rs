//! A minimal OpenEXR writer and reader: single-part scanline files, no
//! compression, FLOAT channels. It follows the layout of the OpenEXR file
//! format document: magic and version, header attributes ended by a null
//! byte, a line offset table, then one chunk per scanline (`y`, byte count,
//! each channel's samples in alphabetical channel order).

use thiserror::Error;

const MAGIC: u32 = 20_000_630;
const PIXEL_FLOAT: i32 = 2;

#[derive(Debug, Error)]
pub enum ExrError {
    #[error("not an OpenEXR file (magic {found:#x}, expected {MAGIC:#x})")]
    Magic { found: u32 },
    #[error("unsupported OpenEXR feature: {0}")]
    Unsupported(String),
    #[error("truncated OpenEXR file at byte {at} of {len}")]
    Truncated { at: usize, len: usize },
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

struct Cursor<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], ExrError> {
        let end = self.at.checked_add(n).filter(|e| *e <= self.b.len());
        let end = end.ok_or(ExrError::Truncated {
            at: self.at,
            len: self.b.len(),
        })?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u32(&mut self) -> Result<u32, ExrError> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn i32(&mut self) -> Result<i32, ExrError> {
        Ok(self.u32()? as i32)
    }
    fn cstr(&mut self) -> Result<String, ExrError> {
        let rest = &self.b[self.at.min(self.b.len())..];
        let n = rest
            .iter()
            .position(|c| *c == 0)
            .ok_or(ExrError::Truncated {
                at: self.at,
                len: self.b.len(),
            })?;
        let s = String::from_utf8_lossy(&rest[..n]).into_owned();
        self.at += n + 1;
        Ok(s)
    }
}

/// Decodes what [`encode`] writes (and any other uncompressed single-part
/// scanline file with FLOAT channels); refuses everything else by name.
pub fn decode(bytes: &[u8]) -> Result<ExrImage, ExrError> {
    let mut c = Cursor { b: bytes, at: 0 };
    let magic = c.u32()?;
    if magic != MAGIC {
        return Err(ExrError::Magic { found: magic });
    }
    let version = c.u32()?;
    if version & 0xff != 2 || version & !0xff & !0x400 != 0 {
        return Err(ExrError::Unsupported(format!(
            "version field {version:#x} (tiled, deep or multi-part)"
        )));
    }
    let mut names = Vec::new();
    let mut window = None;
    let mut compression = None;
    loop {
        let name = c.cstr()?;
        if name.is_empty() {
            break;
        }
        let ty = c.cstr()?;
        let size = c.i32()?;
        let size = usize::try_from(size)
            .map_err(|_| ExrError::Malformed(format!("attribute {name} size {size}")))?;
        let value = c.take(size)?;
        match (name.as_str(), ty.as_str()) {
            ("channels", "chlist") => {
                let mut v = Cursor { b: value, at: 0 };
                loop {
                    let ch = v.cstr()?;
                    if ch.is_empty() {
                        break;
                    }
                    let pt = v.i32()?;
                    v.take(4)?;
                    let (xs, ys) = (v.i32()?, v.i32()?);
                    if pt != PIXEL_FLOAT || xs != 1 || ys != 1 {
                        return Err(ExrError::Unsupported(format!(
                            "channel {ch}: pixel type {pt}, sampling {xs}x{ys} (only FLOAT 1x1)"
                        )));
                    }
                    names.push(ch);
                }
            }
            ("compression", _) => compression = value.first().copied(),
            ("dataWindow", "box2i") => {
                let mut v = Cursor { b: value, at: 0 };
                window = Some([v.i32()?, v.i32()?, v.i32()?, v.i32()?]);
            }
            _ => {}
        }
    }
    if compression != Some(0) {
        return Err(ExrError::Unsupported(format!(
            "compression {compression:?} (only NO_COMPRESSION)"
        )));
    }
    let [x0, y0, x1, y1] = window.ok_or(ExrError::Malformed("no dataWindow".into()))?;
    let w = i64::from(x1) - i64::from(x0) + 1;
    let h = i64::from(y1) - i64::from(y0) + 1;
    if w <= 0 || h <= 0 || w * h * 4 * names.len() as i64 > bytes.len() as i64 {
        return Err(ExrError::Malformed(format!(
            "data window {w}x{h} does not fit the file"
        )));
    }
    let (w, h) = (w as usize, h as usize);
    let mut offsets = Vec::with_capacity(h);
    for _ in 0..h {
        let lo = u64::from(c.u32()?);
        let hi = u64::from(c.u32()?);
        offsets.push(lo | hi << 32);
    }
    let mut data: Vec<Vec<f32>> = names.iter().map(|_| vec![0.0; w * h]).collect();
    for off in offsets {
        let mut l = Cursor {
            b: bytes,
            at: usize::try_from(off).unwrap_or(usize::MAX),
        };
        let y = i64::from(l.i32()?) - i64::from(y0);
        let size = l.i32()?;
        if !(0..h as i64).contains(&y) || size as i64 != (w * 4 * names.len()) as i64 {
            return Err(ExrError::Malformed(format!("chunk y {y} size {size}")));
        }
        let y = y as usize;
        for ch in data.iter_mut() {
            let raw = l.take(w * 4)?;
            for (dst, s) in ch[y * w..(y + 1) * w].iter_mut().zip(raw.chunks_exact(4)) {
                *dst = f32::from_le_bytes([s[0], s[1], s[2], s[3]]);
            }
        }
    }
    Ok(ExrImage {
        width: w as u32,
        height: h as u32,
        channels: names.into_iter().zip(data).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_channels_in_any_order() {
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
        let back = decode(&bytes).unwrap();
        assert_eq!(back.width, 3);
        assert_eq!(back.channels[0].0, "B");
        for (name, data) in &img.channels {
            assert_eq!(back.channel(name).unwrap(), data.as_slice());
        }
    }

    #[test]
    fn truncated_and_foreign_files_are_errors_not_panics() {
        let img = ExrImage {
            width: 2,
            height: 2,
            channels: vec![("Y".into(), vec![1.0; 4])],
        };
        let bytes = encode(&img).unwrap();
        for n in 0..bytes.len() {
            assert!(decode(&bytes[..n]).is_err(), "prefix {n}");
        }
        assert!(matches!(
            decode(b"PNG\0\0\0\0\0"),
            Err(ExrError::Magic { .. })
        ));
    }
}
