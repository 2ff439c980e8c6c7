//! The GenICam XML location in the first URL register, and zipped XML.

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum XmlUrlError {
    #[error("GenICam URL `{url}` is not `Local:<name>;<hex address>;<hex length>`")]
    Unsupported { url: String },
    #[error("GenICam XML file `{name}` of {length} bytes exceeds the {max}-byte limit")]
    TooLarge { name: String, length: u64, max: u64 },
    #[error("zipped GenICam XML: {reason}")]
    Zip { reason: String },
    #[error("GenICam XML is not UTF-8: {reason}")]
    NotUtf8 { reason: String },
}

/// Refuses absurd lengths from device data before allocating.
pub const MAX_XML_LEN: u64 = 16 << 20;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LocalUrl {
    pub file_name: String,
    pub address: u64,
    pub length: u64,
}

impl LocalUrl {
    pub fn is_zip(&self) -> bool {
        self.file_name.to_ascii_lowercase().ends_with(".zip")
    }
}

/// Parses `Local:name;address;length` (hex, with or without `0x`; an
/// optional `?SchemaVersion=` suffix is ignored).
pub fn parse_local_url(raw: &[u8]) -> Result<LocalUrl, XmlUrlError> {
    let end = raw.iter().position(|&b| b == 0).unwrap_or(raw.len());
    let url = String::from_utf8_lossy(&raw[..end]).trim().to_string();
    let bad = || XmlUrlError::Unsupported { url: url.clone() };
    let rest = url
        .get(..6)
        .filter(|p| p.eq_ignore_ascii_case("local:"))
        .map(|_| &url[6..])
        .ok_or_else(bad)?;
    let rest = rest.split('?').next().unwrap_or(rest);
    let mut parts = rest.split(';');
    let (Some(name), Some(addr), Some(len), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(bad());
    };
    let hex = |s: &str| {
        let s = s.trim();
        let s = s
            .strip_prefix("0x")
            .or_else(|| s.strip_prefix("0X"))
            .unwrap_or(s);
        u64::from_str_radix(s, 16).ok()
    };
    let (Some(address), Some(length)) = (hex(addr), hex(len)) else {
        return Err(bad());
    };
    let name = name.trim_start_matches('/');
    if length > MAX_XML_LEN {
        return Err(XmlUrlError::TooLarge {
            name: name.into(),
            length,
            max: MAX_XML_LEN,
        });
    }
    Ok(LocalUrl {
        file_name: name.into(),
        address,
        length,
    })
}

fn le16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// The first file of a zip archive, from its local file header (stored or
/// deflated). Sizes come from the central directory when the local header
/// defers them (flag bit 3).
pub fn unzip_first(zip: &[u8]) -> Result<Vec<u8>, XmlUrlError> {
    let err = |reason: &str| XmlUrlError::Zip {
        reason: reason.into(),
    };
    if zip.len() < 30 || le32(zip, 0) != 0x0403_4B50 {
        return Err(err("no local file header signature"));
    }
    let flags = le16(zip, 6);
    let method = le16(zip, 8);
    let mut compressed = le32(zip, 18) as usize;
    let name_len = usize::from(le16(zip, 26));
    let extra_len = usize::from(le16(zip, 28));
    let start = 30 + name_len + extra_len;
    if flags & 0x0008 != 0 || compressed == 0 {
        // Sizes follow the data; take them from the central directory.
        let cd = zip
            .windows(4)
            .position(|w| w == [0x50, 0x4B, 0x01, 0x02])
            .ok_or_else(|| err("sizes deferred and no central directory"))?;
        if cd + 46 > zip.len() {
            return Err(err("truncated central directory"));
        }
        compressed = le32(zip, cd + 20) as usize;
    }
    let data = zip
        .get(start..start.saturating_add(compressed))
        .ok_or_else(|| err("file data runs past the archive"))?;
    match method {
        0 => Ok(data.to_vec()),
        8 => miniz_oxide::inflate::decompress_to_vec_with_limit(data, MAX_XML_LEN as usize)
            .map_err(|e| err(&format!("inflate failed: {e:?}"))),
        m => Err(err(&format!(
            "compression method {m} is not stored (0) or deflate (8)"
        ))),
    }
}

/// The XML text of a fetched file, unzipping when the URL names a zip.
pub fn xml_text(url: &LocalUrl, bytes: Vec<u8>) -> Result<String, XmlUrlError> {
    let bytes = if url.is_zip() {
        unzip_first(&bytes)?
    } else {
        bytes
    };
    let mut s = String::from_utf8(bytes).map_err(|e| XmlUrlError::NotUtf8 {
        reason: e.to_string(),
    })?;
    // Devices pad the file region with NULs.
    while s.ends_with('\0') {
        s.pop();
    }
    Ok(s)
}
