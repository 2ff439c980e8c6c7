//! The dome's devices, opened once through the production drivers and
//! kept across takes: LED buses over serial ports (ptys for the simulated
//! dome), the sync generator over HID (the simulator's transport for
//! `--sim`), and a way to open each camera for a take.

use std::collections::BTreeMap;
use std::sync::Arc;

use lightstage_drivers::led::serial::SerialTransport;
use lightstage_drivers::led::{BusConfig, LedBus};
use lightstage_drivers::sync::SyncGenerator;
#[cfg(feature = "hid")]
use lightstage_drivers::sync::backend::HidBackend;
use lightstage_drivers::sync::{DriverOptions, HidTransport, HostClock, MonotonicClock};
use lightstage_drivers::uri::DeviceUri;
use lightstage_schemas::{Camera, DeviceHealth, DomeCalibration, HealthCheck};
use lightstage_simulator::dome::{SYNC_URI, SimDome};
use lightstage_simulator::faults::SimFaults;
use lightstage_simulator::render::service::RenderConfig;
use lightstage_simulator::u3v_camera::U3vFaults;

use super::CaptureError;
use super::camera_access::{CameraAccess, Reach};
#[cfg(feature = "usb")]
use super::cameras::U3vRunner;
use super::cameras::{CameraRunner, GigeRunner, max_payload_bytes};
use super::dmx::DmxOutputs;
use lightstage_simulator::gige_camera::{GigeBase, SimGigeConfig};

/// Memory all camera pools of a take may hold together.
pub const POOL_BUDGET_BYTES: u64 = 1 << 30;
/// Fewest and most buffers per camera stream: the frames that may be in
/// flight between a camera and the writers before its pool underruns.
pub const MIN_CAMERA_BUFFERS: usize = 4;
pub const MAX_CAMERA_BUFFERS: usize = 90;
/// Buffers a camera opened outside a take gets.
pub const CAMERA_BUFFERS: usize = 8;

/// Buffers per camera: as many as the budget allows, within the bounds
/// (90 is a second at 90 fps, so a writer may stall that long).
pub fn camera_buffers(cameras: usize, frame_bytes: u64) -> usize {
    let per_camera = POOL_BUDGET_BYTES / (cameras.max(1) as u64 * frame_bytes.max(1));
    (per_camera as usize).clamp(MIN_CAMERA_BUFFERS, MAX_CAMERA_BUFFERS)
}

/// The simulator's image formation for a rendered simulated dome.
fn sim_render_config(scale: f64, noise: bool, seed: u64) -> RenderConfig {
    let mut render = RenderConfig {
        scale,
        // The board threads record a latch when the scheduler runs them;
        // on a loaded host that can take far longer than the edge.
        latch_timeout_ms: 3_000,
        ..RenderConfig::default()
    };
    render.sensor.noise = noise;
    render.sensor.seed = seed;
    render
}

/// A sync generator's transport, or why it did not open.
type SyncOpened = Result<Box<dyn HidTransport + Send>, OpenFault>;

/// What [`Rig::open_common`] opens.
struct RigParts {
    label: String,
    calibration: DomeCalibration,
    scale: f64,
    bus_uris: BTreeMap<u16, String>,
    /// The sync generator's URI and its transport (or why it did not
    /// open); none for a software-timed rig.
    sync: Option<(SyncOpened, String)>,
    cameras: Reach,
    bus_config: BusConfig,
    sync_options: DriverOptions,
}

/// A dome opened for capture.
pub struct Rig {
    /// `sim` or the calibration file.
    pub label: String,
    /// The calibration as the cameras deliver (scaled for the simulator).
    pub calibration: DomeCalibration,
    /// Simulator resolution scale (1 for hardware).
    pub scale: f64,
    pub(crate) buses: Vec<LedBus<SerialTransport>>,
    pub(crate) bus_uris: BTreeMap<u16, String>,
    pub(crate) addresses: BTreeMap<u16, Vec<u8>>,
    /// The smallest ring any controller reported.
    pub(crate) ring_capacity: u16,
    pub(crate) sync: Option<SyncGenerator<Box<dyn HidTransport + Send>>>,
    /// None when the calibration names no sync generator.
    pub(crate) sync_uri: Option<String>,
    /// The DMX outputs of the lights with `dmx`, kept across takes (lent
    /// to a take's lights while it runs).
    pub(crate) dmx: Option<DmxOutputs>,
    dmx_urls: Vec<String>,
    /// How the cameras are reached (opened for a take, probed for health).
    access: CameraAccess,
    /// Why each configured bus that is not open is not (kept until it
    /// opens again); a bus in neither `buses` nor here is lent to a take.
    bus_faults: BTreeMap<u16, DeviceHealth>,
    /// Why the sync generator is not open, when it is not.
    sync_fault: Option<DeviceHealth>,
    bus_config: BusConfig,
    sync_options: DriverOptions,
    /// The capture nodes of `calibration.devices.nodes`, when it has any:
    /// this rig is then their controller.
    pub nodes: Option<super::remote::NodeLink>,
}

