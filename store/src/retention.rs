//! Disk retention (`serve --retain POLICY`, `docs/storage.md`,
//! "Retention"): a take's local copy is deleted only once it is verified
//! in the offload target, and only when it is older than the policy's
//! `age` or free space is under its `floor`. What is left is a tombstone
//! (`lightstage_take::tombstone`).
//!
//! Three layers, so the decisions are tested without a disk or a bucket:
//! [`RetainPolicy`] (the grammar), [`choose`] (pure: which takes, in which
//! order, for which rule), and [`run_pass`] (the I/O around it: the takes
//! on disk, free space from statvfs, a [`CopyCheck`] of each chosen take
//! at deletion time, the tombstone).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use lightstage_schemas::{RetentionReason, TakeObjects, TakeTombstone};

use crate::bucket::Bucket;
use crate::url::S3Url;
use crate::{StoreError, io_at};

const SECOND_NS: u64 = 1_000_000_000;
/// The longest `age`: 36,500 days (its nanoseconds fit in 64 bits).
pub const MAX_AGE_NS: u64 = 36_500 * 86_400 * SECOND_NS;
/// The largest `floor`: 1 EiB.
pub const MAX_FLOOR_BYTES: u64 = 1 << 60;

/// When a take's local copy may go, once verified in the offload target:
/// older than `max_age_ns`, or while free space is under `floor_bytes`
/// (oldest first, until it is back over). At least one is set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetainPolicy {
    pub max_age_ns: Option<u64>,
    pub floor_bytes: Option<u64>,
}

/// A policy that does not parse: the field, what was found, what was
/// expected (with the limit).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("retain: {field} {found:?}: expected {expected}")]
pub struct PolicyError {
    /// `retain` (the whole), `age` or `floor`.
    pub field: &'static str,
    pub found: String,
    pub expected: String,
}

const AGE_UNITS: [(&str, u64); 5] = [
    ("w", 7 * 86_400 * SECOND_NS),
    ("d", 86_400 * SECOND_NS),
    ("h", 3_600 * SECOND_NS),
    ("m", 60 * SECOND_NS),
    ("s", SECOND_NS),
];

/// The floor's units: bare and `iB` are powers of 1024 (`G` is a GiB, as
/// `df -h` prints), `B` forms powers of 1000.
const FLOOR_UNITS: [(&str, u64); 18] = [
    ("", 1),
    ("B", 1),
    ("K", 1 << 10),
    ("k", 1 << 10),
    ("M", 1 << 20),
    ("G", 1 << 30),
    ("T", 1 << 40),
    ("P", 1 << 50),
    ("KiB", 1 << 10),
    ("MiB", 1 << 20),
    ("GiB", 1 << 30),
    ("TiB", 1 << 40),
    ("PiB", 1 << 50),
    ("KB", 1_000),
    ("MB", 1_000_000),
    ("GB", 1_000_000_000),
    ("TB", 1_000_000_000_000),
    ("PB", 1_000_000_000_000_000),
];

fn age_error(found: &str) -> PolicyError {
    PolicyError {
        field: "age",
        found: found.to_owned(),
        expected: "a whole number of s, m (minutes), h, d or w, from 1s to 36500d (e.g. 7d)".into(),
    }
}

fn floor_error(found: &str) -> PolicyError {
    PolicyError {
        field: "floor",
        found: found.to_owned(),
        expected: "a whole number of bytes with K, M, G, T, P (powers of 1024; also KiB...PiB) \
                   or KB...PB (powers of 1000), from 1 byte to 1 EiB (e.g. 200G)"
            .into(),
    }
}

fn parse_age(text: &str) -> Result<u64, PolicyError> {
    let (number, unit) = split_number(text);
    let scale = AGE_UNITS
        .iter()
        .find(|(u, _)| *u == unit)
        .map(|(_, s)| *s)
        .ok_or_else(|| age_error(text))?;
    number
        .parse::<u64>()
        .ok()
        .and_then(|n| n.checked_mul(scale))
        .filter(|ns| (SECOND_NS..=MAX_AGE_NS).contains(ns))
        .ok_or_else(|| age_error(text))
}

