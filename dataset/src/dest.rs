//! Where an export is written ([`ExportDest`]): a local directory
//! ([`LocalDest`]) here, an object-store prefix in `lightstage-store`.
//!
//! Paths are relative and `/`-separated (`image/cam3.zip`). A file is
//! visible whole or not at all: a reader (a task's "is it done" check, the
//! finish step) never sees half of one, whichever process died writing it.

use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use crate::export::ExportError;

/// Where an export is written: a local directory, or (lightstage-store) an
/// object-store prefix.
pub trait ExportDest: Send + Sync + std::fmt::Debug {
    /// Where `rel` is, for messages (a path, an `s3://` URL).
    fn location(&self, rel: &str) -> String;
    /// Nothing there yet (an export never merges into another).
    fn is_empty(&self) -> Result<bool, ExportError>;
    /// The whole of `rel`, `None` when absent; longer than `limit_bytes` is
    /// an error naming the file and the limit.
    fn read(&self, rel: &str, limit_bytes: u64) -> Result<Option<Vec<u8>>, ExportError>;
    /// Writes the whole file, atomically visible (replacing an older one).
    fn write(&self, rel: &str, bytes: &[u8]) -> Result<(), ExportError>;
    /// A streamed file, visible only after [`DestWriter::finish`]; dropped
    /// unfinished, nothing is visible.
    fn create(&self, rel: &str) -> Result<Box<dyn DestWriter>, ExportError>;
    /// Removes `rel` and any unfinished stream of it; absent is not an error.
    fn remove(&self, rel: &str) -> Result<(), ExportError>;
    /// The rel paths of the visible files under `prefix` (`.tasks/`), sorted.
    fn list(&self, prefix: &str) -> Result<Vec<String>, ExportError>;
}

/// A streamed file of an [`ExportDest`].
pub trait DestWriter: Write + Send {
    /// Makes the file visible under its name.
    fn finish(self: Box<Self>) -> Result<(), ExportError>;
}

/// A local directory: each file is written to a hidden `.NAME.partial`
/// beside it and renamed into place, so a killed writer leaves no file
/// under the real name. The partial name is fixed, so a retry overwrites a
/// dead attempt's leftovers instead of accumulating them.
#[derive(Debug, Clone)]
pub struct LocalDest {
    root: PathBuf,
}

impl LocalDest {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    fn path(&self, rel: &str) -> Result<PathBuf, ExportError> {
        if !is_relative_path(rel) {
            return Err(ExportError::Dest {
                location: format!("{}/{rel}", self.root.display()),
                message: "not a relative path with `/` separators".into(),
            });
        }
        Ok(self.root.join(rel))
    }

    fn partial_of(path: &Path) -> PathBuf {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
        path.with_file_name(format!(".{}.partial", name.unwrap_or_default()))
    }

    fn open_partial(&self, rel: &str) -> Result<(PathBuf, PathBuf, File), ExportError> {
        let path = self.path(rel)?;
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(io_at(parent))?;
        }
        let partial = Self::partial_of(&path);
        // Another writer's `remove` may take the directory away between
        // its creation and ours (it removes a directory it left empty):
        // create it again.
        let mut tries = 0;
        let file = loop {
            match File::create(&partial) {
                Err(e) if e.kind() == io::ErrorKind::NotFound && tries < 3 => {
                    tries += 1;
                    if let Some(parent) = path.parent() {
                        std::fs::create_dir_all(parent).map_err(io_at(parent))?;
                    }
                }
                other => break other.map_err(io_at(&partial))?,
            }
        };
        Ok((path, partial, file))
    }
}

/// Whether `rel` is a relative path of plain components joined by `/`
/// (no empty, `.` or `..` component, no `\\`): what every destination
/// accepts, so none writes outside its root.
pub fn is_relative_path(rel: &str) -> bool {
    !rel.is_empty()
        && !rel.starts_with('/')
        && !rel.contains('\\')
        && rel
            .split('/')
            .all(|p| !p.is_empty() && p != "." && p != "..")
}

fn io_at(path: &Path) -> impl FnOnce(io::Error) -> ExportError + '_ {
    move |source| ExportError::Io {
        path: path.to_owned(),
        source,
    }
}

fn is_partial(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".partial")
}

impl ExportDest for LocalDest {
    fn location(&self, rel: &str) -> String {
        if rel.is_empty() {
            self.root.display().to_string()
        } else {
            self.root.join(rel).display().to_string()
        }
    }

    fn is_empty(&self) -> Result<bool, ExportError> {
        match std::fs::read_dir(&self.root) {
            Ok(mut entries) => Ok(entries.next().is_none()),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(true),
            Err(e) => Err(io_at(&self.root)(e)),
        }
    }

