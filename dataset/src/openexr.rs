//! OpenEXR in memory, through the `exr` crate: reading images of any
//! compression and sample type (env maps from Poly Haven are ZIP or PIZ
//! half floats; the simulator writes uncompressed floats), and writing
//! linear float images for the export.
//!
//! Every read is bounded by the input. The `exr` crate reads the header
//! and the offset tables incrementally, but then allocates the whole layer
//! from the header's `dataWindow` before reading a chunk, so a 12 KB DWAA
//! file claiming 16384 x 8192 halves would have it reserve 1.5 GiB. Two
//! checks come first:
//!
//! - [`check_header`] refuses a data window beyond [`MAX_SIDE`] or
//!   [`MAX_PIXELS`], a layer without channels, a compression the crate
//!   cannot decode (HTJ2K), a block (the scanlines compressed together, or
//!   a tile) of more than [`MAX_UNPROVEN_BYTES`], and pixel data larger
//!   than the file could hold under its compression ([`max_expansion`]).
//! - A read whose buffers would exceed [`MAX_UNPROVEN_BYTES`] first proves
//!   the chunks: it walks the layer's offset table itself, refuses chunks
//!   outside the file, overlapping each other, or smaller than their block
//!   divided by the codec's densest expansion, and decodes each compressed
//!   one (one block at a time, dropped at once); only when the full-size
//!   chunks decode to the window's bytes does the crate read the file. A
//!   large compressed image is thus decoded twice, the price of never
//!   holding more than a block before the file has shown it holds more.

use std::io::Cursor;

use exr::block::UncompressedBlock;
use exr::block::chunk::{
    Chunk, CompressedBlock, CompressedScanLineBlock, CompressedTileBlock, TileCoordinates,
};
use exr::compression::Compression;
use exr::io::{PeekRead, Tracking};
use exr::meta::header::Header;
use exr::meta::{BlockDescription, MetaData};
use exr::prelude::{
    Encoding, Image, ReadChannels, ReadLayers, SpecificChannels, WritableImage, read,
};

/// Widest and tallest data window read (a 32k env map is 32768 x 16384).
pub const MAX_SIDE: u64 = 32_768;
/// Most pixels per layer: 2^28, the HDR reader's limit too.
pub const MAX_PIXELS: u64 = 1 << 28;
/// The most bytes a read allocates on the header's word alone (64 MiB):
/// buffers beyond it wait until chunks that decode to as much have been
/// read, and a single block may not exceed it. The HDR reader keeps to it
/// too.
pub const MAX_UNPROVEN_BYTES: u64 = 64 << 20;

/// The compressions [`decode_rgb`] and [`decode_channels`] read, by their
/// names in the OpenEXR specification.
pub const SUPPORTED_COMPRESSIONS: &str = "NONE, RLE, ZIPS, ZIP, PIZ, PXR24, B44, B44A, DWAA, DWAB";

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
    /// A header value the reader cannot decode at all.
    #[error("OpenEXR layer {layer}: `{field}` is {found}; this reader decodes {supported}")]
    Unsupported {
        layer: usize,
        field: &'static str,
        found: String,
        supported: &'static str,
    },
    /// An offset table entry or chunk header that cannot be right, found
    /// while proving the chunks (byte `offset` of the file).
    #[error("OpenEXR layer {layer}, byte {offset}: {message}")]
    Chunk {
        layer: usize,
        offset: u64,
        message: String,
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
/// so a file that passes holds at least `data / max_expansion` bytes, and
/// each chunk at least its block's bytes divided by it.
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
        // DWA: deflate over run-length codes (HTJ2K is refused before this
        // is asked; it has no bound of its own here).
        Compression::DWAA(_)
        | Compression::DWAB(_)
        | Compression::HTJ2K32
        | Compression::HTJ2K256 => 1032 * 64,
    }
}

/// Whether the `exr` crate can decode `compression` (1.74: all but HTJ2K).
fn decodable(compression: Compression) -> bool {
    !matches!(compression, Compression::HTJ2K32 | Compression::HTJ2K256)
}

