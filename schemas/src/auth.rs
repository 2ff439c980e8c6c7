//! Who may call the API: scopes, the tokens file, the login answer, and
//! the audit log's records (`docs/security.md`).
//!
//! The tokens file lists each token's name, scope and the SHA-256 of its
//! secret, never the secret. The audit log (`<data>/audit.jsonl`) holds one
//! [`AuditRecord`] a line; neither ever holds a secret.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::ValidationError;

/// Version of the tokens file format written by this build. It is the
/// file's own, independent of [`crate::SCHEMA_VERSION`]: a reader accepts
/// any version up to its own.
pub const TOKENS_FILE_VERSION: u32 = 1;
/// Most tokens a tokens file may list.
pub const MAX_TOKENS: usize = 1024;
/// Longest token name, in bytes.
pub const MAX_TOKEN_NAME_LEN: usize = 64;
/// What a token name may be.
pub const TOKEN_NAME_LIMIT: &str = "1 to 64 characters of [A-Za-z0-9._-], starting alphanumeric";

/// What a token may do. Each scope includes the ones before it: an
/// `operator` may read, an `admin` may operate.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Scope {
    /// Reads: health, takes, events, metrics, the dome, storage, previews.
    Viewer,
    /// Sessions: plan, start, stop, abort, segment marks.
    Operator,
    /// Everything, and the audit log.
    Admin,
}

impl Scope {
    pub const ALL: [Scope; 3] = [Scope::Viewer, Scope::Operator, Scope::Admin];

    /// Whether a token of this scope may call what `needed` guards.
    pub fn allows(self, needed: Scope) -> bool {
        self >= needed
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Viewer => "viewer",
            Self::Operator => "operator",
            Self::Admin => "admin",
        }
    }

    /// `viewer`, `operator` or `admin`.
    pub fn parse(text: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.as_str() == text)
    }
}

impl std::fmt::Display for Scope {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Whether `name` may name a token: a plain name that fits a log line.
pub fn valid_token_name(name: &str) -> bool {
    name.len() <= MAX_TOKEN_NAME_LEN
        && name
            .bytes()
            .next()
            .is_some_and(|b| b.is_ascii_alphanumeric())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// The tokens file (`tokens_file`, default `<data>/tokens.json`), written by
/// `lightstage token add|revoke` with mode 0600.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TokensFile {
    /// [`TOKENS_FILE_VERSION`] of the writer.
    #[schemars(range(min = 1))]
    pub version: u32,
    #[schemars(length(max = 1024))]
    pub tokens: Vec<TokenEntry>,
}

/// One named token.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TokenEntry {
    /// Who or what holds it (`alice`, `prometheus`); the audit log names
    /// each request by it.
    #[schemars(regex(pattern = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"))]
    pub name: String,
    pub scope: Scope,
    /// SHA-256 of the secret, as 64 lower-case hex digits.
    #[schemars(regex(pattern = r"^[0-9a-f]{64}$"))]
    pub sha256: String,
    /// When `token add` made it (Unix ns).
    pub created_unix_ns: u64,
}

impl TokensFile {
    /// An empty file of this build's version.
    pub fn new() -> Self {
        Self {
            version: TOKENS_FILE_VERSION,
            tokens: Vec::new(),
        }
    }

    /// Names valid and unique, hashes well-formed, at most [`MAX_TOKENS`],
    /// a version this build reads.
    pub fn validate(&self) -> Result<(), ValidationError> {
        if !(1..=TOKENS_FILE_VERSION).contains(&self.version) {
            return Err(ValidationError::new(
                "version",
                format!("1 to {TOKENS_FILE_VERSION}"),
                self.version,
            ));
        }
        if self.tokens.len() > MAX_TOKENS {
            return Err(ValidationError::new(
                "tokens",
                format!("at most {MAX_TOKENS} tokens"),
                self.tokens.len(),
            ));
        }
        for (i, entry) in self.tokens.iter().enumerate() {
            if !valid_token_name(&entry.name) {
                return Err(ValidationError::new(
                    format!("tokens[{i}].name"),
                    TOKEN_NAME_LIMIT,
                    format!("{:?}", entry.name),
                ));
            }
            if self.tokens[..i].iter().any(|e| e.name == entry.name) {
                return Err(ValidationError::new(
                    format!("tokens[{i}].name"),
                    "a name no other token has",
                    format!("{:?} again", entry.name),
                ));
            }
            let hex = entry.sha256.len() == 64
                && entry
                    .sha256
                    .bytes()
                    .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
            if !hex {
                return Err(ValidationError::new(
                    format!("tokens[{i}].sha256"),
                    "64 lower-case hex digits (the SHA-256 of the secret)",
                    format!("{} characters", entry.sha256.len()),
                ));
            }
        }
        Ok(())
    }
}

