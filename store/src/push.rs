//! `push_take`: a take directory (whole, or one node's part) into the
//! bucket, resumably, in bounded memory.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use bytes::Bytes;
use futures_util::StreamExt;
use lightstage_schemas::nodes::{CONTROLLER_PART, valid_node_name};
use lightstage_schemas::{StoredObject, TakeManifest, TakeObjects, TakeParts};
use lightstage_take::store::check_rel_path;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, PutMultipartOptions, PutOptions, PutPayload};
use serde::Serialize;
use tokio::sync::Semaphore;
use tokio::task::JoinSet;

use crate::bucket::{self, Bucket, sha256_attributes};
use crate::budget::{Budget, Buffer, BufferPool, MemoryPlan, buffer};
use crate::digest::Sha256;
use crate::layout::{self, MAX_MANIFEST_BYTES, OBJECTS_FILE};
use crate::limit::RateLimiter;
use crate::url::S3Url;
use crate::{StoreError, io_at};

/// The memory bound's default: 256 MiB, as issue 13 asks.
pub const DEFAULT_MAX_MEMORY_BYTES: u64 = 256 << 20;
/// Requests in flight by default.
pub const DEFAULT_CONCURRENCY: usize = 8;
/// Largest number of files a take directory may hold.
pub const MAX_FILES: usize = 100_000;

/// What a push reports as it goes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PushProgress {
    pub objects_total: u64,
    /// Objects sent or found complete already.
    pub objects_done: u64,
    pub bytes_total: u64,
    /// Bytes sent in completed requests.
    pub bytes_sent: u64,
    /// Bytes of objects found complete already (verified, not re-sent).
    pub bytes_verified: u64,
}

pub type ProgressFn = Arc<dyn Fn(&PushProgress) + Send + Sync>;

/// How a push runs.
#[derive(Clone)]
pub struct PushOptions {
    /// The node part's name (its files other than cameras go under
    /// `parts/<name>/`); `None` pushes the directory as it is (the
    /// controller's, or a one-directory take).
    pub part: Option<String>,
    /// File bytes held at once, at most (default 256 MiB).
    pub max_memory_bytes: u64,
    /// Requests in flight at most (default 8).
    pub concurrency: usize,
    /// Bandwidth cap over bytes sent; `None` for none.
    pub rate_limit_bytes_per_s: Option<u64>,
    /// Called after every request that completes an object or a part.
    pub progress: Option<ProgressFn>,
}

impl Default for PushOptions {
    fn default() -> Self {
        Self {
            part: None,
            max_memory_bytes: DEFAULT_MAX_MEMORY_BYTES,
            concurrency: DEFAULT_CONCURRENCY,
            rate_limit_bytes_per_s: None,
            progress: None,
        }
    }
}

impl fmt::Debug for PushOptions {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PushOptions")
            .field("part", &self.part)
            .field("max_memory_bytes", &self.max_memory_bytes)
            .field("concurrency", &self.concurrency)
            .field("rate_limit_bytes_per_s", &self.rate_limit_bytes_per_s)
            .field("progress", &self.progress.as_ref().map(|_| "callback"))
            .finish()
    }
}

/// What a push did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct PushSummary {
    pub take_id: String,
    /// The take's address: `s3://BUCKET/PREFIX/<take-id>`.
    pub url: String,
    /// `controller` or the node part's name.
    pub part: String,
    pub objects: u64,
    pub objects_sent: u64,
    /// Objects already complete in the bucket (size and SHA-256 matched).
    pub objects_verified: u64,
    pub bytes_total: u64,
    pub bytes_sent: u64,
    /// Whether this push wrote `objects.json` (the take is complete).
    pub finalized: bool,
    /// Parts whose manifests the take still waits for, when not finalized.
    pub waiting_for: Vec<String>,
    /// The most file bytes held in buffers at once.
    pub peak_buffer_bytes: u64,
    pub part_bytes: u64,
    pub elapsed_ns: u64,
}

/// One local file to push.
#[derive(Debug, Clone)]
pub(crate) struct LocalFile {
    pub(crate) path: PathBuf,
    pub(crate) key: String,
    pub(crate) size_bytes: u64,
}

