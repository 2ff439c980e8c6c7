//! A simulated USB3 Vision camera, in process, behind the drivers'
//! [`UsbTransport`]: the production `U3vControl` and `U3vStream` talk to it
//! byte for byte.
//!
//! Like a real device it has two pipes that work concurrently:
//! [`SimU3vControlPipe`] (GenCP) and [`SimU3vStreamPipe`] (leader, payload,
//! trailer) share the device state behind one mutex, which is never held
//! while the stream pipe waits for a trigger edge or a state change; so a
//! reader blocked on the stream does not delay a register write.
//!
//! It answers GenCP READMEM/WRITEMEM on its ABRM, SBRM, SIRM and the feature
//! registers of [`features::SIM_FEATURE_TABLE`], and in external-trigger mode
//! (TriggerMode=On, TriggerSource=Line0) exposes one frame per
//! [`TriggerEdge`], sending leader, payload transfers (split as the host
//! wrote into the SIRM) and trailer on the stream pipe.
//!
//! The payload is image-extended-chunk (type 0x4001): the image, tagged as
//! a chunk, then a trigger-counter chunk holding the edge index as the
//! camera's input saw it. The image comes from [`SimU3vConfig::image_source`]:
//! the [`test_image`] of the index by default, or, with
//! [`ImageSource::Rendered`], the dome's render of what the LED controllers
//! latched at that edge, exposed with the ExposureTime and Gain registers as
//! they are when the frame is formed. Rendering (and waiting for the latch)
//! happens on the stream pipe's thread with the device unlocked, so control
//! commands go on meanwhile.
//!
//! Faults ([`U3vFaults`]) are keyed by trigger index (or command index).

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use lightstage_drivers::camera::PixelFormat;
use lightstage_drivers::u3v::features::{
    self, SIM_CHUNK_IMAGE, SIM_CHUNK_TRIGGER_COUNTER, SIM_FEATURE_BASE,
};
use lightstage_drivers::u3v::gencp::{self, Ack, AckKind, CommandKind, Status};
use lightstage_drivers::u3v::registers::{abrm, sbrm, sirm};
use lightstage_drivers::u3v::stream::{self, Leader, PayloadStatus, Trailer};
use lightstage_drivers::u3v::{
    Channel, TransportError, UsbControlPipe, UsbStreamPipe, UsbTransport,
};

use crate::render::{CameraFrame, ImageSource};
use crate::trigger::TriggerEdge;

/// Where the simulated camera puts its register maps.
pub const SBRM_ADDRESS: u64 = 0x2000;
pub const SIRM_ADDRESS: u64 = 0x3000;
const FEATURE_LEN: usize = 0x28;
/// Exposure starts this long after the trigger edge (device clock, ns).
pub const TRIGGER_LATENCY_NS: u64 = 1_000;
/// The chunk bytes after the image: image tag, counter data and tag.
pub const CHUNK_OVERHEAD: usize = 8 + 8 + 8;
/// What a PENDING ack asks the host to wait.
pub const PENDING_TIMEOUT_MS: u16 = 50;

/// Faults to inject.
#[derive(Debug, Clone, Default)]
pub struct U3vFaults {
    /// Trigger indices the camera does not act on (no exposure, no block id).
    pub ignore_triggers: BTreeSet<u64>,
    /// Trigger indices exposed (a block id is used) but never sent.
    pub drop_frames: BTreeSet<u64>,
    /// Trigger indices whose frame is preceded by a stray leader of its own
    /// block id (two leaders in a row, as in cameleon issue 196).
    pub double_leader: BTreeSet<u64>,
    /// Trigger index -> trailer status code (e.g. 0xA100 discarded, 0xA101 overrun).
    pub trailer_status: BTreeMap<u64, u16>,
    /// Trigger indices whose payload is cut to half its bytes.
    pub short_payload: BTreeSet<u64>,
    /// Command indices (0-based, in arrival order) answered with a PENDING ack first.
    pub pending_commands: BTreeSet<u64>,
    /// Command indices whose ack is lost (the host must resend).
    pub lose_acks: BTreeSet<u64>,
    /// Command indices whose ack is sent twice (the copy arrives while the
    /// host waits for its next command: a stale ack).
    pub duplicate_acks: BTreeSet<u64>,
    /// Fraction of triggers exposed but never sent, drawn per trigger index
    /// by [`crate::faults::fault_hits`] from `rate_seed`.
    pub drop_rate: f64,
    /// Fraction of triggers not acted on, drawn the same way.
    pub ignore_trigger_rate: f64,
    pub rate_seed: u64,
    /// While set, the camera answers no command and starts no frame (a
    /// camera that lost power or its link).
    pub silent: Option<Arc<AtomicBool>>,
    /// Frames a second its link carries at most: edges queue in the camera
    /// and their frames go out one link period apart (`camera-slow-link`).
    pub link_fps: Option<f64>,
    /// How long its first TriggerMode write after opening takes to be
    /// acknowledged, with PENDING acks meanwhile (`camera-arm-delay`).
    pub arm_delay: Option<Duration>,
}

