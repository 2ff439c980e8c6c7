//! One render service for the whole dome. Every simulated camera in
//! rendered mode ([`ImageSource::Rendered`]) asks it for the frame of a
//! trigger edge: it waits (bounded) for the LED controllers to latch that
//! edge, renders the linear image of what they latched, and exposes it with
//! the camera's current exposure and gain in the camera's pixel format.
//!
//! For a static subject the sensor plane (the linear values the sensor
//! samples, one per output byte) is cached per camera, pixel format and
//! exact latched set `(light, level code)`. Pattern sets and the fully-lit
//! frame come back every cycle, so after the first cycle a frame costs one
//! hash lookup plus the sensor model. The cache is exact: a plane is a pure
//! function of its key for a static subject (the renderer's geometry and
//! visibility are fixed, and lights are summed in a fixed order), so a hit
//! returns the bits a fresh render would give. A moving subject is never
//! cached. The cache stops growing at [`RenderConfig::cache_budget_bytes`]
//! (frames past it are rendered fresh): an LRU would evict every entry of a
//! cyclic pattern just before it is needed again.

use std::collections::{BTreeSet, HashMap};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use lightstage_drivers::camera::PixelFormat as WireFormat;
use lightstage_schemas::{DomeCalibration, PixelFormat};

use super::sensor::{expose_plane, sensor_plane};
use super::{
    CI_SCALE, RenderError, RenderOptions, Renderer, SensorConfig, SubjectConfig, frame_seed,
    level_of_code,
};
use crate::latched::LatchedLog;
use crate::u3v_camera::test_image;

/// How a dome renders its cameras' frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderConfig {
    /// Resolution scale, `(0, 1]`; [`CI_SCALE`] gives 42x64 frames.
    pub scale: f64,
    pub subject: SubjectConfig,
    pub options: RenderOptions,
    /// Sensor constants, the noise switch and the seed. Exposure and gain
    /// here are only the cameras' initial register values: each frame uses
    /// the camera's registers at the time it renders.
    pub sensor: SensorConfig,
    /// How long a camera waits for every LED bus to latch its trigger edge
    /// before it renders the frame with no lights (and counts it).
    pub latch_timeout_ms: u64,
    /// Memory the plane cache may hold.
    pub cache_budget_bytes: usize,
}

impl Default for RenderConfig {
    /// CI scale, static subject, noise on with seed 0, 200 ms latch
    /// timeout, 1 GiB of cache (Group-5 at CI scale needs about 140 MB).
    fn default() -> Self {
        Self {
            scale: CI_SCALE,
            subject: SubjectConfig::static_neutral(),
            options: RenderOptions::default(),
            sensor: SensorConfig::default(),
            latch_timeout_ms: 200,
            cache_budget_bytes: 1 << 30,
        }
    }
}

/// What a camera knows when it exposes a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFrame {
    /// The trigger edge's index: the latched log's key.
    pub trigger: u64,
    pub device_time_ns: u64,
    /// Geometry and format registers; a size below the rendered one crops
    /// (top-left ROI), above it pads with zeros.
    pub width: u32,
    pub height: u32,
    pub pixel_format: WireFormat,
    /// ExposureTime and Gain registers.
    pub exposure_us: f64,
    pub gain_db: f64,
}

/// Counters of a render service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RenderStats {
    pub frames: u64,
    pub cache_hits: u64,
    pub cache_misses: u64,
    pub cache_bytes: u64,
    /// Frames whose trigger no LED bus (or not every bus) latched in time:
    /// they were rendered with no lights.
    pub latch_timeouts: u64,
    /// Frames that could not be formed (e.g. an unknown pixel format or an
    /// invalid exposure register) and were sent black.
    pub errors: u64,
}

/// One camera's planes, by format then exact latched set.
type PlaneCache = Mutex<HashMap<PixelFormat, HashMap<Vec<(u32, u16)>, Arc<[f32]>, FastHash>>>;

/// A multiply-rotate hasher (the Fx scheme): the keys are our own light
/// sets, not adversarial input, and SipHash over a fully-lit set's 460
/// pairs cost more than the rest of the lookup.
#[derive(Debug, Default, Clone, Copy)]
struct FastHash;

