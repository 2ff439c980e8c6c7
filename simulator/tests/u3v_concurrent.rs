//! The control and stream handles of one camera on two threads: a consumer
//! pulls frames while another thread changes Gain and ExposureTime through
//! the control handle, against the simulated camera. Synchronised with
//! channels only; the long frame timeout is a safety net that only a lost
//! frame or a blocked pipe would reach.

use std::sync::mpsc::{self, TryRecvError};
use std::thread;

use lightstage_drivers::camera::{
    CameraControl, CameraStream, Feature, FeatureValue, FrameStatus, StreamStats,
};
use lightstage_drivers::u3v::stream::{self, PacketKind};
use lightstage_drivers::u3v::{
    TransportError, U3vCamera, U3vConfig, U3vControl, U3vError, U3vStream, UsbStreamPipe,
    UsbTransport,
};
use lightstage_simulator::trigger::{TriggerEdge, TriggerLine};
use lightstage_simulator::u3v_camera::{
    SimU3vCamera, SimU3vConfig, SimU3vControlPipe, SimU3vStreamPipe, decode_test_image_index,
    test_image,
};

const SAFETY_TIMEOUT_MS: u32 = 10_000;
const PERIOD_NS: u64 = 11_111_111;

type Control = U3vControl<SimU3vControlPipe>;
type Stream = U3vStream<SimU3vStreamPipe>;

/// What the consumer saw of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Seen {
    block_id: u64,
    trigger_counter: Option<u64>,
    status: FrameStatus,
    image_matches: bool,
}

fn open_triggered() -> (std::sync::Arc<TriggerLine>, Control, Stream) {
    let line = TriggerLine::new();
    let sim = SimU3vCamera::new(SimU3vConfig::default(), Some(line.subscribe()));
    let (ctl, st) = start(sim);
    (line, ctl, st)
}

/// Opens and starts a camera in external-trigger mode.
fn start<T: UsbTransport>(transport: T) -> (U3vControl<T::Control>, U3vStream<T::Stream>) {
    // Several payload transfers per frame, so assembly spans many reads.
    let driver = U3vConfig {
        max_transfer_size: 32,
        ..U3vConfig::default()
    };
    let (mut ctl, mut st) = U3vCamera::open(transport, driver).expect("bootstrap");
    for (feature, entry) in [
        (Feature::TriggerMode, "On"),
        (Feature::TriggerSource, "Line0"),
    ] {
        ctl.set_feature(feature, FeatureValue::Enumeration(entry.into()))
            .unwrap();
    }
    st.start(&mut ctl).unwrap();
    (ctl, st)
}

/// The simulated stream pipe, paused right after each leader: it reports
/// on `paused` and waits for `resume`, so the driver is inside
/// `next_frame`, mid-frame (a pool buffer taken, assembly begun), for as
/// long as the other thread keeps it there.
struct PauseAfterLeader {
    inner: SimU3vStreamPipe,
    leaders: u64,
    paused: mpsc::Sender<u64>,
    resume: mpsc::Receiver<()>,
}

