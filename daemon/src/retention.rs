//! Disk retention for `lightstage serve --retain POLICY` (`docs/storage.md`,
//! "Retention"): the passes of `lightstage_store::retention` run against
//! the service's takes directory, on a thread of their own at start, every
//! [`RETENTION_EVERY`] and after each offload, and on the session's own
//! thread before a session would be refused for disk space. Every deletion
//! is logged.
//!
//! The policy, the choice and the verification are the store crate's; this
//! module decides when a pass runs, what it must not touch (the service's
//! running and planned takes), and remembers takes whose copy did not
//! check out, so they are not fetched again from the bucket on every pass.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use lightstage_schemas::RetentionReason;
use lightstage_store::retention::{CopyCheck, Pass, PassEvent, PassReport, RetainPolicy, run_pass};

use crate::log;
use crate::service::DomeService;

/// How often a pass runs besides after each offload.
pub const RETENTION_EVERY: Duration = Duration::from_secs(60);
/// How long a take whose copy did not check out is left alone (unless it
/// is offloaded again): each check fetches the whole take from the bucket.
pub const RECHECK_AFTER: Duration = Duration::from_secs(600);

/// The daemon's name on the log lines.
const SOURCE: &str = "lightstage";

/// Why a pass runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Trigger {
    /// At start, and every [`RETENTION_EVERY`].
    Periodic,
    /// The offload of this take has just finished.
    Offloaded(String),
    /// A session needs this many bytes free and does not fit.
    Session { need_bytes: u64 },
}

/// What passes remember between them.
#[derive(Debug, Default)]
struct Memory {
    /// Takes whose copy did not check out, and when.
    unverified: BTreeMap<String, Instant>,
    /// Whether the last pass ended with free space under the floor.
    under_floor: bool,
}

/// Retention over one service's takes.
pub struct Retention {
    policy: RetainPolicy,
    check: Arc<dyn CopyCheck>,
    /// Held through each pass: one at a time.
    memory: Mutex<Memory>,
}

impl std::fmt::Debug for Retention {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Retention")
            .field("policy", &self.policy.to_string())
            .finish_non_exhaustive()
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Wakes the retention thread; dropping every one ends it.
#[derive(Debug, Clone)]
pub struct Waker(mpsc::Sender<Trigger>);

impl Waker {
    /// A pass now, for `take_id` just offloaded.
    pub fn offloaded(&self, take_id: &str) {
        let _ = self.0.send(Trigger::Offloaded(take_id.to_owned()));
    }
}

impl Retention {
    pub fn new(policy: RetainPolicy, check: Arc<dyn CopyCheck>) -> Self {
        Self {
            policy,
            check,
            memory: Mutex::new(Memory::default()),
        }
    }

    pub fn policy(&self) -> &RetainPolicy {
        &self.policy
    }

    /// Runs passes on a thread of its own: one now, one each `every`, and
    /// one for each [`Waker::offloaded`]. It holds `service` until every
    /// waker is dropped.
    pub fn start(self: Arc<Self>, service: DomeService, every: Duration) -> std::io::Result<Waker> {
        let (tx, rx) = mpsc::channel();
        std::thread::Builder::new()
            .name("retention".into())
            .spawn(move || {
                let mut trigger = Trigger::Periodic;
                loop {
                    self.pass(&service, &trigger);
                    trigger = match rx.recv_timeout(every) {
                        Ok(t) => t,
                        Err(mpsc::RecvTimeoutError::Timeout) => Trigger::Periodic,
                        Err(mpsc::RecvTimeoutError::Disconnected) => return,
                    };
                }
            })?;
        Ok(Waker(tx))
    }

