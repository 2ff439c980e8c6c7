//! The stream hands out pool buffers: assembling frames allocates nothing.
//!
//! A counting global allocator (the only unsafe code here, allowed for this
//! test alone) counts allocations while the driver assembles frames from
//! transfers already queued on a scripted pipe.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use lightstage_drivers::camera::CameraStream;
use lightstage_drivers::u3v::stream::{self, Leader, PayloadStatus, Trailer};
use lightstage_drivers::u3v::{
    Channel, TransportError, U3vCamera, U3vConfig, UsbStreamPipe, UsbTransport,
};
use lightstage_simulator::u3v_camera::{SimU3vCamera, SimU3vConfig};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The stream pipe replays `stream`; control goes to the simulated camera.
struct Scripted {
    stream: VecDeque<Vec<u8>>,
}

impl UsbStreamPipe for Scripted {
    fn read_transfer(&mut self, buf: &mut [u8], t: u32) -> Result<usize, TransportError> {
        let Some(next) = self.stream.front() else {
            return Err(TransportError::Timeout {
                channel: Channel::Stream,
                timeout_ms: t,
            });
        };
        // Exact-size reads only: whole transfers, no reallocation.
        let n = next.len().min(buf.len());
        buf[..n].copy_from_slice(&next[..n]);
        if n == next.len() {
            // Dropping a Vec frees; it does not allocate.
            self.stream.pop_front();
        }
        Ok(n)
    }
    fn clear_halt(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
}

#[test]
fn assembling_frames_allocates_nothing() {
    const FRAMES: u64 = 50;
    let (control, _) = SimU3vCamera::new(SimU3vConfig::default(), None).into_pipes();
    let scripted = Scripted {
        stream: VecDeque::new(),
    };
    let driver = U3vConfig {
        max_transfer_size: 32,
        buffer_count: 3,
        ..U3vConfig::default()
    };
    let (mut ctl, mut cam) = U3vCamera::open((control, scripted), driver).unwrap();
    cam.start(&mut ctl).unwrap();
    // 16 x 8 BayerRG8 = 128 image bytes in four 32-byte transfers.
    for block_id in 1..=FRAMES {
        let l = Leader {
            size: 52,
            block_id,
            payload_type: stream::PAYLOAD_TYPE_IMAGE,
            timestamp: block_id,
            pixel_format: 0x0108_0009,
            width: 16,
            height: 8,
            x_offset: 0,
            y_offset: 0,
            x_padding: 0,
        };
        let q = &mut cam.pipe_mut().stream;
        q.push_back(stream::encode_leader(&l).to_vec());
        for _ in 0..4 {
            q.push_back(vec![block_id as u8; 32]);
        }
        let mut t = Vec::new();
        stream::encode_trailer(
            &Trailer {
                size: 32,
                block_id,
                status: PayloadStatus::SUCCESS,
                valid_payload_size: 128,
                size_y: Some(8),
                chunk_layout_id: None,
            },
            &mut t,
        );
        q.push_back(t);
    }
    COUNTING.store(true, Ordering::SeqCst);
    let mut complete = 0;
    for _ in 0..FRAMES {
        let frame = cam.next_frame(10_000).unwrap();
        complete +=
            u64::from(frame.status.is_complete() && frame.image()[0] == frame.block_id as u8);
        cam.requeue(frame);
    }
    COUNTING.store(false, Ordering::SeqCst);
    assert_eq!(complete, FRAMES);
    assert_eq!(ALLOCATIONS.load(Ordering::SeqCst), 0);
}