impl std::fmt::Debug for Rig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Rig")
            .field("label", &self.label)
            .field("buses", &self.bus_uris)
            .field("sync", &self.sync_uri)
            .finish_non_exhaustive()
    }
}

/// `cam` at `scale` of its native resolution, K scaled by the ratio of the
/// rounded sizes (the simulator's renderer uses the same rule).
pub fn scaled_camera(cam: &Camera, scale: f64) -> Camera {
    let width = ((f64::from(cam.width) * scale).round() as u32).max(1);
    let height = ((f64::from(cam.height) * scale).round() as u32).max(1);
    let sx = f64::from(width) / f64::from(cam.width);
    let sy = f64::from(height) / f64::from(cam.height);
    let mut k = cam.k;
    for v in &mut k[0] {
        *v *= sx;
    }
    for v in &mut k[1] {
        *v *= sy;
    }
    Camera {
        width,
        height,
        k,
        ..cam.clone()
    }
}

impl Rig {
    /// Starts the simulated dome in real time and opens every device
    /// through the production drivers. Its cameras send test images that
    /// carry their trigger index.
    pub fn open_sim(dome: &DomeCalibration, scale: f64, baud: u32) -> Result<Self, CaptureError> {
        Self::open_sim_with(dome, scale, baud, None, &SimFaults::default())
    }

    /// [`Rig::open_sim`] with a stepped sync generator: once a take has
    /// started, its pulses fire only when the caller steps the simulator's
    /// sync handle (`rig.sim()`, then `sync.step(n)`), so a long take runs
    /// without waiting on the wall clock.
    pub fn open_sim_stepped(
        dome: &DomeCalibration,
        scale: f64,
        baud: u32,
    ) -> Result<Self, CaptureError> {
        Self::open_sim_paced(dome, scale, baud, None, &SimFaults::default(), true)
    }

    /// [`Rig::open_sim`] (or, with `render`, [`Rig::open_sim_rendered`])
    /// with the simulated devices faulted as `faults` says (`--sim-fault`).
    pub fn open_sim_with_faults(
        dome: &DomeCalibration,
        scale: f64,
        baud: u32,
        render: Option<(bool, u64)>,
        faults: &SimFaults,
    ) -> Result<Self, CaptureError> {
        let render = render.map(|(noise, seed)| sim_render_config(scale, noise, seed));
        Self::open_sim_paced(dome, scale, baud, render, faults, false)
    }

    /// [`Rig::open_sim`] with cameras that render what the LED controllers
    /// latched (the simulator's image formation), with or without sensor
    /// noise (seeded by `seed`, per camera and trigger).
    pub fn open_sim_rendered(
        dome: &DomeCalibration,
        scale: f64,
        baud: u32,
        noise: bool,
        seed: u64,
    ) -> Result<Self, CaptureError> {
        let render = sim_render_config(scale, noise, seed);
        Self::open_sim_with(dome, scale, baud, Some(render), &SimFaults::default())
    }

    fn open_sim_with(
        dome: &DomeCalibration,
        scale: f64,
        baud: u32,
        render: Option<RenderConfig>,
        faults: &SimFaults,
    ) -> Result<Self, CaptureError> {
        Self::open_sim_paced(dome, scale, baud, render, faults, false)
    }

