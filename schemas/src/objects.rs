//! A take's object manifest in object storage (`docs/storage.md`).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// `objects.json` under a take's prefix, written last by whichever pusher
/// completes the take: every object of the take with its size and SHA-256.
/// Its presence marks the take complete in the bucket; readers refuse a
/// prefix without it. Each pusher first writes its own
/// `objects.<part>.json` of the same type (`parts` is then that one name).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct TakeObjects {
    pub schema_version: u32,
    pub take_id: String,
    /// The parts it covers, sorted: `controller` and the node parts of
    /// `parts.json`.
    pub parts: Vec<String>,
    /// Sorted by key, each key once.
    pub objects: Vec<StoredObject>,
}

/// One object of a take.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct StoredObject {
    /// Relative to the take's prefix: `take.json`, `cameras/3.raw`,
    /// `parts/n1/steps.jsonl`.
    pub key: String,
    pub size_bytes: u64,
    /// Lowercase hex SHA-256 of the object's bytes.
    pub sha256: String,
}
