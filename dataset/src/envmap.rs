//! Environment maps: loading and validation.
//!
//! An [`EnvMap`] is a lat-long image of linear RGB radiance. This module
//! reads Radiance HDR (`.hdr`, RGBE, flat or run-length encoded scanlines)
//! and refuses NaN, infinite or negative texels unless asked to sanitize
//! them; pins the lat-long convention ([`latlong`]); resamples with exact
//! texel solid angles in f64, normalizes, and projects point lights onto a
//! map energy-preservingly; rotates at source resolution, supersampled;
//! and turns a map into dome-light weights (solid-angle Voronoi cells) and
//! a near-field light into a weight with `(r0/r)^2` fall-off. OpenEXR
//! maps of any compression and sample type load through [`read_exr`];
//! [`read_envmap`] picks the reader by file extension.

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
    #[error("{0}")]
    Exr(String),
    /// A header value beyond the reader's limit or the file's size,
    /// refused before anything is allocated from it.
    #[error("HDR `{field}` {found}: {limit}")]
    Limit {
        field: &'static str,
        found: String,
        limit: String,
    },
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: unknown env map extension; expected .exr or .hdr")]
    Extension { path: String },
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

/// Widest and tallest HDR image read (a 32k env map is 32768 x 16384).
pub const HDR_MAX_SIDE: usize = 32_768;
/// Most texels read: 2^28, 3 GiB of f32 RGB.
pub const HDR_MAX_TEXELS: usize = 1 << 28;

/// The fewest bytes a scanline of `width` texels can take in this reader's
/// formats: an RLE line is a 4-byte header and, per channel, runs of at
/// most 127 texels in 2 bytes; a flat line is 4 bytes a texel.
pub fn hdr_min_scanline_bytes(width: usize) -> usize {
    if (8..=0x7fff).contains(&width) {
        4 + 4 * 2 * width.div_ceil(127)
    } else {
        4 * width
    }
}

/// Checks a resolution line against the limits and against the bytes left
/// for the scanlines, before any texel is allocated.
fn check_hdr_size(width: usize, height: usize, data_len: usize) -> Result<(), EnvMapError> {
    let found = format!("{width}x{height}");
    let side = width.max(height);
    if side > HDR_MAX_SIDE || width.saturating_mul(height) > HDR_MAX_TEXELS {
        return Err(EnvMapError::Limit {
            field: "resolution",
            found,
            limit: format!("at most {HDR_MAX_SIDE} texels a side and {HDR_MAX_TEXELS} in all"),
        });
    }
    let need = hdr_min_scanline_bytes(width).saturating_mul(height);
    if need > data_len {
        return Err(EnvMapError::Limit {
            field: "resolution",
            found,
            limit: format!(
                "its scanlines take at least {need} bytes, the file has {data_len} after the header"
            ),
        });
    }
    Ok(())
}

/// Decodes `height` scanlines of `width` texels from `data`, handing each
/// to `row_done` as RGBE; holds one scanline, whatever the image's size.
fn decode_scanlines(
    data: &[u8],
    width: usize,
    height: usize,
    mut row_done: impl FnMut(&[[u8; 4]]),
) -> Result<(), EnvMapError> {
    let mut at = 0;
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
        row_done(&scan);
    }
    Ok(())
}

/// Reads a Radiance HDR image (top-to-bottom `-Y H +X W` orientation).
/// Nothing is sized from the resolution line beyond what the bytes after
/// it could hold ([`hdr_min_scanline_bytes`]), and a texel buffer over
/// [`crate::openexr::MAX_UNPROVEN_BYTES`] only once every scanline has
/// decoded.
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
            (Ok(h), Ok(w)) if h > 0 && w > 0 => (h, w),
            _ => return Err(EnvMapError::Resolution(text)),
        },
        _ => return Err(EnvMapError::Resolution(text)),
    };
    let data = &bytes[pos..];
    check_hdr_size(width, height, data.len())?;
    // Texels beyond MAX_UNPROVEN_BYTES wait until the scanlines have shown
    // they decode: a first pass keeps one scanline, the second the image.
    let image_bytes = (width * height) as u64 * std::mem::size_of::<[f32; 3]>() as u64;
    if image_bytes > crate::openexr::MAX_UNPROVEN_BYTES {
        decode_scanlines(data, width, height, |_| {})?;
    }
    let mut texels = Vec::with_capacity(width * height);
    decode_scanlines(data, width, height, |scan| {
        texels.extend(scan.iter().map(|&p| rgbe_to_rgb(p)));
    })?;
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
    fn a_map_from_directions_samples_each_texel_centre() {
        let (w, h) = (8, 4);
        let map = EnvMap::from_directions(w, h, |d| d.map(|c| c as f32));
        assert_eq!((map.width, map.height, map.texels.len()), (w, h, w * h));
        for (i, t) in map.texels.iter().enumerate() {
            let (col, row) = (i % w, i / w);
            let d =
                latlong::direction((col as f64 + 0.5) / w as f64, (row as f64 + 0.5) / h as f64);
            assert_eq!(*t, d.map(|c| c as f32), "texel ({col}, {row})");
        }
        // Top row looks up, bottom row down.
        assert!(map.texels[0][1] > 0.0 && map.texels[w * h - 1][1] < 0.0);
    }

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
            Err(EnvMapError::Limit {
                field: "resolution",
                ..
            })
        ));
        // As many bytes as the densest line needs, but a literal of 8
        // texels leaves none for the other channels.
        let mut short = b"#?RADIANCE\n\n-Y 1 +X 8\n\x02\x02\x00\x08\x08".to_vec();
        short.extend_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8]);
        assert!(matches!(
            read_hdr(&short),
            Err(EnvMapError::Truncated { row: 0 })
        ));
    }
}

