//! The frame index reader must never panic: the first 8 bytes are a frame
//! number, the rest the bytes read at its offset (a record, or fewer past
//! the end of the file). A decoded record re-encodes to the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_take::{FrameSlot, parse_index_record};

fuzz_target!(|data: &[u8]| {
    let Some((frame, record)) = data.split_first_chunk::<8>() else {
        return;
    };
    let frame = u64::from_le_bytes(*frame);
    let Ok(index) = parse_index_record(frame, record) else {
        return;
    };
    if index.slot == FrameSlot::NotWritten {
        assert_eq!(index.frame, frame);
        return;
    }
    let bytes = index.encode();
    assert_eq!(&bytes[..29], &record[..29]);
    assert_eq!(parse_index_record(frame, &bytes), Ok(index));
});