    /// `stepped` only without `render` or `faults` (the tests that step a
    /// take need neither).
    fn open_sim_paced(
        dome: &DomeCalibration,
        scale: f64,
        baud: u32,
        render: Option<RenderConfig>,
        faults: &SimFaults,
        stepped: bool,
    ) -> Result<Self, CaptureError> {
        if !(scale.is_finite() && scale > 0.0 && scale <= 1.0) {
            return Err(CaptureError::Invalid {
                field: "scale".into(),
                limit: "0 < scale <= 1".into(),
                message: format!("scale {scale} is out of range"),
            });
        }
        let started = match render {
            None if stepped => SimDome::start_stepped(dome, baud),
            None => SimDome::start_with_faults(dome, baud, faults),
            Some(render) => SimDome::start_rendered_with_faults(dome, baud, render, faults),
        };
        let mut sim = started.map_err(|e| CaptureError::Device {
            device: "simulator".into(),
            message: format!("starting the simulated dome: {e}"),
        })?;
        let bus_uris: BTreeMap<u16, String> = sim
            .devices()
            .into_iter()
            .filter(|d| d.kind == "led_bus")
            .map(|d| (d.id as u16, d.uri))
            .collect();
        // A calibration that names its devices but no sync generator is
        // simulated as it is: software-timed.
        let has_sync = dome.devices.as_ref().is_none_or(|d| d.sync.is_some());
        let sync = if has_sync {
            Some((open_sim_sync(&mut sim), SYNC_URI.to_owned()))
        } else {
            None
        };
        let mut calibration = dome.clone();
        calibration.cameras = dome
            .cameras
            .iter()
            .map(|c| scaled_camera(c, scale))
            .collect();
        sim_output_urls(&sim, &mut calibration);
        let rig = Self::open_common(RigParts {
            label: "sim".into(),
            calibration,
            scale,
            bus_uris,
            sync,
            cameras: Reach::Sim(Arc::new(std::sync::Mutex::new(sim))),
            // The simulated controllers are threads sharing the host's CPU
            // with the pipeline: give them the scheduler's slack, not the
            // microseconds an RS-485 controller needs.
            bus_config: BusConfig {
                reply_timeout_ms: 250,
                retries: 3,
            },
            sync_options: if stepped {
                // A stepped generator is silent between the caller's steps
                // for as long as the caller likes: host time says nothing
                // about a stall, so the watchdog never calls one.
                DriverOptions {
                    stall_after_periods: u64::MAX,
                    ..DriverOptions::default()
                }
            } else {
                DriverOptions::default()
            },
        })?;
        rig.require_all()?;
        Ok(rig)
    }

    /// Opens a real rig from the calibration's `devices`; every device
    /// must answer (a one-shot capture needs them all).
    pub fn open_hardware(dome: &DomeCalibration, label: String) -> Result<Self, CaptureError> {
        let rig = Self::open_hardware_tolerant(dome, label)?;
        rig.require_all()?;
        Ok(rig)
    }

    /// Opens a real rig from the calibration's `devices` with whatever is
    /// there: a bus or sync generator that does not open is kept as a
    /// fault ([`Rig::bus_health`] reports it) and tried again by
    /// [`Rig::reconnect`]. Only a calibration that cannot describe a rig is
    /// an error.
    pub fn open_hardware_tolerant(
        dome: &DomeCalibration,
        label: String,
    ) -> Result<Self, CaptureError> {
        let devices = dome.devices.clone().ok_or_else(|| CaptureError::Invalid {
            field: "devices".into(),
            limit: "required for a real dome".into(),
            message: "the calibration names no sync generator or LED bus ports".into(),
        })?;
        // Without a sync generator the rig is software-timed.
        let sync = match devices.sync.clone() {
            Some(sync_uri) => {
                let uri: DeviceUri = sync_uri.parse().map_err(|e| CaptureError::Invalid {
                    field: "devices.sync".into(),
                    limit: "a hid:// URI".into(),
                    message: format!("{e}"),
                })?;
                Some((open_hid(&uri), sync_uri))
            }
            None => None,
        };
        Self::open_common(RigParts {
            label,
            calibration: dome.clone(),
            scale: 1.0,
            bus_uris: devices.led_buses,
            sync,
            cameras: Reach::Hardware,
            bus_config: BusConfig::default(),
            sync_options: DriverOptions::default(),
        })
    }

    fn open_common(parts: RigParts) -> Result<Self, CaptureError> {
        let RigParts {
            label,
            calibration,
            scale,
            bus_uris,
            sync,
            cameras,
            bus_config,
            sync_options,
        } = parts;
        let splitter = lightstage_drivers::led::BusSplitter::new(&calibration).map_err(|e| {
            CaptureError::Plan {
                field: None,
                message: e.to_string(),
            }
        })?;
        let addresses: BTreeMap<u16, Vec<u8>> = splitter
            .buses()
            .into_iter()
            .map(|bus| (bus, splitter.addresses(bus).to_vec()))
            .collect();
        let dmx = open_dmx(&calibration)?;
        let dmx_urls = dmx.as_ref().map_or_else(Vec::new, |d| {
            d.stats().into_iter().map(|(url, _)| url).collect()
        });
        let mut rig = Self {
            label,
            calibration,
            scale,
            buses: Vec::new(),
            bus_uris,
            addresses,
            ring_capacity: u16::MAX,
            sync: None,
            sync_uri: sync.as_ref().map(|(_, uri)| uri.clone()),
            dmx,
            dmx_urls,
            access: CameraAccess::new(cameras),
            nodes: None,
            bus_faults: BTreeMap::new(),
            sync_fault: None,
            bus_config,
            sync_options,
        };
        let buses: Vec<u16> = rig.addresses.keys().copied().collect();
        for bus in buses {
            rig.open_bus(bus);
        }
        if let Some((transport, _)) = sync {
            rig.start_sync(transport);
        }
        Ok(rig)
    }