/// Reads an OpenEXR env map: the first layer with R, G and B channels,
/// any compression (ZIP and PIZ as Poly Haven ships them), half or float
/// samples. Bad texels are kept: [`EnvMap::check`] decides.
pub fn read_exr(bytes: &[u8]) -> Result<EnvMap, EnvMapError> {
    let img = crate::openexr::decode_rgb(bytes).map_err(|e| EnvMapError::Exr(e.to_string()))?;
    Ok(EnvMap {
        width: img.width,
        height: img.height,
        texels: img.pixels,
    })
}

/// Reads `.exr` or `.hdr` (case-insensitive) by its extension.
pub fn read_envmap(path: &std::path::Path) -> Result<EnvMap, EnvMapError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let read = |p: &std::path::Path| {
        std::fs::read(p).map_err(|e| EnvMapError::Io {
            path: p.display().to_string(),
            message: e.to_string(),
        })
    };
    match ext.as_deref() {
        Some("exr") => read_exr(&read(path)?),
        Some("hdr") => read_hdr(&read(path)?),
        _ => Err(EnvMapError::Extension {
            path: path.display().to_string(),
        }),
    }
}

impl EnvMap {
    /// The map as an RGB FLOAT OpenEXR file, uncompressed (env maps are
    /// small, and every reader, the simulator's too, reads this).
    pub fn to_exr(&self) -> Result<Vec<u8>, EnvMapError> {
        crate::openexr::encode_rgb_uncompressed(&crate::openexr::RgbImage {
            width: self.width,
            height: self.height,
            pixels: self.texels.clone(),
        })
        .map_err(|e| EnvMapError::Exr(e.to_string()))
    }
}

#[cfg(test)]
mod exr_tests {
    use std::io::Cursor;

    use exr::prelude::*;

    use super::*;

    fn half_map(compression: Compression) -> Vec<u8> {
        let channels = SpecificChannels::rgb(|pos: Vec2<usize>| {
            let v = (pos.x() + 4 * pos.y()) as f32;
            (f16::from_f32(v), f16::from_f32(v * 0.5), f16::from_f32(1e4))
        });
        let encoding = Encoding {
            compression,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        };
        let mut out = Cursor::new(Vec::new());
        Image::from_encoded_channels((4, 2), encoding, channels)
            .write()
            .non_parallel()
            .to_buffered(&mut out)
            .unwrap();
        out.into_inner()
    }

    #[test]
    fn zip_and_piz_half_float_maps_load() {
        for compression in [Compression::ZIP16, Compression::ZIP1, Compression::PIZ] {
            let map = read_exr(&half_map(compression)).unwrap();
            assert_eq!((map.width, map.height), (4, 2), "{compression:?}");
            assert_eq!(map.texels[0], [0.0, 0.0, 1e4]);
            // Row 1, column 3: 3 + 4 = 7, exactly representable in half.
            assert_eq!(map.texels[7], [7.0, 3.5, 1e4], "{compression:?}");
        }
    }

