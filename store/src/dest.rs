//! An export written straight into a bucket (`lightstage export ... --out
//! s3://BUCKET/PREFIX`): the dataset crate's [`ExportDest`] over a
//! [`Bucket`] prefix.
//!
//! A streamed file (a camera's ZIP) goes up as a multipart upload, a part
//! at a time, so memory is one part whatever the file's size; S3 shows an
//! object only once its upload completes, so a task killed mid-file leaves
//! nothing under the name (the dangling upload is aborted when the writer is
//! dropped unfinished, and is invisible to listings either way).

use std::io::{self, Write};
use std::sync::Arc;

use bytes::Bytes;
use lightstage_dataset::dest::{DestWriter, ExportDest};
use lightstage_dataset::export::ExportError;
use object_store::path::Path as ObjectPath;
use object_store::{MultipartUpload, ObjectStoreExt, PutPayload};

use crate::{Bucket, S3Url};

/// Bytes a streamed file's parts hold: S3's minimum part is 5 MiB (all but
/// the last); one part in memory at a time.
pub const DEST_PART_BYTES: usize = 8 << 20;

/// An export's destination under `s3://BUCKET/PREFIX/`.
#[derive(Debug, Clone)]
pub struct S3Dest {
    bucket: Arc<Bucket>,
    prefix: String,
}

impl S3Dest {
    pub fn new(bucket: Arc<Bucket>, url: &S3Url) -> Self {
        Self {
            bucket,
            prefix: url.prefix.trim_end_matches('/').to_owned(),
        }
    }

    /// `url` with the client settings of the environment, checked against
    /// the bucket (credentials, bucket, endpoint) before anything is written.
    pub fn connect(url: &S3Url) -> Result<Self, crate::StoreError> {
        let bucket = Bucket::from_env(&url.bucket)?;
        bucket.preflight(&url.prefix)?;
        Ok(Self::new(Arc::new(bucket), url))
    }

    fn key(&self, rel: &str) -> Result<String, ExportError> {
        if !lightstage_dataset::dest::is_relative_path(rel) {
            return Err(ExportError::Dest {
                location: self.location(rel),
                message: "not a relative path with `/` separators".into(),
            });
        }
        Ok(if self.prefix.is_empty() {
            rel.to_owned()
        } else {
            format!("{}/{rel}", self.prefix)
        })
    }

    fn failed(&self, rel: &str, e: impl std::fmt::Display) -> ExportError {
        ExportError::Dest {
            location: self.location(rel),
            message: e.to_string(),
        }
    }

    fn dir_prefix(&self) -> String {
        if self.prefix.is_empty() {
            String::new()
        } else {
            format!("{}/", self.prefix)
        }
    }
}

impl ExportDest for S3Dest {
    fn location(&self, rel: &str) -> String {
        match (self.prefix.is_empty(), rel.is_empty()) {
            (true, _) => self.bucket.url(rel),
            (false, true) => self.bucket.url(&self.prefix),
            (false, false) => self.bucket.url(&format!("{}/{rel}", self.prefix)),
        }
    }

    fn is_empty(&self) -> Result<bool, ExportError> {
        let listed = self
            .bucket
            .list(&self.prefix)
            .map_err(|e| self.failed("", e))?;
        Ok(listed.is_empty())
    }

    fn read(&self, rel: &str, limit_bytes: u64) -> Result<Option<Vec<u8>>, ExportError> {
        let key = self.key(rel)?;
        let got = self
            .bucket
            .get_small(&key, limit_bytes)
            .map_err(|e| self.failed(rel, e))?;
        Ok(got.map(|b| b.to_vec()))
    }

    fn write(&self, rel: &str, bytes: &[u8]) -> Result<(), ExportError> {
        let key = self.key(rel)?;
        self.bucket
            .put_small(&key, Bytes::copy_from_slice(bytes))
            .map_err(|e| self.failed(rel, e))
    }

    fn create(&self, rel: &str) -> Result<Box<dyn DestWriter>, ExportError> {
        let key = self.key(rel)?;
        Ok(Box::new(S3Writer {
            bucket: Arc::clone(&self.bucket),
            location: self.location(rel),
            path: ObjectPath::from(key.as_str()),
            upload: None,
            buffer: Vec::with_capacity(DEST_PART_BYTES),
        }))
    }

    fn remove(&self, rel: &str) -> Result<(), ExportError> {
        let key = self.key(rel)?;
        let path = ObjectPath::from(key.as_str());
        let store = Arc::clone(self.bucket.store());
        let result = self
            .bucket
            .block_on(async move { store.delete(&path).await })
            .map_err(|e| self.failed(rel, e))?;
        match result {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(self.failed(rel, e)),
        }
    }

    fn list(&self, prefix: &str) -> Result<Vec<String>, ExportError> {
        let base = self.dir_prefix();
        let under = format!("{base}{}", prefix.trim_end_matches('/'));
        let listed = self
            .bucket
            .list(&under)
            .map_err(|e| self.failed(prefix, e))?;
        let mut rels: Vec<String> = listed
            .into_iter()
            .filter_map(|(key, _)| key.strip_prefix(&base).map(str::to_owned))
            .filter(|rel| rel.starts_with(prefix))
            .collect();
        rels.sort();
        Ok(rels)
    }
}

