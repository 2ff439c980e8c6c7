//! The whole emulated dome, wired as a rig is: the sync generator's LED
//! output drives every LED board, its camera output every camera.
//!
//! The LED buses are served on ptys, reachable by any process that opens
//! them through serialport. The sync generator and the USB3 Vision cameras
//! are in-process devices behind the drivers' transport traits, reached
//! through [`SimDome::take_sync_transport`] and the camera models.
//!
//! [`SimDome::start_rendered`] also starts one [`RenderService`] for the
//! dome: every camera opened or exposed afterwards streams the rendered
//! image of what the LED controllers latched at each trigger, at the
//! service's scale (its Width and Height registers report that size).

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use lightstage_drivers::camera::PixelFormat;
use lightstage_drivers::sync::{HostClock, MonotonicClock};
use lightstage_drivers::uri::DeviceUri;
use lightstage_schemas::DomeCalibration;

use lightstage_drivers::dmx::{OutputUrl, Patch};

use crate::dmx_fixture::DmxFixture;
use crate::faults::{FaultScheduler, SimFault, SimFaults, TimedAction, camera_fault_seed};
use crate::gige_camera::{CameraFaults, GigeBase, SimGigeCamera, SimGigeConfig};
use crate::latched::LatchedLog;
use crate::led_board::{BoardConfig, ControllerFaults, SimLedDome};
use crate::render::{ImageSource, RenderConfig, RenderError, RenderService, RenderedCamera};
use crate::sync_gen::{
    Pacing, SimSyncHandle, SimSyncOptions, SimSyncTransport, sim_sync_generator,
};
use crate::trigger::TriggerLine;
use crate::u3v_camera::{SimU3vCamera, SimU3vConfig, U3vFaults};

/// Every camera and bus a fault names must be one of the dome's.
fn check_fault_devices(
    dome: &DomeCalibration,
    faults: &SimFaults,
) -> Result<(), SimDomeStartError> {
    let (cameras, buses) = faults.named_devices();
    if let Some(c) = cameras.iter().find(|c| dome.camera(**c).is_none()) {
        return Err(SimDomeStartError::Fault(format!(
            "--sim-fault: camera {c} is not in the dome"
        )));
    }
    let known = crate::led_board::controllers_by_bus(dome);
    if let Some(b) = buses.iter().find(|b| !known.contains_key(b)) {
        return Err(SimDomeStartError::Fault(format!(
            "--sim-fault: LED bus {b} is not in the dome (its buses: {:?})",
            known.keys().collect::<Vec<_>>()
        )));
    }
    Ok(())
}

/// Actions of the fault schedulers, each with its time.
type Timed = Vec<(Duration, TimedAction)>;

/// URI of the simulated sync generator.
pub const SYNC_URI: &str = "sim://dome/sync";

/// A `sim://` URI that names no device of this dome, or one already taken.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SimDomeError {
    #[error("`{uri}` is not a device of the simulated dome (its devices: {known})")]
    UnknownDevice { uri: String, known: String },
    #[error("`{uri}` is already opened by another driver")]
    Taken { uri: String },
    #[error("`{uri}` is not connected (its cable is pulled)")]
    Unplugged { uri: String },
}

/// Why a simulated dome did not start.
#[derive(Debug, thiserror::Error)]
pub enum SimDomeStartError {
    #[error("starting the LED buses: {0}")]
    Io(#[from] std::io::Error),
    #[error("starting the render service: {0}")]
    Render(#[from] RenderError),
    #[error("{0}")]
    Fault(String),
    #[error("the DMX outputs: {0}")]
    Dmx(String),
}

/// How a device of the simulated dome can be reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reach {
    /// From any process: a pty path (or, later, a loopback address).
    External,
    /// Only from the process running the simulator, through its transport.
    InProcess,
}

/// One device of the simulated dome.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimDevice {
    /// `led_bus`, `led_output`, `sync` or `camera`.
    pub kind: &'static str,
    /// Bus index, output index or camera id; 0 for the sync generator.
    pub id: u32,
    pub uri: String,
    pub reach: Reach,
}

