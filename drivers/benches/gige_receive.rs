//! GVSP receive throughput on loopback, against a plain UDP receive loop
//! of the same datagrams, measured in the same run.
//!
//! A sender thread writes one burst of datagrams into the receiver's
//! socket buffer while the receiver waits; the receiver then drains the
//! burst, timed (wall clock and its own thread CPU via getrusage). Bursts
//! fit the socket buffer, so nothing is lost and the figure is the
//! receiver's cost; the sender's own rate is measured and printed too.
//! GVSP: what `GigeStream::next_frame` runs (`Assembler::receive` over
//! `UdpTransport::recv_scatter`) assembling 2668x4096 BayerRG8 frames
//! from 9000-byte packets into the pool. Baselines: one `recv` per
//! datagram into a hot 64 KiB buffer, and into consecutive places of
//! frame-sized memory, and (no network) a plain copy of the datagrams into
//! frame-sized memory. Modes alternate within each round; medians.
//!
//! Run: `cargo bench -p lightstage-drivers --bench gige_receive [-- --quick]`.
//! The last line, `BENCH_JSON {...}`, is the machine-readable summary
//! `docs/regen-figures.sh` collects.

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

#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// What `GigeStream::next_frame` runs: `Assembler::receive` over
    /// `UdpTransport::recv_scatter` (recvmmsg batches, payloads straight
    /// into the pool's frame buffers).
    Gvsp,
    /// One `recv` per datagram into one hot 64 KiB buffer.
    Plain,
    /// The plain loop, but receiving into consecutive places of a
    /// frame-sized buffer: the memory traffic any frame receiver has.
    PlainIntoFrame,
    /// No network: `copy_from_slice` of the same datagrams into frame-sized
    /// memory, the ceiling the memory system sets for any frame receiver.
    MemcpyIntoFrame,
}

#[derive(Clone, Copy)]
struct Sample {
    bytes: u64,
    wall: Duration,
    cpu: Duration,
}

impl Sample {
    fn mbps(&self) -> f64 {
        self.bytes as f64 / self.wall.as_secs_f64() / 1e6
    }
    fn cpu_s_per_gb(&self) -> f64 {
        self.cpu.as_secs_f64() / (self.bytes as f64 / 1e9)
    }
}

/// The sender thread's answer to one burst: datagrams sent, and its
/// own cost of sending them.
struct Sent {
    datagrams: usize,
    bytes: u64,
    wall: Duration,
    cpu: Duration,
}

struct Bench<'a> {
    assembler: Assembler,
    rx: UdpTransport,
    frames: &'a [Vec<Vec<u8>>],
    go: mpsc::Sender<(usize, usize)>,
    sent: mpsc::Receiver<Sent>,
    /// What the producer alone did, over every burst of the timed rounds.
    producer: Sample,
}

const LOST: &str = "a burst fits the socket buffer: no datagram may be lost";

impl Bench<'_> {
    fn round(&mut self, mode: Mode) -> Sample {
        let mut buf = vec![0u8; 65536];
        let mut frame_memory = if matches!(mode, Mode::PlainIntoFrame | Mode::MemcpyIntoFrame) {
            vec![1u8; (WIDTH * HEIGHT) as usize + PACKET_SIZE]
        } else {
            Vec::new()
        };
        let mut at = 0usize;
        let (mut bytes, mut wall) = (0u64, Duration::ZERO);
        // CPU over the whole round: per-burst spans are below the accounting
        // granularity. Waiting for the sender blocks and costs no CPU.
        let c0 = thread_cpu();
        let mut completed = 0;
        for (f, packets) in self.frames.iter().enumerate() {
            for start in (0..packets.len()).step_by(BURST) {
                self.go.send((f, start)).unwrap();
                let sent = self.sent.recv().unwrap();
                self.producer.bytes += sent.bytes;
                self.producer.wall += sent.wall;
                self.producer.cpu += sent.cpu;
                let n = sent.datagrams;
                let t0 = Instant::now();
                match mode {
                    Mode::Gvsp => {
                        let before = self.assembler.counters().packets;
                        let mut got = 0;
                        while got < n {
                            let rx = &mut self.rx;
                            let k = self
                                .assembler
                                .receive(|slots| rx.recv_scatter(slots, 1000), Instant::now)
                                .unwrap();
                            assert!(k > 0, "{LOST}");
                            got += k;
                        }
                        assert_eq!(self.assembler.counters().packets - before, n as u64);
                        bytes += packets[start..start + n]
                            .iter()
                            .map(|p| p.len() as u64)
                            .sum::<u64>();
                    }
                    Mode::Plain => {
                        for _ in 0..n {
                            bytes += self.rx.recv(&mut buf, 1000).unwrap().expect(LOST) as u64;
                        }
                    }
                    Mode::PlainIntoFrame => {
                        for _ in 0..n {
                            if at + PACKET_SIZE > frame_memory.len() {
                                at = 0;
                            }
                            let slot = &mut frame_memory[at..at + PACKET_SIZE];
                            let len = self.rx.recv(slot, 1000).unwrap().expect(LOST);
                            at += len;
                            bytes += len as u64;
                        }
                    }
                    Mode::MemcpyIntoFrame => {
                        // The burst is queued in the socket; drain it untimed below.
                        for p in &packets[start..start + n] {
                            if at + PACKET_SIZE > frame_memory.len() {
                                at = 0;
                            }
                            frame_memory[at..at + p.len()].copy_from_slice(p);
                            at += p.len();
                            bytes += p.len() as u64;
                        }
                    }
                }
                wall += t0.elapsed();
                if mode == Mode::MemcpyIntoFrame {
                    for _ in 0..n {
                        self.rx.recv(&mut buf, 1000).unwrap().expect(LOST);
                    }
                }
                while let Some(frame) = self.assembler.pop_frame() {
                    assert!(frame.status.is_complete(), "{:?}", frame.status);
                    completed += 1;
                    self.assembler.requeue(frame);
                }
            }
        }
        let cpu = thread_cpu() - c0;
        if mode == Mode::Gvsp {
            assert_eq!(completed, self.frames.len());
        }
        std::hint::black_box(&frame_memory);
        Sample { bytes, wall, cpu }
    }
}

