//! Environment maps: loading and validation.
//!
//! An [`EnvMap`] is a lat-long image of linear RGB radiance. This module
//! reads Radiance HDR (`.hdr`, RGBE, flat or run-length encoded scanlines)
//! and refuses NaN, infinite or negative texels unless asked to sanitize
//! them. Resampling, rotation and normalization (issue 7) are not built yet.

#[derive(Debug, Clone, PartialEq)]
pub struct EnvMap {
    pub width: usize,
    pub height: usize,
    /// Row-major, top row first.
    pub texels: Vec<[f32; 3]>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvMapError {
    #[error("not a Radiance HDR file: {0}")]
    NotHdr(String),
    #[error("HDR header: unsupported FORMAT `{0}`; expected 32-bit_rle_rgbe")]
    Format(String),
    #[error("HDR resolution line `{0}`: expected `-Y H +X W`")]
    Resolution(String),
    #[error("HDR data ends early at scanline {row}")]
    Truncated { row: usize },
    #[error("HDR scanline {row}: {message}")]
    BadScanline { row: usize, message: String },
    #[error(
        "{count} texels are NaN, infinite or negative (first at row {row}, column {column}: {value}); pass --sanitize to clamp or zero them"
    )]
    BadTexels {
        count: usize,
        row: usize,
        column: usize,
        value: f32,
    },
}

/// How [`EnvMap::sanitize`] treats bad texels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sanitize {
    /// NaN and negative values become 0, +inf becomes `f32::MAX`.
    Clamp,
    /// Every bad value becomes 0.
    Zero,
}

fn is_bad(v: f32) -> bool {
    !v.is_finite() || v < 0.0
}

impl EnvMap {
    /// Refuses the map if any channel of any texel is NaN, infinite or negative.
    pub fn check(&self) -> Result<(), EnvMapError> {
        let count = self.texels.iter().flatten().filter(|v| is_bad(**v)).count();
        match self
            .texels
            .iter()
            .enumerate()
            .find_map(|(i, t)| t.iter().find(|v| is_bad(**v)).map(|v| (i, *v)))
        {
            None => Ok(()),
            Some((i, value)) => Err(EnvMapError::BadTexels {
                count,
                row: i / self.width,
                column: i % self.width,
                value,
            }),
        }
    }

    /// Replaces bad values and returns how many channels were changed.
    pub fn sanitize(&mut self, how: Sanitize) -> usize {
        let mut changed = 0;
        for v in self.texels.iter_mut().flatten() {
            if is_bad(*v) {
                *v = match how {
                    Sanitize::Clamp if *v == f32::INFINITY => f32::MAX,
                    _ => 0.0,
                };
                changed += 1;
            }
        }
        changed
    }
}

fn rgbe_to_rgb(p: [u8; 4]) -> [f32; 3] {
    if p[3] == 0 {
        return [0.0; 3];
    }
    // Ward's rgbe.c: mantissa * 2^(e - 128 - 8).
    let f = 2f32.powi(i32::from(p[3]) - 136);
    [
        f32::from(p[0]) * f,
        f32::from(p[1]) * f,
        f32::from(p[2]) * f,
    ]
}

