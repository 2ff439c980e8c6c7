//! A simulated camera exposed as a GigE Vision device on its own loopback
//! address (127.0.1.N), GVCP on UDP 3956, GVSP from its own port: any
//! conforming client (our driver, Aravis) can read its features and stream.
//!
//! It serves the GenICam XML `gige_camera.xml` (optionally zipped) through
//! the first URL register, honours the control channel privilege with its
//! heartbeat timeout, answers READREG/WRITEREG/READMEM/WRITEMEM/DISCOVERY
//! and PACKETRESEND. With TriggerMode=On and TriggerSource=Line0 it exposes
//! one frame per [`TriggerEdge`]; with TriggerMode=Off it runs free at
//! AcquisitionFrameRate. Images come from [`SimGigeConfig::image_source`]:
//! [`crate::u3v_camera::test_image`] of the trigger index (free running:
//! the frame count) by default, or the dome's render of what the LED
//! controllers latched at that edge ([`ImageSource::Rendered`]), exposed
//! with the ExposureTime and Gain registers as they are when the frame is
//! formed. Frames are formed on the stream thread with the registers
//! unlocked, so the control channel answers meanwhile.

use std::collections::{BTreeSet, VecDeque};
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use lightstage_drivers::camera::PixelFormat;
use lightstage_drivers::gige::gvcp::{
    self, AckPacket, AckPayload, Command, GVCP_PORT, MAX_MEMORY_CHUNK, status,
};
use lightstage_drivers::gige::gvsp::{self, GvspHeader, ImageLeader, Trailer};
use lightstage_drivers::gige::registers as reg;

use crate::render::{CameraFrame, ImageSource};
use crate::trigger::TriggerEdge;

/// The GenICam XML this camera serves.
pub const XML: &str = include_str!("gige_camera.xml");
/// Feature registers (see the XML).
pub mod features {
    pub const SENSOR_WIDTH: u32 = 0x1_0000;
    pub const SENSOR_HEIGHT: u32 = 0x1_0004;
    pub const WIDTH: u32 = 0x1_0008;
    pub const HEIGHT: u32 = 0x1_000C;
    pub const PIXEL_FORMAT: u32 = 0x1_0010;
    pub const ACQUISITION_COMMAND: u32 = 0x1_0014;
    pub const FRAME_RATE_MILLIHZ: u32 = 0x1_0018;
    /// Bit 0: TriggerMode; bits 8..16: TriggerSource (0 Line0, 1 Software).
    pub const TRIGGER_CONTROL: u32 = 0x1_001C;
    pub const TRIGGER_SOFTWARE: u32 = 0x1_0020;
    pub const EXPOSURE_TIME_F64: u32 = 0x1_0028;
    pub const GAIN_F32: u32 = 0x1_0030;
    pub const END: u32 = 0x1_0040;
}
/// Where the XML file lives in device memory.
pub const XML_ADDRESS: u32 = 0x2_0000;
/// How many sent frames are kept for PACKETRESEND.
const RESEND_HISTORY: usize = 4;
const DEFAULT_HEARTBEAT_MS: u32 = 3000;

/// Faults to inject into the stream.
#[derive(Debug, Clone, Default)]
pub struct GigeFaults {
    /// (block id, packet id) pairs not sent the first time (a resend sends them).
    pub drop_packets: BTreeSet<(u64, u32)>,
    /// Ignore PACKETRESEND (as Aravis's fake camera does).
    pub ignore_resend: bool,
    /// The dome's camera faults (`--sim-fault camera-*`), as the USB3
    /// Vision cameras take them: silence, drop and ignore rates, a slow
    /// link and an arm delay.
    pub camera: CameraFaults,
}

/// The `--sim-fault camera-*` faults of one camera, whatever its transport.
#[derive(Debug, Clone, Default)]
pub struct CameraFaults {
    /// Fraction of triggers exposed (a block id is used) but never sent.
    pub drop_rate: f64,
    /// Fraction of triggers not acted on.
    pub ignore_trigger_rate: f64,
    pub rate_seed: u64,
    /// While set, the camera answers no command and sends no frame.
    pub silent: Option<Arc<AtomicBool>>,
    /// Frames a second its link carries at most.
    pub link_fps: Option<f64>,
    /// How long its first trigger-mode write takes to be acknowledged
    /// (PENDING acks meanwhile).
    pub arm_delay: Option<Duration>,
}

impl CameraFaults {
    fn is_silent(&self) -> bool {
        self.silent
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
    }
}

/// Settings of one simulated GigE Vision camera.
#[derive(Debug, Clone)]
pub struct SimGigeConfig {
    /// Its loopback address, 127.0.1.N.
    pub address: Ipv4Addr,
    pub sensor_width: u32,
    pub sensor_height: u32,
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
    pub frame_rate_hz: f64,
    pub serial: String,
    /// Serve the XML as a zip file (deflated), as many cameras do.
    pub zip_xml: bool,
    pub faults: GigeFaults,
    /// Where frames come from (in rendered mode set the sensor size to
    /// the rendered size: Width and Height may crop it).
    pub image_source: ImageSource,
    /// Also answer DISCOVERY and FORCEIP broadcast to 255.255.255.255
    /// (only on a real interface: loopback carries no broadcast, so tests
    /// do this inside a network namespace of their own).
    pub discoverable: bool,
    /// Counts every register read it answers (READREG addresses, READMEM).
    pub register_reads: Option<Arc<AtomicU64>>,
}

impl SimGigeConfig {
    /// Camera `index` (0-based) of the dome at 127.0.1.(index + 1).
    pub fn for_camera(index: u8) -> SimGigeConfig {
        SimGigeConfig::for_camera_at(GigeBase::DEFAULT, usize::from(index))
    }

