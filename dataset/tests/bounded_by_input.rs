//! Bounded by the input (issue 27, point 9): no buffer over 64 MiB is
//! allocated before chunks (EXR) or scanlines (HDR) that decode to that
//! much have been read.
//!
//! Each hostile file is a header the size check of `openexr::check_header`
//! accepted before this point was fixed (its pixel data fits the file's
//! size times the codec's densest expansion), claiming a window whose
//! buffers are gigabytes, followed by chunks that cannot decode to it. It
//! is built and decoded in a child process, this test binary run again
//! with [`CASE`] set, under an address-space limit (`ulimit -v`) of the
//! file's size plus [`HEADROOM`]: there, allocating the claimed window
//! fails and aborts the child, so a child that prints a typed error shows
//! that nothing was sized from the header alone. The `limit_is_enforced`
//! test shows the limit does stop a large allocation, and
//! `a_valid_file_decodes_under_the_limit` that it leaves room for a normal
//! decode.

use std::process::Command;

use lightstage_dataset::envmap::{EnvMapError, read_hdr};
use lightstage_dataset::openexr::{self, OpenExrError, RgbImage};

/// The environment variable that makes the `child` test decode a case.
const CASE: &str = "LIGHTSTAGE_BOUNDED_CASE";
/// Address space the child may use beyond the file it builds: room for the
/// test harness and a small decode, far less than any claimed window.
const HEADROOM: u64 = 384 << 20;

/// What the readers may allocate on a header's word alone
/// (`openexr::MAX_UNPROVEN_BYTES`; spelled out so this file also builds
/// against the readers from before this point).
const MAX_UNPROVEN_BYTES: u64 = 64 << 20;

/// Every compression by its byte in the `compression` attribute.
const COMPRESSIONS: [(u8, &str); 12] = [
    (0, "NONE"),
    (1, "RLE"),
    (2, "ZIPS"),
    (3, "ZIP"),
    (4, "PIZ"),
    (5, "PXR24"),
    (6, "B44"),
    (7, "B44A"),
    (8, "DWAA"),
    (9, "DWAB"),
    (10, "HTJ2K256"),
    (11, "HTJ2K32"),
];

/// `openexr::max_expansion` as it was before this point: the header check
/// accepted pixel data up to the file's size times this.
fn old_max_expansion(compression: u8) -> u64 {
    match compression {
        0 => 1,
        1 => 64,
        2 | 3 => 1032,
        4 => 454,
        5 => 1032 * 4 / 3 + 1,
        6 => 3,
        7 => 11,
        _ => 1032 * 64,
    }
}

