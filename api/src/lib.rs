//! The HTTP API under `/api/v1` (see `docs/api.md`).
//!
//! It speaks HTTP and knows nothing of devices: every call goes to a
//! [`CaptureService`] on a blocking thread (arming can take a while), and
//! every failure answers with an [`ApiError`](lightstage_schemas::ApiError)
//! body. Every route but `/api/v1/live`, the OpenAPI document and the
//! console's files needs a token of the scope [`openapi::ROUTES`] names
//! (see [`auth`]); every mutating request is recorded in the [`audit`] log.

pub mod audit;
pub mod auth;
pub mod console;
pub mod error;
pub mod metrics;
pub mod node_files;
pub mod openapi;
pub mod preview;
pub mod rate;
pub mod service;
pub mod tls;
pub mod token;
pub mod tokens_file;

use std::convert::Infallible;
use std::future::Future;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::body::Bytes;
use axum::extract::connect_info::{ConnectInfo, Connected};
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Extension, MatchedPath, Path, RawQuery, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use futures_util::{Stream, StreamExt};
use lightstage_schemas::{
    AuditPage, AuditRecord, AuthSession, DomeHealth, DomeLayout, DomeStep, HealthCheck, LiveStatus,
    Liveness, SegmentMark, SessionConfig, SessionCreated, StorageStatus, TakeCameras, TakeStatus,
};
use tokio::sync::broadcast::error::RecvError;

use crate::auth::{Auth, AuthLimits, Caller, Refusal, TokenSet};
use crate::openapi::Access;
use crate::service::{CaptureService, ServiceError};
pub use error::Failure;
pub use token::{Token, TokenSource};

/// Where `lightstage serve` listens unless told otherwise: loopback only.
pub const DEFAULT_BIND: SocketAddr = SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::LOCALHOST, 8460));
/// Largest request body: a session config is a few hundred bytes; 64 KiB
/// leaves room for long camera and light lists.
pub const DEFAULT_BODY_LIMIT_BYTES: usize = 64 * 1024;
pub const DEFAULT_SSE_KEEP_ALIVE_MS: u64 = 15_000;
pub const DEFAULT_PREVIEW_WIDTH: u32 = 256;
pub const PREVIEW_MAX_WIDTH_LIMIT: u32 = 1024;
/// Previews answered a second, over all clients; more are 429.
pub const DEFAULT_PREVIEWS_PER_S: u32 = 20;
/// How long in-flight requests get to finish after the shutdown signal
/// before the server stops waiting. SSE streams never finish on their own.
pub const SHUTDOWN_GRACE_MS: u64 = 2_000;
pub const SEGMENT_NAME_LIMIT: &str = "1 to 64 characters of [A-Za-z0-9._-]";
pub const TAKE_ID_LIMIT: &str = "1 to 128 characters of [A-Za-z0-9._-], not starting with a dot";

/// The tokens, limits and audit log of one API instance.
#[derive(Debug, Clone)]
pub struct ApiConfig {
    /// Tokens, sessions and the failed-login back-off; the daemon keeps a
    /// clone to swap the tokens on SIGHUP.
    pub auth: Arc<Auth>,
    pub body_limit_bytes: usize,
    pub sse_keep_alive_ms: u64,
    pub default_preview_width: u32,
    pub previews_per_s: u32,
    /// The session cookie is `Secure`: set when the listener speaks TLS.
    pub secure_cookies: bool,
    /// Where mutating requests are recorded; none records nothing.
    pub audit: Option<Arc<audit::AuditLog>>,
}

impl ApiConfig {
    /// The defaults above, with `token` as the only (admin) token.
    pub fn new(token: Token) -> Self {
        Self::with_auth(Arc::new(Auth::new(
            TokenSet::single(&token),
            AuthLimits::default(),
        )))
    }

    /// The defaults above, with `auth`'s tokens.
    pub fn with_auth(auth: Arc<Auth>) -> Self {
        Self {
            auth,
            body_limit_bytes: DEFAULT_BODY_LIMIT_BYTES,
            sse_keep_alive_ms: DEFAULT_SSE_KEEP_ALIVE_MS,
            default_preview_width: DEFAULT_PREVIEW_WIDTH,
            previews_per_s: DEFAULT_PREVIEWS_PER_S,
            secure_cookies: false,
            audit: None,
        }
    }
}

