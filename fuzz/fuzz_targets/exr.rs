//! The one EXR reader must never panic, and must allocate nothing over
//! `MAX_UNPROVEN_BYTES` (64 MiB) before chunks that decode to as much have
//! been read: whatever it accepts holds no more pixels than the file's size
//! allows (run with `-malloc_limit_mb=64`; the seeds of `fuzz/seeds.py`
//! include headers that asked for more; see docs/fuzzing.md).
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_dataset::openexr::{MAX_PIXELS, decode_channels, decode_rgb};

fuzz_target!(|data: &[u8]| {
    if let Ok(img) = decode_rgb(data) {
        assert_eq!(img.pixels.len(), img.width * img.height);
        assert!((img.width * img.height) as u64 <= MAX_PIXELS);
    }
    if let Ok(img) = decode_channels(data) {
        assert!(!img.channels.is_empty());
        assert!((img.width * img.height) as u64 <= MAX_PIXELS);
    }
});
