//! `lightstage doctor --measure`: this host's GigE receive path, timed.
//!
//! A sender thread writes GVSP frames (2668x4096 BayerRG8, the
//! `gige_receive` bench's, in the capture's 9000-byte packets) to a socket
//! on 127.0.0.1 a burst at a time, each burst small enough for the socket's
//! receive buffer, while the receiver waits; the calling thread then
//! drains the burst through the driver's own path, `Assembler::receive`
//! over `UdpTransport::recv_scatter` (recvmmsg, payloads in place), as
//! `GigeStream::next_frame` does. A run's figure is the receiving thread's
//! user and system CPU time (getrusage `RUSAGE_THREAD`) over the datagram
//! bytes it received: the bench's `GVSP CPU time per GB`, so the two
//! compare. Waiting for the sender blocks and costs no CPU; a real NIC's
//! interrupts and the writers' CPU are not in it, so it is a floor.

use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use lightstage_drivers::camera::{BufferPool, PixelFormat};
use lightstage_drivers::gige::gvsp::{self, GvspHeader, ImageLeader, Trailer};
use lightstage_drivers::gige::stream::{Assembler, AssemblerConfig};
use lightstage_drivers::gige::{DatagramTransport, TransportError, UdpTransport};

use crate::cpu_cost::{ReceiveProbe, ReceiveRun};

/// How long and how much a measurement is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProbeConfig {
    pub width: u32,
    pub height: u32,
    /// The GVSP packet size, IP and UDP headers included.
    pub packet_bytes: u32,
    pub frames_per_run: u64,
    /// A run ends after the frame that passes this, whatever its count.
    pub run_wall_limit: Duration,
}

impl Default for ProbeConfig {
    /// 8 frames of 10.9 MB a run (87 MB), at most 1 s of wall time each.
    fn default() -> Self {
        Self {
            width: 2668,
            height: 4096,
            packet_bytes: lightstage_capture::cameras::GIGE_PACKET_BYTES,
            frames_per_run: 8,
            run_wall_limit: Duration::from_secs(1),
        }
    }
}

/// Runs timed by [`crate::cpu_cost::measure`] for `doctor --measure`.
pub const RUNS: usize = 5;

/// Datagrams a burst may hold at most (the bench's burst).
const MAX_BURST: usize = 192;
/// Socket buffer bytes a 9000-byte datagram is taken to use (the kernel
/// charges an skb's true size, about 16 KiB for it on loopback, against
/// the buffer; twice that for room).
const BUFFER_BYTES_PER_DATAGRAM: usize = 32 << 10;
/// How long the receiver waits for a datagram of a burst already sent.
const RECV_TIMEOUT_MS: u32 = 50;

/// Datagrams a burst holds for a socket receive buffer of `buffer_bytes`
/// (as the kernel reports it): what fits, 4 to [`MAX_BURST`].
pub fn burst_for(buffer_bytes: usize) -> u32 {
    (buffer_bytes / BUFFER_BYTES_PER_DATAGRAM).clamp(4, MAX_BURST) as u32
}

struct Burst {
    block_id: u64,
    first: u32,
    count: u32,
}

/// The sender's answer: datagrams and bytes written.
type Sent = Result<(u64, u64), String>;

/// The receive path on loopback, set up once for every run.
pub struct LoopbackGvsp {
    config: ProbeConfig,
    assembler: Assembler,
    rx: UdpTransport,
    go: Option<mpsc::Sender<Burst>>,
    sent: mpsc::Receiver<Sent>,
    sender: Option<JoinHandle<()>>,
    burst: u32,
    packets_per_frame: u32,
    next_block: u64,
}

impl std::fmt::Debug for LoopbackGvsp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoopbackGvsp")
            .field("config", &self.config)
            .field("burst", &self.burst)
            .finish_non_exhaustive()
    }
}

fn err(what: &str) -> impl Fn(TransportError) -> String + '_ {
    move |e| format!("{what}: {e}")
}