fn parse_floor(text: &str) -> Result<u64, PolicyError> {
    let (number, unit) = split_number(text);
    let scale = FLOOR_UNITS
        .iter()
        .find(|(u, _)| *u == unit)
        .map(|(_, s)| *s)
        .ok_or_else(|| floor_error(text))?;
    number
        .parse::<u64>()
        .ok()
        .and_then(|n| n.checked_mul(scale))
        .filter(|b| (1..=MAX_FLOOR_BYTES).contains(b))
        .ok_or_else(|| floor_error(text))
}

/// `"200G"` as `("200", "G")`.
fn split_number(text: &str) -> (&str, &str) {
    let end = text
        .find(|c: char| !c.is_ascii_digit())
        .unwrap_or(text.len());
    text.split_at(end)
}

impl FromStr for RetainPolicy {
    type Err = PolicyError;

    /// `age=7d,floor=200G`: comma-separated `key=value` pairs, each key at
    /// most once, at least one of them.
    fn from_str(text: &str) -> Result<Self, PolicyError> {
        let whole = |expected: &str| PolicyError {
            field: "retain",
            found: text.to_owned(),
            expected: expected.to_owned(),
        };
        let mut policy = RetainPolicy {
            max_age_ns: None,
            floor_bytes: None,
        };
        for pair in text.split(',').map(str::trim) {
            let (key, value) = pair
                .split_once('=')
                .ok_or_else(|| whole("age=DURATION and/or floor=BYTES, e.g. age=7d,floor=200G"))?;
            let slot = match key.trim() {
                "age" => {
                    let ns = parse_age(value.trim())?;
                    policy.max_age_ns.replace(ns)
                }
                "floor" => {
                    let bytes = parse_floor(value.trim())?;
                    policy.floor_bytes.replace(bytes)
                }
                _ => return Err(whole("keys age and floor (e.g. age=7d,floor=200G)")),
            };
            if slot.is_some() {
                return Err(whole("each of age and floor at most once"));
            }
        }
        Ok(policy)
    }
}

impl fmt::Display for RetainPolicy {
    /// The canonical form, which parses back to the same policy: each
    /// value in the largest unit that divides it.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts = Vec::new();
        if let Some(ns) = self.max_age_ns {
            parts.push(format!("age={}", in_units(ns, &AGE_UNITS, "s")));
        }
        if let Some(bytes) = self.floor_bytes {
            let binary = [7, 6, 5, 4, 2].map(|i| FLOOR_UNITS[i]);
            parts.push(format!("floor={}", in_units(bytes, &binary, "")));
        }
        f.write_str(&parts.join(","))
    }
}

/// `value` in the largest of `units` that divides it, else in `base`.
fn in_units(value: u64, units: &[(&str, u64)], base: &str) -> String {
    units
        .iter()
        .find(|(_, scale)| value.is_multiple_of(*scale))
        .map_or_else(
            || format!("{value}{base}"),
            |(unit, scale)| format!("{}{unit}", value / scale),
        )
}

/// A take retention may delete, as [`choose`] sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Candidate {
    pub take_id: String,
    pub created_unix_ns: u64,
    /// What deleting its files frees.
    pub disk_bytes: u64,
}

/// One deletion [`choose`] asks for, and the rule behind it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Choice {
    pub take_id: String,
    pub reason: RetentionReason,
}

/// The disk as a pass finds it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Room {
    pub free_bytes: u64,
    pub now_unix_ns: u64,
    /// A session that does not fit: what it needs free. With a `floor` it
    /// raises the floor for this pass (the session is refused otherwise);
    /// a policy of `age` alone never deletes a younger take for it.
    pub session_bytes: Option<u64>,
}