    /// Camera `index` (0-based) of a dome whose cameras start after `base`.
    pub fn for_camera_at(base: GigeBase, index: usize) -> SimGigeConfig {
        SimGigeConfig {
            address: base.address(index),
            serial: format!("SIMGIGE{index:03}"),
            ..SimGigeConfig::default()
        }
    }
}

/// Where a simulated dome's GigE cameras live: camera `i` at `base + i + 1`
/// on loopback, so two simulators on one host (two test binaries, two
/// checkouts) can each have their own range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GigeBase(Ipv4Addr);

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GigeBaseError {
    #[error("gige_base {base}: the simulated cameras bind loopback only (127.0.0.0/8)")]
    NotLoopback { base: Ipv4Addr },
    #[error(
        "gige_base {base}: {cameras} cameras from there run past 127.255.255.254, the last loopback address"
    )]
    Overflow { base: Ipv4Addr, cameras: usize },
}

impl GigeBase {
    /// Cameras at 127.0.1.1 onwards.
    pub const DEFAULT: GigeBase = GigeBase(Ipv4Addr::new(127, 0, 1, 0));

    /// `base`, checked to hold `cameras` loopback addresses after it.
    pub fn new(base: Ipv4Addr, cameras: usize) -> Result<Self, GigeBaseError> {
        if base.octets()[0] != 127 {
            return Err(GigeBaseError::NotLoopback { base });
        }
        let last = u64::from(u32::from(base)) + cameras as u64;
        if last > u64::from(u32::from(Ipv4Addr::new(127, 255, 255, 254))) {
            return Err(GigeBaseError::Overflow { base, cameras });
        }
        Ok(GigeBase(base))
    }

    pub fn base(&self) -> Ipv4Addr {
        self.0
    }

    /// Camera `index`'s address (saturating at the last loopback address;
    /// [`GigeBase::new`] checks the range a dome needs).
    pub fn address(&self, index: usize) -> Ipv4Addr {
        let last = u32::from(Ipv4Addr::new(127, 255, 255, 254));
        let offset = u32::try_from(index).unwrap_or(u32::MAX).saturating_add(1);
        Ipv4Addr::from(u32::from(self.0).saturating_add(offset).min(last))
    }
}

impl Default for GigeBase {
    fn default() -> Self {
        GigeBase::DEFAULT
    }
}

impl std::str::FromStr for GigeBase {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let base: Ipv4Addr = s
            .parse()
            .map_err(|_| format!("gige_base `{s}` is not an IPv4 address"))?;
        // The dome's size is checked when its cameras are exposed.
        GigeBase::new(base, 0).map_err(|e| e.to_string())
    }
}

impl Default for SimGigeConfig {
    fn default() -> Self {
        SimGigeConfig {
            address: Ipv4Addr::new(127, 0, 1, 1),
            sensor_width: 2668,
            sensor_height: 4096,
            width: 256,
            height: 128,
            pixel_format: PixelFormat::BAYER_RG8,
            frame_rate_hz: 90.0,
            serial: "SIMGIGE000".into(),
            zip_xml: false,
            faults: GigeFaults::default(),
            image_source: ImageSource::TestImage,
            discoverable: false,
            register_reads: None,
        }
    }
}

struct SentFrame {
    block_id: u64,
    leader: ImageLeader,
    image: Vec<u8>,
    data_len: usize,
}

struct State {
    memory: Vec<u8>,
    controller: Option<(SocketAddr, Instant)>,
    acquiring: bool,
    software_triggers: u64,
    next_block_id: u64,
    frames_sent: u64,
    recent: VecDeque<Arc<SentFrame>>,
    faults: GigeFaults,
    stopping: bool,
    /// FORCEIP asked for this address: the control channel moves there.
    rebind: Option<Ipv4Addr>,
    arm_delay_served: bool,
}

impl State {
    fn r32(&self, a: u32) -> u32 {
        let a = a as usize;
        u32::from_be_bytes([
            self.memory[a],
            self.memory[a + 1],
            self.memory[a + 2],
            self.memory[a + 3],
        ])
    }
    fn w32(&mut self, a: u32, v: u32) {
        let a = a as usize;
        self.memory[a..a + 4].copy_from_slice(&v.to_be_bytes());
    }
    fn trigger_mode_on(&self) -> bool {
        self.r32(features::TRIGGER_CONTROL) & 1 == 1
    }
    fn trigger_source(&self) -> u32 {
        (self.r32(features::TRIGGER_CONTROL) >> 8) & 0xFF
    }
    fn destination(&self) -> Option<SocketAddrV4> {
        let ip = self.r32(reg::SC0_DESTINATION);
        let port = (self.r32(reg::SC0_PORT) & 0xFFFF) as u16;
        (ip != 0 && port != 0).then(|| SocketAddrV4::new(Ipv4Addr::from(ip), port))
    }
    fn packet_data_len(&self) -> usize {
        let scps = (self.r32(reg::SC0_PACKET_SIZE) & reg::SCPS_PACKET_SIZE_MASK) as usize;
        scps.saturating_sub(gvsp::PACKET_OVERHEAD).max(64)
    }
    fn take_block_id(&mut self) -> u64 {
        let id = self.next_block_id;
        // Standard ids are 16-bit and skip 0.
        self.next_block_id = if id >= 0xFFFF { 1 } else { id + 1 };
        id
    }
}

