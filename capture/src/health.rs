//! The devices' health as the service last found it: kept, so that
//! `GET /api/v1/health` answers without reaching a device, refreshed by
//! probes on the service's own schedule while idle and before each
//! session, and overlaid with a running take's own counters for what the
//! take holds.

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use lightstage_schemas::{
    Camera, CameraCondition, CameraCounters, DeviceHealth, DomeCalibration, HealthCheck,
};

use super::camera_access::{CameraAccess, CameraGate, GateHold, probe_cameras};
use super::remote::{NodeLink, probe_node_cameras, remote_cameras};
use super::rig::Rig;

/// Cameras probed at once on this host.
pub const PROBE_THREADS: usize = 8;
/// The longest a take's start waits for probes under way on its cameras
/// (each is bounded by its driver's timeouts, well under this).
pub const PROBE_WAIT: Duration = Duration::from_secs(10);

/// What the service keeps about its devices.
#[derive(Debug)]
pub struct HealthKeeper {
    kept: Mutex<Vec<DeviceHealth>>,
    access: CameraAccess,
    gate: Arc<CameraGate>,
    /// The cameras this host reaches itself.
    local: Vec<Camera>,
    /// The calibration as the nodes reach their cameras, and how.
    node_dome: DomeCalibration,
    link: Option<NodeLink>,
    node_of: std::collections::BTreeMap<u32, String>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The key an entry is replaced by.
fn key(d: &DeviceHealth) -> (&str, u32) {
    (d.kind.as_str(), d.id)
}

impl HealthKeeper {
    /// Every device of `rig`, not probed yet.
    pub fn new(rig: &Rig) -> Self {
        let node_dome = rig.node_calibration();
        let node_of = remote_cameras(&rig.calibration);
        let local = rig.local_cameras();
        let access = rig.camera_access();
        let mut kept: Vec<DeviceHealth> = rig
            .device_uris()
            .into_iter()
            .map(|(kind, id, uri)| pending(kind, id, &uri))
            .collect();
        kept.extend(
            local
                .iter()
                .map(|c| pending("camera", c.id, &access.uri_of(c))),
        );
        kept.extend(node_dome.cameras.iter().filter_map(|c| {
            node_of.get(&c.id).map(|node| DeviceHealth {
                node: Some(node.clone()),
                ..pending("camera", c.id, &c.uri)
            })
        }));
        Self {
            kept: Mutex::new(kept),
            access,
            gate: Arc::new(CameraGate::default()),
            local,
            node_dome,
            link: rig.nodes.clone(),
            node_of,
        }
    }

    /// How the controller reaches its capture nodes, if it has any.
    pub fn node_link(&self) -> Option<&NodeLink> {
        self.link.as_ref()
    }

    /// The devices as last found.
    pub fn kept(&self) -> Vec<DeviceHealth> {
        lock(&self.kept).clone()
    }

    /// Replaces the kept entries of the devices in `fresh`.
    pub fn store(&self, fresh: &[DeviceHealth]) {
        let mut kept = lock(&self.kept);
        for f in fresh {
            match kept.iter_mut().find(|k| key(k) == key(f)) {
                Some(k) => *k = f.clone(),
                None => kept.push(f.clone()),
            }
        }
    }

    /// Holds `cameras` for a take until the hold is dropped: probes skip
    /// them, and probes under way on them are waited for first.
    pub fn hold(&self, cameras: &[u32]) -> GateHold {
        CameraGate::hold(&self.gate, cameras, PROBE_WAIT)
    }

    /// Probes `cameras` (ids; all when `None`), local ones here and node
    /// ones through their nodes, stores and returns what was found. A
    /// camera a take holds is left as kept, and returned as `busy`.
    pub fn probe(&self, cameras: Option<&[u32]>) -> Vec<DeviceHealth> {
        let wanted = |id: u32| cameras.is_none_or(|c| c.contains(&id));
        let local: Vec<Camera> = self
            .local
            .iter()
            .filter(|c| wanted(c.id))
            .cloned()
            .collect();
        let access = &self.access;
        let probe = |cam: &Camera| access.probe(cam);
        let held = |cam: &Camera| busy_camera(cam.id, &access.uri_of(cam), None, None);
        let mut found = probe_cameras(&local, PROBE_THREADS, &self.gate, &probe, &held);
        let remote: Vec<u32> = self
            .node_of
            .keys()
            .copied()
            .filter(|id| wanted(*id))
            .collect();
        if let Some(link) = &self.link
            && !remote.is_empty()
        {
            let (held, free): (Vec<u32>, Vec<u32>) =
                remote.iter().partition(|id| self.gate.is_held(**id));
            found.extend(probe_node_cameras(&self.node_dome, &free, link));
            found.extend(held.iter().filter_map(|id| {
                let c = self.node_dome.camera(*id)?;
                Some(busy_camera(
                    *id,
                    &c.uri,
                    self.node_of.get(id).cloned(),
                    None,
                ))
            }));
        }
        let probed: Vec<DeviceHealth> = found
            .iter()
            .filter(|d| d.check != HealthCheck::Busy)
            .cloned()
            .collect();
        self.store(&probed);
        found
    }

    /// The kept devices with what a running take holds shown from the
    /// take's counters: the rig's buses, outputs and sync generator, and
    /// the take's cameras.
    pub fn with_take(
        &self,
        take_id: &str,
        cameras: &BTreeSet<u32>,
        counters: &[CameraCounters],
    ) -> Vec<DeviceHealth> {
        let mut devices = self.kept();
        for d in &mut devices {
            if d.kind == "camera" {
                if cameras.contains(&d.id) {
                    let c = counters.iter().find(|c| c.camera == d.id);
                    *d = busy_camera(d.id, &d.uri, d.node.clone(), Some((take_id, c)));
                }
            } else {
                *d = DeviceHealth::known(
                    &d.kind,
                    d.id,
                    &d.uri,
                    HealthCheck::Busy,
                    true,
                    format!("held by take {take_id}, which watches it"),
                );
            }
        }
        devices
    }
}

fn pending(kind: &str, id: u32, uri: &str) -> DeviceHealth {
    DeviceHealth::known(
        kind,
        id,
        uri,
        HealthCheck::Pending,
        false,
        "not probed yet".into(),
    )
}

/// A camera a take holds, from the take's counters when there are any.
fn busy_camera(
    id: u32,
    uri: &str,
    node: Option<String>,
    counters: Option<(&str, Option<&CameraCounters>)>,
) -> DeviceHealth {
    let (ok, detail) = match counters {
        None => (true, "held by a take".to_string()),
        Some((take_id, None)) => (true, format!("take {take_id}: no counters published yet")),
        Some((take_id, Some(c))) => (
            !matches!(c.condition, CameraCondition::Stalled),
            format!(
                "take {take_id}: {}, {} frames captured, {} missing, {} mismatched",
                condition_name(c.condition),
                c.frames_captured,
                c.frames_missing,
                c.frames_mismatched
            ),
        ),
    };
    DeviceHealth {
        node,
        ..DeviceHealth::known("camera", id, uri, HealthCheck::Busy, ok, detail)
    }
}

fn condition_name(c: CameraCondition) -> &'static str {
    match c {
        CameraCondition::Waiting => "waiting",
        CameraCondition::Ok => "ok",
        CameraCondition::Behind => "behind",
        CameraCondition::Stalled => "stalled",
        CameraCondition::Incomplete => "incomplete",
        CameraCondition::Unknown => "unknown",
    }
}