impl U3vFaults {
    fn is_silent(&self) -> bool {
        self.silent
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
    }
    fn ignores(&self, index: u64) -> bool {
        self.ignore_triggers.contains(&index)
            || crate::faults::fault_hits(self.rate_seed ^ 1, index, self.ignore_trigger_rate)
    }
    fn drops(&self, index: u64) -> bool {
        self.drop_frames.contains(&index)
            || crate::faults::fault_hits(self.rate_seed, index, self.drop_rate)
    }
}

/// Settings of one simulated camera.
#[derive(Debug, Clone)]
pub struct SimU3vConfig {
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
    pub serial: String,
    pub max_cmd_len: u32,
    pub max_ack_len: u32,
    /// log2 of the payload alignment reported in SI info.
    pub alignment_log2: u8,
    pub faults: U3vFaults,
    /// Where frames come from. In rendered mode the rendered size is the
    /// sensor: Width and Height may crop it, not exceed it.
    pub image_source: ImageSource,
    /// Counts every register read the camera answers (READMEM), for tests
    /// that must show a path reads no camera register.
    pub register_reads: Option<Arc<AtomicU64>>,
}

impl Default for SimU3vConfig {
    fn default() -> Self {
        SimU3vConfig {
            width: 16,
            height: 8,
            pixel_format: PixelFormat::BAYER_RG8,
            serial: "SIM0001".into(),
            max_cmd_len: 1024,
            max_ack_len: 1024,
            alignment_log2: 0,
            faults: U3vFaults::default(),
            image_source: ImageSource::TestImage,
            register_reads: None,
        }
    }
}

/// The deterministic test image of trigger `index`: its first 8 bytes are
/// the index (u64 LE), the rest a ramp offset by the index.
pub fn test_image(index: u64, width: u32, height: u32, pixel_format: PixelFormat) -> Vec<u8> {
    let len = pixel_format.image_len(width, height) as usize;
    let mut image: Vec<u8> = (0..len)
        .map(|i| {
            (i as u64)
                .wrapping_mul(7)
                .wrapping_add(index.wrapping_mul(31)) as u8
        })
        .collect();
    let n = len.min(8);
    image[..n].copy_from_slice(&index.to_le_bytes()[..n]);
    image
}

/// The trigger index a test image encodes, if it is long enough.
pub fn decode_test_image_index(image: &[u8]) -> Option<u64> {
    let b: [u8; 8] = image.get(..8)?.try_into().ok()?;
    Some(u64::from_le_bytes(b))
}

/// The simulated camera, before [`UsbTransport::into_pipes`] splits it.
#[derive(Debug)]
pub struct SimU3vCamera {
    shared: Arc<Shared>,
    trigger: Option<Receiver<TriggerEdge>>,
}

