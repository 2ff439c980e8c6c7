//! The OpenAPI 3.1 document served at `/api/v1/openapi.json`.
//!
//! Paths and operations are built with utoipa's builders from [`ROUTES`],
//! the one table of what the router serves. The component schemas are not
//! utoipa derives: they are the schemars schemas of the wire types (JSON
//! Schema 2020-12, which OpenAPI 3.1 schemas are), the same source as the
//! committed `schemas/json/` files. That keeps one schema per type, needs
//! no second derive and feature in `lightstage-schemas`, and cannot drift
//! from what serde actually accepts.

use lightstage_schemas::{
    ApiError, AuditPage, AuthSession, DomeHealth, DomeLayout, DomeStep, Liveness, MetricsSnapshot,
    ProgressEvent, Scope, SegmentMark, SessionConfig, SessionCreated, StorageStatus, TakeCameras,
    TakeStatus,
};
use serde_json::Value;
use utoipa::openapi::path::{OperationBuilder, ParameterBuilder, ParameterIn, PathItem};
use utoipa::openapi::request_body::RequestBodyBuilder;
use utoipa::openapi::schema::{ObjectBuilder, Type};
use utoipa::openapi::security::{
    ApiKey, ApiKeyValue, HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme,
};
use utoipa::openapi::{
    ComponentsBuilder, ContentBuilder, HttpMethod, InfoBuilder, OpenApiBuilder, PathsBuilder, Ref,
    Required, ResponseBuilder,
};

use super::{PREVIEW_MAX_WIDTH_LIMIT, SEGMENT_NAME_LIMIT, TAKE_ID_LIMIT};

/// What a route answers with on success.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Body {
    /// `application/json` of the named component schema.
    Json(&'static str),
    /// `application/json`, an array of the named schema.
    JsonArray(&'static str),
    /// No body.
    Empty,
    /// `text/event-stream` whose `data:` lines are the named schema.
    EventStream(&'static str),
    Png,
    /// Prometheus text format.
    Metrics,
    /// This document.
    OpenApi,
}

/// Who may call a route. The API's authorization layer reads it from
/// [`ROUTES`] for every request, and refuses a route that is not there, so
/// a new route cannot be served without saying who may call it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Anyone, with no token.
    Open,
    /// A token (or, for a GET, a session cookie) of this scope or above.
    Needs(Scope),
}

/// One operation of the API.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Route {
    pub method: &'static str,
    pub path: &'static str,
    pub operation_id: &'static str,
    pub access: Access,
    pub summary: &'static str,
    /// The JSON request body's component schema.
    pub request: Option<&'static str>,
    pub status: u16,
    pub response: Body,
    /// Error statuses it can answer with, each with an [`ApiError`] body.
    pub errors: &'static [u16],
}

impl Route {
    pub fn needs_token(&self) -> bool {
        self.access != Access::Open
    }

    /// A read: a session cookie may authorize it.
    pub fn is_read(&self) -> bool {
        self.method == "GET"
    }

    /// What its access adds to [`Route::errors`]: 401 and 429 (too many
    /// wrong tokens) for any token, 403 where a lesser token exists.
    pub fn auth_errors(&self) -> &'static [u16] {
        match self.access {
            Access::Open => &[],
            Access::Needs(Scope::Viewer) => &[401, 429],
            Access::Needs(_) => &[401, 403, 429],
        }
    }
}

/// Who may call `method template` (`template` as the router matched it);
/// `None` for a route of neither [`ROUTES`] nor the console's files. HEAD
/// is a GET.
pub fn access_of(method: &str, template: &str) -> Option<Access> {
    let method = if method == "HEAD" { "GET" } else { method };
    if let Some(route) = ROUTES
        .iter()
        .find(|r| r.path == template && r.method == method)
    {
        return Some(route.access);
    }
    (method == "GET" && super::console::PATHS.contains(&template)).then_some(Access::Open)
}

const TAKE_ERRORS: &[u16] = &[400, 404, 500];
const CONTROL_ERRORS: &[u16] = &[400, 404, 409, 500, 503];

