//! The driver's stream assembly fed arbitrary sequences of transfers (valid
//! leaders and trailers with random fields, data of random lengths, garbage):
//! it never panics, every delivered frame is accounted for in the counters,
//! and a frame is only `Complete` when its whole image arrived.
//!
//! Control goes to the simulated camera; only the stream pipe is scripted.

use std::collections::VecDeque;

use lightstage_drivers::camera::{CameraStream, FrameStatus};
use lightstage_drivers::u3v::stream::{self, Leader, PayloadStatus, Trailer};
use lightstage_drivers::u3v::{
    Channel, TransportError, U3vCamera, U3vConfig, U3vError, U3vStream, UsbStreamPipe, UsbTransport,
};
use lightstage_simulator::u3v_camera::{SimU3vCamera, SimU3vConfig};

/// Opens the simulated camera with `script` on its stream pipe and starts
/// acquisition; the control handle is only needed for that.
fn start_scripted(script: Vec<Vec<u8>>, driver: U3vConfig) -> U3vStream<Scripted> {
    let (control, _) = SimU3vCamera::new(SimU3vConfig::default(), None).into_pipes();
    let scripted = Scripted {
        stream: VecDeque::new(),
    };
    let (mut ctl, mut cam) = U3vCamera::open((control, scripted), driver).unwrap();
    cam.start(&mut ctl).unwrap();
    cam.pipe_mut().stream.extend(script);
    cam
}
use proptest::prelude::*;

/// The scripted pipe times out at once when empty, so this never waits; it
/// only has to outlast a slow CI machine processing the script.
const WAIT_MS: u32 = 10_000;

struct Scripted {
    stream: VecDeque<Vec<u8>>,
}

impl UsbStreamPipe for Scripted {
    fn read_transfer(&mut self, buf: &mut [u8], t: u32) -> Result<usize, TransportError> {
        let Some(mut next) = self.stream.pop_front() else {
            return Err(TransportError::Timeout {
                channel: Channel::Stream,
                timeout_ms: t,
            });
        };
        let n = next.len().min(buf.len());
        buf[..n].copy_from_slice(&next[..n]);
        if n < next.len() {
            next.drain(..n);
            self.stream.push_front(next);
        }
        Ok(n)
    }
    fn clear_halt(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
}

fn transfer() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        (
            0u64..8,
            1u32..20,
            1u32..6,
            prop_oneof![Just(0x0001u16), Just(0x4001u16)]
        )
            .prop_map(|(block_id, width, height, payload_type)| {
                stream::encode_leader(&Leader {
                    size: 52,
                    block_id,
                    payload_type,
                    timestamp: block_id * 10,
                    pixel_format: 0x0108_0009,
                    width,
                    height,
                    x_offset: 0,
                    y_offset: 0,
                    x_padding: 0,
                })
                .to_vec()
            }),
        (
            0u64..8,
            prop_oneof![Just(0u16), Just(0xA100u16), Just(0xA101u16), any::<u16>()],
            0u64..200,
            any::<bool>()
        )
            .prop_map(|(block_id, status, valid, chunked)| {
                let mut b = Vec::new();
                stream::encode_trailer(
                    &Trailer {
                        size: 0,
                        block_id,
                        status: PayloadStatus(status),
                        valid_payload_size: valid,
                        size_y: Some(1),
                        chunk_layout_id: chunked.then_some(1),
                    },
                    &mut b,
                );
                b
            }),
        proptest::collection::vec(any::<u8>(), 0..120),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_transfers_never_panic_and_are_accounted(script in proptest::collection::vec(transfer(), 0..40)) {
        let driver = U3vConfig { buffer_count: 2, max_transfer_size: 32, ..U3vConfig::default() };
        // The script goes on the pipe only once the stream is set up.
        let mut cam = start_scripted(script, driver);
        let mut delivered = 0u64;
        loop {
            match cam.next_frame(WAIT_MS) {
                Ok(frame) => {
                    delivered += 1;
                    match frame.status {
                        FrameStatus::Complete => prop_assert_eq!(
                            frame.image().len() as u64,
                            frame.pixel_format.image_len(frame.width, frame.height)
                        ),
                        FrameStatus::MissingData { expected_bytes, received_bytes } => {
                            prop_assert!(received_bytes < expected_bytes);
                        }
                        _ => {}
                    }
                    cam.requeue(frame);
                }
                Err(U3vError::FrameTimeout { .. }) => break,
                Err(other) => return Err(TestCaseError::fail(format!("unexpected error {other}"))),
            }
        }
        let s = cam.stats();
        prop_assert_eq!(s.completed + s.failed, delivered);
        prop_assert_eq!(s.timeouts, 1);
    }
}