    /// The first device that did not open, as an error: for the callers
    /// that need every device (a one-shot capture, the simulator).
    pub fn require_all(&self) -> Result<(), CaptureError> {
        let first = self.bus_faults.values().next().or(self.sync_fault.as_ref());
        match first {
            None => Ok(()),
            Some(d) => Err(CaptureError::Device {
                device: match d.kind.as_str() {
                    "led_bus" => format!("led bus {} ({})", d.id, d.uri),
                    _ => d.uri.clone(),
                },
                message: d.detail.clone(),
            }),
        }
    }

    /// Opens bus `bus` by its URI (re-resolving a by-id symlink) and finds
    /// its controllers: on success it joins `buses`, else its fault is
    /// kept. Returns what was found.
    fn open_bus(&mut self, bus: u16) -> DeviceHealth {
        let uri = self.bus_uris.get(&bus).cloned().unwrap_or_default();
        let wanted = self.addresses.get(&bus).cloned().unwrap_or_default();
        let now = lightstage_take::unix_now_ns();
        let id = u32::from(bus);
        let found = if uri.is_empty() {
            Err(OpenFault::Error("no port is configured for it".into()))
        } else {
            open_led_bus(bus, &uri, &wanted, self.bus_config)
        };
        match found {
            Ok((led, ring)) => {
                self.ring_capacity = self.ring_capacity.min(ring);
                self.buses.retain(|b| b.bus() != bus);
                self.buses.push(led);
                self.buses.sort_by_key(|b| b.bus());
                self.bus_faults.remove(&bus);
                DeviceHealth::probed(
                    "led_bus",
                    id,
                    &uri,
                    Ok(format!("{} controllers answer", wanted.len())),
                    now,
                )
            }
            Err(fault) => {
                let health = fault.health("led_bus", id, &uri, now);
                self.bus_faults.insert(bus, health.clone());
                health
            }
        }
    }

    /// Starts the sync generator on `transport` and reads its status, or
    /// keeps why it is not there.
    fn start_sync(&mut self, transport: SyncOpened) {
        let uri = self.sync_uri.clone().unwrap_or_default();
        let now = lightstage_take::unix_now_ns();
        let opened = transport.and_then(|t| {
            let host_clock: Arc<dyn HostClock> = Arc::new(MonotonicClock::new());
            let mut sync = SyncGenerator::new(t, host_clock, self.sync_options);
            sync.status()
                .map(|_| sync)
                .map_err(|e| OpenFault::Error(e.to_string()))
        });
        match opened {
            Ok(sync) => {
                self.sync = Some(sync);
                self.sync_fault = None;
            }
            Err(fault) => {
                self.sync = None;
                self.sync_fault = Some(fault.health("sync", 0, &uri, now));
            }
        }
    }

    /// Opens the sync generator again: re-enumerates the HID devices (or
    /// the simulator's) for its URI.
    fn reopen_sync(&mut self) {
        let Some(uri) = self.sync_uri.clone() else {
            return;
        };
        // Dropping the old generator first closes its device handle.
        self.sync = None;
        let transport = match &self.access.reach {
            Reach::Sim(sim) => open_sim_sync(&mut sim.lock().unwrap_or_else(|p| p.into_inner())),
            Reach::Hardware => match uri.parse::<DeviceUri>() {
                Ok(parsed) => open_hid(&parsed),
                Err(e) => Err(OpenFault::Error(e.to_string())),
            },
        };
        self.start_sync(transport);
    }

    /// Tries again to open the rig's devices in `keys` (`led_bus` and
    /// `sync` entries; others are ignored) that are not open, and returns
    /// what each attempt found. Only devices the rig holds itself are
    /// touched, so a rig lent to a take is never reached here.
    pub fn reconnect(&mut self, keys: &[(String, u32)]) -> Vec<DeviceHealth> {
        let mut out = Vec::new();
        for (kind, id) in keys {
            match kind.as_str() {
                "led_bus" => {
                    let Ok(bus) = u16::try_from(*id) else {
                        continue;
                    };
                    if self.bus_faults.contains_key(&bus) {
                        out.push(self.open_bus(bus));
                    }
                }
                "sync" if self.sync.is_none() && self.sync_uri.is_some() => {
                    self.reopen_sync();
                    out.extend(self.sync_health());
                }
                _ => {}
            }
        }
        out
    }

