//! Who is calling: named, scoped tokens, browser sessions and the
//! failed-login back-off (`docs/security.md`).
//!
//! A presented secret is hashed with SHA-256 and compared, in constant
//! time, with the hash of every token the daemon knows; the secrets
//! themselves are kept only for the single token of `token_file` (which
//! the daemon's capture nodes share). Every table here is bounded.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant, SystemTime};

use lightstage_schemas::{Scope, TokensFile};

use crate::token::{MAX_TOKEN_CHARS, Token};

/// The name the single token of `token_file` / `LIGHTSTAGE_TOKEN` carries
/// in the audit log; `token add` refuses it.
pub const SINGLE_TOKEN_NAME: &str = "default";
/// The browser session's cookie.
pub const SESSION_COOKIE: &str = "lightstage_session";
/// How long a session cookie works after the login that made it.
pub const SESSION_TTL: Duration = Duration::from_secs(12 * 3600);
/// Sessions kept at once; a new one evicts the oldest.
pub const MAX_SESSIONS: usize = 1024;
/// Wrong tokens one address may present in [`FAILURE_WINDOW`] before it is
/// refused for [`BLOCK_FOR`].
pub const DEFAULT_FAILED_LOGINS_PER_MIN: u32 = 20;
pub const FAILURE_WINDOW: Duration = Duration::from_secs(60);
pub const BLOCK_FOR: Duration = Duration::from_secs(60);
/// Addresses the back-off remembers at once.
pub const MAX_BACKOFF_ADDRS: usize = 4096;

/// The SHA-256 of `bytes`.
pub fn sha256(bytes: &[u8]) -> [u8; 32] {
    let digest = aws_lc_rs::digest::digest(&aws_lc_rs::digest::SHA256, bytes);
    let mut out = [0u8; 32];
    out.copy_from_slice(digest.as_ref());
    out
}

/// `bytes` as lower-case hex.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Option<[u8; 32]> {
    let mut out = [0u8; 32];
    if text.len() != 64 {
        return None;
    }
    for (i, byte) in out.iter_mut().enumerate() {
        *byte = u8::from_str_radix(text.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(out)
}

/// Who a request is from, once its token (or session) was accepted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// The token's name.
    pub name: String,
    pub scope: Scope,
    /// The SHA-256 of its secret: a session ends when its token's changes.
    pub sha256: [u8; 32],
}

/// Every token the daemon accepts. Its `Debug` form shows names only.
#[derive(Clone, Default)]
pub struct TokenSet {
    callers: Vec<Caller>,
}

impl std::fmt::Debug for TokenSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list()
            .entries(self.callers.iter().map(|c| (&c.name, c.scope)))
            .finish()
    }
}

impl TokenSet {
    /// The single token, as an `admin` token named [`SINGLE_TOKEN_NAME`].
    pub fn single(token: &Token) -> Self {
        Self {
            callers: vec![Caller {
                name: SINGLE_TOKEN_NAME.into(),
                scope: Scope::Admin,
                sha256: sha256(token.expose().as_bytes()),
            }],
        }
    }

    /// `single` (if any) and every token of a checked tokens file (see
    /// [`crate::tokens_file::load`]). A file entry named like the single
    /// token is left out, so that name always means the single token.
    pub fn new(single: Option<&Token>, file: &TokensFile) -> Self {
        let mut set = single.map(Self::single).unwrap_or_default();
        for entry in &file.tokens {
            let Some(hash) = unhex(&entry.sha256) else {
                continue;
            };
            if entry.name == SINGLE_TOKEN_NAME && single.is_some() {
                continue;
            }
            set.callers.push(Caller {
                name: entry.name.clone(),
                scope: entry.scope,
                sha256: hash,
            });
        }
        set
    }

    /// The caller whose secret is `presented`. Every known hash is compared
    /// in constant time, whether or not an earlier one matched, so the
    /// time taken says nothing about which token or how much of it.
    pub fn find(&self, presented: &[u8]) -> Option<&Caller> {
        if presented.is_empty() || presented.len() > MAX_TOKEN_CHARS {
            return None;
        }
        let digest = sha256(presented);
        let mut found = None;
        for caller in &self.callers {
            let same =
                aws_lc_rs::constant_time::verify_slices_are_equal(&caller.sha256, &digest).is_ok();
            if same && found.is_none() {
                found = Some(caller);
            }
        }
        found
    }

    pub fn len(&self) -> usize {
        self.callers.len()
    }

