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
use super::cameras::{CameraRunner, GigeRunner, U3vRunner, max_payload_bytes};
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

/// What [`Rig::open_common`] opens.
struct RigParts {
    label: String,
    calibration: DomeCalibration,
    scale: f64,
    bus_uris: BTreeMap<u16, String>,
    /// The sync generator and its URI; none for a software-timed rig.
    sync: Option<(Box<dyn HidTransport + Send>, String)>,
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
            Some((open_sim_sync(&mut sim)?, SYNC_URI.to_owned()))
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
        Self::open_common(RigParts {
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
        })
    }

    /// Opens a real rig from the calibration's `devices`.
    pub fn open_hardware(dome: &DomeCalibration, label: String) -> Result<Self, CaptureError> {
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
                let transport = open_hid(&uri).map_err(|message| CaptureError::Device {
                    device: sync_uri.clone(),
                    message,
                })?;
                Some((transport, sync_uri))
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
        let mut buses = Vec::new();
        let mut addresses = BTreeMap::new();
        let mut ring_capacity = u16::MAX;
        for bus in splitter.buses() {
            let uri_text = bus_uris.get(&bus).ok_or_else(|| CaptureError::Device {
                device: format!("led bus {bus}"),
                message: "no port is configured for it".into(),
            })?;
            let device = |message: String| CaptureError::Device {
                device: format!("led bus {bus} ({uri_text})"),
                message,
            };
            let uri: DeviceUri = uri_text.parse().map_err(|e| device(format!("{e}")))?;
            let transport = SerialTransport::open_uri(&uri).map_err(|e| device(e.to_string()))?;
            let mut led = LedBus::new(bus, transport, bus_config);
            let wanted = splitter.addresses(bus).to_vec();
            let found = led
                .discover(wanted.iter().copied())
                .map_err(|e| device(e.to_string()))?;
            if let Some(missing) = wanted.iter().find(|a| !found.iter().any(|(f, _)| f == *a)) {
                return Err(device(format!("controller {missing} does not answer")));
            }
            for (_, id) in &found {
                ring_capacity = ring_capacity.min(id.ring_capacity);
            }
            addresses.insert(bus, wanted);
            buses.push(led);
        }
        if ring_capacity < 4 {
            return Err(CaptureError::Device {
                device: "led controllers".into(),
                message: format!("a ring of {ring_capacity} steps is too small to stream"),
            });
        }
        let (sync, sync_uri) = match sync {
            Some((transport, uri)) => {
                let host_clock: Arc<dyn HostClock> = Arc::new(MonotonicClock::new());
                let mut sync = SyncGenerator::new(transport, host_clock, sync_options);
                sync.status().map_err(|e| CaptureError::Device {
                    device: uri.clone(),
                    message: e.to_string(),
                })?;
                (Some(sync), Some(uri))
            }
            None => (None, None),
        };
        let dmx = open_dmx(&calibration)?;
        let dmx_urls = dmx.as_ref().map_or_else(Vec::new, |d| {
            d.stats().into_iter().map(|(url, _)| url).collect()
        });
        Ok(Self {
            label,
            calibration,
            scale,
            buses,
            bus_uris,
            addresses,
            ring_capacity,
            sync,
            sync_uri,
            dmx,
            dmx_urls,
            access: CameraAccess::new(cameras),
            nodes: None,
        })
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
    /// the DMX outputs and the sync generator (a status read). Devices lent
    /// to a running take are reported busy.
    pub fn bus_health(&mut self) -> Vec<DeviceHealth> {
        let mut out = Vec::new();
        for (bus, uri) in &self.bus_uris {
            let led = self.buses.iter_mut().find(|b| b.bus() == *bus);
            let id = u32::from(*bus);
            out.push(match led {
                None => busy("led_bus", id, uri, "streaming a take"),
                Some(led) => {
                    let first = self.addresses.get(bus).and_then(|a| a.first()).copied();
                    let answer = match first.map(|a| led.status(a)) {
                        Some(Ok(t)) => Ok(format!("controller telemetry {t:?}")),
                        Some(Err(e)) => Err(e.to_string()),
                        None => Err("no controllers".into()),
                    };
                    DeviceHealth::probed("led_bus", id, uri, answer, lightstage_take::unix_now_ns())
                }
            });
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
        if let Some(uri) = self.sync_uri.clone() {
            out.push(match self.sync.as_mut() {
                None => busy("sync", 0, &uri, "running a take"),
                Some(sync) => {
                    let answer = sync
                        .status()
                        .map(|s| format!("{:?}, pulse counter {}", s.state, s.pulse_counter))
                        .map_err(|e| e.to_string());
                    DeviceHealth::probed("sync", 0, &uri, answer, lightstage_take::unix_now_ns())
                }
            });
        }
        out
    }
}

fn busy(kind: &str, id: u32, uri: &str, detail: &str) -> DeviceHealth {
    DeviceHealth::known(kind, id, uri, HealthCheck::Busy, true, detail.into())
}

/// The simulated dome's sync generator through its HID transport.
fn open_sim_sync(sim: &mut SimDome) -> Result<Box<dyn HidTransport + Send>, CaptureError> {
    let uri: DeviceUri = SYNC_URI.parse().map_err(|e| CaptureError::Device {
        device: SYNC_URI.into(),
        message: format!("{e}"),
    })?;
    let transport = sim.open_sync(&uri).map_err(|e| CaptureError::Device {
        device: SYNC_URI.into(),
        message: e.to_string(),
    })?;
    Ok(Box::new(transport))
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

#[cfg(feature = "hid")]
fn open_hid(uri: &DeviceUri) -> Result<Box<dyn HidTransport + Send>, String> {
    HidBackend::open(uri)
        .map(|b| Box::new(b) as Box<dyn HidTransport + Send>)
        .map_err(|e| e.to_string())
}

#[cfg(not(feature = "hid"))]
fn open_hid(uri: &DeviceUri) -> Result<Box<dyn HidTransport + Send>, String> {
    Err(format!("`{uri}`: this build has no HID support"))
}