/// Pushes the take directory `take_dir` to `dest` (`s3://BUCKET/PREFIX`;
/// the take lands at `PREFIX/<take-id>/`), with the client settings of the
/// environment. Refuses, before writing anything, a take that is not
/// final and a bucket that cannot be used. A push that is killed and run
/// again sends only what is not complete in the bucket.
pub fn push_take(
    take_dir: &Path,
    dest: &S3Url,
    opts: &PushOptions,
) -> Result<PushSummary, StoreError> {
    let plan = check_options(opts)?;
    let (manifest, files) = scan_take(take_dir, opts.part.as_deref())?;
    let bucket = Bucket::from_env(&dest.bucket)?;
    push_files(&bucket, dest, &manifest, files, &plan, opts)
}

/// As [`push_take`], into an existing [`Bucket`].
pub fn push_take_to(
    bucket: &Bucket,
    take_dir: &Path,
    dest: &S3Url,
    opts: &PushOptions,
) -> Result<PushSummary, StoreError> {
    let plan = check_options(opts)?;
    let (manifest, files) = scan_take(take_dir, opts.part.as_deref())?;
    push_files(bucket, dest, &manifest, files, &plan, opts)
}

fn check_options(opts: &PushOptions) -> Result<MemoryPlan, StoreError> {
    if let Some(part) = &opts.part
        && (part == CONTROLLER_PART || !valid_node_name(part))
    {
        return Err(StoreError::Option {
            option: "part",
            found: format!("{part:?}"),
            limit: "a node name (1 to 64 of [A-Za-z0-9_-], starting alphanumeric; the controller pushes without --part)".into(),
        });
    }
    if opts.rate_limit_bytes_per_s == Some(0) {
        return Err(StoreError::Option {
            option: "rate_limit_bytes_per_s",
            found: "0".into(),
            limit: "at least 1 byte per second (or no limit)".into(),
        });
    }
    MemoryPlan::new(opts.max_memory_bytes, opts.concurrency)
}

/// The take's manifest (refused unless final) and its files to push,
/// sorted by key. A tombstone is refused: pushed, its lone `take.json`
/// would replace the take's manifests in the bucket.
pub(crate) fn scan_take(
    take_dir: &Path,
    part: Option<&str>,
) -> Result<(TakeManifest, Vec<LocalFile>), StoreError> {
    let manifest_path = take_dir.join("take.json");
    let manifest: TakeManifest =
        lightstage_schemas::read_json_file(&manifest_path).map_err(|e| StoreError::Manifest {
            location: manifest_path.display().to_string(),
            message: e.to_string(),
        })?;
    lightstage_take::refuse_tombstone(&manifest)?;
    if !manifest.state.is_final() {
        return Err(StoreError::NotFinished {
            path: take_dir.to_owned(),
            state: manifest.state,
        });
    }
    if !lightstage_take::store::is_plain_name(&manifest.take_id) {
        return Err(StoreError::Manifest {
            location: manifest_path.display().to_string(),
            message: format!("take_id {:?} is not a plain name", manifest.take_id),
        });
    }
    let mut files = Vec::new();
    walk(take_dir, "", part, &mut files)?;
    files.sort_by(|a, b| a.key.cmp(&b.key));
    Ok((manifest, files))
}

fn walk(
    dir: &Path,
    rel_dir: &str,
    part: Option<&str>,
    out: &mut Vec<LocalFile>,
) -> Result<(), StoreError> {
    let entries = std::fs::read_dir(dir).map_err(io_at(dir))?;
    for entry in entries {
        let entry = entry.map_err(io_at(dir))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else {
            continue;
        };
        let rel = crate::url::join_key(rel_dir, name);
        if !layout::is_pushed(&rel) {
            continue;
        }
        let path = entry.path();
        // A symbolic link is never followed: it could lead out of the take.
        let kind = entry.file_type().map_err(io_at(&path))?;
        if kind.is_symlink() {
            continue;
        }
        let meta = entry.metadata().map_err(io_at(&path))?;
        if meta.is_dir() {
            walk(&path, &rel, part, out)?;
        } else if meta.is_file() {
            check_rel_path(&rel)?;
            if out.len() >= MAX_FILES {
                return Err(StoreError::Option {
                    option: "take directory",
                    found: format!("more than {MAX_FILES} files"),
                    limit: MAX_FILES.to_string(),
                });
            }
            out.push(LocalFile {
                key: layout::object_key(part, &rel),
                path,
                size_bytes: meta.len(),
            });
        }
    }
    Ok(())
}

