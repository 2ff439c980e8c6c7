//! The USB3 Vision driver, generic over the two pipes of
//! [`super::transport`].
//!
//! [`U3vCamera::open`] bootstraps a device and yields two handles:
//!
//! - [`U3vControl`] (on [`UsbControlPipe`]): GenCP transactions with request
//!   ids, retries on timeout, PENDING acks that extend the wait, stale acks
//!   skipped; registers and named features ([`CameraControl`]).
//! - [`U3vStream`] (on [`UsbStreamPipe`]): a preallocated pool and a loop
//!   that assembles leader/payload/trailer transfers into pool buffers,
//!   tolerating two leaders in a row, short payloads, trailer errors and
//!   stray transfers, and counting each ([`CameraStream`]).
//!
//! Both are `Send` when their pipes are, and share no state: a consumer
//! thread can wait in [`CameraStream::next_frame`] while another thread
//! sets Gain.
//!
//! # Starting and stopping
//!
//! Starting needs both: the SIRM is configured and the stream enabled by
//! GenCP writes, while the pool belongs to the stream. So
//! [`U3vStream::start`] takes the control handle by reference (start on one
//! thread, then hand the handles to their threads). Stopping is control
//! only ([`U3vControl::stop_acquisition`]: AcquisitionStop, then the stream
//! disabled); the stream handle keeps its frames, pool and counters, and a
//! waiting `next_frame` simply times out. The next `start` gives the
//! buffers of unread and half-assembled frames back to the pool.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use thiserror::Error;

use super::features::{self, FeatureEntry, FeatureKind};
use super::gencp::{self, AckKind, GenCpError, Status};
use super::registers::{self, Abrm, Sbrm, Sirm, TransferPlan, abrm, sirm};
use super::stream::{self, Leader, PacketKind, PayloadStatus, StreamDecodeError, Trailer};
use super::transport::{TransportError, UsbControlPipe, UsbStreamPipe, UsbTransport};
use crate::camera::{
    BufferPool, CameraControl, CameraStream, Feature, FeatureValue, Frame, FrameStatus,
    PixelFormat, StreamStats,
};

/// Before the SBRM is read the host may only assume this ack length.
pub const BOOTSTRAP_MAX_ACK_LEN: u32 = 64;
/// ... and this command length.
pub const BOOTSTRAP_MAX_CMD_LEN: u32 = 64;
/// A device claiming a longer response time than this is not believed.
pub const MAX_RESPONSE_TIME_MS: u32 = 10_000;

#[derive(Debug, Error)]
pub enum U3vError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    GenCp(#[from] GenCpError),
    #[error(transparent)]
    Stream(#[from] StreamDecodeError),
    #[error("device answered {status} for address {address:#x}")]
    DeviceStatus { status: Status, address: u64 },
    #[error("no acknowledge for address {address:#x} after {attempts} attempts")]
    ControlTimeout { address: u64, attempts: u32 },
    #[error("PENDING acks for address {address:#x} extended the wait past {limit_ms} ms")]
    PendingLimit { address: u64, limit_ms: u32 },
    #[error("expected a {expected} ack for request {request_id}, got another kind")]
    UnexpectedAck {
        expected: &'static str,
        request_id: u16,
    },
    #[error("read of {expected} bytes at {address:#x} returned {got}")]
    ShortRead {
        address: u64,
        expected: usize,
        got: usize,
    },
    #[error("write of {expected} bytes at {address:#x} wrote {written}")]
    ShortWrite {
        address: u64,
        expected: usize,
        written: usize,
    },
    #[error("SBRM max {what} transfer length {value} is below the minimum {min}")]
    TransferLimit {
        what: &'static str,
        value: u32,
        min: u32,
    },
    #[error("feature {feature} is not in this camera's register table")]
    UnknownFeature { feature: Feature },
    #[error("feature {feature} takes a {expected} value")]
    WrongValueType {
        feature: Feature,
        expected: &'static str,
    },
    #[error("feature {feature} value {value} is outside {min}..={max}")]
    OutOfRange {
        feature: Feature,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("feature {feature} has no entry {entry:?}")]
    UnknownEntry { feature: Feature, entry: String },
    #[error("feature {feature} register holds {value:#x}, which no entry names")]
    UnknownRegisterValue { feature: Feature, value: u32 },
    #[error("feature {feature} is a command; use execute")]
    IsCommand { feature: Feature },
    #[error("feature {feature} is not a command")]
    NotCommand { feature: Feature },
    #[error("the device has no stream channel")]
    NoStreamChannel,
    #[error(
        "RequiredPayloadSize {required} bytes exceeds the limit {limit} (U3vConfig::max_payload_bytes)"
    )]
    PayloadTooLarge { required: u64, limit: u64 },
    #[error("the stream is not started")]
    NotStreaming,
    #[error("no frame within {timeout_ms} ms")]
    FrameTimeout { timeout_ms: u32 },
    #[error(
        "the stream handle of camera {stream_serial:?} was given the control handle of camera {control_serial:?}"
    )]
    ForeignControl {
        stream_serial: String,
        control_serial: String,
    },
}