    /// Why every take on this rig is software-timed, if it must be: no
    /// sync generator, or lights on DMX outputs (they latch on their sync
    /// packet, not on a trigger line).
    pub fn software_timed_because(&self) -> Option<&'static str> {
        if self.sync_uri.is_none() {
            Some("the calibration names no sync generator")
        } else if !self.dmx_urls.is_empty() {
            Some("DMX outputs latch on their sync packet, not on a trigger line")
        } else {
            None
        }
    }

    /// The simulated dome, when this rig is one: tests reach its ground
    /// truth (the latched log) and inject faults through it.
    pub fn sim(&self) -> Option<Arc<std::sync::Mutex<SimDome>>> {
        match &self.access.reach {
            Reach::Sim(sim) => Some(Arc::clone(sim)),
            Reach::Hardware => None,
        }
    }

    /// Before a take on a rendered simulated dome: renders each camera's
    /// image of every light set of the plan's first cycle into the render
    /// service's cache (exact: the cache holds what a frame would render),
    /// so the cameras keep up from the first trigger. Returns the sets.
    pub fn warm_render_cache(&self, plan: &lightstage_patterns::Plan, cameras: &[u32]) -> usize {
        let Some(sim) = self.sim() else {
            return 0;
        };
        let Some(service) = sim
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .render_service()
            .cloned()
        else {
            return 0;
        };
        let mut sets: Vec<Vec<(u32, u16)>> = plan
            .steps()
            .take(plan.cycle_frames() as usize)
            .map(|step| {
                let mut lit: Vec<(u32, u16)> = step
                    .lights
                    .iter()
                    .zip(&step.levels)
                    .map(|(l, v)| (*l, lightstage_drivers::led::protocol::level_code(*v)))
                    .filter(|(_, code)| *code > 0)
                    .collect();
                lit.sort_unstable();
                lit
            })
            .collect();
        sets.sort();
        sets.dedup();
        let formats: Vec<(u32, lightstage_schemas::PixelFormat)> = cameras
            .iter()
            .filter_map(|id| self.calibration.camera(*id).map(|c| (*id, c.pixel_format)))
            .collect();
        let next = std::sync::atomic::AtomicUsize::new(0);
        let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
        std::thread::scope(|scope| {
            for _ in 0..threads {
                scope.spawn(|| {
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some((cam, format)) = formats.get(k / sets.len().max(1)) else {
                            return;
                        };
                        let set = &sets[k % sets.len().max(1)];
                        let _ = service.plane(*cam, *format, set, 0);
                    }
                });
            }
        });
        sets.len()
    }

    /// Exposes the simulated dome's cameras as GigE Vision devices on
    /// loopback (camera `i` at `base + i + 1`, port 3956, at the
    /// calibration's size) and captures from them through the GigE driver
    /// instead of USB3 Vision.
    pub fn use_sim_gige(&mut self, base: GigeBase) -> Result<(), CaptureError> {
        let Some(sim) = self.sim() else {
            return Err(CaptureError::Invalid {
                field: "gige".into(),
                limit: "the simulated dome".into(),
                message: "only a simulated dome exposes its cameras on loopback".into(),
            });
        };
        let first = self.calibration.cameras.first().cloned();
        let mut sim = sim.lock().unwrap_or_else(|p| p.into_inner());
        let mut template = SimGigeConfig::default();
        if let Some(c) = first {
            template.sensor_width = c.width;
            template.sensor_height = c.height;
            template.width = c.width;
            template.height = c.height;
            template.pixel_format =
                lightstage_drivers::camera::PixelFormat(c.pixel_format.pfnc_code());
        }
        sim.expose_gige_at(&template, base)
            .map_err(|e| CaptureError::Device {
                device: "simulator".into(),
                message: format!("exposing the cameras on loopback: {e}"),
            })?;
        self.access.gige_uris = Arc::new(
            sim.devices()
                .into_iter()
                .filter(|d| d.kind == "camera" && d.uri.starts_with("gige://"))
                .map(|d| (d.id, d.uri))
                .collect(),
        );
        Ok(())
    }

    /// The calibration as a capture node needs it: each camera's `uri` is
    /// how the node reaches it (the simulated cameras' `gige://` loopback
    /// addresses when they are exposed over GigE).
    pub fn node_calibration(&self) -> DomeCalibration {
        let mut dome = self.calibration.clone();
        for cam in &mut dome.cameras {
            if let Some(uri) = self.access.gige_uris.get(&cam.id) {
                cam.uri = uri.clone();
            }
        }
        dome
    }

    /// Makes this rig the controller of `nodes` (name to its URL and camera
    /// ids): the calibration gets `devices.nodes` (schema version 2; a
    /// simulated dome's devices are its own ptys and sync URI).
    pub fn set_nodes(
        &mut self,
        nodes: BTreeMap<String, lightstage_schemas::NodeAssignment>,
        link: super::remote::NodeLink,
    ) -> Result<(), CaptureError> {
        let devices =
            self.calibration
                .devices
                .get_or_insert_with(|| lightstage_schemas::DomeDevices {
                    sync: self.sync_uri.clone(),
                    led_outputs: Vec::new(),
                    led_buses: self.bus_uris.clone(),
                    nodes: BTreeMap::new(),
                });
        devices.nodes = nodes;
        self.calibration.schema_version = self.calibration.schema_version.max(2);
        self.calibration
            .validate()
            .map_err(|e| CaptureError::Invalid {
                field: e.field.clone(),
                limit: e.expected.clone(),
                message: e.to_string(),
            })?;
        self.nodes = Some(link);
        Ok(())
    }

    /// Faults the simulated cameras get when next opened (by camera id).
    pub fn set_sim_camera_faults(&mut self, faults: BTreeMap<u32, U3vFaults>) {
        self.access.sim_camera_faults = Arc::new(faults);
    }

    /// Opens camera `id` for a take.
    pub fn open_camera(
        &self,
        id: u32,
        buffers: usize,
    ) -> Result<Box<dyn CameraRunner>, CaptureError> {
        let cam = self
            .calibration
            .camera(id)
            .ok_or_else(|| CaptureError::Invalid {
                field: "cameras".into(),
                limit: "ids of the dome's cameras".into(),
                message: format!("camera {id} is not in the calibration"),
            })?;
        self.access.open(cam, buffers)
    }

    /// How this rig's cameras are reached, for probing them while a take
    /// holds the rig.
    pub fn camera_access(&self) -> CameraAccess {
        self.access.clone()
    }

    /// Every device of the rig and whether it answers now: the buses,
    /// outputs and sync generator ([`Rig::bus_health`]), then the cameras
    /// this host reaches itself, each probed.
    pub fn health(&mut self) -> Vec<DeviceHealth> {
        let mut out = self.bus_health();
        out.extend(self.local_cameras().iter().map(|c| self.access.probe(c)));
        out
    }

    /// The buses, DMX outputs and sync generator: (kind, id, URI).
    pub fn device_uris(&self) -> Vec<(&'static str, u32, String)> {
        let mut out: Vec<(&'static str, u32, String)> = self
            .bus_uris
            .iter()
            .map(|(bus, uri)| ("led_bus", u32::from(*bus), uri.clone()))
            .collect();
        out.extend(
            self.dmx_urls
                .iter()
                .enumerate()
                .map(|(k, url)| ("led_output", k as u32, url.clone())),
        );
        out.extend(self.sync_uri.iter().map(|uri| ("sync", 0, uri.clone())));
        out
    }

    /// The cameras this host reaches itself: all but those a capture node
    /// ingests.
    pub fn local_cameras(&self) -> Vec<Camera> {
        let remote = super::remote::remote_cameras(&self.calibration);
        self.calibration
            .cameras
            .iter()
            .filter(|c| !remote.contains_key(&c.id))
            .cloned()
            .collect()
    }

    /// The LED buses (a telemetry read of each bus's first controller),
    /// the DMX outputs and the sync generator (a status read). A bus or
    /// generator whose read fails is closed and opened again at once (a
    /// port that went away is then `missing`, and one whose new device is
    /// behind the same path is found again); one not open is reported as
    /// its fault says. Devices lent to a running take are reported busy.
    pub fn bus_health(&mut self) -> Vec<DeviceHealth> {
        let mut out = Vec::new();
        let buses: Vec<(u16, String)> =
            self.bus_uris.iter().map(|(b, u)| (*b, u.clone())).collect();
        for (bus, uri) in buses {
            out.push(self.one_bus_health(bus, &uri));
        }
        for (k, url) in self.dmx_urls.iter().enumerate() {
            // UDP to a DMX node has no answer to wait for.
            out.push(match &self.dmx {
                None => busy("led_output", k as u32, url, "playing a take"),
                Some(d) => DeviceHealth::known(
                    "led_output",
                    k as u32,
                    url,
                    HealthCheck::NotCheckable,
                    true,
                    format!(
                        "{} datagrams sent so far; UDP has no answer to check",
                        d.stats()[k].1.data_packets
                    ),
                ),
            });
        }
        if self.sync.is_some()
            && let Some(Err(_)) = self.sync_status()
        {
            self.reopen_sync();
        }
        out.extend(self.sync_health());
        out
    }

    fn one_bus_health(&mut self, bus: u16, uri: &str) -> DeviceHealth {
        let id = u32::from(bus);
        if let Some(fault) = self.bus_faults.get(&bus) {
            return fault.clone();
        }
        let first = self.addresses.get(&bus).and_then(|a| a.first()).copied();
        let Some(led) = self.buses.iter_mut().find(|b| b.bus() == bus) else {
            return busy("led_bus", id, uri, "streaming a take");
        };
        let answer = match first.map(|a| led.status(a)) {
            Some(Ok(t)) => Ok(format!("controller telemetry {t:?}")),
            Some(Err(e)) => Err(e.to_string()),
            None => Err("no controllers".into()),
        };
        match answer {
            Ok(text) => {
                DeviceHealth::probed("led_bus", id, uri, Ok(text), lightstage_take::unix_now_ns())
            }
            Err(read) => {
                // Closed and opened again: the port may be gone, or back
                // under a new device node behind the same path.
                self.buses.retain(|b| b.bus() != bus);
                let mut again = self.open_bus(bus);
                if again.ok {
                    again.detail = format!("reopened after a failed read ({read})");
                }
                again
            }
        }
    }

    fn sync_status(&mut self) -> Option<Result<String, String>> {
        self.sync.as_mut().map(|sync| {
            sync.status()
                .map(|s| format!("{:?}, pulse counter {}", s.state, s.pulse_counter))
                .map_err(|e| e.to_string())
        })
    }

    /// The sync generator's entry: a status read when it is open, its
    /// fault when it is not, busy when a take has it.
    fn sync_health(&mut self) -> Option<DeviceHealth> {
        let uri = self.sync_uri.clone()?;
        if let Some(fault) = &self.sync_fault {
            return Some(fault.clone());
        }
        Some(match self.sync_status() {
            None => busy("sync", 0, &uri, "running a take"),
            Some(answer) => {
                DeviceHealth::probed("sync", 0, &uri, answer, lightstage_take::unix_now_ns())
            }
        })
    }
}