/// What every file task shares.
struct Shared {
    store: Arc<dyn ObjectStore>,
    bucket_name: String,
    endpoint: String,
    take_prefix: String,
    budget: Budget,
    pool: Arc<BufferPool>,
    requests: Arc<Semaphore>,
    limiter: Option<RateLimiter>,
    part_bytes: u64,
    progress: Progress,
}

struct Progress {
    objects_total: u64,
    bytes_total: u64,
    objects_done: AtomicU64,
    bytes_sent: AtomicU64,
    bytes_verified: AtomicU64,
    objects_sent: AtomicU64,
    callback: Option<ProgressFn>,
}

impl Progress {
    fn report(&self) {
        if let Some(callback) = &self.callback {
            callback(&PushProgress {
                objects_total: self.objects_total,
                objects_done: self.objects_done.load(Ordering::SeqCst),
                bytes_total: self.bytes_total,
                bytes_sent: self.bytes_sent.load(Ordering::SeqCst),
                bytes_verified: self.bytes_verified.load(Ordering::SeqCst),
            });
        }
    }
}

fn push_files(
    bucket: &Bucket,
    dest: &S3Url,
    manifest: &TakeManifest,
    files: Vec<LocalFile>,
    plan: &MemoryPlan,
    opts: &PushOptions,
) -> Result<PushSummary, StoreError> {
    let started = Instant::now();
    let take_url = dest.join(&manifest.take_id);
    let take_prefix = take_url.prefix.clone();
    bucket.preflight(&take_prefix)?;
    let shared = Arc::new(Shared {
        store: bucket.store().clone(),
        bucket_name: bucket.name().to_owned(),
        endpoint: bucket.endpoint().to_owned(),
        take_prefix: take_prefix.clone(),
        budget: Budget::new(plan.max_memory_bytes),
        pool: BufferPool::new(plan.part_bytes),
        requests: Arc::new(Semaphore::new(plan.concurrency)),
        limiter: opts.rate_limit_bytes_per_s.map(RateLimiter::new),
        part_bytes: plan.part_bytes,
        progress: Progress {
            objects_total: files.len() as u64,
            bytes_total: files.iter().map(|f| f.size_bytes).sum(),
            objects_done: AtomicU64::new(0),
            bytes_sent: AtomicU64::new(0),
            bytes_verified: AtomicU64::new(0),
            objects_sent: AtomicU64::new(0),
            callback: opts.progress.clone(),
        },
    });
    let handle = bucket.handle();
    // The first failure ends the push: the other files' requests are
    // dropped rather than each waiting out its retries against a server
    // that is gone.
    let mut objects = bucket.block_on(async {
        let mut pushing = futures_util::stream::iter(files)
            .map(|file| {
                let shared = shared.clone();
                let handle = handle.clone();
                async move { push_file(&shared, &handle, file).await }
            })
            .buffer_unordered(plan.concurrency);
        let mut objects = Vec::new();
        while let Some(object) = pushing.next().await {
            objects.push(object?);
        }
        Ok::<_, StoreError>(objects)
    })??;
    objects.sort_by(|a, b| a.key.cmp(&b.key));
    let part_name = opts.part.clone().unwrap_or_else(|| CONTROLLER_PART.into());
    let own = TakeObjects {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: manifest.take_id.clone(),
        parts: vec![part_name.clone()],
        objects,
    };
    let own_key = take_url.key(&layout::part_manifest_key(opts.part.as_deref()));
    bucket.put_small(&own_key, Bytes::from(to_json(&own)))?;
    let waiting_for = finalize(bucket, &take_url, opts.part.is_some())?;
    let p = &shared.progress;
    Ok(PushSummary {
        take_id: manifest.take_id.clone(),
        url: take_url.to_string(),
        part: part_name,
        objects: p.objects_total,
        objects_sent: p.objects_sent.load(Ordering::SeqCst),
        objects_verified: p.objects_total - p.objects_sent.load(Ordering::SeqCst),
        bytes_total: p.bytes_total,
        bytes_sent: p.bytes_sent.load(Ordering::SeqCst),
        finalized: waiting_for.is_empty(),
        waiting_for,
        peak_buffer_bytes: shared.budget.peak_bytes(),
        part_bytes: plan.part_bytes,
        elapsed_ns: started.elapsed().as_nanos() as u64,
    })
}