/// The machine-readable summary line `docs/regen-figures.sh` collects.
fn summary_line(setup: &str, figures: &[(&str, f64, &str)]) -> String {
    lightstage_plot::bench::summary_line("gige_receive", setup, figures)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` does not: one
    // quick round keeps the test run short, as `--quick` asks.
    let quick =
        !std::env::args().any(|a| a == "--bench") || std::env::args().any(|a| a == "--quick");
    let rounds = if quick { 1 } else { ROUNDS };
    // Two frames at least: a round that repeats the previous round's only
    // block id would be taken for a duplicate of a finished block.
    let frames_per_round = if quick { 2 } else { FRAMES_PER_ROUND };
    let image: Vec<u8> = (0..WIDTH * HEIGHT).map(|i| (i * 7) as u8).collect();
    let frames: Vec<Vec<Vec<u8>>> = (1..=frames_per_round)
        .map(|b| frame_packets(b, &image))
        .collect();
    let sender = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    let rx = UdpTransport::bind(Ipv4Addr::LOCALHOST, sender.local_addr().unwrap()).unwrap();
    rx.set_recv_buffer(8 << 20).unwrap();
    let dest: SocketAddr = rx.local_addr().unwrap().into();
    let (go_tx, go_rx) = mpsc::channel::<(usize, usize)>();
    let (sent_tx, sent_rx) = mpsc::channel::<Sent>();
    let all = frames.clone();
    let sender_thread = std::thread::spawn(move || {
        while let Ok((f, start)) = go_rx.recv() {
            let packets = &all[f];
            let n = BURST.min(packets.len() - start);
            let (t0, c0) = (Instant::now(), thread_cpu());
            let mut bytes = 0;
            for p in &packets[start..start + n] {
                bytes += sender.send_to(p, dest).unwrap() as u64;
            }
            let (wall, cpu) = (t0.elapsed(), thread_cpu() - c0);
            sent_tx
                .send(Sent {
                    datagrams: n,
                    bytes,
                    wall,
                    cpu,
                })
                .unwrap();
        }
    });
    // One pool for the run, warmed by a first round: steady state reuses
    // buffers whose pages are already mapped.
    let mut bench = Bench {
        assembler: Assembler::new(
            AssemblerConfig {
                packet_data_len: DATA_LEN,
                resend: false,
                resend_timeout_ms: 50,
                block_timeout_ms: 1000,
            },
            BufferPool::new(4, (WIDTH * HEIGHT) as usize),
        ),
        rx,
        frames: &frames,
        go: go_tx,
        sent: sent_rx,
        producer: Sample {
            bytes: 0,
            wall: Duration::ZERO,
            cpu: Duration::ZERO,
        },
    };
    bench.round(Mode::Gvsp);
    bench.round(Mode::PlainIntoFrame);
    bench.producer = Sample {
        bytes: 0,
        wall: Duration::ZERO,
        cpu: Duration::ZERO,
    };
    let (mut gvsp, mut plain, mut into_frame, mut memcpy) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    // Modes alternate within each round, so drift on the shared machine
    // hits all three alike; ratios are taken per round, then the median.
    // GIGE_BENCH_ONLY=gvsp|plain|frame runs one mode alone, for profiling
    // (`perf record -e cpu-clock`).
    if let Ok(only) = std::env::var("GIGE_BENCH_ONLY") {
        let mode = match only.as_str() {
            "gvsp" => Mode::Gvsp,
            "plain" => Mode::Plain,
            "memcpy" => Mode::MemcpyIntoFrame,
            _ => Mode::PlainIntoFrame,
        };
        let v: Vec<Sample> = (0..rounds * 3).map(|_| bench.round(mode)).collect();
        println!(
            "{only} alone: {:.0} MB/s, {:.3} CPU s/GB",
            median(v.iter().map(Sample::mbps).collect()),
            median(v.iter().map(Sample::cpu_s_per_gb).collect())
        );
        return;
    }
    for _ in 0..rounds {
        plain.push(bench.round(Mode::Plain));
        gvsp.push(bench.round(Mode::Gvsp));
        into_frame.push(bench.round(Mode::PlainIntoFrame));
        memcpy.push(bench.round(Mode::MemcpyIntoFrame));
    }
    let in_place = bench.assembler.counters().in_place;
    let packets = bench.assembler.counters().packets;
    let producer = bench.producer;
    drop(bench);
    sender_thread.join().unwrap();
    let med = |v: &[Sample], f: fn(&Sample) -> f64| median(v.iter().map(f).collect());
    let ratio = |a: &[Sample], b: &[Sample]| {
        median(a.iter().zip(b).map(|(a, b)| a.mbps() / b.mbps()).collect())
    };
    println!(
        "gige_receive: {WIDTH}x{HEIGHT} BayerRG8, {PACKET_SIZE}-byte packets, {frames_per_round} frames x {rounds} rounds (medians)"
    );
    for (name, v) in [
        ("GVSP receive + assembly (driver)", &gvsp),
        ("plain recv, hot 64 KiB buffer", &plain),
        ("plain recv, frame-sized memory", &into_frame),
    ] {
        println!(
            "  {name:34}: {:6.0} MB/s, {:.3} CPU s/GB",
            med(v, Sample::mbps),
            med(v, Sample::cpu_s_per_gb)
        );
    }
    // Its round's CPU time includes draining the socket untimed: no CPU figure.
    println!(
        "  {:34}: {:6.0} MB/s (no network: the memory ceiling)",
        "memcpy into frame-sized memory",
        med(&memcpy, Sample::mbps)
    );
    println!(
        "  {:34}: {:6.0} MB/s, {:.3} CPU s/GB (sender thread alone, bursts not overlapped with receiving)",
        "producer (send_to)",
        producer.mbps(),
        producer.cpu_s_per_gb()
    );
    println!(
        "  ratio GVSP / plain hot buffer     : {:.3} (target >= 0.8)",
        ratio(&gvsp, &plain)
    );
    println!(
        "  ratio GVSP / plain frame memory   : {:.3}",
        ratio(&gvsp, &into_frame)
    );
    let cpu_ratio = |a: &[Sample], b: &[Sample]| {
        median(
            a.iter()
                .zip(b)
                .map(|(a, b)| b.cpu_s_per_gb() / a.cpu_s_per_gb())
                .collect(),
        )
    };
    println!(
        "  CPU-time ratios (plain CPU/GB over GVSP CPU/GB): hot {:.3}, frame memory {:.3}",
        cpu_ratio(&gvsp, &plain),
        cpu_ratio(&gvsp, &into_frame)
    );
    println!("  payload packets received in place: {in_place} of {packets} datagrams");
    println!(
        "{}",
        summary_line(
            &format!(
                "{WIDTH}x{HEIGHT} BayerRG8, {PACKET_SIZE}-byte packets, {frames_per_round} frames x {rounds} rounds, medians"
            ),
            &[
                (
                    "GVSP receive + assembly (driver)",
                    med(&gvsp, Sample::mbps),
                    "MB/s"
                ),
                (
                    "plain recv, hot 64 KiB buffer",
                    med(&plain, Sample::mbps),
                    "MB/s"
                ),
                (
                    "plain recv, frame-sized memory",
                    med(&into_frame, Sample::mbps),
                    "MB/s"
                ),
                (
                    "memcpy into frame-sized memory (no network)",
                    med(&memcpy, Sample::mbps),
                    "MB/s"
                ),
                ("producer (send_to, sender thread)", producer.mbps(), "MB/s"),
                (
                    "GVSP CPU time per GB",
                    med(&gvsp, Sample::cpu_s_per_gb),
                    "s/GB"
                ),
                (
                    "plain hot CPU time per GB",
                    med(&plain, Sample::cpu_s_per_gb),
                    "s/GB"
                ),
                (
                    "plain frame-memory CPU time per GB",
                    med(&into_frame, Sample::cpu_s_per_gb),
                    "s/GB"
                ),
                (
                    "ratio GVSP / plain hot buffer",
                    ratio(&gvsp, &plain),
                    "(target >= 0.8)"
                ),
                (
                    "ratio GVSP / plain frame memory",
                    ratio(&gvsp, &into_frame),
                    ""
                ),
                ("CPU ratio plain hot / GVSP", cpu_ratio(&gvsp, &plain), ""),
                (
                    "CPU ratio plain frame memory / GVSP",
                    cpu_ratio(&gvsp, &into_frame),
                    ""
                ),
            ],
        )
    );
}