    #[test]
    fn written_maps_read_back_and_the_extension_picks_the_reader() {
        let map = EnvMap {
            width: 2,
            height: 1,
            texels: vec![[1.0, f32::NAN, 3.0], [0.25, 0.5, 1e30]],
        };
        let back = read_exr(&map.to_exr().unwrap()).unwrap();
        assert_eq!(back.texels[1], map.texels[1]);
        assert!(back.texels[0][1].is_nan());
        // A NaN survives loading and is refused by the check.
        assert!(matches!(
            back.check(),
            Err(EnvMapError::BadTexels { count: 1, .. })
        ));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("MAP.EXR");
        std::fs::write(&path, map.to_exr().unwrap()).unwrap();
        assert_eq!(read_envmap(&path).unwrap().width, 2);
        assert!(matches!(
            read_envmap(&dir.path().join("map.png")),
            Err(EnvMapError::Extension { .. })
        ));
        assert!(matches!(
            read_envmap(&dir.path().join("absent.hdr")),
            Err(EnvMapError::Io { .. })
        ));
    }
}

/// The lat-long convention, pinned here and shared with the simulator's
/// renderer (`docs/simulator.md`). World axes: `+y` up, `+z` out of the
/// face, `+x` the subject's left. Texel `(col, row)` of a `W x H` map has
/// `u = (col + 0.5) / W`, `v = (row + 0.5) / H`, polar angle
/// `theta = pi v` from `+y`, azimuth `phi = 2 pi (u - 0.5)`, and direction
/// `(sin theta sin phi, cos theta, sin theta cos phi)`: row 0 is up, the
/// centre column looks at `+z`, `u = 0.75` is `+x`, the side edges are `-z`.
pub mod latlong {
    use std::f64::consts::PI;

    /// Unit direction of a map position `(u, v)` in `[0, 1]^2`.
    pub fn direction(u: f64, v: f64) -> [f64; 3] {
        let (theta, phi) = (PI * v, 2.0 * PI * (u - 0.5));
        [
            theta.sin() * phi.sin(),
            theta.cos(),
            theta.sin() * phi.cos(),
        ]
    }

    /// Map position `(u, v)` of a direction (need not be unit length).
    pub fn position(d: [f64; 3]) -> (f64, f64) {
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let theta = (d[1] / n).clamp(-1.0, 1.0).acos();
        let phi = d[0].atan2(d[2]);
        ((phi / (2.0 * PI) + 0.5).rem_euclid(1.0), theta / PI)
    }

    /// Exact solid angle of a texel in `row` of a `width x height` map:
    /// `(2 pi / W)(cos theta_top - cos theta_bottom)`.
    pub fn texel_solid_angle(row: usize, width: usize, height: usize) -> f64 {
        let top = PI * row as f64 / height as f64;
        let bottom = PI * (row + 1) as f64 / height as f64;
        2.0 * PI / width as f64 * (top.cos() - bottom.cos())
    }
}

/// Why an env map operation has no defined result.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvMapOpError {
    #[error("`{field}`: {value} is out of range; allowed {allowed}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        allowed: &'static str,
    },
    #[error("the map's total energy is {0}: a black (or cancelling) map cannot be normalized")]
    NoEnergy(f64),
    #[error("target size {width} x {height}: both must be >= 1")]
    EmptyTarget { width: usize, height: usize },
}

impl EnvMap {
    /// Total radiant energy `sum E omega` per channel, accumulated in f64.
    pub fn energy(&self) -> [f64; 3] {
        let mut sum = [0.0f64; 3];
        for row in 0..self.height {
            let omega = latlong::texel_solid_angle(row, self.width, self.height);
            for t in &self.texels[row * self.width..(row + 1) * self.width] {
                for k in 0..3 {
                    sum[k] += f64::from(t[k]) * omega;
                }
            }
        }
        sum
    }

    /// Area-weighted resampling to `width x height`: each target texel is
    /// the solid-angle-weighted mean of the source area it covers, so the
    /// energy `sum E omega` is preserved exactly (up to rounding). Columns
    /// overlap in azimuth, rows in `cos theta`; accumulated in f64.
    pub fn resample(&self, width: usize, height: usize) -> Result<EnvMap, EnvMapOpError> {
        if width == 0 || height == 0 {
            return Err(EnvMapOpError::EmptyTarget { width, height });
        }
        // Azimuth: plain interval overlap in units of target columns.
        let column_weights = overlaps(self.width, width, |i, n| i as f64 / n as f64);
        // Polar: overlap measured in (1 - cos theta) / 2, which is area.
        let row_weights = overlaps(self.height, height, |i, n| {
            (1.0 - (std::f64::consts::PI * i as f64 / n as f64).cos()) / 2.0
        });
        let mut horizontal = vec![[0.0f64; 3]; self.height * width];
        for row in 0..self.height {
            for &(src, dst, w) in &column_weights {
                let t = self.texels[row * self.width + src];
                let out = &mut horizontal[row * width + dst];
                for k in 0..3 {
                    out[k] += w * f64::from(t[k]);
                }
            }
        }
        let mut texels = vec![[0.0f64; 3]; height * width];
        for &(src, dst, w) in &row_weights {
            for col in 0..width {
                let h = horizontal[src * width + col];
                let out = &mut texels[dst * width + col];
                for k in 0..3 {
                    out[k] += w * h[k];
                }
            }
        }
        Ok(EnvMap {
            width,
            height,
            texels: texels.into_iter().map(|t| t.map(|v| v as f32)).collect(),
        })
    }