/// A running emulated dome.
#[derive(Debug)]
pub struct SimDome {
    pub leds: SimLedDome,
    pub led_line: Arc<TriggerLine>,
    pub camera_line: Arc<TriggerLine>,
    pub sync: SimSyncHandle,
    sync_transport: Option<SimSyncTransport>,
    /// One fixture per `devices.led_outputs` entry, on a loopback port,
    /// with its URL's scheme.
    dmx: Vec<(&'static str, DmxFixture)>,
    camera_ids: Vec<u32>,
    /// The cameras as GigE Vision devices, once exposed, in `camera_ids` order.
    gige: Vec<SimGigeCamera>,
    /// The dome's one render service, when cameras render.
    render: Option<Arc<RenderService>>,
    /// Camera faults from `--sim-fault`, applied to each camera opened.
    camera_faults: BTreeMap<u32, U3vFaults>,
    /// Sensor sizes from `camera-size`, whatever the calibration says.
    camera_sizes: BTreeMap<u32, (u32, u32)>,
    /// Register reads every camera of the dome answered.
    camera_register_reads: Arc<AtomicU64>,
    _fault_scheduler: Option<FaultScheduler>,
    /// The faults timed from the dome's start (`@start+T`).
    _start_scheduler: Option<FaultScheduler>,
}

impl SimDome {
    /// Starts every LED bus of `dome` on its own pty at `baud`, and a
    /// real-time sync generator on the host's monotonic clock.
    pub fn start(dome: &DomeCalibration, baud: u32) -> std::io::Result<Self> {
        Self::start_with_faults(dome, baud, &SimFaults::default()).map_err(|e| match e {
            SimDomeStartError::Io(e) => e,
            other => std::io::Error::other(other.to_string()),
        })
    }

    /// [`Self::start`] with the devices set up for `faults`; timed faults
    /// fire after the first trigger edge.
    pub fn start_with_faults(
        dome: &DomeCalibration,
        baud: u32,
        faults: &SimFaults,
    ) -> Result<Self, SimDomeStartError> {
        Self::start_paced(dome, baud, faults, Pacing::RealTime)
    }

    /// [`Self::start`] with a stepped sync generator: no pulse fires until
    /// a test calls [`SimSyncHandle::step`] on [`Self::sync`], so a long
    /// take runs without waiting on the wall clock.
    pub fn start_stepped(dome: &DomeCalibration, baud: u32) -> Result<Self, SimDomeStartError> {
        Self::start_paced(dome, baud, &SimFaults::default(), Pacing::Stepped)
    }

    fn start_paced(
        dome: &DomeCalibration,
        baud: u32,
        faults: &SimFaults,
        pacing: Pacing,
    ) -> Result<Self, SimDomeStartError> {
        check_fault_devices(dome, faults)?;
        let led_line = TriggerLine::new();
        let camera_line = TriggerLine::new();
        let crc = faults.crc_rates();
        let controllers = crate::led_board::controllers_by_bus(dome);
        let leds = SimLedDome::start(dome, &led_line, |bus| BoardConfig {
            baud,
            faults: crc.get(&bus).map_or_else(BTreeMap::new, |rate| {
                let every = controllers.get(&bus).into_iter().flatten();
                every
                    .map(|c| {
                        let f = ControllerFaults {
                            corrupt_crc_rate: *rate,
                            ..ControllerFaults::default()
                        };
                        (c.address, f)
                    })
                    .collect()
            }),
            ..BoardConfig::default()
        })?;
        let dmx = start_dmx_fixtures(dome, &leds.log)?;
        let universes: usize = dmx.iter().map(|(_, f)| f.universes()).sum();
        leds.log.set_expected_buses(leds.boards.len() + universes);
        let clock: Arc<dyn HostClock> = Arc::new(MonotonicClock::new());
        let mut options = SimSyncOptions::new(pacing, clock);
        options.led_line = Some(Arc::clone(&led_line));
        options.drift_ppb = faults.drift_ppb();
        let (sync, transport) = sim_sync_generator(Arc::clone(&camera_line), options);
        sync.drop_pulses(faults.skipped_pulses());
        let mut sim = Self {
            leds,
            led_line,
            camera_line,
            sync,
            sync_transport: Some(transport),
            dmx,
            camera_ids: dome.cameras.iter().map(|c| c.id).collect(),
            gige: Vec::new(),
            render: None,
            camera_faults: BTreeMap::new(),
            camera_sizes: BTreeMap::new(),
            camera_register_reads: Arc::new(AtomicU64::new(0)),
            _fault_scheduler: None,
            _start_scheduler: None,
        };
        let (timed, from_start) = sim.set_up_faults(faults);
        if !timed.is_empty() {
            sim._fault_scheduler = Some(FaultScheduler::start(sim.camera_line.subscribe(), timed)?);
        }
        if !from_start.is_empty() {
            // It follows the camera line only to end with the dome.
            sim._start_scheduler = Some(FaultScheduler::start_now(
                sim.camera_line.subscribe(),
                from_start,
            )?);
        }
        Ok(sim)
    }

