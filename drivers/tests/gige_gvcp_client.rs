//! The GVCP client's retries, ack-id matching, PENDING and error statuses,
//! over a scripted datagram transport (the device side of the wire).

use std::collections::VecDeque;

use lightstage_drivers::gige::gvcp::{self, AckPacket, AckPayload, Command, status};
use lightstage_drivers::gige::{
    DatagramTransport, GigeError, GvcpClient, GvcpConfig, TransportError,
};

/// Answers each command with what `reply` returns for (attempt index, command).
struct Scripted<F> {
    reply: F,
    sent: Vec<gvcp::CommandPacket>,
    inbox: VecDeque<Vec<u8>>,
}

impl<F: FnMut(usize, &gvcp::CommandPacket) -> Vec<AckPacket>> DatagramTransport for Scripted<F> {
    fn send(&mut self, data: &[u8]) -> Result<(), TransportError> {
        let cmd = gvcp::decode_command(data).expect("the client sends valid GVCP");
        for ack in (self.reply)(self.sent.len(), &cmd) {
            let mut out = Vec::new();
            gvcp::encode_ack(&ack, &mut out);
            self.inbox.push_back(out);
        }
        self.sent.push(cmd);
        Ok(())
    }
    fn recv(&mut self, buf: &mut [u8], _timeout_ms: u32) -> Result<Option<usize>, TransportError> {
        // An empty inbox is a timeout, at once: the test never waits.
        Ok(self.inbox.pop_front().map(|d| {
            buf[..d.len()].copy_from_slice(&d);
            d.len()
        }))
    }
}

fn client<F: FnMut(usize, &gvcp::CommandPacket) -> Vec<AckPacket>>(
    reply: F,
) -> GvcpClient<Scripted<F>> {
    GvcpClient::new(
        Scripted {
            reply,
            sent: Vec::new(),
            inbox: VecDeque::new(),
        },
        GvcpConfig {
            timeout_ms: 10,
            retries: 2,
        },
    )
}

fn value(ack_id: u16, v: u32) -> AckPacket {
    AckPacket {
        status: status::SUCCESS,
        ack_id,
        payload: AckPayload::ReadReg { values: vec![v] },
    }
}

#[test]
fn a_lost_ack_is_retried_with_the_same_request_id() {
    let mut first_id = None;
    let mut c = client(move |attempt, cmd| {
        if attempt == 0 {
            first_id = Some(cmd.request_id);
            vec![]
        } else {
            assert_eq!(Some(cmd.request_id), first_id, "a resend keeps its id");
            vec![value(cmd.request_id, 42)]
        }
    });
    assert_eq!(c.read_reg(0x0A00).unwrap(), 42);
    assert_eq!(c.stats().retries, 1);
}

#[test]
fn stale_acks_of_other_ids_are_dropped() {
    let mut c = client(|_, cmd| {
        vec![
            value(cmd.request_id.wrapping_sub(1), 1),
            value(cmd.request_id, 2),
        ]
    });
    assert_eq!(c.read_reg(0x0A00).unwrap(), 2);
    assert_eq!(c.read_reg(0x0A00).unwrap(), 2);
    assert_eq!(c.stats().stale_acks, 2);
}

#[test]
fn pending_ack_extends_the_wait() {
    let mut c = client(|_, cmd| {
        vec![
            AckPacket {
                status: 0,
                ack_id: cmd.request_id,
                payload: AckPayload::Pending { timeout_ms: 500 },
            },
            value(cmd.request_id, 7),
        ]
    });
    assert_eq!(c.read_reg(0x0A00).unwrap(), 7);
    assert_eq!(c.stats().pending_acks, 1);
    assert_eq!(c.stats().retries, 0);
}

#[test]
fn no_answer_is_a_typed_timeout_after_every_attempt() {
    let mut c = client(|_, _| vec![]);
    assert_eq!(
        c.write_reg(0x0A00, 2),
        Err(GigeError::Timeout {
            command: "WRITEREG",
            attempts: 3,
            timeout_ms: 10
        })
    );
}

#[test]
fn device_status_is_a_typed_error_naming_the_address() {
    let mut c = client(|_, cmd| {
        vec![AckPacket {
            status: status::ACCESS_DENIED,
            ack_id: cmd.request_id,
            payload: AckPayload::WriteReg { index: 0 },
        }]
    });
    assert_eq!(
        c.write_reg(0x0D00, 1234),
        Err(GigeError::Status {
            command: "WRITEREG",
            address: 0x0D00,
            status: 0x8006
        })
    );
}

#[test]
fn read_mem_is_chunked_and_a_short_ack_is_an_error() {
    let mut c = client(|_, cmd| match &cmd.command {
        Command::ReadMem { address, count } => vec![AckPacket {
            status: 0,
            ack_id: cmd.request_id,
            payload: AckPayload::ReadMem {
                address: *address,
                data: (0..*count).map(|i| (*address as u16 + i) as u8).collect(),
            },
        }],
        _ => vec![],
    });
    let mut buf = vec![0u8; 1030];
    c.read_mem(0x1000, &mut buf).unwrap();
    assert!(
        buf.iter()
            .enumerate()
            .all(|(i, &b)| b == (0x1000 + i) as u8)
    );
    assert_eq!(c.stats().commands, 3);
    // A short read ack is an error, not a silent partial buffer.
    let mut short = client(|_, cmd| {
        vec![AckPacket {
            status: 0,
            ack_id: cmd.request_id,
            payload: AckPayload::ReadMem {
                address: 0,
                data: vec![1, 2],
            },
        }]
    });
    assert_eq!(
        short.read_mem(0, &mut [0u8; 8]),
        Err(GigeError::ShortRead { wanted: 8, got: 2 })
    );
}