/// The specification's name of `compression`.
fn compression_name(compression: Compression) -> &'static str {
    match compression {
        Compression::Uncompressed => "NONE",
        Compression::RLE => "RLE",
        Compression::ZIP1 => "ZIPS",
        Compression::ZIP16 => "ZIP",
        Compression::PIZ => "PIZ",
        Compression::PXR24 => "PXR24",
        Compression::B44 => "B44",
        Compression::B44A => "B44A",
        Compression::DWAA(_) => "DWAA",
        Compression::DWAB(_) => "DWAB",
        Compression::HTJ2K32 => "HTJ2K32",
        Compression::HTJ2K256 => "HTJ2K256",
    }
}

/// The most bytes one block of the layer decodes to, as the crate sizes a
/// chunk's buffers: a tile, or the scanlines compressed together at the
/// layer's width (not cut to its height).
fn max_block_bytes(header: &Header) -> u64 {
    let pixels = match header.blocks {
        BlockDescription::Tiles(tiles) => {
            (tiles.tile_size.x() as u64).saturating_mul(tiles.tile_size.y() as u64)
        }
        BlockDescription::ScanLines => {
            header.compression.scan_lines_per_block() as u64 * header.layer_size.x() as u64
        }
    };
    pixels.saturating_mul(header.channels.bytes_per_pixel as u64)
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
    if !decodable(header.compression) {
        return Err(OpenExrError::Unsupported {
            layer,
            field: "compression",
            found: compression_name(header.compression).into(),
            supported: SUPPORTED_COMPRESSIONS,
        });
    }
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
    let block = max_block_bytes(header);
    if block > MAX_UNPROVEN_BYTES {
        return Err(limit(
            layer,
            "block bytes",
            block,
            format!(
                "{MAX_UNPROVEN_BYTES} ({} lines or a tile of {} bytes a pixel)",
                header.compression.scan_lines_per_block(),
                header.channels.bytes_per_pixel
            ),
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
                compression_name(header.compression)
            ),
        ));
    }
    Ok(())
}

fn decode_error(e: exr::error::Error) -> OpenExrError {
    OpenExrError::Decode(e.to_string())
}

/// The checked headers, and the byte their offset tables start at.
struct Checked {
    meta: MetaData,
    tables_at: u64,
}

fn read_checked(bytes: &[u8]) -> Result<Checked, OpenExrError> {
    let mut read = PeekRead::new(Tracking::new(Cursor::new(bytes)));
    let meta = MetaData::read_from_buffered(&mut read, false).map_err(decode_error)?;
    for (i, header) in meta.headers.iter().enumerate() {
        check_layer(i, header, bytes.len() as u64)?;
    }
    Ok(Checked {
        meta,
        tables_at: read.byte_position() as u64,
    })
}

/// Reads the header alone (the crate reads it in bounded steps) and checks
/// every layer against the limits and the file's size.
pub fn check_header(bytes: &[u8]) -> Result<(), OpenExrError> {
    read_checked(bytes).map(|_| ())
}

fn le_u64(bytes: &[u8], at: u64) -> Option<u64> {
    let at = usize::try_from(at).ok()?;
    Some(u64::from_le_bytes(
        bytes.get(at..at.checked_add(8)?)?.try_into().ok()?,
    ))
}

/// One chunk of the layer, its header read, its data not yet decoded.
struct ChunkAt {
    data: std::ops::Range<usize>,
    /// The block with empty data: where it goes.
    block: CompressedBlock,
    /// Whether it belongs to the full-resolution level (the one read).
    largest: bool,
    /// The bytes its block decodes to.
    block_bytes: u64,
}