impl UsbStreamPipe for PauseAfterLeader {
    fn read_transfer(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<usize, TransportError> {
        let n = self.inner.read_transfer(buf, timeout_ms)?;
        if stream::classify(&buf[..n]) == PacketKind::Leader {
            let _ = self.paused.send(self.leaders);
            self.leaders += 1;
            // A dropped sender (test over) lets the stream run on.
            let _ = self.resume.recv();
        }
        Ok(n)
    }
    fn clear_halt(&mut self) -> Result<(), TransportError> {
        self.inner.clear_halt()
    }
}

fn edge(index: u64) -> TriggerEdge {
    TriggerEdge {
        index,
        device_time_ns: index * PERIOD_NS,
    }
}

/// Pulls `count` frames, announcing each wait on `waiting` first, and
/// reports each on `seen`; returns the stream for its counters.
fn consume(
    mut st: Stream,
    count: u64,
    waiting: mpsc::Sender<u64>,
    seen: mpsc::Sender<Seen>,
) -> Result<Stream, U3vError> {
    for i in 0..count {
        // The receiver may have stopped listening (burst test): not an error.
        let _ = waiting.send(i);
        let f = st.next_frame(SAFETY_TIMEOUT_MS)?;
        let image_matches = f.trigger_counter.is_some_and(|tc| {
            decode_test_image_index(f.image()) == Some(tc)
                && f.image() == test_image(tc, f.width, f.height, f.pixel_format).as_slice()
        });
        let report = Seen {
            block_id: f.block_id,
            trigger_counter: f.trigger_counter,
            status: f.status,
            image_matches,
        };
        st.requeue(f);
        let _ = seen.send(report);
    }
    Ok(st)
}

fn set_and_check(ctl: &mut Control, gain_db: f64, exposure_us: f64) {
    ctl.set_feature(Feature::Gain, FeatureValue::Float(gain_db))
        .unwrap();
    ctl.set_feature(Feature::ExposureTime, FeatureValue::Float(exposure_us))
        .unwrap();
    assert_eq!(
        ctl.feature(Feature::Gain).unwrap(),
        FeatureValue::Float(gain_db)
    );
    assert_eq!(
        ctl.feature(Feature::ExposureTime).unwrap(),
        FeatureValue::Float(exposure_us)
    );
}

fn assert_clean_run(stats: StreamStats, frames: u64) {
    assert_eq!(stats.completed, frames, "{stats:?}");
    assert_eq!(
        (
            stats.failed,
            stats.underruns,
            stats.block_id_gaps,
            stats.trigger_counter_gaps,
            stats.timeouts,
            stats.stray_transfers
        ),
        (0, 0, 0, 0, 0, 0),
        "{stats:?}"
    );
}

/// Lock-step: for every frame the consumer is already waiting in
/// `next_frame` (or about to) when the control thread writes Gain and
/// ExposureTime and reads them back; only then is the edge fired. A stream
/// wait that blocked the control pipe would stall the writes until the
/// consumer's safety timeout, and the consumer would fail.
#[test]
fn control_writes_succeed_while_the_consumer_waits_for_each_frame() {
    const FRAMES: u64 = 30;
    let (line, mut ctl, st) = open_triggered();
    let (waiting_tx, waiting_rx) = mpsc::channel();
    let (seen_tx, seen_rx) = mpsc::channel();
    let consumer = thread::spawn(move || consume(st, FRAMES, waiting_tx, seen_tx));
    let commands_before = ctl.control_stats().commands;
    for i in 0..FRAMES {
        assert_eq!(waiting_rx.recv().unwrap(), i);
        set_and_check(&mut ctl, (i % 25) as f64, 100.0 + 10.0 * i as f64);
        // No edge for frame i yet, so no frame may have come out.
        assert_eq!(seen_rx.try_recv(), Err(TryRecvError::Empty));
        line.fire(edge(i));
        let seen = seen_rx.recv().unwrap();
        assert_eq!(
            seen,
            Seen {
                block_id: i + 1,
                trigger_counter: Some(i),
                status: FrameStatus::Complete,
                image_matches: true,
            }
        );
    }
    let st = consumer.join().unwrap().unwrap();
    assert_clean_run(st.stats(), FRAMES);
    let c = ctl.control_stats();
    assert_eq!(c.commands - commands_before, 4 * FRAMES);
    assert_eq!((c.retries, c.stale_acks, c.malformed_acks), (0, 0, 0));
    ctl.stop_acquisition().unwrap();
}

/// Mid-frame: each frame's edge is fired, the consumer's `next_frame` reads
/// the leader and is held there, and only then does the control thread
/// write and read back Gain and ExposureTime. Every control transaction of
/// this test thus completes while a stream call is in progress on the
/// other thread with a frame half assembled, and that frame still arrives
/// complete and in order.
#[test]
fn control_transactions_complete_while_a_frame_is_half_assembled() {
    const FRAMES: u64 = 20;
    let line = TriggerLine::new();
    let (control, stream) =
        SimU3vCamera::new(SimU3vConfig::default(), Some(line.subscribe())).into_pipes();
    let (paused_tx, paused_rx) = mpsc::channel();
    let (resume_tx, resume_rx) = mpsc::channel();
    let gated = PauseAfterLeader {
        inner: stream,
        leaders: 0,
        paused: paused_tx,
        resume: resume_rx,
    };
    let (mut ctl, mut st) = start((control, gated));
    let (seen_tx, seen_rx) = mpsc::channel();
    let consumer = thread::spawn(move || {
        let mut seen = Vec::new();
        for _ in 0..FRAMES {
            let f = st.next_frame(SAFETY_TIMEOUT_MS)?;
            seen.push((f.block_id, f.trigger_counter, f.status));
            st.requeue(f);
            let _ = seen_tx.send(());
        }
        Ok::<_, U3vError>((st, seen))
    });
    for i in 0..FRAMES {
        line.fire(edge(i));
        assert_eq!(paused_rx.recv().unwrap(), i);
        set_and_check(&mut ctl, (i % 25) as f64, 200.0 + i as f64);
        // Held mid-frame, the consumer cannot have delivered frame i.
        assert_eq!(seen_rx.try_recv(), Err(TryRecvError::Empty));
        resume_tx.send(()).unwrap();
        seen_rx.recv().unwrap();
    }
    let (st, seen) = consumer.join().unwrap().unwrap();
    let expected: Vec<_> = (0..FRAMES)
        .map(|i| (i + 1, Some(i), FrameStatus::Complete))
        .collect();
    assert_eq!(seen, expected);
    assert_clean_run(st.stats(), FRAMES);
    assert_eq!(ctl.control_stats().retries, 0);
    ctl.stop_acquisition().unwrap();
}

/// Overlapping: a burst of edges is fired at once and the consumer drains
/// it while the control thread keeps writing and reading back features.
/// Every frame arrives in order, complete, and every write lands.
#[test]
fn a_burst_of_frames_drains_while_control_keeps_writing() {
    const FRAMES: u64 = 60;
    const WRITES: u64 = 40;
    let (line, mut ctl, st) = open_triggered();
    let (waiting_tx, waiting_rx) = mpsc::channel();
    let (seen_tx, seen_rx) = mpsc::channel();
    for i in 0..FRAMES {
        line.fire(edge(i));
    }
    let consumer = thread::spawn(move || consume(st, FRAMES, waiting_tx, seen_tx));
    // Start writing once the consumer is pulling.
    assert_eq!(waiting_rx.recv().unwrap(), 0);
    drop(waiting_rx);
    for w in 0..WRITES {
        set_and_check(&mut ctl, (w % 25) as f64, 50.0 + w as f64);
    }
    let st = consumer.join().unwrap().unwrap();
    let seen: Vec<Seen> = seen_rx.iter().collect();
    assert_eq!(seen.len() as u64, FRAMES);
    for (i, s) in seen.iter().enumerate() {
        let i = i as u64;
        assert_eq!(
            (s.block_id, s.trigger_counter, s.status, s.image_matches),
            (i + 1, Some(i), FrameStatus::Complete, true),
            "frame {i}"
        );
    }
    assert_clean_run(st.stats(), FRAMES);
    assert_eq!(ctl.control_stats().retries, 0);
    ctl.stop_acquisition().unwrap();
}

/// Stopping is a control operation: it needs no help from the consumer
/// waiting on another thread, and an edge fired after the stop finds a
/// camera that no longer acquires, so that wait ends in a counted timeout
/// rather than a frame.
#[test]
fn stop_from_the_control_thread_while_the_consumer_waits() {
    let (line, mut ctl, mut st) = open_triggered();
    let (waiting_tx, waiting_rx) = mpsc::channel();
    let consumer = thread::spawn(move || {
        waiting_tx.send(()).unwrap();
        let r = st.next_frame(300);
        (st, r)
    });
    waiting_rx.recv().unwrap();
    ctl.stop_acquisition().unwrap();
    line.fire(edge(0));
    let (st, r) = consumer.join().unwrap();
    assert!(matches!(r, Err(U3vError::FrameTimeout { .. })), "{r:?}");
    assert_eq!((st.stats().timeouts, st.stats().completed), (1, 0));
}

/// Software trigger across threads: the consumer waits in `next_frame` and
/// the control thread runs TriggerSoftware; the camera's stream pipe is
/// woken by the command (not by its deadline), and the frame arrives.
#[test]
fn software_trigger_from_the_control_thread_wakes_a_waiting_consumer() {
    let sim = SimU3vCamera::new(SimU3vConfig::default(), None);
    let (mut ctl, mut st) = start(sim);
    ctl.set_feature(
        Feature::TriggerSource,
        FeatureValue::Enumeration("Software".into()),
    )
    .unwrap();
    let (waiting_tx, waiting_rx) = mpsc::channel();
    let consumer = thread::spawn(move || {
        let mut counters = Vec::new();
        for _ in 0..3 {
            waiting_tx.send(()).unwrap();
            let f = st.next_frame(SAFETY_TIMEOUT_MS)?;
            counters.push((f.trigger_counter, f.status));
            st.requeue(f);
        }
        Ok::<_, U3vError>((st, counters))
    });
    for _ in 0..3 {
        waiting_rx.recv().unwrap();
        ctl.execute(Feature::TriggerSoftware).unwrap();
    }
    let (st, counters) = consumer.join().unwrap().unwrap();
    assert_eq!(
        counters,
        (0..3)
            .map(|i| (Some(i), FrameStatus::Complete))
            .collect::<Vec<_>>()
    );
    assert_clean_run(st.stats(), 3);
}
