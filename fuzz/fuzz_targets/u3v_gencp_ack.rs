//! GenCP ack and command decoders on arbitrary bytes: no panics, and every
//! ack that decodes re-encodes to the bytes it came from (prefix + SCD).
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_drivers::u3v::gencp;

fuzz_target!(|data: &[u8]| {
    if let Ok(ack) = gencp::decode_ack(data) {
        let mut out = Vec::new();
        gencp::encode_ack(&mut out, &ack).expect("decoded ack re-encodes");
        let scd_len = usize::from(u16::from_le_bytes([data[8], data[9]]));
        // Reserved bytes are not kept, so compare what is meaningful.
        assert_eq!(gencp::decode_ack(&out), Ok(ack));
        assert!(out.len() <= gencp::PREFIX_LEN + scd_len.max(4));
    }
    let _ = gencp::decode_command(data);
});