    /// `alpha E / sum(E omega)`, the sum taken over the mean of the three
    /// channels, as the paper normalizes its training maps (alpha in [6, 12]).
    pub fn normalized(&self, alpha: f64) -> Result<EnvMap, EnvMapOpError> {
        if !(alpha.is_finite() && alpha > 0.0) {
            return Err(EnvMapOpError::OutOfRange {
                field: "alpha",
                value: alpha,
                allowed: "a finite number > 0 (the paper uses 6..=12)",
            });
        }
        let e = self.energy();
        let total = (e[0] + e[1] + e[2]) / 3.0;
        if !(total.is_finite() && total > 0.0) {
            return Err(EnvMapOpError::NoEnergy(total));
        }
        let scale = alpha / total;
        Ok(EnvMap {
            width: self.width,
            height: self.height,
            texels: self
                .texels
                .iter()
                .map(|t| t.map(|v| (f64::from(v) * scale) as f32))
                .collect(),
        })
    }

    /// A `width x height` map whose texels are `radiance` of the direction
    /// through each texel's centre (the lat-long convention of [`latlong`]).
    pub fn from_directions(
        width: usize,
        height: usize,
        radiance: impl Fn([f64; 3]) -> [f32; 3],
    ) -> Self {
        let texels = (0..width * height)
            .map(|i| {
                let (col, row) = (i % width, i / width);
                radiance(latlong::direction(
                    (col as f64 + 0.5) / width as f64,
                    (row as f64 + 0.5) / height as f64,
                ))
            })
            .collect();
        Self {
            width,
            height,
            texels,
        }
    }

    /// Projects point lights (direction from the dome centre, intensity)
    /// onto a `width x height` map, energy-preserving: each light is
    /// splatted bilinearly onto its four nearest texel centres as `w I /
    /// omega`, so `sum E omega = sum I` exactly. This is the projection the
    /// early-conditioned model is trained on.
    pub fn from_point_lights(
        lights: &[([f64; 3], [f64; 3])],
        width: usize,
        height: usize,
    ) -> Result<EnvMap, EnvMapOpError> {
        if width == 0 || height == 0 {
            return Err(EnvMapOpError::EmptyTarget { width, height });
        }
        let mut texels = vec![[0.0f64; 3]; width * height];
        for &(dir, intensity) in lights {
            let (u, v) = latlong::position(dir);
            let x = u * width as f64 - 0.5;
            let y = (v * height as f64 - 0.5).clamp(0.0, (height - 1) as f64);
            let (x0, y0) = (x.floor(), y.floor());
            let (fx, fy) = (x - x0, y - y0);
            let y1 = (y0 as usize + 1).min(height - 1);
            for (col, wx) in [(x0 as i64, 1.0 - fx), (x0 as i64 + 1, fx)] {
                let col = col.rem_euclid(width as i64) as usize;
                for (row, wy) in [(y0 as usize, 1.0 - fy), (y1, fy)] {
                    let w = wx * wy;
                    if w == 0.0 {
                        continue;
                    }
                    let omega = latlong::texel_solid_angle(row, width, height);
                    for k in 0..3 {
                        texels[row * width + col][k] += w * intensity[k] / omega;
                    }
                }
            }
        }
        Ok(EnvMap {
            width,
            height,
            texels: texels.into_iter().map(|t| t.map(|v| v as f32)).collect(),
        })
    }
}

/// `(source index, target index, weight)` for resampling `n_src` cells onto
/// `n_dst` along one axis, where `edge(i, n)` maps a cell boundary to a
/// cumulative measure in [0, 1]. A weight is the overlap's measure over the
/// target cell's measure.
fn overlaps(
    n_src: usize,
    n_dst: usize,
    edge: impl Fn(usize, usize) -> f64,
) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    let mut src = 0;
    for dst in 0..n_dst {
        let (d0, d1) = (edge(dst, n_dst), edge(dst + 1, n_dst));
        while src > 0 && edge(src, n_src) > d0 {
            src -= 1;
        }
        let mut s = src;
        while s < n_src {
            let (s0, s1) = (edge(s, n_src), edge(s + 1, n_src));
            if s0 >= d1 {
                break;
            }
            let overlap = s1.min(d1) - s0.max(d0);
            if overlap > 0.0 {
                out.push((s, dst, overlap / (d1 - d0)));
            }
            s += 1;
        }
        src = s.saturating_sub(1);
    }
    out
}