    /// Camera faults into `camera_faults`; the actions that wait for a
    /// time after the first trigger, and those timed from the start.
    fn set_up_faults(&mut self, faults: &SimFaults) -> (Timed, Timed) {
        for (camera, (drop_rate, ignore_trigger_rate)) in faults.camera_rates() {
            let f = self.camera_faults.entry(camera).or_default();
            f.drop_rate = drop_rate;
            f.ignore_trigger_rate = ignore_trigger_rate;
            f.rate_seed = camera_fault_seed(camera);
        }
        for (camera, fps) in faults.camera_link_fps() {
            self.camera_faults.entry(camera).or_default().link_fps = Some(fps);
        }
        for (camera, delay) in faults.camera_arm_delays() {
            self.camera_faults.entry(camera).or_default().arm_delay = Some(delay);
        }
        self.camera_sizes = faults.camera_sizes();
        let mut timed = Vec::new();
        let mut from_start = Vec::new();
        for fault in &faults.specs {
            match fault {
                SimFault::CameraSilent { camera, after } => {
                    let flag = Arc::new(AtomicBool::new(after.is_none()));
                    self.camera_faults.entry(*camera).or_default().silent = Some(Arc::clone(&flag));
                    if let Some(after) = after {
                        timed.push((
                            *after,
                            TimedAction::Silence {
                                camera: *camera,
                                flag,
                            },
                        ));
                    }
                }
                SimFault::LedBusUnplug { bus, after } => {
                    if let Some(board) = self.leds.board(*bus) {
                        let cable = board.cable();
                        timed.push((*after, TimedAction::Unplug { bus: *bus, cable }));
                    }
                }
                SimFault::SyncStall { after } => {
                    timed.push((*after, TimedAction::Stall(self.sync.clone())));
                }
                SimFault::SyncUnplug { at } => {
                    from_start.push((*at, TimedAction::SyncUnplug(self.sync.clone())));
                }
                SimFault::SyncReplug { at } => {
                    from_start.push((*at, TimedAction::SyncReplug(self.sync.clone())));
                }
                _ => {}
            }
        }
        (timed, from_start)
    }

    /// Whether a `--sim-fault` names a camera.
    pub fn has_camera_faults(&self) -> bool {
        !self.camera_faults.is_empty() || !self.camera_sizes.is_empty()
    }

    /// Register reads the dome's cameras have answered so far, over either
    /// transport.
    pub fn camera_register_reads(&self) -> u64 {
        self.camera_register_reads.load(Ordering::Relaxed)
    }

    /// Camera `id`'s faults as the GigE camera takes them.
    fn gige_faults(&self, id: u32) -> CameraFaults {
        self.camera_faults
            .get(&id)
            .map(|f| CameraFaults {
                drop_rate: f.drop_rate,
                ignore_trigger_rate: f.ignore_trigger_rate,
                rate_seed: f.rate_seed,
                silent: f.silent.clone(),
                link_fps: f.link_fps,
                arm_delay: f.arm_delay,
            })
            .unwrap_or_default()
    }

    /// [`Self::start`], with cameras that render what the LED controllers
    /// latched (from this dome's latched log) as `render` configures.
    pub fn start_rendered(
        dome: &DomeCalibration,
        baud: u32,
        render: RenderConfig,
    ) -> Result<Self, SimDomeStartError> {
        Self::start_rendered_with_faults(dome, baud, render, &SimFaults::default())
    }

    /// [`Self::start_rendered`] with `faults` as [`Self::start_with_faults`].
    pub fn start_rendered_with_faults(
        dome: &DomeCalibration,
        baud: u32,
        render: RenderConfig,
        faults: &SimFaults,
    ) -> Result<Self, SimDomeStartError> {
        let mut sim = Self::start_with_faults(dome, baud, faults)?;
        let service = RenderService::new(dome, Arc::clone(&sim.leds.log), render)?;
        sim.render = Some(Arc::new(service));
        Ok(sim)
    }