/// Which candidates to delete, oldest first (then by id): every one older
/// than the policy's age, and, while free space (counting what the
/// deletions before free) is under the floor (or the session's need), the
/// oldest of the rest. Assumes each deletion happens; [`run_pass`] asks
/// again after each, with the free space measured.
pub fn choose(policy: &RetainPolicy, candidates: &[Candidate], room: &Room) -> Vec<Choice> {
    let mut sorted: Vec<&Candidate> = candidates.iter().collect();
    sorted.sort_by(|a, b| (a.created_unix_ns, &a.take_id).cmp(&(b.created_unix_ns, &b.take_id)));
    let floor = policy.floor_bytes;
    let session_floor = floor.map(|f| f.max(room.session_bytes.unwrap_or(0)));
    let mut free = room.free_bytes;
    let mut chosen = Vec::new();
    for c in sorted {
        let aged = policy
            .max_age_ns
            .is_some_and(|age| room.now_unix_ns.saturating_sub(c.created_unix_ns) >= age);
        let reason = if aged {
            RetentionReason::Age
        } else if floor.is_some_and(|f| free < f) {
            RetentionReason::Floor
        } else if session_floor.is_some_and(|f| free < f) {
            RetentionReason::Session
        } else {
            continue;
        };
        free = free.saturating_add(c.disk_bytes);
        chosen.push(Choice {
            take_id: c.take_id.clone(),
            reason,
        });
    }
    chosen
}

/// A final take on disk that is not a tombstone.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LocalTake {
    pub take_id: String,
    pub dir: PathBuf,
    pub created_unix_ns: u64,
    pub disk_bytes: u64,
}

/// What [`scan`] found under a takes directory.
#[derive(Debug, Default)]
pub struct Scan {
    /// Final takes that are not tombstones: the candidates.
    pub takes: Vec<LocalTake>,
    /// Tombstones that still hold files (a deletion cut short).
    pub leftovers: Vec<PathBuf>,
}

/// The takes under `takes_root` retention may consider. Takes that are
/// not final (planned, armed, capturing) are never listed, nor are
/// directories whose manifest does not read or does not name them.
pub fn scan(takes_root: &Path) -> Result<Scan, StoreError> {
    let mut out = Scan::default();
    let entries = match std::fs::read_dir(takes_root) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(io_at(takes_root)(e)),
    };
    for entry in entries {
        let dir = entry.map_err(io_at(takes_root))?.path();
        if !dir.join("take.json").is_file() {
            continue;
        }
        let Ok(manifest) = lightstage_take::read_manifest(&dir) else {
            continue;
        };
        let named = dir.file_name().and_then(|n| n.to_str()) == Some(manifest.take_id.as_str());
        if !named || !manifest.state.is_final() {
            continue;
        }
        if manifest.tombstone.is_some() {
            if lightstage_take::tombstone::has_leftovers(&dir)? {
                out.leftovers.push(dir);
            }
            continue;
        }
        out.takes.push(LocalTake {
            take_id: manifest.take_id,
            disk_bytes: lightstage_take::tombstone::disk_bytes(&dir)?,
            created_unix_ns: manifest.created_unix_ns,
            dir,
        });
    }
    Ok(out)
}

/// The check a take passes before its local copy goes: its copy in the
/// offload target is whole and holds every local file's bytes.
pub trait CopyCheck: Send + Sync {
    /// The take's address there (`s3://BUCKET/PREFIX/<take-id>`).
    fn location(&self, take_id: &str) -> String;
    /// `Ok(objects verified)`, or why the take must stay.
    fn check(&self, take: &LocalTake) -> Result<u64, String>;
}

/// [`CopyCheck`] against a bucket: `take verify` of the take's address
/// (every object of its `objects.json` fetched and hashed), and every
/// file a push of the local directory would send listed there with the
/// same size and SHA-256. Done at deletion time, never remembered: the
/// bucket may have lost or changed an object since the offload.
#[derive(Debug)]
pub struct BucketCheck {
    bucket: Bucket,
    target: S3Url,
}

impl BucketCheck {
    pub fn new(bucket: Bucket, target: S3Url) -> Self {
        Self { bucket, target }
    }

    /// `target` (`s3://BUCKET/PREFIX`, the offload's) with the
    /// environment's client settings.
    pub fn from_env(target: &str) -> Result<Self, StoreError> {
        let target = S3Url::parse(target)?;
        Ok(Self::new(Bucket::from_env(&target.bucket)?, target))
    }

