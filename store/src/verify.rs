//! `verify`: every object of a take, in the bucket or in a directory,
//! against its `objects.json`.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use futures_util::StreamExt;
use lightstage_schemas::{StoredObject, TakeObjects};
use lightstage_take::store::check_rel_path;
use object_store::ObjectStoreExt;
use object_store::path::Path as ObjectPath;
use serde::Serialize;

use crate::bucket::{Bucket, describe};
use crate::digest::Sha256;
use crate::layout::{MAX_MANIFEST_BYTES, OBJECTS_FILE};
use crate::url::S3Url;
use crate::{StoreError, io_at};

/// Bytes read from a local file at a time.
const READ_BUFFER_BYTES: usize = 1 << 20;

/// One object that is not what `objects.json` says.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct BadObject {
    pub key: String,
    pub problem: String,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct VerifySummary {
    /// The take's address or directory.
    pub take: String,
    pub objects: u64,
    pub bytes: u64,
    /// Empty when every object matched.
    pub bad: Vec<BadObject>,
}

impl VerifySummary {
    pub fn ok(&self) -> bool {
        self.bad.is_empty()
    }
}

fn problem(object: &StoredObject, n: u64, sha256: &str) -> Option<String> {
    if n != object.size_bytes {
        Some(format!(
            "{n} bytes, objects.json says {}",
            object.size_bytes
        ))
    } else if sha256 != object.sha256 {
        Some(format!(
            "SHA-256 {sha256}, objects.json says {}",
            object.sha256
        ))
    } else {
        None
    }
}

/// Fetches every object of the take at `take_url` (one stream at a time,
/// memory of one chunk) and checks its size and SHA-256.
pub fn verify_bucket(bucket: &Bucket, take_url: &S3Url) -> Result<VerifySummary, StoreError> {
    let objects = crate::pull::read_objects(bucket, take_url)?;
    verify_objects(bucket, take_url, &objects)
}

/// [`verify_bucket`] against `objects`, the take's `objects.json` as the
/// caller read it (retention checks its local files against the same
/// list).
pub fn verify_objects(
    bucket: &Bucket,
    take_url: &S3Url,
    objects: &TakeObjects,
) -> Result<VerifySummary, StoreError> {
    let store = bucket.store().clone();
    let mut bad = Vec::new();
    for object in &objects.objects {
        let key = take_url.key(&object.key);
        let result = bucket.block_on(async {
            let mut stream = store
                .get(&ObjectPath::from(key.as_str()))
                .await?
                .into_stream();
            let mut hasher = Sha256::new();
            let mut n = 0u64;
            while let Some(chunk) = stream.next().await {
                let chunk = chunk?;
                n += chunk.len() as u64;
                hasher.update(&chunk);
            }
            Ok::<_, object_store::Error>((n, hasher.finish_hex()))
        })?;
        match result {
            Ok((n, sha256)) => {
                if let Some(p) = problem(object, n, &sha256) {
                    bad.push(BadObject {
                        key: object.key.clone(),
                        problem: p,
                    });
                }
            }
            Err(object_store::Error::NotFound { .. }) => bad.push(BadObject {
                key: object.key.clone(),
                problem: "missing from the bucket".into(),
            }),
            Err(e) => {
                return Err(StoreError::Object {
                    url: bucket.url(&key),
                    message: describe(bucket.endpoint(), &e),
                });
            }
        }
    }
    Ok(summary(take_url.to_string(), objects, bad))
}

fn summary(take: String, objects: &TakeObjects, bad: Vec<BadObject>) -> VerifySummary {
    VerifySummary {
        take,
        objects: objects.objects.len() as u64,
        bytes: objects.objects.iter().map(|o| o.size_bytes).sum(),
        bad,
    }
}

/// [`verify_bucket`] with the environment's client settings.
pub fn verify_url(take_url: &S3Url) -> Result<VerifySummary, StoreError> {
    verify_bucket(&Bucket::from_env(&take_url.bucket)?, take_url)
}

/// Checks a directory (a pulled take) against its `objects.json`.
pub fn verify_dir(dir: &Path) -> Result<VerifySummary, StoreError> {
    let manifest_path = dir.join(OBJECTS_FILE);
    let len = std::fs::metadata(&manifest_path)
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                StoreError::Incomplete {
                    url: dir.display().to_string(),
                }
            } else {
                io_at(&manifest_path)(e)
            }
        })?
        .len();
    if len > MAX_MANIFEST_BYTES {
        return Err(StoreError::Manifest {
            location: manifest_path.display().to_string(),
            message: format!("{len} bytes, more than {MAX_MANIFEST_BYTES}"),
        });
    }
    let objects: TakeObjects =
        lightstage_schemas::read_json_file(&manifest_path).map_err(|e| StoreError::Manifest {
            location: manifest_path.display().to_string(),
            message: e.to_string(),
        })?;
    let mut bad = Vec::new();
    for object in &objects.objects {
        check_rel_path(&object.key)?;
        let path = dir.join(&object.key);
        match hash_local(&path)? {
            Some((n, sha256)) => {
                if let Some(p) = problem(object, n, &sha256) {
                    bad.push(BadObject {
                        key: object.key.clone(),
                        problem: p,
                    });
                }
            }
            None => bad.push(BadObject {
                key: object.key.clone(),
                problem: "missing from the directory".into(),
            }),
        }
    }
    Ok(summary(dir.display().to_string(), &objects, bad))
}

/// Size and SHA-256 of a local file; `None` when there is none.
fn hash_local(path: &Path) -> Result<Option<(u64, String)>, StoreError> {
    let mut file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_at(path)(e)),
    };
    let mut buf = vec![0u8; READ_BUFFER_BYTES];
    let mut hasher = Sha256::new();
    let mut n = 0u64;
    loop {
        let got = file.read(&mut buf).map_err(io_at(path))?;
        if got == 0 {
            break;
        }
        hasher.update(&buf[..got]);
        n += got as u64;
    }
    Ok(Some((n, hasher.finish_hex())))
}

/// Whether `path` holds `object` already (size first, then SHA-256).
pub(crate) fn local_matches(path: &Path, object: &StoredObject) -> Result<bool, StoreError> {
    match std::fs::metadata(path) {
        Ok(m) if m.len() == object.size_bytes => {}
        Ok(_) => return Ok(false),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(io_at(path)(e)),
    }
    Ok(hash_local(path)?.is_some_and(|(n, sha)| n == object.size_bytes && sha == object.sha256))
}

pub(crate) fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let tmp = PathBuf::from(format!("{}.tmp", path.display()));
    let mut file = File::create(&tmp).map_err(io_at(&tmp))?;
    file.write_all(bytes).map_err(io_at(&tmp))?;
    file.sync_all().map_err(io_at(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_at(path))
}