#[derive(Debug, Default)]
struct FastHasher(u64);

impl std::hash::BuildHasher for FastHash {
    type Hasher = FastHasher;
    fn build_hasher(&self) -> FastHasher {
        FastHasher(0)
    }
}

impl std::hash::Hasher for FastHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut word = [0u8; 8];
            word[..chunk.len()].copy_from_slice(chunk);
            self.write_u64(u64::from_le_bytes(word));
        }
    }
    fn write_u16(&mut self, v: u16) {
        self.write_u64(u64::from(v));
    }
    fn write_u32(&mut self, v: u32) {
        self.write_u64(u64::from(v));
    }
    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
}

#[derive(Debug)]
pub struct RenderService {
    renderer: Renderer,
    log: Arc<LatchedLog>,
    buses: usize,
    config: RenderConfig,
    planes: HashMap<u32, PlaneCache>,
    cache_bytes: AtomicUsize,
    frames: AtomicU64,
    cache_hits: AtomicU64,
    cache_misses: AtomicU64,
    latch_timeouts: AtomicU64,
    errors: AtomicU64,
}

impl RenderService {
    /// A service rendering `dome`'s cameras from `log`, which every LED bus
    /// of `dome` records into (as many buses as the log expects, or, if it
    /// does not say, as the calibration names).
    pub fn new(
        dome: &DomeCalibration,
        log: Arc<LatchedLog>,
        config: RenderConfig,
    ) -> Result<Self, RenderError> {
        config.sensor.validate()?;
        let renderer = Renderer::with_options(dome, config.subject, config.scale, config.options)?;
        let buses = match log.expected_buses() {
            0 => dome
                .lights
                .iter()
                .map(|l| l.bus)
                .collect::<BTreeSet<_>>()
                .len(),
            declared => declared,
        };
        Ok(Self {
            renderer,
            log,
            buses,
            config,
            planes: dome
                .cameras
                .iter()
                .map(|c| (c.id, Mutex::new(HashMap::new())))
                .collect(),
            cache_bytes: AtomicUsize::new(0),
            frames: AtomicU64::new(0),
            cache_hits: AtomicU64::new(0),
            cache_misses: AtomicU64::new(0),
            latch_timeouts: AtomicU64::new(0),
            errors: AtomicU64::new(0),
        })
    }

    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    pub fn log(&self) -> &Arc<LatchedLog> {
        &self.log
    }

    pub fn config(&self) -> &RenderConfig {
        &self.config
    }

    /// Rendered size of a camera (its sensor, in rendered mode).
    pub fn size(&self, camera_id: u32) -> Result<(u32, u32), RenderError> {
        self.renderer.size(camera_id)
    }

    /// The calibration's pixel format of a camera, as a PFNC code.
    pub fn pixel_format(&self, camera_id: u32) -> Result<WireFormat, RenderError> {
        Ok(WireFormat(
            self.renderer
                .camera_view(camera_id)?
                .pixel_format
                .pfnc_code(),
        ))
    }

    pub fn stats(&self) -> RenderStats {
        RenderStats {
            frames: self.frames.load(Ordering::Relaxed),
            cache_hits: self.cache_hits.load(Ordering::Relaxed),
            cache_misses: self.cache_misses.load(Ordering::Relaxed),
            cache_bytes: self.cache_bytes.load(Ordering::Relaxed) as u64,
            latch_timeouts: self.latch_timeouts.load(Ordering::Relaxed),
            errors: self.errors.load(Ordering::Relaxed),
        }
    }

    /// The lit lights and level codes every bus latched at `trigger`, or
    /// `None` if they did not all latch within the latch timeout.
    pub fn latched(&self, trigger: u64) -> Option<Vec<(u32, u16)>> {
        let timeout = Duration::from_millis(self.config.latch_timeout_ms);
        self.log.wait_lit_codes(trigger, self.buses, timeout)
    }