    fn objects(&self, take_url: &S3Url) -> Result<TakeObjects, String> {
        crate::pull::read_objects(&self.bucket, take_url).map_err(|e| match e {
            StoreError::Incomplete { url } => {
                format!("{url} has no objects.json: not offloaded (or not every part pushed) yet")
            }
            other => other.to_string(),
        })
    }
}

impl CopyCheck for BucketCheck {
    fn location(&self, take_id: &str) -> String {
        self.target.join(take_id).to_string()
    }

    fn check(&self, take: &LocalTake) -> Result<u64, String> {
        let take_url = self.target.join(&take.take_id);
        let objects = self.objects(&take_url)?;
        check_local_files(&take.dir, &objects)?;
        let summary = crate::verify::verify_objects(&self.bucket, &take_url, &objects)
            .map_err(|e| e.to_string())?;
        if let Some(first) = summary.bad.first() {
            return Err(format!(
                "{} of {} objects are not as objects.json says ({}: {})",
                summary.bad.len(),
                summary.objects,
                first.key,
                first.problem
            ));
        }
        Ok(summary.objects)
    }
}

/// Every file a push of `dir` would send is in `objects` with its bytes:
/// nothing local is lost with the directory.
fn check_local_files(dir: &Path, objects: &TakeObjects) -> Result<(), String> {
    let listed: BTreeMap<&str, &lightstage_schemas::StoredObject> = objects
        .objects
        .iter()
        .map(|o| (o.key.as_str(), o))
        .collect();
    let (_, files) = crate::push::scan_take(dir, None).map_err(|e| e.to_string())?;
    for file in files {
        let Some(object) = listed.get(file.key.as_str()) else {
            return Err(format!(
                "local file {} is not in the bucket's objects.json",
                file.key
            ));
        };
        let same = crate::verify::local_matches(&file.path, object).map_err(|e| e.to_string())?;
        if !same {
            return Err(format!(
                "local file {} differs from objects.json ({} bytes here, {} there)",
                file.key, file.size_bytes, object.size_bytes
            ));
        }
    }
    Ok(())
}

/// What one pass asks.
pub struct Pass<'a> {
    pub policy: &'a RetainPolicy,
    pub takes_root: &'a Path,
    pub check: &'a dyn CopyCheck,
    /// Free bytes where the takes are (statvfs), measured before each choice.
    pub free_bytes: &'a dyn Fn() -> std::io::Result<u64>,
    pub now_unix_ns: u64,
    /// A session's need, when the pass runs because it did not fit.
    pub session_bytes: Option<u64>,
    /// Takes never to touch in this pass (the running one, planned ones,
    /// ones whose check failed a moment ago).
    pub skip: &'a BTreeSet<String>,
}

impl fmt::Debug for Pass<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Pass")
            .field("policy", &self.policy.to_string())
            .field("takes_root", &self.takes_root)
            .field("now_unix_ns", &self.now_unix_ns)
            .field("session_bytes", &self.session_bytes)
            .field("skip", &self.skip)
            .finish_non_exhaustive()
    }
}

/// What a pass did, as it happens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PassEvent {
    Deleted {
        take_id: String,
        location: String,
        reason: RetentionReason,
        bytes_freed: u64,
        objects_verified: u64,
    },
    /// Chosen, but its copy did not check out: it stays.
    NotVerified {
        take_id: String,
        location: String,
        why: String,
    },
    /// A tombstone's leftover files deleted.
    Finished { dir: PathBuf, bytes_freed: u64 },
    /// The deletion itself failed; the take is left as the error left it.
    Failed { take_id: String, error: String },
}

/// The pass's events, in order, and the free space it ended with.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PassReport {
    pub events: Vec<PassEvent>,
    pub free_bytes: u64,
}

impl PassReport {
    pub fn deleted(&self) -> Vec<&str> {
        self.events
            .iter()
            .filter_map(|e| match e {
                PassEvent::Deleted { take_id, .. } => Some(take_id.as_str()),
                _ => None,
            })
            .collect()
    }
}

