//! A DMX-over-Ethernet fixture on a UDP address: it receives E1.31 (sACN)
//! and Art-Net as a gateway or an LED driver does, holds each universe's
//! newest slots, and latches them all on a sync packet (ArtSync, or the
//! E1.31 sync to the universe the data names), or on the data itself when
//! the source sends no sync. What it latched goes to a [`LatchedLog`] as a
//! bus record per universe (bus = universe, address and channel = the
//! slot's high and low byte), so rendered cameras and HIL checks see DMX
//! lights exactly as they see the RS-485 boards'.
//!
//! Edges are counted from 0 for each stream, as the sync generator counts
//! from each start: a stream begins with the first data after a source
//! ended its stream (E1.31 stream-terminated) or fell silent for
//! [`SOURCE_LOSS`] (E1.31's network data loss timeout; Art-Net has no end
//! of stream, so that pause is how one take is told from the next).

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use lightstage_drivers::dmx::{Patch, artnet, e131};

use crate::latched::{LatchedChannel, LatchedLog};

/// A source silent this long is lost; its next data begins a new stream.
pub const SOURCE_LOSS: Duration = Duration::from_millis(2_500);

/// What the fixture has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FixtureStats {
    pub datagrams: u64,
    pub data_packets: u64,
    pub sync_packets: u64,
    /// Datagrams neither protocol decodes.
    pub rejected: u64,
    /// sACN packets dropped as out of order (E1.31 6.7.2).
    pub out_of_order: u64,
    /// Streams a source ended (stream-terminated packets).
    pub terminated: u64,
    pub edges: u64,
    /// Streams begun (the first data, and each after an end or a loss).
    pub streams: u64,
}

#[derive(Debug, Default)]
struct Counters {
    datagrams: AtomicU64,
    data_packets: AtomicU64,
    sync_packets: AtomicU64,
    rejected: AtomicU64,
    out_of_order: AtomicU64,
    terminated: AtomicU64,
    edges: AtomicU64,
    streams: AtomicU64,
}

/// A running fixture; dropping it stops it.
#[derive(Debug)]
pub struct DmxFixture {
    addr: SocketAddr,
    universes: usize,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    /// Universes to drop on arrival (a cable pulled on one universe).
    drop_universes: Arc<Mutex<Vec<u16>>>,
    thread: Option<JoinHandle<()>>,
}

/// The fixture's receive state: what each universe holds and the edges.
struct Receiver {
    patch: Patch,
    output: usize,
    log: Arc<LatchedLog>,
    held: BTreeMap<u16, Vec<u8>>,
    last_sequence: BTreeMap<u16, u8>,
    next_edge: u64,
    /// No stream yet, or the last one ended or was lost.
    between_streams: bool,
    last_datagram: Option<std::time::Instant>,
}

impl DmxFixture {
    /// Listens on `addr` (e.g. `127.0.0.1:0`) as output `output` of
    /// `patch`, latching into `log`.
    pub fn bind(
        addr: &str,
        patch: Patch,
        output: usize,
        log: Arc<LatchedLog>,
    ) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(addr)?;
        socket.set_read_timeout(Some(Duration::from_millis(50)))?;
        let addr = socket.local_addr()?;
        let universes = patch
            .universes()
            .keys()
            .filter(|(o, _)| *o == output)
            .count();
        log.set_expected_buses(universes);
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(Counters::default());
        let drop_universes = Arc::new(Mutex::new(Vec::new()));
        let mut receiver = Receiver {
            patch,
            output,
            log,
            held: BTreeMap::new(),
            last_sequence: BTreeMap::new(),
            next_edge: 0,
            between_streams: true,
            last_datagram: None,
        };
        let thread = {
            let (stop, counters, drops) = (
                Arc::clone(&stop),
                Arc::clone(&counters),
                Arc::clone(&drop_universes),
            );
            std::thread::Builder::new()
                .name(format!("dmx-fixture-{}", addr.port()))
                .spawn(move || {
                    let mut buf = [0u8; 2048];
                    while !stop.load(Ordering::Relaxed) {
                        let Ok(n) = socket.recv(&mut buf) else {
                            continue;
                        };
                        let dropped = lock(&drops).clone();
                        receiver.take(&buf[..n], &counters, &dropped);
                    }
                })?
        };
        Ok(Self {
            addr,
            universes,
            stop,
            counters,
            drop_universes,
            thread: Some(thread),
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Universes of its output the patch uses: each records every edge.
    pub fn universes(&self) -> usize {
        self.universes
    }

    /// From now on, datagrams for `universe` are lost on the way in.
    pub fn drop_universe(&self, universe: u16) {
        lock(&self.drop_universes).push(universe);
    }

    pub fn stats(&self) -> FixtureStats {
        let c = &self.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Acquire);
        FixtureStats {
            datagrams: get(&c.datagrams),
            data_packets: get(&c.data_packets),
            sync_packets: get(&c.sync_packets),
            rejected: get(&c.rejected),
            out_of_order: get(&c.out_of_order),
            terminated: get(&c.terminated),
            edges: get(&c.edges),
            streams: get(&c.streams),
        }
    }
}

impl Drop for DmxFixture {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Receiver {
    fn take(&mut self, datagram: &[u8], c: &Counters, dropped: &[u16]) {
        c.datagrams.fetch_add(1, Ordering::AcqRel);
        let now = std::time::Instant::now();
        if self
            .last_datagram
            .replace(now)
            .is_some_and(|t| now.duration_since(t) >= SOURCE_LOSS)
        {
            self.between_streams = true;
        }
        match (e131::decode(datagram), artnet::decode(datagram)) {
            (Ok(e131::Packet::Data(p)), _) => {
                if dropped.contains(&p.universe) {
                    return;
                }
                c.data_packets.fetch_add(1, Ordering::AcqRel);
                if p.options & e131::options::STREAM_TERMINATED == 0 {
                    self.begin_stream_if_between(c);
                }
                // A discarded packet leaves the last accepted number in
                // place (as OLA's receiver does).
                let last = self.last_sequence.get(&p.universe).copied();
                if last.is_some_and(|l| !e131::sequence_is_new(l, p.sequence)) {
                    c.out_of_order.fetch_add(1, Ordering::AcqRel);
                    return;
                }
                self.last_sequence.insert(p.universe, p.sequence);
                if p.options & e131::options::STREAM_TERMINATED != 0 {
                    c.terminated.fetch_add(1, Ordering::AcqRel);
                    self.between_streams = true;
                    return;
                }
                if p.start_code != 0 || p.options & e131::options::PREVIEW_DATA != 0 {
                    return;
                }
                self.held.insert(p.universe, p.slots);
                if p.sync_address == 0 {
                    self.latch(c);
                }
            }
            (Ok(e131::Packet::Sync(_)), _) | (_, Ok(artnet::Packet::Sync)) => {
                c.sync_packets.fetch_add(1, Ordering::AcqRel);
                self.latch(c);
            }
            (_, Ok(artnet::Packet::Dmx(p))) => {
                if dropped.contains(&p.port_address) {
                    return;
                }
                c.data_packets.fetch_add(1, Ordering::AcqRel);
                self.begin_stream_if_between(c);
                self.held.insert(p.port_address, p.slots);
            }
            _ => {
                c.rejected.fetch_add(1, Ordering::AcqRel);
            }
        }
    }