pub(crate) fn to_json<T: Serialize>(value: &T) -> Vec<u8> {
    let mut text = serde_json::to_vec_pretty(value).expect("manifests serialize");
    text.push(b'\n');
    text
}

/// Hashes `file` (one pass, a buffer from the budget), then sends it
/// unless the bucket already holds the same bytes.
async fn push_file(
    shared: &Arc<Shared>,
    handle: &tokio::runtime::Handle,
    file: LocalFile,
) -> Result<StoredObject, StoreError> {
    let full_key = crate::url::join_key(&shared.take_prefix, &file.key);
    let sha256 = {
        let (buf, grant) = buffer(
            &shared.budget,
            &shared.pool,
            file.size_bytes.min(shared.part_bytes),
        )
        .await;
        let path = file.path.clone();
        let size = file.size_bytes;
        let hashed = handle
            .spawn_blocking(move || hash_file(&path, size, buf))
            .await;
        drop(grant);
        hashed.map_err(|e| join_err(&file.path, e))??
    };
    let object = StoredObject {
        key: file.key.clone(),
        size_bytes: file.size_bytes,
        sha256,
    };
    let store = shared.store.as_ref();
    let existing = bucket::head(store, &full_key)
        .await
        .map_err(|e| shared.object_err(&full_key, &e))?;
    let complete = existing.is_some_and(|info| {
        info.size_bytes == object.size_bytes && info.sha256.as_deref() == Some(&object.sha256)
    });
    let p = &shared.progress;
    if complete {
        p.bytes_verified
            .fetch_add(object.size_bytes, Ordering::SeqCst);
    } else if object.size_bytes <= shared.part_bytes {
        put_whole(shared, handle, &file, &full_key, &object).await?;
        p.objects_sent.fetch_add(1, Ordering::SeqCst);
    } else {
        put_parts(shared, handle, &file, &full_key, &object).await?;
        p.objects_sent.fetch_add(1, Ordering::SeqCst);
    }
    p.objects_done.fetch_add(1, Ordering::SeqCst);
    p.report();
    Ok(object)
}

fn join_err(path: &Path, e: tokio::task::JoinError) -> StoreError {
    StoreError::Io {
        path: path.to_owned(),
        source: std::io::Error::other(format!("reading task failed: {e}")),
    }
}

fn hash_file(path: &Path, size_bytes: u64, mut buf: Buffer) -> Result<String, StoreError> {
    let file = File::open(path).map_err(io_at(path))?;
    let buf = buf.as_mut_slice();
    let mut hasher = Sha256::new();
    let mut offset = 0u64;
    while offset < size_bytes {
        let n = ((size_bytes - offset) as usize).min(buf.len());
        file.read_exact_at(&mut buf[..n], offset)
            .map_err(|e| changed_or_io(path, e))?;
        hasher.update(&buf[..n]);
        offset += n as u64;
    }
    Ok(hasher.finish_hex())
}

fn changed_or_io(path: &Path, e: std::io::Error) -> StoreError {
    if e.kind() == std::io::ErrorKind::UnexpectedEof {
        StoreError::Changed {
            path: path.to_owned(),
            message: "it is shorter than when it was listed".into(),
        }
    } else {
        StoreError::Io {
            path: path.to_owned(),
            source: e,
        }
    }
}

/// Fills `buf` from `path` at `offset` on the blocking pool.
async fn read_chunk(
    handle: &tokio::runtime::Handle,
    path: &Path,
    offset: u64,
    mut buf: Buffer,
) -> Result<Buffer, StoreError> {
    let owned = path.to_owned();
    handle
        .spawn_blocking(move || {
            let file = File::open(&owned).map_err(io_at(&owned))?;
            file.read_exact_at(buf.as_mut_slice(), offset)
                .map_err(|e| changed_or_io(&owned, e))?;
            Ok(buf)
        })
        .await
        .map_err(|e| join_err(path, e))?
}

fn check_same(file: &LocalFile, object: &StoredObject, sha256: String) -> Result<(), StoreError> {
    if sha256 == object.sha256 {
        Ok(())
    } else {
        Err(StoreError::Changed {
            path: file.path.clone(),
            message: format!("SHA-256 {} when hashed, {sha256} when sent", object.sha256),
        })
    }
}