/// One retention pass: finishes tombstones left half-deleted, then asks
/// [`choose`] for the next deletion with the free space measured now,
/// checks that take's copy, and deletes it (or keeps it, not verified),
/// until nothing more is chosen. `on_event` hears each event as it
/// happens (the daemon logs them).
pub fn run_pass(
    pass: &Pass<'_>,
    on_event: &mut dyn FnMut(&PassEvent),
) -> Result<PassReport, StoreError> {
    let mut report = PassReport::default();
    let mut emit = |report: &mut PassReport, event: PassEvent| {
        on_event(&event);
        report.events.push(event);
    };
    let found = scan(pass.takes_root)?;
    for dir in found.leftovers {
        let bytes_freed = lightstage_take::tombstone::finish(&dir)?;
        emit(&mut report, PassEvent::Finished { dir, bytes_freed });
    }
    let mut left: Vec<LocalTake> = found
        .takes
        .into_iter()
        .filter(|t| !pass.skip.contains(&t.take_id))
        .collect();
    let measure = || (pass.free_bytes)().map_err(io_at(pass.takes_root));
    loop {
        let room = Room {
            free_bytes: measure()?,
            now_unix_ns: pass.now_unix_ns,
            session_bytes: pass.session_bytes,
        };
        report.free_bytes = room.free_bytes;
        let candidates: Vec<Candidate> = left.iter().map(candidate).collect();
        let Some(next) = choose(pass.policy, &candidates, &room).into_iter().next() else {
            break;
        };
        let at = left
            .iter()
            .position(|t| t.take_id == next.take_id)
            .expect("a choice is one of the candidates");
        let take = left.swap_remove(at);
        let event = delete_verified(pass, &take, next.reason);
        emit(&mut report, event);
    }
    Ok(report)
}

fn candidate(t: &LocalTake) -> Candidate {
    Candidate {
        take_id: t.take_id.clone(),
        created_unix_ns: t.created_unix_ns,
        disk_bytes: t.disk_bytes,
    }
}

