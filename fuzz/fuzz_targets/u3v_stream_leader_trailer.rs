//! Stream leader/trailer decoders, the classifier and the chunk walker on
//! arbitrary bytes: no panics, and a decoded leader/trailer round-trips.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_drivers::u3v::stream;

fuzz_target!(|data: &[u8]| {
    let _ = stream::classify(data);
    if let Ok(leader) = stream::decode_leader(data) {
        let again = stream::encode_leader(&leader);
        let decoded = stream::decode_leader(&again).expect("re-decodes");
        assert_eq!(decoded.block_id, leader.block_id);
        assert_eq!(decoded.timestamp, leader.timestamp);
    }
    if let Ok(trailer) = stream::decode_trailer(data) {
        let mut out = Vec::new();
        stream::encode_trailer(&trailer, &mut out);
        let decoded = stream::decode_trailer(&out).expect("re-decodes");
        assert_eq!(decoded.block_id, trailer.block_id);
        assert_eq!(decoded.status, trailer.status);
        assert_eq!(decoded.valid_payload_size, trailer.valid_payload_size);
    }
    let mut total = 0usize;
    for chunk in stream::chunks(data) {
        total += chunk.data.len() + 8;
    }
    assert!(total <= data.len());
});
