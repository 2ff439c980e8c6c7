//! The take's journal reader (`steps.jsonl`, `events.jsonl`) must never
//! panic on any bytes, and what it accepts re-serializes to records that
//! read back the same.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_schemas::{EventRecord, StepRecord};
use lightstage_take::parse_journal;

fn round_trip<T>(records: &[T])
where
    T: serde::Serialize + serde::de::DeserializeOwned + PartialEq + std::fmt::Debug,
{
    let mut text = Vec::new();
    for r in records {
        text.extend(serde_json::to_vec(r).expect("a record serializes"));
        text.push(b'\n');
    }
    let back: Vec<T> = parse_journal(&text).expect("what we write reads");
    assert_eq!(back.as_slice(), records);
}

fuzz_target!(|data: &[u8]| {
    if let Ok(steps) = parse_journal::<StepRecord>(data) {
        round_trip(&steps);
    }
    if let Ok(events) = parse_journal::<EventRecord>(data) {
        round_trip(&events);
    }
});