struct Shared {
    state: Mutex<State>,
    source: ImageSource,
    register_reads: Option<Arc<AtomicU64>>,
    wake: Condvar,
    stop: AtomicBool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A running simulated GigE Vision camera; stops when dropped.
#[derive(Debug)]
pub struct SimGigeCamera {
    address: Ipv4Addr,
    shared: Arc<SharedHandle>,
    threads: Vec<JoinHandle<()>>,
}

/// Debug-printable handle to the shared state.
struct SharedHandle(Arc<Shared>);
impl std::fmt::Debug for SharedHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SimGigeCamera state")
    }
}

fn put_str(mem: &mut [u8], at: u32, len: usize, s: &str) {
    let b = s.as_bytes();
    let n = b.len().min(len - 1);
    mem[at as usize..at as usize + n].copy_from_slice(&b[..n]);
}

/// A zip archive holding `name` deflated.
pub fn zip_file(name: &str, data: &[u8]) -> Vec<u8> {
    let deflated = miniz_oxide::deflate::compress_to_vec(data, 6);
    let crc = crc32(data);
    let mut z = Vec::new();
    let local = |z: &mut Vec<u8>| {
        z.extend_from_slice(&0x0403_4B50u32.to_le_bytes());
        z.extend_from_slice(&20u16.to_le_bytes()); // version needed
        z.extend_from_slice(&0u16.to_le_bytes()); // flags
        z.extend_from_slice(&8u16.to_le_bytes()); // deflate
        z.extend_from_slice(&[0, 0, 0x21, 0]); // time, date
        z.extend_from_slice(&crc.to_le_bytes());
        z.extend_from_slice(&(deflated.len() as u32).to_le_bytes());
        z.extend_from_slice(&(data.len() as u32).to_le_bytes());
        z.extend_from_slice(&(name.len() as u16).to_le_bytes());
        z.extend_from_slice(&0u16.to_le_bytes());
    };
    local(&mut z);
    z.extend_from_slice(name.as_bytes());
    z.extend_from_slice(&deflated);
    let cd_at = z.len();
    z.extend_from_slice(&0x0201_4B50u32.to_le_bytes());
    z.extend_from_slice(&20u16.to_le_bytes()); // version made by
    z.extend_from_slice(&20u16.to_le_bytes());
    z.extend_from_slice(&0u16.to_le_bytes());
    z.extend_from_slice(&8u16.to_le_bytes());
    z.extend_from_slice(&[0, 0, 0x21, 0]);
    z.extend_from_slice(&crc.to_le_bytes());
    z.extend_from_slice(&(deflated.len() as u32).to_le_bytes());
    z.extend_from_slice(&(data.len() as u32).to_le_bytes());
    z.extend_from_slice(&(name.len() as u16).to_le_bytes());
    z.extend_from_slice(&[0; 12]); // extra, comment, disk, attributes
    z.extend_from_slice(&0u32.to_le_bytes()); // external attributes
    z.extend_from_slice(&0u32.to_le_bytes()); // local header offset
    z.extend_from_slice(name.as_bytes());
    let cd_len = z.len() - cd_at;
    z.extend_from_slice(&0x0605_4B50u32.to_le_bytes());
    z.extend_from_slice(&[0; 4]);
    z.extend_from_slice(&1u16.to_le_bytes());
    z.extend_from_slice(&1u16.to_le_bytes());
    z.extend_from_slice(&(cd_len as u32).to_le_bytes());
    z.extend_from_slice(&(cd_at as u32).to_le_bytes());
    z.extend_from_slice(&0u16.to_le_bytes());
    z
}

fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn initial_memory(config: &SimGigeConfig) -> Vec<u8> {
    let (file_name, file) = if config.zip_xml {
        (
            "lightstage-sim.zip",
            zip_file("lightstage-sim.xml", XML.as_bytes()),
        )
    } else {
        ("lightstage-sim.xml", XML.as_bytes().to_vec())
    };
    let mut mem = vec![0u8; XML_ADDRESS as usize + file.len().div_ceil(4) * 4];
    mem[XML_ADDRESS as usize..XML_ADDRESS as usize + file.len()].copy_from_slice(&file);
    let mut s = State {
        memory: mem,
        controller: None,
        acquiring: false,
        software_triggers: 0,
        next_block_id: 1,
        frames_sent: 0,
        recent: VecDeque::new(),
        faults: GigeFaults::default(),
        stopping: false,
        rebind: None,
        arm_delay_served: false,
    };
    let last = config.address.octets()[3];
    s.w32(reg::VERSION, 0x0002_0000); // GigE Vision 2.0
    // Big-endian device, UTF-8 strings.
    s.w32(reg::DEVICE_MODE, 0x8000_0001);
    s.w32(reg::MAC_HIGH, 0x0000_026C);
    s.w32(reg::MAC_LOW, 0x7300_0000 | u32::from(last));
    s.w32(0x0010, 0x8000_0007); // IP config options: LLA, DHCP, persistent
    s.w32(0x0014, 0x0000_0004); // current: LLA
    s.w32(reg::CURRENT_IP, u32::from(config.address));
    let mask: u32 = if config.address.is_loopback() {
        0xFF00_0000
    } else {
        0xFFFF_FF00
    };
    s.w32(reg::CURRENT_SUBNET_MASK, mask);
    s.w32(reg::CURRENT_GATEWAY, 0);
    put_str(&mut s.memory, reg::MANUFACTURER_NAME, 32, "lightstage");
    put_str(&mut s.memory, reg::MODEL_NAME, 32, "SimGigE");
    put_str(
        &mut s.memory,
        reg::DEVICE_VERSION,
        32,
        env!("CARGO_PKG_VERSION"),
    );
    put_str(&mut s.memory, 0x00A8, 48, "simulated dome camera");
    put_str(&mut s.memory, reg::SERIAL_NUMBER, 16, &config.serial);
    put_str(
        &mut s.memory,
        reg::FIRST_URL,
        reg::URL_LEN,
        &format!("Local:{file_name};{XML_ADDRESS:x};{:x}", file.len()),
    );
    s.w32(0x0600, 1); // network interfaces
    s.w32(0x0900, 0); // message channels
    s.w32(0x0904, 1); // stream channels
    // Capabilities: serial, pending ack, packet resend, write memory
    // (Aravis numbering: bit 0 = LSB). No action (0x40), scheduled action
    // (0x0002_0000) or IEEE 1588 (0x0008_0000), as Aravis's fake camera:
    // the action trigger kind refuses it.
    s.w32(
        reg::GVCP_CAPABILITY,
        (1 << 1) | (1 << 2) | (1 << 5) | (1 << 30),
    );
    s.w32(reg::HEARTBEAT_TIMEOUT, DEFAULT_HEARTBEAT_MS);
    s.w32(reg::TIMESTAMP_TICK_FREQUENCY_HIGH, 0);
    s.w32(reg::TIMESTAMP_TICK_FREQUENCY_LOW, 1_000_000_000);
    s.w32(reg::SC0_PACKET_SIZE, 1500);
    s.w32(features::SENSOR_WIDTH, config.sensor_width);
    s.w32(features::SENSOR_HEIGHT, config.sensor_height);
    s.w32(features::WIDTH, config.width);
    s.w32(features::HEIGHT, config.height);
    s.w32(features::PIXEL_FORMAT, config.pixel_format.0);
    s.w32(
        features::FRAME_RATE_MILLIHZ,
        (config.frame_rate_hz * 1000.0).round() as u32,
    );
    let (exposure_us, gain_db) = match &config.image_source {
        ImageSource::Rendered(r) => {
            let sensor = &r.service.config().sensor;
            (sensor.exposure_us, sensor.gain_db as f32)
        }
        ImageSource::TestImage => (5000.0, 0.0),
    };
    let e = features::EXPOSURE_TIME_F64 as usize;
    s.memory[e..e + 8].copy_from_slice(&exposure_us.to_be_bytes());
    s.w32(features::GAIN_F32, gain_db.to_bits());
    s.memory
}