    pub fn is_empty(&self) -> bool {
        self.callers.is_empty()
    }

    /// How many tokens of each scope, for the daemon's log line.
    pub fn count(&self, scope: Scope) -> usize {
        self.callers.iter().filter(|c| c.scope == scope).count()
    }

    fn still_valid(&self, caller: &Caller) -> bool {
        self.callers.iter().any(|c| c == caller)
    }
}

/// One browser session: the cookie's hash maps to this.
#[derive(Debug, Clone)]
struct Session {
    caller: Caller,
    created: Instant,
    expires: Instant,
}

/// The sessions, at most [`MAX_SESSIONS`]; keyed by the SHA-256 of the
/// cookie, so the table holds no usable secret either.
#[derive(Debug, Default)]
struct Sessions {
    by_hash: HashMap<[u8; 32], Session>,
}

impl Sessions {
    fn insert(&mut self, hash: [u8; 32], session: Session, max: usize, now: Instant) {
        self.by_hash.retain(|_, s| s.expires > now);
        while self.by_hash.len() >= max.max(1) {
            let oldest = self
                .by_hash
                .iter()
                .min_by_key(|(_, s)| s.created)
                .map(|(h, _)| *h);
            match oldest {
                Some(h) => self.by_hash.remove(&h),
                None => break,
            };
        }
        self.by_hash.insert(hash, session);
    }

    fn find(&mut self, hash: &[u8; 32], now: Instant) -> Option<Caller> {
        match self.by_hash.get(hash) {
            Some(s) if s.expires > now => Some(s.caller.clone()),
            Some(_) => {
                self.by_hash.remove(hash);
                None
            }
            None => None,
        }
    }
}

/// The address a failed login counts against: IPv4 as it is, IPv6 by its
/// /64 (one host usually has a whole /64).
fn backoff_key(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
            Some(v4) => IpAddr::V4(v4),
            None => {
                let mut s = v6.segments();
                s[4..].fill(0);
                IpAddr::V6(s.into())
            }
        },
        v4 => v4,
    }
}

#[derive(Debug, Clone, Copy)]
struct Failures {
    window_start: Instant,
    count: u32,
    blocked_until: Option<Instant>,
    last: Instant,
}

/// Wrong tokens per address: at `limit` in [`FAILURE_WINDOW`], the address
/// is refused for [`BLOCK_FOR`] before any token of it is compared.
#[derive(Debug)]
struct Backoff {
    limit: u32,
    max_addrs: usize,
    by_addr: HashMap<IpAddr, Failures>,
}

impl Backoff {
    /// How long `ip` is still refused for, if it is.
    fn blocked(&mut self, ip: IpAddr, now: Instant) -> Option<Duration> {
        let key = backoff_key(ip);
        let entry = self.by_addr.get(&key)?;
        match entry.blocked_until {
            Some(until) if until > now => Some(until - now),
            Some(_) => {
                self.by_addr.remove(&key);
                None
            }
            None => None,
        }
    }

    fn failed(&mut self, ip: IpAddr, now: Instant) {
        let key = backoff_key(ip);
        if !self.by_addr.contains_key(&key) {
            self.make_room(now);
        }
        let entry = self.by_addr.entry(key).or_insert(Failures {
            window_start: now,
            count: 0,
            blocked_until: None,
            last: now,
        });
        if now.saturating_duration_since(entry.window_start) >= FAILURE_WINDOW {
            *entry = Failures {
                window_start: now,
                count: 0,
                blocked_until: None,
                last: now,
            };
        }
        entry.count = entry.count.saturating_add(1);
        entry.last = now;
        if entry.count >= self.limit {
            entry.blocked_until = Some(now + BLOCK_FOR);
        }
    }

    /// Forgets what no longer counts, then, if still full, the address
    /// whose last failure is oldest.
    fn make_room(&mut self, now: Instant) {
        if self.by_addr.len() < self.max_addrs {
            return;
        }
        self.by_addr.retain(|_, f| match f.blocked_until {
            Some(until) => until > now,
            None => now.saturating_duration_since(f.window_start) < FAILURE_WINDOW,
        });
        while self.by_addr.len() >= self.max_addrs.max(1) {
            let oldest = self
                .by_addr
                .iter()
                .min_by_key(|(_, f)| f.last)
                .map(|(k, _)| *k);
            match oldest {
                Some(k) => self.by_addr.remove(&k),
                None => break,
            };
        }
    }
}