/// Every route the router serves (a test checks the two agree).
pub const ROUTES: &[Route] = &[
    Route {
        method: "GET",
        path: "/api/v1/live",
        operation_id: "live",
        access: Access::Open,
        summary: "Whether the daemon runs: ok, degraded (a probed device failed) or busy (a \
                  take runs); nothing about devices, takes or subjects",
        request: None,
        status: 200,
        response: Body::Json("Liveness"),
        errors: &[500],
    },
    Route {
        method: "GET",
        path: "/api/v1/health",
        operation_id: "health",
        access: Access::Needs(Scope::Viewer),
        summary: "Dome and device health",
        request: None,
        status: 200,
        response: Body::Json("DomeHealth"),
        errors: &[500],
    },
    Route {
        method: "GET",
        path: "/api/v1/devices",
        operation_id: "devices",
        access: Access::Needs(Scope::Viewer),
        summary: "Every device of the calibration: present, missing or error, and since when",
        request: None,
        status: 200,
        response: Body::Json("DeviceList"),
        errors: &[500],
    },
    Route {
        method: "POST",
        path: "/api/v1/sessions",
        operation_id: "create_session",
        access: Access::Needs(Scope::Operator),
        summary: "Plan and validate a take; nothing reaches a device",
        request: Some("SessionConfig"),
        status: 201,
        response: Body::Json("SessionCreated"),
        errors: &[400, 409, 413, 422, 500, 503, 507],
    },
    Route {
        method: "GET",
        path: "/api/v1/takes",
        operation_id: "list_takes",
        access: Access::Needs(Scope::Viewer),
        summary: "Every take the daemon knows, newest first",
        request: None,
        status: 200,
        response: Body::JsonArray("TakeStatus"),
        errors: &[500],
    },
    Route {
        method: "GET",
        path: "/api/v1/takes/{take_id}",
        operation_id: "take_status",
        access: Access::Needs(Scope::Viewer),
        summary: "A take's state and counters",
        request: None,
        status: 200,
        response: Body::Json("TakeStatus"),
        errors: TAKE_ERRORS,
    },
    Route {
        method: "GET",
        path: "/api/v1/takes/{take_id}/cameras",
        operation_id: "take_cameras",
        access: Access::Needs(Scope::Viewer),
        summary: "Every camera's frames, missing and mismatched counts, newest frame and \
                  condition, for the running take or the last one run",
        request: None,
        status: 200,
        response: Body::Json("TakeCameras"),
        errors: TAKE_ERRORS,
    },
    Route {
        method: "GET",
        path: "/api/v1/dome",
        operation_id: "dome_layout",
        access: Access::Needs(Scope::Viewer),
        summary: "The lights and cameras on the preview's equirectangular map",
        request: None,
        status: 200,
        response: Body::Json("DomeLayout"),
        errors: &[500],
    },
    Route {
        method: "GET",
        path: "/api/v1/dome/step",
        operation_id: "dome_step",
        access: Access::Needs(Scope::Viewer),
        summary: "The frame just triggered: its planned lit lights, and the latched ones \
                  where the dome reports them",
        request: None,
        status: 200,
        response: Body::Json("DomeStep"),
        errors: &[500],
    },
    Route {
        method: "GET",
        path: "/api/v1/storage",
        operation_id: "storage",
        access: Access::Needs(Scope::Viewer),
        summary: "Free and total bytes of the takes' disk, and the current write rate",
        request: None,
        status: 200,
        response: Body::Json("StorageStatus"),
        errors: &[500],
    },
    Route {
        method: "POST",
        path: "/api/v1/takes/{take_id}/start",
        operation_id: "start_take",
        access: Access::Needs(Scope::Operator),
        summary: "Arm and start a planned take; answers once it is armed",
        request: None,
        status: 200,
        response: Body::Json("TakeStatus"),
        errors: &[400, 404, 409, 500, 503, 507],
    },
    Route {
        method: "POST",
        path: "/api/v1/takes/{take_id}/stop",
        operation_id: "stop_take",
        access: Access::Needs(Scope::Operator),
        summary: "End the take after the current frame (state aborted, stopped on request); \
                  a planned take that never started ends aborted at once",
        request: None,
        status: 200,
        response: Body::Json("TakeStatus"),
        errors: CONTROL_ERRORS,
    },
    Route {
        method: "POST",
        path: "/api/v1/takes/{take_id}/abort",
        operation_id: "abort_take",
        access: Access::Needs(Scope::Operator),
        summary: "Lights off now, then end the take aborted; a planned take ends aborted at once",
        request: None,
        status: 200,
        response: Body::Json("TakeStatus"),
        errors: CONTROL_ERRORS,
    },
    Route {
        method: "POST",
        path: "/api/v1/auth",
        operation_id: "login",
        access: Access::Needs(Scope::Viewer),
        summary: "Check the bearer token, name its token and scope, and set a session cookie \
                  (HttpOnly, SameSite=Strict, 12 h) that authorizes reads and the event \
                  stream, never a mutating call (the console's login)",
        request: None,
        status: 200,
        response: Body::Json("AuthSession"),
        errors: &[500],
    },
    Route {
        method: "POST",
        path: "/api/v1/logout",
        operation_id: "logout",
        access: Access::Needs(Scope::Viewer),
        summary: "End the session the request's cookie names, and clear the cookie",
        request: None,
        status: 204,
        response: Body::Empty,
        errors: &[500],
    },
    Route {
        method: "GET",
        path: "/api/v1/audit",
        operation_id: "audit",
        access: Access::Needs(Scope::Admin),
        summary: "The audit log, newest first: every mutating request and token-management \
                  action; `cursor` (a page's next_cursor) pages on to older records",
        request: None,
        status: 200,
        response: Body::Json("AuditPage"),
        errors: &[400, 500],
    },
    Route {
        method: "POST",
        path: "/api/v1/takes/{take_id}/segments",
        operation_id: "mark_segment",
        access: Access::Needs(Scope::Operator),
        summary: "Mark the start or end of a named segment at the current frame",
        request: Some("SegmentMark"),
        status: 204,
        response: Body::Empty,
        errors: &[400, 404, 409, 413, 422, 500],
    },
    Route {
        method: "GET",
        path: "/api/v1/events",
        operation_id: "events",
        access: Access::Needs(Scope::Viewer),
        summary: "Server-Sent Events: progress, state changes, segment marks and faults",
        request: None,
        status: 200,
        response: Body::EventStream("ProgressEvent"),
        errors: &[],
    },
    Route {
        method: "GET",
        path: "/api/v1/cameras/{camera_id}/preview.png",
        operation_id: "camera_preview",
        access: Access::Needs(Scope::Viewer),
        summary: "A demosaiced PNG thumbnail of the camera's latest frame",
        request: None,
        status: 200,
        response: Body::Png,
        errors: &[400, 404, 429, 500, 503],
    },
    Route {
        method: "GET",
        path: "/api/v1/metrics",
        operation_id: "metrics",
        access: Access::Needs(Scope::Viewer),
        summary: "Counters and gauges in Prometheus text format 0.0.4",
        request: None,
        status: 200,
        response: Body::Metrics,
        errors: &[],
    },
    Route {
        method: "GET",
        path: "/metrics",
        operation_id: "metrics_root",
        access: Access::Needs(Scope::Viewer),
        summary: "The same as /api/v1/metrics, where Prometheus looks by default",
        request: None,
        status: 200,
        response: Body::Metrics,
        errors: &[],
    },
    Route {
        method: "GET",
        path: "/api/v1/openapi.json",
        operation_id: "openapi",
        access: Access::Needs(Scope::Viewer),
        summary: "This document",
        request: None,
        status: 200,
        response: Body::OpenApi,
        errors: &[],
    },
];