/// The client's address, as the authorization layer reads it (the
/// failed-login back-off counts per address). [`serve`] provides it for
/// any listener whose `Addr` is a `SocketAddr` (plain TCP or TLS); a server
/// of its own must insert `ConnectInfo<PeerAddr>` into each request's
/// extensions. Without it, wrong tokens are not counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeerAddr(pub SocketAddr);

/// A listener, so that `PeerAddr` can take its connections' addresses
/// (axum's own impls cover only `TcpListener` and `tap_io`).
#[derive(Debug)]
pub struct PeerListener<L>(pub L);

impl<L: axum::serve::Listener<Addr = SocketAddr>> axum::serve::Listener for PeerListener<L> {
    type Io = L::Io;
    type Addr = SocketAddr;

    fn accept(&mut self) -> impl Future<Output = (Self::Io, Self::Addr)> + Send {
        self.0.accept()
    }

    fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.0.local_addr()
    }
}

impl<L> Connected<axum::serve::IncomingStream<'_, PeerListener<L>>> for PeerAddr
where
    L: axum::serve::Listener<Addr = SocketAddr>,
{
    fn connect_info(stream: axum::serve::IncomingStream<'_, PeerListener<L>>) -> Self {
        Self(*stream.remote_addr())
    }
}

#[derive(Clone)]
struct AppState {
    service: Arc<dyn CaptureService>,
    config: Arc<ApiConfig>,
    /// Rendered once: the document depends on nothing at run time.
    openapi: Bytes,
    /// Thumbnails are made one at a time, so that clients polling previews
    /// cannot take more than one core from ingest.
    preview_slot: Arc<tokio::sync::Semaphore>,
    preview_rate: Arc<rate::RateLimit>,
}

/// The API's routes over `service`.
pub fn router(service: Arc<dyn CaptureService>, config: ApiConfig) -> Router {
    let openapi = Bytes::from(openapi::document().to_string());
    let body_limit = config.body_limit_bytes;
    let preview_rate = Arc::new(rate::RateLimit::new(config.previews_per_s));
    let state = AppState {
        preview_rate,
        service,
        config: Arc::new(config),
        openapi,
        preview_slot: Arc::new(tokio::sync::Semaphore::new(1)),
    };
    Router::new()
        .route("/api/v1/live", get(live))
        .route("/api/v1/health", get(health))
        .route("/api/v1/devices", get(devices))
        .route("/api/v1/takes", get(list_takes))
        .route("/api/v1/takes/{take_id}", get(take_status))
        .route("/api/v1/takes/{take_id}/cameras", get(take_cameras))
        .route("/api/v1/dome", get(dome_layout))
        .route("/api/v1/dome/step", get(dome_step))
        .route("/api/v1/storage", get(storage))
        .route("/api/v1/events", get(events))
        .route(
            "/api/v1/cameras/{camera_id}/preview.png",
            get(camera_preview),
        )
        .route("/api/v1/metrics", get(metrics_text))
        .route("/metrics", get(metrics_text))
        .route("/api/v1/openapi.json", get(openapi_json))
        .route("/api/v1/audit", get(audit_page))
        .route("/api/v1/auth", post(login))
        .route("/api/v1/logout", post(logout))
        .route("/api/v1/sessions", post(create_session))
        .route("/api/v1/takes/{take_id}/start", post(start_take))
        .route("/api/v1/takes/{take_id}/stop", post(stop_take))
        .route("/api/v1/takes/{take_id}/abort", post(abort_take))
        .route("/api/v1/takes/{take_id}/segments", post(mark_segment))
        .merge(console::routes())
        // Over every route above, so none can skip it: it looks the route
        // up in openapi::ROUTES (a route missing there is refused) and
        // runs before any body is read.
        .route_layer(middleware::from_fn_with_state(state.clone(), authorize))
        .fallback(no_route)
        .method_not_allowed_fallback(wrong_method)
        .layer(DefaultBodyLimit::max(body_limit))
        .with_state(state)
}

