//! A DMX-over-Ethernet fixture on a UDP address: it receives E1.31 (sACN)
//! and Art-Net as a gateway or an LED driver does, holds each universe's
//! newest slots, and latches them all on a sync packet (ArtSync, or the
//! E1.31 sync to the universe the data names), or on the data itself when
//! the source sends no sync. What it latched goes to a [`LatchedLog`] as a
//! bus record per universe (bus = universe, address and channel = the
//! slot's high and low byte), so rendered cameras and HIL checks see DMX
//! lights exactly as they see the RS-485 boards'.

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use lightstage_drivers::dmx::{Patch, artnet, e131};

use crate::latched::{LatchedChannel, LatchedLog};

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
}

/// A running fixture; dropping it stops it.
#[derive(Debug)]
pub struct DmxFixture {
    addr: SocketAddr,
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
            stop,
            counters,
            drop_universes,
            thread: Some(thread),
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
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
        match (e131::decode(datagram), artnet::decode(datagram)) {
            (Ok(e131::Packet::Data(p)), _) => {
                if dropped.contains(&p.universe) {
                    return;
                }
                c.data_packets.fetch_add(1, Ordering::AcqRel);
                let last = self.last_sequence.insert(p.universe, p.sequence);
                if last.is_some_and(|l| !e131::sequence_is_new(l, p.sequence)) {
                    c.out_of_order.fetch_add(1, Ordering::AcqRel);
                    return;
                }
                if p.options & e131::options::STREAM_TERMINATED != 0 {
                    c.terminated.fetch_add(1, Ordering::AcqRel);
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
                self.held.insert(p.port_address, p.slots);
            }
            _ => {
                c.rejected.fetch_add(1, Ordering::AcqRel);
            }
        }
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
            self.log.record_bus(edge, universe, channels, []);
        }
        c.edges.fetch_add(1, Ordering::AcqRel);
    }
}
