//! The Radiance HDR reader must never panic, and whatever it accepts has
//! the texels its resolution line claims, within the limits.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_dataset::envmap::{HDR_MAX_SIDE, HDR_MAX_TEXELS, read_hdr};

fuzz_target!(|data: &[u8]| {
    if let Ok(map) = read_hdr(data) {
        assert_eq!(map.texels.len(), map.width * map.height);
        assert!(map.width.max(map.height) <= HDR_MAX_SIDE);
        assert!(map.texels.len() <= HDR_MAX_TEXELS);
    }
});
