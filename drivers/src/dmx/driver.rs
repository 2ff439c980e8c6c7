//! One DMX output: which universes to send each frame, sequence numbers,
//! keep-alive, and the sync packet that switches every universe at once.

use std::collections::BTreeMap;

use super::transport::DatagramTransport;
use super::{DmxError, Protocol, artnet, e131};

/// A universe whose data has not changed is sent again after this long
/// (E1.31 receivers time a source out after 2.5 s, Art-Net nodes after 4 s).
pub const KEEP_ALIVE_NS: u64 = 1_000_000_000;
/// sACN: unchanged data is sent this many more times before it is
/// suppressed, so a receiver that lost the change still gets it.
pub const SACN_REPEATS: u8 = 3;
/// sACN: the stream-terminated packet is sent this many times.
pub const TERMINATE_REPEATS: usize = 3;

#[derive(Debug, Clone, Default)]
struct UniverseState {
    last: Vec<u8>,
    sequence: u8,
    repeats_left: u8,
    last_sent_ns: Option<u64>,
}

impl UniverseState {
    /// The sequence number the next data packet carries (Art-Net skips 0).
    fn sequence_on_wire(&self, protocol: &Protocol) -> u8 {
        match protocol {
            Protocol::Sacn { .. } => self.sequence,
            Protocol::ArtNet => self.sequence.max(1),
        }
    }
}

/// A data packet of the output's protocol, reused for every send.
#[derive(Debug, Clone)]
enum Template {
    Sacn(e131::DataPacket),
    ArtNet(artnet::ArtDmx),
}

/// What one frame sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameSent {
    pub data_packets: u32,
    pub sync_packets: u32,
    pub bytes: u64,
}

/// Counters over the output's life.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OutputStats {
    pub frames: u64,
    pub data_packets: u64,
    pub keep_alive_packets: u64,
    pub sync_packets: u64,
    pub bytes: u64,
}

/// A DMX output over transport `T`.
pub struct DmxSender<T: DatagramTransport> {
    transport: T,
    protocol: Protocol,
    /// The data packet every send fills in: a universe's slots are
    /// swapped in for the encode and back, so no send allocates.
    template: Template,
    universes: BTreeMap<u16, UniverseState>,
    sync_sequence: u8,
    buffer: Vec<u8>,
    stats: OutputStats,
    /// The data packets of the last frame (or termination), in the order sent.
    last_frame: Vec<SentData>,
}

/// One data packet a frame sent: its universe and sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SentData {
    pub universe: u16,
    pub sequence: u8,
    /// Sent because the universe was due its keep-alive, not a change.
    pub keep_alive: bool,
    /// An sACN stream-terminated packet ([`DmxSender::terminate`]): a
    /// receiver ends the source and does not apply its slots.
    pub terminated: bool,
}