    fn read(&self, rel: &str, limit_bytes: u64) -> Result<Option<Vec<u8>>, ExportError> {
        let path = self.path(rel)?;
        let file = match File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io_at(&path)(e)),
        };
        let mut bytes = Vec::new();
        // One byte past the limit tells "too long" from "exactly the limit".
        file.take(limit_bytes.saturating_add(1))
            .read_to_end(&mut bytes)
            .map_err(io_at(&path))?;
        if bytes.len() as u64 > limit_bytes {
            return Err(ExportError::Dest {
                location: path.display().to_string(),
                message: format!("longer than the limit of {limit_bytes} bytes"),
            });
        }
        Ok(Some(bytes))
    }

    fn write(&self, rel: &str, bytes: &[u8]) -> Result<(), ExportError> {
        let (path, partial, mut file) = self.open_partial(rel)?;
        file.write_all(bytes).map_err(io_at(&partial))?;
        drop(file);
        std::fs::rename(&partial, &path).map_err(io_at(&path))
    }

    fn create(&self, rel: &str) -> Result<Box<dyn DestWriter>, ExportError> {
        let (path, partial, file) = self.open_partial(rel)?;
        Ok(Box::new(LocalWriter {
            out: BufWriter::new(file),
            path,
            partial,
        }))
    }

    fn remove(&self, rel: &str) -> Result<(), ExportError> {
        let path = self.path(rel)?;
        for p in [Self::partial_of(&path), path.clone()] {
            match std::fs::remove_file(&p) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::NotFound => {}
                Err(e) => return Err(io_at(&p)(e)),
            }
        }
        // A directory left empty goes too (an object store has none); one
        // still holding files stays, which is why the error is ignored.
        if let Some(parent) = path.parent()
            && parent != self.root
        {
            let _ = std::fs::remove_dir(parent);
        }
        Ok(())
    }

    fn list(&self, prefix: &str) -> Result<Vec<String>, ExportError> {
        let mut out = Vec::new();
        let mut stack = vec![(self.root.clone(), String::new())];
        while let Some((dir, rel_dir)) = stack.pop() {
            let entries = match std::fs::read_dir(&dir) {
                Ok(e) => e,
                Err(e) if e.kind() == io::ErrorKind::NotFound => continue,
                Err(e) => return Err(io_at(&dir)(e)),
            };
            for entry in entries {
                let entry = entry.map_err(io_at(&dir))?;
                let name = entry.file_name().to_string_lossy().into_owned();
                let rel = format!("{rel_dir}{name}");
                let kind = entry.file_type().map_err(io_at(&entry.path()))?;
                if kind.is_dir() {
                    // Only descend where the prefix can still match.
                    let sub = format!("{rel}/");
                    if sub.starts_with(prefix) || prefix.starts_with(&sub) {
                        stack.push((entry.path(), sub));
                    }
                } else if !is_partial(&name) && rel.starts_with(prefix) {
                    out.push(rel);
                }
            }
        }
        out.sort();
        Ok(out)
    }
}

#[derive(Debug)]
struct LocalWriter {
    out: BufWriter<File>,
    path: PathBuf,
    partial: PathBuf,
}

impl Write for LocalWriter {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.out.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

impl DestWriter for LocalWriter {
    fn finish(self: Box<Self>) -> Result<(), ExportError> {
        let LocalWriter { out, path, partial } = *self;
        out.into_inner()
            .map_err(|e| io_at(&partial)(e.into_error()))?;
        std::fs::rename(&partial, &path).map_err(io_at(&path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_streamed_file_is_invisible_until_finished() {
        let dir = tempfile::tempdir().unwrap();
        let dest = LocalDest::new(dir.path().join("out"));
        assert!(dest.is_empty().unwrap());
        let mut w = dest.create("image/cam1.zip").unwrap();
        w.write_all(b"half").unwrap();
        assert_eq!(dest.read("image/cam1.zip", 100).unwrap(), None);
        assert!(dest.list("").unwrap().is_empty());
        w.finish().unwrap();
        assert_eq!(dest.read("image/cam1.zip", 100).unwrap().unwrap(), b"half");
        assert_eq!(dest.list("image/").unwrap(), vec!["image/cam1.zip"]);
        assert!(!dest.is_empty().unwrap());
    }

    #[test]
    fn a_dead_writer_leaves_nothing_a_retry_or_remove_cannot_clear() {
        let dir = tempfile::tempdir().unwrap();
        let dest = LocalDest::new(dir.path());
        let mut w = dest.create("image/cam2.zip").unwrap();
        w.write_all(b"killed").unwrap();
        drop(w); // as if the process died
        dest.remove("image/cam2.zip").unwrap();
        assert!(
            !dir.path().join("image").exists(),
            "empty directory removed"
        );
        assert!(dest.is_empty().unwrap());
    }

    #[test]
    fn reads_are_bounded_and_paths_relative() {
        let dir = tempfile::tempdir().unwrap();
        let dest = LocalDest::new(dir.path());
        dest.write(".tasks/cam1.json", b"0123456789").unwrap();
        assert_eq!(
            dest.read(".tasks/cam1.json", 10).unwrap().unwrap().len(),
            10
        );
        let e = dest.read(".tasks/cam1.json", 9).unwrap_err().to_string();
        assert!(e.contains("cam1.json") && e.contains("9 bytes"), "{e}");
        for bad in ["", "/abs", "a/../b", "a//b"] {
            assert!(dest.write(bad, b"").is_err(), "{bad}");
        }
        assert_eq!(dest.list(".tasks/").unwrap(), vec![".tasks/cam1.json"]);
        assert!(dest.list("image/").unwrap().is_empty());
    }
}
