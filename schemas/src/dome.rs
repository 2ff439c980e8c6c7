//! The dome calibration: where every light and camera is and how to reach it.

use std::collections::HashSet;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::{ValidationError, check_finite};

/// World axes of a calibration. Every position, normal and extrinsic in the
/// document is expressed in this frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema, Default)]
#[serde(rename_all = "snake_case")]
pub enum AxisConvention {
    /// Right-handed, millimetres, origin at the dome centre (the subject's
    /// head). `+y` points up, `+z` points out of the subject's face (the
    /// direction the subject looks), `+x` points to the subject's left.
    #[default]
    RightHandedYUpZFront,
}

/// Hardware limits of the dome, enforced at plan time before anything
/// reaches a device.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct DomeLimits {
    /// Highest instantaneous electrical power of one frame, all lit LEDs.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub max_frame_power_w: f64,
    /// Highest average power over any window of `rolling_window_ns`.
    #[schemars(extend("exclusiveMinimum" = 0))]
    pub max_rolling_power_w: f64,
    /// Window of the rolling average and of the per-LED duty.
    #[schemars(range(min = 1))]
    pub rolling_window_ns: u64,
    /// Highest fraction of any window an LED may be on, in (0, 1].
    #[schemars(extend("exclusiveMinimum" = 0), range(max = 1.0))]
    pub max_led_duty: f64,
    /// Longest take, `frames / fps` in integer nanoseconds, inclusive;
    /// 24 h by default. Checked before any per-frame work.
    #[schemars(range(min = 1))]
    pub max_take_ns: u64,
}

/// 24 hours, the default longest take.
pub const DEFAULT_MAX_TAKE_NS: u64 = 86_400_000_000_000;

impl Default for DomeLimits {
    fn default() -> Self {
        Self {
            max_frame_power_w: 1500.0,
            max_rolling_power_w: 400.0,
            rolling_window_ns: 1_000_000_000,
            max_led_duty: 0.5,
            max_take_ns: DEFAULT_MAX_TAKE_NS,
        }
    }
}

impl DomeLimits {
    pub fn validate(&self, field: &str) -> Result<(), ValidationError> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ValidationError::new(
                    format!("{field}.{name}"),
                    "a finite number > 0",
                    v,
                ))
            }
        };
        positive("max_frame_power_w", self.max_frame_power_w)?;
        positive("max_rolling_power_w", self.max_rolling_power_w)?;
        if self.rolling_window_ns == 0 {
            return Err(ValidationError::new(
                format!("{field}.rolling_window_ns"),
                "an integer > 0",
                0,
            ));
        }
        if self.max_take_ns == 0 {
            return Err(ValidationError::new(
                format!("{field}.max_take_ns"),
                "an integer > 0",
                0,
            ));
        }
        if !(self.max_led_duty > 0.0 && self.max_led_duty <= 1.0) {
            return Err(ValidationError::new(
                format!("{field}.max_led_duty"),
                "a fraction in (0, 1]",
                self.max_led_duty,
            ));
        }
        Ok(())
    }
}

/// One LED and the controller channel that drives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Light {
    pub id: u32,
    /// Position of the LED, in the calibration's world frame.
    pub position_mm: [f64; 3],
    /// Unit vector of the LED's emission axis (towards the subject).
    pub normal: [f64; 3],
    /// Index of the RS-485 bus the controller hangs on.
    pub bus: u16,
    /// Controller address on that bus.
    pub address: u16,
    /// Output channel of that controller.
    pub channel: u16,
    /// Highest level this LED may be driven to, a fraction of full drive in (0, 1].
    pub max_level: f32,
    /// Electrical power at level 1.0.
    pub watts_at_full: f32,
    /// Relative RGB output measured at calibration.
    pub rgb_gain: [f32; 3],
    /// Where a DMX output drives this light (schema version 3); a light
    /// with `dmx` is not on an RS-485 bus, and its bus fields are ignored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dmx: Option<LightDmx>,
}