/// Serves `router` on `listener` until `shutdown` completes, then gives
/// in-flight requests [`SHUTDOWN_GRACE_MS`] to finish.
pub async fn serve<L>(
    listener: L,
    router: Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()>
where
    L: axum::serve::Listener<Addr = SocketAddr>,
{
    let (fired_tx, mut fired_rx) = tokio::sync::watch::channel(false);
    let signal = async move {
        shutdown.await;
        let _ = fired_tx.send(true);
    };
    let server = axum::serve(
        PeerListener(listener),
        router.into_make_service_with_connect_info::<PeerAddr>(),
    )
    .with_graceful_shutdown(signal);
    let grace = async move {
        // An error means the sender is gone, i.e. the server finished.
        if fired_rx.wait_for(|fired| *fired).await.is_ok() {
            tokio::time::sleep(Duration::from_millis(SHUTDOWN_GRACE_MS)).await;
        } else {
            std::future::pending::<()>().await;
        }
    };
    tokio::select! {
        result = server => result,
        () = grace => Ok(()),
    }
}

/// The authorization layer (module docs): the route's access from
/// [`openapi::ROUTES`], the caller from the bearer header (or, for a read,
/// the session cookie), 401 / 403 / 429 before the handler, and the audit
/// record of every mutating request once it has been answered.
async fn authorize(State(state): State<AppState>, mut request: Request, next: Next) -> Response {
    let template = request
        .extensions()
        .get::<MatchedPath>()
        .map(|m| m.as_str().to_owned())
        .unwrap_or_default();
    let method = request.method().clone();
    let needed = match openapi::access_of(method.as_str(), &template) {
        Some(Access::Open) => return next.run(request).await,
        Some(Access::Needs(scope)) => scope,
        None => {
            return Failure::internal(format!(
                "{method} {template} is served but declares no access in openapi::ROUTES; refused"
            ))
            .into_response();
        }
    };
    let peer = request
        .extensions()
        .get::<ConnectInfo<PeerAddr>>()
        .map(|c| c.0.0);
    let read = method == axum::http::Method::GET || method == axum::http::Method::HEAD;
    let identified = identify(&state, request.headers(), read, peer);
    let (response, caller) = match identified {
        Err(failure) => (failure.into_response(), None),
        Ok(caller) if !caller.scope.allows(needed) => {
            let failure = Failure::forbidden(
                needed.as_str(),
                format!(
                    "{method} {template} needs a token of scope {needed}; token {} has scope {}",
                    caller.name, caller.scope
                ),
            );
            (failure.into_response(), Some(caller))
        }
        Ok(caller) => {
            request.extensions_mut().insert(caller.clone());
            let path = request.uri().path().to_owned();
            let response = next.run(request).await;
            if !read {
                let answered = Answered::of(&template, &path, &response);
                record(&state, Some(&caller), &method, &template, peer, answered).await;
            }
            return response;
        }
    };
    if !read {
        let answered = Answered::of(&template, request.uri().path(), &response);
        record(&state, caller.as_ref(), &method, &template, peer, answered).await;
    }
    response
}

/// The caller of a request, or why there is none.
fn identify(
    state: &AppState,
    headers: &axum::http::HeaderMap,
    read: bool,
    peer: Option<SocketAddr>,
) -> Result<Caller, Failure> {
    let auth = &state.config.auth;
    let now = std::time::Instant::now();
    let ip = peer.map(|p| p.ip());
    let refused = |r: Refusal| refusal(r, state);
    auth.check_blocked(ip, now).map_err(refused)?;
    let session = headers
        .get(header::COOKIE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| auth::cookie(v, auth::SESSION_COOKIE));
    match headers.get(header::AUTHORIZATION) {
        Some(value) => match bearer(value.as_bytes()) {
            Some(presented) => auth.bearer(presented, ip, now).map_err(refused),
            None => Err(refusal(Refusal::Malformed, state)),
        },
        None if read => match session {
            Some(cookie) => auth.session(cookie, ip, now).map_err(refused),
            None => Err(refusal(Refusal::Missing, state)),
        },
        None if session.is_some() => Err(Failure::unauthorized(
            "a session cookie authorizes only reads (GET) and the event stream; this call \
             needs `Authorization: Bearer <token>`",
        )),
        None => Err(refusal(Refusal::Missing, state)),
    }
}

fn refusal(refusal: Refusal, state: &AppState) -> Failure {
    match refusal {
        Refusal::Missing => Failure::unauthorized(
            "this call needs `Authorization: Bearer <token>` (a GET may use the console's \
             session cookie instead); tokens are made by `lightstage token add`, and the \
             single token is LIGHTSTAGE_TOKEN or the contents of <data>/token",
        ),
        Refusal::Malformed => {
            Failure::unauthorized("the Authorization header must be `Bearer <token>`")
        }
        Refusal::Unknown => Failure::unauthorized("the bearer token is wrong"),
        Refusal::NoSession => Failure::unauthorized(
            "the session cookie is unknown, expired or ended; log in again (POST /api/v1/auth)",
        ),
        Refusal::Blocked(left) => Failure::locked_out(
            state.config.auth.limits().failed_logins_per_min,
            left.as_secs() + u64::from(left.subsec_nanos() > 0),
        ),
    }
}

/// What the audit record takes from an answer (a `Response` is not `Sync`,
/// so it is not held across the append).
struct Answered {
    status: u16,
    take_id: Option<String>,
}

impl Answered {
    fn of(template: &str, path: &str, response: &Response) -> Self {
        Self {
            status: response.status().as_u16(),
            take_id: take_of(template, path, response),
        }
    }
}

/// The take a request names in its path, or a 201 names in `Location`.
fn take_of(template: &str, path: &str, response: &Response) -> Option<String> {
    let from_path = template
        .split('/')
        .zip(path.split('/'))
        .find(|(t, _)| *t == "{take_id}")
        .map(|(_, p)| p.to_owned());
    let from_location = || {
        let location = response.headers().get(header::LOCATION)?.to_str().ok()?;
        Some(location.strip_prefix("/api/v1/takes/")?.to_owned())
    };
    from_path
        .or_else(from_location)
        .filter(|id| check_take_id(id).is_ok())
}

/// Appends the audit record of an answered mutating request. A record the
/// log cannot take goes to the daemon's log (the writer reports it).
async fn record(
    state: &AppState,
    caller: Option<&Caller>,
    method: &axum::http::Method,
    template: &str,
    peer: Option<SocketAddr>,
    answered: Answered,
) {
    let Some(log) = &state.config.audit else {
        return;
    };
    let entry = AuditRecord {
        ts_unix_ns: audit::timestamp_ns(),
        token: caller.map(|c| c.name.clone()),
        scope: caller.map(|c| c.scope),
        method: method.as_str().to_owned(),
        route: template.to_owned(),
        take_id: answered.take_id,
        status: answered.status,
        peer: peer.map(|p| p.ip().to_string()),
        subject: None,
        subject_scope: None,
        user: None,
    };
    let _ = log.append(&entry).await;
}

/// The token layer for a router whose state is the token alone (the
/// node's routes, which all need it):
/// `router.layer(middleware::from_fn_with_state(token, require_bearer))`.
pub async fn require_bearer(State(token): State<Token>, request: Request, next: Next) -> Response {
    match check_bearer(&token, request.headers()) {
        Err(failure) => failure.into_response(),
        Ok(()) => next.run(request).await,
    }
}

/// 401 unless `headers` carry `Authorization: Bearer <token>`.
pub fn check_bearer(token: &Token, headers: &axum::http::HeaderMap) -> Result<(), Failure> {
    let presented = headers
        .get(header::AUTHORIZATION)
        .map(|value| value.as_bytes());
    match presented {
        None => Err(Failure::unauthorized(
            "this call needs `Authorization: Bearer <token>`; the token is LIGHTSTAGE_TOKEN \
             or the contents of <data>/token",
        )),
        Some(value) => match bearer(value) {
            Some(presented) if token.matches(presented) => Ok(()),
            Some(_) => Err(Failure::unauthorized("the bearer token is wrong")),
            None => Err(Failure::unauthorized(
                "the Authorization header must be `Bearer <token>`",
            )),
        },
    }
}

/// The token of `Bearer <token>` (the scheme is case-insensitive).
fn bearer(value: &[u8]) -> Option<&[u8]> {
    let (scheme, rest) = value.split_at_checked(7)?;
    scheme
        .eq_ignore_ascii_case(b"bearer ")
        .then(|| rest.trim_ascii())
}

/// Runs a service call on a blocking thread.
async fn call<T: Send + 'static>(
    state: &AppState,
    f: impl FnOnce(&dyn CaptureService) -> Result<T, ServiceError> + Send + 'static,
) -> Result<T, Failure> {
    let service = state.service.clone();
    tokio::task::spawn_blocking(move || f(service.as_ref()))
        .await
        .map_err(|e| Failure::internal(format!("the capture service call failed: {e}")))?
        .map_err(Failure::from)
}

