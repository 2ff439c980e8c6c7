//! Every camera backend behind one object-safe face, so the ingest threads
//! do not care whether a camera is a simulated USB3 Vision device, a real
//! one over rusb, or a GigE Vision camera on the network.

use lightstage_drivers::camera::{
    CameraControl, CameraStream, Feature, FeatureValue, Frame, PixelFormat, StreamStats,
};
use lightstage_drivers::u3v::{U3vCamera, U3vConfig, U3vControl, U3vError, U3vStream};
use lightstage_drivers::u3v::{UsbControlPipe, UsbStreamPipe};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, ToSocketAddrs, UdpSocket};

use lightstage_drivers::gige::driver::Heartbeat;
use lightstage_drivers::gige::gvcp::GVCP_PORT;
use lightstage_drivers::gige::{
    GigeCamera, GigeError, GigeStream, GvcpConfig, StreamOptions, UdpTransport,
};

/// Bytes a camera's payload may hold beyond its image: chunk data (the
/// U3V chunk trailer, GigE chunk mode) and alignment padding.
pub const PAYLOAD_ALLOWANCE_BYTES: u64 = 64 * 1024;

/// The largest PayloadSize a camera of the calibrated geometry may report:
/// width x height x bytes per pixel plus [`PAYLOAD_ALLOWANCE_BYTES`]. Every
/// pool buffer is sized by the camera's figure, so the drivers refuse
/// anything larger (a typed `PayloadTooLarge` naming the limit) instead of
/// reserving up to 4 GiB per buffer.
pub fn max_payload_bytes(cam: &lightstage_schemas::Camera) -> u64 {
    let pixel = cam.pixel_format.bytes_per_pixel() as u64;
    u64::from(cam.width)
        .saturating_mul(u64::from(cam.height))
        .saturating_mul(pixel)
        .saturating_add(PAYLOAD_ALLOWANCE_BYTES)
}

/// What a camera is armed with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraSettings {
    pub exposure_us: f64,
    pub gain_db: f64,
    /// Hardware trigger (TriggerSource Line0) or the host's software trigger.
    pub hardware_trigger: bool,
}

/// The size and format the camera will send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Geometry {
    pub width: u32,
    pub height: u32,
    pub pixel_format: PixelFormat,
}

impl Geometry {
    pub fn image_bytes(&self) -> u64 {
        self.pixel_format.image_len(self.width, self.height)
    }
}

/// One opened camera, control and stream together. Errors are strings
/// because they only ever end up in a journal line or a fault event.
pub trait CameraRunner: Send {
    /// Trigger mode on, exposure and gain set; returns what it will send.
    fn arm(&mut self, settings: &CameraSettings) -> Result<Geometry, String>;
    /// AcquisitionStart (and, for USB3 Vision, the stream interface).
    fn start(&mut self) -> Result<(), String>;
    /// The next frame, or `None` when none came within `timeout_ms`.
    fn next_frame(&mut self, timeout_ms: u32) -> Result<Option<Frame>, String>;
    fn requeue(&mut self, frame: Frame);
    /// Runs the software trigger (for the software-timed fallback).
    fn trigger_software(&mut self) -> Result<(), String>;
    fn stop(&mut self) -> Result<(), String>;
    fn stats(&self) -> StreamStats;
    /// Reads the camera's geometry from the device: whether it answers,
    /// and what it would send.
    fn probe(&mut self) -> Result<Geometry, String>;
}

/// Width, height and pixel format as the camera reports them.
pub fn probe_control<C: CameraControl>(control: &mut C) -> Result<Geometry, String> {
    read_geometry(control)
}

/// The Width, Height and PixelFormat reads, the same for a probe and an arm.
fn read_geometry<C: CameraControl>(control: &mut C) -> Result<Geometry, String> {
    let mut get = |f: Feature| control.feature(f).map_err(|e| format!("reading {f}: {e}"));
    let width = integer(get(Feature::Width)?).ok_or("Width is not an integer")?;
    let height = integer(get(Feature::Height)?).ok_or("Height is not an integer")?;
    let pf_name = enumeration(get(Feature::PixelFormat)?).ok_or("PixelFormat is not an enum")?;
    let pixel_format = PixelFormat::from_name(&pf_name)
        .ok_or_else(|| format!("PixelFormat `{pf_name}` is not one lightstage records"))?;
    Ok(Geometry {
        width,
        height,
        pixel_format,
    })
}