/// Why a device of the rig did not open.
#[derive(Debug, Clone)]
pub(crate) enum OpenFault {
    /// Nothing is there (no port at the path, no HID device).
    Missing(String),
    /// Something is there and answers wrongly, or not at all.
    Error(String),
}

impl OpenFault {
    fn health(&self, kind: &str, id: u32, uri: &str, now_ns: u64) -> DeviceHealth {
        match self {
            Self::Missing(m) => DeviceHealth::missing(kind, id, uri, m.clone(), now_ns),
            Self::Error(m) => DeviceHealth::probed(kind, id, uri, Err(m.clone()), now_ns),
        }
    }
}

/// Opens bus `bus` at `uri_text` and identifies its controllers `wanted`:
/// the first one is asked alone first, so a port where nothing answers
/// costs one controller's timeouts, not every controller's. Returns the
/// bus and the smallest ring its controllers report.
fn open_led_bus(
    bus: u16,
    uri_text: &str,
    wanted: &[u8],
    config: BusConfig,
) -> Result<(LedBus<SerialTransport>, u16), OpenFault> {
    use lightstage_drivers::led::serial::SerialOpenError;
    let uri: DeviceUri = uri_text
        .parse()
        .map_err(|e| OpenFault::Error(format!("{e}")))?;
    let transport = SerialTransport::open_uri(&uri).map_err(|e| match e {
        SerialOpenError::NotFound { .. } => OpenFault::Missing(e.to_string()),
        other => OpenFault::Error(other.to_string()),
    })?;
    let mut led = LedBus::new(bus, transport, config);
    let mut found = Vec::new();
    if let Some(first) = wanted.first() {
        let id = led
            .identify(*first)
            .map_err(|e| OpenFault::Error(format!("controller {first}: {e}")))?;
        found.push((*first, id));
    }
    found.extend(
        led.discover(wanted.iter().skip(1).copied())
            .map_err(|e| OpenFault::Error(e.to_string()))?,
    );
    if let Some(missing) = wanted.iter().find(|a| !found.iter().any(|(f, _)| f == *a)) {
        return Err(OpenFault::Error(format!(
            "controller {missing} does not answer"
        )));
    }
    let ring = found
        .iter()
        .map(|(_, id)| id.ring_capacity)
        .min()
        .unwrap_or(u16::MAX);
    if ring < 4 {
        return Err(OpenFault::Error(format!(
            "a ring of {ring} steps is too small to stream"
        )));
    }
    Ok((led, ring))
}

