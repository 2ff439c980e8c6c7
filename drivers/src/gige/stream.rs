//! GVSP block assembly into the shared [`BufferPool`], with no I/O: the
//! stream driver feeds it datagrams and sends the resend requests it asks
//! for. Packet 0 is the leader, packets 1..=N the payload, N+1 the trailer.
//! A block is delivered `Complete` only when every image byte arrived.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::camera::{BufferPool, Frame, FrameStatus, PixelFormat, StreamStats};

use super::gvsp::{self, GvspHeader, GvspPacket, ImageLeader};

/// GVSP-specific counters, beside the shared [`StreamStats`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GvspCounters {
    pub packets: u64,
    /// Datagrams that did not decode (too short, unknown format, payload type).
    pub malformed: u64,
    /// Payload packets longer than the negotiated packet size.
    pub wrong_size: u64,
    /// Packets that arrived after a later packet of the same block.
    pub out_of_order: u64,
    /// Packets repeated (e.g. a resend of a packet that had arrived).
    pub duplicates: u64,
    pub resend_requests: u64,
    /// Holes filled after a resend request.
    pub recovered_packets: u64,
    /// Payload packets received in place (no copy).
    pub in_place: u64,
}

/// A request the driver turns into a GVCP PACKETRESEND.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResendRequest {
    pub block_id: u64,
    pub first_packet: u32,
    pub last_packet: u32,
    pub extended_ids: bool,
}

#[derive(Debug, Clone, Copy)]
pub struct AssemblerConfig {
    /// Payload bytes per data packet (SCPS minus [`gvsp::PACKET_OVERHEAD`]).
    pub packet_data_len: usize,
    pub resend: bool,
    /// How long a block with holes waits for resent packets.
    pub resend_timeout_ms: u32,
    /// A block silent this long (lost trailer, lost tail) is given up.
    pub block_timeout_ms: u32,
}

struct Block {
    header: GvspHeader,
    leader: ImageLeader,
    buffer: Vec<u8>,
    image_len: usize,
    received: Vec<bool>,
    received_bytes: usize,
    highest_packet: u32,
    trailer_seen: bool,
    overflow: bool,
    resend_requested: bool,
    last_activity: Instant,
    give_up_at: Option<Instant>,
}

/// Assembles GVSP datagrams into frames.
pub struct Assembler {
    config: AssemblerConfig,
    pool: BufferPool,
    current: Option<Block>,
    last_leader_block: Option<u64>,
    finished_block: Option<u64>,
    ready: VecDeque<Frame>,
    stats: StreamStats,
    counters: GvspCounters,
    resends: Vec<ResendRequest>,
    direct: Option<Direct>,
    scratch: Vec<u8>,
}

/// The bytes a direct slot overlaps, to restore.
struct Direct {
    start: usize,
    packet_id: u32,
    before: [u8; gvsp::HEADER_LEN],
    after: u8,
}

impl std::fmt::Debug for Assembler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Assembler")
            .field("config", &self.config)
            .field("stats", &self.stats)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

/// Block ids a standard (16-bit) stream skips: 0 is invalid, ids wrap to 1.
fn blocks_between(last: u64, next: u64, extended: bool) -> u64 {
    if extended {
        return next.wrapping_sub(last).saturating_sub(1);
    }
    let (last, next) = (last & 0xFFFF, next & 0xFFFF);
    if next > last {
        next - last - 1
    } else {
        // Wrapped: last..=0xFFFF, then 1..next.
        (0xFFFF - last) + next.saturating_sub(1)
    }
}

impl Assembler {
    pub fn new(config: AssemblerConfig, pool: BufferPool) -> Assembler {
        Assembler {
            config,
            pool,
            current: None,
            last_leader_block: None,
            finished_block: None,
            ready: VecDeque::new(),
            stats: StreamStats::default(),
            counters: GvspCounters::default(),
            resends: Vec::new(),
            direct: None,
            scratch: Vec::with_capacity(65536),
        }
    }

    pub fn stats(&self) -> StreamStats {
        self.stats
    }
    pub fn counters(&self) -> GvspCounters {
        self.counters
    }
    pub fn pool(&self) -> &BufferPool {
        &self.pool
    }