/// The security schemes' names in the document.
pub const BEARER: &str = "bearer";
pub const SESSION: &str = "session";

fn error_description(status: u16) -> &'static str {
    match status {
        400 => "Malformed request: not JSON, or a bad path or query value; `field` names it",
        401 => {
            "Missing or wrong `Authorization: Bearer <token>` (for a GET, or no valid session \
                cookie); a mutating call needs the header whatever the cookie"
        }
        403 => "The token is known but its scope is below the one this call needs (`limit`)",
        404 => "No such take, camera or route",
        409 => "Another capture is armed or running, or the take's state does not allow this",
        413 => "The request body is over the size limit",
        422 => "A value does not fit its field; `field` is its JSON path and `limit` the rule",
        429 => {
            "Over a rate limit (`limit` says it): previews a second, or 20 wrong tokens a \
                minute from this address; `Retry-After` says when to retry"
        }
        500 => "A bug or an unexpected failure in the daemon",
        503 => "A device is missing or not answering",
        507 => "Not enough disk for the whole take",
        _ => "Error",
    }
}

fn schema_ref(name: &str) -> Ref {
    Ref::from_schema_name(name)
}

fn json_content(name: &str) -> utoipa::openapi::Content {
    ContentBuilder::new().schema(Some(schema_ref(name))).build()
}