/// Reads the chunk whose offset table entry is `offset`.
fn chunk_at(
    bytes: &[u8],
    meta: &MetaData,
    layer: usize,
    offset: u64,
) -> Result<ChunkAt, OpenExrError> {
    let header = &meta.headers[layer];
    let fail = |message: String| OpenExrError::Chunk {
        layer,
        offset,
        message,
    };
    let short = || fail("the chunk's header runs past the end of the file".into());
    // The bytes from the chunk on; the header fields are taken off its front.
    let mut rest = usize::try_from(offset)
        .ok()
        .and_then(|at| bytes.get(at..))
        .ok_or_else(short)?;
    let next = |rest: &mut &[u8]| -> Result<i32, OpenExrError> {
        let (field, tail) = rest.split_first_chunk::<4>().ok_or_else(short)?;
        *rest = tail;
        Ok(i32::from_le_bytes(*field))
    };
    if meta.requirements.is_multilayer() {
        let part = next(&mut rest)?;
        if usize::try_from(part).ok() != Some(layer) {
            return Err(fail(format!(
                "the chunk is of part {part}, listed in the offset table of part {layer}"
            )));
        }
    }
    if header.deep {
        return Err(fail("deep data is not read".into()));
    }
    let block = match header.blocks {
        // The crate's own reading: it refuses negative coordinates and
        // levels its arithmetic cannot take.
        BlockDescription::Tiles(_) => CompressedBlock::Tile(CompressedTileBlock {
            coordinates: TileCoordinates::read(&mut rest)
                .map_err(|e| fail(format!("tile coordinates: {e}")))?,
            compressed_pixels_le: Vec::new(),
        }),
        BlockDescription::ScanLines => CompressedBlock::ScanLine(CompressedScanLineBlock {
            y_coordinate: next(&mut rest)?,
            compressed_pixels_le: Vec::new(),
        }),
    };
    let size = next(&mut rest)?;
    let start = bytes.len() - rest.len();
    let data = usize::try_from(size)
        .ok()
        .filter(|&n| n <= rest.len())
        .map(|n| start..start + n)
        .ok_or_else(|| {
            fail(format!(
                "the chunk's size {size} runs past the file's {} bytes",
                bytes.len()
            ))
        })?;
    let tile = header
        .get_block_data_indices(&block)
        .map_err(|e| fail(format!("block coordinates: {e}")))?;
    let pixels = header
        .get_absolute_block_pixel_coordinates(tile)
        .and_then(|b| b.validate(Some(header.layer_size)).map(|()| b))
        .map_err(|e| fail(format!("block coordinates: {e}")))?;
    Ok(ChunkAt {
        data,
        block,
        largest: tile.is_largest_resolution_level(),
        block_bytes: pixels.size.area() as u64 * header.channels.bytes_per_pixel as u64,
    })
}

