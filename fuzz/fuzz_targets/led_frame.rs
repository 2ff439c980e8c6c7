//! The LED bus decoders must never panic, and whatever they accept must
//! re-encode and decode to the same frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_drivers::led::protocol::{
    Decoded, FrameDecoder, crc16, decode_frame, decode_raw, encode_frame,
};

fn check(frame: lightstage_drivers::led::protocol::Frame) {
    let bytes = encode_frame(&frame).expect("a decoded frame re-encodes");
    assert_eq!(decode_frame(&bytes[1..bytes.len() - 1]), Ok(frame));
}

fuzz_target!(|data: &[u8]| {
    // As received: almost always a CRC or COBS error.
    if let Ok(frame) = decode_frame(data) {
        check(frame);
    }
    // With a valid CRC appended, so the body parsers are reached too.
    let mut raw = data.to_vec();
    raw.extend_from_slice(&crc16(data).to_be_bytes());
    if let Ok(frame) = decode_raw(&raw) {
        check(frame);
    }
    let mut decoder = FrameDecoder::new();
    decoder.push(data, |d| {
        if let Decoded::Frame(f) = d {
            check(f);
        }
    });
});
