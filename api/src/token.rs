//! The bearer token that mutating requests must carry.
//!
//! Precedence: `LIGHTSTAGE_TOKEN` when set, else `<data>/token`, else a new
//! random token written to `<data>/token` with mode 0600 on first start.

use std::fs::{self, OpenOptions};
use std::io::{self, Read, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The token's file name inside the data directory.
pub const TOKEN_FILE: &str = "token";
/// Shortest token accepted from the environment or a file: anything shorter
/// is guessable over a loopback connection.
pub const MIN_TOKEN_CHARS: usize = 16;
pub const MAX_TOKEN_CHARS: usize = 512;
/// Random bytes in a generated token (it is written as hex).
const GENERATED_TOKEN_BYTES: usize = 32;

/// A bearer token. Its `Debug` form never shows the secret.
#[derive(Clone, PartialEq, Eq)]
pub struct Token(String);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Token(<{} chars>)", self.0.len())
    }
}

impl Token {
    /// Checks that `text` is usable as a bearer token: 16 to 512 visible
    /// ASCII characters (what an HTTP header carries without quoting).
    pub fn new(text: impl Into<String>) -> Result<Self, TokenError> {
        let text = text.into();
        let len = text.chars().count();
        if !(MIN_TOKEN_CHARS..=MAX_TOKEN_CHARS).contains(&len) {
            return Err(TokenError::Length { chars: len });
        }
        if let Some(bad) = text.chars().find(|c| !c.is_ascii_graphic()) {
            return Err(TokenError::Character(bad));
        }
        Ok(Self(text))
    }

    /// The secret itself, for clients (tests, the serve command's callers).
    pub fn expose(&self) -> &str {
        &self.0
    }

    /// Compares in time independent of where the first difference is, so a
    /// client cannot learn the token byte by byte from response times. Only
    /// the length (public: generated tokens are always 64 hex digits) shows.
    pub fn matches(&self, presented: &[u8]) -> bool {
        let expected = self.0.as_bytes();
        if expected.len() != presented.len() {
            return false;
        }
        let difference = expected
            .iter()
            .zip(presented)
            .fold(0u8, |acc, (a, b)| acc | (a ^ b));
        // black_box keeps the optimiser from turning the fold into an
        // early-exit comparison.
        std::hint::black_box(difference) == 0
    }
}

/// Where the token came from, for the daemon's start-up log line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TokenSource {
    /// `LIGHTSTAGE_TOKEN`.
    Env,
    /// An existing `<data>/token`. `mode` is its permission bits; anything
    /// readable by group or others deserves a warning.
    File { path: PathBuf, mode: u32 },
    /// Written just now to `path` with mode 0600.
    Generated { path: PathBuf },
}

impl TokenSource {
    /// One line for stderr; never contains the token.
    pub fn describe(&self) -> String {
        match self {
            Self::Env => "API token from LIGHTSTAGE_TOKEN".into(),
            Self::File { path, mode } if mode & 0o077 != 0 => format!(
                "API token in {} (warning: mode {:o} lets other users read it; chmod 600 it)",
                path.display(),
                mode & 0o777
            ),
            Self::File { path, .. } => format!("API token in {}", path.display()),
            Self::Generated { path } => {
                format!("API token generated into {} (mode 600)", path.display())
            }
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    #[error(
        "a token must be {MIN_TOKEN_CHARS} to {MAX_TOKEN_CHARS} characters long, found {chars}"
    )]
    Length { chars: usize },
    #[error("a token must be visible ASCII characters (no spaces), found {0:?}")]
    Character(char),
    #[error("LIGHTSTAGE_TOKEN: {0}")]
    Env(Box<TokenError>),
    #[error("{path}: {error}")]
    File {
        path: PathBuf,
        error: Box<TokenError>,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
}

/// Loads the token (see the module docs for the order). `env` is the value
/// of `LIGHTSTAGE_TOKEN`, passed in so that callers and tests do not have
/// to touch the process environment.
pub fn load_or_create(
    data_dir: &Path,
    env: Option<&str>,
) -> Result<(Token, TokenSource), TokenError> {
    if let Some(text) = env {
        let token = Token::new(text).map_err(|e| TokenError::Env(Box::new(e)))?;
        return Ok((token, TokenSource::Env));
    }
    let path = data_dir.join(TOKEN_FILE);
    let io_error = |source| TokenError::Io {
        path: path.clone(),
        source,
    };
    fs::create_dir_all(data_dir).map_err(|source| TokenError::Io {
        path: data_dir.to_owned(),
        source,
    })?;
    // create_new with the mode, so the file never exists with looser
    // permissions and two daemons starting at once cannot both write it.
    match OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&path)
    {
        Ok(mut file) => {
            let token = Token::new(random_hex(GENERATED_TOKEN_BYTES).map_err(io_error)?)?;
            file.write_all(format!("{}\n", token.expose()).as_bytes())
                .and_then(|()| file.sync_all())
                .map_err(io_error)?;
            Ok((token, TokenSource::Generated { path }))
        }
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
            let mode = fs::metadata(&path).map_err(io_error)?.permissions().mode();
            let text = fs::read_to_string(&path).map_err(io_error)?;
            let token = Token::new(text.trim_end()).map_err(|e| TokenError::File {
                path: path.clone(),
                error: Box::new(e),
            })?;
            Ok((token, TokenSource::File { path, mode }))
        }
        Err(e) => Err(io_error(e)),
    }
}