    /// One pass, now, on the caller's thread (after any pass under way).
    /// Errors are logged, not returned: retention never fails a caller.
    pub fn pass(&self, service: &DomeService, trigger: &Trigger) -> Option<PassReport> {
        let mut memory = lock(&self.memory);
        if let Trigger::Offloaded(id) = trigger {
            memory.unverified.remove(id);
        }
        memory
            .unverified
            .retain(|_, at| at.elapsed() < RECHECK_AFTER);
        let mut skip = service.takes_in_use();
        skip.extend(memory.unverified.keys().cloned());
        let root: PathBuf = service.takes_root().to_owned();
        let free = || lightstage_take::free_bytes(&root);
        let session_bytes = match trigger {
            Trigger::Session { need_bytes } => Some(*need_bytes),
            _ => None,
        };
        let pass = Pass {
            policy: &self.policy,
            takes_root: &root,
            check: self.check.as_ref(),
            free_bytes: &free,
            now_unix_ns: lightstage_take::unix_now_ns(),
            session_bytes,
            skip: &skip,
        };
        let mut on_event = |event: &PassEvent| {
            log_event(event);
            match event {
                PassEvent::Deleted {
                    take_id, location, ..
                } => service.set_take_location(take_id, location),
                PassEvent::NotVerified { take_id, .. } => {
                    memory.unverified.insert(take_id.clone(), Instant::now());
                }
                PassEvent::Finished { .. } | PassEvent::Failed { .. } => {}
            }
        };
        let report = match run_pass(&pass, &mut on_event) {
            Ok(r) => r,
            Err(e) => {
                log::warn(SOURCE, format!("retention: the pass failed: {e}"));
                return None;
            }
        };
        let under = self
            .policy
            .floor_bytes
            .is_some_and(|floor| report.free_bytes < floor);
        if under && (!memory.under_floor || session_bytes.is_some()) {
            log::warn(
                SOURCE,
                format!(
                    "retention: {} bytes free under {}, under the floor of {}, and no other take is verified in the offload target to delete",
                    report.free_bytes,
                    root.display(),
                    self.policy
                ),
            );
        }
        memory.under_floor = under;
        Some(report)
    }
}

/// A 404 naming where the take is, when the take a preview would be read
/// from is a tombstone (its frames are in the bucket, not here); `Ok` for
/// any other error of `TakeReader::open`, which the caller handles.
pub fn refuse_offloaded_preview(
    camera: u32,
    error: &lightstage_take::TakeError,
) -> Result<(), lightstage_api::service::ServiceError> {
    match error {
        lightstage_take::TakeError::Offloaded { .. } => {
            Err(lightstage_api::service::ServiceError::NotFound {
                what: "preview frame of camera",
                id: format!("{camera} ({error})"),
            })
        }
        _ => Ok(()),
    }
}

fn reason_name(reason: RetentionReason) -> &'static str {
    match reason {
        RetentionReason::Age => "older than the policy's age",
        RetentionReason::Floor => "free space under the floor",
        RetentionReason::Session => "a session needed the space",
    }
}

/// Each event as one log line: what, which take, how many bytes, where.
fn log_event(event: &PassEvent) {
    match event {
        PassEvent::Deleted {
            take_id,
            location,
            reason,
            bytes_freed,
            objects_verified,
        } => log::info(
            SOURCE,
            format!(
                "retention: deleted the local copy of take {take_id} ({}): {bytes_freed} bytes freed; {objects_verified} objects verified at {location}, where the take is now",
                reason_name(*reason)
            ),
        ),
        PassEvent::NotVerified {
            take_id,
            location,
            why,
        } => log::warn(
            SOURCE,
            format!("retention: kept take {take_id}: not verified at {location}: {why}"),
        ),
        PassEvent::Finished { dir, bytes_freed } => log::info(
            SOURCE,
            format!(
                "retention: finished deleting {} (a deletion cut short): {bytes_freed} bytes freed",
                dir.display()
            ),
        ),
        PassEvent::Failed { take_id, error } => log::warn(
            SOURCE,
            format!("retention: deleting take {take_id} failed: {error}"),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_schemas::{
        DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength,
        TakeState, TakeTombstone,
    };

    #[test]
    fn a_preview_of_a_buried_take_says_where_the_take_went() {
        let root = tempfile::tempdir().unwrap();
        let dome = DomeCalibration::simulated(&SimDomeSpec {
            lights: 20,
            cameras: 2,
            ..SimDomeSpec::default()
        });
        let mut config = SessionConfig::new(
            PatternSpec::new(PatternKind::Group, 5),
            TakeLength::Frames(3),
        );
        config.photosensitivity_acknowledged = true;
        let mut planned = lightstage_capture::plan_take(&dome, config, root.path()).unwrap();
        planned.writer.set_state(TakeState::Complete, None).unwrap();
        let dir = planned.writer.dir().to_owned();
        drop(planned);
        let opened = |dir: &std::path::Path| lightstage_take::TakeReader::open(dir).map(|_| ());
        assert!(opened(&dir).is_ok());
        let other = lightstage_take::TakeError::NotFound {
            location: "x".into(),
        };
        assert_eq!(refuse_offloaded_preview(1, &other), Ok(()));
        lightstage_take::tombstone::bury(
            &dir,
            TakeTombstone {
                location: "s3://b/p/t".into(),
                deleted_unix_ns: 1,
                reason: RetentionReason::Floor,
                policy: "floor=1G".into(),
                bytes_freed: 0,
                objects_verified: 1,
            },
        )
        .unwrap();
        let err = refuse_offloaded_preview(1, &opened(&dir).unwrap_err()).unwrap_err();
        let text = err.to_string();
        assert!(
            text.starts_with("no such preview frame of camera: 1 (take "),
            "{text}"
        );
        assert!(text.contains("verified at s3://b/p/t"), "{text}");
    }
}
