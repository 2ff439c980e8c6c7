//! Both sync HID decoders on arbitrary bytes: never a panic, and whatever
//! decodes re-encodes to a report that decodes the same.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_drivers::sync::protocol::{InputReport, OutputReport};

fuzz_target!(|data: &[u8]| {
    if let Ok(report) = InputReport::decode(data) {
        assert_eq!(InputReport::decode(&report.encode()), Ok(report));
    }
    if let Ok(report) = OutputReport::decode(data) {
        assert_eq!(OutputReport::decode(&report.encode()), Ok(report));
        // What the firmware does next: range checks, which must not panic either.
        if let OutputReport::Configure { config, .. } = report {
            let _ = config.validate();
        }
    }
});