#[cfg(test)]
mod op_tests {
    use super::*;

    fn map(width: usize, height: usize, f: impl Fn(usize, usize) -> [f32; 3]) -> EnvMap {
        EnvMap {
            width,
            height,
            texels: (0..height)
                .flat_map(|r| (0..width).map(move |c| (c, r)))
                .map(|(c, r)| f(c, r))
                .collect(),
        }
    }

    #[test]
    fn texel_solid_angles_sum_to_the_sphere() {
        for (w, h) in [(16, 8), (32, 16), (256, 128), (3, 1)] {
            let total: f64 = (0..h)
                .map(|r| latlong::texel_solid_angle(r, w, h) * w as f64)
                .sum();
            assert!(
                (total - 4.0 * std::f64::consts::PI).abs() < 1e-12,
                "{w}x{h}: {total}"
            );
        }
    }

    #[test]
    fn the_convention_round_trips_and_points_where_documented() {
        let (u, v) = latlong::position([0.0, 0.0, 1.0]);
        assert!((u - 0.5).abs() < 1e-12 && (v - 0.5).abs() < 1e-12);
        let (u, _) = latlong::position([1.0, 0.0, 0.0]);
        assert!((u - 0.75).abs() < 1e-12, "+x is u = 0.75, got {u}");
        let (_, v) = latlong::position([0.0, 1.0, 0.0]);
        assert!(v.abs() < 1e-12, "up is row 0");
        for (u, v) in [(0.1, 0.2), (0.9, 0.7), (0.5, 0.99)] {
            let (u2, v2) = latlong::position(latlong::direction(u, v));
            assert!((u - u2).abs() < 1e-9 && (v - v2).abs() < 1e-9);
        }
    }

    #[test]
    fn resampling_preserves_energy_at_every_resolution() {
        let src = map(256, 128, |c, r| {
            [
                ((c * 7 + r * 3) % 11) as f32,
                (r as f32 / 128.0).powi(2),
                if (c, r) == (40, 20) { 1.0e6 } else { 0.5 },
            ]
        });
        let e = src.energy();
        for (w, h) in [
            (16, 8),
            (32, 16),
            (64, 32),
            (128, 64),
            (100, 37),
            (512, 256),
        ] {
            let out = src.resample(w, h).unwrap();
            let f = out.energy();
            for k in 0..3 {
                assert!(
                    (f[k] - e[k]).abs() <= 1e-6 * e[k],
                    "{w}x{h} channel {k}: {} vs {}",
                    f[k],
                    e[k]
                );
            }
        }
        // A flat map stays flat.
        let flat = map(64, 32, |_, _| [2.0; 3]).resample(16, 8).unwrap();
        assert!(flat.texels.iter().flatten().all(|v| (v - 2.0).abs() < 1e-5));
    }

    #[test]
    fn a_sun_a_million_times_the_sky_does_not_overflow() {
        let src = map(512, 256, |c, r| {
            if (c, r) == (300, 60) {
                [3.0e6; 3]
            } else {
                [3.0; 3]
            }
        });
        let out = src.resample(32, 16).unwrap();
        assert!(out.texels.iter().flatten().all(|v| v.is_finite()));
        let n = out.normalized(8.0).unwrap();
        let e = n.energy();
        assert!(((e[0] + e[1] + e[2]) / 3.0 - 8.0).abs() < 1e-4, "{e:?}");
    }

    #[test]
    fn a_black_map_cannot_be_normalized_but_never_gives_nan() {
        let black = map(32, 16, |_, _| [0.0; 3]);
        assert!(matches!(
            black.normalized(8.0),
            Err(EnvMapOpError::NoEnergy(_))
        ));
        let r = black.resample(8, 4).unwrap();
        assert!(r.texels.iter().flatten().all(|v| *v == 0.0));
        assert!(matches!(
            black.normalized(f64::NAN),
            Err(EnvMapOpError::OutOfRange { field: "alpha", .. })
        ));
        assert!(matches!(
            black.resample(0, 4),
            Err(EnvMapOpError::EmptyTarget { .. })
        ));
    }