fn json<T: serde::Serialize>(status: StatusCode, value: &T) -> Response {
    (status, axum::Json(value)).into_response()
}

fn body_bytes(body: Result<Bytes, BytesRejection>, state: &AppState) -> Result<Bytes, Failure> {
    body.map_err(|rejection| {
        if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
            Failure::too_large(state.config.body_limit_bytes)
        } else {
            Failure::bad_request("(body)", "a readable request body", rejection.body_text())
        }
    })
}

pub fn check_take_id(id: &str) -> Result<(), Failure> {
    let ok = (1..=128).contains(&id.len())
        && !id.starts_with('.')
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'));
    if ok {
        Ok(())
    } else {
        Err(Failure::bad_request(
            "take_id",
            TAKE_ID_LIMIT,
            format!("{id:?} is not a take id"),
        ))
    }
}

/// Checks a segment mark's name: what a session script sends becomes part
/// of the take's journal, so it is kept to a plain token.
pub fn check_segment_name(name: &str) -> Result<(), Failure> {
    let ok = (1..=64).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'));
    if ok {
        Ok(())
    } else {
        Err(Failure::unprocessable(
            "name",
            Some(SEGMENT_NAME_LIMIT.into()),
            format!("`name`: {name:?} is not {SEGMENT_NAME_LIMIT}"),
        ))
    }
}

