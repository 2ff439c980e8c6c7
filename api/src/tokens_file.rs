//! Reading the tokens file (`tokens_file`, default `<data>/tokens.json`):
//! each token's name, scope and SHA-256, never a secret. `lightstage token
//! add|revoke` writes it; the daemon reads it at start and on SIGHUP.

use std::io;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use lightstage_schemas::{DocumentError, TokensFile, ValidationError};

/// The tokens file's name inside the data directory, where it is looked for
/// unless `tokens_file` names another.
pub const DEFAULT_TOKENS_FILE: &str = "tokens.json";
/// Largest tokens file read: 1024 tokens of about 200 bytes each.
pub const MAX_TOKENS_FILE_BYTES: u64 = 1 << 20;

#[derive(Debug, thiserror::Error)]
pub enum TokensFileError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error(
        "{}: mode {mode:o} lets group or others read it; a tokens file must be mode 600 (chmod 600 {})",
        path.display(),
        path.display()
    )]
    Mode { path: PathBuf, mode: u32 },
    #[error("{}: {bytes} bytes, more than the {MAX_TOKENS_FILE_BYTES} a tokens file may have", path.display())]
    TooLarge { path: PathBuf, bytes: u64 },
    #[error("{0}")]
    Parse(#[from] DocumentError),
    #[error("{}: {error}", path.display())]
    Invalid {
        path: PathBuf,
        error: ValidationError,
    },
}

/// The checked tokens file at `path`, or `None` when there is none.
/// Refused unless its mode gives group and others nothing.
pub fn load(path: &Path) -> Result<Option<TokensFile>, TokensFileError> {
    let io_error = |source| TokensFileError::Io {
        path: path.to_owned(),
        source,
    };
    let meta = match std::fs::metadata(path) {
        Ok(meta) => meta,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_error(e)),
    };
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(TokensFileError::Mode {
            path: path.to_owned(),
            mode,
        });
    }
    if meta.len() > MAX_TOKENS_FILE_BYTES {
        return Err(TokensFileError::TooLarge {
            path: path.to_owned(),
            bytes: meta.len(),
        });
    }
    let text = std::fs::read_to_string(path).map_err(io_error)?;
    let file: TokensFile = lightstage_schemas::from_json_str(&path.display().to_string(), &text)?;
    file.validate().map_err(|error| TokensFileError::Invalid {
        path: path.to_owned(),
        error,
    })?;
    Ok(Some(file))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, text: &str, mode: u32) -> PathBuf {
        let path = dir.join(DEFAULT_TOKENS_FILE);
        std::fs::write(&path, text).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).unwrap();
        path
    }

    #[test]
    fn a_missing_file_is_no_tokens() {
        let dir = tempfile::tempdir().unwrap();
        assert!(load(&dir.path().join("none.json")).unwrap().is_none());
    }

    #[test]
    fn a_file_others_can_read_is_refused_naming_it_and_its_mode() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), r#"{"version": 1, "tokens": []}"#, 0o644);
        let err = load(&path).unwrap_err();
        let text = err.to_string();
        assert!(text.contains(&path.display().to_string()), "{text}");
        assert!(text.contains("mode 644"), "{text}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(load(&path).unwrap().unwrap().tokens.len(), 0);
    }

    #[test]
    fn a_bad_entry_names_its_field() {
        let dir = tempfile::tempdir().unwrap();
        let text = format!(
            r#"{{"version": 1, "tokens": [{{"name": "a b", "scope": "viewer", "sha256": "{}", "created_unix_ns": 0}}]}}"#,
            "0".repeat(64)
        );
        let path = write(dir.path(), &text, 0o600);
        let err = load(&path).unwrap_err().to_string();
        assert!(err.contains("tokens[0].name"), "{err}");
        let path = write(
            dir.path(),
            r#"{"version": 1, "tokens": [{"name": "a"}]}"#,
            0o600,
        );
        let err = load(&path).unwrap_err().to_string();
        assert!(err.contains("tokens[0]"), "{err}");
    }
}