impl LoopbackGvsp {
    /// Binds the two sockets on 127.0.0.1, asks for the capture's receive
    /// buffer, and starts the sender thread.
    pub fn start(config: ProbeConfig) -> Result<Self, String> {
        let data_len = config.packet_bytes as usize - gvsp::PACKET_OVERHEAD;
        let image_len = config.width as usize * config.height as usize;
        let socket = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))
            .map_err(|e| format!("a sender socket on 127.0.0.1: {e}"))?;
        let from = socket
            .local_addr()
            .map_err(|e| format!("the sender socket's address: {e}"))?;
        let rx = UdpTransport::bind(Ipv4Addr::LOCALHOST, from).map_err(err("the receiver"))?;
        rx.set_recv_buffer(lightstage_capture::cameras::GIGE_RECV_BUFFER_BYTES)
            .map_err(err("SO_RCVBUF"))?;
        let burst = burst_for(rx.recv_buffer().map_err(err("SO_RCVBUF"))?);
        let to: SocketAddr = rx.local_addr().map_err(err("the receiver"))?.into();
        let payload_packets = image_len.div_ceil(data_len) as u32;
        let (go, bursts) = mpsc::channel::<Burst>();
        let (sent_tx, sent) = mpsc::channel::<Sent>();
        let (width, height) = (config.width, config.height);
        let sender = std::thread::Builder::new()
            .name("gvsp-sender".into())
            .spawn(move || {
                let image: Vec<u8> = (0..image_len).map(|i| (i * 7) as u8).collect();
                let mut p = Vec::with_capacity(config.packet_bytes as usize);
                while let Ok(b) = bursts.recv() {
                    let mut bytes = 0u64;
                    let mut result = Ok(());
                    for id in b.first..b.first + b.count {
                        encode(&mut p, &image, data_len, (width, height), b.block_id, id);
                        match socket.send_to(&p, to) {
                            Ok(n) => bytes += n as u64,
                            Err(e) => {
                                result = Err(format!("send_to {to}: {e}"));
                                break;
                            }
                        }
                    }
                    let answer = result.map(|()| (u64::from(b.count), bytes));
                    if sent_tx.send(answer).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| format!("the sender thread: {e}"))?;
        Ok(Self {
            config,
            assembler: Assembler::new(
                AssemblerConfig {
                    packet_data_len: data_len,
                    resend: false,
                    resend_timeout_ms: 50,
                    block_timeout_ms: 1000,
                },
                BufferPool::new(4, image_len),
            ),
            rx,
            go: Some(go),
            sent,
            sender: Some(sender),
            burst,
            packets_per_frame: payload_packets + 2,
            next_block: 1,
        })
    }

    /// Frames up to `frames`, or fewer once the wall limit has passed.
    fn frames(&mut self, frames: u64) -> Result<ReceiveRun, String> {
        let started = Instant::now();
        let cpu0 = thread_cpu_ns()?;
        let (mut bytes, mut datagrams, mut lost) = (0u64, 0u64, 0u64);
        for _ in 0..frames {
            let block_id = self.next_block;
            // 16-bit block ids on the wire; 0 is not a block id.
            self.next_block = self.next_block % 0xFFFF + 1;
            let mut first = 0;
            while first < self.packets_per_frame {
                let count = self.burst.min(self.packets_per_frame - first);
                let go = self.go.as_ref().expect("the sender runs while self lives");
                go.send(Burst {
                    block_id,
                    first,
                    count,
                })
                .map_err(|_| "the sender thread ended".to_string())?;
                let (sent, sent_bytes) = self
                    .sent
                    .recv()
                    .map_err(|_| "the sender thread ended".to_string())??;
                let mut got = 0u64;
                while got < sent {
                    let rx = &mut self.rx;
                    let n = self
                        .assembler
                        .receive(
                            |slots| rx.recv_scatter(slots, RECV_TIMEOUT_MS),
                            Instant::now,
                        )
                        .map_err(err("receive"))?;
                    if n == 0 {
                        break;
                    }
                    got += n as u64;
                }
                datagrams += got;
                lost += sent - got;
                // Every datagram of a burst but the leader and the trailer
                // is a whole packet: received bytes in proportion.
                bytes += sent_bytes * got / sent;
                first += count;
                while let Some(frame) = self.assembler.pop_frame() {
                    self.assembler.requeue(frame);
                }
            }
            if started.elapsed() > self.config.run_wall_limit {
                break;
            }
        }
        Ok(ReceiveRun {
            bytes,
            cpu_ns: thread_cpu_ns()? - cpu0,
            wall_ns: started.elapsed().as_nanos() as u64,
            datagrams,
            lost_datagrams: lost,
        })
    }
}

