//! The LED bus decoders must never panic, and whatever they accept must
//! re-encode to bytes that decode to the same frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_drivers::led::protocol::{Decoded, FrameDecoder, decode_frame, decode_raw, encode_frame};

fuzz_target!(|data: &[u8]| {
    let _ = decode_raw(data);
    if let Ok(frame) = decode_frame(data) {
        let bytes = encode_frame(&frame).expect("a decoded frame re-encodes");
        assert_eq!(decode_frame(&bytes[1..bytes.len() - 1]), Ok(frame));
    }
    let mut decoder = FrameDecoder::new();
    decoder.push(data, |d| {
        if let Decoded::Frame(f) = d {
            assert!(encode_frame(&f).is_ok());
        }
    });
});
