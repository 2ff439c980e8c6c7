//! The GigE Vision driver, generic over [`DatagramTransport`]: the GVCP
//! client (ack ids, retries, PENDING acks), the camera (XML fetch, GenApi
//! features, control privilege, heartbeat) and the GVSP stream.

use std::net::Ipv4Addr;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::camera::{
    BufferPool, CameraControl, CameraStream, Feature, FeatureValue, Frame, StreamStats,
};

use super::genapi::{GenApi, GenApiError, RegisterPort};
use super::gvcp::{
    self, AckPayload, Command, DiscoveryInfo, GvcpError, MAX_MEMORY_CHUNK, PacketResend, status,
};
use super::gvsp;
use super::registers as reg;
use super::stream::{Assembler, AssemblerConfig, GvspCounters};
use super::transport::{DatagramTransport, TransportError};
use super::xml_url::{self, XmlUrlError};

#[derive(Debug, Clone, PartialEq, Error)]
pub enum GigeError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Gvcp(#[from] GvcpError),
    #[error(transparent)]
    GenApi(#[from] GenApiError),
    #[error(transparent)]
    XmlUrl(#[from] XmlUrlError),
    #[error("GVCP {command} got no ack after {attempts} attempts of {timeout_ms} ms")]
    Timeout {
        command: &'static str,
        attempts: u32,
        timeout_ms: u32,
    },
    #[error("GVCP {command} at 0x{address:08x} failed with device status 0x{status:04x}")]
    Status {
        command: &'static str,
        address: u32,
        status: u16,
    },
    #[error("GVCP {command}: the ack answers a different command")]
    UnexpectedAck { command: &'static str },
    #[error("GVCP READMEM ack carried {got} bytes, {wanted} were asked")]
    ShortRead { wanted: usize, got: usize },
    #[error("the device did not grant control (CCP reads 0x{ccp:08x}): another host controls it")]
    ControlDenied { ccp: u32 },
    #[error("feature {feature} is not in this camera's XML (tried {tried:?})")]
    FeatureMissing {
        feature: Feature,
        tried: &'static [&'static str],
    },
    #[error("feature {feature} wants a {expected} value")]
    WrongValueType {
        feature: Feature,
        expected: &'static str,
    },
    #[error("no frame within {timeout_ms} ms")]
    FrameTimeout { timeout_ms: u32 },
    #[error("packet size {requested} is outside [{min}, {max}] bytes")]
    BadPacketSize { requested: u32, min: u32, max: u32 },
    #[error("PayloadSize {bytes} bytes exceeds the limit {max} (StreamOptions::max_payload_bytes)")]
    PayloadTooLarge { bytes: u64, max: u64 },
    #[error(
        "camera {camera} lacks {what} (GVCP capability register 0x0934 reads 0x{capability:08x}, bit 0x{bit:08x} clear)"
    )]
    MissingCapability {
        camera: String,
        what: &'static str,
        bit: u32,
        capability: u32,
    },
    #[error("camera {camera} reports a timestamp tick frequency of 0 (0x093C/0x0940)")]
    NoTickFrequency { camera: String },
}

/// Control-channel timing.
#[derive(Debug, Clone, Copy)]
pub struct GvcpConfig {
    pub timeout_ms: u32,
    pub retries: u32,
}

impl Default for GvcpConfig {
    fn default() -> Self {
        GvcpConfig {
            timeout_ms: 200,
            retries: 3,
        }
    }
}

/// Counters of the control channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GvcpStats {
    pub commands: u64,
    pub retries: u64,
    pub stale_acks: u64,
    pub pending_acks: u64,
}

/// The GVCP client: one outstanding command at a time.
#[derive(Debug)]
pub struct GvcpClient<T> {
    transport: T,
    config: GvcpConfig,
    next_id: u16,
    tx: Vec<u8>,
    rx: Vec<u8>,
    stats: GvcpStats,
}

fn name(c: &Command) -> &'static str {
    match c {
        Command::Discovery => "DISCOVERY",
        Command::ForceIp(_) => "FORCEIP",
        Command::ReadReg { .. } => "READREG",
        Command::WriteReg { .. } => "WRITEREG",
        Command::ReadMem { .. } => "READMEM",
        Command::WriteMem { .. } => "WRITEMEM",
        Command::PacketResend(_) => "PACKETRESEND",
        Command::Action(_) => "ACTION",
    }
}

