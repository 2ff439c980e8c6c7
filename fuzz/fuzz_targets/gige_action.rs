//! ACTION_CMD and ACTION_ACK decoders on arbitrary bytes: typed errors,
//! never a panic or an allocation the input did not pay for; what decodes
//! re-encodes to bytes that decode to the same value. Raw bytes rarely
//! carry the action codes, so the input is also tried behind a forced
//! ACTION_CMD header (its first byte the flags) and ACTION_ACK header (its
//! first two bytes the status).
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightstage_drivers::gige::gvcp::{self, AckPayload, ActionError, Command};

fn behind_header(first: [u8; 4], body: &[u8]) -> Vec<u8> {
    let mut out = first.to_vec();
    let declared = u16::try_from(body.len()).unwrap_or(u16::MAX);
    out.extend_from_slice(&declared.to_be_bytes());
    out.extend_from_slice(&[0x00, 0x01]);
    out.extend_from_slice(body);
    out
}

fn check_command(bytes: &[u8]) {
    let Ok(cmd) = gvcp::decode_command(bytes) else {
        return;
    };
    let Command::Action(action) = cmd.command else {
        return;
    };
    let mut out = Vec::new();
    gvcp::encode_command(&cmd.command, cmd.request_id, cmd.ack_required(), &mut out)
        .expect("an action always encodes");
    assert_eq!(
        gvcp::decode_command(&out).map(|c| c.command),
        Ok(Command::Action(action))
    );
}

fn check_ack(bytes: &[u8]) {
    let Ok(ack) = gvcp::decode_ack(bytes) else {
        return;
    };
    if ack.payload != AckPayload::Action {
        return;
    }
    let mut out = Vec::new();
    gvcp::encode_ack(&ack, &mut out);
    assert_eq!(gvcp::decode_ack(&out).as_ref(), Ok(&ack));
    if let Some(e) = ActionError::from_status(ack.status) {
        assert_eq!(e.status(), ack.status);
    }
}

fuzz_target!(|data: &[u8]| {
    check_command(data);
    check_ack(data);
    if let Some((&flags, body)) = data.split_first() {
        check_command(&behind_header([0x42, flags, 0x01, 0x00], body));
    }
    if let [s0, s1, body @ ..] = data {
        check_ack(&behind_header([*s0, *s1, 0x01, 0x01], body));
    }
});