    #[test]
    fn point_lights_project_energy_preserving() {
        let lights = vec![
            ([0.0, 0.0, 1.0], [1.0, 2.0, 3.0]),
            ([1.0, 1.0, 0.0], [0.5, 0.5, 0.5]),
            ([0.0, 1.0, 0.0], [4.0, 0.0, 0.0]), // straight up: the pole row
            ([-0.01, -1.0, -1.0], [1.0, 1.0, 1.0]), // across the azimuth seam
        ];
        for (w, h) in [(32, 16), (16, 8), (7, 3)] {
            let m = EnvMap::from_point_lights(&lights, w, h).unwrap();
            let e = m.energy();
            let want = [6.5, 3.5, 4.5];
            for k in 0..3 {
                assert!((e[k] - want[k]).abs() < 1e-5, "{w}x{h}: {e:?}");
            }
        }
    }
}

/// Longitudes a rotation may take, degrees.
pub const ROTATE_LON_DEG: (f64, f64) = (0.0, 360.0);
/// Latitudes a rotation may take, degrees (the paper's +-30).
pub const ROTATE_LAT_DEG: (f64, f64) = (-30.0, 30.0);

fn rotation(lon_deg: f64, lat_deg: f64) -> [[f64; 3]; 3] {
    let (a, b) = (lon_deg.to_radians(), lat_deg.to_radians());
    let ry = [
        [a.cos(), 0.0, a.sin()],
        [0.0, 1.0, 0.0],
        [-a.sin(), 0.0, a.cos()],
    ];
    // Tilting towards +y: a positive latitude lifts the front (+z) upwards.
    let rx = [
        [1.0, 0.0, 0.0],
        [0.0, b.cos(), b.sin()],
        [0.0, -b.sin(), b.cos()],
    ];
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| ry[i][k] * rx[k][j]).sum()))
}

impl EnvMap {
    /// Bilinear radiance at a map position, wrapping in azimuth.
    fn sample(&self, u: f64, v: f64) -> [f64; 3] {
        let x = u * self.width as f64 - 0.5;
        let y = (v * self.height as f64 - 0.5).clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let y1 = (y0 as usize + 1).min(self.height - 1);
        let mut out = [0.0; 3];
        for (col, wx) in [(x0 as i64, 1.0 - fx), (x0 as i64 + 1, fx)] {
            let col = col.rem_euclid(self.width as i64) as usize;
            for (row, wy) in [(y0 as usize, 1.0 - fy), (y1, fy)] {
                let t = self.texels[row * self.width + col];
                for k in 0..3 {
                    out[k] += wx * wy * f64::from(t[k]);
                }
            }
        }
        out
    }

    /// The map rotated by `lon_deg` about `+y` (a positive turn carries the
    /// front, `+z`, towards the subject's left, `+x`) after tilting by
    /// `lat_deg` (positive lifts the front upwards), computed at the source
    /// resolution with `supersample x supersample` bilinear samples per
    /// texel. Resample it afterwards for a smaller map.
    pub fn rotated(
        &self,
        lon_deg: f64,
        lat_deg: f64,
        supersample: usize,
    ) -> Result<EnvMap, EnvMapOpError> {
        let in_range = |v: f64, (lo, hi): (f64, f64)| v.is_finite() && v >= lo && v <= hi;
        if !in_range(lon_deg, ROTATE_LON_DEG) {
            return Err(EnvMapOpError::OutOfRange {
                field: "lon_deg",
                value: lon_deg,
                allowed: "0..=360",
            });
        }
        if !in_range(lat_deg, ROTATE_LAT_DEG) {
            return Err(EnvMapOpError::OutOfRange {
                field: "lat_deg",
                value: lat_deg,
                allowed: "-30..=30",
            });
        }
        if supersample == 0 || supersample > 16 {
            return Err(EnvMapOpError::OutOfRange {
                field: "supersample",
                value: supersample as f64,
                allowed: "1..=16",
            });
        }
        let r = rotation(lon_deg, lat_deg);
        let n = supersample as f64;
        let mut texels = Vec::with_capacity(self.texels.len());
        for row in 0..self.height {
            for col in 0..self.width {
                let mut acc = [0.0f64; 3];
                for sy in 0..supersample {
                    for sx in 0..supersample {
                        let u = (col as f64 + (sx as f64 + 0.5) / n) / self.width as f64;
                        let v = (row as f64 + (sy as f64 + 0.5) / n) / self.height as f64;
                        let d = latlong::direction(u, v);
                        // Where this direction came from: R^-1 d = R^T d.
                        let src =
                            std::array::from_fn(|i| (0..3).map(|k| r[k][i] * d[k]).sum::<f64>());
                        let (su, sv) = latlong::position(src);
                        let s = self.sample(su, sv);
                        for k in 0..3 {
                            acc[k] += s[k];
                        }
                    }
                }
                texels.push(acc.map(|v| (v / (n * n)) as f32));
            }
        }
        Ok(EnvMap {
            width: self.width,
            height: self.height,
            texels,
        })
    }