fn path_parameter(name: &str) -> utoipa::openapi::path::Parameter {
    let (schema, description) = match name {
        "take_id" => (
            ObjectBuilder::new()
                .schema_type(Type::String)
                .pattern(Some("^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$"))
                .build(),
            TAKE_ID_LIMIT,
        ),
        _ => (
            ObjectBuilder::new()
                .schema_type(Type::Integer)
                .minimum(Some(0))
                .maximum(Some(u32::MAX))
                .build(),
            "a camera id of the dome",
        ),
    };
    ParameterBuilder::new()
        .name(name)
        .parameter_in(ParameterIn::Path)
        .required(Required::True)
        .description(Some(description))
        .schema(Some(schema))
        .build()
}

fn query_parameter(
    name: &str,
    description: String,
    schema: utoipa::openapi::schema::Object,
) -> utoipa::openapi::path::Parameter {
    ParameterBuilder::new()
        .name(name)
        .parameter_in(ParameterIn::Query)
        .required(Required::False)
        .description(Some(description))
        .schema(Some(schema))
        .build()
}

/// The take a success body names: bodies with a top-level `take_id`.
fn names_a_take(body: Body) -> bool {
    matches!(body, Body::Json("SessionCreated" | "TakeStatus"))
}

/// OpenAPI links from a success body that names a take to every operation
/// on that take, so that clients and stateful testers can follow a session
/// from its creation to start, segments, stop and abort. Written as JSON:
/// utoipa 5.5 serializes a link's `operationId` as `operation_id`.
fn take_links(route: &Route) -> Option<Value> {
    if !names_a_take(route.response) {
        return None;
    }
    let links = ROUTES
        .iter()
        .filter(|t| t.path.contains("{take_id}") && t.operation_id != route.operation_id)
        .map(|target| {
            let link = serde_json::json!({
                "operationId": target.operation_id,
                "parameters": { "take_id": "$response.body#/take_id" },
                "description": format!("{} on the take this body names", target.operation_id),
            });
            (target.operation_id.to_owned(), link)
        });
    Some(Value::Object(links.collect()))
}

