//! How a rig reaches its cameras, kept apart from the rest of the rig so
//! that the service can probe the cameras a take does not hold while the
//! take has the rig (buses and the sync generator stay with the rig).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use lightstage_drivers::uri::DeviceUri;
use lightstage_schemas::{Camera, DeviceHealth};
use lightstage_simulator::dome::SimDome;
use lightstage_simulator::u3v_camera::{SimU3vConfig, U3vFaults};

use super::CaptureError;
use super::cameras::{CameraRunner, GigeRunner, U3vRunner, check_geometry, max_payload_bytes};

/// How the cameras are reached.
#[derive(Clone)]
pub(crate) enum Reach {
    /// The simulated dome's USB3 Vision cameras, through the production
    /// U3V driver over the simulator's USB transport.
    Sim(Arc<Mutex<SimDome>>),
    /// Real cameras, by each calibration entry's `uri`.
    Hardware,
}

/// Opens and probes cameras by their calibration entries. Cheap to clone:
/// every clone reaches the same cameras.
#[derive(Clone)]
pub struct CameraAccess {
    pub(crate) reach: Reach,
    pub(crate) sim_camera_faults: Arc<BTreeMap<u32, U3vFaults>>,
    /// Camera id to its `gige://` URI when the cameras are reached over GigE.
    pub(crate) gige_uris: Arc<BTreeMap<u32, String>>,
}

impl std::fmt::Debug for CameraAccess {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CameraAccess")
            .field("gige", &self.gige_uris.len())
            .finish_non_exhaustive()
    }
}

impl CameraAccess {
    pub(crate) fn new(reach: Reach) -> Self {
        Self {
            reach,
            sim_camera_faults: Arc::new(BTreeMap::new()),
            gige_uris: Arc::new(BTreeMap::new()),
        }
    }

    /// The URI the camera is reached by: its `gige://` address when the
    /// simulated cameras are exposed over GigE, else the calibration's.
    pub fn uri_of(&self, cam: &Camera) -> String {
        self.gige_uris
            .get(&cam.id)
            .cloned()
            .unwrap_or_else(|| cam.uri.clone())
    }

    /// Opens `cam` with `buffers` stream buffers.
    pub fn open(
        &self,
        cam: &Camera,
        buffers: usize,
    ) -> Result<Box<dyn CameraRunner>, CaptureError> {
        let id = cam.id;
        let device = |message: String| CaptureError::Device {
            device: format!("camera {id} ({})", cam.uri),
            message,
        };
        // The calibrated geometry bounds what a camera may ask its pool
        // buffers to be.
        let max_payload = max_payload_bytes(cam);
        if let Some(gige) = self.gige_uris.get(&id) {
            let host = gige.trim_start_matches("gige://");
            let runner = GigeRunner::open(host, buffers, max_payload).map_err(device)?;
            return Ok(Box::new(runner));
        }
        let uri: DeviceUri = cam.uri.parse().map_err(|e| device(format!("{e}")))?;
        match &self.reach {
            Reach::Sim(sim) => {
                let sim = sim.lock().unwrap_or_else(|p| p.into_inner());
                let pixel_format =
                    lightstage_drivers::camera::PixelFormat(cam.pixel_format.pfnc_code());
                let device_model = sim
                    .open_camera(
                        &uri,
                        SimU3vConfig {
                            width: cam.width,
                            height: cam.height,
                            pixel_format,
                            max_cmd_len: 1024,
                            max_ack_len: 1024,
                            faults: self.sim_camera_faults.get(&id).cloned().unwrap_or_default(),
                            ..SimU3vConfig::default()
                        },
                    )
                    .map_err(|e| device(e.to_string()))?;
                drop(sim);
                let runner = U3vRunner::open(device_model, buffers, max_payload)
                    .map_err(|e| device(e.to_string()))?;
                Ok(Box::new(runner))
            }
            Reach::Hardware => {
                super::rig::open_hardware_camera(&uri, buffers, max_payload).map_err(device)
            }
        }
    }

    /// Opens `cam`, reads its Width, Height and PixelFormat (the open's
    /// bootstrap reads and three feature reads, each within the driver's
    /// timeout) and compares them with the calibration.
    pub fn probe(&self, cam: &Camera) -> DeviceHealth {
        probe_opened(cam, &self.uri_of(cam), self.open(cam, 1))
    }
}