async fn put_whole(
    shared: &Shared,
    handle: &tokio::runtime::Handle,
    file: &LocalFile,
    full_key: &str,
    object: &StoredObject,
) -> Result<(), StoreError> {
    let (buf, grant) = buffer(&shared.budget, &shared.pool, object.size_bytes).await;
    let buf = read_chunk(handle, &file.path, 0, buf).await?;
    check_same(file, object, crate::digest::sha256_hex(buf.as_ref()))?;
    let _request = shared.requests.acquire().await.expect("never closed");
    if let Some(limiter) = &shared.limiter {
        limiter.acquire(object.size_bytes).await;
    }
    let options = PutOptions {
        attributes: sha256_attributes(&object.sha256),
        ..PutOptions::default()
    };
    shared
        .store
        .put_opts(
            &ObjectPath::from(full_key),
            PutPayload::from(Bytes::from_owner(buf)),
            options,
        )
        .await
        .map_err(|e| shared.object_err(full_key, &e))?;
    drop(grant);
    shared
        .progress
        .bytes_sent
        .fetch_add(object.size_bytes, Ordering::SeqCst);
    Ok(())
}

impl Shared {
    fn object_err(&self, key: &str, e: &object_store::Error) -> StoreError {
        StoreError::Object {
            url: format!("s3://{}/{key}", self.bucket_name),
            message: bucket::describe(&self.endpoint, e),
        }
    }
}

/// A multipart upload: parts read one after the other (hashed on the
/// way, so the object is completed only if its bytes are the ones hashed
/// before), sent in parallel, each holding its buffer's grant until its
/// request ends. A failure aborts the upload, so it leaves no parts.
async fn put_parts(
    shared: &Arc<Shared>,
    handle: &tokio::runtime::Handle,
    file: &LocalFile,
    full_key: &str,
    object: &StoredObject,
) -> Result<(), StoreError> {
    let options = PutMultipartOptions {
        attributes: sha256_attributes(&object.sha256),
        ..PutMultipartOptions::default()
    };
    let mut upload = shared
        .store
        .put_multipart_opts(&ObjectPath::from(full_key), options)
        .await
        .map_err(|e| shared.object_err(full_key, &e))?;
    let sent = send_parts(shared, handle, file, full_key, object, upload.as_mut()).await;
    let result = match sent {
        Ok(()) => upload
            .complete()
            .await
            .map(|_| ())
            .map_err(|e| shared.object_err(full_key, &e)),
        Err(e) => Err(e),
    };
    if result.is_err() {
        // Best effort: an upload left open holds its parts in the bucket
        // until a lifecycle rule removes them (docs/storage.md).
        let _ = upload.abort().await;
    }
    result
}

async fn send_parts(
    shared: &Arc<Shared>,
    handle: &tokio::runtime::Handle,
    file: &LocalFile,
    full_key: &str,
    object: &StoredObject,
    upload: &mut dyn object_store::MultipartUpload,
) -> Result<(), StoreError> {
    let mut in_flight: JoinSet<Result<(), StoreError>> = JoinSet::new();
    let mut hasher = Sha256::new();
    let mut offset = 0u64;
    while offset < object.size_bytes {
        let len = (object.size_bytes - offset).min(shared.part_bytes);
        let (buf, grant) = buffer(&shared.budget, &shared.pool, len).await;
        let buf = read_chunk(handle, &file.path, offset, buf).await?;
        hasher.update(buf.as_ref());
        offset += len;
        let request = shared
            .requests
            .clone()
            .acquire_owned()
            .await
            .expect("never closed");
        if let Some(limiter) = &shared.limiter {
            limiter.acquire(len).await;
        }
        let part = upload.put_part(PutPayload::from(Bytes::from_owner(buf)));
        let task_shared = shared.clone();
        let key = full_key.to_owned();
        in_flight.spawn(async move {
            let result = part.await.map_err(|e| task_shared.object_err(&key, &e));
            // The request has ended (S3 drops its payload then): the
            // buffer's bytes go back to the bound.
            drop((grant, request));
            if result.is_ok() {
                task_shared
                    .progress
                    .bytes_sent
                    .fetch_add(len, Ordering::SeqCst);
                task_shared.progress.report();
            }
            result
        });
        // A failed part stops the upload now, not after the whole file.
        while let Some(done) = in_flight.try_join_next() {
            done.map_err(|e| join_err(&file.path, e))??;
        }
    }
    while let Some(done) = in_flight.join_next().await {
        done.map_err(|e| join_err(&file.path, e))??;
    }
    check_same(file, object, hasher.finish_hex())
}

