//! The devices' health as the service last found it: kept, so that
//! `GET /api/v1/health` answers without reaching a device, refreshed by
//! probes on the service's own schedule while idle and before each
//! session, and overlaid with a running take's own counters for what the
//! take holds.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lightstage_schemas::{
    Camera, CameraCondition, CameraCounters, DeviceHealth, DeviceState, DomeCalibration,
    HealthCheck,
};

use super::camera_access::{CameraAccess, CameraGate, GateHold, probe_cameras};
use super::remote::{NodeLink, probe_node_cameras, probe_nodes, remote_cameras};
use super::rig::Rig;

/// Cameras probed at once on this host.
pub const PROBE_THREADS: usize = 8;
/// The longest a take's start waits for probes under way on its cameras
/// (each is bounded by its driver's timeouts, well under this).
pub const PROBE_WAIT: Duration = Duration::from_secs(10);

/// The first retry of a device that is not present comes this long after
/// the failure; each failure after it doubles the wait, up to
/// [`RETRY_MAX`].
pub const RETRY_FIRST: Duration = Duration::from_millis(500);
pub const RETRY_MAX: Duration = Duration::from_secs(10);

/// When a device that is not present is tried next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    pub wait: Duration,
    pub next: Instant,
}

impl Backoff {
    /// After the first failure at `now`.
    pub fn first(now: Instant) -> Self {
        Self {
            wait: RETRY_FIRST,
            next: now + RETRY_FIRST,
        }
    }

    /// After one more failure at `now`: twice the wait, at most
    /// [`RETRY_MAX`].
    pub fn after_failure(self, now: Instant) -> Self {
        let wait = (self.wait * 2).min(RETRY_MAX);
        Self {
            wait,
            next: now + wait,
        }
    }
}

/// How a device's kind and id name it in the keeper.
pub type DeviceKey = (String, u32);

/// The retries due at one instant, by kind.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct DueRetries {
    /// LED buses and the sync generator (`led_bus`, `sync`), which the rig
    /// reopens itself.
    pub rig: Vec<DeviceKey>,
    pub cameras: Vec<u32>,
    pub nodes: bool,
}

impl DueRetries {
    pub fn is_empty(&self) -> bool {
        self.rig.is_empty() && self.cameras.is_empty() && !self.nodes
    }
}

/// `fresh` as the keeper stores it over `kept`: its state (a probe that
/// answered is `present`; a failure keeps the probe's `missing`, else it
/// is `error`), `since` carried over while the state holds, and the last
/// error kept after the device is back.
pub fn merge(kept: Option<&DeviceHealth>, mut fresh: DeviceHealth, now_ns: u64) -> DeviceHealth {
    fresh.state = match fresh.check {
        HealthCheck::Pending => DeviceState::Missing,
        _ if fresh.ok => DeviceState::Present,
        _ if fresh.state == DeviceState::Missing => DeviceState::Missing,
        _ => DeviceState::Error,
    };
    let since = kept
        .filter(|k| k.state == fresh.state)
        .and_then(|k| k.since_unix_ns)
        .unwrap_or(now_ns);
    fresh.since_unix_ns = Some(since);
    fresh.since = Some(lightstage_schemas::time::rfc3339_utc(since));
    // "Not probed yet" is no error.
    fresh.last_error = if fresh.ok || fresh.check == HealthCheck::Pending {
        kept.and_then(|k| k.last_error.clone())
    } else {
        Some(fresh.detail.clone())
    };
    fresh
}