    /// The first data of a stream: edges count from 0 again, and nothing
    /// of the last stream is held or remembered.
    fn begin_stream_if_between(&mut self, c: &Counters) {
        if !self.between_streams {
            return;
        }
        self.between_streams = false;
        self.next_edge = 0;
        self.held.clear();
        self.last_sequence.clear();
        c.streams.fetch_add(1, Ordering::AcqRel);
    }

    /// One edge: every universe as held now.
    fn latch(&mut self, c: &Counters) {
        let edge = self.next_edge;
        self.next_edge += 1;
        let universes: Vec<u16> = self
            .patch
            .universes()
            .keys()
            .filter(|(o, _)| *o == self.output)
            .map(|(_, u)| *u)
            .collect();
        for universe in universes {
            let slots = self.held.get(&universe).map_or(&[][..], Vec::as_slice);
            let channels: Vec<LatchedChannel> = self
                .patch
                .entries()
                .filter(|e| e.output == self.output && e.universe == universe)
                .map(|e| {
                    let level = self.patch.level_of(e.light, slots).unwrap_or(0.0);
                    LatchedChannel {
                        light: Some(e.light),
                        bus: universe,
                        address: ((e.slot - 1) >> 8) as u8,
                        channel: ((e.slot - 1) & 0xff) as u8,
                        level: (level * 65535.0).round() as u16,
                    }
                })
                .collect();
            self.log
                .record_universe(edge, self.output, universe, channels);
        }
        c.edges.fetch_add(1, Ordering::AcqRel);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_drivers::dmx::PatchEntry;

    fn receiver(log: &Arc<LatchedLog>) -> Receiver {
        let patch = Patch::new([PatchEntry {
            light: 7,
            output: 0,
            universe: 1,
            slot: 1,
            bits: lightstage_drivers::dmx::Bits::Sixteen,
            gamma: 1.0,
        }])
        .unwrap();
        Receiver {
            patch,
            output: 0,
            log: Arc::clone(log),
            held: BTreeMap::new(),
            last_sequence: BTreeMap::new(),
            next_edge: 0,
            between_streams: true,
            last_datagram: None,
        }
    }

    fn art_frame(r: &mut Receiver, c: &Counters, sequence: u8, level: u8) {
        let dmx = artnet::ArtDmx {
            sequence,
            physical: 0,
            port_address: 1,
            slots: vec![level, 0],
        };
        r.take(&dmx.encode().unwrap(), c, &[]);
        r.take(&artnet::encode_sync(), c, &[]);
    }

    #[test]
    fn an_art_net_source_silent_for_the_loss_timeout_begins_a_new_stream() {
        let log = LatchedLog::new();
        let c = Counters::default();
        let mut r = receiver(&log);
        for (k, level) in [10u8, 20, 30].into_iter().enumerate() {
            art_frame(&mut r, &c, k as u8 + 1, level);
        }
        assert_eq!(log.lit_codes_at(2), vec![(7, 30 * 256)]);
        // A pause shorter than the loss timeout: the stream goes on.
        r.last_datagram = Some(std::time::Instant::now() - SOURCE_LOSS / 2);
        art_frame(&mut r, &c, 4, 40);
        assert_eq!(log.lit_codes_at(3), vec![(7, 40 * 256)]);
        // Silent for the loss timeout: the next take's first frame is edge 0.
        r.last_datagram = Some(std::time::Instant::now() - SOURCE_LOSS);
        art_frame(&mut r, &c, 5, 50);
        assert_eq!(log.lit_codes_at(0), vec![(7, 50 * 256)]);
        assert_eq!(log.trigger_count(), 1, "the last stream's edges are gone");
        assert_eq!(c.streams.load(Ordering::Acquire), 2);
    }
}