/// Shows that the chunks of `layer` decode to its full-resolution window
/// before anything is sized from it: every offset table entry points at a
/// chunk inside the file, no two chunks overlap, no chunk is larger than a
/// block or its block larger than its bytes times [`max_expansion`], and
/// the compressed ones decode (each block dropped once decoded) to the
/// window's bytes in all. Holds 16 bytes an offset table entry and one
/// block, never more.
fn prove_chunks(bytes: &[u8], checked: &Checked, layer: usize) -> Result<(), OpenExrError> {
    let meta = &checked.meta;
    let header = &meta.headers[layer];
    let len = bytes.len() as u64;
    let before: u64 = meta.headers[..layer]
        .iter()
        .map(|h| h.chunk_count as u64)
        .sum();
    let all: u64 = meta.headers.iter().map(|h| h.chunk_count as u64).sum();
    let table_at = checked.tables_at + 8 * before;
    let chunks_at = checked.tables_at + 8 * all;
    if chunks_at > len {
        return Err(OpenExrError::Chunk {
            layer,
            offset: checked.tables_at,
            message: format!("the offset tables of {all} chunks run past the file's {len} bytes"),
        });
    }
    let entries = || {
        (0..header.chunk_count as u64).map(move |entry| {
            let at = table_at + 8 * entry;
            (at, le_u64(bytes, at).unwrap_or(0))
        })
    };
    // First the chunk headers alone: where each chunk lies and whether its
    // bytes could hold its block. Two numbers a chunk, twice the table.
    let ratio = max_expansion(header.compression);
    let max_block = max_block_bytes(header);
    let mut spans = Vec::with_capacity(header.chunk_count);
    for (entry, (at, offset)) in entries().enumerate() {
        if offset < chunks_at || offset >= len {
            return Err(OpenExrError::Chunk {
                layer,
                offset: at,
                message: format!(
                    "offset table entry {entry} is {offset}, outside the chunks in bytes {chunks_at}..{len}"
                ),
            });
        }
        let chunk = chunk_at(bytes, meta, layer, offset)?;
        let stored = chunk.data.len() as u64;
        if stored > max_block {
            return Err(limit(
                layer,
                "chunk bytes",
                stored,
                format!("{max_block}, the layer's largest block (chunk at byte {offset})"),
            ));
        }
        if chunk.block_bytes != stored && chunk.block_bytes > stored.saturating_mul(ratio) {
            return Err(limit(
                layer,
                "chunk pixel bytes",
                chunk.block_bytes,
                format!(
                    "{ratio} x the {stored} bytes of the chunk at byte {offset} under {} compression",
                    compression_name(header.compression)
                ),
            ));
        }
        spans.push((offset, chunk.data.end as u64));
    }
    spans.sort_unstable();
    for pair in spans.windows(2) {
        if pair[0].1 > pair[1].0 {
            return Err(OpenExrError::Chunk {
                layer,
                offset: pair[1].0,
                message: format!("the chunk overlaps the chunk at byte {}", pair[0].0),
            });
        }
    }
    drop(spans);
    // Then the full-resolution chunks decoded, one block held at a time.
    let mut decoded = 0u64;
    for (_, offset) in entries() {
        let chunk = chunk_at(bytes, meta, layer, offset)?;
        if !chunk.largest {
            continue;
        }
        if chunk.data.len() as u64 == chunk.block_bytes {
            // Stored raw: the crate copies it as it is.
            decoded += chunk.block_bytes;
            continue;
        }
        let data = bytes[chunk.data].to_vec();
        let compressed_block = match chunk.block {
            CompressedBlock::ScanLine(b) => CompressedBlock::ScanLine(CompressedScanLineBlock {
                compressed_pixels_le: data,
                ..b
            }),
            CompressedBlock::Tile(b) => CompressedBlock::Tile(CompressedTileBlock {
                compressed_pixels_le: data,
                ..b
            }),
            other => other,
        };
        let block = UncompressedBlock::decompress_chunk(
            Chunk {
                layer_index: layer,
                compressed_block,
            },
            meta,
            false,
        )
        .map_err(decode_error)?;
        decoded += block.data.len() as u64;
    }
    let window = header.layer_size.area() as u64 * header.channels.bytes_per_pixel as u64;
    if decoded < window {
        return Err(limit(
            layer,
            "pixel data bytes",
            window,
            format!("the {decoded} bytes its full-resolution chunks decode to"),
        ));
    }
    Ok(())
}

/// Proves the chunks of `layer` when the read would allocate `claimed`
/// bytes, more than [`MAX_UNPROVEN_BYTES`].
fn prove_if_large(
    bytes: &[u8],
    checked: &Checked,
    layer: Option<usize>,
    claimed: impl Fn(&Header) -> u64,
) -> Result<(), OpenExrError> {
    match layer {
        Some(layer) if claimed(&checked.meta.headers[layer]) > MAX_UNPROVEN_BYTES => {
            prove_chunks(bytes, checked, layer)
        }
        _ => Ok(()),
    }
}