fn busy(kind: &str, id: u32, uri: &str, detail: &str) -> DeviceHealth {
    DeviceHealth::known(kind, id, uri, HealthCheck::Busy, true, detail.into())
}

/// The simulated dome's sync generator through its HID transport; an
/// unplugged one is missing.
fn open_sim_sync(sim: &mut SimDome) -> SyncOpened {
    let uri: DeviceUri = SYNC_URI
        .parse()
        .map_err(|e| OpenFault::Error(format!("{e}")))?;
    match sim.open_sync(&uri) {
        Ok(transport) => Ok(Box::new(transport)),
        Err(e @ lightstage_simulator::dome::SimDomeError::Unplugged { .. }) => {
            Err(OpenFault::Missing(e.to_string()))
        }
        Err(e) => Err(OpenFault::Error(e.to_string())),
    }
}

/// The simulated DMX outputs are fixtures on loopback ports: the rig's
/// calibration names them there, as it names the simulated buses' ptys.
fn sim_output_urls(sim: &SimDome, calibration: &mut DomeCalibration) {
    let Some(devices) = calibration.devices.as_mut() else {
        return;
    };
    for d in sim.devices().into_iter().filter(|d| d.kind == "led_output") {
        if let Some(o) = devices.led_outputs.get_mut(d.id as usize) {
            o.url = d.uri;
        }
    }
}

