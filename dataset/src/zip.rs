//! A minimal writer of stored (uncompressed) ZIP archives, with ZIP64.
//!
//! Goliath keeps each camera's images in one `cam{ID}.zip` read with
//! Python's `zipfile`; PNG and EXR are compressed already, so entries are
//! stored, which also lets a reader seek straight to an entry's bytes.
//! Layout per APPNOTE 6.3: a local header and the data for each entry, then
//! the central directory, then (when any field overflows) the ZIP64 end
//! record and its locator, then the classic end record. Every entry is
//! written whole, so its CRC and size are known before its header and no
//! data descriptors are needed.

use std::io::{self, Seek, Write};

const LOCAL_HEADER: u32 = 0x0403_4b50;
const CENTRAL_HEADER: u32 = 0x0201_4b50;
const END_OF_CENTRAL: u32 = 0x0605_4b50;
const ZIP64_END: u32 = 0x0606_4b50;
const ZIP64_LOCATOR: u32 = 0x0706_4b50;
const ZIP64_EXTRA: u16 = 0x0001;
/// Version 4.5: ZIP64. 2.0 otherwise.
const VERSION_ZIP64: u16 = 45;
const VERSION_PLAIN: u16 = 20;
/// Made by: Unix (3), so the external attributes carry a file mode.
const MADE_BY_UNIX: u16 = 3 << 8;
/// DOS date of 1980-01-01, the earliest ZIP can say: entries carry no
/// wall-clock time, so an export is byte-identical when re-run.
const DOS_DATE: u16 = (1 << 5) | 1;
const U32_LIMIT: u64 = 0xFFFF_FFFF;
const U16_LIMIT: u64 = 0xFFFF;

/// CRC-32 (IEEE 802.3, reflected, polynomial 0xEDB88320), as ZIP uses it.
pub fn crc32(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut table = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            table[i] = c;
            i += 1;
        }
        table
    };
    let mut c = !0u32;
    for &b in bytes {
        c = TABLE[((c ^ u32::from(b)) & 0xFF) as usize] ^ (c >> 8);
    }
    !c
}