/// Reads a Radiance HDR image (top-to-bottom `-Y H +X W` orientation).
pub fn read_hdr(bytes: &[u8]) -> Result<EnvMap, EnvMapError> {
    let mut pos = 0;
    let mut line = || -> Option<&[u8]> {
        let rest = bytes.get(pos..)?;
        let end = rest.iter().position(|&b| b == b'\n')?;
        pos += end + 1;
        Some(&rest[..end])
    };
    let magic = line().ok_or_else(|| EnvMapError::NotHdr("empty file".into()))?;
    if !(magic.starts_with(b"#?RADIANCE") || magic.starts_with(b"#?RGBE")) {
        return Err(EnvMapError::NotHdr("no #?RADIANCE or #?RGBE line".into()));
    }
    loop {
        let l = line().ok_or_else(|| EnvMapError::NotHdr("header never ends".into()))?;
        if l.is_empty() {
            break;
        }
        if let Some(format) = l.strip_prefix(b"FORMAT=")
            && format != b"32-bit_rle_rgbe"
        {
            return Err(EnvMapError::Format(
                String::from_utf8_lossy(format).into_owned(),
            ));
        }
    }
    let res = line().ok_or_else(|| EnvMapError::Resolution("missing".into()))?;
    let text = String::from_utf8_lossy(res).into_owned();
    let parts: Vec<&str> = text.split_whitespace().collect();
    let (height, width) = match parts.as_slice() {
        ["-Y", h, "+X", w] => match (h.parse::<usize>(), w.parse::<usize>()) {
            (Ok(h), Ok(w)) if h > 0 && w > 0 && h.saturating_mul(w) <= 1 << 28 => (h, w),
            _ => return Err(EnvMapError::Resolution(text)),
        },
        _ => return Err(EnvMapError::Resolution(text)),
    };
    let data = &bytes[pos..];
    let mut at = 0;
    let mut texels = Vec::with_capacity(width * height);
    let mut scan = vec![[0u8; 4]; width];
    for row in 0..height {
        let head = data.get(at..at + 4).ok_or(EnvMapError::Truncated { row })?;
        let rle =
            (8..=0x7fff).contains(&width) && head[0] == 2 && head[1] == 2 && head[2] & 0x80 == 0;
        if rle {
            let declared = usize::from(head[2]) << 8 | usize::from(head[3]);
            if declared != width {
                return Err(EnvMapError::BadScanline {
                    row,
                    message: format!("width {declared}, image is {width}"),
                });
            }
            at += 4;
            for channel in 0..4 {
                let mut x = 0;
                while x < width {
                    let count = *data.get(at).ok_or(EnvMapError::Truncated { row })? as usize;
                    at += 1;
                    if count > 128 {
                        let run = count - 128;
                        let value = *data.get(at).ok_or(EnvMapError::Truncated { row })?;
                        at += 1;
                        if x + run > width {
                            return Err(EnvMapError::BadScanline {
                                row,
                                message: "run past the end".into(),
                            });
                        }
                        scan[x..x + run].iter_mut().for_each(|p| p[channel] = value);
                        x += run;
                    } else {
                        if count == 0 || x + count > width {
                            return Err(EnvMapError::BadScanline {
                                row,
                                message: format!("literal of {count}"),
                            });
                        }
                        let src = data
                            .get(at..at + count)
                            .ok_or(EnvMapError::Truncated { row })?;
                        for (p, &v) in scan[x..x + count].iter_mut().zip(src) {
                            p[channel] = v;
                        }
                        at += count;
                        x += count;
                    }
                }
            }
        } else {
            let src = data
                .get(at..at + 4 * width)
                .ok_or(EnvMapError::Truncated { row })?;
            for (p, c) in scan.iter_mut().zip(src.chunks_exact(4)) {
                *p = [c[0], c[1], c[2], c[3]];
            }
            at += 4 * width;
        }
        texels.extend(scan.iter().map(|&p| rgbe_to_rgb(p)));
    }
    Ok(EnvMap {
        width,
        height,
        texels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_texels_are_refused_then_sanitized_with_a_count() {
        let mut map = EnvMap {
            width: 2,
            height: 2,
            texels: vec![
                [1.0; 3],
                [f32::NAN, 0.0, 0.0],
                [0.0, -2.0, 0.0],
                [f32::INFINITY, 1.0, 1.0],
            ],
        };
        let err = map.check().unwrap_err();
        assert!(
            matches!(
                err,
                EnvMapError::BadTexels {
                    count: 3,
                    row: 0,
                    column: 1,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("--sanitize"));
        let mut zeroed = map.clone();
        assert_eq!(zeroed.sanitize(Sanitize::Zero), 3);
        assert_eq!(zeroed.texels[3], [0.0, 1.0, 1.0]);
        assert_eq!(map.sanitize(Sanitize::Clamp), 3);
        assert_eq!(map.texels[3][0], f32::MAX);
        map.check().unwrap();
    }

    #[test]
    fn malformed_headers_are_typed_errors() {
        assert!(matches!(read_hdr(b"P6\n"), Err(EnvMapError::NotHdr(_))));
        assert!(matches!(
            read_hdr(b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n"),
            Err(EnvMapError::Format(_))
        ));
        assert!(matches!(
            read_hdr(b"#?RADIANCE\n\n+X 2 -Y 2\n"),
            Err(EnvMapError::Resolution(_))
        ));
        assert!(matches!(
            read_hdr(b"#?RADIANCE\n\n-Y 2 +X 2\n\x01\x02"),
            Err(EnvMapError::Truncated { row: 0 })
        ));
    }
}