fn operation(route: &Route) -> utoipa::openapi::path::Operation {
    let mut op = OperationBuilder::new()
        .operation_id(Some(route.operation_id))
        .summary(Some(route.summary));
    for name in route
        .path
        .split('/')
        .filter_map(|s| s.strip_prefix('{')?.strip_suffix('}'))
    {
        op = op.parameter(path_parameter(name));
    }
    if route.response == Body::Png {
        op = op.parameter(
            ParameterBuilder::new()
                .name("max_width")
                .parameter_in(ParameterIn::Query)
                .required(Required::False)
                .description(Some(format!(
                    "thumbnail width in pixels, 1 to {PREVIEW_MAX_WIDTH_LIMIT}; never wider than the frame"
                )))
                .schema(Some(
                    ObjectBuilder::new()
                        .schema_type(Type::Integer)
                        .minimum(Some(1))
                        .maximum(Some(PREVIEW_MAX_WIDTH_LIMIT))
                        .build(),
                ))
                .build(),
        );
    }
    if route.response == Body::Json("AuditPage") {
        op = op.parameter(query_parameter(
            "limit",
            format!(
                "records in the page, 1 to {} (default {})",
                super::audit::MAX_PAGE,
                super::audit::DEFAULT_PAGE
            ),
            ObjectBuilder::new()
                .schema_type(Type::Integer)
                .minimum(Some(1))
                .maximum(Some(super::audit::MAX_PAGE as u64))
                .build(),
        ));
        op = op.parameter(query_parameter(
            "cursor",
            "the next_cursor of the previous page: continue with the records older than it"
                .to_owned(),
            ObjectBuilder::new()
                .schema_type(Type::String)
                .pattern(Some("^[0-9]+\\.[0-9]+$"))
                .max_length(Some(64))
                .build(),
        ));
    }
    if let Some(name) = route.request {
        let description = if name == "SegmentMark" {
            format!("`name`: {SEGMENT_NAME_LIMIT}")
        } else {
            "The session; unknown fields are refused".to_owned()
        };
        op = op.request_body(Some(
            RequestBodyBuilder::new()
                .required(Some(Required::True))
                .description(Some(description))
                .content("application/json", json_content(name))
                .build(),
        ));
    }
    // OpenAPI 3.1 lets a non-OAuth requirement list role names: the
    // least scope. A read takes the session cookie as well.
    if let Access::Needs(scope) = route.access {
        op = op.security(SecurityRequirement::new(BEARER, [scope.as_str()]));
        if route.is_read() {
            op = op.security(SecurityRequirement::new(SESSION, [scope.as_str()]));
        }
    }
    let ok = ResponseBuilder::new().description(route.summary);
    let ok = match route.response {
        Body::Json(name) => ok.content("application/json", json_content(name)),
        Body::JsonArray(name) => ok.content(
            "application/json",
            ContentBuilder::new()
                .schema(Some(
                    utoipa::openapi::schema::ArrayBuilder::new().items(schema_ref(name)),
                ))
                .build(),
        ),
        Body::Empty => ok,
        Body::EventStream(name) => ok
            .description(format!(
                "{}. Each message is `event: <kind>` and `data: <one {name} as JSON>`; \
                 kinds are progress, state, segment, fault, and lagged (`data: {{\"event\":\"lagged\",\"missed\":N}}` \
                 when this client fell behind and missed N messages). Comment lines keep the connection alive.",
                route.summary
            ))
            .content(
                "text/event-stream",
                ContentBuilder::new().schema(Some(schema_ref(name))).build(),
            ),
        Body::Png => ok.content(
            "image/png",
            ContentBuilder::new()
                .schema(Some(
                    ObjectBuilder::new()
                        .schema_type(Type::String)
                        .content_media_type("image/png")
                        .build(),
                ))
                .build(),
        ),
        Body::Metrics => ok.content(
            super::metrics::CONTENT_TYPE,
            ContentBuilder::new()
                .schema(Some(ObjectBuilder::new().schema_type(Type::String).build()))
                .build(),
        ),
        Body::OpenApi => ok.content(
            "application/json",
            ContentBuilder::new()
                .schema(Some(ObjectBuilder::new().schema_type(Type::Object).build()))
                .build(),
        ),
    };
    op = op.response(route.status.to_string(), ok.build());
    let mut errors: Vec<u16> = route
        .errors
        .iter()
        .chain(route.auth_errors())
        .copied()
        .collect();
    errors.sort_unstable();
    errors.dedup();
    for status in errors {
        op = op.response(
            status.to_string(),
            ResponseBuilder::new()
                .description(error_description(status))
                .content("application/json", json_content("ApiError"))
                .build(),
        );
    }
    op.build()
}

/// Component schemas of every wire type, from schemars, with references
/// pointing into `#/components/schemas`.
fn component_schemas() -> serde_json::Map<String, Value> {
    let mut generator = lightstage_schemas::schema::settings()
        .with(|s| {
            s.definitions_path = "#/components/schemas".into();
            s.meta_schema = None;
        })
        .into_generator();
    generator.subschema_for::<SessionConfig>();
    generator.subschema_for::<SessionCreated>();
    generator.subschema_for::<SegmentMark>();
    generator.subschema_for::<TakeStatus>();
    generator.subschema_for::<ProgressEvent>();
    generator.subschema_for::<DomeHealth>();
    generator.subschema_for::<lightstage_schemas::DeviceList>();
    generator.subschema_for::<ApiError>();
    generator.subschema_for::<MetricsSnapshot>();
    generator.subschema_for::<DomeLayout>();
    generator.subschema_for::<DomeStep>();
    generator.subschema_for::<TakeCameras>();
    generator.subschema_for::<StorageStatus>();
    generator.subschema_for::<Liveness>();
    generator.subschema_for::<AuthSession>();
    generator.subschema_for::<AuditPage>();
    generator.take_definitions(true)
}