/// A streamed object: parts of [`DEST_PART_BYTES`] go up as they fill; a
/// file smaller than one part is a single PUT at `finish`.
struct S3Writer {
    bucket: Arc<Bucket>,
    location: String,
    path: ObjectPath,
    upload: Option<Box<dyn MultipartUpload>>,
    buffer: Vec<u8>,
}

impl S3Writer {
    fn io_err(&self, e: impl std::fmt::Display) -> io::Error {
        io::Error::other(format!("{}: {e}", self.location))
    }

    /// Sends the buffer as the next part, starting the upload if need be.
    fn send_part(&mut self) -> io::Result<()> {
        let store = Arc::clone(self.bucket.store());
        if self.upload.is_none() {
            let path = self.path.clone();
            let started = self
                .bucket
                .block_on(async move { store.put_multipart(&path).await })
                .map_err(|e| self.io_err(e))?
                .map_err(|e| self.io_err(e))?;
            self.upload = Some(started);
        }
        let payload = PutPayload::from(std::mem::take(&mut self.buffer));
        self.buffer.reserve(DEST_PART_BYTES);
        let Some(upload) = self.upload.as_mut() else {
            return Err(io::Error::other("the upload was not started"));
        };
        let part = upload.put_part(payload);
        let sent = self.bucket.block_on(part).map_err(|e| self.io_err(e))?;
        sent.map_err(|e| self.io_err(e))
    }
}

impl Write for S3Writer {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let room = DEST_PART_BYTES - self.buffer.len();
        let n = data.len().min(room);
        self.buffer.extend_from_slice(&data[..n]);
        if self.buffer.len() == DEST_PART_BYTES {
            self.send_part()?;
        }
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl DestWriter for S3Writer {
    fn finish(mut self: Box<Self>) -> Result<(), ExportError> {
        let failed = |location: &str, e: &dyn std::fmt::Display| ExportError::Dest {
            location: location.to_owned(),
            message: e.to_string(),
        };
        if self.upload.is_none() {
            let key = self.path.to_string();
            let bytes = Bytes::from(std::mem::take(&mut self.buffer));
            return self
                .bucket
                .put_small(&key, bytes)
                .map_err(|e| failed(&self.location, &e));
        }
        if !self.buffer.is_empty() {
            self.send_part().map_err(|e| failed(&self.location, &e))?;
        }
        let mut upload = self.upload.take();
        let Some(up) = upload.as_mut() else {
            return Err(failed(&self.location, &"the upload was not started"));
        };
        let done = self
            .bucket
            .block_on(up.complete())
            .map_err(|e| failed(&self.location, &e))?;
        done.map(|_| ()).map_err(|e| failed(&self.location, &e))
    }
}

impl Drop for S3Writer {
    fn drop(&mut self) {
        // Unfinished: abort the upload so its parts do not linger.
        if let Some(mut upload) = self.upload.take() {
            let _ = self.bucket.block_on(upload.abort());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use object_store::memory::InMemory;

    fn dest() -> S3Dest {
        let bucket = Bucket::from_store(Arc::new(InMemory::new()), "bkt", "memory").unwrap();
        S3Dest::new(
            Arc::new(bucket),
            &S3Url::parse("s3://bkt/datasets/t1").unwrap(),
        )
    }

    #[test]
    fn files_are_visible_only_once_finished_and_round_trip() {
        let d = dest();
        assert!(d.is_empty().unwrap());
        d.write("a.json", b"{}").unwrap();
        assert_eq!(d.read("a.json", 10).unwrap().unwrap(), b"{}");
        assert!(d.read("a.json", 1).is_err(), "over the limit");
        assert_eq!(d.read("absent", 10).unwrap(), None);
        // A streamed file bigger than two parts.
        let big: Vec<u8> = (0..2 * DEST_PART_BYTES + 12345)
            .map(|i| (i * 31 % 251) as u8)
            .collect();
        let mut w = d.create("image/cam1.zip").unwrap();
        for chunk in big.chunks(100_000) {
            w.write_all(chunk).unwrap();
        }
        assert!(
            !d.list("image/")
                .unwrap()
                .contains(&"image/cam1.zip".to_string())
        );
        w.finish().unwrap();
        let back = d.read("image/cam1.zip", u64::MAX).unwrap().unwrap();
        assert!(back == big, "the streamed object reads back byte for byte");
        // Dropped unfinished: nothing under the name.
        let mut w = d.create("image/cam2.zip").unwrap();
        w.write_all(&big).unwrap();
        drop(w);
        assert_eq!(d.read("image/cam2.zip", u64::MAX).unwrap(), None);
        assert_eq!(
            d.list("").unwrap(),
            vec!["a.json".to_string(), "image/cam1.zip".to_string()]
        );
        d.remove("a.json").unwrap();
        d.remove("a.json").unwrap();
        assert_eq!(d.list("").unwrap(), vec!["image/cam1.zip".to_string()]);
        assert!(d.write("../x", b"").is_err());
    }
}