/// Checks `take`'s copy now and, when it passes, leaves a tombstone.
fn delete_verified(pass: &Pass<'_>, take: &LocalTake, reason: RetentionReason) -> PassEvent {
    let location = pass.check.location(&take.take_id);
    let objects_verified = match pass.check.check(take) {
        Ok(n) => n,
        Err(why) => {
            return PassEvent::NotVerified {
                take_id: take.take_id.clone(),
                location,
                why,
            };
        }
    };
    let record = TakeTombstone {
        location: location.clone(),
        deleted_unix_ns: lightstage_take::unix_now_ns(),
        reason,
        policy: pass.policy.to_string(),
        bytes_freed: 0,
        objects_verified,
    };
    match lightstage_take::tombstone::bury(&take.dir, record) {
        Ok(written) => PassEvent::Deleted {
            take_id: take.take_id.clone(),
            location,
            reason,
            bytes_freed: written.bytes_freed,
            objects_verified,
        },
        Err(e) => PassEvent::Failed {
            take_id: take.take_id.clone(),
            error: e.to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const GIB: u64 = 1 << 30;
    const DAY_NS: u64 = 86_400 * SECOND_NS;

    fn policy(text: &str) -> RetainPolicy {
        text.parse().unwrap()
    }

    #[test]
    fn the_grammar_takes_either_part_or_both_in_any_order() {
        let p = policy("age=7d,floor=200G");
        assert_eq!(p.max_age_ns, Some(7 * DAY_NS));
        assert_eq!(p.floor_bytes, Some(200 * GIB));
        assert_eq!(p, policy(" floor=200GiB , age=1w "));
        assert_eq!(policy("age=36h").floor_bytes, None);
        assert_eq!(policy("floor=5TB").floor_bytes, Some(5_000_000_000_000));
        assert_eq!(policy("floor=512").floor_bytes, Some(512));
        assert_eq!(policy("floor=3k").floor_bytes, Some(3072));
        assert_eq!(policy("age=90m").max_age_ns, Some(90 * 60 * SECOND_NS));
        assert_eq!(p.to_string(), "age=1w,floor=200G");
        assert_eq!(
            policy("age=36h,floor=1500M").to_string(),
            "age=36h,floor=1500M"
        );
    }

    #[test]
    fn a_bad_policy_names_the_field_and_the_limit() {
        for (text, field, says) in [
            ("", "retain", "age=DURATION and/or floor=BYTES"),
            ("age", "retain", "age=DURATION"),
            ("size=3G", "retain", "keys age and floor"),
            ("age=1d,age=2d", "retain", "at most once"),
            ("age=7", "age", "s, m (minutes), h, d or w"),
            ("age=7y", "age", "from 1s to 36500d"),
            ("age=0s", "age", "from 1s"),
            ("age=36501d", "age", "36500d"),
            ("age=-1d", "age", "a whole number"),
            ("age=1.5d", "age", "a whole number"),
            ("floor=0", "floor", "from 1 byte"),
            ("floor=2000P", "floor", "to 1 EiB"),
            ("floor=20X", "floor", "K, M, G, T, P"),
            ("floor=99999999999999999999", "floor", "a whole number"),
        ] {
            let err = text.parse::<RetainPolicy>().unwrap_err();
            assert_eq!(err.field, field, "{text:?}: {err}");
            let shown = err.to_string();
            assert!(shown.starts_with(&format!("retain: {field} ")), "{shown}");
            assert!(shown.contains(says), "{text:?}: {shown}");
        }
    }

    fn take(id: &str, created_days: u64, gib: u64) -> Candidate {
        Candidate {
            take_id: id.into(),
            created_unix_ns: created_days * DAY_NS,
            disk_bytes: gib * GIB,
        }
    }

    fn ids(choices: &[Choice]) -> Vec<(&str, RetentionReason)> {
        choices
            .iter()
            .map(|c| (c.take_id.as_str(), c.reason))
            .collect()
    }

    fn room(free_gib: u64, now_days: u64) -> Room {
        Room {
            free_bytes: free_gib * GIB,
            now_unix_ns: now_days * DAY_NS,
            session_bytes: None,
        }
    }

    #[test]
    fn under_the_floor_the_oldest_go_until_the_space_is_back() {
        let takes = [take("c", 3, 10), take("a", 1, 10), take("b", 2, 10)];
        let p = policy("floor=25G");
        use RetentionReason::*;
        assert_eq!(
            ids(&choose(&p, &takes, &room(4, 10))),
            [("a", Floor), ("b", Floor), ("c", Floor)]
        );
        assert_eq!(
            ids(&choose(&p, &takes, &room(10, 10))),
            [("a", Floor), ("b", Floor)]
        );
        assert_eq!(ids(&choose(&p, &takes, &room(24, 10))), [("a", Floor)]);
        assert!(choose(&p, &takes, &room(25, 10)).is_empty());
    }

    #[test]
    fn age_deletes_old_takes_whatever_the_space_and_never_young_ones() {
        let takes = [take("a", 1, 10), take("b", 5, 10), take("c", 9, 10)];
        use RetentionReason::*;
        let p = policy("age=7d");
        assert_eq!(ids(&choose(&p, &takes, &room(1000, 10))), [("a", Age)]);
        // Age alone never deletes a young take, even for a session.
        let mut r = room(0, 10);
        r.session_bytes = Some(1000 * GIB);
        assert_eq!(ids(&choose(&p, &takes, &r)), [("a", Age)]);
        // Both: the old one for its age, then the floor's oldest.
        let p = policy("age=7d,floor=15G");
        assert_eq!(
            ids(&choose(&p, &takes, &room(0, 10))),
            [("a", Age), ("b", Floor)]
        );
        // A clock behind the takes deletes nothing for age.
        assert!(choose(&policy("age=1s"), &takes, &room(0, 0)).is_empty());
    }

    #[test]
    fn a_session_that_does_not_fit_raises_the_floor_for_its_pass() {
        let takes = [take("a", 1, 10), take("b", 2, 10), take("c", 3, 10)];
        use RetentionReason::*;
        let mut r = room(8, 10);
        r.session_bytes = Some(25 * GIB);
        let p = policy("floor=10G");
        assert_eq!(ids(&choose(&p, &takes, &r)), [("a", Floor), ("b", Session)]);
        // A session that fits above the floor adds nothing.
        r.session_bytes = Some(GIB);
        assert_eq!(ids(&choose(&p, &takes, &r)), [("a", Floor)]);
    }

    fn candidates() -> impl Strategy<Value = Vec<Candidate>> {
        proptest::collection::vec((0u64..50, 0u64..40), 0..12).prop_map(|v| {
            v.into_iter()
                .enumerate()
                .map(|(i, (days, gib))| take(&format!("t{i:02}"), days, gib))
                .collect()
        })
    }

    proptest! {
        #[test]
        fn choices_are_oldest_first_justified_and_stop_once_the_floor_is_met(
            takes in candidates(),
            free_gib in 0u64..200,
            floor_gib in proptest::option::of(1u64..200),
            age_days in proptest::option::of(1u64..60),
            session_gib in proptest::option::of(0u64..300),
        ) {
            let p = RetainPolicy {
                max_age_ns: age_days.map(|d| d * DAY_NS),
                floor_bytes: floor_gib.map(|g| g * GIB),
            };
            prop_assume!(p.max_age_ns.is_some() || p.floor_bytes.is_some());
            let r = Room {
                free_bytes: free_gib * GIB,
                now_unix_ns: 50 * DAY_NS,
                session_bytes: session_gib.map(|g| g * GIB),
            };
            let chosen = choose(&p, &takes, &r);
            let by_id: BTreeMap<&str, &Candidate> =
                takes.iter().map(|t| (t.take_id.as_str(), t)).collect();
            let target = p.floor_bytes.map(|f| f.max(r.session_bytes.unwrap_or(0)));
            let mut free = r.free_bytes;
            let mut last: Option<(u64, &str)> = None;
            for c in &chosen {
                let t = by_id[c.take_id.as_str()];
                let key = (t.created_unix_ns, t.take_id.as_str());
                prop_assert!(last.is_none_or(|l| l < key), "oldest first: {chosen:?}");
                last = Some(key);
                let aged = p.max_age_ns.is_some_and(|a| r.now_unix_ns - t.created_unix_ns >= a);
                match c.reason {
                    RetentionReason::Age => prop_assert!(aged),
                    RetentionReason::Floor => prop_assert!(!aged && free < p.floor_bytes.unwrap()),
                    RetentionReason::Session => {
                        prop_assert!(!aged && free >= p.floor_bytes.unwrap() && free < target.unwrap())
                    }
                }
                free += t.disk_bytes;
            }
            for t in &takes {
                let picked = chosen.iter().any(|c| c.take_id == t.take_id);
                let aged = p.max_age_ns.is_some_and(|a| r.now_unix_ns - t.created_unix_ns >= a);
                // Every old take goes; a young one left means the space
                // was back over the target before its turn.
                if aged {
                    prop_assert!(picked);
                } else if !picked && let Some(target) = target {
                    let freed_before: u64 = chosen
                        .iter()
                        .map(|c| by_id[c.take_id.as_str()])
                        .filter(|o| (o.created_unix_ns, &o.take_id) < (t.created_unix_ns, &t.take_id))
                        .map(|o| o.disk_bytes)
                        .sum();
                    prop_assert!(r.free_bytes + freed_before >= target, "{t:?} left under the floor");
                }
            }
            // Never more than needed: without the last floor deletion the
            // target would not have been met.
            if let (Some(target), Some(last)) = (target, chosen.last())
                && last.reason != RetentionReason::Age
            {
                let t = by_id[last.take_id.as_str()];
                prop_assert!(free - t.disk_bytes < target);
            }
        }

        #[test]
        fn a_policy_prints_as_it_parses(
            age in proptest::option::of(1u64..=36_500 * 86_400),
            floor in proptest::option::of(1u64..=(1u64 << 50)),
        ) {
            prop_assume!(age.is_some() || floor.is_some());
            let p = RetainPolicy { max_age_ns: age.map(|s| s * SECOND_NS), floor_bytes: floor };
            prop_assert_eq!(p.to_string().parse::<RetainPolicy>(), Ok(p));
        }
    }
}