/// The whole document as JSON.
pub fn document() -> Value {
    let mut paths = PathsBuilder::new();
    for route in ROUTES {
        let method = match route.method {
            "POST" => HttpMethod::Post,
            _ => HttpMethod::Get,
        };
        paths = paths.path(route.path, PathItem::new(method, operation(route)));
    }
    let components = ComponentsBuilder::new()
        .security_scheme(
            BEARER,
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some(
                        "A named token of the tokens file (`lightstage token add NAME --scope \
                         S`), or the single token (LIGHTSTAGE_TOKEN, or <data>/token written on \
                         first start), which is an admin token. Scopes: viewer < operator < \
                         admin; each operation names the least it needs.",
                    ))
                    .build(),
            ),
        )
        .security_scheme(
            SESSION,
            SecurityScheme::ApiKey(ApiKey::Cookie(ApiKeyValue::with_description(
                crate::auth::SESSION_COOKIE,
                "Set by POST /api/v1/auth: the token's name and scope for 12 h. It authorizes \
                 GETs (the event stream among them) and never a mutating call.",
            ))),
        )
        .build();
    let api = OpenApiBuilder::new()
        .info(
            InfoBuilder::new()
                .title("lightstage")
                .version(env!("CARGO_PKG_VERSION"))
                .description(Some(
                    "Capture control for a light-stage dome. Every operation but /api/v1/live \
                     and this document needs a token of the scope its security names \
                     (`Authorization: Bearer <token>`; a GET may use the console's session \
                     cookie instead); a wrong scope is 403, an unknown or missing token 401. \
                     Every mutating request is recorded in the audit log. Every error body is an \
                     ApiError.",
                ))
                .build(),
        )
        .paths(paths.build())
        .components(Some(components))
        .build();
    // utoipa's types are plain data with string keys: serializing them
    // cannot fail, and a test serves the document.
    let mut doc = serde_json::to_value(&api).expect("an OpenApi value serializes");
    if let Some(components) = doc.get_mut("components").and_then(Value::as_object_mut) {
        components.insert("schemas".into(), Value::Object(component_schemas()));
    }
    for route in ROUTES {
        let method = route.method.to_ascii_lowercase();
        let status = route.status.to_string();
        let response = doc
            .pointer_mut(&format!(
                "/paths/{}/{method}/responses/{status}",
                route.path.replace('~', "~0").replace('/', "~1")
            ))
            .and_then(Value::as_object_mut);
        if let (Some(response), Some(links)) = (response, take_links(route)) {
            response.insert("links".into(), links);
        }
    }
    doc
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `docs/openapi.json` is what clients read without a daemon running;
    /// `LIGHTSTAGE_BLESS=1` rewrites it.
    #[test]
    fn committed_document_is_current() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/openapi.json");
        let mut text = serde_json::to_string_pretty(&document()).unwrap();
        text.push('\n');
        if std::env::var_os("LIGHTSTAGE_BLESS").is_some() {
            std::fs::write(&path, &text).unwrap();
        }
        assert!(
            std::fs::read_to_string(&path).ok().as_deref() == Some(text.as_str()),
            "docs/openapi.json is stale: rerun with LIGHTSTAGE_BLESS=1 and commit it"
        );
    }

    /// The scope table of `docs/security.md`, from [`ROUTES`], between its
    /// markers; `LIGHTSTAGE_BLESS=1` rewrites it.
    fn security_table() -> String {
        let mut table = String::from("| method | path | needs |\n|---|---|---|\n");
        for route in ROUTES {
            let needs = match route.access {
                Access::Open => "nothing".to_owned(),
                Access::Needs(scope) => format!("`{scope}`"),
            };
            table.push_str(&format!(
                "| {} | `{}` | {needs} |\n",
                route.method, route.path
            ));
        }
        let console: Vec<String> = crate::console::PATHS
            .iter()
            .map(|p| format!("`{p}`"))
            .collect();
        table.push_str(&format!(
            "| GET | {} | nothing (the console's files) |\n",
            console.join(", ")
        ));
        table
    }

    #[test]
    fn security_doc_lists_every_routes_scope() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/security.md");
        let text = std::fs::read_to_string(&path).unwrap();
        let (begin, end) = ("<!-- routes:begin -->\n", "<!-- routes:end -->");
        let start = text.find(begin).expect("the begin marker") + begin.len();
        let stop = text.find(end).expect("the end marker");
        let table = security_table();
        if std::env::var_os("LIGHTSTAGE_BLESS").is_some() {
            let fresh = format!("{}{table}{}", &text[..start], &text[stop..]);
            std::fs::write(&path, fresh).unwrap();
            return;
        }
        assert!(
            text[start..stop] == table,
            "docs/security.md's scope table is stale: rerun with LIGHTSTAGE_BLESS=1"
        );
    }

    /// Stateful testing follows these from a new session to every call on
    /// its take; a link to a missing operation or parameter would be
    /// silently useless.
    #[test]
    fn links_lead_from_a_new_session_to_every_take_operation() {
        let doc = document();
        let links = doc
            .pointer("/paths/~1api~1v1~1sessions/post/responses/201/links")
            .and_then(Value::as_object)
            .expect("the 201 of create_session has links");
        let mut targets: Vec<&str> = links
            .values()
            .map(|l| l["operationId"].as_str().unwrap())
            .collect();
        targets.sort_unstable();
        assert_eq!(
            targets,
            [
                "abort_take",
                "mark_segment",
                "start_take",
                "stop_take",
                "take_cameras",
                "take_status"
            ]
        );
        for link in links.values() {
            let id = link["operationId"].as_str().unwrap();
            let route = ROUTES.iter().find(|r| r.operation_id == id).unwrap();
            assert!(route.path.contains("{take_id}"), "{id}");
            assert_eq!(link["parameters"]["take_id"], "$response.body#/take_id");
        }
        assert!(
            doc.pointer(
                "/paths/~1api~1v1~1takes~1{take_id}~1start/post/responses/200/links/stop_take"
            )
            .is_some(),
            "a started take links on to stop"
        );
    }

    /// The authorization layer's lookup: a served route that is in no
    /// table has no access, and the layer refuses it (500) for everyone.
    #[test]
    fn every_route_has_an_access_and_nothing_else_does() {
        for route in ROUTES {
            assert_eq!(access_of(route.method, route.path), Some(route.access));
        }
        assert_eq!(
            access_of("HEAD", "/api/v1/health"),
            Some(Access::Needs(Scope::Viewer)),
            "HEAD is a GET"
        );
        assert_eq!(access_of("GET", "/"), Some(Access::Open));
        assert_eq!(access_of("GET", "/console/{file}"), Some(Access::Open));
        assert_eq!(access_of("POST", "/console/{file}"), None);
        assert_eq!(access_of("GET", "/api/v1/secrets"), None);
        assert_eq!(access_of("DELETE", "/api/v1/health"), None);
        assert_eq!(access_of("GET", "/api/v1/live"), Some(Access::Open));
        assert_eq!(
            access_of("GET", "/api/v1/audit"),
            Some(Access::Needs(Scope::Admin))
        );
    }

    #[test]
    fn operation_ids_are_unique_and_paths_are_versioned() {
        let mut ids: Vec<_> = ROUTES.iter().map(|r| r.operation_id).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), ROUTES.len());
        for route in ROUTES {
            assert!(
                route.path.starts_with("/api/v1/") || route.path == "/metrics",
                "{}",
                route.path
            );
            // A request body can be too large or not fit.
            if route.request.is_some() {
                assert!(route.errors.contains(&413) && route.errors.contains(&422));
            }
            // The auth statuses come from the access alone.
            assert!(!route.errors.contains(&401), "{}", route.path);
            assert!(!route.errors.contains(&403), "{}", route.path);
            assert_eq!(route.needs_token(), route.auth_errors().contains(&401));
        }
    }
}