fn address_of(c: &Command) -> u32 {
    match c {
        Command::ReadReg { addresses } => addresses.first().copied().unwrap_or(0),
        Command::WriteReg { writes } => writes.first().map_or(0, |w| w.0),
        Command::ReadMem { address, .. } | Command::WriteMem { address, .. } => *address,
        _ => 0,
    }
}

impl<T: DatagramTransport> GvcpClient<T> {
    pub fn new(transport: T, config: GvcpConfig) -> GvcpClient<T> {
        GvcpClient {
            transport,
            config,
            next_id: 0,
            tx: Vec::with_capacity(576),
            rx: vec![0; 1500],
            stats: GvcpStats::default(),
        }
    }

    pub fn stats(&self) -> GvcpStats {
        self.stats
    }

    fn request_id(&mut self) -> u16 {
        // 0 is reserved: ids run 1..=0xFFFF.
        self.next_id = self.next_id.wrapping_add(1).max(1);
        self.next_id
    }

    /// Sends `command` and waits for its ack, resending with the same id on
    /// timeout; acks of other ids (late answers to earlier attempts) are dropped.
    pub fn transact(&mut self, command: &Command) -> Result<AckPayload, GigeError> {
        let id = self.request_id();
        gvcp::encode_command(command, id, true, &mut self.tx)?;
        self.stats.commands += 1;
        let attempts = self.config.retries + 1;
        for attempt in 0..attempts {
            if attempt > 0 {
                self.stats.retries += 1;
            }
            self.transport.send(&self.tx)?;
            let mut deadline =
                Instant::now() + Duration::from_millis(u64::from(self.config.timeout_ms));
            loop {
                let now = Instant::now();
                if now >= deadline {
                    break;
                }
                let wait_ms = (deadline - now).as_millis().max(1) as u32;
                let Some(n) = self.transport.recv(&mut self.rx, wait_ms)? else {
                    break;
                };
                let Ok(ack) = gvcp::decode_ack(&self.rx[..n]) else {
                    self.stats.stale_acks += 1;
                    continue;
                };
                if ack.ack_id != id {
                    self.stats.stale_acks += 1;
                    continue;
                }
                if let AckPayload::Pending { timeout_ms } = ack.payload {
                    self.stats.pending_acks += 1;
                    deadline = Instant::now() + Duration::from_millis(u64::from(timeout_ms));
                    continue;
                }
                if ack.status != status::SUCCESS {
                    return Err(GigeError::Status {
                        command: name(command),
                        address: address_of(command),
                        status: ack.status,
                    });
                }
                return Ok(ack.payload);
            }
        }
        Err(GigeError::Timeout {
            command: name(command),
            attempts,
            timeout_ms: self.config.timeout_ms,
        })
    }

    /// Unicast discovery of the device this client talks to.
    pub fn discover(&mut self) -> Result<DiscoveryInfo, GigeError> {
        match self.transact(&Command::Discovery)? {
            AckPayload::Discovery(d) => Ok(DiscoveryInfo::parse(&d)?),
            _ => Err(GigeError::UnexpectedAck {
                command: "DISCOVERY",
            }),
        }
    }

    pub fn read_reg(&mut self, address: u32) -> Result<u32, GigeError> {
        match self.transact(&Command::ReadReg {
            addresses: vec![address],
        })? {
            AckPayload::ReadReg { values } if values.len() == 1 => Ok(values[0]),
            _ => Err(GigeError::UnexpectedAck { command: "READREG" }),
        }
    }

    pub fn write_reg(&mut self, address: u32, value: u32) -> Result<(), GigeError> {
        match self.transact(&Command::WriteReg {
            writes: vec![(address, value)],
        })? {
            AckPayload::WriteReg { .. } => Ok(()),
            _ => Err(GigeError::UnexpectedAck {
                command: "WRITEREG",
            }),
        }
    }