fn lines_per_block(compression: u8) -> usize {
    match compression {
        0..=2 => 1,
        3 | 5 => 16,
        9 | 10 => 256,
        _ => 32,
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Chunks {
    /// An offset table of zeros, then zeros up to the file's size.
    ZeroTable,
    /// One chunk per block, empty, then zeros up to the file's size.
    Empty,
    /// One chunk per block, of garbage, together as large as the header
    /// check asks (uncompressed: one byte short of its block).
    Garbage,
}

/// A hostile scanline EXR: `B`, `G`, `R` HALF channels over `width` x
/// `height`, `compression`, and chunks as `chunks` says.
#[derive(Debug, Clone, Copy)]
struct Exr {
    compression: u8,
    chunks: Chunks,
    width: usize,
    height: usize,
}

fn attr(out: &mut Vec<u8>, name: &str, ty: &str, value: &[u8]) {
    for s in [name, ty] {
        out.extend_from_slice(s.as_bytes());
        out.push(0);
    }
    out.extend_from_slice(&(value.len() as i32).to_le_bytes());
    out.extend_from_slice(value);
}

impl Exr {
    fn new(compression: u8, chunks: Chunks) -> Self {
        // Uncompressed data must fit the file itself: a smaller window,
        // still twice the address space left for the decode as f32 RGB.
        let height = if compression == 0 { 5462 } else { 8192 };
        Self {
            compression,
            chunks,
            width: 16_384,
            height,
        }
    }

    fn header(&self) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&20_000_630u32.to_le_bytes());
        out.extend_from_slice(&2u32.to_le_bytes());
        let mut list = Vec::new();
        for c in ["B", "G", "R"] {
            list.extend_from_slice(c.as_bytes());
            list.push(0);
            list.extend_from_slice(&1i32.to_le_bytes()); // HALF
            list.extend_from_slice(&[0; 4]);
            list.extend_from_slice(&1i32.to_le_bytes());
            list.extend_from_slice(&1i32.to_le_bytes());
        }
        list.push(0);
        attr(&mut out, "channels", "chlist", &list);
        attr(&mut out, "compression", "compression", &[self.compression]);
        let window: Vec<u8> = [0, 0, self.width as i32 - 1, self.height as i32 - 1]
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
        out
    }

    fn blocks(&self) -> usize {
        self.height.div_ceil(lines_per_block(self.compression))
    }

    /// Bytes of one block's samples, uncompressed.
    fn block_bytes(&self, block: usize) -> usize {
        let lines = lines_per_block(self.compression);
        lines.min(self.height - block * lines) * self.width * 6
    }

    fn sample_bytes(&self) -> u64 {
        (self.width * self.height * 6) as u64
    }

    /// The fewest file bytes the old header check accepted for the window.
    fn min_len(&self) -> usize {
        self.sample_bytes()
            .div_ceil(old_max_expansion(self.compression)) as usize
    }

    /// The payload size of each garbage chunk.
    fn garbage_len(&self, block: usize) -> usize {
        if self.compression == 0 {
            self.block_bytes(block) - 1
        } else {
            self.min_len().div_ceil(self.blocks()) + 1
        }
    }

    fn len(&self) -> usize {
        let table = self.header().len() + 8 * self.blocks();
        let chunks = match self.chunks {
            Chunks::ZeroTable => 0,
            Chunks::Empty => 8 * self.blocks(),
            Chunks::Garbage => (0..self.blocks()).map(|b| 8 + self.garbage_len(b)).sum(),
        };
        (table + chunks).max(self.min_len())
    }

    /// The file, zeros where nothing is written (so the pages of a large
    /// file stay untouched).
    fn build(&self) -> Vec<u8> {
        let header = self.header();
        let mut file = vec![0u8; self.len()];
        file[..header.len()].copy_from_slice(&header);
        let mut at = header.len() + 8 * self.blocks();
        for block in 0..self.blocks() {
            let entry = header.len() + 8 * block;
            let size = match self.chunks {
                Chunks::ZeroTable => continue,
                Chunks::Empty => 0,
                Chunks::Garbage => self.garbage_len(block),
            };
            file[entry..entry + 8].copy_from_slice(&(at as u64).to_le_bytes());
            let y = (block * lines_per_block(self.compression)) as i32;
            file[at..at + 4].copy_from_slice(&y.to_le_bytes());
            file[at + 4..at + 8].copy_from_slice(&(size as i32).to_le_bytes());
            let garbage = size.min(64);
            file[at + 8..at + 8 + garbage].fill(0xff);
            at += 8 + size;
        }
        file
    }
}

/// A hostile Radiance HDR: 32767 x 8192 texels claimed by as few bytes as
/// RLE scanlines of that width could take.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Hdr {
    /// All zeros: flat scanlines of black, running out after 129 rows.
    Zeros,
    /// Every scanline an RLE header, then a literal of 0 texels.
    BadRle,
}

impl Hdr {
    const WIDTH: usize = 32_767;
    const HEIGHT: usize = 8192;

    fn prefix() -> Vec<u8> {
        format!(
            "#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {} +X {}\n",
            Self::HEIGHT,
            Self::WIDTH
        )
        .into_bytes()
    }

    fn len(self) -> usize {
        let line = 4 + 4 * 2 * Self::WIDTH.div_ceil(127);
        Self::prefix().len() + line * Self::HEIGHT
    }

