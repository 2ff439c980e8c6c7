//! Features by register, without GenApi.
//!
//! A real camera describes its features in a GenICam XML file; interpreting
//! it arrives with the GigE Vision issue. Until then the driver maps the
//! named features through a small register table. [`SIM_FEATURE_TABLE`] is
//! the table of the simulated camera (`simulator::u3v_camera`): it does
//! **not** describe any real camera.

use crate::camera::{Feature, PixelFormat};

/// How a feature's register is interpreted (all registers are u32 LE).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FeatureKind {
    /// An unsigned integer register with an inclusive range.
    Integer { min: i64, max: i64 },
    /// An IEEE-754 f32 register with an inclusive range.
    Float { min: f64, max: f64 },
    /// Named entries and the register value of each.
    Enumeration(&'static [(&'static str, u32)]),
    /// Writing 1 runs the command.
    Command,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureEntry {
    pub feature: Feature,
    pub address: u64,
    pub kind: FeatureKind,
}

/// Base address of the simulated camera's feature registers.
pub const SIM_FEATURE_BASE: u64 = 0x0001_0000;

pub const PIXEL_FORMAT_ENTRIES: &[(&str, u32)] = &[
    ("Mono8", PixelFormat::MONO8.0),
    ("BayerRG8", PixelFormat::BAYER_RG8.0),
    ("Mono16", PixelFormat::MONO16.0),
];
pub const TRIGGER_MODE_ENTRIES: &[(&str, u32)] = &[("Off", 0), ("On", 1)];
pub const TRIGGER_SOURCE_ENTRIES: &[(&str, u32)] = &[("Software", 0), ("Line0", 1)];

/// The simulated camera's register table (see `docs/protocols/u3v.md`).
pub const SIM_FEATURE_TABLE: &[FeatureEntry] = &[
    FeatureEntry {
        feature: Feature::Width,
        address: SIM_FEATURE_BASE,
        kind: FeatureKind::Integer { min: 1, max: 4096 },
    },
    FeatureEntry {
        feature: Feature::Height,
        address: SIM_FEATURE_BASE + 0x04,
        kind: FeatureKind::Integer { min: 1, max: 4096 },
    },
    FeatureEntry {
        feature: Feature::PixelFormat,
        address: SIM_FEATURE_BASE + 0x08,
        kind: FeatureKind::Enumeration(PIXEL_FORMAT_ENTRIES),
    },
    FeatureEntry {
        feature: Feature::ExposureTime,
        address: SIM_FEATURE_BASE + 0x0C,
        kind: FeatureKind::Float {
            min: 10.0,
            max: 1_000_000.0,
        },
    },
    FeatureEntry {
        feature: Feature::Gain,
        address: SIM_FEATURE_BASE + 0x10,
        kind: FeatureKind::Float {
            min: 0.0,
            max: 24.0,
        },
    },
    FeatureEntry {
        feature: Feature::TriggerMode,
        address: SIM_FEATURE_BASE + 0x14,
        kind: FeatureKind::Enumeration(TRIGGER_MODE_ENTRIES),
    },
    FeatureEntry {
        feature: Feature::TriggerSource,
        address: SIM_FEATURE_BASE + 0x18,
        kind: FeatureKind::Enumeration(TRIGGER_SOURCE_ENTRIES),
    },
    FeatureEntry {
        feature: Feature::AcquisitionStart,
        address: SIM_FEATURE_BASE + 0x1C,
        kind: FeatureKind::Command,
    },
    FeatureEntry {
        feature: Feature::AcquisitionStop,
        address: SIM_FEATURE_BASE + 0x20,
        kind: FeatureKind::Command,
    },
    FeatureEntry {
        feature: Feature::TriggerSoftware,
        address: SIM_FEATURE_BASE + 0x24,
        kind: FeatureKind::Command,
    },
];

/// Chunk id of the simulated camera's trigger-counter chunk (u64 LE data).
pub const SIM_CHUNK_TRIGGER_COUNTER: u32 = 0x4C53_0001;
/// Chunk id of the image chunk in the simulated camera's chunk payload.
pub const SIM_CHUNK_IMAGE: u32 = 0x4C53_0000;

pub fn lookup(table: &[FeatureEntry], feature: Feature) -> Option<&FeatureEntry> {
    table.iter().find(|e| e.feature == feature)
}