/// Registers a host may write (everything else is read-only).
fn writable(address: u32, len: usize) -> bool {
    let end = address as u64 + len as u64;
    let within = |lo: u32, hi: u32| address >= lo && end <= u64::from(hi);
    within(reg::HEARTBEAT_TIMEOUT, reg::HEARTBEAT_TIMEOUT + 4)
        || within(
            reg::CONTROL_CHANNEL_PRIVILEGE,
            reg::CONTROL_CHANNEL_PRIVILEGE + 4,
        )
        || within(reg::SC0_PORT, 0x0D20)
        || within(features::WIDTH, features::END)
        || within(0x00E8, 0x00F8) // user-defined name
}

impl SimGigeCamera {
    /// Binds `config.address`:3956 and starts serving. `trigger`: the
    /// camera's subscription to the trigger line.
    pub fn spawn(
        config: SimGigeConfig,
        trigger: Option<Receiver<TriggerEdge>>,
    ) -> std::io::Result<SimGigeCamera> {
        let gvcp = UdpSocket::bind(SocketAddrV4::new(config.address, GVCP_PORT))?;
        gvcp.set_read_timeout(Some(Duration::from_millis(20)))?;
        let gvsp_socket = UdpSocket::bind(SocketAddrV4::new(config.address, 0))?;
        let mut memory = initial_memory(&config);
        memory.shrink_to_fit();
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                memory,
                controller: None,
                acquiring: false,
                software_triggers: 0,
                next_block_id: 1,
                frames_sent: 0,
                recent: VecDeque::new(),
                faults: config.faults.clone(),
                stopping: false,
                rebind: None,
                arm_delay_served: false,
            }),
            source: config.image_source.clone(),
            register_reads: config.register_reads.clone(),
            wake: Condvar::new(),
            stop: AtomicBool::new(false),
        });
        let resend_socket = gvsp_socket.try_clone()?;
        let relayed = if config.discoverable {
            Some(spawn_discovery_relay(&shared)?)
        } else {
            None
        };
        let (relayed_rx, relay_thread) = match relayed {
            Some((rx, t)) => (Some(rx), Some(t)),
            None => (None, None),
        };
        let control = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("sim-gvcp".into())
                .spawn(move || control_loop(&shared, gvcp, &resend_socket, relayed_rx.as_ref()))?
        };
        let streamer = {
            let streaming = Arc::clone(&shared);
            let spawned = std::thread::Builder::new()
                .name("sim-gvsp".into())
                .spawn(move || stream_loop(&streaming, &gvsp_socket, trigger));
            match spawned {
                Ok(t) => t,
                Err(e) => {
                    shared.stop.store(true, Ordering::Relaxed);
                    shared.wake.notify_all();
                    let _ = control.join();
                    return Err(e);
                }
            }
        };
        let mut threads = vec![control, streamer];
        threads.extend(relay_thread);
        Ok(SimGigeCamera {
            address: config.address,
            shared: Arc::new(SharedHandle(shared)),
            threads,
        })
    }

    pub fn address(&self) -> Ipv4Addr {
        self.address
    }

    /// `gige://127.0.1.N`.
    pub fn uri(&self) -> String {
        format!("gige://{}", self.address)
    }

    /// Its MAC, `aa:bb:cc:dd:ee:ff`.
    pub fn mac(&self) -> String {
        let mac = mac_of(&self.shared.0.lock());
        mac.iter()
            .map(|b| format!("{b:02x}"))
            .collect::<Vec<_>>()
            .join(":")
    }

    /// Frames sent so far.
    pub fn frames_sent(&self) -> u64 {
        self.shared.0.lock().frames_sent
    }

    /// Whether a host holds the control channel.
    pub fn has_controller(&self) -> bool {
        self.shared.0.lock().controller.is_some()
    }
}