    fn build(self) -> Vec<u8> {
        let prefix = Self::prefix();
        let mut file = vec![0u8; self.len()];
        file[..prefix.len()].copy_from_slice(&prefix);
        if self == Self::BadRle {
            let line = 4 + 4 * 2 * Self::WIDTH.div_ceil(127);
            for row in 0..Self::HEIGHT {
                let at = prefix.len() + row * line;
                file[at..at + 4].copy_from_slice(&[2, 2, 0x7f, 0xff]);
            }
        }
        file
    }
}

/// What the child decodes, named so it can travel in an environment
/// variable.
#[derive(Debug, Clone, Copy)]
enum Case {
    Rgb(Exr),
    Channels(Exr),
    Hdr(Hdr),
    /// A small valid ZIP file: the limit leaves room for a real decode.
    ValidExr,
    /// An allocation of twice the headroom: the limit is enforced.
    Allocate,
}

fn chunks_name(chunks: Chunks) -> &'static str {
    match chunks {
        Chunks::ZeroTable => "zero-table",
        Chunks::Empty => "empty",
        Chunks::Garbage => "garbage",
    }
}

impl Case {
    fn name(self) -> String {
        let exr = |e: Exr| format!("{}-{}", e.compression, chunks_name(e.chunks));
        match self {
            Case::Rgb(e) => format!("rgb-{}", exr(e)),
            Case::Channels(e) => format!("channels-{}", exr(e)),
            Case::Hdr(Hdr::Zeros) => "hdr-zeros".into(),
            Case::Hdr(Hdr::BadRle) => "hdr-bad-rle".into(),
            Case::ValidExr => "valid-exr".into(),
            Case::Allocate => "allocate".into(),
        }
    }

    fn parse(name: &str) -> Self {
        match name {
            "hdr-zeros" => return Case::Hdr(Hdr::Zeros),
            "hdr-bad-rle" => return Case::Hdr(Hdr::BadRle),
            "valid-exr" => return Case::ValidExr,
            "allocate" => return Case::Allocate,
            _ => {}
        }
        let mut parts = name.splitn(3, '-');
        let (Some(kind), Some(compression), Some(chunks)) =
            (parts.next(), parts.next(), parts.next())
        else {
            panic!("case {name}");
        };
        let chunks = [Chunks::ZeroTable, Chunks::Empty, Chunks::Garbage]
            .into_iter()
            .find(|c| chunks_name(*c) == chunks)
            .unwrap_or_else(|| panic!("case {name}"));
        let exr = Exr::new(compression.parse().unwrap(), chunks);
        match kind {
            "rgb" => Case::Rgb(exr),
            "channels" => Case::Channels(exr),
            _ => panic!("case {name}"),
        }
    }

    fn file_len(self) -> usize {
        match self {
            Case::Rgb(e) | Case::Channels(e) => e.len(),
            Case::Hdr(h) => h.len(),
            Case::ValidExr | Case::Allocate => 0,
        }
    }
}

fn exr_outcome<T>(result: Result<T, OpenExrError>, size: impl Fn(&T) -> (usize, usize)) -> String {
    match result {
        Ok(image) => {
            let (w, h) = size(&image);
            format!("Ok({w}x{h})")
        }
        Err(e) => format!("Err({e:?})"),
    }
}

fn hdr_outcome(result: Result<lightstage_dataset::envmap::EnvMap, EnvMapError>) -> String {
    match result {
        Ok(map) => format!("Ok({}x{})", map.width, map.height),
        Err(e) => format!("Err({e:?})"),
    }
}