/// Whether `found` is what the calibration says `cam` sends: the one-line
/// status when it is, both values when it is not.
pub fn check_geometry(
    cam: &lightstage_schemas::Camera,
    found: &Geometry,
) -> Result<String, String> {
    let expected = Geometry {
        width: cam.width,
        height: cam.height,
        pixel_format: PixelFormat(cam.pixel_format.pfnc_code()),
    };
    let show = |g: &Geometry| {
        let pf = g
            .pixel_format
            .name()
            .map_or_else(|| format!("{:#x}", g.pixel_format.0), str::to_owned);
        format!("{} x {}, {pf}", g.width, g.height)
    };
    if *found == expected {
        Ok(format!("answers {}", show(found)))
    } else {
        Err(format!(
            "answers {} but the calibration lists {}",
            show(found),
            show(&expected)
        ))
    }
}

fn integer(v: FeatureValue) -> Option<u32> {
    match v {
        FeatureValue::Integer(i) => u32::try_from(i).ok(),
        _ => None,
    }
}

fn enumeration(v: FeatureValue) -> Option<String> {
    match v {
        FeatureValue::Enumeration(s) => Some(s),
        _ => None,
    }
}

/// Applies `settings` through any [`CameraControl`] and reads the geometry.
pub fn arm_control<C: CameraControl>(
    control: &mut C,
    settings: &CameraSettings,
) -> Result<Geometry, String> {
    let set = |control: &mut C, f: Feature, v: FeatureValue| {
        control
            .set_feature(f, v.clone())
            .map_err(|e| format!("setting {f} to {v:?}: {e}"))
    };
    set(
        control,
        Feature::TriggerMode,
        FeatureValue::Enumeration("On".into()),
    )?;
    let source = if settings.hardware_trigger {
        "Line0"
    } else {
        "Software"
    };
    set(
        control,
        Feature::TriggerSource,
        FeatureValue::Enumeration(source.into()),
    )?;
    set(
        control,
        Feature::ExposureTime,
        FeatureValue::Float(settings.exposure_us),
    )?;
    set(
        control,
        Feature::Gain,
        FeatureValue::Float(settings.gain_db),
    )?;
    read_geometry(control)
}

/// A USB3 Vision camera (simulated or over rusb).
pub struct U3vRunner<C, S> {
    control: U3vControl<C>,
    stream: U3vStream<S>,
}

impl<C, S> std::fmt::Debug for U3vRunner<C, S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("U3vRunner").finish_non_exhaustive()
    }
}

impl<C: UsbControlPipe, S: UsbStreamPipe> U3vRunner<C, S> {
    /// Bootstraps the camera on `transport`; its stream refuses a
    /// RequiredPayloadSize above `max_payload_bytes`.
    pub fn open<T>(
        transport: T,
        buffer_count: usize,
        max_payload_bytes: u64,
    ) -> Result<Self, U3vError>
    where
        T: lightstage_drivers::u3v::UsbTransport<Control = C, Stream = S>,
    {
        let (control, stream) = U3vCamera::open(
            transport,
            U3vConfig {
                buffer_count,
                max_payload_bytes,
                ..U3vConfig::default()
            },
        )?;
        Ok(Self { control, stream })
    }
}

impl<C: UsbControlPipe + Send, S: UsbStreamPipe + Send> CameraRunner for U3vRunner<C, S> {
    fn arm(&mut self, settings: &CameraSettings) -> Result<Geometry, String> {
        arm_control(&mut self.control, settings)
    }

    fn start(&mut self) -> Result<(), String> {
        self.stream
            .start(&mut self.control)
            .map_err(|e| e.to_string())
    }

