//! GVSP receive throughput on loopback, against a plain UDP receive loop
//! of the same datagrams, measured in the same run.
//!
//! A sender thread writes one burst of datagrams into the receiver's
//! socket buffer while the receiver waits; the receiver then drains the
//! burst, timed (wall clock and its own thread CPU via getrusage). Bursts
//! fit the socket buffer, so nothing is lost and the figure is the
//! receiver's cost, not the sender's. GVSP: `UdpTransport::recv` straight into
//! the frame buffer (`Assembler::direct_slot`, what `GigeStream::next_frame` runs) assembling
//! 2668x4096 BayerRG8 frames from 9000-byte packets into the pool; plain:
//! the same `recv` loop discarding the bytes. Rounds alternate; medians.
//!
//! Run: `cargo bench -p lightstage-drivers --bench gige_receive`.

use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use lightstage_drivers::camera::{BufferPool, PixelFormat};
use lightstage_drivers::gige::gvsp::{self, GvspHeader, ImageLeader, Trailer};
use lightstage_drivers::gige::stream::{Assembler, AssemblerConfig};
use lightstage_drivers::gige::{DatagramTransport, UdpTransport};

const WIDTH: u32 = 2668;
const HEIGHT: u32 = 4096;
const PACKET_SIZE: usize = 9000;
const DATA_LEN: usize = PACKET_SIZE - gvsp::PACKET_OVERHEAD;
const BURST: usize = 192;
const FRAMES_PER_ROUND: u64 = 6;
const ROUNDS: usize = 7;

/// This thread's user + system CPU time.
#[allow(unsafe_code)]
fn thread_cpu() -> Duration {
    // SAFETY: getrusage writes only into the zeroed struct we pass.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) };
    assert_eq!(rc, 0, "getrusage");
    let tv = |t: libc::timeval| Duration::new(t.tv_sec as u64, t.tv_usec as u32 * 1000);
    tv(usage.ru_utime) + tv(usage.ru_stime)
}

fn frame_packets(block_id: u64, image: &[u8]) -> Vec<Vec<u8>> {
    let h = |packet_id| GvspHeader {
        status: 0,
        block_id: block_id & 0xFFFF,
        packet_id,
        extended_ids: false,
    };
    let mut out = Vec::new();
    let mut p = Vec::new();
    gvsp::encode_leader(
        &h(0),
        &ImageLeader {
            timestamp: block_id,
            pixel_format: PixelFormat::BAYER_RG8.0,
            width: WIDTH,
            height: HEIGHT,
            x_offset: 0,
            y_offset: 0,
            x_padding: 0,
            y_padding: 0,
        },
        &mut p,
    );
    out.push(p.clone());
    let mut id = 1;
    for chunk in image.chunks(DATA_LEN) {
        gvsp::encode_payload(&h(id), chunk, &mut p);
        out.push(p.clone());
        id += 1;
    }
    gvsp::encode_trailer(
        &h(id),
        &Trailer {
            payload_type: 1,
            size_y: HEIGHT,
        },
        &mut p,
    );
    out.push(p);
    out
}

#[derive(Clone, Copy)]
enum Mode {
    Gvsp,
    Plain,
    /// The plain loop, but receiving into consecutive places of a
    /// frame-sized buffer: the memory traffic any frame receiver has.
    PlainIntoFrame,
}

struct Sample {
    bytes: u64,
    wall: Duration,
    cpu: Duration,
}