/// The device state both pipes reach, and a wake-up for a waiting stream
/// read whenever a command changed it.
#[derive(Debug)]
struct Shared {
    device: Mutex<Device>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Device> {
        // A panic elsewhere leaves the registers consistent enough to go on.
        self.device.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[derive(Debug)]
struct Device {
    config: SimU3vConfig,
    abrm: Vec<u8>,
    sbrm: Vec<u8>,
    sirm: Vec<u8>,
    features: Vec<u8>,
    acks: VecDeque<Vec<u8>>,
    /// Duplicated acks, queued ahead of the next command's answer.
    stale: VecDeque<Vec<u8>>,
    stream: VecDeque<Vec<u8>>,
    commands_seen: u64,
    /// The arm's ack held back by `arm_delay`, due at the instant.
    held_ack: Option<(Instant, Vec<u8>, u16)>,
    arm_delay_served: bool,
    acquiring: bool,
    next_block_id: u64,
    free_run_index: u64,
    software_triggers: u64,
}

fn put_u32(b: &mut [u8], at: u64, v: u32) {
    b[at as usize..at as usize + 4].copy_from_slice(&v.to_le_bytes());
}
fn put_u64(b: &mut [u8], at: u64, v: u64) {
    b[at as usize..at as usize + 8].copy_from_slice(&v.to_le_bytes());
}
fn put_str(b: &mut [u8], at: u64, s: &str) {
    let n = s.len().min(abrm::STRING_LEN - 1);
    b[at as usize..at as usize + n].copy_from_slice(&s.as_bytes()[..n]);
}
fn get_u32(b: &[u8], at: u64) -> u32 {
    let at = at as usize;
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

impl SimU3vCamera {
    /// A camera wired to `trigger` (from [`crate::trigger::TriggerLine::subscribe`]).
    pub fn new(config: SimU3vConfig, trigger: Option<Receiver<TriggerEdge>>) -> Self {
        SimU3vCamera {
            shared: Arc::new(Shared {
                device: Mutex::new(Device::new(config)),
                changed: Condvar::new(),
            }),
            trigger,
        }
    }
}

impl Device {
    fn new(config: SimU3vConfig) -> Self {
        let mut abrm_map = vec![0u8; 0x1000];
        put_u32(&mut abrm_map, abrm::GENCP_VERSION, 0x0001_0000);
        put_str(&mut abrm_map, abrm::MANUFACTURER_NAME, "lightstage");
        put_str(&mut abrm_map, abrm::MODEL_NAME, "SimU3V");
        put_str(&mut abrm_map, abrm::FAMILY_NAME, "sim");
        put_str(&mut abrm_map, abrm::DEVICE_VERSION, "1.0");
        put_str(&mut abrm_map, abrm::SERIAL_NUMBER, &config.serial);
        put_u32(&mut abrm_map, abrm::MAX_DEVICE_RESPONSE_TIME, 100);
        put_u64(&mut abrm_map, abrm::SBRM_ADDRESS, SBRM_ADDRESS);
        put_u64(&mut abrm_map, abrm::TIMESTAMP_INCREMENT, 1);
        let mut sbrm_map = vec![0u8; sbrm::LEN];
        put_u32(&mut sbrm_map, sbrm::U3V_VERSION, 0x0001_0000);
        put_u32(
            &mut sbrm_map,
            sbrm::MAX_CMD_TRANSFER_LEN,
            config.max_cmd_len,
        );
        put_u32(
            &mut sbrm_map,
            sbrm::MAX_ACK_TRANSFER_LEN,
            config.max_ack_len,
        );
        put_u32(&mut sbrm_map, sbrm::NUM_STREAM_CHANNELS, 1);
        put_u64(&mut sbrm_map, sbrm::SIRM_ADDRESS, SIRM_ADDRESS);
        put_u32(&mut sbrm_map, sbrm::SIRM_LENGTH, sirm::LEN as u32);
        put_u32(&mut sbrm_map, sbrm::CURRENT_SPEED, 0b1000); // SuperSpeed
        let mut feature_map = vec![0u8; FEATURE_LEN];
        put_u32(&mut feature_map, 0x00, config.width);
        put_u32(&mut feature_map, 0x04, config.height);
        put_u32(&mut feature_map, 0x08, config.pixel_format.0);
        let (exposure_us, gain_db) = match &config.image_source {
            ImageSource::Rendered(r) => {
                let s = &r.service.config().sensor;
                (s.exposure_us as f32, s.gain_db as f32)
            }
            ImageSource::TestImage => (5000.0, 0.0),
        };
        put_u32(&mut feature_map, 0x0C, exposure_us.to_bits());
        put_u32(&mut feature_map, 0x10, gain_db.to_bits());
        let mut cam = Device {
            config,
            abrm: abrm_map,
            sbrm: sbrm_map,
            sirm: vec![0u8; sirm::LEN],
            features: feature_map,
            acks: VecDeque::new(),
            stale: VecDeque::new(),
            stream: VecDeque::new(),
            commands_seen: 0,
            held_ack: None,
            arm_delay_served: false,
            acquiring: false,
            next_block_id: 1,
            free_run_index: 0,
            software_triggers: 0,
        };
        cam.refresh_sirm();
        cam
    }

    fn feature_u32(&self, offset: u64) -> u32 {
        get_u32(&self.features, offset)
    }
    fn width(&self) -> u32 {
        self.feature_u32(0x00)
    }
    fn height(&self) -> u32 {
        self.feature_u32(0x04)
    }
    fn pixel_format(&self) -> PixelFormat {
        PixelFormat(self.feature_u32(0x08))
    }
    fn external_trigger(&self) -> bool {
        self.feature_u32(0x14) == 1 && self.feature_u32(0x18) == 1
    }
    fn software_trigger(&self) -> bool {
        self.feature_u32(0x14) == 1 && self.feature_u32(0x18) == 0
    }

    fn payload_len(&self) -> usize {
        self.pixel_format().image_len(self.width(), self.height()) as usize + CHUNK_OVERHEAD
    }

    /// The read-only SIRM fields follow the current image geometry.
    fn refresh_sirm(&mut self) {
        let info = u32::from(self.config.alignment_log2) << sirm::INFO_ALIGNMENT_SHIFT;
        let payload = self.payload_len() as u64;
        put_u32(&mut self.sirm, sirm::SI_INFO, info);
        put_u64(&mut self.sirm, sirm::REQUIRED_PAYLOAD_SIZE, payload);
        put_u32(
            &mut self.sirm,
            sirm::REQUIRED_LEADER_SIZE,
            stream::IMAGE_LEADER_LEN as u32,
        );
        put_u32(
            &mut self.sirm,
            sirm::REQUIRED_TRAILER_SIZE,
            stream::CHUNK_TRAILER_LEN as u32,
        );
    }

    fn region(&mut self, address: u64, len: usize) -> Option<(&mut Vec<u8>, u64, u64)> {
        let end = address.checked_add(len as u64)?;
        let regions: [(u64, usize); 4] = [
            (0, self.abrm.len()),
            (SBRM_ADDRESS, self.sbrm.len()),
            (SIRM_ADDRESS, self.sirm.len()),
            (SIM_FEATURE_BASE, self.features.len()),
        ];
        let (i, base) = regions
            .iter()
            .enumerate()
            .find(|(_, (base, size))| address >= *base && end <= base + *size as u64)
            .map(|(i, (base, _))| (i, *base))?;
        let map = match i {
            0 => &mut self.abrm,
            1 => &mut self.sbrm,
            2 => &mut self.sirm,
            _ => &mut self.features,
        };
        Some((map, base, address - base))
    }

    fn read_mem(&mut self, address: u64, len: u16) -> Result<Vec<u8>, Status> {
        if let Some(reads) = &self.config.register_reads {
            reads.fetch_add(1, Ordering::Relaxed);
        }
        if usize::from(len) + gencp::PREFIX_LEN > self.config.max_ack_len as usize {
            return Err(Status::INVALID_PARAMETER);
        }
        let (map, _, offset) = self
            .region(address, usize::from(len))
            .ok_or(Status::INVALID_ADDRESS)?;
        let o = offset as usize;
        Ok(map[o..o + usize::from(len)].to_vec())
    }

    fn write_mem(&mut self, address: u64, data: &[u8]) -> Result<(), Status> {
        let acquiring = self.acquiring;
        let (_, base, offset) = self
            .region(address, data.len())
            .ok_or(Status::INVALID_ADDRESS)?;
        match base {
            0 | SBRM_ADDRESS => return Err(Status::WRITE_PROTECT),
            SIRM_ADDRESS if offset < sirm::MAX_LEADER_SIZE && offset != sirm::SI_CONTROL => {
                return Err(Status::WRITE_PROTECT);
            }
            // Geometry is fixed while acquiring, as on real cameras.
            SIM_FEATURE_BASE if acquiring && offset < 0x0C => return Err(Status::ACCESS_DENIED),
            _ => {}
        }
        if base == SIM_FEATURE_BASE
            && let Some((w, h)) = self.config.image_source.sensor_size()
        {
            // A rendered camera's sensor is the rendered size.
            let limit = [(0x00, w), (0x04, h)];
            for (field, max) in limit {
                let at = field as usize;
                if offset as usize <= at && at + 4 <= offset as usize + data.len() {
                    let o = at - offset as usize;
                    let v = u32::from_le_bytes([data[o], data[o + 1], data[o + 2], data[o + 3]]);
                    if v == 0 || v > max {
                        return Err(Status::INVALID_PARAMETER);
                    }
                }
            }
        }
        let Some((map, _, offset)) = self.region(address, data.len()) else {
            return Err(Status::INVALID_ADDRESS);
        };
        let o = offset as usize;
        map[o..o + data.len()].copy_from_slice(data);
        if base == SIM_FEATURE_BASE {
            self.apply_feature_write(offset);
        }
        Ok(())
    }

    /// Whether a write at `address` sets TriggerMode: the first step of an arm.
    fn is_trigger_mode(&self, address: u64) -> bool {
        use lightstage_drivers::camera::Feature;
        features::lookup(features::SIM_FEATURE_TABLE, Feature::TriggerMode)
            .is_some_and(|e| e.address == address)
    }

    /// The held arm ack once due; before that a PENDING ack for it, sent
    /// after waiting within `timeout_ms` as a busy camera would.
    fn next_held_ack(
        shared: &Shared,
        mut device: MutexGuard<'_, Device>,
        timeout_ms: u32,
    ) -> Option<Vec<u8>> {
        let (due, _, request_id) = device.held_ack.as_ref()?;
        let (due, request_id) = (*due, *request_id);
        let pending_every = Duration::from_millis(u64::from(PENDING_TIMEOUT_MS) / 2);
        let wait = due
            .saturating_duration_since(Instant::now())
            .min(pending_every)
            .min(Duration::from_millis(u64::from(timeout_ms)));
        if !wait.is_zero() {
            device = shared
                .changed
                .wait_timeout(device, wait)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        if Instant::now() >= due {
            return device.held_ack.take().map(|(_, ack, _)| ack);
        }
        let pending = Ack {
            status: Status::SUCCESS,
            request_id,
            kind: AckKind::Pending {
                timeout_ms: PENDING_TIMEOUT_MS,
            },
        };
        let mut p = Vec::new();
        gencp::encode_ack(&mut p, &pending).ok().map(|_| p)
    }

    fn apply_feature_write(&mut self, offset: u64) {
        let value = self.feature_u32(offset);
        let command = |f| {
            features::lookup(features::SIM_FEATURE_TABLE, f).map(|e| e.address - SIM_FEATURE_BASE)
        };
        use lightstage_drivers::camera::Feature;
        if value == 1 && Some(offset) == command(Feature::AcquisitionStart) {
            self.acquiring = true;
        } else if value == 1 && Some(offset) == command(Feature::AcquisitionStop) {
            self.acquiring = false;
            self.stream.clear();
        } else if value == 1 && Some(offset) == command(Feature::TriggerSoftware) {
            self.software_triggers += 1;
        }
        // Command registers read back as 0 once done.
        if offset >= 0x1C {
            put_u32(&mut self.features, offset, 0);
        }
        self.refresh_sirm();
    }

    fn handle_command(&mut self, packet: &[u8]) {
        if self.config.faults.is_silent() {
            return;
        }
        let index = self.commands_seen;
        self.commands_seen += 1;
        self.acks.extend(self.stale.drain(..));
        // A command that does not decode has no request id to answer.
        let Ok(cmd) = gencp::decode_command(packet) else {
            return;
        };
        let read;
        let arming = matches!(cmd.kind, CommandKind::WriteMem { address, .. } if self.is_trigger_mode(address));
        let (status, kind) = match cmd.kind {
            CommandKind::ReadMem { address, length } => match self.read_mem(address, length) {
                Ok(data) => {
                    read = data;
                    (Status::SUCCESS, AckKind::ReadMem { data: &read })
                }
                Err(s) => (s, AckKind::ReadMem { data: &[] }),
            },
            CommandKind::WriteMem { address, data } => {
                let len = data.len() as u16;
                match self.write_mem(address, data) {
                    Ok(()) => (
                        Status::SUCCESS,
                        AckKind::WriteMem {
                            length_written: len,
                        },
                    ),
                    Err(s) => (s, AckKind::WriteMem { length_written: 0 }),
                }
            }
        };
        if self.config.faults.lose_acks.contains(&index) {
            return;
        }
        if self.config.faults.pending_commands.contains(&index) {
            let mut p = Vec::new();
            let pending = Ack {
                status: Status::SUCCESS,
                request_id: cmd.request_id,
                kind: AckKind::Pending {
                    timeout_ms: PENDING_TIMEOUT_MS,
                },
            };
            if gencp::encode_ack(&mut p, &pending).is_ok() {
                self.acks.push_back(p);
            }
        }
        let mut out = Vec::new();
        let ack = Ack {
            status,
            request_id: cmd.request_id,
            kind,
        };
        if arming
            && !self.arm_delay_served
            && let Some(delay) = self.config.faults.arm_delay
        {
            self.arm_delay_served = true;
            if gencp::encode_ack(&mut out, &ack).is_ok() {
                self.held_ack = Some((Instant::now() + delay, out, cmd.request_id));
            }
            return;
        }
        if gencp::encode_ack(&mut out, &ack).is_ok() {
            if self.config.faults.duplicate_acks.contains(&index) {
                self.acks.push_back(out.clone());
                self.stale.push_back(out);
            } else {
                self.acks.push_back(out);
            }
        }
    }

    fn si_enabled(&self) -> bool {
        get_u32(&self.sirm, sirm::SI_CONTROL) & sirm::CONTROL_STREAM_ENABLE != 0
    }

    /// Starts the frame of trigger `index`: its block id, leader and the
    /// registers it is exposed with. `None`: the fault plan ignores or
    /// drops it.
    fn begin_frame(&mut self, index: u64, device_time_ns: u64) -> Option<PendingFrame> {
        let faults = &self.config.faults;
        if faults.is_silent() || faults.ignores(index) {
            return None;
        }
        let (w, h, pf) = (self.width(), self.height(), self.pixel_format());
        let mut leader = Leader {
            size: stream::IMAGE_LEADER_LEN as u16,
            block_id: self.next_block_id,
            payload_type: stream::PAYLOAD_TYPE_IMAGE_EXTENDED_CHUNK,
            timestamp: device_time_ns + TRIGGER_LATENCY_NS,
            pixel_format: pf.0,
            width: w,
            height: h,
            x_offset: 0,
            y_offset: 0,
            x_padding: 0,
        };
        self.next_block_id += 1;
        if faults.drops(index) {
            return None;
        }
        if faults.double_leader.contains(&index) {
            self.stream
                .push_back(stream::encode_leader(&leader).to_vec());
            leader.block_id = self.next_block_id;
            self.next_block_id += 1;
        }
        let request = CameraFrame {
            trigger: index,
            device_time_ns,
            width: w,
            height: h,
            pixel_format: pf,
            exposure_us: f64::from(f32::from_bits(self.feature_u32(0x0C))),
            gain_db: f64::from(f32::from_bits(self.feature_u32(0x10))),
        };
        Some(PendingFrame { leader, request })
    }

    /// Queues the transfers of a begun frame with its image.
    fn finish_frame(&mut self, frame: PendingFrame, image: Vec<u8>) {
        let PendingFrame { leader, request } = frame;
        let index = request.trigger;
        let mut payload = Vec::with_capacity(image.len() + CHUNK_OVERHEAD);
        payload.extend_from_slice(&image);
        payload.extend_from_slice(&SIM_CHUNK_IMAGE.to_le_bytes());
        payload.extend_from_slice(&(image.len() as u32).to_le_bytes());
        payload.extend_from_slice(&index.to_le_bytes());
        payload.extend_from_slice(&SIM_CHUNK_TRIGGER_COUNTER.to_le_bytes());
        payload.extend_from_slice(&8u32.to_le_bytes());
        let valid = payload.len() as u64;
        let faults = &self.config.faults;
        if faults.short_payload.contains(&index) {
            payload.truncate(payload.len() / 2);
        }
        let status = PayloadStatus(faults.trailer_status.get(&index).copied().unwrap_or(0));
        self.stream
            .push_back(stream::encode_leader(&leader).to_vec());
        // Split as the host configured the SIRM (one transfer if it did not).
        let size = (get_u32(&self.sirm, sirm::PAYLOAD_TRANSFER_SIZE) as usize).max(1);
        let count = get_u32(&self.sirm, sirm::PAYLOAD_TRANSFER_COUNT) as usize;
        let mut at = 0;
        for _ in 0..count {
            if at >= payload.len() {
                break;
            }
            let end = (at + size).min(payload.len());
            self.stream.push_back(payload[at..end].to_vec());
            at = end;
        }
        if at < payload.len() {
            self.stream.push_back(payload[at..].to_vec());
        }
        let mut trailer = Vec::with_capacity(stream::CHUNK_TRAILER_LEN);
        stream::encode_trailer(
            &Trailer {
                size: stream::CHUNK_TRAILER_LEN as u16,
                block_id: leader.block_id,
                status,
                valid_payload_size: valid,
                size_y: Some(request.height),
                chunk_layout_id: Some(1),
            },
            &mut trailer,
        );
        self.stream.push_back(trailer);
    }

    /// What the stream pipe should do next to get a transfer.
    fn next_step(&mut self) -> StreamStep {
        if let Some(t) = self.stream.pop_front() {
            return StreamStep::Transfer(t);
        }
        if !self.acquiring || !self.si_enabled() {
            return StreamStep::WaitForChange;
        }
        if self.software_trigger() {
            if self.software_triggers == 0 {
                return StreamStep::WaitForChange;
            }
            self.software_triggers -= 1;
            let i = self.free_run_index;
            self.free_run_index += 1;
            return self
                .begin_frame(i, 0)
                .map_or(StreamStep::Again, StreamStep::Form);
        }
        if !self.external_trigger() {
            let i = self.free_run_index;
            self.free_run_index += 1;
            return self
                .begin_frame(i, 0)
                .map_or(StreamStep::Again, StreamStep::Form);
        }
        StreamStep::WaitForEdge
    }
}

/// A frame whose block id and registers are fixed, its image still to form.
#[derive(Debug)]
struct PendingFrame {
    leader: Leader,
    request: CameraFrame,
}

/// Forms a begun frame's image and queues it. A rendered image is formed
/// with the device unlocked (it may wait for the LED latch); a frame whose
/// acquisition stopped meanwhile is dropped, as a stop flushes the stream.
fn form_frame<'a>(
    shared: &'a Shared,
    mut device: MutexGuard<'a, Device>,
    frame: PendingFrame,
) -> MutexGuard<'a, Device> {
    if device.config.image_source.is_rendered() {
        let source = device.config.image_source.clone();
        drop(device);
        let image = source.image(&frame.request);
        device = shared.lock();
        if device.acquiring {
            device.finish_frame(frame, image);
        }
    } else {
        let image = device.config.image_source.image(&frame.request);
        device.finish_frame(frame, image);
    }
    device
}

enum StreamStep {
    Transfer(Vec<u8>),
    /// A frame to form and queue.
    Form(PendingFrame),
    /// Frames were queued (or a trigger was ignored or dropped): look again.
    Again,
    /// Not acquiring, or software trigger with none pending.
    WaitForChange,
    /// External trigger: wait on the line.
    WaitForEdge,
}

impl UsbTransport for SimU3vCamera {
    type Control = SimU3vControlPipe;
    type Stream = SimU3vStreamPipe;

    fn into_pipes(self) -> (SimU3vControlPipe, SimU3vStreamPipe) {
        let control = SimU3vControlPipe {
            shared: Arc::clone(&self.shared),
        };
        let link_period = self
            .shared
            .lock()
            .config
            .faults
            .link_fps
            .map(|fps| Duration::from_secs_f64(1.0 / fps));
        let stream = SimU3vStreamPipe {
            shared: self.shared,
            trigger: self.trigger,
            link: link_period.map(|period| SlowLink {
                period,
                next_at: Instant::now(),
                held: None,
            }),
        };
        (control, stream)
    }
}

/// The simulated camera's control pipe (GenCP commands and acks).
#[derive(Debug)]
pub struct SimU3vControlPipe {
    shared: Arc<Shared>,
}

/// The simulated camera's stream pipe. It owns the trigger input: frames
/// are exposed as the host reads, so an edge waits in the line's channel
/// until the stream is read.
#[derive(Debug)]
pub struct SimU3vStreamPipe {
    shared: Arc<Shared>,
    trigger: Option<Receiver<TriggerEdge>>,
    link: Option<SlowLink>,
}

/// A link slower than the frame rate: the next frame goes out no earlier
/// than `next_at`; an edge taken off the line meanwhile is held.
#[derive(Debug)]
struct SlowLink {
    period: Duration,
    next_at: Instant,
    held: Option<TriggerEdge>,
}

impl SimU3vStreamPipe {
    /// The next edge: a held one first, else off the line within `left`.
    fn next_edge(&mut self, rx_left: Duration) -> Option<TriggerEdge> {
        if let Some(edge) = self.link.as_mut().and_then(|l| l.held.take()) {
            return Some(edge);
        }
        self.trigger.as_ref()?.recv_timeout(rx_left).ok()
    }

    /// Waits, within `left`, until the slow link may carry `edge`'s frame;
    /// `false` (the edge held for the next read) when it may not yet.
    fn link_ready(&mut self, edge: &TriggerEdge, left: Duration) -> bool {
        let Some(link) = &mut self.link else {
            return true;
        };
        let wait = link.next_at.saturating_duration_since(Instant::now());
        if wait > left {
            std::thread::sleep(left);
            link.held = Some(*edge);
            return false;
        }
        std::thread::sleep(wait);
        link.next_at = link.next_at.max(Instant::now()) + link.period;
        true
    }
}

impl UsbControlPipe for SimU3vControlPipe {
    fn control_in(
        &mut self,
        _request_type: u8,
        _request: u8,
        _value: u16,
        _index: u16,
        _buf: &mut [u8],
        _timeout_ms: u32,
    ) -> Result<usize, TransportError> {
        // No vendor requests are modelled.
        Err(TransportError::Stall {
            channel: Channel::Control,
        })
    }

    fn control_out(
        &mut self,
        _request_type: u8,
        _request: u8,
        _value: u16,
        _index: u16,
        _data: &[u8],
        _timeout_ms: u32,
    ) -> Result<usize, TransportError> {
        Err(TransportError::Stall {
            channel: Channel::Control,
        })
    }

    fn send_command(&mut self, data: &[u8], _timeout_ms: u32) -> Result<usize, TransportError> {
        self.shared.lock().handle_command(data);
        self.shared.changed.notify_all();
        Ok(data.len())
    }

    fn receive_ack(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<usize, TransportError> {
        // Acks are queued as the command is handled: none now is none ever.
        let mut device = self.shared.lock();
        if device.acks.is_empty() && device.held_ack.is_some() {
            if let Some(ack) = Device::next_held_ack(&self.shared, device, timeout_ms) {
                let n = ack.len().min(buf.len());
                buf[..n].copy_from_slice(&ack[..n]);
                return Ok(n);
            }
            device = self.shared.lock();
        }
        match device.acks.pop_front() {
            Some(ack) => Ok(read_into(&mut device.acks, ack, buf)),
            None => Err(TransportError::Timeout {
                channel: Channel::Control,
                timeout_ms,
            }),
        }
    }
}

/// Copies `transfer` into `buf`; a read shorter than the transfer takes its
/// head and the rest stays at the front of `queue`, as bytes on a bulk pipe
/// would.
fn read_into(queue: &mut VecDeque<Vec<u8>>, mut transfer: Vec<u8>, buf: &mut [u8]) -> usize {
    let n = transfer.len().min(buf.len());
    buf[..n].copy_from_slice(&transfer[..n]);
    if n < transfer.len() {
        transfer.drain(..n);
        queue.push_front(transfer);
    }
    n
}

impl UsbStreamPipe for SimU3vStreamPipe {
    fn read_transfer(&mut self, buf: &mut [u8], timeout_ms: u32) -> Result<usize, TransportError> {
        let timeout = TransportError::Timeout {
            channel: Channel::Stream,
            timeout_ms,
        };
        let deadline = Instant::now() + Duration::from_millis(u64::from(timeout_ms));
        let mut device = self.shared.lock();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match device.next_step() {
                StreamStep::Transfer(t) => return Ok(read_into(&mut device.stream, t, buf)),
                StreamStep::Again => continue,
                StreamStep::Form(frame) => device = form_frame(&self.shared, device, frame),
                StreamStep::WaitForChange => {
                    if left.is_zero() {
                        return Err(timeout);
                    }
                    device = self
                        .shared
                        .changed
                        .wait_timeout(device, left)
                        .unwrap_or_else(|e| e.into_inner())
                        .0;
                }
                StreamStep::WaitForEdge => {
                    if self.trigger.is_none() {
                        return Err(timeout);
                    }
                    // Unlocked while waiting, so control commands go on.
                    drop(device);
                    let Some(edge) = self.next_edge(left) else {
                        return Err(timeout);
                    };
                    let left = deadline.saturating_duration_since(Instant::now());
                    if !self.link_ready(&edge, left) {
                        return Err(timeout);
                    }
                    device = self.shared.lock();
                    // Stopped (or switched mode) meanwhile: the edge finds a
                    // camera that is not waiting for it.
                    if device.acquiring
                        && device.si_enabled()
                        && device.external_trigger()
                        && let Some(frame) = device.begin_frame(edge.index, edge.device_time_ns)
                    {
                        device = form_frame(&self.shared, device, frame);
                    }
                }
            }
        }
    }

    fn clear_halt(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
}
