//! GVSP block assembly into the shared [`BufferPool`], with no I/O: the
//! stream driver feeds it datagrams and sends the resend requests it asks
//! for. Packet 0 is the leader, packets 1..=N the payload, N+1 the trailer.
//! A block is delivered `Complete` only when every image byte arrived.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::camera::{BufferPool, Frame, FrameStatus, PixelFormat, StreamStats};

use super::gvsp::{self, GvspHeader, GvspPacket, ImageLeader};
use super::transport::ScatterSlot;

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
    /// Headers and overflow bytes of a batch received in place.
    heads: Vec<[u8; gvsp::EXTENDED_HEADER_LEN]>,
    tails: Vec<[u8; TAIL_LEN]>,
    /// A datagram received outside the frame (no block open).
    scratch: Vec<u8>,
    /// Datagrams of a batch that missed their slot, moved out of the frame.
    spill: Vec<u8>,
}

/// Datagrams per [`Assembler::receive`] batch.
pub const MAX_BATCH: usize = 64;
/// Room after each in-place slot: a leader or trailer that arrives in a
/// payload slot of a small packet size still fits whole.
const TAIL_LEN: usize = 64;
/// Larger than any UDP datagram.
const SCRATCH_LEN: usize = 65536;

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
            heads: vec![[0; gvsp::EXTENDED_HEADER_LEN]; MAX_BATCH],
            tails: vec![[0; TAIL_LEN]; MAX_BATCH],
            scratch: Vec::new(),
            spill: Vec::new(),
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

    /// Receives the next datagrams through `recv` (a transport's
    /// [`DatagramTransport::recv_scatter`](super::transport::DatagramTransport::recv_scatter))
    /// and assembles them; `now` is read once they arrived. While a block
    /// is open, the slots predict the next in-order payload packets: each
    /// header lands in a small buffer and its payload straight in its place
    /// in the frame, so in-order data is copied once, by the kernel. A
    /// datagram that is not the predicted packet is moved out and fed to
    /// [`Self::push`]. Returns how many datagrams arrived.
    pub fn receive<E>(
        &mut self,
        recv: impl FnOnce(&mut [ScatterSlot<'_>]) -> Result<usize, E>,
        now: impl FnOnce() -> Instant,
    ) -> Result<usize, E> {
        let Some((first, count, head_len)) = self.predict() else {
            if self.scratch.len() < SCRATCH_LEN {
                self.scratch.resize(SCRATCH_LEN, 0);
            }
            let mut slots = [ScatterSlot::new(&mut [], &mut self.scratch, &mut [])];
            let n = recv(&mut slots)?;
            let (len, truncated) = (slots[0].len.min(SCRATCH_LEN), slots[0].truncated);
            if n > 0 {
                let scratch = std::mem::take(&mut self.scratch);
                self.push_received(&scratch[..len], truncated, now());
                self.scratch = scratch;
            }
            return Ok(n.min(1));
        };
        let chunk = self.config.packet_data_len;
        let mut results = [(0usize, false); MAX_BATCH];
        let n = {
            let Some(b) = self.current.as_mut() else {
                return Ok(0);
            };
            let start = (first as usize - 1) * chunk;
            let mut slots: Vec<ScatterSlot<'_>> = b.buffer[start..]
                .chunks_mut(chunk)
                .zip(self.heads.iter_mut())
                .zip(self.tails.iter_mut())
                .take(count)
                .map(|((body, head), tail)| ScatterSlot::new(&mut head[..head_len], body, tail))
                .collect();
            let n = recv(&mut slots)?.min(slots.len());
            for (r, s) in results.iter_mut().zip(&slots[..n]) {
                *r = (s.len, s.truncated);
            }
            n
        };
        if n > 0 {
            self.assemble_batch(first, head_len, &results[..n], now());
        }
        Ok(n)
    }

    /// The next payload packets of the open block, to receive in place:
    /// (first packet id, how many, header length).
    fn predict(&self) -> Option<(u32, usize, usize)> {
        let chunk = self.config.packet_data_len;
        let b = self.current.as_ref()?;
        if chunk == 0 {
            return None;
        }
        let (head_len, max_id) = if b.header.extended_ids {
            (gvsp::EXTENDED_HEADER_LEN, u64::from(u32::MAX))
        } else {
            (gvsp::HEADER_LEN, 0xFF_FFFF)
        };
        let first = u64::from(b.highest_packet) + 1;
        let mut count = 0;
        while count < MAX_BATCH {
            let id = first + count as u64;
            let index = (id - 1) as usize;
            if id > max_id
                || index >= b.received.len()
                || b.received[index]
                || index.checked_mul(chunk)? >= b.buffer.len()
            {
                break;
            }
            count += 1;
        }
        (count > 0).then_some((first as u32, count, head_len))
    }

    /// Accounts a batch received into predicted slots (see [`Self::receive`]).
    fn assemble_batch(
        &mut self,
        first: u32,
        head_len: usize,
        results: &[(usize, bool)],
        now: Instant,
    ) {
        let chunk = self.config.packet_data_len;
        let Some(b) = self.current.as_ref() else {
            return;
        };
        let block = b.header;
        let body = |i: usize| {
            let start = (first as usize - 1 + i) * chunk;
            start..(start + chunk).min(b.buffer.len())
        };
        // Datagrams up to the first one that is not its slot's packet are in
        // place. From that one on, all are moved out before any is fed: a
        // packet placed by copy may land on a later slot.
        let mut headers = Vec::with_capacity(results.len());
        // A transport cannot have stored more than the slot holds.
        let capacity = |i: usize| head_len + body(i).len() + TAIL_LEN;
        let results: Vec<(usize, bool)> = results
            .iter()
            .enumerate()
            .map(|(i, &(len, truncated))| (len.min(capacity(i)), truncated))
            .collect();
        for (i, &(len, truncated)) in results.iter().enumerate() {
            let fits = !truncated && len > head_len && len - head_len <= body(i).len();
            match gvsp::decode(&self.heads[i][..head_len.min(len)]) {
                Ok(GvspPacket::Payload(h, _))
                    if fits
                        && h.extended_ids == block.extended_ids
                        && h.block_id == block.block_id
                        && h.packet_id == first + i as u32 =>
                {
                    headers.push(h);
                }
                _ => break,
            }
        }
        let in_place = headers.len();
        self.spill.clear();
        let mut spilled = Vec::new();
        for (i, &(len, truncated)) in results.iter().enumerate().skip(in_place) {
            let start = self.spill.len();
            let head = head_len.min(len);
            self.spill.extend_from_slice(&self.heads[i][..head]);
            let range = body(i);
            let in_body = (len - head).min(range.len());
            self.spill
                .extend_from_slice(&b.buffer[range.start..range.start + in_body]);
            self.spill
                .extend_from_slice(&self.tails[i][..(len - head - in_body).min(TAIL_LEN)]);
            spilled.push((start..self.spill.len(), truncated));
        }
        for (i, h) in headers.into_iter().enumerate() {
            self.counters.packets += 1;
            self.counters.in_place += 1;
            self.place(h, results[i].0 - head_len, None, now);
        }
        let spill = std::mem::take(&mut self.spill);
        for (range, truncated) in spilled {
            self.push_received(&spill[range], truncated, now);
        }
        self.spill = spill;
    }

    /// Feeds a received datagram; `truncated`: it was longer than the
    /// space offered, so a payload is larger than negotiated (a leader or
    /// trailer still has its fields in the stored bytes).
    fn push_received(&mut self, datagram: &[u8], truncated: bool, now: Instant) {
        if truncated && matches!(gvsp::decode(datagram), Ok(GvspPacket::Payload(..))) {
            self.counters.packets += 1;
            self.counters.wrong_size += 1;
            return;
        }
        self.push(datagram, now);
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
    /// place, or `None` when it was received in place (see [`Self::receive`]).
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