async fn health(State(state): State<AppState>) -> Result<axum::Json<DomeHealth>, Failure> {
    call(&state, |s| Ok(s.health())).await.map(axum::Json)
}

async fn devices(
    State(state): State<AppState>,
) -> Result<axum::Json<lightstage_schemas::DeviceList>, Failure> {
    call(&state, |s| Ok(s.devices())).await.map(axum::Json)
}

async fn list_takes(State(state): State<AppState>) -> Result<axum::Json<Vec<TakeStatus>>, Failure> {
    call(&state, |s| Ok(s.takes())).await.map(axum::Json)
}

async fn take_status(
    State(state): State<AppState>,
    Path(take_id): Path<String>,
) -> Result<axum::Json<TakeStatus>, Failure> {
    check_take_id(&take_id)?;
    call(&state, move |s| s.status(&take_id))
        .await
        .map(axum::Json)
}

async fn take_cameras(
    State(state): State<AppState>,
    Path(take_id): Path<String>,
) -> Result<axum::Json<TakeCameras>, Failure> {
    check_take_id(&take_id)?;
    call(&state, move |s| s.take_cameras(&take_id))
        .await
        .map(axum::Json)
}

async fn dome_layout(State(state): State<AppState>) -> Result<axum::Json<DomeLayout>, Failure> {
    call(&state, |s| Ok(s.layout())).await.map(axum::Json)
}

async fn dome_step(State(state): State<AppState>) -> Result<axum::Json<DomeStep>, Failure> {
    call(&state, |s| Ok(s.dome_step())).await.map(axum::Json)
}

async fn storage(State(state): State<AppState>) -> Result<axum::Json<StorageStatus>, Failure> {
    call(&state, |s| s.storage()).await.map(axum::Json)
}

