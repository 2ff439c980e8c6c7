//! `pull_take`: a complete take in the bucket into a local directory,
//! resumably, every object checked against `objects.json`.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use futures_util::StreamExt;
use lightstage_schemas::{StoredObject, TakeObjects};
use lightstage_take::store::check_rel_path;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, ObjectStoreExt};
use serde::Serialize;

use crate::bucket::{Bucket, describe};
use crate::digest::Sha256;
use crate::layout::OBJECTS_FILE;
use crate::url::S3Url;
use crate::{StoreError, io_at};

/// Objects fetched at once.
pub const DEFAULT_PULL_CONCURRENCY: usize = 4;

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct PullSummary {
    pub take_id: String,
    pub url: String,
    pub dir: PathBuf,
    pub objects: u64,
    pub objects_fetched: u64,
    /// Objects already in the directory with the right size and SHA-256.
    pub objects_kept: u64,
    pub bytes_total: u64,
    pub bytes_fetched: u64,
    pub elapsed_ns: u64,
}

/// The take's `objects.json`, or [`StoreError::Incomplete`].
pub fn read_objects(bucket: &Bucket, take_url: &S3Url) -> Result<TakeObjects, StoreError> {
    let objects: TakeObjects = crate::push::read_json(bucket, &take_url.key(OBJECTS_FILE))?
        .ok_or_else(|| StoreError::Incomplete {
            url: take_url.to_string(),
        })?;
    if Some(objects.take_id.as_str()) != take_url.last_name() {
        return Err(StoreError::Manifest {
            location: bucket.url(&take_url.key(OBJECTS_FILE)),
            message: format!(
                "take_id {:?}, but the prefix names take {:?}",
                objects.take_id,
                take_url.last_name().unwrap_or_default()
            ),
        });
    }
    for object in &objects.objects {
        check_rel_path(&object.key)?;
    }
    Ok(objects)
}

/// Pulls the take at `take_url` (`s3://BUCKET/PREFIX/<take-id>`) into
/// `dir`, mirroring the bucket's layout, with the environment's client
/// settings; `objects.json` is written last.
pub fn pull_take(take_url: &S3Url, dir: &Path) -> Result<PullSummary, StoreError> {
    let bucket = Bucket::from_env(&take_url.bucket)?;
    pull_take_from(&bucket, take_url, dir, DEFAULT_PULL_CONCURRENCY)
}

pub fn pull_take_from(
    bucket: &Bucket,
    take_url: &S3Url,
    dir: &Path,
    concurrency: usize,
) -> Result<PullSummary, StoreError> {
    let started = Instant::now();
    let objects = read_objects(bucket, take_url)?;
    std::fs::create_dir_all(dir).map_err(io_at(dir))?;
    let handle = bucket.handle();
    let store = bucket.store().clone();
    let endpoint = bucket.endpoint().to_owned();
    let results = bucket.block_on(async {
        let pulling = futures_util::stream::iter(objects.objects.iter().cloned())
            .map(|object| {
                let (handle, store, endpoint) = (handle.clone(), store.clone(), endpoint.clone());
                let path = dir.join(&object.key);
                let full_key = take_url.key(&object.key);
                let url = bucket.url(&full_key);
                let blocking = handle.clone();
                async move {
                    blocking
                        .spawn_blocking(move || {
                            pull_object(
                                &handle,
                                store.as_ref(),
                                &endpoint,
                                &url,
                                &full_key,
                                &object,
                                &path,
                            )
                        })
                        .await
                        .unwrap_or_else(|e| {
                            Err(StoreError::Io {
                                path: PathBuf::new(),
                                source: std::io::Error::other(e.to_string()),
                            })
                        })
                }
            })
            .buffer_unordered(concurrency.max(1));
        let (mut fetched, mut bytes) = (0u64, 0u64);
        let mut pulling = std::pin::pin!(pulling);
        while let Some(result) = pulling.next().await {
            if let Some(n) = result? {
                fetched += 1;
                bytes += n;
            }
        }
        Ok::<_, StoreError>((fetched, bytes))
    })?;
    let (fetched, bytes_fetched) = results?;
    crate::verify::write_file_atomic(&dir.join(OBJECTS_FILE), &crate::push::to_json(&objects))?;
    Ok(PullSummary {
        take_id: objects.take_id.clone(),
        url: take_url.to_string(),
        dir: dir.to_owned(),
        objects: objects.objects.len() as u64,
        objects_fetched: fetched,
        objects_kept: objects.objects.len() as u64 - fetched,
        bytes_total: objects.objects.iter().map(|o| o.size_bytes).sum(),
        bytes_fetched,
        elapsed_ns: started.elapsed().as_nanos() as u64,
    })
}

/// Fetches one object unless `path` already holds it; returns the bytes
/// fetched, `None` when kept. Written to `<path>.pulling`, checked, then
/// renamed: a pull killed midway never leaves a wrong file under the
/// object's name.
fn pull_object(
    handle: &tokio::runtime::Handle,
    store: &dyn ObjectStore,
    endpoint: &str,
    url: &str,
    full_key: &str,
    object: &StoredObject,
    path: &Path,
) -> Result<Option<u64>, StoreError> {
    if crate::verify::local_matches(path, object)? {
        return Ok(None);
    }
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io_at(parent))?;
    }
    let tmp = PathBuf::from(format!("{}.pulling", path.display()));
    let mut out = File::create(&tmp).map_err(io_at(&tmp))?;
    let fail = |e: object_store::Error| StoreError::Object {
        url: url.to_owned(),
        message: describe(endpoint, &e),
    };
    let location = ObjectPath::from(full_key);
    let mut stream = handle
        .block_on(store.get(&location))
        .map_err(fail)?
        .into_stream();
    let mut hasher = Sha256::new();
    let mut n = 0u64;
    while let Some(chunk) = handle.block_on(stream.next()) {
        let chunk = chunk.map_err(fail)?;
        n += chunk.len() as u64;
        if n > object.size_bytes {
            break;
        }
        hasher.update(&chunk);
        out.write_all(&chunk).map_err(io_at(&tmp))?;
    }
    let sha256 = hasher.finish_hex();
    if n != object.size_bytes || sha256 != object.sha256 {
        let _ = std::fs::remove_file(&tmp);
        return Err(StoreError::Checksum {
            url: url.to_owned(),
            message: format!(
                "objects.json says {} bytes, SHA-256 {}; the bucket sent {}{n} bytes, SHA-256 {sha256}",
                object.size_bytes,
                object.sha256,
                if n > object.size_bytes {
                    "more than "
                } else {
                    ""
                }
            ),
        });
    }
    out.sync_all().map_err(io_at(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_at(path))?;
    Ok(Some(n))
}