/// Driver settings.
#[derive(Debug, Clone)]
pub struct U3vConfig {
    /// Wait for each ack (a PENDING ack replaces it with the device's
    /// figure). After bootstrap it is raised to the ABRM's maximum device
    /// response time when that is longer (capped at
    /// [`MAX_RESPONSE_TIME_MS`]).
    pub control_timeout_ms: u32,
    /// Resends of a command whose ack did not come.
    pub control_retries: u32,
    /// Upper bound on the total extension PENDING acks may grant one command.
    pub pending_limit_ms: u32,
    /// Pool buffers.
    pub buffer_count: usize,
    /// Largest bulk transfer the host asks for.
    pub max_transfer_size: u32,
    /// Refuse a required payload larger than this (protects memory).
    pub max_payload_bytes: u64,
    /// The feature register table (see [`features`]).
    pub feature_table: &'static [FeatureEntry],
}

impl Default for U3vConfig {
    fn default() -> Self {
        U3vConfig {
            control_timeout_ms: 200,
            control_retries: 3,
            pending_limit_ms: 5_000,
            buffer_count: 4,
            max_transfer_size: 1 << 20,
            max_payload_bytes: 64 << 20,
            feature_table: features::SIM_FEATURE_TABLE,
        }
    }
}

/// Control-channel counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ControlStats {
    pub commands: u64,
    pub retries: u64,
    pub pending_acks: u64,
    /// Acks whose request id was not the one awaited (late answers), skipped.
    pub stale_acks: u64,
    /// Acks that failed to decode, treated like a lost ack.
    pub malformed_acks: u64,
}

enum Assembly {
    Idle,
    Filling {
        frame: Frame,
        leader: Leader,
        received: usize,
        transfer_index: u32,
        overflowed: bool,
    },
    /// A block for which no buffer was free: read and dropped.
    Discarding,
}

struct StreamState {
    pool: BufferPool,
    filled: VecDeque<Frame>,
    plan: TransferPlan,
    /// Leader/trailer-sized reads, and data that does not fit a buffer.
    scratch: Vec<u8>,
    header_len: usize,
    assembly: Assembly,
    last_block_id: Option<u64>,
    last_trigger_counter: Option<u64>,
    stats: StreamStats,
}

/// What [`U3vCamera::open`] yields: the control and the stream handle.
pub type U3vHandles<T> = (
    U3vControl<<T as UsbTransport>::Control>,
    U3vStream<<T as UsbTransport>::Stream>,
);

/// Opens USB3 Vision cameras (see the module docs for the handle contract).
#[derive(Debug)]
pub enum U3vCamera {}

impl U3vCamera {
    /// Bootstraps the device on the transport's control pipe (ABRM, then
    /// the SBRM it points to) and returns the control and stream handles.
    pub fn open<T: UsbTransport>(
        transport: T,
        config: U3vConfig,
    ) -> Result<U3vHandles<T>, U3vError> {
        // Tags the pair, so a stream is only ever started through its own
        // camera's control handle.
        static NEXT_SESSION: AtomicU64 = AtomicU64::new(1);
        let session = NEXT_SESSION.fetch_add(1, Ordering::Relaxed);
        let (control_pipe, stream_pipe) = transport.into_pipes();
        let control = U3vControl::open(control_pipe, config.clone(), session)?;
        let serial = control.abrm.serial_number.clone();
        Ok((
            control,
            U3vStream::new(stream_pipe, config, session, serial),
        ))
    }
}