async fn create_session(
    State(state): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, Failure> {
    let body = body_bytes(body, &state)?;
    let config: SessionConfig = error::parse_json(&body, "session")?;
    config.validate()?;
    let created: SessionCreated = call(&state, move |s| s.create_session(config)).await?;
    let mut response = json(StatusCode::CREATED, &created);
    if let Ok(location) = HeaderValue::from_str(&format!("/api/v1/takes/{}", created.take_id)) {
        response.headers_mut().insert(header::LOCATION, location);
    }
    Ok(response)
}

async fn start_take(
    State(state): State<AppState>,
    Path(take_id): Path<String>,
) -> Result<axum::Json<TakeStatus>, Failure> {
    check_take_id(&take_id)?;
    call(&state, move |s| s.start(&take_id))
        .await
        .map(axum::Json)
}

async fn stop_take(
    State(state): State<AppState>,
    Path(take_id): Path<String>,
) -> Result<axum::Json<TakeStatus>, Failure> {
    check_take_id(&take_id)?;
    call(&state, move |s| s.stop(&take_id))
        .await
        .map(axum::Json)
}

async fn abort_take(
    State(state): State<AppState>,
    Path(take_id): Path<String>,
) -> Result<axum::Json<TakeStatus>, Failure> {
    check_take_id(&take_id)?;
    call(&state, move |s| s.abort(&take_id))
        .await
        .map(axum::Json)
}

async fn mark_segment(
    State(state): State<AppState>,
    Path(take_id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<StatusCode, Failure> {
    check_take_id(&take_id)?;
    let body = body_bytes(body, &state)?;
    let mark: SegmentMark = error::parse_json(&body, "segment mark")?;
    check_segment_name(&mark.name)?;
    call(&state, move |s| s.mark_segment(&take_id, mark)).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// One SSE message before framing: `event: <event>` and `data: <data>`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SseMessage {
    pub event: String,
    pub data: String,
}

impl SseMessage {
    /// A pipeline message: its serde tag is the SSE `event:` name, and the
    /// whole message (tag included) the `data:`, so a client that reads
    /// only `data:` lines still knows the kind.
    pub fn progress(event: &lightstage_schemas::ProgressEvent) -> Self {
        let data = serde_json::to_value(event).unwrap_or_default();
        let name = data
            .get("event")
            .and_then(|v| v.as_str())
            .unwrap_or("message")
            .to_owned();
        Self {
            event: name,
            data: data.to_string(),
        }
    }

    /// What a subscriber that fell behind the broadcast buffer gets
    /// instead of the `missed` messages it lost; its stream goes on.
    pub fn lagged(missed: u64) -> Self {
        Self {
            event: "lagged".into(),
            data: serde_json::json!({ "event": "lagged", "missed": missed }).to_string(),
        }
    }
}

/// The messages of one `/events` subscriber, until the pipeline's sender
/// is dropped.
pub fn sse_messages(
    receiver: tokio::sync::broadcast::Receiver<lightstage_schemas::ProgressEvent>,
) -> impl Stream<Item = SseMessage> {
    futures_util::stream::unfold(receiver, |mut receiver| async move {
        let message = match receiver.recv().await {
            Ok(event) => SseMessage::progress(&event),
            Err(RecvError::Lagged(missed)) => SseMessage::lagged(missed),
            Err(RecvError::Closed) => return None,
        };
        Some((message, receiver))
    })
}

async fn events(
    State(state): State<AppState>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let stream = sse_messages(state.service.subscribe())
        .map(|m| Ok(Event::default().event(m.event).data(m.data)));
    Sse::new(stream).keep_alive(
        KeepAlive::new().interval(Duration::from_millis(state.config.sse_keep_alive_ms)),
    )
}

/// `max_width` from the query string; nothing else is accepted there.
fn preview_width(query: Option<&str>, default: u32) -> Result<u32, Failure> {
    let limit = format!("an integer in [1, {PREVIEW_MAX_WIDTH_LIMIT}]");
    let mut width = default;
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (key, value) = pair.split_once('=').unwrap_or((pair, ""));
        if key != "max_width" {
            return Err(Failure::bad_request(
                key,
                "only max_width",
                format!("unknown query parameter {key:?}"),
            ));
        }
        width = value
            .parse::<u32>()
            .ok()
            .filter(|w| (1..=PREVIEW_MAX_WIDTH_LIMIT).contains(w))
            .ok_or_else(|| {
                Failure::bad_request(
                    "max_width",
                    &limit,
                    format!("max_width {value:?} is not {limit}"),
                )
            })?;
    }
    Ok(width)
}

async fn camera_preview(
    State(state): State<AppState>,
    Path(camera_id): Path<String>,
    RawQuery(query): RawQuery,
) -> Result<Response, Failure> {
    let camera: u32 = camera_id.parse().map_err(|_| {
        Failure::bad_request(
            "camera_id",
            "a camera id (an integer)",
            format!("{camera_id:?} is not a camera id"),
        )
    })?;
    let width = preview_width(query.as_deref(), state.config.default_preview_width)?;
    if !state.preview_rate.try_take(std::time::Instant::now()) {
        return Err(Failure::too_many_requests(
            "previews",
            state.config.previews_per_s,
        ));
    }
    let _slot = state
        .preview_slot
        .acquire()
        .await
        .map_err(|_| Failure::internal("the preview semaphore is closed"))?;
    let thumbnail = call(&state, move |s| {
        let frame = s.preview(camera)?;
        preview::thumbnail(&frame, width).map_err(|e| ServiceError::Internal(e.to_string()))
    })
    .await?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        thumbnail.png,
    )
        .into_response())
}

async fn metrics_text(State(state): State<AppState>) -> Result<Response, Failure> {
    let snapshot = call(&state, |s| Ok(s.metrics())).await?;
    Ok((
        [(header::CONTENT_TYPE, metrics::CONTENT_TYPE)],
        metrics::render(&snapshot),
    )
        .into_response())
}

async fn openapi_json(State(state): State<AppState>) -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        state.openapi.clone(),
    )
        .into_response()
}

