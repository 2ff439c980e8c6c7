//! The console's views of the dome: the map of lights and cameras, and the
//! step the dome shows now (planned, and latched where the simulator
//! reports it). Pure functions over the calibration and a run's live view.

use lightstage_drivers::led::protocol::LEVEL_FULL;
use lightstage_schemas::{
    DomeCalibration, DomeLayout, DomeStep, LayoutCamera, LayoutPoint, LitLight,
};
use lightstage_simulator::latched::LatchedLog;

use super::live::Live;

fn point(id: u32, direction: [f64; 3]) -> LayoutPoint {
    let (lon, lat) = lightstage_patterns::lon_lat(direction);
    let (x, y) = lightstage_patterns::map_point(direction);
    LayoutPoint {
        id,
        lon_deg: lon.to_degrees(),
        lat_deg: lat.to_degrees(),
        x,
        y,
    }
}

/// Every light and camera of `dome` on the preview's map.
pub fn layout(label: &str, dome: &DomeCalibration) -> DomeLayout {
    let nodes = super::remote::remote_cameras(dome);
    let lights = dome
        .lights
        .iter()
        .map(|l| {
            point(
                l.id,
                lightstage_patterns::direction_of(l.position_mm, l.normal),
            )
        })
        .collect();
    let cameras = dome
        .cameras
        .iter()
        .map(|c| {
            let p = point(
                c.id,
                lightstage_patterns::direction_of(c.position_mm(), [0.0, 0.0, 1.0]),
            );
            LayoutCamera {
                id: c.id,
                node: nodes.get(&c.id).cloned(),
                lon_deg: p.lon_deg,
                lat_deg: p.lat_deg,
                x: p.x,
                y: p.y,
            }
        })
        .collect();
    DomeLayout {
        dome: label.to_owned(),
        lights,
        cameras,
    }
}

/// The dome while no take runs: dark.
pub fn idle_step() -> DomeStep {
    DomeStep {
        take_id: None,
        frame: None,
        kind: None,
        pattern: None,
        fully_lit_every: None,
        planned: Vec::new(),
        latched: None,
    }
}

/// The frame just triggered in `take_id`'s run: its planned lights, and
/// what the controllers latched at that edge when `latched` is known.
pub fn current_step(take_id: &str, live: &Live, latched: Option<&LatchedLog>) -> DomeStep {
    let mut step = DomeStep {
        take_id: Some(take_id.to_owned()),
        fully_lit_every: Some(live.fully_lit_every()),
        ..idle_step()
    };
    let Some(frame) = live.triggered().checked_sub(1) else {
        return step;
    };
    step.frame = Some(frame);
    if let Some(recent) = live.step(frame) {
        step.kind = Some(recent.kind);
        step.pattern = Some(recent.pattern);
        if recent.level > 0.0 {
            step.planned = recent
                .lights
                .iter()
                .map(|l| LitLight {
                    light: *l,
                    level: f64::from(recent.level),
                })
                .collect();
        }
    }
    step.latched = latched
        .and_then(|log| log.lit_codes_if_latched(frame))
        .map(|codes| {
            codes
                .into_iter()
                .map(|(light, code)| LitLight {
                    light,
                    level: f64::from(code) / f64::from(LEVEL_FULL),
                })
                .collect()
        });
    step
}