/// Cameras `0..count` of the dome as GigE Vision devices at 127.0.1.1..,
/// each subscribed to `line` (up to 254 on one /24). Every camera gets
/// `template`'s image source; for a rendered dome use
/// [`crate::dome::SimDome::expose_gige`], which gives each its own camera.
pub fn spawn_cameras(
    count: u8,
    line: &crate::trigger::TriggerLine,
    template: &SimGigeConfig,
) -> std::io::Result<Vec<SimGigeCamera>> {
    (0..count.min(254))
        .map(|i| {
            let base = SimGigeConfig::for_camera(i);
            SimGigeCamera::spawn(
                SimGigeConfig {
                    address: base.address,
                    serial: base.serial,
                    ..template.clone()
                },
                Some(line.subscribe()),
            )
        })
        .collect()
}

impl Drop for SimGigeCamera {
    fn drop(&mut self) {
        self.shared.0.stop.store(true, Ordering::SeqCst);
        self.shared.0.lock().stopping = true;
        self.shared.0.wake.notify_all();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Datagrams the discovery socket received, for the control loop.
type Relayed = std::sync::mpsc::Receiver<(Vec<u8>, SocketAddr)>;

/// A socket on 255.255.255.255:3956 (shared with the other cameras) whose
/// DISCOVERY and FORCEIP datagrams go to the control loop, which answers
/// from the camera's own address.
fn spawn_discovery_relay(
    shared: &Arc<Shared>,
) -> std::io::Result<(Relayed, std::thread::JoinHandle<()>)> {
    let socket = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::DGRAM, None)?;
    socket.set_reuse_address(true)?;
    socket.set_broadcast(true)?;
    socket.bind(&SocketAddrV4::new(Ipv4Addr::BROADCAST, GVCP_PORT).into())?;
    let socket: UdpSocket = socket.into();
    socket.set_read_timeout(Some(Duration::from_millis(20)))?;
    let (tx, rx) = std::sync::mpsc::channel();
    let shared = Arc::clone(shared);
    let thread = std::thread::Builder::new()
        .name("sim-gvcp-discovery".into())
        .spawn(move || {
            let mut buf = [0u8; 1500];
            while !shared.stop.load(Ordering::SeqCst) {
                if let Ok((n, from)) = socket.recv_from(&mut buf)
                    && tx.send((buf[..n].to_vec(), from)).is_err()
                {
                    return;
                }
            }
        })?;
    Ok((rx, thread))
}

/// The camera's MAC, from its bootstrap registers.
fn mac_of(s: &State) -> [u8; 6] {
    let high = s.r32(reg::MAC_HIGH).to_be_bytes();
    let low = s.r32(reg::MAC_LOW).to_be_bytes();
    [high[2], high[3], low[0], low[1], low[2], low[3]]
}

fn control_loop(
    shared: &Shared,
    mut socket: UdpSocket,
    gvsp_socket: &UdpSocket,
    relayed: Option<&Relayed>,
) {
    let mut rx = [0u8; 1500];
    let mut tx = Vec::with_capacity(600);
    let mut packet = Vec::with_capacity(9000);
    while !shared.stop.load(Ordering::SeqCst) {
        let next = relayed.and_then(|r| r.try_recv().ok()).map(|(d, from)| {
            let n = d.len().min(rx.len());
            rx[..n].copy_from_slice(&d[..n]);
            (n, from)
        });
        let (n, from) = match next.map_or_else(|| socket.recv_from(&mut rx), Ok) {
            Ok(r) => r,
            Err(_) => {
                expire_controller(shared);
                continue;
            }
        };
        let Ok(cmd) = gvcp::decode_command(&rx[..n]) else {
            continue;
        };
        if shared.lock().faults.camera.is_silent() {
            continue;
        }
        if let Command::ForceIp(f) = &cmd.command
            && f.mac != mac_of(&shared.lock())
        {
            continue; // FORCEIP for another device: no answer
        }
        expire_controller(shared);
        if let Command::PacketResend(r) = &cmd.command {
            resend(shared, gvsp_socket, r, &mut packet);
            continue;
        }
        if arms(&cmd.command) {
            hold_arm(shared, &socket, from, cmd.request_id, &mut tx);
        }
        let ack = handle(shared, from, &cmd.command);
        if cmd.ack_required() {
            let ack = AckPacket {
                status: ack.0,
                ack_id: cmd.request_id,
                payload: ack.1,
            };
            gvcp::encode_ack(&ack, &mut tx);
            let _ = socket.send_to(&tx, from);
        }
        let rebind = shared.lock().rebind.take();
        if let Some(ip) = rebind {
            rebind_control(shared, &mut socket, ip);
        }
    }
}

/// Whether `command` writes the trigger mode: the first step of an arm.
fn arms(command: &Command) -> bool {
    let trigger = features::TRIGGER_CONTROL;
    match command {
        Command::WriteReg { writes } => writes.iter().any(|&(a, _)| a == trigger),
        Command::WriteMem { address, data } => {
            (*address..address.saturating_add(data.len() as u32)).contains(&trigger)
        }
        _ => false,
    }
}

/// With `camera-arm-delay`, the first arm after the camera starts is
/// acknowledged only once the delay has passed; PENDING acks (GigE Vision
/// 2.0) keep the host waiting meanwhile, as a busy camera's do.
fn hold_arm(shared: &Shared, socket: &UdpSocket, to: SocketAddr, ack_id: u16, tx: &mut Vec<u8>) {
    let delay = {
        let mut s = shared.lock();
        match s.faults.camera.arm_delay {
            Some(d) if !s.arm_delay_served => {
                s.arm_delay_served = true;
                d
            }
            _ => return,
        }
    };
    const PENDING_MS: u16 = 1_000;
    let due = Instant::now() + delay;
    loop {
        let left = due.saturating_duration_since(Instant::now());
        if left.is_zero() || shared.stop.load(Ordering::SeqCst) {
            return;
        }
        let pending = AckPacket {
            status: status::SUCCESS,
            ack_id,
            payload: AckPayload::Pending {
                timeout_ms: PENDING_MS,
            },
        };
        gvcp::encode_ack(&pending, tx);
        let _ = socket.send_to(tx, to);
        // The camera is busy for this long: nothing else is answered.
        std::thread::sleep(left.min(Duration::from_millis(u64::from(PENDING_MS) / 2)));
    }
}

/// Moves the control channel to `ip` (FORCEIP); on failure the camera
/// keeps its old address and says so in its registers.
fn rebind_control(shared: &Shared, socket: &mut UdpSocket, ip: Ipv4Addr) {
    let bound = UdpSocket::bind(SocketAddrV4::new(ip, GVCP_PORT)).and_then(|s| {
        s.set_read_timeout(Some(Duration::from_millis(20)))?;
        Ok(s)
    });
    match bound {
        Ok(s) => *socket = s,
        Err(_) => {
            if let Ok(std::net::SocketAddr::V4(old)) = socket.local_addr() {
                shared.lock().w32(reg::CURRENT_IP, u32::from(*old.ip()));
            }
        }
    }
}

/// Drops a controller whose heartbeat timeout passed.
fn expire_controller(shared: &Shared) {
    let mut s = shared.lock();
    let timeout = Duration::from_millis(u64::from(s.r32(reg::HEARTBEAT_TIMEOUT)));
    if s.controller
        .is_some_and(|(_, last)| last.elapsed() > timeout)
    {
        s.controller = None;
        s.w32(reg::CONTROL_CHANNEL_PRIVILEGE, 0);
        s.acquiring = false;
        shared.wake.notify_all();
    }
}

fn handle(shared: &Shared, from: SocketAddr, command: &Command) -> (u16, AckPayload) {
    let mut s = shared.lock();
    let is_controller = s.controller.is_some_and(|(c, _)| c == from);
    if is_controller {
        // Any command from the primary application counts as a heartbeat.
        s.controller = Some((from, Instant::now()));
    }
    let may_write = s.controller.is_none() || is_controller;
    let len = s.memory.len();
    match command {
        Command::Discovery => (
            status::SUCCESS,
            AckPayload::Discovery(s.memory[..gvcp::DISCOVERY_DATA_LEN].to_vec()),
        ),
        Command::ForceIp(f) => {
            // Only while no host controls the camera, as the spec asks.
            if s.controller.is_some() && !is_controller {
                return (status::ACCESS_DENIED, AckPayload::ForceIp);
            }
            s.w32(reg::CURRENT_IP, u32::from_be_bytes(f.ip));
            s.w32(reg::CURRENT_SUBNET_MASK, u32::from_be_bytes(f.subnet_mask));
            s.w32(reg::CURRENT_GATEWAY, u32::from_be_bytes(f.gateway));
            s.w32(0x0014, 0x0000_0001); // current IP configuration: persistent (static)
            s.rebind = Some(Ipv4Addr::from(f.ip));
            (status::SUCCESS, AckPayload::ForceIp)
        }
        Command::ReadReg { addresses } => {
            if let Some(reads) = &shared.register_reads {
                reads.fetch_add(addresses.len() as u64, Ordering::Relaxed);
            }
            let mut values = Vec::with_capacity(addresses.len());
            for &a in addresses {
                if a % 4 != 0 || a as usize + 4 > len {
                    return (status::INVALID_ADDRESS, AckPayload::ReadReg { values });
                }
                values.push(s.r32(a));
            }
            (status::SUCCESS, AckPayload::ReadReg { values })
        }
        Command::WriteReg { writes } => {
            for (i, &(a, v)) in writes.iter().enumerate() {
                let index = i as u16;
                if !may_write {
                    return (status::ACCESS_DENIED, AckPayload::WriteReg { index });
                }
                if a % 4 != 0 || a as usize + 4 > len {
                    return (status::INVALID_ADDRESS, AckPayload::WriteReg { index });
                }
                if !writable(a, 4) {
                    return (status::WRITE_PROTECT, AckPayload::WriteReg { index });
                }
                if let Err(code) = write(shared, &mut s, from, a, &v.to_be_bytes()) {
                    return (code, AckPayload::WriteReg { index });
                }
            }
            (
                status::SUCCESS,
                AckPayload::WriteReg {
                    index: writes.len() as u16,
                },
            )
        }
        Command::ReadMem { address, count } => {
            if let Some(reads) = &shared.register_reads {
                reads.fetch_add(1, Ordering::Relaxed);
            }
            let (a, n) = (*address as usize, usize::from(*count));
            if n > MAX_MEMORY_CHUNK + 24 || a + n > len {
                return (
                    status::INVALID_ADDRESS,
                    AckPayload::ReadMem {
                        address: *address,
                        data: Vec::new(),
                    },
                );
            }
            (
                status::SUCCESS,
                AckPayload::ReadMem {
                    address: *address,
                    data: s.memory[a..a + n].to_vec(),
                },
            )
        }
        Command::WriteMem { address, data } => {
            let fail = |code| (code, AckPayload::WriteMem { index: 0 });
            if !may_write {
                return fail(status::ACCESS_DENIED);
            }
            if *address as usize + data.len() > len {
                return fail(status::INVALID_ADDRESS);
            }
            if !writable(*address, data.len()) {
                return fail(status::WRITE_PROTECT);
            }
            if let Err(code) = write(shared, &mut s, from, *address, data) {
                return fail(code);
            }
            (
                status::SUCCESS,
                AckPayload::WriteMem {
                    index: data.len() as u16,
                },
            )
        }
        Command::PacketResend(_) => (status::SUCCESS, AckPayload::WriteReg { index: 0 }),
        // Its capability register says it has no actions (as Aravis's fake
        // camera): refuse rather than pretend to have fired.
        Command::Action(_) => (status::NOT_IMPLEMENTED, AckPayload::Action),
    }
}

/// Applies a write with its side effects; registers are written whole.
fn write(
    shared: &Shared,
    s: &mut State,
    from: SocketAddr,
    address: u32,
    data: &[u8],
) -> Result<(), u16> {
    let v = data
        .get(..4)
        .map(|b| u32::from_be_bytes([b[0], b[1], b[2], b[3]]));
    match (address, v) {
        (reg::CONTROL_CHANNEL_PRIVILEGE, Some(v)) => {
            if v & (reg::CCP_CONTROL | reg::CCP_EXCLUSIVE) != 0 {
                s.controller = Some((from, Instant::now()));
            } else {
                s.controller = None;
                s.acquiring = false;
            }
        }
        (features::WIDTH, Some(v)) if v == 0 || v > s.r32(features::SENSOR_WIDTH) => {
            return Err(status::INVALID_PARAMETER);
        }
        (features::HEIGHT, Some(v)) if v == 0 || v > s.r32(features::SENSOR_HEIGHT) => {
            return Err(status::INVALID_PARAMETER);
        }
        (features::PIXEL_FORMAT, Some(v))
            if v != PixelFormat::MONO8.0 && v != PixelFormat::BAYER_RG8.0 =>
        {
            return Err(status::INVALID_PARAMETER);
        }
        (features::WIDTH | features::HEIGHT | features::PIXEL_FORMAT, Some(_)) if s.acquiring => {
            // Geometry is locked while streaming, as on real cameras.
            return Err(status::ACCESS_DENIED);
        }
        (reg::SC0_PORT, Some(v)) if v & 0xFFFF != 0 => {
            // Opening the stream channel restarts its block ids at 1, so a
            // receiver counts this acquisition's blocks from the first.
            s.next_block_id = 1;
        }
        (features::ACQUISITION_COMMAND, Some(v)) => {
            s.acquiring = v == 1;
            shared.wake.notify_all();
            return Ok(());
        }
        (features::TRIGGER_SOFTWARE, Some(_)) => {
            s.software_triggers += 1;
            shared.wake.notify_all();
            return Ok(());
        }
        _ => {}
    }
    let a = address as usize;
    s.memory[a..a + data.len()].copy_from_slice(data);
    shared.wake.notify_all();
    Ok(())
}

fn resend(shared: &Shared, socket: &UdpSocket, r: &gvcp::PacketResend, packet: &mut Vec<u8>) {
    let s = shared.lock();
    if s.faults.ignore_resend {
        return;
    }
    let Some(dest) = s.destination() else {
        return;
    };
    let wanted = if r.extended_ids {
        r.block_id
    } else {
        r.block_id & 0xFFFF
    };
    let Some(frame) = s.recent.iter().find(|f| f.block_id == wanted) else {
        return;
    };
    let last_data = frame.image.len().div_ceil(frame.data_len) as u32;
    for id in r.first_packet..=r.last_packet.min(last_data + 1) {
        encode_packet(frame, id, last_data, packet);
        let _ = socket.send_to(packet, dest);
    }
}

fn encode_packet(frame: &SentFrame, packet_id: u32, last_data: u32, out: &mut Vec<u8>) {
    let h = GvspHeader {
        status: 0,
        block_id: frame.block_id,
        packet_id,
        extended_ids: false,
    };
    if packet_id == 0 {
        gvsp::encode_leader(&h, &frame.leader, out);
    } else if packet_id <= last_data {
        let start = (packet_id as usize - 1) * frame.data_len;
        let end = (start + frame.data_len).min(frame.image.len());
        gvsp::encode_payload(&h, &frame.image[start..end], out);
    } else {
        gvsp::encode_trailer(
            &h,
            &Trailer {
                payload_type: gvsp::PAYLOAD_TYPE_IMAGE,
                size_y: frame.leader.height,
            },
            out,
        );
    }
}

/// What the stream thread should do next.
enum Next {
    External,
    Software,
    FreeRun(Duration),
}

fn stream_loop(shared: &Shared, socket: &UdpSocket, trigger: Option<Receiver<TriggerEdge>>) {
    let start = Instant::now();
    let mut packet = Vec::with_capacity(9000);
    let mut next_free_run: Option<Instant> = None;
    let mut free_index = 0u64;
    let mut software_seen = 0u64;
    let mut link = LinkSlots::default();
    loop {
        let next = {
            let s = shared.lock();
            if s.stopping {
                return;
            }
            if !s.acquiring || s.destination().is_none() {
                next_free_run = None;
                software_seen = s.software_triggers;
                if let Some(rx) = &trigger {
                    // An unarmed camera ignores edges. Drained under the
                    // lock: edges fired after AcquisitionStart was acked
                    // are kept.
                    while rx.try_recv().is_ok() {}
                }
                let _ = shared.wake.wait_timeout(s, Duration::from_millis(50));
                continue;
            }
            if s.trigger_mode_on() && s.trigger_source() == 0 {
                Next::External
            } else if s.trigger_mode_on() {
                Next::Software
            } else {
                let mhz = f64::from(s.r32(features::FRAME_RATE_MILLIHZ).max(1));
                Next::FreeRun(Duration::from_secs_f64(1000.0 / mhz))
            }
        };
        match next {
            Next::External => {
                next_free_run = None;
                let Some(rx) = &trigger else {
                    let s = shared.lock();
                    let _ = shared.wake.wait_timeout(s, Duration::from_millis(50));
                    continue;
                };
                match rx.recv_timeout(Duration::from_millis(20)) {
                    Ok(edge) => {
                        let faults = shared.lock().faults.camera.clone();
                        if faults.is_silent()
                            || crate::faults::fault_hits(
                                faults.rate_seed ^ 1,
                                edge.index,
                                faults.ignore_trigger_rate,
                            )
                        {
                            continue;
                        }
                        if let Some(fps) = faults.link_fps {
                            link.wait_for_slot(fps);
                        }
                        if crate::faults::fault_hits(faults.rate_seed, edge.index, faults.drop_rate)
                        {
                            // Exposed, so its block id is used, but never sent.
                            shared.lock().take_block_id();
                            continue;
                        }
                        send_frame(shared, socket, edge.index, edge.device_time_ns, &mut packet)
                    }
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => {
                        let s = shared.lock();
                        let _ = shared.wake.wait_timeout(s, Duration::from_millis(50));
                    }
                }
            }
            Next::Software => {
                let s = shared.lock();
                if s.faults.camera.is_silent() {
                    software_seen = s.software_triggers;
                    let _ = shared.wake.wait_timeout(s, Duration::from_millis(50));
                } else if s.software_triggers > software_seen {
                    software_seen += 1;
                    drop(s);
                    let t = start.elapsed().as_nanos() as u64;
                    send_frame(shared, socket, software_seen - 1, t, &mut packet);
                } else {
                    let _ = shared.wake.wait_timeout(s, Duration::from_millis(50));
                }
            }
            Next::FreeRun(period) => {
                let now = Instant::now();
                let due = *next_free_run.get_or_insert(now);
                if now >= due {
                    let t = start.elapsed().as_nanos() as u64;
                    send_frame(shared, socket, free_index, t, &mut packet);
                    free_index += 1;
                    // Keep the cadence; after a stall, restart from now.
                    let next = due + period;
                    next_free_run = Some(if next < now { now + period } else { next });
                } else {
                    let s = shared.lock();
                    let _ = shared.wake.wait_timeout(s, due - now);
                }
            }
        }
    }
}

/// A link slower than the frame rate (`camera-slow-link`): frames go out
/// one link period apart, and the edges meanwhile wait in the camera's
/// trigger queue, so they arrive late, as over a degraded cable.
#[derive(Default)]
struct LinkSlots {
    next_at: Option<Instant>,
}

impl LinkSlots {
    fn wait_for_slot(&mut self, fps: f64) {
        let period = Duration::from_secs_f64(1.0 / fps);
        let now = Instant::now();
        let at = self.next_at.unwrap_or(now).max(now);
        // The link is busy until then: this is the device's own time.
        std::thread::sleep(at - now);
        self.next_at = Some(at + period);
    }
}

fn send_frame(shared: &Shared, socket: &UdpSocket, index: u64, time_ns: u64, packet: &mut Vec<u8>) {
    let (request, block_id, data_len, dest, drops) = {
        let mut s = shared.lock();
        let Some(dest) = s.destination() else {
            return;
        };
        let e = features::EXPOSURE_TIME_F64 as usize;
        let exposure: [u8; 8] = s.memory[e..e + 8].try_into().unwrap_or([0; 8]);
        let request = CameraFrame {
            trigger: index,
            device_time_ns: time_ns,
            width: s.r32(features::WIDTH),
            height: s.r32(features::HEIGHT),
            pixel_format: PixelFormat(s.r32(features::PIXEL_FORMAT)),
            exposure_us: f64::from_be_bytes(exposure),
            gain_db: f64::from(f32::from_bits(s.r32(features::GAIN_F32))),
        };
        let block_id = s.take_block_id();
        let drops: Vec<u32> = s
            .faults
            .drop_packets
            .range((block_id, 0)..=(block_id, u32::MAX))
            .map(|&(_, p)| p)
            .collect();
        (request, block_id, s.packet_data_len(), dest, drops)
    };
    // Unlocked: rendering may wait for the LED latch.
    let image = shared.source.image(&request);
    let frame = Arc::new(SentFrame {
        block_id,
        leader: ImageLeader {
            timestamp: time_ns,
            pixel_format: request.pixel_format.0,
            width: request.width,
            height: request.height,
            x_offset: 0,
            y_offset: 0,
            x_padding: 0,
            y_padding: 0,
        },
        image,
        data_len,
    });
    {
        let mut s = shared.lock();
        s.frames_sent += 1;
        // Kept before sending, so a resend request racing the tail finds it.
        s.recent.push_back(Arc::clone(&frame));
        while s.recent.len() > RESEND_HISTORY {
            s.recent.pop_front();
        }
    }
    let last_data = frame.image.len().div_ceil(frame.data_len) as u32;
    for id in 0..=last_data + 1 {
        if drops.contains(&id) {
            continue;
        }
        encode_packet(&frame, id, last_data, packet);
        let _ = socket.send_to(packet, dest);
    }
}