/// `POST /api/v1/auth`: reached only past the authorization layer with a
/// bearer token (a cookie never authorizes a POST), so the token is right;
/// answers with its name and scope and sets the session cookie.
async fn login(
    State(state): State<AppState>,
    Extension(caller): Extension<Caller>,
) -> Result<Response, Failure> {
    let session = state
        .config
        .auth
        .new_session(&caller, std::time::Instant::now())
        .map_err(|e| Failure::internal(format!("a session cookie: {e}")))?;
    let cookie = session_cookie(
        &session.cookie,
        session.max_age_s,
        state.config.secure_cookies,
    );
    let body = AuthSession {
        token: caller.name,
        scope: caller.scope,
        expires_unix_ns: session.expires_unix_ns,
    };
    let mut response = json(StatusCode::OK, &body);
    let headers = response.headers_mut();
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    if let Ok(value) = HeaderValue::from_str(&cookie) {
        headers.insert(header::SET_COOKIE, value);
    }
    Ok(response)
}

/// The `Set-Cookie` value of session `value` (empty and `max_age_s` 0 to
/// clear it). `SameSite=Strict` keeps other sites' pages from sending it.
pub fn session_cookie(value: &str, max_age_s: u64, secure: bool) -> String {
    format!(
        "{}={value}; Max-Age={max_age_s}; Path=/; HttpOnly; SameSite=Strict{}",
        auth::SESSION_COOKIE,
        if secure { "; Secure" } else { "" }
    )
}

/// `POST /api/v1/logout`: ends the cookie's session, clears the cookie.
async fn logout(State(state): State<AppState>, headers: axum::http::HeaderMap) -> Response {
    if let Some(cookie) = headers
        .get(header::COOKIE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| auth::cookie(v, auth::SESSION_COOKIE))
    {
        state.config.auth.end_session(cookie);
    }
    let clear = session_cookie("", 0, state.config.secure_cookies);
    let mut response = StatusCode::NO_CONTENT.into_response();
    if let Ok(value) = HeaderValue::from_str(&clear) {
        response.headers_mut().insert(header::SET_COOKIE, value);
    }
    response
}

/// What `/api/v1/live` says of `health`: busy while a take runs, degraded
/// when a device probed since failed, else ok.
pub fn liveness(health: &DomeHealth) -> Liveness {
    let status = if health.active_take.is_some() {
        LiveStatus::Busy
    } else if health
        .devices
        .iter()
        .any(|d| d.check == HealthCheck::Probed && !d.ok)
    {
        LiveStatus::Degraded
    } else {
        LiveStatus::Ok
    };
    Liveness { status }
}

async fn live(State(state): State<AppState>) -> Result<axum::Json<Liveness>, Failure> {
    let health = call(&state, |s| Ok(s.health())).await?;
    Ok(axum::Json(liveness(&health)))
}

/// `limit` and `cursor` of `GET /api/v1/audit`.
fn audit_query(query: Option<&str>) -> Result<(usize, Option<String>), Failure> {
    let limit_text = format!("an integer in [1, {}]", audit::MAX_PAGE);
    let (mut limit, mut cursor) = (audit::DEFAULT_PAGE, None);
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (key, value) = pair.split_once('=').unwrap_or((pair, ""));
        match key {
            "limit" => {
                limit = value
                    .parse::<usize>()
                    .ok()
                    .filter(|n| (1..=audit::MAX_PAGE).contains(n))
                    .ok_or_else(|| {
                        Failure::bad_request(
                            "limit",
                            &limit_text,
                            format!("limit {value:?} is not {limit_text}"),
                        )
                    })?;
            }
            "cursor" => {
                let ok = (1..=64).contains(&value.len())
                    && value.bytes().all(|b| b.is_ascii_digit() || b == b'.');
                if !ok {
                    return Err(Failure::bad_request(
                        "cursor",
                        "a next_cursor of an earlier page",
                        "the cursor is not one this log gave",
                    ));
                }
                cursor = Some(value.to_owned());
            }
            _ => {
                return Err(Failure::bad_request(
                    key,
                    "only limit and cursor",
                    format!("unknown query parameter {key:?}"),
                ));
            }
        }
    }
    Ok((limit, cursor))
}