    /// Weights of the dome's lights that reproduce this map: each light
    /// gathers `E omega` over its solid-angle Voronoi cell on the sphere
    /// (the directions nearer to it than to any other light), the cells
    /// found by `supersample x supersample` directions per texel. The
    /// weights sum to the map's energy exactly. `light_dirs` need not be unit.
    pub fn dome_light_weights(
        &self,
        light_dirs: &[[f64; 3]],
        supersample: usize,
    ) -> Result<Vec<[f64; 3]>, EnvMapOpError> {
        if supersample == 0 || supersample > 16 {
            return Err(EnvMapOpError::OutOfRange {
                field: "supersample",
                value: supersample as f64,
                allowed: "1..=16",
            });
        }
        let units: Vec<[f64; 3]> = light_dirs
            .iter()
            .map(|d| {
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                [d[0] / n, d[1] / n, d[2] / n]
            })
            .collect();
        let mut weights = vec![[0.0f64; 3]; units.len()];
        if units.is_empty() {
            return Ok(weights);
        }
        let n = supersample as f64;
        for row in 0..self.height {
            let omega = latlong::texel_solid_angle(row, self.width, self.height) / (n * n);
            for col in 0..self.width {
                let t = self.texels[row * self.width + col];
                if t == [0.0; 3] {
                    continue;
                }
                for sy in 0..supersample {
                    for sx in 0..supersample {
                        let u = (col as f64 + (sx as f64 + 0.5) / n) / self.width as f64;
                        let v = (row as f64 + (sy as f64 + 0.5) / n) / self.height as f64;
                        let d = latlong::direction(u, v);
                        let nearest = (0..units.len())
                            .max_by(|&a, &b| {
                                let dot = |i: usize| {
                                    units[i][0] * d[0] + units[i][1] * d[1] + units[i][2] * d[2]
                                };
                                dot(a).total_cmp(&dot(b))
                            })
                            .expect("at least one light");
                        for k in 0..3 {
                            weights[nearest][k] += f64::from(t[k]) * omega;
                        }
                    }
                }
            }
        }
        Ok(weights)
    }
}

/// Closest a near-field light is taken to be to the dome centre: 50 mm,
/// about half a head. Nearer lights are clamped to it so the `(r0/r)^2`
/// fall-off stays finite (at most `(1100/50)^2 = 484` on the default dome).
pub const NEAR_FIELD_MIN_DISTANCE_MM: f64 = 50.0;

/// Dome-light weights for a point light of `intensity` at `position_mm`:
/// the dome light nearest in direction takes `intensity (r0 / r)^2`, with
/// `r0` the dome radius and `r` the light's distance from the centre,
/// clamped to [`NEAR_FIELD_MIN_DISTANCE_MM`]. Returns `(light index, weight)`.
pub fn near_field_weight(
    position_mm: [f64; 3],
    intensity: f64,
    light_positions_mm: &[[f64; 3]],
    dome_radius_mm: f64,
) -> Result<Option<(usize, f64)>, EnvMapOpError> {
    if !(intensity.is_finite() && intensity >= 0.0) {
        return Err(EnvMapOpError::OutOfRange {
            field: "intensity",
            value: intensity,
            allowed: "a finite number >= 0",
        });
    }
    if let Some(v) = position_mm.iter().find(|v| !v.is_finite()) {
        return Err(EnvMapOpError::OutOfRange {
            field: "position_mm",
            value: *v,
            allowed: "finite coordinates",
        });
    }
    let r = (position_mm.iter().map(|v| v * v).sum::<f64>()).sqrt();
    let clamped = r.max(NEAR_FIELD_MIN_DISTANCE_MM);
    // At the very centre there is no direction: take +z, the face's front.
    let dir = if r > 1e-9 {
        position_mm.map(|v| v / r)
    } else {
        [0.0, 0.0, 1.0]
    };
    let nearest = light_positions_mm
        .iter()
        .enumerate()
        .max_by(|(_, a), (_, b)| {
            let cos = |p: &[f64; 3]| {
                let n = (p.iter().map(|v| v * v).sum::<f64>()).sqrt().max(1e-12);
                (p[0] * dir[0] + p[1] * dir[1] + p[2] * dir[2]) / n
            };
            cos(a).total_cmp(&cos(b))
        });
    Ok(nearest.map(|(i, _)| (i, intensity * (dome_radius_mm / clamped).powi(2))))
}