/// A light's DMX slots (schema version 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LightDmx {
    /// Index into `devices.led_outputs`.
    pub output: u32,
    /// sACN: 1 to 63999; Art-Net: the 15-bit Port-Address, 0 to 32767.
    pub universe: u16,
    /// The first slot, 1 to 512 (two slots for 16 bits: coarse, then fine).
    #[schemars(range(min = 1, max = 512))]
    pub slot: u16,
    /// 8 or 16.
    pub bits: u8,
    /// Optional response curve: the slot value for a level is
    /// `round(level^gamma × full scale)`; 1 (linear) when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
}

/// A DMX-over-Ethernet output (schema version 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LedOutput {
    /// `sacn://HOST[:PORT]` or `artnet://HOST[:PORT]`.
    #[schemars(length(max = 2048))]
    pub url: String,
    /// Frames a second the receiver can take (an sACN-to-DMX512 gateway
    /// manages about 44 for a full universe); a faster plan is refused.
    #[serde(default = "default_max_refresh_hz")]
    pub max_refresh_hz: f64,
}

/// The refresh rate a DMX512 line sustains with a full universe.
pub const DEFAULT_MAX_REFRESH_HZ: f64 = 44.0;

fn default_max_refresh_hz() -> f64 {
    DEFAULT_MAX_REFRESH_HZ
}

/// Lens distortion models, with their coefficient order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum DistortionModel {
    /// No distortion; no coefficients.
    None,
    /// Brown-Conrady as in OpenCV: `[k1, k2, p1, p2, k3]`.
    RadialTangential,
}

impl DistortionModel {
    pub fn coefficient_count(self) -> usize {
        match self {
            Self::None => 0,
            Self::RadialTangential => 5,
        }
    }
}

/// Pixel formats by their GenICam PFNC names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
pub enum PixelFormat {
    Mono8,
    BayerRG8,
    BayerGR8,
    BayerGB8,
    BayerBG8,
    RGB8,
}

impl PixelFormat {
    /// The 32-bit PFNC code, as a GigE Vision or USB3 Vision device reports it.
    pub fn pfnc_code(self) -> u32 {
        match self {
            Self::Mono8 => 0x0108_0001,
            Self::BayerGR8 => 0x0108_0008,
            Self::BayerRG8 => 0x0108_0009,
            Self::BayerGB8 => 0x0108_000A,
            Self::BayerBG8 => 0x0108_000B,
            Self::RGB8 => 0x0218_0014,
        }
    }

    pub fn from_pfnc_code(code: u32) -> Option<Self> {
        [
            Self::Mono8,
            Self::BayerRG8,
            Self::BayerGR8,
            Self::BayerGB8,
            Self::BayerBG8,
            Self::RGB8,
        ]
        .into_iter()
        .find(|f| f.pfnc_code() == code)
    }

    pub fn bytes_per_pixel(self) -> usize {
        match self {
            Self::RGB8 => 3,
            _ => 1,
        }
    }

    /// Colour of the top-left 2x2 cell, row-major, for Bayer formats.
    /// PFNC names the pattern by its first two rows read left to right.
    pub fn bayer_cell(self) -> Option<[char; 4]> {
        match self {
            Self::BayerRG8 => Some(['R', 'G', 'G', 'B']),
            Self::BayerGR8 => Some(['G', 'R', 'B', 'G']),
            Self::BayerGB8 => Some(['G', 'B', 'R', 'G']),
            Self::BayerBG8 => Some(['B', 'G', 'G', 'R']),
            Self::Mono8 | Self::RGB8 => None,
        }
    }
}

/// Widest and tallest camera image a calibration may declare (the largest
/// machine-vision sensors are about 14k pixels wide). It keeps width x
/// height x bytes per pixel, and the buffers sized by it, sane.
pub const MAX_CAMERA_SIDE_PX: u32 = 16_384;