/// `POST /api/v1/auth` answers with this, and sets the session cookie.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AuthSession {
    /// The token's name.
    pub token: String,
    pub scope: Scope,
    /// When the session cookie stops working (Unix ns).
    pub expires_unix_ns: u64,
}

/// `GET /api/v1/live`: whether the daemon runs, and nothing about its
/// devices, takes or subjects.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Liveness {
    pub status: LiveStatus,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LiveStatus {
    /// Idle, and every probed device answered.
    Ok,
    /// Idle, and a probed device did not answer as its calibration says.
    Degraded,
    /// A take is armed or capturing.
    Busy,
}

/// One line of `<data>/audit.jsonl`: a mutating request or a token
/// management action. Readers ignore fields they do not know.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AuditRecord {
    /// When the answer was ready (Unix ns).
    pub ts_unix_ns: u64,
    /// The name of the token the request carried; null when no token was
    /// accepted (a 401) and for a command-line action.
    pub token: Option<String>,
    /// That token's scope.
    pub scope: Option<Scope>,
    /// The HTTP method, or `CLI` for a command-line action.
    pub method: String,
    /// The matched route template (`/api/v1/takes/{take_id}/start`), or
    /// the command (`token add`).
    pub route: String,
    /// The take the request named or created, when there is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub take_id: Option<String>,
    /// The status answered; 200 for a command-line action (only those
    /// that succeeded are recorded).
    pub status: u16,
    /// The client's IP address; none for a command-line action.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peer: Option<String>,
    /// Token management: the token added or revoked, and its scope.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subject: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subject_scope: Option<Scope>,
    /// A command-line action: who ran it (`uid 1000 (alice)`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub user: Option<String>,
}

/// `GET /api/v1/audit`: a page of the audit log, newest first.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AuditPage {
    pub records: Vec<AuditRecord>,
    /// Pass as `cursor` for the page of older records; null at the oldest
    /// record kept.
    pub next_cursor: Option<String>,
    /// Lines read for this page that are not records (a line torn by a
    /// crash mid-write), skipped.
    pub skipped_lines: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(name: &str) -> TokenEntry {
        TokenEntry {
            name: name.into(),
            scope: Scope::Viewer,
            sha256: "0".repeat(64),
            created_unix_ns: 0,
        }
    }

    #[test]
    fn scopes_include_the_ones_below() {
        assert!(Scope::Admin.allows(Scope::Operator));
        assert!(Scope::Operator.allows(Scope::Viewer));
        assert!(!Scope::Viewer.allows(Scope::Operator));
        assert!(!Scope::Operator.allows(Scope::Admin));
        for s in Scope::ALL {
            assert_eq!(Scope::parse(s.as_str()), Some(s));
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
        }
        assert_eq!(Scope::parse("root"), None);
    }

    #[test]
    fn a_tokens_file_names_each_token_once_and_holds_only_hashes() {
        let mut file = TokensFile::new();
        file.tokens = vec![entry("alice"), entry("prometheus-1")];
        file.validate().unwrap();
        for (bad, field) in [
            ("", "tokens[1].name"),
            ("-x", "tokens[1].name"),
            ("a b", "tokens[1].name"),
            ("alice", "tokens[1].name"),
        ] {
            let mut f = file.clone();
            f.tokens[1].name = bad.into();
            assert_eq!(f.validate().unwrap_err().field, field, "{bad:?}");
        }
        let mut f = file.clone();
        f.tokens[0].sha256 = "A".repeat(64);
        assert_eq!(f.validate().unwrap_err().field, "tokens[0].sha256");
        let mut f = file.clone();
        f.version = TOKENS_FILE_VERSION + 1;
        assert_eq!(f.validate().unwrap_err().field, "version");
        let text = r#"{"version": 1, "tokens": [], "secret": "x"}"#;
        assert!(crate::from_json_str::<TokensFile>("t", text).is_err());
    }
}