    /// The render service, if the dome was started rendered.
    pub fn render_service(&self) -> Option<&Arc<RenderService>> {
        self.render.as_ref()
    }

    /// Camera `id` as a rendered image source, with its rendered size and
    /// calibrated pixel format.
    fn rendered(&self, id: u32) -> Option<(ImageSource, (u32, u32), PixelFormat)> {
        let service = self.render.as_ref()?;
        let size = service.size(id).ok()?;
        let format = service.pixel_format(id).ok()?;
        let source = ImageSource::Rendered(RenderedCamera {
            service: Arc::clone(service),
            camera_id: id,
        });
        Some((source, size, format))
    }

    /// Exposes every camera as a GigE Vision device on its own loopback
    /// address (127.0.1.1 onwards, port 3956), triggered by the camera line.
    pub fn expose_gige(&mut self, template: &SimGigeConfig) -> std::io::Result<()> {
        self.expose_gige_at(template, GigeBase::DEFAULT)
    }

    /// [`SimDome::expose_gige`] with camera `i` at `base + i + 1`.
    pub fn expose_gige_at(
        &mut self,
        template: &SimGigeConfig,
        base: GigeBase,
    ) -> std::io::Result<()> {
        let base = GigeBase::new(base.base(), self.camera_ids.len())
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
        let mut cameras = Vec::with_capacity(self.camera_ids.len());
        for (i, &id) in self.camera_ids.iter().enumerate() {
            let at = SimGigeConfig::for_camera_at(base, i);
            let mut config = SimGigeConfig {
                address: at.address,
                serial: at.serial,
                ..template.clone()
            };
            if let Some((source, (w, h), format)) = self.rendered(id) {
                config = SimGigeConfig {
                    sensor_width: w,
                    sensor_height: h,
                    width: w,
                    height: h,
                    pixel_format: format,
                    image_source: source,
                    ..config
                };
            }
            if let Some(&(w, h)) = self.camera_sizes.get(&id) {
                config = SimGigeConfig {
                    sensor_width: w,
                    sensor_height: h,
                    width: w,
                    height: h,
                    image_source: ImageSource::TestImage,
                    ..config
                };
            }
            config.faults.camera = self.gige_faults(id);
            config.register_reads = Some(Arc::clone(&self.camera_register_reads));
            cameras.push(SimGigeCamera::spawn(
                config,
                Some(self.camera_line.subscribe()),
            )?);
        }
        self.gige = cameras;
        Ok(())
    }

    /// A USB3 Vision camera for `uri` (`sim://dome/camera/N`), listening to
    /// the camera trigger line, its serial taken from the calibration. Its
    /// USB transport is the production driver's way in. On a rendered dome
    /// it renders: `config`'s size, pixel format and image source are
    /// replaced by the rendered size, the calibrated format and the service.
    pub fn open_camera(
        &self,
        uri: &DeviceUri,
        config: SimU3vConfig,
    ) -> Result<SimU3vCamera, SimDomeError> {
        let text = uri.to_string();
        let id = text
            .strip_prefix("sim://dome/camera/")
            .and_then(|n| n.parse::<u32>().ok())
            .filter(|id| self.camera_ids.contains(id))
            .ok_or_else(|| SimDomeError::UnknownDevice {
                uri: text.clone(),
                known: format!(
                    "{SYNC_URI}, sim://dome/camera/N for N in {:?}",
                    self.camera_ids
                ),
            })?;
        let serial = format!("SIM{id:05}");
        let mut config = config;
        if let Some(f) = self.camera_faults.get(&id) {
            config.faults.drop_rate = f.drop_rate;
            config.faults.ignore_trigger_rate = f.ignore_trigger_rate;
            config.faults.rate_seed = f.rate_seed;
            config.faults.silent = f.silent.clone();
            config.faults.link_fps = f.link_fps;
            config.faults.arm_delay = f.arm_delay;
        }
        config.register_reads = Some(Arc::clone(&self.camera_register_reads));
        let config = match self.rendered(id) {
            Some((image_source, (width, height), pixel_format)) => SimU3vConfig {
                width,
                height,
                pixel_format,
                image_source,
                serial,
                ..config
            },
            None => SimU3vConfig { serial, ..config },
        };
        let config = match self.camera_sizes.get(&id) {
            Some(&(width, height)) => SimU3vConfig {
                width,
                height,
                image_source: ImageSource::TestImage,
                ..config
            },
            None => config,
        };
        Ok(SimU3vCamera::new(
            config,
            Some(self.camera_line.subscribe()),
        ))
    }

