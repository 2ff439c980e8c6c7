//! The E1.31 and Art-Net decoders on arbitrary bytes: typed errors, never
//! a panic; what decodes re-encodes to bytes that decode to the same value.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_drivers::dmx::{artnet, e131};

fuzz_target!(|data: &[u8]| {
    match e131::decode(data) {
        Ok(e131::Packet::Data(p)) => {
            let bytes = p.encode().expect("a decoded packet is in range");
            assert_eq!(bytes, data);
        }
        Ok(e131::Packet::Sync(p)) => assert_eq!(p.encode(), data),
        Err(_) => {}
    }
    if let Ok(artnet::Packet::Dmx(p)) = artnet::decode(data) {
        let bytes = p.encode().expect("a decoded ArtDmx is in range");
        assert_eq!(artnet::decode(&bytes), Ok(artnet::Packet::Dmx(p)));
    }
});