impl<T: DatagramTransport> std::fmt::Debug for DmxSender<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DmxSender")
            .field("peer", &self.transport.peer())
            .field("protocol", &self.protocol)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl<T: DatagramTransport> DmxSender<T> {
    pub fn new(transport: T, protocol: Protocol) -> Self {
        let template = match &protocol {
            Protocol::Sacn {
                cid,
                source_name,
                priority,
                sync_universe,
            } => Template::Sacn(e131::DataPacket {
                cid: *cid,
                source_name: source_name.clone(),
                priority: *priority,
                sync_address: *sync_universe,
                sequence: 0,
                options: 0,
                universe: 1,
                start_code: 0,
                slots: Vec::new(),
            }),
            Protocol::ArtNet => Template::ArtNet(artnet::ArtDmx {
                sequence: 1,
                physical: 0,
                port_address: 0,
                slots: Vec::new(),
            }),
        };
        Self {
            transport,
            protocol,
            template,
            universes: BTreeMap::new(),
            sync_sequence: 0,
            buffer: Vec::with_capacity(e131::DATA_HEADER_LEN + e131::MAX_SLOTS),
            stats: OutputStats::default(),
            last_frame: Vec::new(),
        }
    }

    pub fn stats(&self) -> OutputStats {
        self.stats
    }

    /// The data packets the last [`Self::send_frame`] or [`Self::terminate`]
    /// sent (a packet log, for checking a receiver's sequence handling
    /// against what was sent).
    pub fn last_frame(&self) -> &[SentData] {
        &self.last_frame
    }

    pub fn protocol(&self) -> &Protocol {
        &self.protocol
    }

    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// Sends the universes of one frame at `now_ns` (any monotonic clock):
    /// those that changed, those still repeating a change, and those due a
    /// keep-alive; then, if any was sent, one sync packet.
    pub fn send_frame<'a>(
        &mut self,
        universes: impl IntoIterator<Item = (u16, &'a [u8])>,
        now_ns: u64,
    ) -> Result<FrameSent, DmxError> {
        let mut sent = FrameSent::default();
        let bytes_before = self.stats.bytes;
        self.last_frame.clear();
        for (universe, data) in universes {
            let state = self.universes.entry(universe).or_default();
            let changed = state.last_sent_ns.is_none() || state.last != data;
            let due = state
                .last_sent_ns
                .is_some_and(|t| now_ns.saturating_sub(t) >= KEEP_ALIVE_NS);
            let mut keep_alive = false;
            if changed {
                state.last.clear();
                state.last.extend_from_slice(data);
                state.repeats_left = match self.protocol {
                    Protocol::Sacn { .. } => SACN_REPEATS,
                    Protocol::ArtNet => 0,
                };
            } else if state.repeats_left > 0 {
                state.repeats_left -= 1;
            } else if !due {
                continue;
            } else {
                self.stats.keep_alive_packets += 1;
                keep_alive = true;
            }
            state.last_sent_ns = Some(now_ns);
            self.last_frame.push(SentData {
                universe,
                sequence: state.sequence_on_wire(&self.protocol),
                keep_alive,
                terminated: false,
            });
            self.send_data(universe, 0)?;
            sent.data_packets += 1;
        }
        // Every frame is a sync edge, even one that sent no data: a
        // receiver's latches then count the frames (the camera trigger that
        // follows is paired with it), and its sync timestamps are the frames'.
        self.send_sync()?;
        sent.sync_packets = 1;
        sent.bytes = self.stats.bytes - bytes_before;
        self.stats.frames += 1;
        self.stats.data_packets += u64::from(sent.data_packets);
        Ok(sent)
    }

    /// Every universe this output has sent goes dark; sACN then says the
    /// stream ends (three stream-terminated packets per universe).
    /// Its packets are then [`Self::last_frame`].
    pub fn terminate(&mut self) -> Result<(), DmxError> {
        self.last_frame.clear();
        let ids: Vec<u16> = self.universes.keys().copied().collect();
        for u in &ids {
            if let Some(state) = self.universes.get_mut(u) {
                state.last.iter_mut().for_each(|v| *v = 0);
            }
            self.send_logged(*u, 0)?;
        }
        self.send_sync()?;
        if matches!(self.protocol, Protocol::Sacn { .. }) {
            for u in &ids {
                for _ in 0..TERMINATE_REPEATS {
                    self.send_logged(*u, e131::options::STREAM_TERMINATED)?;
                }
            }
        }
        Ok(())
    }

    /// [`Self::send_data`], then the packet in [`Self::last_frame`].
    fn send_logged(&mut self, universe: u16, options: u8) -> Result<(), DmxError> {
        let sequence = self
            .universes
            .get(&universe)
            .map_or(0, |s| s.sequence_on_wire(&self.protocol));
        self.send_data(universe, options)?;
        self.last_frame.push(SentData {
            universe,
            sequence,
            keep_alive: false,
            terminated: options & e131::options::STREAM_TERMINATED != 0,
        });
        Ok(())
    }

    fn send_data(&mut self, universe: u16, options: u8) -> Result<(), DmxError> {
        let state = self
            .universes
            .get_mut(&universe)
            .expect("a sent universe has state");
        let encoded = match &mut self.template {
            Template::Sacn(packet) => {
                packet.sequence = state.sequence;
                packet.options = options;
                packet.universe = universe;
                std::mem::swap(&mut packet.slots, &mut state.last);
                let encoded = packet.encode_into(&mut self.buffer);
                std::mem::swap(&mut packet.slots, &mut state.last);
                state.sequence = state.sequence.wrapping_add(1);
                encoded.map_err(DmxError::from)
            }
            Template::ArtNet(packet) => {
                packet.sequence = state.sequence.max(1);
                packet.port_address = universe;
                std::mem::swap(&mut packet.slots, &mut state.last);
                let encoded = packet.encode_into(&mut self.buffer);
                std::mem::swap(&mut packet.slots, &mut state.last);
                // 1..=255: 0 would switch the receiver's re-ordering off.
                state.sequence = if state.sequence == 255 {
                    1
                } else {
                    state.sequence.max(1) + 1
                };
                encoded.map_err(DmxError::from)
            }
        };
        encoded?;
        self.transmit()
    }

    fn send_sync(&mut self) -> Result<(), DmxError> {
        match &self.protocol {
            Protocol::Sacn {
                cid, sync_universe, ..
            } => {
                let p = e131::SyncPacket {
                    cid: *cid,
                    sequence: self.sync_sequence,
                    sync_address: *sync_universe,
                };
                self.sync_sequence = self.sync_sequence.wrapping_add(1);
                p.encode_into(&mut self.buffer);
            }
            Protocol::ArtNet => artnet::encode_sync_into(&mut self.buffer),
        }
        self.stats.sync_packets += 1;
        self.transmit()
    }

    fn transmit(&mut self) -> Result<(), DmxError> {
        self.transport
            .send(&self.buffer)
            .map_err(|e| DmxError::Io {
                peer: self.transport.peer(),
                message: e.to_string(),
            })?;
        self.stats.bytes += self.buffer.len() as u64;
        Ok(())
    }
}