/// One camera: intrinsics, extrinsics, sensor and how to reach it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Camera {
    pub id: u32,
    pub serial: String,
    /// Intrinsic matrix, row-major, pixels. The pixel centre convention is
    /// that pixel (0, 0) covers [0, 1) x [0, 1), so its centre is (0.5, 0.5).
    #[serde(rename = "K")]
    pub k: [[f64; 3]; 3],
    pub distortion_model: DistortionModel,
    /// Coefficients in the order `distortion_model` documents.
    pub distortion: Vec<f64>,
    /// Rigid transform from world to camera coordinates, row-major, mm. The
    /// camera frame is OpenCV's: `+x` right, `+y` down, `+z` forward.
    pub camera_from_world: [[f64; 4]; 4],
    /// Pixels, 1..=16384 (`MAX_CAMERA_SIDE_PX`).
    #[schemars(range(min = 1, max = 16384))]
    pub width: u32,
    /// Pixels, 1..=16384 (`MAX_CAMERA_SIDE_PX`).
    #[schemars(range(min = 1, max = 16384))]
    pub height: u32,
    pub pixel_format: PixelFormat,
    /// Sensor offset in raw digital numbers, subtracted on export. Absent in
    /// older calibrations, where it reads as 0.
    #[serde(default)]
    pub black_level_dn: f64,
    /// Per-channel RGB gains that white-balance the sensor's linear output.
    /// Recorded on export, never applied there. Absent reads as `[1, 1, 1]`.
    #[serde(default = "unit_white_balance")]
    pub white_balance: [f64; 3],
    /// Where the camera is reached: `sim://dome/camera/N`, `u3v://VID:PID/serial`,
    /// `gige://ADDR`.
    pub uri: String,
}

impl Camera {
    /// Centre of projection in world coordinates.
    pub fn position_mm(&self) -> [f64; 3] {
        let m = &self.camera_from_world;
        // c = -R^T t
        let t = [m[0][3], m[1][3], m[2][3]];
        std::array::from_fn(|j| -(0..3).map(|i| m[i][j] * t[i]).sum::<f64>())
    }

    /// Viewing direction (camera `+z`) in world coordinates.
    pub fn forward(&self) -> [f64; 3] {
        let m = &self.camera_from_world;
        [m[2][0], m[2][1], m[2][2]]
    }
}

/// The calibration of a whole dome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DomeCalibration {
    /// Version of this document's format; see the crate docs for the policy.
    #[serde(default = "default_version")]
    pub schema_version: u32,
    /// A name for the rig, e.g. `sim-460x140`.
    pub name: String,
    /// Radius of the sphere the lights and cameras sit on.
    pub radius_mm: f64,
    pub axis_convention: AxisConvention,
    #[serde(default)]
    pub limits: DomeLimits,
    pub lights: Vec<Light>,
    pub cameras: Vec<Camera>,
    /// Where the rig's controllers are plugged in; needed to capture on
    /// real hardware (`lightstage serve --dome FILE`), absent for the
    /// simulated dome, which wires its own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub devices: Option<DomeDevices>,
}

/// The device URIs of a real rig (cameras carry their own `uri`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DomeDevices {
    /// The sync generator, e.g. `hid://16c0:05df`; absent on a rig whose
    /// lights are all on DMX outputs, which is software-timed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sync: Option<String>,
    /// LED bus number to its port, e.g. `serial:///dev/ttyUSB0?baud=3000000`.
    #[serde(default)]
    pub led_buses: std::collections::BTreeMap<u16, String>,
    /// DMX-over-Ethernet outputs (schema version 3), which lights name by
    /// index in their `dmx`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub led_outputs: Vec<LedOutput>,
    /// Capture nodes by name (schema version 2): each ingests the cameras
    /// it lists; a camera listed under none is the controller's own.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub nodes: std::collections::BTreeMap<String, crate::nodes::NodeAssignment>,
}

fn unit_white_balance() -> [f64; 3] {
    [1.0; 3]
}