/// The bounds of [`Auth`]'s tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AuthLimits {
    pub failed_logins_per_min: u32,
    pub session_ttl: Duration,
    pub max_sessions: usize,
    pub max_backoff_addrs: usize,
}

impl Default for AuthLimits {
    fn default() -> Self {
        Self {
            failed_logins_per_min: DEFAULT_FAILED_LOGINS_PER_MIN,
            session_ttl: SESSION_TTL,
            max_sessions: MAX_SESSIONS,
            max_backoff_addrs: MAX_BACKOFF_ADDRS,
        }
    }
}

/// Why a credential was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// No `Authorization` header (nor, for a read, a session cookie).
    Missing,
    /// A header that is not `Bearer <token>`.
    Malformed,
    /// A bearer token the daemon does not know.
    Unknown,
    /// A session cookie that is unknown, expired or ended.
    NoSession,
    /// The address presented too many wrong tokens; retry after this long.
    Blocked(Duration),
}

/// The tokens, sessions and back-off of one API instance, shared with the
/// daemon's SIGHUP handler, which swaps the tokens.
#[derive(Debug)]
pub struct Auth {
    tokens: RwLock<Arc<TokenSet>>,
    sessions: Mutex<Sessions>,
    backoff: Mutex<Backoff>,
    limits: AuthLimits,
}