/// The control handle: GenCP on the control pipe (registers, features,
/// acquisition stop).
pub struct U3vControl<C> {
    pipe: C,
    session: u64,
    config: U3vConfig,
    control_timeout_ms: u32,
    request_id: u16,
    max_cmd_len: u32,
    max_ack_len: u32,
    cmd_buf: Vec<u8>,
    ack_buf: Vec<u8>,
    abrm: Abrm,
    sbrm: Sbrm,
    control_stats: ControlStats,
}

impl<C> std::fmt::Debug for U3vControl<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("U3vControl")
            .field("model", &self.abrm.model_name)
            .field("serial", &self.abrm.serial_number)
            .finish_non_exhaustive()
    }
}

/// The stream handle: the stream pipe, the pool and the frame assembly.
pub struct U3vStream<S> {
    pipe: S,
    session: u64,
    serial: String,
    config: U3vConfig,
    stream: Option<StreamState>,
}

impl<S> std::fmt::Debug for U3vStream<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("U3vStream")
            .field("started", &self.stream.is_some())
            .field("stats", &self.stream.as_ref().map(|s| s.stats))
            .finish_non_exhaustive()
    }
}

enum Expect<'a> {
    Read(&'a mut [u8]),
    Write(usize),
}

impl<C: UsbControlPipe> U3vControl<C> {
    /// Opens the camera: reads the ABRM, then the SBRM it points to.
    fn open(pipe: C, config: U3vConfig, session: u64) -> Result<Self, U3vError> {
        let mut cam = U3vControl {
            pipe,
            session,
            control_timeout_ms: config.control_timeout_ms,
            config,
            request_id: 0,
            max_cmd_len: BOOTSTRAP_MAX_CMD_LEN,
            max_ack_len: BOOTSTRAP_MAX_ACK_LEN,
            cmd_buf: Vec::with_capacity(1024),
            ack_buf: vec![0; BOOTSTRAP_MAX_ACK_LEN as usize],
            abrm: Abrm::parse(&[]),
            sbrm: Sbrm::parse(&[]),
            control_stats: ControlStats::default(),
        };
        let mut abrm_bytes = vec![0u8; abrm::BOOTSTRAP_LEN];
        cam.read_memory(0, &mut abrm_bytes)?;
        cam.abrm = Abrm::parse(&abrm_bytes);
        cam.control_timeout_ms = cam.control_timeout_ms.max(
            cam.abrm
                .max_device_response_time_ms
                .min(MAX_RESPONSE_TIME_MS),
        );
        let mut sbrm_bytes = vec![0u8; registers::sbrm::LEN];
        cam.read_memory(cam.abrm.sbrm_address, &mut sbrm_bytes)?;
        cam.sbrm = Sbrm::parse(&sbrm_bytes);
        // The prefix plus the READMEM SCD must fit, with room for data.
        for (what, value) in [
            ("command", cam.sbrm.max_cmd_transfer_len),
            ("ack", cam.sbrm.max_ack_transfer_len),
        ] {
            if value < 32 {
                return Err(U3vError::TransferLimit {
                    what,
                    value,
                    min: 32,
                });
            }
        }
        cam.max_cmd_len = cam.sbrm.max_cmd_transfer_len.min(1 << 16);
        cam.max_ack_len = cam.sbrm.max_ack_transfer_len.min(1 << 16);
        cam.ack_buf = vec![0; cam.max_ack_len as usize];
        Ok(cam)
    }

    pub fn abrm(&self) -> &Abrm {
        &self.abrm
    }
    pub fn sbrm(&self) -> &Sbrm {
        &self.sbrm
    }
    /// The ack wait in use: the configured one, or the device's maximum
    /// response time when longer.
    pub fn control_timeout_ms(&self) -> u32 {
        self.control_timeout_ms
    }

    pub fn control_stats(&self) -> ControlStats {
        self.control_stats
    }

    /// The control pipe, e.g. to reach a simulated device in a test.
    pub fn pipe_mut(&mut self) -> &mut C {
        &mut self.pipe
    }

    /// Reads `buf.len()` bytes at `address`, split to fit the ack length.
    pub fn read_memory(&mut self, address: u64, buf: &mut [u8]) -> Result<(), U3vError> {
        let step = (self.max_ack_len as usize - gencp::PREFIX_LEN).min(usize::from(u16::MAX));
        let mut done = 0;
        while done < buf.len() {
            let n = step.min(buf.len() - done);
            let at = address + done as u64;
            self.cmd_buf.clear();
            let id = self.next_id();
            gencp::encode_read_mem(&mut self.cmd_buf, id, at, n as u16);
            self.transact(id, at, Expect::Read(&mut buf[done..done + n]))?;
            done += n;
        }
        Ok(())
    }

