//! Hardware-in-the-loop tests of the daemon against the simulated dome:
//! the capture pipeline drives the simulator through the production
//! drivers (LED buses over ptys, the sync generator and the USB3 Vision
//! cameras through their transports), and the tests compare what ended up
//! on disk with what the simulated controllers latched and the cameras
//! saw. The tests are in `tests/tests/`; this library holds their helpers.

use std::collections::BTreeMap;

use lightstage_schemas::{PatternKind, PatternSpec, SessionConfig, TakeLength};

/// A session config as `lightstage capture` builds it.
pub fn session(
    kind: PatternKind,
    k: u32,
    seconds: f64,
    cameras: Option<Vec<u32>>,
) -> SessionConfig {
    let mut cfg = SessionConfig::new(PatternSpec::new(kind, k), TakeLength::Seconds(seconds));
    cfg.cameras = cameras;
    cfg.exposure_us = cfg.exposure_us.min(8_000);
    cfg.photosensitivity_acknowledged = true;
    cfg
}

/// Level codes of a plan step's lit lights, as a controller latches them.
pub fn expected_lit(lights: &[u32], levels: &[f32]) -> BTreeMap<u32, u16> {
    lights
        .iter()
        .zip(levels)
        .map(|(l, v)| (*l, lightstage_drivers::led::protocol::level_code(*v)))
        .filter(|(_, code)| *code != 0)
        .collect()
}