    /// The sensor plane of camera `camera_id` under `lights` (light id,
    /// level code), for `format`: cached for a static subject.
    pub fn plane(
        &self,
        camera_id: u32,
        format: PixelFormat,
        lights: &[(u32, u16)],
        time_ns: u64,
    ) -> Result<Arc<[f32]>, RenderError> {
        let render = || -> Result<Arc<[f32]>, RenderError> {
            let levels: Vec<(u32, f32)> = lights
                .iter()
                .map(|&(id, code)| (id, level_of_code(code)))
                .collect();
            let img = self.renderer.render_linear(camera_id, &levels, time_ns)?;
            Ok(sensor_plane(&img, format).into())
        };
        let cache = self
            .planes
            .get(&camera_id)
            .ok_or(RenderError::UnknownCamera { id: camera_id })?;
        if !self.renderer.subject().is_static() {
            return render();
        }
        let hit = cache
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&format)
            .and_then(|m| m.get(lights))
            .cloned();
        if let Some(p) = hit {
            self.cache_hits.fetch_add(1, Ordering::Relaxed);
            return Ok(p);
        }
        self.cache_misses.fetch_add(1, Ordering::Relaxed);
        // Rendered unlocked: another camera thread may render the same key
        // meanwhile, with the same bits, so either copy may stay.
        let plane = render()?;
        let bytes = plane.len() * size_of::<f32>() + lights.len() * 6;
        let reserved = self
            .cache_bytes
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |b| {
                (b + bytes <= self.config.cache_budget_bytes).then_some(b + bytes)
            })
            .is_ok();
        if reserved {
            let mut map = cache.lock().unwrap_or_else(|p| p.into_inner());
            let sets = map.entry(format).or_default();
            if sets.insert(lights.to_vec(), Arc::clone(&plane)).is_some() {
                self.cache_bytes.fetch_sub(bytes, Ordering::Relaxed);
            }
        }
        Ok(plane)
    }

    /// The bytes camera `camera_id` sends for `frame`: the image of what
    /// was latched at `frame.trigger` (no lights if the latch never came),
    /// with noise seeded by [`frame_seed`] of the configured seed, the
    /// camera and the trigger. For a full-size frame in the calibration's
    /// format it equals [`Renderer::capture_latched`] with the same sensor
    /// settings, byte for byte.
    pub fn capture(&self, camera_id: u32, frame: &CameraFrame) -> Result<Vec<u8>, RenderError> {
        self.frames.fetch_add(1, Ordering::Relaxed);
        let lights = self.latched(frame.trigger).unwrap_or_else(|| {
            self.latch_timeouts.fetch_add(1, Ordering::Relaxed);
            Vec::new()
        });
        self.expose_lights(camera_id, &lights, frame)
    }

    /// [`Self::capture`] under a given light set (no wait, no log).
    pub fn expose_lights(
        &self,
        camera_id: u32,
        lights: &[(u32, u16)],
        frame: &CameraFrame,
    ) -> Result<Vec<u8>, RenderError> {
        let wide = frame.pixel_format == WireFormat::MONO16;
        let format = if wide {
            PixelFormat::Mono8
        } else {
            PixelFormat::from_pfnc_code(frame.pixel_format.0).ok_or(RenderError::Option {
                field: "pixel format code",
                value: f64::from(frame.pixel_format.0),
                allowed: "Mono8, Mono16, RGB8, Bayer{RG,GR,GB,BG}8",
            })?
        };
        let plane = self.plane(camera_id, format, lights, frame.device_time_ns)?;
        let sensor = SensorConfig {
            exposure_us: frame.exposure_us,
            gain_db: frame.gain_db,
            seed: frame_seed(self.config.sensor.seed, camera_id, frame.trigger),
            ..self.config.sensor
        };
        let codes = expose_plane(&plane, &sensor)?;
        let (rw, rh) = self.size(camera_id)?;
        let per_pixel = format.bytes_per_pixel();
        let out_per_pixel = if wide { 2 } else { per_pixel };
        let (w, h) = (frame.width as usize, frame.height as usize);
        let len = usize::try_from(frame.pixel_format.image_len(frame.width, frame.height))
            .unwrap_or(usize::MAX);
        let mut out = Vec::new();
        out.try_reserve_exact(len)
            .map_err(|_| RenderError::Option {
                field: "frame bytes",
                value: len as f64,
                allowed: "what memory holds",
            })?;
        out.resize(len, 0);
        let copy_w = w.min(rw as usize);
        for y in 0..h.min(rh as usize) {
            let src = &codes[y * rw as usize * per_pixel..][..copy_w * per_pixel];
            let dst = &mut out[y * w * out_per_pixel..][..copy_w * out_per_pixel];
            if wide {
                // 16-bit: the 8-bit code in the high byte, little-endian.
                for (d, &c) in dst.chunks_exact_mut(2).zip(src) {
                    d.copy_from_slice(&(u16::from(c) * 257).to_le_bytes());
                }
            } else {
                dst.copy_from_slice(src);
            }
        }
        Ok(out)
    }

    /// [`Self::capture`], or a black frame of the right length (counted in
    /// [`RenderStats::errors`]) when it cannot be formed: a device answers
    /// with a frame whatever its registers say.
    pub fn capture_or_black(&self, camera_id: u32, frame: &CameraFrame) -> Vec<u8> {
        self.capture(camera_id, frame).unwrap_or_else(|_| {
            self.errors.fetch_add(1, Ordering::Relaxed);
            let len = frame.pixel_format.image_len(frame.width, frame.height);
            vec![0; usize::try_from(len).unwrap_or(0).min(1 << 28)]
        })
    }
}