    /// READMEM in chunks of [`MAX_MEMORY_CHUNK`] (multiples of 4 bytes).
    pub fn read_mem(&mut self, address: u32, buf: &mut [u8]) -> Result<(), GigeError> {
        let mut done = 0;
        while done < buf.len() {
            let n = (buf.len() - done).min(MAX_MEMORY_CHUNK);
            // READMEM counts must be multiples of 4; read up and trim.
            let ask = n.div_ceil(4) * 4;
            let at = address.wrapping_add(done as u32);
            match self.transact(&Command::ReadMem {
                address: at,
                count: ask as u16,
            })? {
                AckPayload::ReadMem { data, .. } => {
                    if data.len() < n {
                        return Err(GigeError::ShortRead {
                            wanted: n,
                            got: data.len(),
                        });
                    }
                    buf[done..done + n].copy_from_slice(&data[..n]);
                }
                _ => return Err(GigeError::UnexpectedAck { command: "READMEM" }),
            }
            done += n;
        }
        Ok(())
    }

    pub fn write_mem(&mut self, address: u32, data: &[u8]) -> Result<(), GigeError> {
        for (i, chunk) in data.chunks(MAX_MEMORY_CHUNK).enumerate() {
            let at = address.wrapping_add((i * MAX_MEMORY_CHUNK) as u32);
            match self.transact(&Command::WriteMem {
                address: at,
                data: chunk.to_vec(),
            })? {
                AckPayload::WriteMem { .. } => {}
                _ => {
                    return Err(GigeError::UnexpectedAck {
                        command: "WRITEMEM",
                    });
                }
            }
        }
        Ok(())
    }

    /// PACKETRESEND (never acknowledged).
    pub fn packet_resend(&mut self, resend: PacketResend) -> Result<(), GigeError> {
        let id = self.request_id();
        gvcp::encode_command(&Command::PacketResend(resend), id, false, &mut self.tx)?;
        self.transport.send(&self.tx)?;
        Ok(())
    }
}

/// GenApi register access through the shared GVCP client. Registers of 4
/// bytes at aligned addresses use READREG/WRITEREG, as devices expect.
struct Port<'a, T>(&'a mut GvcpClient<T>);

impl<T: DatagramTransport> RegisterPort for Port<'_, T> {
    fn read(&mut self, address: u64, buf: &mut [u8]) -> Result<(), String> {
        let a = u32::try_from(address).map_err(|_| format!("address 0x{address:x} > 32 bits"))?;
        if buf.len() == 4 && a % 4 == 0 {
            let v = self.0.read_reg(a).map_err(|e| e.to_string())?;
            buf.copy_from_slice(&v.to_be_bytes());
            return Ok(());
        }
        self.0.read_mem(a, buf).map_err(|e| e.to_string())
    }
    fn write(&mut self, address: u64, data: &[u8]) -> Result<(), String> {
        let a = u32::try_from(address).map_err(|_| format!("address 0x{address:x} > 32 bits"))?;
        if data.len() == 4 && a % 4 == 0 {
            let v = u32::from_be_bytes([data[0], data[1], data[2], data[3]]);
            return self.0.write_reg(a, v).map_err(|e| e.to_string());
        }
        self.0.write_mem(a, data).map_err(|e| e.to_string())
    }
}

/// The SFNC names tried for each feature, first match wins.
pub fn feature_names(feature: Feature) -> &'static [&'static str] {
    match feature {
        Feature::Width => &["Width"],
        Feature::Height => &["Height"],
        Feature::PixelFormat => &["PixelFormat"],
        Feature::ExposureTime => &["ExposureTime", "ExposureTimeAbs"],
        Feature::Gain => &["Gain", "GainRaw"],
        Feature::TriggerMode => &["TriggerMode"],
        Feature::TriggerSource => &["TriggerSource"],
        Feature::AcquisitionStart => &["AcquisitionStart"],
        Feature::AcquisitionStop => &["AcquisitionStop"],
        Feature::TriggerSoftware => &["TriggerSoftware"],
    }
}