fn leader(block_id: u64, width: u32, height: u32) -> Vec<u8> {
    stream::encode_leader(&Leader {
        size: 52,
        block_id,
        payload_type: stream::PAYLOAD_TYPE_IMAGE,
        timestamp: 0,
        pixel_format: 0x0108_0009,
        width,
        height,
        x_offset: 0,
        y_offset: 0,
        x_padding: 0,
    })
    .to_vec()
}

fn trailer(block_id: u64, valid: u64) -> Vec<u8> {
    let mut b = Vec::new();
    stream::encode_trailer(
        &Trailer {
            size: 32,
            block_id,
            status: PayloadStatus::SUCCESS,
            valid_payload_size: valid,
            size_y: Some(2),
            chunk_layout_id: None,
        },
        &mut b,
    );
    b
}

/// A started camera (16 x 8 BayerRG8: a 152-byte buffer in 32-byte transfers)
/// whose stream pipe will deliver `script`.
fn scripted(script: Vec<Vec<u8>>) -> U3vStream<Scripted> {
    let driver = U3vConfig {
        max_transfer_size: 32,
        ..U3vConfig::default()
    };
    start_scripted(script, driver)
}

#[test]
fn trailer_of_another_block_is_a_block_id_mismatch() {
    let mut cam = scripted(vec![leader(1, 4, 2), vec![7; 8], trailer(2, 8)]);
    let f = cam.next_frame(WAIT_MS).unwrap();
    assert_eq!(
        f.status,
        FrameStatus::BlockIdMismatch {
            leader: 1,
            trailer: 2
        }
    );
    assert_eq!(f.image(), &[7; 8]);
    assert_eq!(cam.stats().failed, 1);
}

#[test]
fn transfers_without_a_leader_are_stray() {
    let mut cam = scripted(vec![
        trailer(1, 8),
        vec![1; 20],
        leader(2, 4, 2),
        vec![3; 8],
        trailer(2, 8),
    ]);
    let f = cam.next_frame(WAIT_MS).unwrap();
    assert_eq!((f.block_id, f.status), (2, FrameStatus::Complete));
    assert_eq!(cam.stats().stray_transfers, 2);
}

#[test]
fn more_data_than_the_buffer_is_an_overflow() {
    let mut script = vec![leader(1, 4, 2)];
    script.extend((0..6).map(|_| vec![5u8; 32]));
    script.push(trailer(1, 8));
    let mut cam = scripted(script);
    let f = cam.next_frame(WAIT_MS).unwrap();
    assert_eq!(f.status, FrameStatus::BufferOverflow { buffer_bytes: 152 });
    assert_eq!(cam.stats().bytes, 152);
}

#[test]
fn payload_bytes_that_look_like_a_leader_are_data() {
    // 32 bytes starting with "U3VL": the declared size (52) is not the
    // transfer length, so it is payload, not a second leader.
    let mut fake = leader(9, 4, 2);
    fake.truncate(32);
    let mut script = vec![leader(1, 4, 8)];
    script.push(fake.clone());
    script.push(trailer(1, 32));
    let mut cam = scripted(script);
    let f = cam.next_frame(WAIT_MS).unwrap();
    assert_eq!((f.block_id, f.status), (1, FrameStatus::Complete));
    assert_eq!(f.image(), fake.as_slice());
}

#[test]
fn valid_size_below_the_image_is_missing_data() {
    // Found by the property test: all bytes arrived but the trailer vouches
    // for none of them.
    let mut cam = scripted(vec![leader(3, 1, 3), vec![1; 3], trailer(3, 0)]);
    let f = cam.next_frame(WAIT_MS).unwrap();
    assert_eq!(
        f.status,
        FrameStatus::MissingData {
            expected_bytes: 3,
            received_bytes: 0
        }
    );
    assert!(f.image().is_empty());
}

#[test]
fn absurd_leader_geometry_is_missing_data_not_an_overflow_panic() {
    let mut cam = scripted(vec![
        leader(1, u32::MAX, u32::MAX),
        vec![1; 8],
        trailer(1, 8),
    ]);
    let f = cam.next_frame(WAIT_MS).unwrap();
    assert_eq!(
        f.status,
        FrameStatus::MissingData {
            expected_bytes: u64::from(u32::MAX) * u64::from(u32::MAX),
            received_bytes: 8
        }
    );
    assert_eq!(f.image(), &[1; 8]);
}
