//! Hostile image headers: every reader refuses them with a typed error
//! naming the field and the limit, and allocates no more than a small
//! multiple of the file while doing so (measured by a counting allocator).

// The counting allocator is the one place unsafe code is needed: it only
// forwards to the system allocator and records sizes.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use lightstage_dataset::envmap::{EnvMapError, read_hdr};
use lightstage_dataset::openexr::{self, OpenExrError};

struct Counting;

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

fn note_alloc(size: usize) {
    let _ = LIVE.try_with(|live| {
        let now = live.get() + size;
        live.set(now);
        let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
    });
}

fn note_free(size: usize) {
    let _ = LIVE.try_with(|live| live.set(live.get().saturating_sub(size)));
}

// SAFETY: every call forwards to `System` with the caller's layout.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_alloc(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_alloc(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note_free(layout.size());
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_free(layout.size());
        note_alloc(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f` and returns its result with the most bytes this thread held
/// at once beyond what it held before.
fn peak_of<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    let out = f();
    (out, PEAK.with(Cell::get) - base)
}

/// The most a reader may hold for an `n`-byte file it refuses.
fn bound(n: usize) -> usize {
    64 * 1024 + 16 * n
}

fn attr(out: &mut Vec<u8>, name: &str, ty: &str, value: &[u8]) {
    for s in [name, ty] {
        out.extend_from_slice(s.as_bytes());
        out.push(0);
    }
    out.extend_from_slice(&(value.len() as i32).to_le_bytes());
    out.extend_from_slice(value);
}

/// A single-part scanline header with HALF channels, then `offsets`
/// offset-table entries all pointing at one empty chunk: no pixel data.
fn exr_header(channels: &[&str], compression: u8, w: i32, h: i32, offsets: usize) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(&20_000_630u32.to_le_bytes());
    out.extend_from_slice(&2u32.to_le_bytes());
    let mut list = Vec::new();
    for c in channels {
        list.extend_from_slice(c.as_bytes());
        list.push(0);
        list.extend_from_slice(&1i32.to_le_bytes()); // HALF
        list.extend_from_slice(&[0; 4]);
        list.extend_from_slice(&1i32.to_le_bytes());
        list.extend_from_slice(&1i32.to_le_bytes());
    }
    list.push(0);
    attr(&mut out, "channels", "chlist", &list);
    attr(&mut out, "compression", "compression", &[compression]);
    let window: Vec<u8> = [0, 0, w - 1, h - 1]
        .iter()
        .flat_map(|v: &i32| v.to_le_bytes())
        .collect();
    attr(&mut out, "dataWindow", "box2i", &window);
    attr(&mut out, "displayWindow", "box2i", &window);
    attr(&mut out, "lineOrder", "lineOrder", &[0]);
    attr(&mut out, "pixelAspectRatio", "float", &1f32.to_le_bytes());
    attr(&mut out, "screenWindowCenter", "v2f", &[0; 8]);
    attr(&mut out, "screenWindowWidth", "float", &1f32.to_le_bytes());
    out.push(0);
    // Every offset points just past the table, at an empty chunk.
    let chunk_at = (out.len() + 8 * offsets) as u64;
    for _ in 0..offsets {
        out.extend_from_slice(&chunk_at.to_le_bytes());
    }
    if offsets > 0 {
        out.extend_from_slice(&[0; 8]);
    }
    out
}

fn expect_limit(result: Result<impl std::fmt::Debug, OpenExrError>, field: &str) -> String {
    match result {
        Err(e @ OpenExrError::Limit { field: f, .. }) if f == field => e.to_string(),
        other => panic!("expected a limit on {field}, got {other:?}"),
    }
}

#[test]
fn a_huge_exr_data_window_is_refused_naming_the_side_and_its_limit() {
    let file = exr_header(&["B", "G", "R"], 3, 1 << 29, 1 << 29, 0);
    let (result, peak) = peak_of(|| openexr::decode_rgb(&file));
    let message = expect_limit(result, "dataWindow width");
    assert!(
        message.contains("536870912") && message.contains("32768"),
        "{message}"
    );
    assert!(
        peak <= bound(file.len()),
        "held {peak} bytes for {}",
        file.len()
    );
    let (result, peak) = peak_of(|| openexr::decode_channels(&file));
    expect_limit(result, "dataWindow width");
    assert!(peak <= bound(file.len()), "held {peak} bytes");
}

#[test]
fn an_exr_without_channels_is_refused_before_it_reserves_anything() {
    let file = exr_header(&[], 0, 30_000, 30_000, 0);
    assert!(file.len() < 400, "{} bytes", file.len());
    let (result, peak) = peak_of(|| openexr::decode_channels(&file));
    let message = expect_limit(result, "channels");
    assert!(message.contains("at least 1"), "{message}");
    assert!(peak <= bound(file.len()), "held {peak} bytes");
}

#[test]
fn exr_pixel_data_must_fit_the_file_under_its_compression() {
    // 20000 x 10000 halves: 400 MB uncompressed, 1032 times that of ZIP's
    // densest stream is still far more than a header's few hundred bytes.
    for (compression, name) in [(0u8, "no"), (3, "zip"), (4, "piz")] {
        let file = exr_header(&["B", "G", "R"], compression, 20_000, 10_000, 0);
        let (result, peak) = peak_of(|| openexr::decode_rgb(&file));
        let message = expect_limit(result, "pixel data bytes");
        assert!(message.contains("x the file's"), "{name}: {message}");
        assert!(peak <= bound(file.len()), "{name}: held {peak} bytes");
    }
}

#[test]
fn an_exr_block_over_64_mib_or_a_codec_the_crate_lacks_is_refused_at_the_header() {
    // DWAB compresses 256 scanlines together: 32768 wide in five HALF
    // channels, 80 MiB a block, which the crate would size at once. The
    // padding makes the file large enough for the size check (80 MiB over
    // DWA's 66048 is 1271 bytes).
    let file = exr_header(&["A", "B", "G", "R", "Z"], 9, 32_768, 256, 160);
    assert!(
        file.len() as u64 * openexr::max_expansion(exr::compression::Compression::DWAB(None))
            > 80 << 20
    );
    let message = expect_limit(openexr::check_header(&file), "block bytes");
    assert!(
        message.contains("83886080") && message.contains("67108864"),
        "{message}"
    );
    // HTJ2K (10 and 11): the exr crate reads the header but not the chunks.
    for compression in [10, 11] {
        let file = exr_header(&["B", "G", "R"], compression, 64, 64, 0);
        let message = openexr::decode_rgb(&file).unwrap_err().to_string();
        assert!(
            message.contains("`compression` is HTJ2K") && message.contains("NONE, RLE"),
            "{message}"
        );
    }
}

#[test]
fn a_plausible_header_with_its_offset_table_still_reads_chunks_not_the_header_size() {
    // 64 x 64 uncompressed halves need 24 KiB: a file of the header and
    // its offset table only is refused by size, before the crate sees it.
    let file = exr_header(&["B", "G", "R"], 0, 64, 64, 64);
    expect_limit(openexr::decode_rgb(&file), "pixel data bytes");
    // ZIP could hold that in the file's size: the crate then reads the
    // (zero) offsets and fails on the chunks, with a typed error.
    let file = exr_header(&["B", "G", "R"], 3, 64, 64, 64);
    let (result, peak) = peak_of(|| openexr::decode_rgb(&file));
    assert!(matches!(result, Err(OpenExrError::Decode(_))), "{result:?}");
    assert!(peak <= bound(64 * 64 * 12), "held {peak} bytes");
}

/// What the `exr` crate does on its own with a hostile header: it sizes the
/// layer from the data window before reading a chunk. This is why every
/// read goes through `check_header` first.
#[test]
fn the_exr_crate_alone_reserves_the_whole_data_window_before_reading_a_chunk() {
    use exr::prelude::{ReadChannels, ReadLayers, read};
    let (w, h) = (8_000usize, 8_000usize);
    let file = exr_header(&["Y"], 3, w as i32, h as i32, h / 16);
    let (result, peak) = peak_of(|| {
        read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_buffered(std::io::Cursor::new(&file))
    });
    assert!(result.is_err());
    eprintln!(
        "the exr crate alone held {peak} bytes for a {}-byte file",
        file.len()
    );
    assert!(
        peak >= w * h * 2,
        "the crate held {peak} bytes for a {}-byte file",
        file.len()
    );
    expect_limit(openexr::decode_channels(&file), "pixel data bytes");
}

fn hdr(width: usize, height: usize, data: &[u8]) -> Vec<u8> {
    let mut out =
        format!("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {height} +X {width}\n").into_bytes();
    out.extend_from_slice(data);
    out
}

#[test]
fn an_hdr_header_claiming_more_than_the_file_holds_is_refused_before_allocating() {
    let file = hdr(16_384, 16_384, &[2, 2, 0x40, 0]);
    let (result, peak) = peak_of(|| read_hdr(&file));
    match result {
        Err(e @ EnvMapError::Limit { field, .. }) => {
            assert_eq!(field, "resolution");
            let message = e.to_string();
            assert!(message.contains("16384x16384"), "{message}");
            assert!(message.contains("at least"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    assert!(peak <= bound(file.len()), "held {peak} bytes");
}

#[test]
fn an_hdr_header_beyond_the_sane_limit_is_refused_naming_it() {
    let file = hdr(40_000, 10, &[]);
    match read_hdr(&file) {
        Err(e @ EnvMapError::Limit { field, .. }) => {
            assert_eq!(field, "resolution");
            assert!(e.to_string().contains("32768"), "{e}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_densest_legal_rle_hdr_still_reads() {
    // 254 x 2 texels, each channel of each row two runs of 127: the lower
    // bound the reader derives (4 + 4 * 2 * ceil(w / 127) bytes per row)
    // is met exactly.
    let row: Vec<u8> = [2u8, 2, 0, 254]
        .into_iter()
        .chain((0..4).flat_map(|c| [255, 10 + c, 255, 10 + c]))
        .collect();
    let file = hdr(254, 2, &[row.clone(), row].concat());
    let map = read_hdr(&file).unwrap();
    assert_eq!((map.width, map.height), (254, 2));
    assert_eq!(map.texels.len(), 508);
    // One byte short of that bound is refused by the header check.
    let short = &file[..file.len() - 1];
    assert!(matches!(read_hdr(short), Err(EnvMapError::Limit { .. })));
}