fn round(
    mode: Mode,
    assembler: &mut Assembler,
    rx: &mut UdpTransport,
    frames: &[Vec<Vec<u8>>],
    go: &mpsc::Sender<usize>,
    sent: &mpsc::Receiver<usize>,
) -> Sample {
    let mut buf = vec![0u8; 65536];
    let mut frame_memory = if let Mode::PlainIntoFrame = mode {
        vec![0u8; (WIDTH * HEIGHT) as usize + PACKET_SIZE]
    } else {
        Vec::new()
    };
    frame_memory.fill(1);
    let mut at = 0usize;
    let (mut bytes, mut wall) = (0u64, Duration::ZERO);
    // CPU over the whole round: per-burst spans are below the accounting
    // granularity. Waiting for the sender blocks and costs no CPU.
    let c0 = thread_cpu();
    let mut completed = 0;
    for (f, packets) in frames.iter().enumerate() {
        for start in (0..packets.len()).step_by(BURST) {
            let n = BURST.min(packets.len() - start);
            go.send(f * 100_000 + start).unwrap();
            assert_eq!(sent.recv().unwrap(), n);
            let t0 = Instant::now();
            for _ in 0..n {
                const LOST: &str = "a burst fits the socket buffer: no datagram may be lost";
                match mode {
                    // What GigeStream::next_frame does.
                    Mode::Gvsp => {
                        if let Some(slot) = assembler.direct_slot() {
                            let len = rx.recv(slot, 1000).unwrap().expect(LOST);
                            assembler.commit_direct(len, t0);
                            bytes += len as u64;
                        } else {
                            let len = rx.recv(&mut buf, 1000).unwrap().expect(LOST);
                            assembler.push(&buf[..len], t0);
                            bytes += len as u64;
                        }
                    }
                    Mode::Plain => {
                        bytes += rx.recv(&mut buf, 1000).unwrap().expect(LOST) as u64;
                    }
                    Mode::PlainIntoFrame => {
                        if at + PACKET_SIZE > frame_memory.len() {
                            at = 0;
                        }
                        let slot = &mut frame_memory[at..at + PACKET_SIZE];
                        let len = rx.recv(slot, 1000).unwrap().expect(LOST);
                        at += len;
                        bytes += len as u64;
                    }
                }
            }
            wall += t0.elapsed();
            while let Some(frame) = assembler.pop_frame() {
                assert!(frame.status.is_complete(), "{:?}", frame.status);
                completed += 1;
                assembler.requeue(frame);
            }
        }
    }
    let cpu = thread_cpu() - c0;
    if let Mode::Gvsp = mode {
        assert_eq!(completed, frames.len());
    }
    if let Mode::PlainIntoFrame = mode {
        std::hint::black_box(&frame_memory);
    }
    Sample { bytes, wall, cpu }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` passes nothing
    // useful either: one quick round keeps the test run short.
    let quick = !std::env::args().any(|a| a == "--bench");
    let rounds = if quick { 1 } else { ROUNDS };
    let frames_per_round = if quick { 1 } else { FRAMES_PER_ROUND };
    let image: Vec<u8> = (0..WIDTH * HEIGHT).map(|i| (i * 7) as u8).collect();
    let frames: Vec<Vec<Vec<u8>>> = (1..=frames_per_round)
        .map(|b| frame_packets(b, &image))
        .collect();
    let sender = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    let mut rx = UdpTransport::bind(Ipv4Addr::LOCALHOST, sender.local_addr().unwrap()).unwrap();
    rx.set_recv_buffer(8 << 20).unwrap();
    let dest: SocketAddr = rx.local_addr().unwrap().into();
    let (go_tx, go_rx) = mpsc::channel::<usize>();
    let (sent_tx, sent_rx) = mpsc::channel::<usize>();
    let all = frames.clone();
    let sender_thread = std::thread::spawn(move || {
        while let Ok(tag) = go_rx.recv() {
            let (f, start) = (tag / 100_000, tag % 100_000);
            let packets = &all[f];
            let n = BURST.min(packets.len() - start);
            for p in &packets[start..start + n] {
                sender.send_to(p, dest).unwrap();
            }
            sent_tx.send(n).unwrap();
        }
    });
    let mut gvsp_mbps = Vec::new();
    let mut plain_mbps = Vec::new();
    let mut gvsp_cpu = Vec::new();
    let mut plain_cpu = Vec::new();
    let mut ratios = Vec::new();
    let mut into_frame_mbps: Vec<f64> = Vec::new();
    // One pool for the run, warmed by a first round: steady state reuses
    // buffers whose pages are already mapped.
    let mut assembler = Assembler::new(
        AssemblerConfig {
            packet_data_len: DATA_LEN,
            resend: false,
            resend_timeout_ms: 50,
            block_timeout_ms: 1000,
        },
        BufferPool::new(4, (WIDTH * HEIGHT) as usize),
    );
    round(
        Mode::Gvsp,
        &mut assembler,
        &mut rx,
        &frames,
        &go_tx,
        &sent_rx,
    );
    for _ in 0..rounds {
        let p = round(
            Mode::Plain,
            &mut assembler,
            &mut rx,
            &frames,
            &go_tx,
            &sent_rx,
        );
        let g = round(
            Mode::Gvsp,
            &mut assembler,
            &mut rx,
            &frames,
            &go_tx,
            &sent_rx,
        );
        let pf = round(
            Mode::PlainIntoFrame,
            &mut assembler,
            &mut rx,
            &frames,
            &go_tx,
            &sent_rx,
        );
        into_frame_mbps.push(pf.bytes as f64 / pf.wall.as_secs_f64() / 1e6);
        let mbps = |s: &Sample| s.bytes as f64 / s.wall.as_secs_f64() / 1e6;
        let cpu_per_gb = |s: &Sample| s.cpu.as_secs_f64() / (s.bytes as f64 / 1e9);
        gvsp_mbps.push(mbps(&g));
        plain_mbps.push(mbps(&p));
        gvsp_cpu.push(cpu_per_gb(&g));
        plain_cpu.push(cpu_per_gb(&p));
        ratios.push(mbps(&g) / mbps(&p));
    }
    let in_place = assembler.counters().in_place;
    drop(go_tx);
    sender_thread.join().unwrap();
    println!(
        "gige_receive: {WIDTH}x{HEIGHT} BayerRG8, {PACKET_SIZE}-byte packets, {frames_per_round} frames x {rounds} rounds (medians)"
    );
    println!(
        "  GVSP assembly : {:8.0} MB/s, {:.3} CPU s/GB",
        median(gvsp_mbps),
        median(gvsp_cpu)
    );
    println!(
        "  plain UDP recv: {:8.0} MB/s, {:.3} CPU s/GB",
        median(plain_mbps),
        median(plain_cpu)
    );
    println!(
        "  plain UDP recv into frame-sized memory: {:8.0} MB/s",
        median(into_frame_mbps)
    );
    println!(
        "  ratio GVSP/plain: {:.3} (target >= 0.8); payload packets received in place: {in_place}",
        median(ratios)
    );
}