#[derive(Debug, thiserror::Error)]
pub enum ZipError {
    #[error("zip entry name `{name}`: {reason}")]
    Name { name: String, reason: &'static str },
    #[error("zip entry `{0}` was already written")]
    Duplicate(String),
    #[error(transparent)]
    Io(#[from] io::Error),
}

#[derive(Debug)]
struct Entry {
    name: String,
    crc: u32,
    size: u64,
    offset: u64,
}

/// Writes a stored ZIP archive entry by entry; [`ZipWriter::finish`] writes
/// the central directory. It never seeks: every entry is whole before its
/// header is written, so the running offset is all it needs, and the sink
/// can be a plain stream (an object store's multipart upload).
#[derive(Debug)]
pub struct ZipWriter<W: Write> {
    out: W,
    entries: Vec<Entry>,
    offset: u64,
    force_zip64: bool,
}

impl<W: Write + Seek> ZipWriter<W> {
    /// An archive starting at `out`'s current position.
    pub fn new(mut out: W) -> Result<Self, ZipError> {
        let offset = out.stream_position()?;
        Ok(ZipWriter::at_offset(out, offset))
    }
}

impl<W: Write> ZipWriter<W> {
    /// An archive over a plain stream whose first byte is byte 0 of the
    /// file (an upload, a new file).
    pub fn streamed(out: W) -> Self {
        Self::at_offset(out, 0)
    }

    /// An archive whose first byte lands at `offset` of the file.
    pub fn at_offset(out: W, offset: u64) -> Self {
        Self {
            out,
            entries: Vec::new(),
            offset,
            force_zip64: false,
        }
    }

    /// Writes ZIP64 fields and records even where the classic ones would
    /// do, so the ZIP64 path is testable without 4 GiB files.
    pub fn force_zip64(mut self) -> Self {
        self.force_zip64 = true;
        self
    }

    /// Appends one stored entry. Names use `/` and are relative.
    pub fn add(&mut self, name: &str, data: &[u8]) -> Result<(), ZipError> {
        let bad = |reason| ZipError::Name {
            name: name.to_owned(),
            reason,
        };
        if name.is_empty() || name.len() > usize::from(u16::MAX) - 1 {
            return Err(bad("must be 1 to 65534 bytes"));
        }
        if name.starts_with('/') || name.contains('\\') || name.split('/').any(|p| p == "..") {
            return Err(bad("must be relative, with `/` separators and no `..`"));
        }
        if self.entries.iter().any(|e| e.name == name) {
            return Err(ZipError::Duplicate(name.to_owned()));
        }
        let size = data.len() as u64;
        let crc = crc32(data);
        let zip64 = self.force_zip64 || size >= U32_LIMIT;
        let mut header = Vec::with_capacity(30 + name.len() + 20);
        put32(&mut header, LOCAL_HEADER);
        put16(
            &mut header,
            if zip64 { VERSION_ZIP64 } else { VERSION_PLAIN },
        );
        put16(&mut header, 0); // flags
        put16(&mut header, 0); // method: stored
        put16(&mut header, 0); // time
        put16(&mut header, DOS_DATE);
        put32(&mut header, crc);
        let field = if zip64 { U32_LIMIT as u32 } else { size as u32 };
        put32(&mut header, field); // compressed size
        put32(&mut header, field); // uncompressed size
        put16(&mut header, name.len() as u16);
        put16(&mut header, if zip64 { 20 } else { 0 });
        header.extend_from_slice(name.as_bytes());
        if zip64 {
            // The local ZIP64 extra holds both sizes, uncompressed first.
            put16(&mut header, ZIP64_EXTRA);
            put16(&mut header, 16);
            put64(&mut header, size);
            put64(&mut header, size);
        }
        self.out.write_all(&header)?;
        self.out.write_all(data)?;
        self.entries.push(Entry {
            name: name.to_owned(),
            crc,
            size,
            offset: self.offset,
        });
        self.offset += header.len() as u64 + size;
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Writes the central directory and the end records; returns the sink.
    pub fn finish(mut self) -> Result<W, ZipError> {
        let cd_start = self.offset;
        let mut cd = Vec::new();
        for e in &self.entries {
            let big_size = self.force_zip64 || e.size >= U32_LIMIT;
            let big_offset = self.force_zip64 || e.offset >= U32_LIMIT;
            let mut extra = Vec::new();
            // Only the overflowing fields go in the extra, in this order.
            if big_size {
                put64(&mut extra, e.size);
                put64(&mut extra, e.size);
            }
            if big_offset {
                put64(&mut extra, e.offset);
            }
            let zip64 = !extra.is_empty();
            put32(&mut cd, CENTRAL_HEADER);
            put16(&mut cd, MADE_BY_UNIX | VERSION_ZIP64);
            put16(&mut cd, if zip64 { VERSION_ZIP64 } else { VERSION_PLAIN });
            put16(&mut cd, 0); // flags
            put16(&mut cd, 0); // method
            put16(&mut cd, 0); // time
            put16(&mut cd, DOS_DATE);
            put32(&mut cd, e.crc);
            let size = if big_size {
                U32_LIMIT as u32
            } else {
                e.size as u32
            };
            put32(&mut cd, size);
            put32(&mut cd, size);
            put16(&mut cd, e.name.len() as u16);
            put16(&mut cd, if zip64 { extra.len() as u16 + 4 } else { 0 });
            put16(&mut cd, 0); // comment length
            put16(&mut cd, 0); // disk number
            put16(&mut cd, 0); // internal attributes
            put32(&mut cd, 0o100_644 << 16); // regular file, rw-r--r--
            put32(
                &mut cd,
                if big_offset {
                    U32_LIMIT as u32
                } else {
                    e.offset as u32
                },
            );
            cd.extend_from_slice(e.name.as_bytes());
            if zip64 {
                put16(&mut cd, ZIP64_EXTRA);
                put16(&mut cd, extra.len() as u16);
                cd.extend_from_slice(&extra);
            }
        }
        let cd_size = cd.len() as u64;
        let count = self.entries.len() as u64;
        let zip64_end =
            self.force_zip64 || count >= U16_LIMIT || cd_start >= U32_LIMIT || cd_size >= U32_LIMIT;
        if zip64_end {
            let record_at = cd_start + cd_size;
            put32(&mut cd, ZIP64_END);
            put64(&mut cd, 44); // size of the rest of this record
            put16(&mut cd, MADE_BY_UNIX | VERSION_ZIP64);
            put16(&mut cd, VERSION_ZIP64);
            put32(&mut cd, 0); // this disk
            put32(&mut cd, 0); // disk of the central directory
            put64(&mut cd, count);
            put64(&mut cd, count);
            put64(&mut cd, cd_size);
            put64(&mut cd, cd_start);
            put32(&mut cd, ZIP64_LOCATOR);
            put32(&mut cd, 0);
            put64(&mut cd, record_at);
            put32(&mut cd, 1); // total disks
        }
        put32(&mut cd, END_OF_CENTRAL);
        put16(&mut cd, 0);
        put16(&mut cd, 0);
        let short_count = if zip64_end {
            U16_LIMIT as u16
        } else {
            count as u16
        };
        put16(&mut cd, short_count);
        put16(&mut cd, short_count);
        put32(
            &mut cd,
            if zip64_end {
                U32_LIMIT as u32
            } else {
                cd_size as u32
            },
        );
        put32(
            &mut cd,
            if zip64_end {
                U32_LIMIT as u32
            } else {
                cd_start as u32
            },
        );
        put16(&mut cd, 0); // comment length
        self.out.write_all(&cd)?;
        self.out.flush()?;
        Ok(self.out)
    }
}

fn put16(out: &mut Vec<u8>, v: u16) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}

#[cfg(test)]
mod tests {
    use std::io::Cursor;

    use super::*;

    #[test]
    fn crc32_matches_the_check_value() {
        // The standard check value of CRC-32/ISO-HDLC.
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn a_classic_archive_has_its_entries_at_their_offsets() {
        let mut zip = ZipWriter::new(Cursor::new(Vec::new())).unwrap();
        zip.add("cam1/000000.png", b"abc").unwrap();
        zip.add("cam1/000001.png", b"").unwrap();
        let bytes = zip.finish().unwrap().into_inner();
        // Local header of entry 0 at 0, its data after the 30 + 15 bytes.
        assert_eq!(&bytes[0..4], &LOCAL_HEADER.to_le_bytes());
        assert_eq!(&bytes[45..48], b"abc");
        let end = bytes.len() - 22;
        assert_eq!(&bytes[end..end + 4], &END_OF_CENTRAL.to_le_bytes());
        let u16_at = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
        let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
        assert_eq!(u16_at(end + 10), 2);
        let cd_start = u32_at(end + 16) as usize;
        assert_eq!(
            &bytes[cd_start..cd_start + 4],
            &CENTRAL_HEADER.to_le_bytes()
        );
        assert_eq!(u32_at(cd_start + 16), crc32(b"abc"));
    }

    /// A sink that only writes: no `Seek`, as an upload stream.
    struct StreamOnly(Vec<u8>);

    impl Write for StreamOnly {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            self.0.write(buf)
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_plain_stream_gets_the_same_bytes_as_a_seekable_sink() {
        fn write<W: Write>(zip: &mut ZipWriter<W>) {
            zip.add("cam3/000000.png", b"first").unwrap();
            zip.add("cam3/000001.png", b"second entry").unwrap();
        }
        let mut seekable = ZipWriter::new(Cursor::new(Vec::new())).unwrap();
        write(&mut seekable);
        let mut stream = ZipWriter::streamed(StreamOnly(Vec::new()));
        write(&mut stream);
        let a = seekable.finish().unwrap().into_inner();
        let b = stream.finish().unwrap().0;
        assert_eq!(a, b);
        // The second entry's local header sits right after the first's data.
        assert_eq!(
            &b[30 + 15 + 5..30 + 15 + 5 + 4],
            &LOCAL_HEADER.to_le_bytes()
        );
    }

    #[test]
    fn bad_and_duplicate_names_are_refused() {
        let mut zip = ZipWriter::new(Cursor::new(Vec::new())).unwrap();
        zip.add("a", b"1").unwrap();
        assert!(matches!(zip.add("a", b"2"), Err(ZipError::Duplicate(_))));
        for name in ["", "/abs", "x/../y", "a\\b"] {
            assert!(
                matches!(zip.add(name, b""), Err(ZipError::Name { .. })),
                "{name}"
            );
        }
    }
}
