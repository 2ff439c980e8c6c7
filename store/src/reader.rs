//! Reading a take straight from the bucket: `ObjectTakeStore` serves a
//! part's files by ranged GETs, `ObjectParts` maps a node part's files
//! per the layout, and `open_take` opens a `MultiPartTake` from an
//! `s3://` address. Only a complete take (with `objects.json`) is read.

use std::collections::BTreeMap;
use std::sync::Arc;

use lightstage_schemas::TakePart;
use lightstage_schemas::nodes::CONTROLLER_PART;
use lightstage_take::store::check_rel_path;
use lightstage_take::{MultiPartTake, PartConnector, PartSources, TakeError, TakeStore};

use crate::bucket::Bucket;
use crate::layout::object_key;
use crate::url::S3Url;
use crate::{StoreError, pull::read_objects};

/// One part of a complete take in the bucket.
#[derive(Debug, Clone)]
pub struct ObjectTakeStore {
    bucket: Arc<Bucket>,
    take_url: S3Url,
    /// `None`: the controller's files (or a one-directory take's).
    part: Option<String>,
    /// Object sizes from `objects.json`, by key relative to the take.
    sizes: Arc<BTreeMap<String, u64>>,
}

impl ObjectTakeStore {
    /// The controller's part of the take at `take_url`; refused without
    /// `objects.json`.
    pub fn open(bucket: Arc<Bucket>, take_url: &S3Url) -> Result<Self, StoreError> {
        let objects = read_objects(&bucket, take_url)?;
        let sizes = objects
            .objects
            .into_iter()
            .map(|o| (o.key, o.size_bytes))
            .collect();
        Ok(Self {
            bucket,
            take_url: take_url.clone(),
            part: None,
            sizes: Arc::new(sizes),
        })
    }

    /// The same take's node part `name`.
    pub fn part(&self, name: &str) -> Self {
        Self {
            part: (name != CONTROLLER_PART).then(|| name.to_owned()),
            ..self.clone()
        }
    }

    fn key(&self, rel: &str) -> Result<String, TakeError> {
        check_rel_path(rel)?;
        Ok(object_key(self.part.as_deref(), rel))
    }
}

impl TakeStore for ObjectTakeStore {
    fn location(&self, rel: &str) -> String {
        let key = object_key(self.part.as_deref(), rel);
        if rel.is_empty() {
            match &self.part {
                Some(p) => format!("{}/parts/{p}", self.take_url),
                None => self.take_url.to_string(),
            }
        } else {
            format!("{}/{key}", self.take_url)
        }
    }

    fn file_len(&self, rel: &str) -> Result<Option<u64>, TakeError> {
        let key = self.key(rel)?;
        Ok(self.sizes.get(&key).copied())
    }

    fn read_at(&self, rel: &str, offset: u64, out: &mut [u8]) -> Result<usize, TakeError> {
        let key = self.key(rel)?;
        let len = self
            .sizes
            .get(&key)
            .copied()
            .ok_or_else(|| TakeError::NotFound {
                location: self.location(rel),
            })?;
        if offset >= len || out.is_empty() {
            return Ok(0);
        }
        let end = len.min(offset.saturating_add(out.len() as u64));
        let bytes = self
            .bucket
            .get_range(&self.take_url.key(&key), offset..end)
            .map_err(|e| TakeError::Remote {
                location: self.location(rel),
                message: e.to_string(),
            })?;
        let n = bytes.len().min(out.len());
        out[..n].copy_from_slice(&bytes[..n]);
        Ok(n)
    }
}

/// Opens a node part of a take in the bucket: its `take.json` and
/// journals under `parts/<name>/`, its cameras with everyone's.
#[derive(Debug, Clone)]
pub struct ObjectParts {
    controller: ObjectTakeStore,
}

impl ObjectParts {
    pub fn new(controller: ObjectTakeStore) -> Self {
        Self { controller }
    }
}

impl PartConnector for ObjectParts {
    fn connect(&self, take_id: &str, part: &TakePart) -> Result<Arc<dyn TakeStore>, TakeError> {
        if self.controller.take_url.last_name() != Some(take_id) {
            return Err(TakeError::Part {
                part: part.name.clone(),
                message: format!(
                    "take {take_id:?} is not the take at {}",
                    self.controller.take_url
                ),
            });
        }
        Ok(Arc::new(self.controller.part(&part.name)))
    }
}

/// Opens the complete take at `url` (`s3://BUCKET/PREFIX/<take-id>`) with
/// the environment's client settings, every part read from the bucket.
pub fn open_take(url: &str) -> Result<MultiPartTake, StoreError> {
    let take_url = S3Url::parse(url)?;
    let bucket = Arc::new(Bucket::from_env(&take_url.bucket)?);
    open_take_in(bucket, &take_url)
}

pub fn open_take_in(bucket: Arc<Bucket>, take_url: &S3Url) -> Result<MultiPartTake, StoreError> {
    let controller = ObjectTakeStore::open(bucket, take_url)?;
    let sources = PartSources {
        local: BTreeMap::new(),
        remote: Some(Arc::new(ObjectParts::new(controller.clone()))),
    };
    Ok(MultiPartTake::open_store(Arc::new(controller), &sources)?)
}