    pub fn gige_cameras(&self) -> &[SimGigeCamera] {
        &self.gige
    }

    /// The sync generator's HID transport for `uri` (`sim://dome/sync`), for
    /// the production driver. One transport is open at a time, as there is
    /// one cable; after an unplug and replug the device opens again.
    pub fn open_sync(&mut self, uri: &DeviceUri) -> Result<SimSyncTransport, SimDomeError> {
        let text = uri.to_string();
        if text != SYNC_URI {
            return Err(SimDomeError::UnknownDevice {
                uri: text,
                known: format!("{SYNC_URI}, sim://dome/camera/N"),
            });
        }
        // The handle made with the device, unless it was unplugged since.
        if let Some(first) = self.sync_transport.take()
            && first.is_connected()
        {
            return Ok(first);
        }
        if !self.sync.is_plugged() {
            return Err(SimDomeError::Unplugged { uri: text });
        }
        self.sync.open().ok_or(SimDomeError::Taken { uri: text })
    }

    /// Every device, LED buses first, with its URI.
    pub fn devices(&self) -> Vec<SimDevice> {
        let buses = self.leds.boards.iter().map(|b| SimDevice {
            kind: "led_bus",
            id: u32::from(b.bus()),
            uri: b.uri(),
            reach: Reach::External,
        });
        let outputs = self
            .dmx
            .iter()
            .enumerate()
            .map(|(k, (scheme, f))| SimDevice {
                kind: "led_output",
                id: k as u32,
                uri: format!("{scheme}://{}", f.local_addr()),
                reach: Reach::External,
            });
        let sync = std::iter::once(SimDevice {
            kind: "sync",
            id: 0,
            uri: SYNC_URI.to_owned(),
            reach: Reach::InProcess,
        });
        let cameras = self
            .camera_ids
            .iter()
            .enumerate()
            .map(|(i, &id)| match self.gige.get(i) {
                Some(g) => SimDevice {
                    kind: "camera",
                    id,
                    uri: g.uri(),
                    reach: Reach::External,
                },
                None => SimDevice {
                    kind: "camera",
                    id,
                    uri: format!("sim://dome/camera/{id}"),
                    reach: Reach::InProcess,
                },
            });
        buses.chain(outputs).chain(sync).chain(cameras).collect()
    }