    /// A delivered frame, oldest first.
    pub fn pop_frame(&mut self) -> Option<Frame> {
        self.ready.pop_front()
    }

    /// Resend requests raised since the last call.
    pub fn take_resends(&mut self) -> std::vec::Drain<'_, ResendRequest> {
        self.resends.drain(..)
    }

    pub fn requeue(&mut self, frame: Frame) {
        self.pool.give_back(frame.into_buffer());
    }

    /// A slot to receive the next datagram straight into the frame buffer,
    /// saving the copy from a scratch buffer: the region where the next
    /// in-order payload packet's header (8 bytes, standard ids) and data
    /// land, plus one byte to detect an oversized datagram. The bytes it
    /// overlaps are saved and restored by [`Self::commit_direct`], which
    /// must follow with the received length. `None`: receive into a
    /// scratch buffer and call [`Self::push`].
    pub fn direct_slot(&mut self) -> Option<&mut [u8]> {
        let chunk = self.config.packet_data_len;
        let b = self.current.as_mut()?;
        if b.header.extended_ids || chunk < gvsp::HEADER_LEN {
            return None;
        }
        let packet_id = b.highest_packet.checked_add(1)?;
        // Packet 1 has no room for the header before it.
        if packet_id < 2 {
            return None;
        }
        let index = (packet_id - 1) as usize;
        let offset = index.checked_mul(chunk)?;
        let start = offset - gvsp::HEADER_LEN;
        let end = offset + chunk + 1;
        if end > b.buffer.len() || index >= b.received.len() || b.received[index] {
            return None;
        }
        let mut before = [0u8; gvsp::HEADER_LEN];
        before.copy_from_slice(&b.buffer[start..offset]);
        self.direct = Some(Direct {
            start,
            packet_id,
            before,
            after: b.buffer[end - 1],
        });
        Some(&mut b.buffer[start..end])
    }

    /// Completes a [`Self::direct_slot`] receive of `len` bytes.
    pub fn commit_direct(&mut self, len: usize, now: Instant) {
        let Some(d) = self.direct.take() else {
            return;
        };
        let chunk = self.config.packet_data_len;
        let Some(b) = self.current.as_mut() else {
            return;
        };
        let offset = d.start + gvsp::HEADER_LEN;
        if len == 0 {
            // Nothing arrived.
            b.buffer[d.start..offset].copy_from_slice(&d.before);
            b.buffer[offset + chunk] = d.after;
            return;
        }
        let slot = &b.buffer[d.start..(d.start + len).min(b.buffer.len())];
        let in_place = len >= gvsp::HEADER_LEN
            && len <= chunk + gvsp::HEADER_LEN
            && slot[4] == gvsp::format::PAYLOAD
            && u16::from_be_bytes([slot[2], slot[3]]) == b.header.block_id as u16
            && u32::from_be_bytes([0, slot[5], slot[6], slot[7]]) == d.packet_id;
        if in_place {
            let status = u16::from_be_bytes([slot[0], slot[1]]);
            b.buffer[d.start..offset].copy_from_slice(&d.before);
            b.buffer[offset + chunk] = d.after;
            let h = GvspHeader {
                status,
                block_id: b.header.block_id,
                packet_id: d.packet_id,
                extended_ids: false,
            };
            self.counters.packets += 1;
            self.counters.in_place += 1;
            self.place(h, len - gvsp::HEADER_LEN, None, now);
            return;
        }
        // Something else arrived: move it out, put the frame back, process.
        let n = len.min(b.buffer.len() - d.start);
        self.scratch.clear();
        self.scratch
            .extend_from_slice(&b.buffer[d.start..d.start + n]);
        b.buffer[d.start..offset].copy_from_slice(&d.before);
        b.buffer[offset + chunk] = d.after;
        let scratch = std::mem::take(&mut self.scratch);
        if len > chunk + gvsp::HEADER_LEN {
            // Filled the slot and its guard byte: larger than negotiated.
            self.counters.packets += 1;
            self.counters.wrong_size += 1;
        } else {
            self.push(&scratch, now);
        }
        self.scratch = scratch;
    }

    /// When the pending block should be looked at again, if any.
    pub fn next_deadline(&self) -> Option<Instant> {
        let b = self.current.as_ref()?;
        let silent =
            b.last_activity + Duration::from_millis(u64::from(self.config.block_timeout_ms));
        Some(b.give_up_at.map_or(silent, |g| g.min(silent)))
    }

    /// Gives up on a pending block whose deadline passed.
    pub fn poll(&mut self, now: Instant) {
        if self.next_deadline().is_some_and(|d| now >= d) {
            self.finish(None);
        }
    }

    /// Feeds one datagram.
    pub fn push(&mut self, datagram: &[u8], now: Instant) {
        self.counters.packets += 1;
        let packet = match gvsp::decode(datagram) {
            Ok(p) => p,
            Err(_) => {
                self.counters.malformed += 1;
                return;
            }
        };
        let h = packet.header();
        let current_id = self.current.as_ref().map(|b| b.header.block_id);
        match packet {
            GvspPacket::Leader(h, leader) => {
                if current_id == Some(h.block_id) || self.finished_block == Some(h.block_id) {
                    self.counters.duplicates += 1;
                    return;
                }
                if self.current.is_some() {
                    self.finish(Some(FrameStatus::Interrupted));
                }
                self.start(h, leader, now);
            }
            GvspPacket::Payload(_, data) => {
                if current_id != Some(h.block_id) {
                    if self.finished_block == Some(h.block_id) {
                        self.counters.duplicates += 1;
                    } else {
                        self.stats.stray_transfers += 1;
                    }
                    return;
                }
                self.payload(h, data, now);
            }
            GvspPacket::Trailer(_, _) => {
                if current_id != Some(h.block_id) {
                    if self.finished_block != Some(h.block_id) {
                        self.stats.stray_transfers += 1;
                    }
                    return;
                }
                self.trailer(h, now);
            }
        }
    }

    fn start(&mut self, h: GvspHeader, leader: ImageLeader, now: Instant) {
        if let Some(last) = self.last_leader_block {
            self.stats.block_id_gaps += blocks_between(last, h.block_id, h.extended_ids);
        }
        self.last_leader_block = Some(h.block_id);
        let Some(buffer) = self.pool.take() else {
            self.stats.underruns += 1;
            // Its packets are dropped as strays; remember it as finished so
            // they are not counted as such.
            self.finished_block = Some(h.block_id);
            return;
        };
        let image_len = PixelFormat(leader.pixel_format).image_len(leader.width, leader.height);
        let image_len = usize::try_from(image_len).unwrap_or(usize::MAX);
        let chunk = self.config.packet_data_len.max(1);
        let packets = image_len.div_ceil(chunk).min(buffer.len() / chunk + 2);
        self.current = Some(Block {
            header: h,
            leader,
            buffer,
            image_len,
            received: vec![false; packets],
            received_bytes: 0,
            highest_packet: 0,
            trailer_seen: false,
            overflow: false,
            resend_requested: false,
            last_activity: now,
            give_up_at: None,
        });
    }

    fn payload(&mut self, h: GvspHeader, data: &[u8], now: Instant) {
        self.place(h, data.len(), Some(data), now);
    }

    /// Accounts payload packet `h` of `len` bytes; `data` is copied into
    /// place, or `None` when it was received in place (see [`Self::direct_slot`]).
    fn place(&mut self, h: GvspHeader, len: usize, data: Option<&[u8]>, now: Instant) {
        let chunk = self.config.packet_data_len.max(1);
        let resend = self.config.resend;
        let Some(b) = self.current.as_mut() else {
            return;
        };
        b.last_activity = now;
        if len > chunk {
            self.counters.wrong_size += 1;
            return;
        }
        if h.packet_id == 0 {
            self.counters.malformed += 1;
            return;
        }
        let index = (h.packet_id - 1) as usize;
        let offset = index.saturating_mul(chunk);
        if index >= b.received.len() || offset + len > b.buffer.len() {
            b.overflow = true;
            return;
        }
        if b.received[index] {
            self.counters.duplicates += 1;
            return;
        }
        if h.packet_id < b.highest_packet {
            self.counters.out_of_order += 1;
            if b.resend_requested {
                self.counters.recovered_packets += 1;
            }
        } else if h.packet_id > b.highest_packet + 1 && resend && !b.trailer_seen {
            // Packets highest+1 .. id-1 have not arrived: ask right away.
            self.resends.push(ResendRequest {
                block_id: b.header.block_id,
                first_packet: b.highest_packet + 1,
                last_packet: h.packet_id - 1,
                extended_ids: h.extended_ids,
            });
            self.counters.resend_requests += 1;
            b.resend_requested = true;
            b.give_up_at =
                Some(now + Duration::from_millis(u64::from(self.config.resend_timeout_ms)));
        }
        b.highest_packet = b.highest_packet.max(h.packet_id);
        if let Some(data) = data {
            b.buffer[offset..offset + len].copy_from_slice(data);
        }
        b.received[index] = true;
        b.received_bytes += len;
        if b.received_bytes >= b.image_len {
            self.finish(None);
        }
    }

    fn trailer(&mut self, h: GvspHeader, now: Instant) {
        let resend = self.config.resend;
        let Some(b) = self.current.as_mut() else {
            return;
        };
        b.last_activity = now;
        b.trailer_seen = true;
        let data_packets = h.packet_id.saturating_sub(1) as usize;
        let missing: Vec<usize> = (0..data_packets.min(b.received.len()))
            .filter(|&i| !b.received[i])
            .collect();
        if missing.is_empty() || !resend {
            self.finish(None);
            return;
        }
        // One request per run of missing packets.
        let mut i = 0;
        while i < missing.len() {
            let first = missing[i];
            let mut last = first;
            while i + 1 < missing.len() && missing[i + 1] == last + 1 {
                i += 1;
                last = missing[i];
            }
            self.resends.push(ResendRequest {
                block_id: b.header.block_id,
                first_packet: first as u32 + 1,
                last_packet: last as u32 + 1,
                extended_ids: h.extended_ids,
            });
            self.counters.resend_requests += 1;
            i += 1;
        }
        b.resend_requested = true;
        b.give_up_at = Some(now + Duration::from_millis(u64::from(self.config.resend_timeout_ms)));
    }

    /// Delivers the pending block: `Complete` only when all image bytes
    /// arrived, else `status` or MissingData.
    fn finish(&mut self, status: Option<FrameStatus>) {
        let Some(b) = self.current.take() else {
            return;
        };
        self.finished_block = Some(b.header.block_id);
        let complete = b.received_bytes >= b.image_len;
        let status = if b.overflow {
            FrameStatus::BufferOverflow {
                buffer_bytes: b.buffer.len() as u64,
            }
        } else if complete && b.header.status == 0 {
            FrameStatus::Complete
        } else if complete {
            FrameStatus::DeviceStatus {
                code: b.header.status,
            }
        } else if b.trailer_seen {
            // The device finished the block; the holes are ours (or the wire's).
            FrameStatus::MissingData {
                expected_bytes: b.image_len as u64,
                received_bytes: b.received_bytes as u64,
            }
        } else {
            status.unwrap_or(FrameStatus::MissingData {
                expected_bytes: b.image_len as u64,
                received_bytes: b.received_bytes as u64,
            })
        };
        let mut frame = Frame::new(b.buffer);
        frame.block_id = b.header.block_id;
        frame.device_timestamp = b.leader.timestamp;
        frame.status = status;
        frame.width = b.leader.width;
        frame.height = b.leader.height;
        frame.pixel_format = PixelFormat(b.leader.pixel_format);
        frame.image_len = b.image_len.min(frame.buffer_mut().len());
        frame.payload_len = frame.image_len;
        if status.is_complete() {
            self.stats.completed += 1;
        } else {
            self.stats.failed += 1;
        }
        self.stats.bytes += b.received_bytes as u64;
        self.ready.push_back(frame);
    }
}