    fn next_frame(&mut self, timeout_ms: u32) -> Result<Option<Frame>, String> {
        match self.stream.next_frame(timeout_ms) {
            Ok(frame) => Ok(Some(frame)),
            Err(U3vError::FrameTimeout { .. }) => Ok(None),
            Err(e) => Err(e.to_string()),
        }
    }

    fn requeue(&mut self, frame: Frame) {
        self.stream.requeue(frame);
    }

    fn trigger_software(&mut self) -> Result<(), String> {
        self.control
            .execute(Feature::TriggerSoftware)
            .map_err(|e| e.to_string())
    }

    fn stop(&mut self) -> Result<(), String> {
        self.control
            .execute(Feature::AcquisitionStop)
            .map_err(|e| e.to_string())
    }

    fn stats(&self) -> StreamStats {
        self.stream.stats()
    }

    fn probe(&mut self) -> Result<Geometry, String> {
        probe_control(&mut self.control)
    }
}

/// GVSP packet size (SCPS, IP and UDP headers included) a take asks each
/// GigE camera for: jumbo frames, so the camera's interface needs an MTU
/// of at least this (`lightstage doctor` checks it).
pub const GIGE_PACKET_BYTES: u32 = 9000;
/// Kernel receive buffer a take asks for on each GigE stream socket; the
/// kernel caps it at `net.core.rmem_max` (`lightstage doctor` checks it).
pub const GIGE_RECV_BUFFER_BYTES: usize = 8 << 20;
/// The receive buffer `lightstage camera grab` asks for (one camera, any
/// packet size, with room for a slow reader).
pub const GRAB_RECV_BUFFER_BYTES: usize = 16 << 20;

/// A GigE Vision camera: GVCP control (with its heartbeat) and a GVSP
/// stream on the host's address towards it.
///
/// GVSP carries no trigger counter; block ids count exposures from
/// AcquisitionStart (1, 2, ...), so the runner reports `block_id - 1` as the
/// frame's trigger counter. A camera that misses an edge keeps counting
/// correctly by block id only if it also skips the exposure; the pipeline's
/// timestamp check catches the rest.
pub struct GigeRunner {
    camera: GigeCamera<UdpTransport>,
    stream: Option<GigeStream<UdpTransport, UdpTransport>>,
    heartbeat: Option<Heartbeat>,
    local: Ipv4Addr,
    peer: SocketAddr,
    buffers: usize,
    max_payload_bytes: u64,
    /// The last block's id and its place in this acquisition.
    last_block: Option<(u64, u64)>,
}

/// The largest standard (16-bit) GVSP block id; 0 is never used, so ids
/// run 1..=65535 and wrap to 1.
const MAX_STANDARD_BLOCK_ID: u64 = 0xFFFF;

/// A GigE frame's place in its acquisition, from its block id and the
/// last block's id and place: the first block received is place 0 (the
/// first trigger's), whatever its id (cameras need not restart their ids:
/// Aravis's fake camera starts at 65401), and each later block is as many
/// places on as its id is ids on. Standard ids wrap at 65,535 (12 min at
/// 90 fps), so the distance is taken on the ring 1..=65535; extended
/// (64-bit) ids are subtracted. A block more than half the ring behind the
/// last is stale: `None`. (A first trigger whose block is lost whole
/// shifts the take by one; the block-id gap counters cannot see it.)
fn block_place(last: Option<(u64, u64)>, id: u64) -> Option<u64> {
    let Some((last_id, last_place)) = last else {
        return Some(0);
    };
    if id > MAX_STANDARD_BLOCK_ID || last_id > MAX_STANDARD_BLOCK_ID {
        return (last_place + id).checked_sub(last_id);
    }
    // Forward distance on the ring 1..=65535.
    let ahead = (id + MAX_STANDARD_BLOCK_ID - last_id) % MAX_STANDARD_BLOCK_ID;
    (ahead < MAX_STANDARD_BLOCK_ID / 2).then_some(last_place + ahead)
}

impl std::fmt::Debug for GigeRunner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GigeRunner")
            .field("peer", &self.peer)
            .finish_non_exhaustive()
    }
}

