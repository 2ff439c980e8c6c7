//! What the device tests share: the small dome both sides use, by-id
//! links re-pointed as udev does, the controller's calibration, and a rig
//! over a simulated dome in the test's own process.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;

use lightstage_schemas::{DomeCalibration, DomeDevices, PixelFormat, SimDomeSpec};

/// Where `sim serve`'s cameras bind (camera `i` at `.i+1`), and the
/// separate camera: addresses no other test of the workspace uses.
pub const SIM_GIGE_BASE: &str = "127.0.29.0";
pub const LONE_CAMERA: &str = "127.0.29.100";
/// The camera the separate process is.
pub const LONE_ID: u32 = 3;
pub const BAUD: u32 = 3_000_000;

/// The dome both sides use: 4 cameras at the simulated GigE camera's size
/// (256x128 Bayer RG8), 40 lights on 2 buses.
pub fn small_dome() -> DomeCalibration {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec {
        lights: 40,
        cameras: 4,
        buses: 2,
        ..SimDomeSpec::default()
    });
    for cam in &mut dome.cameras {
        let (sx, sy) = (256.0 / f64::from(cam.width), 128.0 / f64::from(cam.height));
        for v in &mut cam.k[0] {
            *v *= sx;
        }
        for v in &mut cam.k[1] {
            *v *= sy;
        }
        cam.width = 256;
        cam.height = 128;
        cam.pixel_format = PixelFormat::BayerRG8;
    }
    dome
}

/// Points `links/bus-N` at `target` in one rename, as udev re-points a
/// by-id link (no moment without a link once one exists).
pub fn point_link(links: &Path, bus: u16, target: &Path) {
    let link = links.join(format!("bus-{bus}"));
    let staged = links.join(format!(".bus-{bus}.new"));
    let _ = std::fs::remove_file(&staged);
    std::os::unix::fs::symlink(target, &staged).unwrap();
    std::fs::rename(&staged, &link).unwrap();
}

/// Removes `links/bus-N`, as udev removes a by-id link when its device
/// goes (a dangling link could otherwise reach whatever pty reuses the
/// number, here another test's).
pub fn remove_link(links: &Path, bus: u16) {
    let _ = std::fs::remove_file(links.join(format!("bus-{bus}")));
}

/// The controller's calibration: no sync generator (software-timed), the
/// buses behind `links`, cameras 0-2 on `sim serve`, camera 3 alone.
pub fn controller_dome(dome: &DomeCalibration, links: &Path) -> DomeCalibration {
    let mut dome = dome.clone();
    let base: std::net::Ipv4Addr = SIM_GIGE_BASE.parse().unwrap();
    for cam in &mut dome.cameras {
        cam.uri = if cam.id == LONE_ID {
            format!("gige://{LONE_CAMERA}")
        } else {
            let addr = u32::from(base) + cam.id + 1;
            format!("gige://{}", std::net::Ipv4Addr::from(addr))
        };
    }
    let buses: std::collections::BTreeSet<u16> = dome.lights.iter().map(|l| l.bus).collect();
    dome.devices = Some(DomeDevices {
        sync: None,
        led_buses: buses
            .iter()
            .map(|b| {
                let path = links.join(format!("bus-{b}"));
                (*b, format!("serial://{}?baud={BAUD}", path.display()))
            })
            .collect(),
        led_outputs: Vec::new(),
        nodes: BTreeMap::new(),
    });
    dome
}

pub fn health_of<'a>(
    found: &'a [lightstage_schemas::DeviceHealth],
    kind: &str,
    id: u32,
) -> &'a lightstage_schemas::DeviceHealth {
    found
        .iter()
        .find(|d| d.kind == kind && d.id == id)
        .unwrap_or_else(|| panic!("no {kind} {id} in {found:?}"))
}

/// A rig of the controller's calibration over a simulated dome in this
/// process: its buses reached through links to the boards' ptys.
pub fn linked_rig(
    links: &Path,
) -> (
    lightstage_simulator::dome::SimDome,
    lightstage_capture::rig::Rig,
) {
    let dome = small_dome();
    let sim = lightstage_simulator::dome::SimDome::start(&dome, BAUD).unwrap();
    for board in &sim.leds.boards {
        point_link(links, board.bus(), board.path());
    }
    let controller = controller_dome(&dome, links);
    let rig =
        lightstage_capture::rig::Rig::open_hardware_tolerant(&controller, "linked".into()).unwrap();
    (sim, rig)
}