async fn audit_page(
    State(state): State<AppState>,
    RawQuery(query): RawQuery,
) -> Result<axum::Json<AuditPage>, Failure> {
    let (limit, cursor) = audit_query(query.as_deref())?;
    let Some(log) = state.config.audit.clone() else {
        return Ok(axum::Json(AuditPage {
            records: Vec::new(),
            next_cursor: None,
            skipped_lines: 0,
        }));
    };
    let dir = log.dir().to_owned();
    let page =
        tokio::task::spawn_blocking(move || audit::read_page(&dir, cursor.as_deref(), limit))
            .await
            .map_err(|e| Failure::internal(format!("reading the audit log failed: {e}")))?;
    match page {
        Ok(page) => Ok(axum::Json(page)),
        Err(e @ audit::AuditError::Cursor { .. }) => Err(Failure::bad_request(
            "cursor",
            "a next_cursor of an earlier page",
            e.to_string(),
        )),
        Err(e) => Err(Failure::internal(e.to_string())),
    }
}

async fn no_route(request: Request) -> Failure {
    Failure::new(
        StatusCode::NOT_FOUND,
        "not_found",
        format!(
            "no route for {} {}; see /api/v1/openapi.json",
            request.method(),
            request.uri().path()
        ),
    )
}

async fn wrong_method(request: Request) -> Failure {
    Failure::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!(
            "{} is not allowed on {}",
            request.method(),
            request.uri().path()
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bearer_scheme_is_case_insensitive_and_needs_a_space() {
        assert_eq!(bearer(b"Bearer abc"), Some(&b"abc"[..]));
        assert_eq!(bearer(b"bearer abc "), Some(&b"abc"[..]));
        assert_eq!(bearer(b"Basic abcdef"), None);
        assert_eq!(bearer(b"Bearer"), None);
    }

    #[test]
    fn take_ids_cannot_leave_the_takes_directory() {
        for bad in ["", "..", "../x", "a/b", ".hidden", "a b", &"x".repeat(129)] {
            let f = check_take_id(bad).unwrap_err();
            assert_eq!(f.body.field.as_deref(), Some("take_id"), "{bad:?}");
        }
        check_take_id("take-20261212-123456.001_a").unwrap();
    }

    #[test]
    fn segment_names() {
        for good in [
            "sentence-12",
            "range-of-motion",
            "a",
            "x.y_z",
            &"n".repeat(64),
        ] {
            check_segment_name(good).unwrap();
        }
        for bad in ["", "two words", "ümlaut", "a/b", &"n".repeat(65)] {
            let f = check_segment_name(bad).unwrap_err();
            assert_eq!(f.status, StatusCode::UNPROCESSABLE_ENTITY);
            assert_eq!(f.body.field.as_deref(), Some("name"));
            assert_eq!(f.body.limit.as_deref(), Some(SEGMENT_NAME_LIMIT));
        }
    }

    #[test]
    fn a_lagging_subscriber_is_told_how_many_it_missed_and_goes_on() {
        use futures_util::FutureExt;
        use lightstage_schemas::{ProgressEvent, TakeState};
        let (tx, rx) = tokio::sync::broadcast::channel(2);
        let mut messages = Box::pin(sse_messages(rx));
        let event = |i: u32| ProgressEvent::State {
            take_id: format!("take-{i}"),
            state: TakeState::Capturing,
            reason: None,
        };
        for i in 0..5 {
            tx.send(event(i)).unwrap();
        }
        // The messages are already queued, so each poll is ready at once.
        let mut next = || messages.next().now_or_never().expect("ready");
        assert_eq!(next(), Some(SseMessage::lagged(3)));
        assert_eq!(
            SseMessage::lagged(3).data,
            r#"{"event":"lagged","missed":3}"#
        );
        for i in 3..5 {
            let message = next().unwrap();
            assert_eq!(message.event, "state");
            let back: ProgressEvent = serde_json::from_str(&message.data).unwrap();
            assert_eq!(back, event(i));
        }
        drop(tx);
        assert_eq!(next(), None, "the stream ends with the pipeline");
    }

    #[test]
    fn preview_width_query() {
        assert_eq!(preview_width(None, 256).unwrap(), 256);
        assert_eq!(preview_width(Some("max_width=64"), 256).unwrap(), 64);
        for (bad, field) in [
            ("max_width=0", "max_width"),
            ("max_width=1025", "max_width"),
            ("max_width=abc", "max_width"),
            ("max_width", "max_width"),
            ("width=3", "width"),
        ] {
            let f = preview_width(Some(bad), 256).unwrap_err();
            assert_eq!(
                (f.status, f.body.field.as_deref()),
                (StatusCode::BAD_REQUEST, Some(field)),
                "{bad}"
            );
        }
    }
}