/// The selector entry a feature means, when the XML puts the feature behind
/// that selector: the frame trigger for the trigger features (SFNC; Aravis's
/// fake camera indexes its trigger registers by TriggerSelector), all
/// channels for Gain.
pub fn feature_selector(feature: Feature) -> Option<(&'static str, &'static str)> {
    match feature {
        Feature::TriggerMode | Feature::TriggerSource | Feature::TriggerSoftware => {
            Some(("TriggerSelector", "FrameStart"))
        }
        Feature::Gain => Some(("GainSelector", "All")),
        _ => None,
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A poisoned lock only means another thread panicked mid-command; the
    // client state (an id counter and buffers) is still usable.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The heartbeat thread: reads CCP every third of the heartbeat timeout,
/// which keeps control (GigE Vision devices and Aravis count any command).
#[derive(Debug)]
pub struct Heartbeat {
    stop: Option<mpsc::Sender<()>>,
    thread: Option<JoinHandle<u64>>,
}

impl Heartbeat {
    /// Stops the thread; returns how many heartbeats it sent.
    pub fn stop(mut self) -> u64 {
        self.stop.take();
        self.thread.take().and_then(|t| t.join().ok()).unwrap_or(0)
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        self.stop.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A GigE Vision camera (control side).
#[derive(Debug)]
pub struct GigeCamera<T> {
    client: Arc<Mutex<GvcpClient<T>>>,
    genapi: GenApi,
    xml: String,
    info: DiscoveryInfo,
    heartbeat_timeout_ms: u32,
}

impl<T: DatagramTransport> GigeCamera<T> {
    /// Discovers the device, takes control (CCP), fetches and parses its XML.
    pub fn open(transport: T, config: GvcpConfig) -> Result<GigeCamera<T>, GigeError> {
        let mut client = GvcpClient::new(transport, config);
        let info = client.discover()?;
        client.write_reg(reg::CONTROL_CHANNEL_PRIVILEGE, reg::CCP_CONTROL)?;
        let ccp = client.read_reg(reg::CONTROL_CHANNEL_PRIVILEGE)?;
        if ccp & (reg::CCP_CONTROL | reg::CCP_EXCLUSIVE) == 0 {
            return Err(GigeError::ControlDenied { ccp });
        }
        let heartbeat_timeout_ms = client.read_reg(reg::HEARTBEAT_TIMEOUT)?;
        let xml = fetch_xml(&mut client)?;
        let genapi = GenApi::parse(&xml)?;
        Ok(GigeCamera {
            client: Arc::new(Mutex::new(client)),
            genapi,
            xml,
            info,
            heartbeat_timeout_ms,
        })
    }

    pub fn info(&self) -> &DiscoveryInfo {
        &self.info
    }
    pub fn xml(&self) -> &str {
        &self.xml
    }
    pub fn genapi(&self) -> &GenApi {
        &self.genapi
    }
    pub fn heartbeat_timeout_ms(&self) -> u32 {
        self.heartbeat_timeout_ms
    }
    pub fn gvcp_stats(&self) -> GvcpStats {
        lock(&self.client).stats()
    }

    /// How errors name this camera: its URI, as a dome's calibration and
    /// `devices list` write it, and its serial.
    pub fn name(&self) -> String {
        let [a, b, c, d] = self.info.current_ip;
        format!("gige://{a}.{b}.{c}.{d} (serial {:?})", self.info.serial)
    }

    /// One bootstrap register, bypassing GenApi (and its cache).
    pub fn read_reg(&self, address: u32) -> Result<u32, GigeError> {
        lock(&self.client).read_reg(address)
    }

    pub fn write_reg(&self, address: u32, value: u32) -> Result<(), GigeError> {
        lock(&self.client).write_reg(address, value)
    }

    /// Executes a Command feature by GenICam name.
    pub fn execute_command(&self, name: &str) -> Result<(), GigeError> {
        let mut c = lock(&self.client);
        Ok(self.genapi.execute(&mut Port(&mut c), name)?)
    }

    /// Gives control back (CCP = 0), so another host may take it.
    pub fn close(self) -> Result<(), GigeError> {
        self.release()
    }

    /// As [`GigeCamera::close`], for an owner that is being dropped.
    pub fn release(&self) -> Result<(), GigeError> {
        lock(&self.client).write_reg(reg::CONTROL_CHANNEL_PRIVILEGE, 0)
    }

    /// Sends one heartbeat now (for callers that tick instead of a thread).
    pub fn heartbeat(&self) -> Result<(), GigeError> {
        lock(&self.client)
            .read_reg(reg::CONTROL_CHANNEL_PRIVILEGE)
            .map(|_| ())
    }

    /// Reads a feature by GenICam name as a number.
    pub fn read_number(&self, name: &str) -> Result<f64, GigeError> {
        let mut c = lock(&self.client);
        Ok(self.genapi.read_number(&mut Port(&mut c), name)?)
    }

    pub fn write_number(&self, name: &str, v: f64) -> Result<(), GigeError> {
        let mut c = lock(&self.client);
        Ok(self.genapi.write_number(&mut Port(&mut c), name, v)?)
    }

    pub fn read_enum(&self, name: &str) -> Result<String, GigeError> {
        let mut c = lock(&self.client);
        Ok(self.genapi.read_enum(&mut Port(&mut c), name)?)
    }

    pub fn write_enum(&self, name: &str, entry: &str) -> Result<(), GigeError> {
        let mut c = lock(&self.client);
        Ok(self.genapi.write_enum(&mut Port(&mut c), name, entry)?)
    }

    /// Reads a StringReg feature (DeviceModelName, DeviceVendorName, ...).
    pub fn read_string(&self, name: &str) -> Result<String, GigeError> {
        let mut c = lock(&self.client);
        Ok(self.genapi.read_string(&mut Port(&mut c), name)?)
    }

    pub fn write_string(&self, name: &str, value: &str) -> Result<(), GigeError> {
        let mut c = lock(&self.client);
        Ok(self.genapi.write_string(&mut Port(&mut c), name, value)?)
    }

    /// The XML name for `feature`, with the selector it sits behind (see
    /// [`feature_selector`]) set first.
    fn resolve(&self, feature: Feature) -> Result<&'static str, GigeError> {
        let tried = feature_names(feature);
        let name = tried
            .iter()
            .copied()
            .find(|n| self.genapi.has(n))
            .ok_or(GigeError::FeatureMissing { feature, tried })?;
        if let Some((selector, entry)) = feature_selector(feature)
            && self.genapi.selectors_of(name).iter().any(|s| s == selector)
            && self.genapi.enum_value(selector, entry).is_ok()
        {
            self.write_enum(selector, entry)?;
        }
        Ok(name)
    }

    /// Bytes of one frame's payload: PayloadSize when the XML has it.
    pub fn payload_size(&self) -> Result<u64, GigeError> {
        if self.genapi.has("PayloadSize") {
            return Ok(self.read_number("PayloadSize")?.max(0.0) as u64);
        }
        let w = self.read_number("Width")? as u32;
        let h = self.read_number("Height")? as u32;
        let pf = self
            .genapi
            .enum_value("PixelFormat", &self.read_enum("PixelFormat")?)?;
        Ok(crate::camera::PixelFormat(pf as u32).image_len(w, h))
    }

    /// Points stream channel 0 at `host:port` with `packet_size`-byte
    /// datagrams, and returns a stream receiving on `transport`.
    pub fn open_stream<S: DatagramTransport>(
        &self,
        transport: S,
        host: Ipv4Addr,
        host_port: u16,
        options: StreamOptions,
    ) -> Result<GigeStream<S, T>, GigeError> {
        const MIN: u32 = (gvsp::PACKET_OVERHEAD + 4) as u32;
        if !(MIN..=9000).contains(&options.packet_size) {
            return Err(GigeError::BadPacketSize {
                requested: options.packet_size,
                min: MIN,
                max: 9000,
            });
        }
        let payload = self.payload_size()?;
        // Every pool buffer is sized by the camera's figure: bound it
        // before allocating.
        let max = options.max_payload_bytes.min(u64::from(u32::MAX));
        if payload > max {
            return Err(GigeError::PayloadTooLarge {
                bytes: payload,
                max,
            });
        }
        let packet_size = {
            let mut c = lock(&self.client);
            c.write_reg(reg::SC0_PACKET_SIZE, options.packet_size)?;
            // The device may round the size; use what it took.
            let scps = c.read_reg(reg::SC0_PACKET_SIZE)? & reg::SCPS_PACKET_SIZE_MASK;
            c.write_reg(reg::SC0_DESTINATION, u32::from(host))?;
            c.write_reg(reg::SC0_PORT, u32::from(host_port))?;
            scps
        };
        // Read once here, not per frame; a camera without the registers
        // still streams, its frames just have no time in ns.
        let tick_frequency_hz = self.timestamp_tick_frequency_hz().ok().filter(|&hz| hz > 0);
        let data_len = (packet_size as usize)
            .saturating_sub(gvsp::PACKET_OVERHEAD)
            .max(4);
        let assembler = Assembler::new(
            AssemblerConfig {
                packet_data_len: data_len,
                resend: options.resend,
                resend_timeout_ms: options.resend_timeout_ms,
                block_timeout_ms: options.block_timeout_ms,
            },
            BufferPool::new(options.buffers.max(1), payload as usize),
        );
        Ok(GigeStream {
            transport,
            control: Arc::clone(&self.client),
            assembler,
            timeouts: 0,
            tick_frequency_hz,
        })
    }
}

impl<T: DatagramTransport + Send + 'static> GigeCamera<T> {
    /// Starts the heartbeat thread, beating at a third of the device's
    /// current heartbeat timeout (read now: the host may have changed it).
    pub fn start_heartbeat(&mut self) -> Result<Heartbeat, GigeError> {
        self.heartbeat_timeout_ms = lock(&self.client).read_reg(reg::HEARTBEAT_TIMEOUT)?;
        let (stop, stopped) = mpsc::channel::<()>();
        let client = Arc::clone(&self.client);
        let period = Duration::from_millis(u64::from((self.heartbeat_timeout_ms / 3).max(10)));
        let spawned = std::thread::Builder::new()
            .name("gvcp-heartbeat".into())
            .spawn(move || {
                let mut beats = 0u64;
                // The channel's timeout is the period; a message or hang-up stops it.
                while let Err(RecvTimeoutError::Timeout) = stopped.recv_timeout(period) {
                    if lock(&client)
                        .read_reg(reg::CONTROL_CHANNEL_PRIVILEGE)
                        .is_ok()
                    {
                        beats += 1;
                    }
                }
                beats
            });
        let thread = spawned.map_err(|e| TransportError::Io {
            message: format!("cannot start the heartbeat thread: {e}"),
        })?;
        Ok(Heartbeat {
            stop: Some(stop),
            thread: Some(thread),
        })
    }
}

/// Reads the first URL register and fetches the XML file it names.
pub fn fetch_xml<T: DatagramTransport>(client: &mut GvcpClient<T>) -> Result<String, GigeError> {
    let mut raw = vec![0u8; reg::URL_LEN];
    client.read_mem(reg::FIRST_URL, &mut raw)?;
    let url = xml_url::parse_local_url(&raw)?;
    let mut bytes = vec![0u8; url.length as usize];
    let address = u32::try_from(url.address).map_err(|_| XmlUrlError::Unsupported {
        url: format!("address 0x{:x}", url.address),
    })?;
    client.read_mem(address, &mut bytes)?;
    Ok(xml_url::xml_text(&url, bytes)?)
}

impl<T: DatagramTransport> CameraControl for GigeCamera<T> {
    type Error = GigeError;

    fn read_register(&mut self, address: u64, buf: &mut [u8]) -> Result<(), GigeError> {
        let a = u32::try_from(address).map_err(|_| GigeError::Status {
            command: "READMEM",
            address: u32::MAX,
            status: status::INVALID_ADDRESS,
        })?;
        lock(&self.client).read_mem(a, buf)
    }

    fn write_register(&mut self, address: u64, data: &[u8]) -> Result<(), GigeError> {
        let a = u32::try_from(address).map_err(|_| GigeError::Status {
            command: "WRITEMEM",
            address: u32::MAX,
            status: status::INVALID_ADDRESS,
        })?;
        // GenApi's cached registers there are stale now.
        self.genapi.invalidate_range(address, data.len() as u64);
        lock(&self.client).write_mem(a, data)
    }

    fn feature(&mut self, feature: Feature) -> Result<FeatureValue, GigeError> {
        let name = self.resolve(feature)?;
        if self.genapi.is_enumeration(name) {
            Ok(FeatureValue::Enumeration(self.read_enum(name)?))
        } else if self.genapi.is_float(name) {
            Ok(FeatureValue::Float(self.read_number(name)?))
        } else {
            Ok(FeatureValue::Integer(self.read_number(name)?.round() as i64))
        }
    }

    fn set_feature(&mut self, feature: Feature, value: FeatureValue) -> Result<(), GigeError> {
        let name = self.resolve(feature)?;
        match value {
            FeatureValue::Enumeration(e) if self.genapi.is_enumeration(name) => {
                self.write_enum(name, &e)
            }
            FeatureValue::Integer(i) if !self.genapi.is_enumeration(name) => {
                self.write_number(name, i as f64)
            }
            FeatureValue::Float(f) if !self.genapi.is_enumeration(name) => {
                self.write_number(name, f)
            }
            _ => Err(GigeError::WrongValueType {
                feature,
                expected: if self.genapi.is_enumeration(name) {
                    "enumeration"
                } else {
                    "numeric"
                },
            }),
        }
    }

    fn execute(&mut self, feature: Feature) -> Result<(), GigeError> {
        let name = self.resolve(feature)?;
        let mut c = lock(&self.client);
        Ok(self.genapi.execute(&mut Port(&mut c), name)?)
    }
}

/// Stream settings.
#[derive(Debug, Clone, Copy)]
pub struct StreamOptions {
    /// SCPS: datagram bytes including IP and UDP headers.
    pub packet_size: u32,
    pub buffers: usize,
    pub resend: bool,
    pub resend_timeout_ms: u32,
    pub block_timeout_ms: u32,
    /// Refuse a PayloadSize larger than this (every pool buffer is that
    /// big); the capture pipeline sets it from the calibrated geometry.
    pub max_payload_bytes: u64,
}

impl Default for StreamOptions {
    fn default() -> Self {
        StreamOptions {
            packet_size: 1500,
            buffers: 8,
            resend: true,
            resend_timeout_ms: 50,
            block_timeout_ms: 200,
            max_payload_bytes: 64 << 20,
        }
    }
}

/// The GVSP receiver: datagrams in, frames out of the shared pool.
#[derive(Debug)]
pub struct GigeStream<S, T> {
    transport: S,
    control: Arc<Mutex<GvcpClient<T>>>,
    assembler: Assembler,
    timeouts: u64,
    tick_frequency_hz: Option<u64>,
}

impl<S: DatagramTransport, T: DatagramTransport> GigeStream<S, T> {
    pub fn counters(&self) -> GvspCounters {
        self.assembler.counters()
    }

    /// The camera's timestamp tick frequency, read when the stream opened.
    pub fn tick_frequency_hz(&self) -> Option<u64> {
        self.tick_frequency_hz
    }

    /// A frame's GVSP leader timestamp in ns: PTP time on a camera whose
    /// PTP port is on (its ticks are then ns). `None` when the camera
    /// reported no tick frequency.
    pub fn leader_time_ns(&self, frame: &Frame) -> Option<u64> {
        super::action::ticks_to_ns(frame.device_timestamp, self.tick_frequency_hz?)
    }

    fn send_resends(&mut self) -> Result<(), GigeError> {
        let requests: Vec<_> = self.assembler.take_resends().collect();
        if requests.is_empty() {
            return Ok(());
        }
        let mut c = lock(&self.control);
        for r in requests {
            c.packet_resend(PacketResend {
                stream_channel: 0,
                block_id: r.block_id,
                first_packet: r.first_packet,
                last_packet: r.last_packet,
                extended_ids: r.extended_ids,
            })?;
        }
        Ok(())
    }
}

impl<S: DatagramTransport, T: DatagramTransport> CameraStream for GigeStream<S, T> {
    type Error = GigeError;

    fn next_frame(&mut self, timeout_ms: u32) -> Result<Frame, GigeError> {
        let deadline = Instant::now() + Duration::from_millis(u64::from(timeout_ms));
        loop {
            if let Some(f) = self.assembler.pop_frame() {
                return Ok(f);
            }
            let now = Instant::now();
            self.assembler.poll(now);
            if let Some(f) = self.assembler.pop_frame() {
                return Ok(f);
            }
            if now >= deadline {
                self.timeouts += 1;
                return Err(GigeError::FrameTimeout { timeout_ms });
            }
            let until = self
                .assembler
                .next_deadline()
                .map_or(deadline, |d| d.min(deadline));
            let wait_ms = until.saturating_duration_since(now).as_millis().max(1) as u32;
            // In-order payload lands straight in the frame buffer, a batch
            // per system call.
            let transport = &mut self.transport;
            self.assembler
                .receive(|slots| transport.recv_scatter(slots, wait_ms), Instant::now)?;
            self.send_resends()?;
        }
    }

    fn requeue(&mut self, frame: Frame) {
        self.assembler.requeue(frame);
    }

    fn stats(&self) -> StreamStats {
        let mut s = self.assembler.stats();
        s.timeouts = self.timeouts;
        s
    }
}