/// The child's side: does nothing unless [`CASE`] is set.
#[test]
fn child() {
    let Ok(name) = std::env::var(CASE) else {
        return;
    };
    let outcome = match Case::parse(&name) {
        Case::Rgb(e) => exr_outcome(openexr::decode_rgb(&e.build()), |i: &RgbImage| {
            (i.width, i.height)
        }),
        Case::Channels(e) => exr_outcome(openexr::decode_channels(&e.build()), |i| {
            (i.width, i.height)
        }),
        Case::Hdr(h) => hdr_outcome(read_hdr(&h.build())),
        Case::ValidExr => {
            let image = RgbImage {
                width: 4,
                height: 3,
                pixels: vec![[0.5, 1.0, 2.0]; 12],
            };
            let file = openexr::encode_rgb(&image).unwrap();
            exr_outcome(openexr::decode_rgb(&file), |i: &RgbImage| {
                (i.width, i.height)
            })
        }
        Case::Allocate => {
            let big = vec![1u8; 2 * HEADROOM as usize];
            format!("Ok({})", big.iter().map(|&b| b as usize).sum::<usize>())
        }
    };
    println!("OUTCOME {outcome}");
}

/// Runs `case` in a child under `ulimit -v` of its file plus [`HEADROOM`]:
/// the child's `OUTCOME` line, or `Err(...)` with how it died.
fn run(case: Case) -> Result<String, String> {
    let limit_kib = (case.file_len() as u64 + HEADROOM) / 1024;
    let out = Command::new("sh")
        .arg("-c")
        .arg(r#"ulimit -v "$1" && exec "$0" --exact child --nocapture --test-threads=1"#)
        .arg(std::env::current_exe().unwrap())
        .arg(limit_kib.to_string())
        .env(CASE, case.name())
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The harness's own lines are noise; the allocator's or a panic's are
    // the reason.
    let why: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("memory allocation") || l.contains("panicked") || l.contains("rror"))
        .take(3)
        .collect();
    match stdout
        .lines()
        .find_map(|l| l.split_once("OUTCOME ").map(|(_, o)| o))
    {
        Some(outcome) if out.status.success() => Ok(outcome.to_string()),
        _ => Err(format!(
            "{}: {} under ulimit -v {limit_kib}: {}",
            case.name(),
            out.status,
            why.join(" / ")
        )),
    }
}