    /// The DMX fixture standing in for output `k` of `devices.led_outputs`.
    pub fn dmx_fixture(&self, k: usize) -> Option<&DmxFixture> {
        self.dmx.get(k).map(|(_, f)| f)
    }
}

/// A fixture for every output of `dome`'s `devices.led_outputs`, each on
/// its own loopback port whatever host the URL names (the simulator never
/// binds a real interface), latching the calibration's patch into `log`.
fn start_dmx_fixtures(
    dome: &DomeCalibration,
    log: &Arc<LatchedLog>,
) -> Result<Vec<(&'static str, DmxFixture)>, SimDomeStartError> {
    let outputs = dome
        .devices
        .as_ref()
        .map(|d| d.led_outputs.as_slice())
        .unwrap_or_default();
    if outputs.is_empty() {
        return Ok(Vec::new());
    }
    let patch = Patch::from_calibration(dome).map_err(|e| SimDomeStartError::Dmx(e.to_string()))?;
    let mut fixtures = Vec::new();
    for (k, output) in outputs.iter().enumerate() {
        let url = OutputUrl::parse(&output.url)
            .map_err(|e| SimDomeStartError::Dmx(format!("devices.led_outputs[{k}].url: {e}")))?;
        let scheme = if url.artnet { "artnet" } else { "sacn" };
        let fixture = DmxFixture::bind("127.0.0.1:0", patch.clone(), k, Arc::clone(log))?;
        fixtures.push((scheme, fixture));
    }
    Ok(fixtures)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_schemas::SimDomeSpec;

    #[test]
    fn a_started_dome_lists_one_pty_per_bus_then_sync_then_cameras() {
        let dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 40,
            cameras: 3,
            ..SimDomeSpec::default()
        });
        let sim = SimDome::start(&dome, 3_000_000).unwrap();
        let devices = sim.devices();
        let buses: Vec<&SimDevice> = devices.iter().filter(|d| d.kind == "led_bus").collect();
        assert_eq!(buses.len(), 8);
        for b in &buses {
            assert!(
                b.uri.starts_with("serial:///dev/pts/") && b.uri.ends_with("?baud=3000000"),
                "{}",
                b.uri
            );
            let path = b
                .uri
                .trim_start_matches("serial://")
                .split('?')
                .next()
                .unwrap();
            assert!(std::path::Path::new(path).exists(), "{path}");
        }
        assert_eq!(devices.iter().filter(|d| d.kind == "sync").count(), 1);
        assert_eq!(devices.iter().filter(|d| d.kind == "camera").count(), 3);
    }

    #[test]
    fn exposed_cameras_are_listed_by_their_gige_uri() {
        let dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 16,
            cameras: 2,
            ..SimDomeSpec::default()
        });
        let mut sim = SimDome::start(&dome, 3_000_000).unwrap();
        sim.expose_gige(&SimGigeConfig::default()).unwrap();
        let cams: Vec<SimDevice> = sim
            .devices()
            .into_iter()
            .filter(|d| d.kind == "camera")
            .collect();
        assert_eq!(cams[0].uri, "gige://127.0.1.1");
        assert_eq!(cams[1].uri, "gige://127.0.1.2");
        assert!(cams.iter().all(|c| c.reach == Reach::External));
    }

    #[test]
    fn a_gige_base_runs_across_octets_and_stays_on_loopback() {
        use crate::gige_camera::GigeBaseError;
        use std::net::Ipv4Addr;
        let base = GigeBase::new(Ipv4Addr::new(127, 0, 2, 200), 140).unwrap();
        assert_eq!(base.address(0), Ipv4Addr::new(127, 0, 2, 201));
        assert_eq!(base.address(139), Ipv4Addr::new(127, 0, 3, 84));
        assert_eq!(
            GigeBase::new(Ipv4Addr::new(10, 0, 0, 0), 1),
            Err(GigeBaseError::NotLoopback {
                base: Ipv4Addr::new(10, 0, 0, 0)
            })
        );
        let near_end = Ipv4Addr::new(127, 255, 255, 200);
        let err = GigeBase::new(near_end, 140).unwrap_err();
        assert!(err.to_string().contains("140 cameras"), "{err}");
        assert!("127.0.9.0".parse::<GigeBase>().is_ok());
        assert!("localhost".parse::<GigeBase>().is_err());
    }

    #[test]
    fn cameras_open_by_their_sim_uri_and_unknown_ones_are_named() {
        use lightstage_drivers::u3v::{U3vCamera, U3vConfig};
        let dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 16,
            cameras: 2,
            ..SimDomeSpec::default()
        });
        let sim = SimDome::start(&dome, 3_000_000).unwrap();
        let camera = sim
            .open_camera(
                &"sim://dome/camera/1".parse().unwrap(),
                SimU3vConfig::default(),
            )
            .unwrap();
        // The production driver bootstraps it through its USB transport.
        let (control, _stream) = U3vCamera::open(camera, U3vConfig::default()).unwrap();
        assert_eq!(control.abrm().serial_number, "SIM00001");
        let err = sim
            .open_camera(
                &"sim://dome/camera/7".parse().unwrap(),
                SimU3vConfig::default(),
            )
            .unwrap_err();
        assert!(err.to_string().contains("sim://dome/camera/7"), "{err}");
    }

    #[test]
    fn the_sync_generator_opens_by_its_uri_one_handle_at_a_time() {
        let dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 16,
            cameras: 0,
            ..SimDomeSpec::default()
        });
        let mut sim = SimDome::start(&dome, 3_000_000).unwrap();
        let uri: DeviceUri = SYNC_URI.parse().unwrap();
        let first = sim.open_sync(&uri).unwrap();
        assert!(matches!(
            sim.open_sync(&uri),
            Err(SimDomeError::Taken { .. })
        ));
        // Closed, it opens again (a host that restarted its driver).
        drop(first);
        assert!(sim.open_sync(&uri).is_ok());
        let other: DeviceUri = "sim://dome/fog-machine".parse().unwrap();
        let err = sim.open_sync(&other).unwrap_err();
        assert!(err.to_string().contains("sim://dome/fog-machine"), "{err}");
    }
}
