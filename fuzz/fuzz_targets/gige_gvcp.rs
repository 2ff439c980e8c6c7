//! GVCP ack and command decoders, and the discovery block parser, on
//! arbitrary bytes: typed errors, never a panic; decoded acks re-encode to
//! bytes that decode to the same value.
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_drivers::gige::gvcp::{self, AckPayload, DiscoveryInfo};

fuzz_target!(|data: &[u8]| {
    if let Ok(ack) = gvcp::decode_ack(data) {
        if let AckPayload::Discovery(d) = &ack.payload {
            let _ = DiscoveryInfo::parse(d);
        }
        let mut out = Vec::new();
        gvcp::encode_ack(&ack, &mut out);
        assert_eq!(gvcp::decode_ack(&out).as_ref(), Ok(&ack));
    }
    if let Ok(cmd) = gvcp::decode_command(data) {
        let mut out = Vec::new();
        if gvcp::encode_command(&cmd.command, cmd.request_id, cmd.ack_required(), &mut out).is_ok()
        {
            assert_eq!(
                gvcp::decode_command(&out).map(|c| c.command),
                Ok(cmd.command)
            );
        }
    }
});