/// The health of `cam` (reached at `uri`) from an attempt to open it: its
/// Width, Height and PixelFormat read and compared with the calibration.
/// How the camera is opened is the caller's (this rig's reach, or a
/// capture node's by URI).
pub fn probe_opened(
    cam: &Camera,
    uri: &str,
    opened: Result<Box<dyn CameraRunner>, CaptureError>,
) -> DeviceHealth {
    let now = lightstage_take::unix_now_ns();
    let runner = match opened {
        Ok(runner) => runner,
        // Nothing answered the open (no device, no reply from the
        // address): the camera is missing, not wrong.
        Err(e) => {
            let detail = match e {
                // The health entry names the camera already.
                CaptureError::Device { message, .. } => message,
                other => other.to_string(),
            };
            return DeviceHealth::missing("camera", cam.id, uri, detail, now);
        }
    };
    let mut runner = runner;
    let answer = runner.probe().and_then(|found| check_geometry(cam, &found));
    DeviceHealth::probed("camera", cam.id, uri, answer, now)
}

/// Keeps probes off the cameras a take holds, and a take from opening a
/// camera while a probe has it open: a GigE Vision camera has one
/// controller, so two opens at once would refuse one of them.
///
/// No lock is held while a camera is probed or opened: the gate's mutex
/// guards only the two sets, and a take waits on its condition variable,
/// at most one probe's length (the driver's timeouts bound each).
#[derive(Debug, Default)]
pub struct CameraGate {
    sets: Mutex<GateSets>,
    changed: std::sync::Condvar,
}

#[derive(Debug, Default)]
struct GateSets {
    probing: std::collections::BTreeSet<u32>,
    held: BTreeMap<u32, usize>,
}

/// Cameras held by a take until this is dropped.
#[derive(Debug)]
pub struct GateHold {
    gate: Arc<CameraGate>,
    cameras: Vec<u32>,
}

impl Drop for GateHold {
    fn drop(&mut self) {
        let mut sets = self.gate.lock();
        for id in &self.cameras {
            if let Some(n) = sets.held.get_mut(id) {
                *n -= 1;
                if *n == 0 {
                    sets.held.remove(id);
                }
            }
        }
    }
}

impl CameraGate {
    fn lock(&self) -> std::sync::MutexGuard<'_, GateSets> {
        self.sets.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Marks `id` as being probed, unless a take holds it; a probe of it
    /// already under way (another caller's) is waited for first.
    pub fn begin_probe(&self, id: u32) -> bool {
        let mut sets = self.lock();
        while sets.probing.contains(&id) && !sets.held.contains_key(&id) {
            sets = self.changed.wait(sets).unwrap_or_else(|p| p.into_inner());
        }
        if sets.held.contains_key(&id) {
            return false;
        }
        sets.probing.insert(id);
        true
    }

    pub fn end_probe(&self, id: u32) {
        self.lock().probing.remove(&id);
        self.changed.notify_all();
    }

    /// Whether a take holds `id` now.
    pub fn is_held(&self, id: u32) -> bool {
        self.lock().held.contains_key(&id)
    }

    /// Holds `cameras` for a take: no probe starts on them from now, and
    /// this returns once the probes under way on them have ended (or after
    /// `wait`, when a probe overran its driver's timeouts; the take's own
    /// open then reports what the camera says).
    pub fn hold(gate: &Arc<Self>, cameras: &[u32], wait: std::time::Duration) -> GateHold {
        let deadline = std::time::Instant::now() + wait;
        let mut sets = gate.lock();
        for id in cameras {
            *sets.held.entry(*id).or_default() += 1;
        }
        while cameras.iter().any(|id| sets.probing.contains(id)) {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                break;
            }
            sets = gate
                .changed
                .wait_timeout(sets, left)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        GateHold {
            gate: Arc::clone(gate),
            cameras: cameras.to_vec(),
        }
    }
}

/// Probes `cameras` through `probe`, `threads` at a time (a silent camera
/// costs its driver's timeouts, so one at a time would add them up), in
/// order; a camera `gate` says a take holds is given to `held` instead.
pub fn probe_cameras(
    cameras: &[Camera],
    threads: usize,
    gate: &CameraGate,
    probe: &(dyn Fn(&Camera) -> DeviceHealth + Sync),
    held: &(dyn Fn(&Camera) -> DeviceHealth + Sync),
) -> Vec<DeviceHealth> {
    let one = |cam: &Camera| {
        if !gate.begin_probe(cam.id) {
            return held(cam);
        }
        let health = probe(cam);
        gate.end_probe(cam.id);
        health
    };
    let mut out = Vec::with_capacity(cameras.len());
    for chunk in cameras.chunks(threads.max(1)) {
        std::thread::scope(|scope| {
            let handles: Vec<_> = chunk.iter().map(|c| scope.spawn(|| one(c))).collect();
            for (h, cam) in handles.into_iter().zip(chunk) {
                out.push(h.join().unwrap_or_else(|_| {
                    DeviceHealth::probed(
                        "camera",
                        cam.id,
                        &cam.uri,
                        Err("the probe panicked".into()),
                        lightstage_take::unix_now_ns(),
                    )
                }));
            }
        });
    }
    out
}