/// Runs every case, then fails listing each that died or was not a
/// typed error starting with its expected prefix.
fn check_all(cases: impl IntoIterator<Item = (Case, &'static str)>) {
    let mut failures = Vec::new();
    for (case, want) in cases {
        match run(case) {
            Ok(outcome) if outcome.starts_with(want) => {
                eprintln!("{}: {outcome}", case.name());
            }
            Ok(outcome) => failures.push(format!("{}: {outcome}, wanted {want}", case.name())),
            Err(died) => failures.push(died),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The typed error each hostile EXR must give: HTJ2K is refused at the
/// header, whatever the chunks; otherwise by what is wrong with them.
fn exr_want(compression: u8, chunks: Chunks) -> &'static str {
    if compression >= 10 {
        return "Err(Unsupported { layer: 0, field: \"compression\"";
    }
    match chunks {
        Chunks::ZeroTable => "Err(Chunk {",
        Chunks::Empty => "Err(Limit { layer: 0, field: \"chunk pixel bytes\"",
        Chunks::Garbage if compression == 0 => "Err(Limit { layer: 0, field: \"chunk pixel bytes\"",
        Chunks::Garbage => "Err(Decode(",
    }
}

fn exr_cases(chunks: Chunks) -> Vec<(Case, &'static str)> {
    COMPRESSIONS
        .iter()
        .flat_map(|&(c, _)| {
            let exr = Exr::new(c, chunks);
            let want = exr_want(c, chunks);
            [(Case::Rgb(exr), want), (Case::Channels(exr), want)]
        })
        .collect()
}

#[test]
fn limit_is_enforced() {
    let died = run(Case::Allocate).unwrap_err();
    assert!(died.contains("memory allocation"), "{died}");
}

#[test]
fn a_valid_file_decodes_under_the_limit() {
    assert_eq!(run(Case::ValidExr).unwrap(), "Ok(4x3)");
}

#[test]
fn the_hostile_exr_files_are_what_the_old_header_check_accepted() {
    // Each file holds the bytes the old check asked for its window; the
    // window's f32 RGB is more than the address space the child has.
    for (c, name) in COMPRESSIONS {
        for chunks in [Chunks::ZeroTable, Chunks::Empty, Chunks::Garbage] {
            let exr = Exr::new(c, chunks);
            let len = exr.len() as u64;
            assert!(len * old_max_expansion(c) >= exr.sample_bytes(), "{name}");
            assert!(
                (exr.width * exr.height * 12) as u64 > len + HEADROOM,
                "{name}"
            );
            if c != 0 {
                assert!(len < 300 << 20, "{name}: {len} bytes");
            }
        }
    }
    // The issue's example: a DWAA file under 20 KB asking for gigabytes.
    let dwaa = Exr::new(8, Chunks::Empty);
    assert!(dwaa.len() < 20_000, "{} bytes", dwaa.len());
}

#[test]
fn an_exr_offset_table_of_zeros_is_refused_before_the_window_is_allocated() {
    check_all(exr_cases(Chunks::ZeroTable));
}

#[test]
fn empty_exr_chunks_are_refused_before_the_window_is_allocated() {
    check_all(exr_cases(Chunks::Empty));
}

#[test]
fn exr_chunks_of_garbage_are_refused_before_the_window_is_allocated() {
    check_all(exr_cases(Chunks::Garbage));
}

#[test]
fn hostile_hdr_scanlines_are_refused_before_the_texels_are_allocated() {
    check_all([
        (Case::Hdr(Hdr::Zeros), "Err(Truncated { row: 129 })"),
        (
            Case::Hdr(Hdr::BadRle),
            "Err(BadScanline { row: 0, message: \"literal of 0\" })",
        ),
    ]);
}

/// Files whose buffers exceed what the header alone may size still decode
/// once their chunks or scanlines have: ZIP and uncompressed EXR, by both
/// readers, and an HDR of RLE scanlines.
#[test]
fn large_valid_files_still_decode_after_their_data_is_proven() {
    let (width, height) = (2400, 2400);
    assert!((width * height * 12) as u64 > MAX_UNPROVEN_BYTES);
    let image = RgbImage {
        width,
        height,
        pixels: (0..width * height)
            .map(|i| [(i % width) as f32, (i / width) as f32, 0.5])
            .collect(),
    };
    for file in [
        openexr::encode_rgb(&image).unwrap(),
        openexr::encode_rgb_uncompressed(&image).unwrap(),
    ] {
        assert!(openexr::decode_rgb(&file).unwrap() == image);
        let channels = openexr::decode_channels(&file).unwrap();
        assert_eq!((channels.width, channels.height), (width, height));
        let g = channels.channel("G").unwrap();
        assert_eq!((g[0], g[width * height - 1]), (0.0, (height - 1) as f32));
    }

    // 4096 x 2048 texels, 96 MiB as f32 RGB, in 549 KB of runs: each row
    // has red (its row number mod 256), green 7, blue 9, exponent 136.
    let (width, height) = (4096usize, 2048usize);
    assert!((width * height * 12) as u64 > MAX_UNPROVEN_BYTES);
    let mut file =
        format!("#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y {height} +X {width}\n").into_bytes();
    for row in 0..height {
        file.extend_from_slice(&[2, 2, (width >> 8) as u8, width as u8]);
        for value in [(row % 256) as u8, 7, 9, 136] {
            let mut left = width;
            while left > 0 {
                let run = left.min(127);
                file.extend_from_slice(&[128 + run as u8, value]);
                left -= run;
            }
        }
    }
    let map = read_hdr(&file).unwrap();
    assert_eq!(map.texels.len(), width * height);
    for (i, texel) in map.texels.iter().enumerate().step_by(4099) {
        assert_eq!(*texel, [((i / width) % 256) as f32, 7.0, 9.0], "texel {i}");
    }
}