    /// Writes `data` at `address`, split to fit the command length.
    pub fn write_memory(&mut self, address: u64, data: &[u8]) -> Result<(), U3vError> {
        let step = self.max_cmd_len as usize - gencp::WRITEMEM_CMD_HEADER_LEN;
        let mut done = 0;
        while done < data.len() {
            let n = step.min(data.len() - done);
            let at = address + done as u64;
            self.cmd_buf.clear();
            let id = self.next_id();
            gencp::encode_write_mem(&mut self.cmd_buf, id, at, &data[done..done + n])?;
            self.transact(id, at, Expect::Write(n))?;
            done += n;
        }
        Ok(())
    }

    pub fn read_u32(&mut self, address: u64) -> Result<u32, U3vError> {
        let mut b = [0u8; 4];
        self.read_memory(address, &mut b)?;
        Ok(u32::from_le_bytes(b))
    }

    pub fn write_u32(&mut self, address: u64, value: u32) -> Result<(), U3vError> {
        self.write_memory(address, &value.to_le_bytes())
    }

    fn next_id(&mut self) -> u16 {
        self.request_id = gencp::next_request_id(self.request_id);
        self.request_id
    }

    /// Sends `cmd_buf` and waits for the ack of `request_id`.
    fn transact(
        &mut self,
        request_id: u16,
        address: u64,
        mut expect: Expect<'_>,
    ) -> Result<(), U3vError> {
        self.control_stats.commands += 1;
        let attempts = self.config.control_retries + 1;
        for attempt in 0..attempts {
            if attempt > 0 {
                self.control_stats.retries += 1;
            }
            match self
                .pipe
                .send_command(&self.cmd_buf, self.control_timeout_ms)
            {
                Ok(_) => {}
                Err(TransportError::Timeout { .. }) => continue,
                Err(e) => return Err(e.into()),
            }
            let mut wait_ms = self.control_timeout_ms;
            let mut pending_total_ms: u32 = 0;
            loop {
                let n = match self.pipe.receive_ack(&mut self.ack_buf, wait_ms) {
                    Ok(n) => n.min(self.ack_buf.len()),
                    Err(TransportError::Timeout { .. }) => break,
                    Err(e) => return Err(e.into()),
                };
                let ack = match gencp::decode_ack(&self.ack_buf[..n]) {
                    Ok(ack) => ack,
                    Err(_) => {
                        // A corrupted ack is as good as a lost one: resend.
                        self.control_stats.malformed_acks += 1;
                        break;
                    }
                };
                if ack.request_id != request_id {
                    self.control_stats.stale_acks += 1;
                    continue;
                }
                if let AckKind::Pending { timeout_ms } = ack.kind {
                    self.control_stats.pending_acks += 1;
                    pending_total_ms = pending_total_ms.saturating_add(u32::from(timeout_ms));
                    if pending_total_ms > self.config.pending_limit_ms {
                        return Err(U3vError::PendingLimit {
                            address,
                            limit_ms: self.config.pending_limit_ms,
                        });
                    }
                    // The device promises an answer within timeout_ms.
                    wait_ms = u32::from(timeout_ms).max(1) + self.control_timeout_ms;
                    continue;
                }
                if !ack.status.is_success() {
                    return Err(U3vError::DeviceStatus {
                        status: ack.status,
                        address,
                    });
                }
                return match (ack.kind, &mut expect) {
                    (AckKind::ReadMem { data }, Expect::Read(buf)) => {
                        if data.len() != buf.len() {
                            return Err(U3vError::ShortRead {
                                address,
                                expected: buf.len(),
                                got: data.len(),
                            });
                        }
                        buf.copy_from_slice(data);
                        Ok(())
                    }
                    (AckKind::WriteMem { length_written }, Expect::Write(len)) => {
                        if usize::from(length_written) != *len {
                            return Err(U3vError::ShortWrite {
                                address,
                                expected: *len,
                                written: usize::from(length_written),
                            });
                        }
                        Ok(())
                    }
                    (_, Expect::Read(_)) => Err(U3vError::UnexpectedAck {
                        expected: "READMEM",
                        request_id,
                    }),
                    (_, Expect::Write(_)) => Err(U3vError::UnexpectedAck {
                        expected: "WRITEMEM",
                        request_id,
                    }),
                };
            }
        }
        Err(U3vError::ControlTimeout { address, attempts })
    }