impl GigeRunner {
    /// Opens the camera at `host` (GVCP port 3956) and takes control; its
    /// stream refuses a PayloadSize above `max_payload_bytes`.
    pub fn open(host: &str, buffers: usize, max_payload_bytes: u64) -> Result<Self, String> {
        let peer = (host, GVCP_PORT)
            .to_socket_addrs()
            .map_err(|e| format!("resolving `{host}`: {e}"))?
            .find(SocketAddr::is_ipv4)
            .ok_or_else(|| format!("`{host}` has no IPv4 address"))?;
        let probe = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).map_err(|e| e.to_string())?;
        probe.connect(peer).map_err(|e| e.to_string())?;
        let local = match probe.local_addr().map_err(|e| e.to_string())?.ip() {
            IpAddr::V4(ip) => ip,
            IpAddr::V6(ip) => return Err(format!("no IPv4 route to {peer} (local {ip})")),
        };
        let control = UdpTransport::bind(local, peer).map_err(|e| e.to_string())?;
        let camera = GigeCamera::open(control, GvcpConfig::default()).map_err(|e| e.to_string())?;
        Ok(Self {
            camera,
            stream: None,
            heartbeat: None,
            local,
            peer,
            buffers,
            max_payload_bytes,
            last_block: None,
        })
    }
}

/// A runner that goes away gives control of its camera back at once, so
/// the next opener (a take after a health probe, another host) is not
/// refused until the device's heartbeat timeout expires.
impl Drop for GigeRunner {
    fn drop(&mut self) {
        if let Some(h) = self.heartbeat.take() {
            h.stop();
        }
        let _ = self.camera.release();
    }
}

impl CameraRunner for GigeRunner {
    fn arm(&mut self, settings: &CameraSettings) -> Result<Geometry, String> {
        arm_control(&mut self.camera, settings)
    }

    fn start(&mut self) -> Result<(), String> {
        // A new acquisition: its first block is the first trigger's.
        self.last_block = None;
        let socket = UdpTransport::bind(self.local, self.peer).map_err(|e| e.to_string())?;
        // A deep socket buffer rides out scheduling gaps of the ingest thread.
        let _ = socket.set_recv_buffer(GIGE_RECV_BUFFER_BYTES);
        let port = socket.local_addr().map_err(|e| e.to_string())?.port();
        let stream = self
            .camera
            .open_stream(
                socket,
                self.local,
                port,
                StreamOptions {
                    packet_size: GIGE_PACKET_BYTES,
                    buffers: self.buffers,
                    max_payload_bytes: self.max_payload_bytes,
                    ..StreamOptions::default()
                },
            )
            .map_err(|e| e.to_string())?;
        self.stream = Some(stream);
        self.heartbeat = Some(self.camera.start_heartbeat().map_err(|e| e.to_string())?);
        self.camera
            .execute(Feature::AcquisitionStart)
            .map_err(|e| e.to_string())
    }

    fn next_frame(&mut self, timeout_ms: u32) -> Result<Option<Frame>, String> {
        let stream = self.stream.as_mut().ok_or("the stream is not started")?;
        match stream.next_frame(timeout_ms) {
            Ok(mut frame) => {
                // Without a trigger-counter chunk, the block's place in the
                // acquisition is its trigger (one frame per trigger).
                if frame.trigger_counter.is_none() && frame.block_id > 0 {
                    let place = block_place(self.last_block, frame.block_id);
                    if let Some(place) = place {
                        self.last_block = Some((frame.block_id, place));
                    }
                    frame.trigger_counter = place;
                }
                Ok(Some(frame))
            }
            Err(GigeError::FrameTimeout { .. }) => Ok(None),
            Err(e) => Err(e.to_string()),
        }
    }

    fn requeue(&mut self, frame: Frame) {
        if let Some(s) = self.stream.as_mut() {
            s.requeue(frame);
        }
    }

    fn trigger_software(&mut self) -> Result<(), String> {
        self.camera
            .execute(Feature::TriggerSoftware)
            .map_err(|e| e.to_string())
    }

    fn stop(&mut self) -> Result<(), String> {
        let result = self
            .camera
            .execute(Feature::AcquisitionStop)
            .map_err(|e| e.to_string());
        if let Some(h) = self.heartbeat.take() {
            h.stop();
        }
        result
    }