/// Writes `objects.json` when every part's manifest is in the bucket and
/// returns the parts still awaited (empty: the take is complete).
///
/// With `parts.json` (the controller's copy) the take needs the
/// controller's and every listed part's manifest; without it, the
/// controller's alone. A node part's pusher waits for the controller's
/// `parts.json`. The merged manifest is sorted and has no time in it, so
/// two pushers that finalize at once write the same bytes.
pub fn finalize(
    bucket: &Bucket,
    take_url: &S3Url,
    is_node_part: bool,
) -> Result<Vec<String>, StoreError> {
    let parts_key = take_url.key(lightstage_take::parts::PARTS_FILE);
    let parts: Option<TakeParts> = read_json(bucket, &parts_key)?;
    if parts.is_none() && is_node_part {
        return Ok(vec![CONTROLLER_PART.into()]);
    }
    let mut names: BTreeSet<String> = BTreeSet::from([CONTROLLER_PART.to_owned()]);
    if let Some(parts) = &parts {
        names.extend(parts.parts.iter().map(|p| p.name.clone()));
    }
    let mut manifests = Vec::new();
    let mut waiting = Vec::new();
    for name in &names {
        let key = take_url.key(&layout::part_manifest_key(
            (name != CONTROLLER_PART).then_some(name.as_str()),
        ));
        match read_json::<TakeObjects>(bucket, &key)? {
            Some(m) => manifests.push((key, m)),
            None => waiting.push(name.clone()),
        }
    }
    if !waiting.is_empty() {
        return Ok(waiting);
    }
    let merged = merge(
        take_url.last_name().unwrap_or_default(),
        names.into_iter().collect(),
        &manifests,
    )
    .map_err(|message| StoreError::Manifest {
        location: take_url.to_string(),
        message,
    })?;
    bucket.put_small(&take_url.key(OBJECTS_FILE), Bytes::from(to_json(&merged)))?;
    Ok(Vec::new())
}

/// The parts' manifests as one: every object once, sorted by key. The
/// same key in two manifests must be the same object (a camera file
/// pushed by two parts that both hold it).
pub fn merge(
    take_id: &str,
    parts: Vec<String>,
    manifests: &[(String, TakeObjects)],
) -> Result<TakeObjects, String> {
    let mut objects: BTreeMap<&str, &StoredObject> = BTreeMap::new();
    for (key, m) in manifests {
        if m.take_id != take_id {
            return Err(format!(
                "{key}: take_id {:?}, the prefix is take {take_id:?}",
                m.take_id
            ));
        }
        for object in &m.objects {
            if let Some(other) = objects.insert(&object.key, object)
                && other != object
            {
                return Err(format!(
                    "{}: two parts pushed different objects under this key ({key} has {} bytes, SHA-256 {}; another {} bytes, SHA-256 {})",
                    object.key, object.size_bytes, object.sha256, other.size_bytes, other.sha256
                ));
            }
        }
    }
    Ok(TakeObjects {
        schema_version: lightstage_schemas::SCHEMA_VERSION,
        take_id: take_id.to_owned(),
        parts,
        objects: objects.into_values().cloned().collect(),
    })
}

/// A small JSON object of the bucket; `None` when absent.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(
    bucket: &Bucket,
    key: &str,
) -> Result<Option<T>, StoreError> {
    let Some(bytes) = bucket.get_small(key, MAX_MANIFEST_BYTES)? else {
        return Ok(None);
    };
    let location = bucket.url(key);
    let text = std::str::from_utf8(&bytes).map_err(|e| StoreError::Manifest {
        location: location.clone(),
        message: e.to_string(),
    })?;
    lightstage_schemas::from_json_str(&location, text)
        .map(Some)
        .map_err(|e| StoreError::Manifest {
            location,
            message: e.to_string(),
        })
}