    fn entry(&self, feature: Feature) -> Result<FeatureEntry, U3vError> {
        features::lookup(self.config.feature_table, feature)
            .copied()
            .ok_or(U3vError::UnknownFeature { feature })
    }

    /// Reads the SIRM.
    pub fn sirm(&mut self) -> Result<Sirm, U3vError> {
        if self.sbrm.num_stream_channels == 0 || self.sbrm.sirm_address == 0 {
            return Err(U3vError::NoStreamChannel);
        }
        let mut b = vec![0u8; sirm::LEN];
        self.read_memory(self.sbrm.sirm_address, &mut b)?;
        Ok(Sirm::parse(&b))
    }

    /// AcquisitionStop, then disables the stream. The stream handle keeps
    /// its frames (those not yet returned stay valid), pool and counters.
    pub fn stop_acquisition(&mut self) -> Result<(), U3vError> {
        self.execute(Feature::AcquisitionStop)?;
        let base = self.sbrm.sirm_address;
        self.write_u32(base + sirm::SI_CONTROL, 0)
    }
}

impl<S: UsbStreamPipe> U3vStream<S> {
    fn new(pipe: S, config: U3vConfig, session: u64, serial: String) -> Self {
        U3vStream {
            pipe,
            session,
            serial,
            config,
            stream: None,
        }
    }

    /// The stream pipe, e.g. to script transfers in a test.
    pub fn pipe_mut(&mut self) -> &mut S {
        &mut self.pipe
    }

    /// Whether [`U3vStream::start`] has run (the pool exists).
    pub fn is_started(&self) -> bool {
        self.stream.is_some()
    }

    /// Starts acquisition through `control`: configures the SIRM from the
    /// device's required sizes, (re)builds the pool, clears the stream pipe,
    /// enables the stream and runs AcquisitionStart.
    pub fn start<C: UsbControlPipe>(
        &mut self,
        control: &mut U3vControl<C>,
    ) -> Result<(), U3vError> {
        if control.session != self.session {
            return Err(U3vError::ForeignControl {
                stream_serial: self.serial.clone(),
                control_serial: control.abrm.serial_number.clone(),
            });
        }
        let si = control.sirm()?;
        let base = control.sbrm.sirm_address;
        let align = si.alignment();
        if si.required_payload_size > self.config.max_payload_bytes {
            return Err(U3vError::PayloadTooLarge {
                required: si.required_payload_size,
                limit: self.config.max_payload_bytes,
            });
        }
        let plan = TransferPlan::new(
            si.required_payload_size,
            self.config.max_transfer_size,
            align,
        );
        let max_leader = registers::align_up(u64::from(si.required_leader_size), align) as u32;
        let max_trailer = registers::align_up(u64::from(si.required_trailer_size), align) as u32;
        control.write_u32(base + sirm::MAX_LEADER_SIZE, max_leader)?;
        control.write_u32(base + sirm::PAYLOAD_TRANSFER_SIZE, plan.transfer_size)?;
        control.write_u32(base + sirm::PAYLOAD_TRANSFER_COUNT, plan.transfer_count)?;
        control.write_u32(base + sirm::PAYLOAD_FINAL_TRANSFER1_SIZE, plan.final1_size)?;
        control.write_u32(base + sirm::PAYLOAD_FINAL_TRANSFER2_SIZE, plan.final2_size)?;
        control.write_u32(base + sirm::MAX_TRAILER_SIZE, max_trailer)?;
        let buffer_len = u64::from(plan.transfer_size) * u64::from(plan.transfer_count)
            + u64::from(plan.final1_size)
            + u64::from(plan.final2_size);
        let header_len = (max_leader.max(max_trailer) as usize)
            .max(stream::IMAGE_LEADER_LEN)
            .max(stream::CHUNK_TRAILER_LEN);
        let scratch_len = header_len
            .max(plan.transfer_size as usize)
            .max(plan.final1_size as usize);
        // Reuse the pool across restarts when the geometry did not change.
        // Frames filled but not taken, and a block left half-assembled by
        // the last stop, give their buffers back first.
        let pool = match self.stream.take() {
            Some(mut s) if s.pool.buffer_len() == buffer_len as usize => {
                while let Some(frame) = s.filled.pop_front() {
                    s.pool.give_back(frame.into_buffer());
                }
                if let Assembly::Filling { frame, .. } = s.assembly {
                    s.pool.give_back(frame.into_buffer());
                }
                s.pool
            }
            _ => BufferPool::new(self.config.buffer_count, buffer_len as usize),
        };
        self.stream = Some(StreamState {
            pool,
            filled: VecDeque::with_capacity(self.config.buffer_count),
            plan,
            scratch: vec![0; scratch_len],
            header_len,
            assembly: Assembly::Idle,
            last_block_id: None,
            last_trigger_counter: None,
            stats: StreamStats::default(),
        });
        // Start from a clean pipe, as Aravis does before streaming.
        self.pipe.clear_halt()?;
        control.write_u32(base + sirm::SI_CONTROL, sirm::CONTROL_STREAM_ENABLE)?;
        control.execute(Feature::AcquisitionStart)
    }

