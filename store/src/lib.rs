//! Takes in S3-compatible object storage (`docs/storage.md`).
//!
//! A take lands at `s3://BUCKET/PREFIX/<take-id>/`, mirroring its
//! directory; a capture node's part puts its camera files beside the
//! controller's and its other files under `parts/<part>/`. Each pusher
//! writes `objects.<part>.json` after its objects, and the one that finds
//! every part's there writes the merged `objects.json`, whose presence
//! marks the take complete. [`push::push_take`], [`pull::pull_take`] and
//! [`verify`] move and check takes; [`reader::open_take`] reads one by byte
//! ranges through `lightstage_take::MultiPartTake`. [`offload`] pushes
//! finished takes (or a node's parts) one at a time in the background.
//!
//! The API is synchronous: a [`Bucket`] owns a private tokio runtime, so
//! callers are plain threads (a node's offload thread, the CLI); called
//! where a runtime is entered it waits from a scoped thread rather than
//! panic.
//!
//! **Invariant:** nothing here decides when a take is finished; a take
//! whose `take.json` is not in a final state is refused.

pub mod bucket;
pub mod budget;
pub mod dest;
mod digest;
pub mod layout;
pub mod limit;
pub mod offload;
pub mod pull;
pub mod push;
pub mod reader;
pub mod retention;
pub mod url;
pub mod verify;

pub use bucket::{Bucket, ClientConfig};
pub use push::{PushOptions, PushProgress, PushSummary, push_take};
pub use reader::{ObjectParts, ObjectTakeStore, open_take};
pub use url::S3Url;

use std::path::PathBuf;

use lightstage_schemas::TakeState;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// An `s3://` address that does not parse.
    #[error("{url:?}: {message}")]
    BadUrl { url: String, message: String },
    /// A client setting from the environment that is missing or wrong.
    #[error("{var}: {message}")]
    Config { var: String, message: String },
    /// The bucket could not be used at all: an unreachable endpoint, wrong
    /// credentials, a missing bucket. Found before anything is written.
    #[error("{endpoint}: bucket `{bucket}`: {message}")]
    Preflight {
        endpoint: String,
        bucket: String,
        message: String,
    },
    /// A request on one object failed.
    #[error("{url}: {message}")]
    Object { url: String, message: String },
    /// A take that is still being written, or a part that is not final.
    #[error("{path}: the take is `{}`, not finished; only a finished take is pushed", format!("{:?}", .state).to_lowercase())]
    NotFinished { path: PathBuf, state: TakeState },
    /// A prefix without `objects.json`: not a complete take in the bucket.
    #[error(
        "{url}: no objects.json, so this is not a complete take in the bucket (a push that has not finished, or not a take's prefix)"
    )]
    Incomplete { url: String },
    /// A manifest in the bucket or a directory that does not read.
    #[error("{location}: {message}")]
    Manifest { location: String, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Take(#[from] lightstage_take::TakeError),
    /// A local file that changed while it was pushed (its bytes hashed
    /// differently on the second read).
    #[error(
        "{path}: changed while it was pushed ({message}); push the take again once it is final"
    )]
    Changed { path: PathBuf, message: String },
    /// An option outside what the push accepts.
    #[error("{option}: {found} is beyond the limit {limit}")]
    Option {
        option: &'static str,
        found: String,
        limit: String,
    },
    /// A downloaded object whose bytes do not match `objects.json`.
    #[error("{url}: {message}")]
    Checksum { url: String, message: String },
    #[error("starting the S3 client's runtime: {0}")]
    Runtime(std::io::Error),
}

pub type Result<T, E = StoreError> = std::result::Result<T, E>;

pub(crate) fn io_at(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_owned(),
        source,
    }
}