/// The token in an existing file `path` (a configured `token_file`); it
/// is never created here: a missing file is an error naming it.
pub fn load_file(path: &Path) -> Result<(Token, TokenSource), TokenError> {
    let io_error = |source| TokenError::Io {
        path: path.to_owned(),
        source,
    };
    let mode = fs::metadata(path).map_err(io_error)?.permissions().mode();
    let text = fs::read_to_string(path).map_err(io_error)?;
    let token = Token::new(text.trim_end()).map_err(|e| TokenError::File {
        path: path.to_owned(),
        error: Box::new(e),
    })?;
    Ok((
        token,
        TokenSource::File {
            path: path.to_owned(),
            mode,
        },
    ))
}

/// A fresh token, as `load_or_create` makes one (for processes a command
/// starts itself, such as the simulated capture nodes).
pub fn generate() -> io::Result<Token> {
    Token::new(random_hex(32)?).map_err(|e| io::Error::other(e.to_string()))
}

fn random_hex(bytes: usize) -> io::Result<String> {
    let mut raw = vec![0u8; bytes];
    fs::File::open("/dev/urandom")?.read_exact(&mut raw)?;
    Ok(raw.iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_wins_over_the_file() {
        let dir = tempfile::tempdir().unwrap();
        fs::write(dir.path().join(TOKEN_FILE), "file-token-0123456789\n").unwrap();
        let (token, source) = load_or_create(dir.path(), Some("env-token-0123456789")).unwrap();
        assert_eq!(token.expose(), "env-token-0123456789");
        assert_eq!(source, TokenSource::Env);
    }

    #[test]
    fn generated_on_first_start_with_mode_600_then_reused() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        let (first, source) = load_or_create(&data, None).unwrap();
        let path = data.join(TOKEN_FILE);
        assert_eq!(source, TokenSource::Generated { path: path.clone() });
        assert_eq!(first.expose().len(), 2 * GENERATED_TOKEN_BYTES);
        assert!(first.expose().chars().all(|c| c.is_ascii_hexdigit()));
        let mode = fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);

        let (second, source) = load_or_create(&data, None).unwrap();
        assert_eq!(second, first);
        assert_eq!(
            source,
            TokenSource::File {
                path,
                mode: 0o100600
            }
        );
        assert!(!source.describe().contains(first.expose()));
    }

    #[test]
    fn two_generated_tokens_differ() {
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let (ta, _) = load_or_create(a.path(), None).unwrap();
        let (tb, _) = load_or_create(b.path(), None).unwrap();
        assert_ne!(ta, tb);
    }

    #[test]
    fn short_or_spaced_tokens_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let err = load_or_create(dir.path(), Some("short")).unwrap_err();
        assert!(
            matches!(&err, TokenError::Env(e) if matches!(**e, TokenError::Length { chars: 5 }))
        );
        assert!(err.to_string().contains("16 to 512"), "{err}");
        assert!(matches!(
            Token::new("has a space in the middle"),
            Err(TokenError::Character(' '))
        ));
        fs::write(dir.path().join(TOKEN_FILE), "\n").unwrap();
        assert!(matches!(
            load_or_create(dir.path(), None),
            Err(TokenError::File { .. })
        ));
    }

    #[test]
    fn loose_file_mode_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(TOKEN_FILE);
        fs::write(&path, "file-token-0123456789\n").unwrap();
        fs::set_permissions(&path, fs::Permissions::from_mode(0o644)).unwrap();
        let (_, source) = load_or_create(dir.path(), None).unwrap();
        assert!(
            source.describe().contains("warning"),
            "{}",
            source.describe()
        );
    }

    #[test]
    fn matches_only_the_exact_token() {
        let token = Token::new("0123456789abcdef").unwrap();
        assert!(token.matches(b"0123456789abcdef"));
        assert!(!token.matches(b"0123456789abcdeF"));
        assert!(!token.matches(b"0123456789abcde"));
        assert!(!token.matches(b"0123456789abcdef0"));
        assert!(!token.matches(b""));
        assert!(!format!("{token:?}").contains("0123"));
    }
}