    fn stats(&self) -> StreamStats {
        self.stream.as_ref().map(|s| s.stats()).unwrap_or_default()
    }

    fn probe(&mut self) -> Result<Geometry, String> {
        probe_control(&mut self.camera)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn gige_block_ids_count_on_across_the_16_bit_wrap() {
        use super::block_place;
        // The first block is place 0, whatever its id.
        assert_eq!(block_place(None, 1), Some(0));
        assert_eq!(block_place(None, 65_401), Some(0));
        assert_eq!(block_place(Some((65_401, 0)), 65_535), Some(134));
        assert_eq!(block_place(Some((65_535, 134)), 1), Some(135));
        let mut last = None;
        let mut places = Vec::new();
        // 70,000 blocks: ids 1..=65535, then 1.. again (0 is skipped).
        for n in 0..70_000u64 {
            let id = n % 65_535 + 1;
            let place = block_place(last, id).unwrap();
            last = Some((id, place));
            places.push(place);
        }
        assert!(places.iter().enumerate().all(|(n, &p)| p == n as u64));
        // A lost block (id 5 after 3) skips its place.
        assert_eq!(block_place(Some((3, 2)), 5), Some(4));
        // Across the wrap with a loss: 65534 then 2 (65535 and 1 lost).
        assert_eq!(block_place(Some((65_534, 65_533)), 2), Some(65_536));
        // A duplicate keeps its place; a stale block is no place.
        assert_eq!(block_place(Some((10, 9)), 10), Some(9));
        assert_eq!(block_place(Some((40_000, 39_999)), 39_990), None);
        // Extended 64-bit ids are their own place.
        assert_eq!(block_place(Some((70_000, 69_999)), 70_001), Some(70_000));
    }
    use super::*;
    use lightstage_drivers::camera::PixelFormat;
    use lightstage_schemas::{DomeCalibration, SimDomeSpec};
    use lightstage_simulator::u3v_camera::{SimU3vCamera, SimU3vConfig};

    #[test]
    fn a_payload_larger_than_the_calibrated_geometry_is_refused_naming_the_limit() {
        let mut cam = DomeCalibration::simulated(&SimDomeSpec::default()).cameras[0].clone();
        (cam.width, cam.height) = (16, 8);
        let limit = max_payload_bytes(&cam);
        // BayerRG8: one byte a pixel.
        assert_eq!(limit, 16 * 8 + PAYLOAD_ALLOWANCE_BYTES);
        // The camera reports 1024 x 1024: 1 MiB per buffer for a 128-pixel
        // calibration.
        let device = SimU3vCamera::new(
            SimU3vConfig {
                width: 1024,
                height: 1024,
                pixel_format: PixelFormat::BAYER_RG8,
                ..SimU3vConfig::default()
            },
            None,
        );
        let mut runner = U3vRunner::open(device, 4, limit).unwrap();
        let settings = CameraSettings {
            exposure_us: 100.0,
            gain_db: 0.0,
            hardware_trigger: false,
        };
        runner.arm(&settings).unwrap();
        let err = runner.start().unwrap_err();
        assert!(err.contains("RequiredPayloadSize"), "{err}");
        assert!(err.contains(&format!("limit {limit}")), "{err}");
        // The same camera within its geometry streams.
        let device = SimU3vCamera::new(
            SimU3vConfig {
                width: 16,
                height: 8,
                ..SimU3vConfig::default()
            },
            None,
        );
        let mut runner = U3vRunner::open(device, 4, limit).unwrap();
        runner.arm(&settings).unwrap();
        runner.start().unwrap();
    }

    #[test]
    fn the_bound_cannot_overflow() {
        let mut cam = DomeCalibration::simulated(&SimDomeSpec::default()).cameras[0].clone();
        (cam.width, cam.height) = (u32::MAX, u32::MAX);
        cam.pixel_format = lightstage_schemas::PixelFormat::RGB8;
        assert_eq!(max_payload_bytes(&cam), u64::MAX);
    }
}