    /// Reads one stream transfer and advances the assembly.
    fn pump(&mut self, timeout_ms: u32) -> Result<(), U3vError> {
        let s = self.stream.as_mut().ok_or(U3vError::NotStreaming)?;
        let assembly = std::mem::replace(&mut s.assembly, Assembly::Idle);
        match assembly {
            Assembly::Idle | Assembly::Discarding => {
                let discarding = matches!(assembly, Assembly::Discarding);
                s.assembly = assembly;
                let n = self
                    .pipe
                    .read_transfer(&mut s.scratch, timeout_ms)?
                    .min(s.scratch.len());
                let t = &s.scratch[..n];
                match stream::classify(t) {
                    PacketKind::Leader => {
                        let leader = stream::decode_leader(t);
                        s.begin(leader);
                    }
                    PacketKind::Trailer if discarding => s.assembly = Assembly::Idle,
                    PacketKind::Data if discarding => {}
                    _ => s.stats.stray_transfers += 1,
                }
                Ok(())
            }
            Assembly::Filling {
                mut frame,
                leader,
                mut received,
                mut transfer_index,
                mut overflowed,
            } => {
                let next = s.plan.transfer_len(transfer_index).unwrap_or(0) as usize;
                let want = next.max(s.header_len);
                let room = frame.buffer_mut().len() - received;
                let into_frame = room >= want;
                let result = if into_frame {
                    self.pipe.read_transfer(
                        &mut frame.buffer_mut()[received..received + want],
                        timeout_ms,
                    )
                } else {
                    let len = want.min(s.scratch.len());
                    self.pipe.read_transfer(&mut s.scratch[..len], timeout_ms)
                };
                // A pipe never reports more than the buffer; clamp anyway.
                let n = match result {
                    Ok(n) if into_frame => n.min(want),
                    Ok(n) => n.min(want.min(s.scratch.len())),
                    Err(e) => {
                        s.assembly = Assembly::Filling {
                            frame,
                            leader,
                            received,
                            transfer_index,
                            overflowed,
                        };
                        return Err(e.into());
                    }
                };
                let bytes: &[u8] = if into_frame {
                    &frame.buffer_mut()[received..received + n]
                } else {
                    &s.scratch[..n]
                };
                match stream::classify(bytes) {
                    PacketKind::Leader => {
                        // A new block began before this one's trailer: report
                        // this one as interrupted, start the next (cameleon
                        // panics here, issue 196).
                        let next_leader = stream::decode_leader(bytes);
                        s.finish(frame, &leader, received, FrameStatus::Interrupted, None);
                        s.begin(next_leader);
                    }
                    PacketKind::Trailer => match stream::decode_trailer(bytes) {
                        Ok(trailer) => {
                            let status = frame_status(&leader, &trailer, received, overflowed);
                            s.finish(frame, &leader, received, status, Some(&trailer));
                        }
                        Err(_) => {
                            s.stats.stray_transfers += 1;
                            s.assembly = Assembly::Filling {
                                frame,
                                leader,
                                received,
                                transfer_index,
                                overflowed,
                            };
                        }
                    },
                    PacketKind::Data => {
                        if into_frame {
                            received += n;
                        } else {
                            let room = frame.buffer_mut().len() - received;
                            let keep = n.min(room);
                            frame.buffer_mut()[received..received + keep]
                                .copy_from_slice(&s.scratch[..keep]);
                            received += keep;
                            overflowed |= keep < n;
                        }
                        transfer_index = transfer_index.saturating_add(1);
                        s.assembly = Assembly::Filling {
                            frame,
                            leader,
                            received,
                            transfer_index,
                            overflowed,
                        };
                    }
                }
                Ok(())
            }
        }
    }
}