/// Packet `id` of block `block_id`: the leader (0), a payload packet, or
/// the trailer (the last).
fn encode(
    out: &mut Vec<u8>,
    image: &[u8],
    data_len: usize,
    (width, height): (u32, u32),
    block_id: u64,
    id: u32,
) {
    let h = GvspHeader {
        status: 0,
        block_id,
        packet_id: id,
        extended_ids: false,
    };
    let payload_packets = image.len().div_ceil(data_len) as u32;
    if id == 0 {
        gvsp::encode_leader(
            &h,
            &ImageLeader {
                timestamp: block_id,
                pixel_format: PixelFormat::BAYER_RG8.0,
                width,
                height,
                x_offset: 0,
                y_offset: 0,
                x_padding: 0,
                y_padding: 0,
            },
            out,
        );
    } else if id <= payload_packets {
        let start = (id as usize - 1) * data_len;
        let end = (start + data_len).min(image.len());
        gvsp::encode_payload(&h, &image[start..end], out);
    } else {
        gvsp::encode_trailer(
            &h,
            &Trailer {
                payload_type: gvsp::PAYLOAD_TYPE_IMAGE,
                size_y: height,
            },
            out,
        );
    }
}

impl ReceiveProbe for LoopbackGvsp {
    fn warm_up(&mut self) -> Result<(), String> {
        self.frames(2).map(|_| ())
    }

    fn run(&mut self) -> Result<ReceiveRun, String> {
        self.frames(self.config.frames_per_run)
    }

    fn method(&self) -> String {
        format!(
            "the driver's GVSP receive (Assembler::receive over recvmmsg) of {} {}x{} BayerRG8 frames a run in {}-byte packets from a sender thread on 127.0.0.1, bursts of {} datagrams; the receiving thread's CPU time (getrusage)",
            self.config.frames_per_run,
            self.config.width,
            self.config.height,
            self.config.packet_bytes,
            self.burst
        )
    }
}

impl Drop for LoopbackGvsp {
    fn drop(&mut self) {
        // The sender ends when its channel closes.
        drop(self.go.take());
        if let Some(sender) = self.sender.take() {
            let _ = sender.join();
        }
    }
}

/// This thread's user and system CPU time.
fn thread_cpu_ns() -> Result<u64, String> {
    use nix::sys::resource::{UsageWho, getrusage};
    let usage = getrusage(UsageWho::RUSAGE_THREAD).map_err(|e| format!("getrusage: {e}"))?;
    let ns =
        |t: nix::sys::time::TimeVal| t.tv_sec() as u64 * 1_000_000_000 + t.tv_usec() as u64 * 1000;
    Ok(ns(usage.user_time()) + ns(usage.system_time()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_fits_the_socket_buffer() {
        // rmem_max 4 MiB or more: the kernel reports 8 MiB for the request.
        assert_eq!(burst_for(8 << 20), 192);
        // The kernel's default rmem_max, 212992, doubled.
        assert_eq!(burst_for(425_984), 13);
        assert_eq!(burst_for(0), 4);
    }

    #[test]
    fn a_short_run_receives_every_datagram_and_takes_cpu_time() {
        let mut probe = LoopbackGvsp::start(ProbeConfig {
            width: 256,
            height: 256,
            frames_per_run: 3,
            ..ProbeConfig::default()
        })
        .unwrap();
        probe.warm_up().unwrap();
        let run = probe.run().unwrap();
        // 65536 bytes in 8964-byte payloads: 8 packets, a leader and a trailer.
        assert_eq!(run.datagrams, 3 * 10, "{run:?}");
        assert_eq!(run.lost_datagrams, 0);
        assert_eq!(
            run.bytes,
            3 * (65536 + 8 * 8 + gvsp::HEADER_LEN as u64 * 2 + 36 + 8),
            "{run:?}"
        );
        assert!(run.cpu_ns > 0, "{run:?}");
        assert!(probe.method().contains("256x256"), "{}", probe.method());
    }
}