/// What the service keeps about its devices.
#[derive(Debug)]
pub struct HealthKeeper {
    kept: Mutex<Vec<DeviceHealth>>,
    /// The next retry of each device that is not present.
    retries: Mutex<BTreeMap<DeviceKey, Backoff>>,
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
        if rig.nodes.is_some() {
            let nodes = node_dome.devices.iter().flat_map(|d| d.nodes.iter());
            kept.extend(nodes.enumerate().map(|(k, (name, n))| DeviceHealth {
                node: Some(name.clone()),
                ..pending("node", k as u32, &n.url)
            }));
        }
        let now_ns = lightstage_take::unix_now_ns();
        let kept = kept.into_iter().map(|d| merge(None, d, now_ns)).collect();
        Self {
            kept: Mutex::new(kept),
            retries: Mutex::new(BTreeMap::new()),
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

    /// Replaces the kept entries of the devices in `fresh` (each merged
    /// over its kept entry, [`merge`]) and schedules the next retry of
    /// each that is not present.
    pub fn store(&self, fresh: &[DeviceHealth]) {
        let now_ns = lightstage_take::unix_now_ns();
        let now = Instant::now();
        let mut kept = lock(&self.kept);
        let mut retries = lock(&self.retries);
        for f in fresh {
            let k = key(f);
            let owned = (k.0.to_owned(), k.1);
            let slot = kept.iter().position(|d| key(d) == k);
            let merged = merge(slot.map(|i| &kept[i]), f.clone(), now_ns);
            if merged.state == DeviceState::Present || merged.check == HealthCheck::Busy {
                retries.remove(&owned);
            } else {
                let next = retries
                    .get(&owned)
                    .map_or_else(|| Backoff::first(now), |b| b.after_failure(now));
                retries.insert(owned, next);
            }
            match slot {
                Some(i) => kept[i] = merged,
                None => kept.push(merged),
            }
        }
    }

    /// The devices whose retry is due at `now`. A device a take holds is
    /// never due: its cameras are left to the take, and the rig's own
    /// devices are only reopened by the caller while it holds the rig.
    /// A held camera that is due is put off to its next wait instead.
    pub fn due(&self, now: Instant) -> DueRetries {
        let mut due = DueRetries::default();
        for ((kind, id), b) in lock(&self.retries).iter_mut() {
            if b.next > now {
                continue;
            }
            match kind.as_str() {
                "camera" if self.gate.is_held(*id) => *b = b.after_failure(now),
                "camera" => due.cameras.push(*id),
                "node" => due.nodes = true,
                _ => due.rig.push((kind.clone(), *id)),
            }
        }
        due
    }

    /// Puts off the retries of `keys` to their next wait (the caller could
    /// not try them: a take has the rig).
    pub fn postpone(&self, keys: &[DeviceKey]) {
        let now = Instant::now();
        let mut retries = lock(&self.retries);
        for k in keys {
            if let Some(b) = retries.get_mut(k) {
                *b = b.after_failure(now);
            }
        }
    }

    /// When the next retry is due, if any device is not present.
    pub fn next_retry(&self) -> Option<Instant> {
        lock(&self.retries).values().map(|b| b.next).min()
    }

    /// Asks every capture node for its info and stores the answers.
    pub fn probe_nodes(&self) -> Vec<DeviceHealth> {
        let Some(link) = &self.link else {
            return Vec::new();
        };
        let found = probe_nodes(&self.node_dome, link);
        self.store(&found);
        found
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
        let now_ns = lightstage_take::unix_now_ns();
        let mut devices = self.kept();
        for d in &mut devices {
            let busy = match d.kind.as_str() {
                "camera" if cameras.contains(&d.id) => {
                    let c = counters.iter().find(|c| c.camera == d.id);
                    busy_camera(d.id, &d.uri, d.node.clone(), Some((take_id, c)))
                }
                // The rig's devices that were open when it was lent: a
                // missing one is not the take's, and stays as kept.
                "led_bus" | "led_output" | "sync" if d.state == DeviceState::Present => {
                    DeviceHealth::known(
                        &d.kind,
                        d.id,
                        &d.uri,
                        HealthCheck::Busy,
                        true,
                        format!("held by take {take_id}, which watches it"),
                    )
                }
                _ => continue,
            };
            let merged = merge(Some(&*d), busy, now_ns);
            *d = merged;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wait_doubles_from_half_a_second_to_ten() {
        let t0 = Instant::now();
        let mut b = Backoff::first(t0);
        let mut waits = vec![b.wait];
        for _ in 0..7 {
            b = b.after_failure(t0);
            waits.push(b.wait);
        }
        let ms: Vec<u128> = waits.iter().map(Duration::as_millis).collect();
        assert_eq!(ms, [500, 1000, 2000, 4000, 8000, 10_000, 10_000, 10_000]);
        assert_eq!(b.next, t0 + RETRY_MAX);
    }

    fn probed(ok: bool) -> DeviceHealth {
        let answer = if ok {
            Ok("fine".into())
        } else {
            Err("bad".into())
        };
        DeviceHealth::probed("led_bus", 2, "serial:///dev/x", answer, 5)
    }

    #[test]
    fn since_holds_while_the_state_does_and_the_last_error_outlives_it() {
        let missing = DeviceHealth::missing("led_bus", 2, "serial:///dev/x", "gone".into(), 5);
        let first = merge(None, missing.clone(), 100);
        assert_eq!(first.state, DeviceState::Missing);
        assert_eq!(first.since_unix_ns, Some(100));
        assert_eq!(first.since.as_deref(), Some("1970-01-01T00:00:00.000Z"));
        // Still missing later: since is when it went.
        let again = merge(Some(&first), missing, 200);
        assert_eq!(again.since_unix_ns, Some(100));
        // Back: present from now, the last error kept.
        let back = merge(Some(&again), probed(true), 300);
        assert_eq!(back.state, DeviceState::Present);
        assert_eq!(back.since_unix_ns, Some(300));
        assert_eq!(back.last_error.as_deref(), Some("gone"));
        // A probe that fails without saying missing is an error.
        let wrong = merge(Some(&back), probed(false), 400);
        assert_eq!(wrong.state, DeviceState::Error);
        assert_eq!(wrong.since_unix_ns, Some(400));
        assert_eq!(wrong.last_error.as_deref(), Some("bad"));
    }

    #[test]
    fn pending_is_missing_and_a_busy_device_that_answers_stays_present() {
        let pending = merge(None, super::pending("sync", 0, "hid://1:2"), 7);
        assert_eq!(pending.state, DeviceState::Missing);
        assert_eq!(pending.last_error, None);
        let present = merge(None, probed(true), 10);
        let busy = DeviceHealth::known(
            "led_bus",
            2,
            "serial:///dev/x",
            HealthCheck::Busy,
            true,
            "held".into(),
        );
        let held = merge(Some(&present), busy, 20);
        assert_eq!(held.state, DeviceState::Present);
        assert_eq!(held.since_unix_ns, Some(10));
    }
}