/// The answer to a new session: the cookie's value and when it ends.
#[derive(Debug, Clone)]
pub struct NewSession {
    pub cookie: String,
    pub expires_unix_ns: u64,
    pub max_age_s: u64,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Auth {
    pub fn new(tokens: TokenSet, limits: AuthLimits) -> Self {
        Self {
            tokens: RwLock::new(Arc::new(tokens)),
            sessions: Mutex::new(Sessions::default()),
            backoff: Mutex::new(Backoff {
                limit: limits.failed_logins_per_min.max(1),
                max_addrs: limits.max_backoff_addrs,
                by_addr: HashMap::new(),
            }),
            limits,
        }
    }

    pub fn limits(&self) -> AuthLimits {
        self.limits
    }

    pub fn tokens(&self) -> Arc<TokenSet> {
        self.tokens
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Swaps in `tokens` (a reload); sessions of a token that is gone or
    /// changed end. Returns how many ended.
    pub fn replace_tokens(&self, tokens: TokenSet) -> usize {
        let mut sessions = lock(&self.sessions);
        let before = sessions.by_hash.len();
        sessions
            .by_hash
            .retain(|_, s| tokens.still_valid(&s.caller));
        let ended = before - sessions.by_hash.len();
        *self.tokens.write().unwrap_or_else(|p| p.into_inner()) = Arc::new(tokens);
        ended
    }

    /// The caller a bearer token names. A wrong token counts against
    /// `peer`; a blocked `peer` is refused before any comparison.
    pub fn bearer(
        &self,
        presented: &[u8],
        peer: Option<IpAddr>,
        now: Instant,
    ) -> Result<Caller, Refusal> {
        self.check_blocked(peer, now)?;
        let tokens = self.tokens();
        match tokens.find(presented) {
            Some(caller) => Ok(caller.clone()),
            None => {
                if let Some(ip) = peer {
                    lock(&self.backoff).failed(ip, now);
                }
                Err(Refusal::Unknown)
            }
        }
    }

    /// The caller a session cookie names.
    pub fn session(
        &self,
        cookie: &str,
        peer: Option<IpAddr>,
        now: Instant,
    ) -> Result<Caller, Refusal> {
        self.check_blocked(peer, now)?;
        let caller = lock(&self.sessions).find(&sha256(cookie.as_bytes()), now);
        // A session of a token revoked since is ended by the reload; this
        // also covers a reload racing the lookup.
        caller
            .filter(|c| self.tokens().still_valid(c))
            .ok_or(Refusal::NoSession)
    }

    /// `Blocked` when `peer` is refused now.
    pub fn check_blocked(&self, peer: Option<IpAddr>, now: Instant) -> Result<(), Refusal> {
        match peer.and_then(|ip| lock(&self.backoff).blocked(ip, now)) {
            Some(left) => Err(Refusal::Blocked(left)),
            None => Ok(()),
        }
    }

    /// A new session for `caller`; its cookie is 32 random bytes as hex.
    pub fn new_session(&self, caller: &Caller, now: Instant) -> std::io::Result<NewSession> {
        let mut raw = [0u8; 32];
        aws_lc_rs::rand::fill(&mut raw)
            .map_err(|_| std::io::Error::other("the system gave no random bytes"))?;
        let cookie = hex(&raw);
        let ttl = self.limits.session_ttl;
        let session = Session {
            caller: caller.clone(),
            created: now,
            expires: now + ttl,
        };
        lock(&self.sessions).insert(
            sha256(cookie.as_bytes()),
            session,
            self.limits.max_sessions,
            now,
        );
        let expires_unix_ns = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| (d + ttl).as_nanos().min(u128::from(u64::MAX)) as u64);
        Ok(NewSession {
            cookie,
            expires_unix_ns,
            max_age_s: ttl.as_secs(),
        })
    }

    /// Ends the session of `cookie`, if there is one.
    pub fn end_session(&self, cookie: &str) -> bool {
        lock(&self.sessions)
            .by_hash
            .remove(&sha256(cookie.as_bytes()))
            .is_some()
    }

    pub fn session_count(&self) -> usize {
        lock(&self.sessions).by_hash.len()
    }
}

/// The value of cookie `name` in a `Cookie` header.
pub fn cookie<'a>(header: &'a str, name: &str) -> Option<&'a str> {
    header.split(';').find_map(|pair| {
        let (k, v) = pair.trim().split_once('=')?;
        (k == name).then(|| v.trim())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_schemas::TokenEntry;

    fn file(entries: &[(&str, Scope, &str)]) -> TokensFile {
        TokensFile {
            version: 1,
            tokens: entries
                .iter()
                .map(|(name, scope, secret)| TokenEntry {
                    name: (*name).into(),
                    scope: *scope,
                    sha256: hex(&sha256(secret.as_bytes())),
                    created_unix_ns: 0,
                })
                .collect(),
        }
    }

    fn auth(limit: u32) -> Auth {
        let single = Token::new("single-token-0123456789").unwrap();
        let f = file(&[
            ("alice", Scope::Operator, "alice-secret-0123456789"),
            ("watcher", Scope::Viewer, "watcher-secret-0123456789"),
        ]);
        Auth::new(
            TokenSet::new(Some(&single), &f),
            AuthLimits {
                failed_logins_per_min: limit,
                max_sessions: 3,
                max_backoff_addrs: 4,
                ..AuthLimits::default()
            },
        )
    }

    #[test]
    fn each_secret_names_its_token_and_the_single_token_is_admin() {
        let auth = auth(20);
        let now = Instant::now();
        let find = |s: &str| {
            auth.bearer(s.as_bytes(), None, now)
                .map(|c| (c.name, c.scope))
        };
        assert_eq!(
            find("single-token-0123456789"),
            Ok((SINGLE_TOKEN_NAME.into(), Scope::Admin))
        );
        assert_eq!(
            find("alice-secret-0123456789"),
            Ok(("alice".into(), Scope::Operator))
        );
        assert_eq!(
            find("watcher-secret-0123456789"),
            Ok(("watcher".into(), Scope::Viewer))
        );
        for wrong in ["alice-secret-012345678", "", "alice-secret-0123456789x"] {
            assert_eq!(find(wrong), Err(Refusal::Unknown), "{wrong:?}");
        }
        assert!(!format!("{:?}", auth.tokens()).contains("secret"));
    }

    #[test]
    fn a_file_entry_cannot_take_the_single_tokens_name() {
        let single = Token::new("single-token-0123456789").unwrap();
        let f = file(&[(SINGLE_TOKEN_NAME, Scope::Viewer, "other-secret-0123456789")]);
        let set = TokenSet::new(Some(&single), &f);
        assert_eq!(set.len(), 1);
        assert!(set.find(b"other-secret-0123456789").is_none());
        // Without a single token, the name is a file token's like any.
        assert_eq!(TokenSet::new(None, &f).len(), 1);
    }

    #[test]
    fn the_21st_login_of_an_address_is_refused_for_a_minute_and_others_go_on() {
        let auth = auth(20);
        let (a, b): (IpAddr, IpAddr) = ("127.0.0.1".parse().unwrap(), "127.0.0.2".parse().unwrap());
        let t0 = Instant::now();
        for i in 0..20 {
            let r = auth.bearer(b"wrong-secret-0123456789", Some(a), t0);
            assert_eq!(r, Err(Refusal::Unknown), "attempt {}", i + 1);
        }
        // Blocked now, even with the right token: nothing is compared.
        let right = b"alice-secret-0123456789";
        assert_eq!(
            auth.bearer(right, Some(a), t0 + Duration::from_secs(1)),
            Err(Refusal::Blocked(Duration::from_secs(59)))
        );
        assert!(auth.bearer(right, Some(b), t0).is_ok());
        // A minute after the 20th, the address may try again.
        assert!(auth.bearer(right, Some(a), t0 + BLOCK_FOR).is_ok());
    }

    #[test]
    fn failures_spread_over_more_than_a_minute_never_block() {
        let auth = auth(20);
        let a: IpAddr = "10.0.0.1".parse().unwrap();
        let t0 = Instant::now();
        for i in 0..100u64 {
            let t = t0 + Duration::from_secs(4 * i);
            assert_eq!(
                auth.bearer(b"nope-nope-nope-nope", Some(a), t),
                Err(Refusal::Unknown)
            );
        }
    }

    #[test]
    fn the_backoff_table_is_bounded_and_ipv6_counts_by_its_64() {
        let auth = auth(2);
        let t0 = Instant::now();
        for i in 0..50u8 {
            let ip: IpAddr = format!("10.0.0.{i}").parse().unwrap();
            let _ = auth.bearer(b"nope-nope-nope-nope", Some(ip), t0);
        }
        assert!(lock(&auth.backoff).by_addr.len() <= 4);
        let one: IpAddr = "2001:db8::1".parse().unwrap();
        let two: IpAddr = "2001:db8::2:3".parse().unwrap();
        let _ = auth.bearer(b"nope-nope-nope-nope", Some(one), t0);
        let _ = auth.bearer(b"nope-nope-nope-nope", Some(two), t0);
        assert!(matches!(
            auth.check_blocked(Some("2001:db8::ffff".parse().unwrap()), t0),
            Err(Refusal::Blocked(_))
        ));
        assert!(
            auth.check_blocked(Some("2001:db9::1".parse().unwrap()), t0)
                .is_ok()
        );
    }

    #[test]
    fn sessions_expire_are_bounded_and_end_with_their_token() {
        let auth = auth(20);
        let t0 = Instant::now();
        let alice = auth.bearer(b"alice-secret-0123456789", None, t0).unwrap();
        let watcher = auth.bearer(b"watcher-secret-0123456789", None, t0).unwrap();
        let a = auth.new_session(&alice, t0).unwrap();
        assert_eq!(a.cookie.len(), 64);
        assert_eq!(auth.session(&a.cookie, None, t0), Ok(alice.clone()));
        assert_eq!(
            auth.session(&a.cookie, None, t0 + SESSION_TTL),
            Err(Refusal::NoSession)
        );
        // Bounded: the fourth evicts the oldest.
        let sessions: Vec<_> = (0..4)
            .map(|i| {
                auth.new_session(&watcher, t0 + Duration::from_secs(i))
                    .unwrap()
            })
            .collect();
        assert!(auth.session_count() <= 3);
        assert_eq!(
            auth.session(&sessions[0].cookie, None, t0 + Duration::from_secs(5)),
            Err(Refusal::NoSession)
        );
        let t = t0 + Duration::from_secs(5);
        assert!(auth.session(&sessions[3].cookie, None, t).is_ok());
        // Revoking watcher (a reload without it) ends its sessions.
        let single = Token::new("single-token-0123456789").unwrap();
        let ended = auth.replace_tokens(TokenSet::new(
            Some(&single),
            &file(&[("alice", Scope::Operator, "alice-secret-0123456789")]),
        ));
        assert_eq!(ended, 3);
        assert_eq!(
            auth.session(&sessions[3].cookie, None, t),
            Err(Refusal::NoSession)
        );
        assert!(!auth.end_session("not-a-session"));
    }

    #[test]
    fn a_token_given_a_new_secret_ends_its_sessions() {
        let auth = auth(20);
        let t0 = Instant::now();
        let alice = auth.bearer(b"alice-secret-0123456789", None, t0).unwrap();
        let s = auth.new_session(&alice, t0).unwrap();
        auth.replace_tokens(TokenSet::new(
            None,
            &file(&[("alice", Scope::Operator, "alice-rotated-0123456789")]),
        ));
        assert_eq!(auth.session(&s.cookie, None, t0), Err(Refusal::NoSession));
    }

    #[test]
    fn cookies_are_found_by_name() {
        assert_eq!(
            cookie("a=1; lightstage_session=abc", SESSION_COOKIE),
            Some("abc")
        );
        assert_eq!(cookie("lightstage_sessionx=abc", SESSION_COOKIE), None);
        assert_eq!(cookie("", SESSION_COOKIE), None);
    }
}