fn default_version() -> u32 {
    crate::SCHEMA_VERSION
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

impl DomeCalibration {
    pub fn light(&self, id: u32) -> Option<&Light> {
        self.lights.iter().find(|l| l.id == id)
    }

    pub fn camera(&self, id: u32) -> Option<&Camera> {
        self.cameras.iter().find(|c| c.id == id)
    }

    /// Checks every value against its allowed range. The first problem found
    /// is returned, naming its field.
    pub fn validate(&self) -> Result<(), ValidationError> {
        if self.schema_version > crate::SCHEMA_VERSION {
            return Err(ValidationError::new(
                "schema_version",
                format!("at most {}", crate::SCHEMA_VERSION),
                self.schema_version,
            ));
        }
        if !(self.radius_mm.is_finite() && self.radius_mm > 0.0) {
            return Err(ValidationError::new(
                "radius_mm",
                "a finite number > 0",
                self.radius_mm,
            ));
        }
        self.limits.validate("limits")?;
        if self.lights.is_empty() {
            return Err(ValidationError::new(
                "lights",
                "at least one light",
                "an empty list",
            ));
        }
        let mut ids = HashSet::new();
        let mut channels = HashSet::new();
        for (i, l) in self.lights.iter().enumerate() {
            let f = |name: &str| format!("lights[{i}].{name}");
            if !ids.insert(l.id) {
                return Err(ValidationError::new(
                    f("id"),
                    "an id unique among the lights",
                    l.id,
                ));
            }
            if l.dmx.is_none() && !channels.insert((l.bus, l.address, l.channel)) {
                return Err(ValidationError::new(
                    f("channel"),
                    "a (bus, address, channel) triple unique among the lights",
                    format!("({}, {}, {})", l.bus, l.address, l.channel),
                ));
            }
            check_finite(&f("position_mm"), &l.position_mm)?;
            check_finite(&f("normal"), &l.normal)?;
            let n = norm(l.normal);
            if (n - 1.0).abs() > 1e-3 {
                return Err(ValidationError::new(
                    f("normal"),
                    "a unit vector",
                    format!("length {n}"),
                ));
            }
            if !(l.max_level > 0.0 && l.max_level <= 1.0) {
                return Err(ValidationError::new(
                    f("max_level"),
                    "a fraction in (0, 1]",
                    l.max_level,
                ));
            }
            if !(l.watts_at_full.is_finite() && l.watts_at_full >= 0.0) {
                return Err(ValidationError::new(
                    f("watts_at_full"),
                    "a finite number >= 0",
                    l.watts_at_full,
                ));
            }
            if let Some(g) = l.rgb_gain.iter().find(|g| !(g.is_finite() && **g >= 0.0)) {
                return Err(ValidationError::new(
                    f("rgb_gain"),
                    "finite numbers >= 0",
                    g,
                ));
            }
        }
        let mut ids = HashSet::new();
        for (i, c) in self.cameras.iter().enumerate() {
            let f = |name: &str| format!("cameras[{i}].{name}");
            if !ids.insert(c.id) {
                return Err(ValidationError::new(
                    f("id"),
                    "an id unique among the cameras",
                    c.id,
                ));
            }
            for (name, v) in [("width", c.width), ("height", c.height)] {
                if !(1..=MAX_CAMERA_SIDE_PX).contains(&v) {
                    return Err(ValidationError::new(
                        f(name),
                        format!("an integer in 1..={MAX_CAMERA_SIDE_PX}"),
                        v,
                    ));
                }
            }
            check_finite(&f("K"), c.k.as_flattened())?;
            if !(c.k[0][0] > 0.0 && c.k[1][1] > 0.0)
                || c.k[2] != [0.0, 0.0, 1.0]
                || c.k[1][0] != 0.0
            {
                return Err(ValidationError::new(
                    f("K"),
                    "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0",
                    format!("{:?}", c.k),
                ));
            }
            if c.distortion.len() != c.distortion_model.coefficient_count() {
                return Err(ValidationError::new(
                    f("distortion"),
                    format!(
                        "{} coefficients for {:?}",
                        c.distortion_model.coefficient_count(),
                        c.distortion_model
                    ),
                    format!("{} coefficients", c.distortion.len()),
                ));
            }
            check_finite(&f("distortion"), &c.distortion)?;
            if !(c.black_level_dn.is_finite() && (0.0..=65535.0).contains(&c.black_level_dn)) {
                return Err(ValidationError::new(
                    f("black_level_dn"),
                    "a number in 0..=65535",
                    c.black_level_dn,
                ));
            }
            if let Some(g) = c
                .white_balance
                .iter()
                .find(|g| !(g.is_finite() && **g > 0.0))
            {
                return Err(ValidationError::new(
                    f("white_balance"),
                    "finite gains > 0",
                    g,
                ));
            }
            check_finite(&f("camera_from_world"), c.camera_from_world.as_flattened())?;
            let m = &c.camera_from_world;
            if m[3] != [0.0, 0.0, 0.0, 1.0] {
                return Err(ValidationError::new(
                    f("camera_from_world"),
                    "a rigid transform with last row [0, 0, 0, 1]",
                    format!("{:?}", m[3]),
                ));
            }
            for a in 0..3 {
                for b in 0..3 {
                    let dot: f64 = (0..3).map(|k| m[a][k] * m[b][k]).sum();
                    let want = if a == b { 1.0 } else { 0.0 };
                    if (dot - want).abs() > 1e-6 {
                        return Err(ValidationError::new(
                            f("camera_from_world"),
                            "an orthonormal rotation block",
                            format!("row {a} . row {b} = {dot}"),
                        ));
                    }
                }
            }
            if !c.uri.contains("://") {
                return Err(ValidationError::new(
                    f("uri"),
                    "a URI such as sim://dome/camera/0",
                    &c.uri,
                ));
            }
        }
        self.validate_nodes()?;
        self.validate_dmx()
    }

    /// `devices.led_outputs` and each light's `dmx`: version 3, URLs,
    /// refresh rates, output indexes, bits, slot ranges and overlaps.
    fn validate_dmx(&self) -> Result<(), ValidationError> {
        let outputs = self
            .devices
            .as_ref()
            .map_or(&[][..], |d| d.led_outputs.as_slice());
        let uses_dmx = !outputs.is_empty() || self.lights.iter().any(|l| l.dmx.is_some());
        if uses_dmx && self.schema_version < 3 {
            return Err(ValidationError::new(
                "schema_version",
                "at least 3 for DMX outputs",
                self.schema_version,
            ));
        }
        for (i, o) in outputs.iter().enumerate() {
            let f = |name: &str| format!("devices.led_outputs[{i}].{name}");
            let scheme_ok = ["sacn://", "artnet://"].iter().any(|s| {
                o.url
                    .strip_prefix(s)
                    .is_some_and(|h| !h.is_empty() && !h.contains('/'))
            });
            if !scheme_ok || o.url.len() > 2048 {
                return Err(ValidationError::new(
                    f("url"),
                    "sacn://HOST[:PORT] or artnet://HOST[:PORT]",
                    &o.url,
                ));
            }
            if !(o.max_refresh_hz.is_finite() && o.max_refresh_hz > 0.0) {
                return Err(ValidationError::new(
                    f("max_refresh_hz"),
                    "a finite number > 0",
                    o.max_refresh_hz,
                ));
            }
        }
        let mut slots: std::collections::BTreeMap<(u32, u16, u16), u32> = Default::default();
        for (i, l) in self.lights.iter().enumerate() {
            let Some(d) = &l.dmx else { continue };
            let f = |name: &str| format!("lights[{i}].dmx.{name}");
            let Some(output) = outputs.get(d.output as usize) else {
                return Err(ValidationError::new(
                    f("output"),
                    format!("an index into devices.led_outputs (0..{})", outputs.len()),
                    d.output,
                ));
            };
            let width: u32 = match d.bits {
                8 => 1,
                16 => 2,
                other => return Err(ValidationError::new(f("bits"), "8 or 16", other)),
            };
            let universes = if output.url.starts_with("artnet://") {
                (0, 0x7fff, "0..=32767 on an Art-Net output")
            } else {
                (1, 63999, "1..=63999 on an sACN output")
            };
            if !(universes.0..=universes.1).contains(&d.universe) {
                return Err(ValidationError::new(f("universe"), universes.2, d.universe));
            }
            if d.slot == 0 || u32::from(d.slot) + width - 1 > 512 {
                return Err(ValidationError::new(
                    f("slot"),
                    format!("1..={} for {} bits", 513 - width, d.bits),
                    d.slot,
                ));
            }
            if let Some(g) = d.gamma
                && !(g.is_finite() && g > 0.0)
            {
                return Err(ValidationError::new(f("gamma"), "a finite number > 0", g));
            }
            for s in d.slot..d.slot + width as u16 {
                if let Some(other) = slots.insert((d.output, d.universe, s), l.id) {
                    return Err(ValidationError::new(
                        f("slot"),
                        "slots no other light uses",
                        format!(
                            "slot {s} of universe {} on output {} is also light {other}'s",
                            d.universe, d.output
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `devices.nodes`: version 2, plain names, HTTP URLs, and every listed
    /// camera in the dome and under one node only.
    fn validate_nodes(&self) -> Result<(), ValidationError> {
        let Some(nodes) = self.devices.as_ref().map(|d| &d.nodes) else {
            return Ok(());
        };
        if nodes.is_empty() {
            return Ok(());
        }
        if self.schema_version < 2 {
            return Err(ValidationError::new(
                "schema_version",
                "at least 2 for devices.nodes",
                self.schema_version,
            ));
        }
        if nodes.len() > crate::nodes::MAX_NODES {
            return Err(ValidationError::new(
                "devices.nodes",
                format!("at most {} nodes", crate::nodes::MAX_NODES),
                nodes.len(),
            ));
        }
        let mut owner: std::collections::BTreeMap<u32, &str> = Default::default();
        for (name, node) in nodes {
            let f = |field: &str| format!("devices.nodes.{name}.{field}");
            if !crate::nodes::valid_node_name(name) {
                return Err(ValidationError::new(
                    "devices.nodes",
                    format!(
                        "names of 1..={} letters, digits, '-' or '_', not `{}`",
                        crate::nodes::MAX_NODE_NAME_LEN,
                        crate::nodes::CONTROLLER_PART
                    ),
                    name,
                ));
            }
            let url_ok = (node.url.starts_with("http://") || node.url.starts_with("https://"))
                && node.url.len() <= 2048
                && node.url.split("://").nth(1).is_some_and(|h| !h.is_empty());
            if !url_ok {
                return Err(ValidationError::new(
                    f("url"),
                    "an http:// or https:// URL of at most 2048 bytes",
                    &node.url,
                ));
            }
            check_node_tls(
                self.schema_version,
                &f,
                &node.url,
                node.tls_sha256.as_deref(),
            )?;
            if node.cameras.is_empty() {
                return Err(ValidationError::new(
                    f("cameras"),
                    "at least one camera",
                    "[]",
                ));
            }
            for id in &node.cameras {
                if self.camera(*id).is_none() {
                    return Err(ValidationError::new(
                        f("cameras"),
                        "ids of the dome's cameras",
                        id,
                    ));
                }
                if let Some(other) = owner.insert(*id, name) {
                    return Err(ValidationError::new(
                        f("cameras"),
                        "each camera under one node",
                        format!("camera {id} is also under {other}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Reads a calibration file and validates it.
    pub fn read(path: &std::path::Path) -> Result<Self, crate::DocumentError> {
        let dome: Self = crate::read_json_file(path)?;
        if dome.schema_version > crate::SCHEMA_VERSION {
            return Err(crate::DocumentError::UnsupportedVersion {
                document: path.display().to_string(),
                found: dome.schema_version,
                supported: crate::SCHEMA_VERSION,
            });
        }
        dome.validate()
            .map_err(|e| crate::DocumentError::invalid(path.display().to_string(), e))?;
        Ok(dome)
    }
}

/// A node's `tls_sha256` against its URL: `https://` needs one (the
/// certificate is pinned, never looked up), `http://` takes none, and the
/// field is schema version 6.
fn check_node_tls(
    version: u32,
    field: &dyn Fn(&str) -> String,
    url: &str,
    tls_sha256: Option<&str>,
) -> Result<(), ValidationError> {
    let https = url.starts_with("https://");
    match tls_sha256 {
        None if https => Err(ValidationError::new(
            field("tls_sha256"),
            "the SHA-256 of the node's certificate for an https:// node (`lightstage certs make` prints it)",
            "absent",
        )),
        None => Ok(()),
        Some(_) if version < 6 => Err(ValidationError::new(
            "schema_version",
            "at least 6 for devices.nodes.*.tls_sha256",
            version,
        )),
        Some(pin) if !https => Err(ValidationError::new(
            field("tls_sha256"),
            "only with an https:// url (a plain http:// node has no certificate)",
            pin,
        )),
        Some(pin) => crate::nodes::parse_tls_sha256(pin)
            .map(|_| ())
            .map_err(|_| {
                ValidationError::new(field("tls_sha256"), crate::nodes::TLS_SHA256_LIMIT, pin)
            }),
    }
}