#[cfg(test)]
mod rotate_tests {
    use super::*;

    fn spot(width: usize, height: usize, col: usize, row: usize) -> EnvMap {
        let mut texels = vec![[0.0f32; 3]; width * height];
        texels[row * width + col] = [100.0; 3];
        EnvMap {
            width,
            height,
            texels,
        }
    }

    fn brightest(m: &EnvMap) -> (usize, usize) {
        let i = (0..m.texels.len())
            .max_by(|&a, &b| m.texels[a][0].total_cmp(&m.texels[b][0]))
            .unwrap();
        (i % m.width, i / m.width)
    }

    #[test]
    fn a_quarter_turn_carries_the_front_to_the_subjects_left() {
        // The texel straight ahead (+z) ends up at +x (u = 0.75).
        let m = spot(64, 32, 32, 16);
        let r = m.rotated(90.0, 0.0, 2).unwrap();
        let (col, row) = brightest(&r);
        assert_eq!((col, row), (48, 16));
        // A full turn gives the map back; energy is kept at latitude 0.
        let full = m.rotated(360.0, 0.0, 2).unwrap();
        assert_eq!(brightest(&full), (32, 16));
        let (e0, e1) = (m.energy()[0], r.energy()[0]);
        assert!((e1 - e0).abs() < 0.05 * e0, "{e0} vs {e1}");
    }

    #[test]
    fn a_positive_latitude_lifts_the_front() {
        let m = spot(64, 32, 32, 16);
        let (_, row) = brightest(&m.rotated(0.0, 30.0, 2).unwrap());
        assert!(row < 16, "row {row}");
    }

    #[test]
    fn rotations_outside_the_documented_range_are_refused() {
        let m = spot(8, 4, 0, 0);
        for (lon, lat, field) in [
            (-1.0, 0.0, "lon_deg"),
            (361.0, 0.0, "lon_deg"),
            (0.0, 31.0, "lat_deg"),
            (f64::NAN, 0.0, "lon_deg"),
        ] {
            match m.rotated(lon, lat, 1) {
                Err(EnvMapOpError::OutOfRange { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{lon},{lat}: {other:?}"),
            }
        }
    }

    #[test]
    fn dome_weights_sum_to_the_map_energy_and_go_to_the_nearest_light() {
        let lights = [
            [0.0, 0.0, 1100.0],
            [1100.0, 0.0, 0.0],
            [0.0, 1100.0, 0.0],
            [-800.0, -300.0, -700.0],
        ];
        let m = spot(64, 32, 32, 16); // straight ahead
        let w = m.dome_light_weights(&lights, 2).unwrap();
        let e = m.energy()[0];
        assert!((w.iter().map(|x| x[0]).sum::<f64>() - e).abs() < 1e-9 * e);
        assert!((w[0][0] - e).abs() < 1e-9 * e, "{w:?}");
        // A uniform sky spreads over every light.
        let sky = EnvMap {
            width: 32,
            height: 16,
            texels: vec![[1.0; 3]; 512],
        };
        let w = sky.dome_light_weights(&lights, 2).unwrap();
        assert!(w.iter().all(|x| x[0] > 0.0));
        assert!((w.iter().map(|x| x[0]).sum::<f64>() - 4.0 * std::f64::consts::PI).abs() < 1e-9);
    }

    #[test]
    fn near_field_lights_fall_off_and_clamp_near_the_centre() {
        let lights = [[0.0, 0.0, 1100.0], [1100.0, 0.0, 0.0]];
        let (i, w) = near_field_weight([0.0, 0.0, 550.0], 1.0, &lights, 1100.0)
            .unwrap()
            .unwrap();
        assert_eq!(i, 0);
        assert!(
            (w - 4.0).abs() < 1e-12,
            "half the distance: four times the light"
        );
        // 0.1 mm from the centre: clamped to 50 mm, finite.
        let (i, w) = near_field_weight([0.1, 0.0, 0.0], 1.0, &lights, 1100.0)
            .unwrap()
            .unwrap();
        assert_eq!(i, 1);
        assert!((w - 484.0).abs() < 1e-9 && w.is_finite());
        let (_, w) = near_field_weight([0.0; 3], 1.0, &lights, 1100.0)
            .unwrap()
            .unwrap();
        assert!(w.is_finite());
        assert!(near_field_weight([f64::NAN, 0.0, 0.0], 1.0, &lights, 1100.0).is_err());
        assert_eq!(
            near_field_weight([0.0, 0.0, 500.0], 1.0, &[], 1100.0).unwrap(),
            None
        );
    }
}