fn frame_status(
    leader: &Leader,
    trailer: &Trailer,
    received: usize,
    overflowed: bool,
) -> FrameStatus {
    if trailer.block_id != leader.block_id {
        return FrameStatus::BlockIdMismatch {
            leader: leader.block_id,
            trailer: trailer.block_id,
        };
    }
    match trailer.status {
        PayloadStatus::SUCCESS => {}
        PayloadStatus::DATA_DISCARDED => return FrameStatus::DataDiscarded,
        PayloadStatus::DATA_OVERRUN => return FrameStatus::DataOverrun,
        PayloadStatus(code) => return FrameStatus::DeviceStatus { code },
    }
    if overflowed {
        return FrameStatus::BufferOverflow {
            buffer_bytes: received as u64,
        };
    }
    // Bytes past the trailer's valid size do not count, and a valid size
    // smaller than the image means lines are missing.
    let image_len = PixelFormat(leader.pixel_format).image_len(leader.width, leader.height);
    let usable = (received as u64).min(trailer.valid_payload_size);
    let expected = trailer.valid_payload_size.max(image_len);
    if usable < expected {
        return FrameStatus::MissingData {
            expected_bytes: expected,
            received_bytes: usable,
        };
    }
    FrameStatus::Complete
}

impl StreamState {
    /// Starts a block from its leader, or drops it when no buffer is free.
    fn begin(&mut self, leader: Result<Leader, StreamDecodeError>) {
        let Ok(leader) = leader else {
            self.stats.stray_transfers += 1;
            self.assembly = Assembly::Discarding;
            return;
        };
        if let Some(last) = self.last_block_id
            && leader.block_id > last
        {
            self.stats.block_id_gaps += leader.block_id - last - 1;
        }
        self.last_block_id = Some(leader.block_id);
        match self.pool.take() {
            None => {
                self.stats.underruns += 1;
                self.assembly = Assembly::Discarding;
            }
            Some(buffer) => {
                let mut frame = Frame::new(buffer);
                frame.block_id = leader.block_id;
                frame.device_timestamp = leader.timestamp;
                frame.width = leader.width;
                frame.height = leader.height;
                frame.pixel_format = PixelFormat(leader.pixel_format);
                self.assembly = Assembly::Filling {
                    frame,
                    leader,
                    received: 0,
                    transfer_index: 0,
                    overflowed: false,
                };
            }
        }
    }

    fn finish(
        &mut self,
        mut frame: Frame,
        leader: &Leader,
        received: usize,
        status: FrameStatus,
        trailer: Option<&Trailer>,
    ) {
        let valid = trailer.map_or(received as u64, |t| t.valid_payload_size);
        frame.payload_len = (received as u64).min(valid) as usize;
        frame.status = status;
        let image_len = frame.pixel_format.image_len(leader.width, leader.height);
        frame.image_len = image_len.min(frame.payload_len as u64) as usize;
        // Chunk tags sit at the payload's end, so only a whole payload has them.
        if leader.payload_type == stream::PAYLOAD_TYPE_IMAGE_EXTENDED_CHUNK
            && trailer.is_some()
            && received as u64 >= valid
        {
            let counter = stream::chunks(frame.payload())
                .find(|c| c.id == features::SIM_CHUNK_TRIGGER_COUNTER && c.data.len() == 8)
                .map(|c| {
                    let mut a = [0u8; 8];
                    a.copy_from_slice(c.data);
                    u64::from_le_bytes(a)
                });
            frame.trigger_counter = counter;
        }
        if let Some(tc) = frame.trigger_counter {
            if let Some(last) = self.last_trigger_counter
                && tc > last
            {
                self.stats.trigger_counter_gaps += tc - last - 1;
            }
            self.last_trigger_counter = Some(tc);
        }
        self.stats.bytes += received as u64;
        if status.is_complete() {
            self.stats.completed += 1;
        } else {
            self.stats.failed += 1;
        }
        self.filled.push_back(frame);
    }
}

impl<C: UsbControlPipe> CameraControl for U3vControl<C> {
    type Error = U3vError;