/// Reads the first layer with `R`, `G` and `B` channels (any sample type,
/// any compression); alpha, if present, is ignored.
pub fn decode_rgb(bytes: &[u8]) -> Result<RgbImage, OpenExrError> {
    let checked = read_checked(bytes)?;
    // The layer the crate picks: the first flat one with R, G and B.
    let layer = checked.meta.headers.iter().position(|h| {
        !h.deep
            && ["R", "G", "B"]
                .iter()
                .all(|n| h.channels.list.iter().any(|c| c.name == **n))
    });
    prove_if_large(bytes, &checked, layer, |h| h.layer_size.area() as u64 * 12)?;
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
    let checked = read_checked(bytes)?;
    // The crate holds each channel at its sample type, then we at f32.
    let first = (!checked.meta.headers.is_empty()).then_some(0);
    prove_if_large(bytes, &checked, first, |h| {
        let per_pixel: u64 = h
            .channels
            .list
            .iter()
            .map(|c| c.sample_type.bytes_per_sample() as u64 + 4)
            .sum();
        h.layer_size.area() as u64 * per_pixel
    })?;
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
    use exr::prelude::{Blocks, ImageAttributes, IntegerBounds, Layer, LayerAttributes, LineOrder};

    fn gradient(width: usize, height: usize) -> RgbImage {
        RgbImage {
            width,
            height,
            pixels: (0..width * height)
                .map(|i| [(i % width) as f32, (i / width) as f32, 0.5])
                .collect(),
        }
    }

    /// A file of one layer per entry, each `R`, `G`, `B` FLOAT; the image
    /// is as large as the first layer.
    fn write_layers(layers: &[(&str, &RgbImage, Encoding)]) -> Vec<u8> {
        let layers: Vec<_> = layers
            .iter()
            .map(|&(name, image, encoding)| {
                let w = image.width;
                let channels = SpecificChannels::rgb(move |pos: exr::math::Vec2<usize>| {
                    let p = image.pixels[pos.y() * w + pos.x()];
                    (p[0], p[1], p[2])
                });
                Layer::new(
                    (image.width, image.height),
                    LayerAttributes::named(name),
                    encoding,
                    channels,
                )
            })
            .collect();
        let size = layers[0].size;
        let mut out = Cursor::new(Vec::new());
        Image::from_layers(
            ImageAttributes::new(IntegerBounds::from_dimensions(size)),
            layers,
        )
        .write()
        .non_parallel()
        .to_buffered(&mut out)
        .unwrap();
        out.into_inner()
    }

    fn tiles(compression: Compression, side: usize) -> Encoding {
        Encoding {
            compression,
            blocks: Blocks::Tiles(exr::math::Vec2(side, side)),
            line_order: LineOrder::Increasing,
        }
    }

    /// Every layout the crate writes proves: scanlines, uncompressed or
    /// not, tiles, and each part of a multi-part file; and decodes as it was.
    #[test]
    fn files_the_crate_writes_prove_their_chunks_in_every_layout() {
        let image = gradient(70, 45);
        let mut files = vec![
            ("zip scanlines", encode_rgb(&image).unwrap()),
            ("raw scanlines", encode_rgb_uncompressed(&image).unwrap()),
        ];
        for (name, encoding) in [
            ("rle tiles", tiles(Compression::RLE, 16)),
            ("piz tiles", tiles(Compression::PIZ, 32)),
            (
                "pxr24 scanlines",
                Encoding {
                    compression: Compression::PXR24,
                    ..Encoding::SMALL_LOSSLESS
                },
            ),
        ] {
            files.push((name, write_layers(&[("rgb", &image, encoding)])));
        }
        for (name, file) in &files {
            let checked = read_checked(file).unwrap();
            assert_eq!(checked.meta.headers.len(), 1, "{name}");
            // The offset table follows the header; its first entry points
            // past it.
            let first = le_u64(file, checked.tables_at).unwrap();
            let chunks = checked.meta.headers[0].chunk_count as u64;
            assert!(first >= checked.tables_at + 8 * chunks, "{name}");
            prove_chunks(file, &checked, 0).unwrap_or_else(|e| panic!("{name}: {e}"));
            let back = decode_rgb(file).unwrap();
            assert_eq!(back.pixels.len(), image.pixels.len(), "{name}");
        }

        let other = gradient(33, 20);
        let file = write_layers(&[
            ("a", &image, Encoding::SMALL_LOSSLESS),
            ("b", &other, tiles(Compression::ZIP1, 8)),
        ]);
        let checked = read_checked(&file).unwrap();
        assert!(checked.meta.requirements.is_multilayer());
        for part in 0..2 {
            prove_chunks(&file, &checked, part).unwrap_or_else(|e| panic!("part {part}: {e}"));
        }
        assert_eq!(decode_rgb(&file).unwrap(), image);
    }

    #[test]
    fn a_tile_of_an_impossible_level_is_refused_not_a_panic() {
        let file = write_layers(&[("rgb", &gradient(70, 45), tiles(Compression::RLE, 16))]);
        let checked = read_checked(&file).unwrap();
        let first = le_u64(&file, checked.tables_at).unwrap() as usize;
        let with = |at: usize, value: i32| {
            let mut bad = file.clone();
            bad[first + at..first + at + 4].copy_from_slice(&value.to_le_bytes());
            prove_chunks(&bad, &checked, 0)
        };
        // Level 100 would overflow the crate's level arithmetic (it asserts);
        // a negative tile index cannot be.
        for (at, value) in [(8, 100), (0, -1)] {
            match with(at, value) {
                Err(e @ OpenExrError::Chunk { .. }) => {
                    assert!(e.to_string().contains("tile coordinates"), "{e}")
                }
                other => panic!("{value} at {at}: {other:?}"),
            }
        }
        // Level 31 is a place, but not at full resolution: the window's
        // chunks then fall short of its bytes.
        match with(8, 31) {
            Err(OpenExrError::Limit { field, .. }) => assert_eq!(field, "pixel data bytes"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_chunk_listed_twice_longer_than_its_block_or_reaching_into_the_next_is_refused() {
        let file = encode_rgb_uncompressed(&gradient(8, 6)).unwrap();
        let checked = read_checked(&file).unwrap();
        let entry = |i: u64| checked.tables_at as usize + 8 * i as usize;
        let first = le_u64(&file, checked.tables_at).unwrap();

        let mut twice = file.clone();
        twice[entry(1)..entry(2)].copy_from_slice(&first.to_le_bytes());
        match prove_chunks(&twice, &checked, 0) {
            Err(OpenExrError::Chunk { message, .. }) => {
                assert!(message.contains("overlaps"), "{message}")
            }
            other => panic!("{other:?}"),
        }

        // The first chunk's size one byte more: larger than its block.
        let grow = |file: &[u8], first: u64| {
            let mut long = file.to_vec();
            let size_at = first as usize + 4;
            let size = i32::from_le_bytes(long[size_at..size_at + 4].try_into().unwrap());
            long[size_at..size_at + 4].copy_from_slice(&(size + 1).to_le_bytes());
            long
        };
        match prove_chunks(&grow(&file, first), &checked, 0) {
            Err(OpenExrError::Limit { field, .. }) => assert_eq!(field, "chunk bytes"),
            other => panic!("{other:?}"),
        }
        // Compressed, a byte more reaches into the next chunk's header.
        let zip = encode_rgb(&gradient(8, 40)).unwrap();
        let zip_checked = read_checked(&zip).unwrap();
        let zip_first = le_u64(&zip, zip_checked.tables_at).unwrap();
        match prove_chunks(&grow(&zip, zip_first), &zip_checked, 0) {
            Err(OpenExrError::Chunk { message, .. }) => {
                assert!(message.contains("overlaps"), "{message}")
            }
            other => panic!("{other:?}"),
        }

        // Past the end of the file.
        let mut beyond = file.clone();
        let last = entry(checked.meta.headers[0].chunk_count as u64 - 1);
        beyond[last..last + 8].copy_from_slice(&(file.len() as u64).to_le_bytes());
        match prove_chunks(&beyond, &checked, 0) {
            Err(e @ OpenExrError::Chunk { .. }) => assert!(e.to_string().contains("outside")),
            other => panic!("{other:?}"),
        }
    }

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