/// The DMX outputs of `calibration`'s lights with `dmx`, if it has any.
fn open_dmx(calibration: &DomeCalibration) -> Result<Option<DmxOutputs>, CaptureError> {
    let patched: Vec<u32> = calibration
        .lights
        .iter()
        .filter(|l| l.dmx.is_some())
        .map(|l| l.id)
        .collect();
    if patched.is_empty() {
        return Ok(None);
    }
    DmxOutputs::open(calibration, &patched).map(Some)
}

/// Opens a camera by its calibration `uri` (`gige://` or `u3v://`), as a
/// capture node reaches its cameras.
pub fn open_camera_by_uri(
    cam: &Camera,
    buffers: usize,
) -> Result<Box<dyn CameraRunner>, CaptureError> {
    let device = |message: String| CaptureError::Device {
        device: format!("camera {} ({})", cam.id, cam.uri),
        message,
    };
    let uri: DeviceUri = cam.uri.parse().map_err(|e| device(format!("{e}")))?;
    open_hardware_camera(&uri, buffers, max_payload_bytes(cam)).map_err(device)
}

#[cfg(feature = "usb")]
pub(crate) fn open_hardware_camera(
    uri: &DeviceUri,
    buffers: usize,
    max_payload: u64,
) -> Result<Box<dyn CameraRunner>, String> {
    use lightstage_drivers::u3v::backend::RusbTransport;
    match uri {
        DeviceUri::U3v { .. } => {
            let transport = RusbTransport::open_uri(uri).map_err(|e| e.to_string())?;
            let runner =
                U3vRunner::open(transport, buffers, max_payload).map_err(|e| e.to_string())?;
            Ok(Box::new(runner))
        }
        DeviceUri::Gige { host } => {
            let runner = GigeRunner::open(host, buffers, max_payload)?;
            Ok(Box::new(runner))
        }
        other => Err(format!("`{other}`: not a camera URI (u3v:// or gige://)")),
    }
}

#[cfg(not(feature = "usb"))]
pub(crate) fn open_hardware_camera(
    uri: &DeviceUri,
    buffers: usize,
    max_payload: u64,
) -> Result<Box<dyn CameraRunner>, String> {
    match uri {
        DeviceUri::Gige { host } => Ok(Box::new(GigeRunner::open(host, buffers, max_payload)?)),
        other => Err(format!("`{other}`: this build has no USB support")),
    }
}

/// Opens the sync generator by its URI: no matching device is missing;
/// one that matches and will not open is an error.
#[cfg(feature = "hid")]
fn open_hid(uri: &DeviceUri) -> SyncOpened {
    HidBackend::open(uri)
        .map(|b| Box::new(b) as Box<dyn HidTransport + Send>)
        .map_err(|e| match e {
            lightstage_drivers::sync::SyncError::DeviceNotFound { .. } => {
                OpenFault::Missing(e.to_string())
            }
            other => OpenFault::Error(other.to_string()),
        })
}

#[cfg(not(feature = "hid"))]
fn open_hid(uri: &DeviceUri) -> SyncOpened {
    Err(OpenFault::Error(format!(
        "`{uri}`: this build has no HID support"
    )))
}