    fn read_register(&mut self, address: u64, buf: &mut [u8]) -> Result<(), U3vError> {
        self.read_memory(address, buf)
    }

    fn write_register(&mut self, address: u64, data: &[u8]) -> Result<(), U3vError> {
        self.write_memory(address, data)
    }

    fn feature(&mut self, feature: Feature) -> Result<FeatureValue, U3vError> {
        let e = self.entry(feature)?;
        let raw = self.read_u32(e.address)?;
        match e.kind {
            FeatureKind::Integer { .. } => Ok(FeatureValue::Integer(i64::from(raw))),
            FeatureKind::Float { .. } => Ok(FeatureValue::Float(f64::from(f32::from_bits(raw)))),
            FeatureKind::Enumeration(entries) => entries
                .iter()
                .find(|(_, v)| *v == raw)
                .map(|(name, _)| FeatureValue::Enumeration((*name).to_owned()))
                .ok_or(U3vError::UnknownRegisterValue {
                    feature,
                    value: raw,
                }),
            FeatureKind::Command => Err(U3vError::IsCommand { feature }),
        }
    }

    fn set_feature(&mut self, feature: Feature, value: FeatureValue) -> Result<(), U3vError> {
        let e = self.entry(feature)?;
        let raw = match (e.kind, value) {
            (FeatureKind::Integer { min, max }, FeatureValue::Integer(v)) => {
                if v < min || v > max {
                    return Err(U3vError::OutOfRange {
                        feature,
                        value: v as f64,
                        min: min as f64,
                        max: max as f64,
                    });
                }
                v as u32
            }
            (FeatureKind::Float { min, max }, FeatureValue::Float(v)) => {
                if !(v >= min && v <= max) {
                    return Err(U3vError::OutOfRange {
                        feature,
                        value: v,
                        min,
                        max,
                    });
                }
                (v as f32).to_bits()
            }
            (FeatureKind::Enumeration(entries), FeatureValue::Enumeration(name)) => entries
                .iter()
                .find(|(n, _)| *n == name)
                .map(|(_, v)| *v)
                .ok_or(U3vError::UnknownEntry {
                    feature,
                    entry: name,
                })?,
            (FeatureKind::Command, _) => return Err(U3vError::IsCommand { feature }),
            (FeatureKind::Integer { .. }, _) => {
                return Err(U3vError::WrongValueType {
                    feature,
                    expected: "integer",
                });
            }
            (FeatureKind::Float { .. }, _) => {
                return Err(U3vError::WrongValueType {
                    feature,
                    expected: "float",
                });
            }
            (FeatureKind::Enumeration(_), _) => {
                return Err(U3vError::WrongValueType {
                    feature,
                    expected: "enumeration",
                });
            }
        };
        self.write_u32(e.address, raw)
    }

    fn execute(&mut self, feature: Feature) -> Result<(), U3vError> {
        let e = self.entry(feature)?;
        if e.kind != FeatureKind::Command {
            return Err(U3vError::NotCommand { feature });
        }
        self.write_u32(e.address, 1)
    }
}

impl<S: UsbStreamPipe> CameraStream for U3vStream<S> {
    type Error = U3vError;

    fn next_frame(&mut self, timeout_ms: u32) -> Result<Frame, U3vError> {
        let deadline = Instant::now() + Duration::from_millis(u64::from(timeout_ms));
        loop {
            let s = self.stream.as_mut().ok_or(U3vError::NotStreaming)?;
            if let Some(frame) = s.filled.pop_front() {
                return Ok(frame);
            }
            let left_ms = deadline
                .saturating_duration_since(Instant::now())
                .as_millis()
                .min(u128::from(u32::MAX)) as u32;
            let timed_out = left_ms == 0
                || match self.pump(left_ms) {
                    Ok(()) => false,
                    Err(U3vError::Transport(TransportError::Timeout { .. })) => true,
                    Err(e) => return Err(e),
                };
            if timed_out {
                if let Some(s) = self.stream.as_mut() {
                    s.stats.timeouts += 1;
                }
                return Err(U3vError::FrameTimeout { timeout_ms });
            }
        }
    }

    fn requeue(&mut self, frame: Frame) {
        if let Some(s) = self.stream.as_mut() {
            s.pool.give_back(frame.into_buffer());
        }
    }

    fn stats(&self) -> StreamStats {
        self.stream
            .as_ref()
            .map_or_else(StreamStats::default, |s| s.stats)
    }
}