/// Where a simulated camera's images come from.
#[derive(Debug, Clone, Default)]
pub enum ImageSource {
    /// [`test_image`] of the trigger index (what the protocol tests check).
    #[default]
    TestImage,
    /// The dome's render service, as camera `camera_id`.
    Rendered(RenderedCamera),
}

/// A camera's handle on the dome's render service.
#[derive(Debug, Clone)]
pub struct RenderedCamera {
    pub service: Arc<RenderService>,
    pub camera_id: u32,
}

impl ImageSource {
    pub fn is_rendered(&self) -> bool {
        matches!(self, Self::Rendered(_))
    }

    /// The rendered sensor size, in rendered mode.
    pub fn sensor_size(&self) -> Option<(u32, u32)> {
        match self {
            Self::TestImage => None,
            Self::Rendered(r) => r.service.size(r.camera_id).ok(),
        }
    }

    /// The image bytes of `frame`. Rendering may wait for the latch: call
    /// it without holding the camera's register lock.
    pub fn image(&self, frame: &CameraFrame) -> Vec<u8> {
        match self {
            Self::TestImage => {
                test_image(frame.trigger, frame.width, frame.height, frame.pixel_format)
            }
            Self::Rendered(r) => r.service.capture_or_black(r.camera_id, frame),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::latched::LatchedChannel;
    use lightstage_schemas::SimDomeSpec;

    fn dome() -> DomeCalibration {
        DomeCalibration::simulated(&SimDomeSpec {
            lights: 24,
            cameras: 2,
            ..SimDomeSpec::default()
        })
    }

    /// Records `lit` on every bus of `dome` at `trigger`, as the boards do.
    fn latch(dome: &DomeCalibration, log: &LatchedLog, trigger: u64, lit: &[(u32, u16)]) {
        let buses: BTreeSet<u16> = dome.lights.iter().map(|l| l.bus).collect();
        for bus in buses {
            let channels = dome
                .lights
                .iter()
                .filter(|l| l.bus == bus)
                .map(|l| LatchedChannel {
                    light: Some(l.id),
                    bus,
                    address: l.address as u8,
                    channel: l.channel as u8,
                    level: lit.iter().find(|p| p.0 == l.id).map_or(0, |p| p.1),
                });
            log.record_bus(trigger, bus, channels, []);
        }
    }

    fn frame(service: &RenderService, cam: u32, trigger: u64) -> CameraFrame {
        let (width, height) = service.size(cam).unwrap();
        CameraFrame {
            trigger,
            device_time_ns: trigger * 11_111_111,
            width,
            height,
            pixel_format: service.pixel_format(cam).unwrap(),
            exposure_us: 3000.0,
            gain_db: 3.0,
        }
    }

    #[test]
    fn cached_frames_equal_fresh_renders_and_a_timeout_renders_dark() {
        let dome = dome();
        let log = LatchedLog::new();
        let config = RenderConfig {
            latch_timeout_ms: 1,
            ..RenderConfig::default()
        };
        let service = RenderService::new(&dome, Arc::clone(&log), config).unwrap();
        let cam = dome.cameras[0].id;
        let set: Vec<(u32, u16)> = dome.lights.iter().map(|l| (l.id, 40_000)).collect();
        // The same set at triggers 0 and 2: the second is a cache hit.
        latch(&dome, &log, 0, &set);
        latch(&dome, &log, 2, &set);
        let fresh = Renderer::new(&dome, config.subject, config.scale).unwrap();
        for t in [0, 2] {
            let f = frame(&service, cam, t);
            let got = service.capture(cam, &f).unwrap();
            let sensor = SensorConfig {
                exposure_us: f.exposure_us,
                gain_db: f.gain_db,
                ..config.sensor
            };
            let want = fresh.capture_latched(cam, &log, t, 0, &sensor).unwrap();
            assert_eq!(got, want, "trigger {t}");
            assert!(got.iter().any(|&v| v > 30), "the lights show");
        }
        let s = service.stats();
        assert_eq!((s.cache_misses, s.cache_hits, s.latch_timeouts), (1, 1, 0));
        // Trigger 1 never latched: no lights, counted.
        let dark = service.capture(cam, &frame(&service, cam, 1)).unwrap();
        assert!(dark.iter().all(|&v| v < 30), "no light reaches the sensor");
        assert_eq!(service.stats().latch_timeouts, 1);
    }

    #[test]
    fn frames_crop_pad_and_widen_to_the_registers() {
        let dome = dome();
        let log = LatchedLog::new();
        let config = RenderConfig {
            sensor: SensorConfig {
                noise: false,
                ..SensorConfig::default()
            },
            ..RenderConfig::default()
        };
        let service = RenderService::new(&dome, Arc::clone(&log), config).unwrap();
        let cam = dome.cameras[1].id;
        let lit: Vec<(u32, u16)> = dome.lights.iter().map(|l| (l.id, 30_000)).collect();
        let full_frame = frame(&service, cam, 0);
        let (w, h) = (full_frame.width as usize, full_frame.height as usize);
        let full = service.expose_lights(cam, &lit, &full_frame).unwrap();
        assert_eq!(full.len(), w * h);
        let crop = CameraFrame {
            width: 10,
            height: 7,
            ..full_frame
        };
        let c = service.expose_lights(cam, &lit, &crop).unwrap();
        for y in 0..7 {
            assert_eq!(&c[y * 10..y * 10 + 10], &full[y * w..y * w + 10]);
        }
        let pad = CameraFrame {
            width: w as u32 + 2,
            ..full_frame
        };
        let p = service.expose_lights(cam, &lit, &pad).unwrap();
        assert_eq!(&p[..w], &full[..w]);
        assert_eq!(&p[w..w + 2], &[0, 0]);
        let mono8 = CameraFrame {
            pixel_format: WireFormat::MONO8,
            ..full_frame
        };
        let mono16 = CameraFrame {
            pixel_format: WireFormat::MONO16,
            ..full_frame
        };
        let m8 = service.expose_lights(cam, &lit, &mono8).unwrap();
        let m16 = service.expose_lights(cam, &lit, &mono16).unwrap();
        assert_eq!(m16.len(), 2 * m8.len());
        assert!(
            m8.iter()
                .zip(m16.chunks_exact(2))
                .all(|(&a, b)| u16::from_le_bytes([b[0], b[1]]) == u16::from(a) * 257)
        );
        let odd = CameraFrame {
            pixel_format: WireFormat(0x0101_0042),
            ..full_frame
        };
        assert!(service.expose_lights(cam, &lit, &odd).is_err());
        assert_eq!(service.capture_or_black(cam, &odd).len(), w * h / 8);
        assert_eq!(service.stats().errors, 1);
    }
}
