//! The HTTP API's own contract, over a real socket, against the in-test
//! service of `support` (the pipeline's HIL tests are elsewhere).

mod support;

use std::collections::BTreeSet;
use std::time::Duration;

use lightstage_api::openapi::ROUTES;
use lightstage_schemas::{ProgressEvent, Scope};
use serde_json::{Value, json};
use support::{
    ADMIN, CAMERAS, EventStream, FakeService, OPERATOR, PREVIEW_RGB, Pace, SILENT_CAMERA, Server,
    TOKEN, VIEWER, api_error, request, request_from, request_head,
};

/// A short Group-5 session; the real planner refuses 30 Hz flashes unless
/// they are acknowledged.
fn session(frames: u64) -> String {
    json!({
        "pattern": {"kind": "group", "k": 5},
        "duration": {"frames": frames},
        "cameras": [0, 1],
        "photosensitivity_acknowledged": true,
    })
    .to_string()
}

fn create(server: &Server, frames: u64) -> String {
    let r = server.post("/api/v1/sessions", &session(frames));
    assert_eq!(r.status, 201, "{}", r.text());
    let body = r.json();
    let id = body["take_id"].as_str().unwrap().to_owned();
    assert_eq!(
        r.header("location"),
        Some(format!("/api/v1/takes/{id}").as_str())
    );
    assert_eq!(body["frames_planned"], frames);
    id
}

/// A documented path with its parameters filled in.
fn concrete(path: &str, take_id: &str) -> String {
    path.replace("{take_id}", take_id)
        .replace("{camera_id}", "1")
}

#[test]
fn every_post_needs_the_token_and_a_refused_one_changes_nothing() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let take = create(&server, 30);
    let posts: Vec<_> = ROUTES.iter().filter(|r| r.method == "POST").collect();
    assert_eq!(posts.len(), 7);
    let wrong = format!("Bearer {}x", &TOKEN[..TOKEN.len() - 1]);
    let short = format!("Bearer {}", &TOKEN[..TOKEN.len() - 1]);
    for route in posts {
        let path = concrete(route.path, &take);
        for headers in [
            vec![],
            vec![("Authorization", wrong.as_str())],
            vec![("Authorization", short.as_str())],
            vec![("Authorization", "Basic dXNlcjpwYXNz")],
            vec![("Authorization", TOKEN)],
        ] {
            let r = request(
                server.addr,
                "POST",
                &path,
                &headers,
                Some(session(3).as_bytes()),
            );
            api_error(&r, 401, "unauthorized");
            assert_eq!(r.header("www-authenticate"), Some("Bearer"), "{path}");
        }
    }
    assert_eq!(service.take_count(), 1, "a refused POST created a session");
    assert_eq!(
        server.get(&format!("/api/v1/takes/{take}")).json()["state"],
        "planned"
    );
    assert!(service.marks().is_empty());
    // Lower-case scheme is the same scheme.
    let lower = format!("bearer {TOKEN}");
    let r = request(
        server.addr,
        "POST",
        &format!("/api/v1/takes/{take}/start"),
        &[("Authorization", &lower)],
        None,
    );
    assert_eq!(r.status, 200, "{}", r.text());
}

/// The scope an operation's declared security needs, if any: every
/// requirement of it names the same one.
fn declared_scope(op: &Value) -> Option<Scope> {
    let requirements = op.get("security")?.as_array().unwrap();
    let scopes: BTreeSet<&str> = requirements
        .iter()
        .flat_map(|r| r.as_object().unwrap().values())
        .flat_map(|v| v.as_array().unwrap())
        .map(|s| s.as_str().unwrap())
        .collect();
    assert_eq!(scopes.len(), 1, "{op}");
    Some(Scope::parse(scopes.first().unwrap()).expect("a scope name"))
}

/// Every operation of the served document, called without a token, with a
/// viewer's and with an operator's, answers as its security says: open is
/// never 401 or 403, a scope is 401 without a token, 403 naming the scope
/// with a lesser one, and neither with enough. Generated from the
/// document, so a new route is called too.
#[test]
fn every_route_answers_as_its_declared_security_says() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let take = create(&server, 30);
    let doc = server.get("/api/v1/openapi.json").json();
    let callers = [
        (None, None),
        (Some(Scope::Viewer), Some(VIEWER.1)),
        (Some(Scope::Operator), Some(OPERATOR.1)),
    ];
    let mut calls = 0;
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            let needed = declared_scope(op);
            let stream = op["responses"]["200"]["content"]
                .get("text/event-stream")
                .is_some();
            let body =
                match op["requestBody"]["content"]["application/json"]["schema"]["$ref"].as_str() {
                    Some(r) if r.ends_with("/SessionConfig") => Some(session(3)),
                    Some(_) => Some(r#"{"name": "x", "edge": "start"}"#.to_owned()),
                    None => None,
                };
            let method = method.to_ascii_uppercase();
            let url = concrete(path, &take);
            for (scope, token) in callers {
                let auth = token.map(|t| format!("Bearer {t}"));
                let mut headers = vec![("Content-Type", "application/json")];
                if let Some(auth) = &auth {
                    headers.push(("Authorization", auth.as_str()));
                }
                let (status, text) = if stream {
                    (
                        request_head(server.addr, &method, &url, &headers).0,
                        String::new(),
                    )
                } else {
                    let r = request(
                        server.addr,
                        &method,
                        &url,
                        &headers,
                        body.as_deref().map(str::as_bytes),
                    );
                    (r.status, r.text())
                };
                let who = format!("{method} {path} as {scope:?}");
                match (needed, scope) {
                    (None, _) => assert!(!matches!(status, 401 | 403), "{who}: {status} {text}"),
                    (Some(_), None) => assert_eq!(status, 401, "{who}: {text}"),
                    (Some(n), Some(s)) if s.allows(n) => {
                        assert!(!matches!(status, 401 | 403 | 429), "{who}: {status} {text}")
                    }
                    (Some(n), Some(_)) => {
                        assert_eq!(status, 403, "{who}: {text}");
                        let error: Value = serde_json::from_str(&text).unwrap();
                        assert_eq!(error["error"], "forbidden", "{who}");
                        assert!(
                            error["message"].as_str().unwrap().contains(n.as_str()),
                            "{who}: {error}"
                        );
                        assert!(
                            error["limit"].as_str().unwrap().contains(n.as_str()),
                            "{who}: {error}"
                        );
                    }
                }
                calls += 1;
            }
        }
    }
    assert_eq!(
        calls,
        3 * ROUTES.len(),
        "every route of the table is documented"
    );
    // The one open route of the API says nothing but its status, and the
    // console's page (not API, so not in the document) loads before login.
    let live = server.get_anon("/api/v1/live").json();
    assert_eq!(live, json!({"status": "ok"}));
    assert_eq!(server.get_anon("/").status, 200);
    assert_eq!(server.get_anon("/console/app.js").status, 200);
    // Health keeps its body, for a viewer.
    let health = server.get_as("/api/v1/health", VIEWER.1).json();
    assert_eq!(health["cameras"], CAMERAS);
}

#[test]
fn live_says_busy_while_a_take_runs_and_nothing_else() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let take = create(&server, 30);
    assert_eq!(
        server
            .post(&format!("/api/v1/takes/{take}/start"), "")
            .status,
        200
    );
    let r = server.get_anon("/api/v1/live");
    assert_eq!(r.json(), json!({"status": "busy"}), "{}", r.text());
    assert!(!r.text().contains(&take));
    assert!(service.advance(30));
    assert_eq!(server.get_anon("/api/v1/live").json()["status"], "ok");
}

#[test]
fn a_second_capture_is_409_and_the_first_goes_on() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let first = create(&server, 30);
    let second = create(&server, 30);
    let r = server.post(&format!("/api/v1/takes/{first}/start"), "");
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["state"], "capturing");

    let body = api_error(
        &server.post(&format!("/api/v1/takes/{second}/start"), ""),
        409,
        "conflict",
    );
    assert!(body["message"].as_str().unwrap().contains(&first), "{body}");
    assert_eq!(
        server.get(&format!("/api/v1/takes/{second}")).json()["state"],
        "planned"
    );
    assert_eq!(
        server.get("/api/v1/health").json()["active_take"],
        first.as_str()
    );

    // Starting a take twice is a conflict too; a finished one as well.
    api_error(
        &server.post(&format!("/api/v1/takes/{first}/start"), ""),
        409,
        "conflict",
    );
    assert!(service.advance(30));
    assert_eq!(
        server.get(&format!("/api/v1/takes/{first}")).json()["state"],
        "complete"
    );
    api_error(
        &server.post(&format!("/api/v1/takes/{first}/stop"), ""),
        409,
        "conflict",
    );
    // Now the second may run; newest first in the list.
    assert_eq!(
        server
            .post(&format!("/api/v1/takes/{second}/start"), "")
            .status,
        200
    );
    let list = server.get("/api/v1/takes").json();
    let ids: Vec<_> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["take_id"].clone())
        .collect();
    assert_eq!(ids, [json!(second), json!(first)]);
    let r = server.post(&format!("/api/v1/takes/{second}/abort"), "");
    assert_eq!(
        (r.status, r.json()["state"].clone()),
        (200, json!("aborted"))
    );
    assert_eq!(r.json()["reason"], "aborted on request");
}

/// `docs/api.md` and the OpenAPI document say what the daemon does (see
/// `serve_sim.rs` for the real pipeline): a planned take that is stopped or
/// aborted ends `aborted` at once, so a session script can always end the
/// take it created; only an ended take is a conflict.
#[test]
fn stopping_or_aborting_a_planned_take_ends_it_before_it_starts() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    for (verb, past) in [("stop", "stopped"), ("abort", "aborted")] {
        let id = create(&server, 30);
        let r = server.post(&format!("/api/v1/takes/{id}/{verb}"), "");
        assert_eq!(r.status, 200, "{verb}: {}", r.text());
        let status = r.json();
        assert_eq!(status["state"], "aborted", "{verb}");
        assert_eq!(status["reason"], format!("{past} before it started"));
        // It is over: it cannot start, and ending it again is a conflict.
        api_error(
            &server.post(&format!("/api/v1/takes/{id}/start"), ""),
            409,
            "conflict",
        );
        api_error(
            &server.post(&format!("/api/v1/takes/{id}/{verb}"), ""),
            409,
            "conflict",
        );
    }
    let doc = server.get("/api/v1/openapi.json").json();
    for op in ["stop", "abort"] {
        let summary = doc["paths"][format!("/api/v1/takes/{{take_id}}/{op}")]["post"]["summary"]
            .as_str()
            .unwrap();
        assert!(summary.contains("a planned take"), "{op}: {summary}");
    }
}

/// Found by schemathesis: `duration.frames: 0` was schema-valid and
/// answered 422. The served document now declares the bound the daemon
/// enforces, so a request that fits the schema is not refused for it.
#[test]
fn the_served_schema_declares_the_bounds_the_daemon_enforces() {
    let server = Server::start(FakeService::new(Pace::Manual));
    let doc = server.get("/api/v1/openapi.json").json();
    let schemas = &doc["components"]["schemas"];
    let frames = schemas["TakeLength"]["oneOf"]
        .as_array()
        .unwrap()
        .iter()
        .find_map(|b| b["properties"].get("frames"))
        .unwrap();
    assert_eq!(frames["minimum"], 1, "{frames}");
    let fps = &schemas["SessionConfig"]["properties"]["fps"];
    assert_eq!(
        (fps["minimum"].as_f64(), fps["maximum"].as_f64()),
        (Some(0.001), Some(10_000.0))
    );
    let error = api_error(
        &server.post(
            "/api/v1/sessions",
            r#"{"pattern": {"kind": "olat"}, "duration": {"frames": 0}}"#,
        ),
        422,
        "invalid",
    );
    assert_eq!(error["field"], "duration.frames");
    assert_eq!(error["limit"], "an integer >= 1");
}

/// Found by schemathesis: JSON Schema counts `1804.0` as an integer, so a
/// schema-valid session with `"seed": 1804.0` was refused with 422.
#[test]
fn integers_written_with_a_zero_fraction_are_integers() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let body = json!({
        "pattern": {"kind": "group", "k": 5.0, "history": 3.0},
        "duration": {"frames": 30.0},
        "seed": 1804.0,
        "cameras": [0.0, 1],
        "limits": {"rolling_window_ns": 500000000.0},
        "photosensitivity_acknowledged": true,
    });
    let r = server.post("/api/v1/sessions", &body.to_string());
    assert_eq!(r.status, 201, "{}", r.text());
    assert_eq!(r.json()["frames_planned"], 30);
    assert_eq!(r.json()["cameras"], json!([0, 1]));
    // A real fraction is still refused, naming the field.
    let mut bad = body.clone();
    bad["seed"] = json!(1804.5);
    let error = api_error(
        &server.post("/api/v1/sessions", &bad.to_string()),
        422,
        "invalid",
    );
    assert_eq!(error["field"], "seed");
}

#[test]
fn an_oversized_body_is_413() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    // Valid JSON, just too long: whitespace padding past 64 KiB.
    let mut body = session(30);
    body.push_str(&" ".repeat(64 * 1024));
    let r = server.post("/api/v1/sessions", &body);
    let error = api_error(&r, 413, "too_large");
    assert_eq!(error["limit"], "at most 65536 bytes");
    // Just under the limit is read.
    let mut body = session(30);
    body.push_str(&" ".repeat(64 * 1024 - body.len()));
    assert_eq!(server.post("/api/v1/sessions", &body).status, 201);
    assert_eq!(service.take_count(), 1);
}

#[test]
fn the_body_limit_is_configurable() {
    let server = Server::start_with(FakeService::new(Pace::Manual), |c| c.body_limit_bytes = 100);
    let error = api_error(
        &server.post("/api/v1/sessions", &session(30)),
        413,
        "too_large",
    );
    assert_eq!(error["limit"], "at most 100 bytes");
}

#[test]
fn invalid_input_is_4xx_naming_the_field_and_the_limit() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let take = create(&server, 30);
    assert_eq!(
        server
            .post(&format!("/api/v1/takes/{take}/start"), "")
            .status,
        200
    );
    let sessions = "/api/v1/sessions";
    let segments = format!("/api/v1/takes/{take}/segments");
    let cases: &[(&str, String, u16, &str, Option<&str>)] = &[
        (
            sessions,
            "{\"pattern\": ".into(),
            400,
            "(body)",
            Some("a JSON document"),
        ),
        (
            sessions,
            String::new(),
            400,
            "(body)",
            Some("a JSON document"),
        ),
        (
            sessions,
            r#"{"pattern": {"kind": "olat"}, "duration": {"frames": 3}, "fsp": 90}"#.into(),
            422,
            "fsp",
            None,
        ),
        (
            sessions,
            r#"{"pattern": {"kind": "groop"}, "duration": {"frames": 3}}"#.into(),
            422,
            "pattern.kind",
            None,
        ),
        (
            sessions,
            r#"{"pattern": {"kind": "olat"}}"#.into(),
            422,
            "duration",
            Some("required"),
        ),
        (
            sessions,
            r#"{"pattern": {"kind": "olat"}, "duration": {"frames": 3}, "fps": 0}"#.into(),
            422,
            "fps",
            Some("a number in [0.001, 10000]"),
        ),
        (
            sessions,
            r#"{"pattern": {"kind": "olat"}, "duration": {"frames": 3}, "pattern_level": 1.5}"#
                .into(),
            422,
            "pattern_level",
            Some("a fraction in [0, 1]"),
        ),
        (
            sessions,
            r#"{"pattern": {"kind": "olat"}, "duration": {"frames": 3}, "cameras": [1, 9]}"#.into(),
            422,
            "cameras[1]",
            Some("a camera id of the dome, 0..4"),
        ),
        (
            &segments,
            r#"{"name": "two words", "edge": "start"}"#.into(),
            422,
            "name",
            Some(lightstage_api::SEGMENT_NAME_LIMIT),
        ),
        (
            &segments,
            format!(r#"{{"name": "{}", "edge": "start"}}"#, "n".repeat(65)),
            422,
            "name",
            Some(lightstage_api::SEGMENT_NAME_LIMIT),
        ),
        (
            &segments,
            r#"{"name": "x", "edge": "middle"}"#.into(),
            422,
            "edge",
            None,
        ),
        (
            &segments,
            r#"{"name": "x", "edge": "start", "at": 3}"#.into(),
            422,
            "at",
            None,
        ),
    ];
    for (path, body, status, field, limit) in cases {
        let error = api_error(&server.post(path, body), *status, "invalid");
        assert_eq!(error["field"], *field, "{body}: {error}");
        // The message says its field once (issue 27).
        let message = error["message"].as_str().unwrap_or_default();
        if *field != "(body)" {
            assert_eq!(message.matches(*field).count(), 1, "{body}: {error}");
        }
        match limit {
            Some(limit) => assert_eq!(error["limit"], *limit, "{body}: {error}"),
            None => assert!(error["limit"].is_string(), "{body}: {error}"),
        }
    }
    // The unknown-field answer lists the known ones.
    let error = server
        .post(
            sessions,
            r#"{"pattern": {"kind": "olat"}, "duration": {"frames": 3}, "fsp": 90}"#,
        )
        .json();
    assert!(
        error["limit"].as_str().unwrap().contains("`fps`"),
        "{error}"
    );
    assert_eq!(service.take_count(), 1);
    assert!(service.marks().is_empty());

    // Path values.
    let error = api_error(&server.get("/api/v1/takes/..%2Fetc"), 400, "invalid");
    assert_eq!(error["field"], "take_id");
    api_error(&server.get("/api/v1/takes/take-9999"), 404, "not_found");
    api_error(
        &server.post("/api/v1/takes/take-9999/stop", ""),
        404,
        "not_found",
    );
    let error = api_error(
        &server.get("/api/v1/cameras/one/preview.png"),
        400,
        "invalid",
    );
    assert_eq!(error["field"], "camera_id");
    let error = api_error(
        &server.get("/api/v1/cameras/1/preview.png?max_width=0"),
        400,
        "invalid",
    );
    assert_eq!(
        (error["field"].clone(), error["limit"].clone()),
        (json!("max_width"), json!("an integer in [1, 1024]"))
    );
    // Unknown routes and methods answer with an ApiError too.
    api_error(&server.get("/api/v2/health"), 404, "not_found");
    api_error(
        &request(server.addr, "DELETE", "/api/v1/health", &[], None),
        405,
        "method_not_allowed",
    );

    // A good mark goes through.
    let r = server.post(&segments, r#"{"name": "sentence-12", "edge": "start"}"#);
    assert_eq!(r.status, 204, "{}", r.text());
    assert_eq!(service.marks().len(), 1);
}

#[test]
fn sse_frames_each_message_as_its_kind_and_json() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let take = create(&server, 6);
    let mut events = EventStream::open(server.addr);
    assert!(
        events
            .headers
            .iter()
            .any(|(n, v)| n.eq_ignore_ascii_case("content-type") && v == "text/event-stream")
    );
    assert_eq!(
        server
            .post(&format!("/api/v1/takes/{take}/start"), "")
            .status,
        200
    );
    let segments = format!("/api/v1/takes/{take}/segments");
    assert_eq!(
        server
            .post(&segments, r#"{"name": "expressions", "edge": "start"}"#)
            .status,
        204
    );
    assert!(service.advance(6));

    let mut kinds = Vec::new();
    loop {
        let message = events.next_event();
        // Exactly an `event:` line and a `data:` line.
        assert_eq!(message.lines.len(), 2, "{message:?}");
        let kind = message.field("event").unwrap().to_owned();
        let data: Value = serde_json::from_str(message.field("data").unwrap()).unwrap();
        assert_eq!(
            data["event"],
            kind.as_str(),
            "the tag and the SSE event differ"
        );
        let parsed: ProgressEvent = serde_json::from_value(data).unwrap();
        kinds.push(kind);
        if let ProgressEvent::State { state, .. } = parsed
            && state.is_final()
        {
            assert_eq!(state, lightstage_schemas::TakeState::Complete);
            break;
        }
    }
    assert_eq!(kinds, ["state", "state", "segment", "progress", "state"]);
}

#[test]
fn sse_keeps_the_connection_alive_with_comments() {
    let server = Server::start_with(FakeService::new(Pace::Manual), |c| c.sse_keep_alive_ms = 20);
    let mut events = EventStream::open(server.addr);
    let message = events.next();
    assert!(message.is_comment(), "{message:?}");
    // And the stream still carries events after it.
    let take = create(&server, 3);
    assert_eq!(
        server
            .post(&format!("/api/v1/takes/{take}/start"), "")
            .status,
        200
    );
    assert_eq!(events.next_event().field("event"), Some("state"));
}

fn decode_png(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn preview_is_a_demosaiced_png_of_the_asked_width() {
    let server = Server::start(FakeService::new(Pace::Manual));
    let expected = PREVIEW_RGB.map(|v| v as u8);
    for (query, size) in [
        ("?max_width=32", (32, 24)),
        ("?max_width=1000", (64, 48)),
        ("", (64, 48)),
    ] {
        let r = server.get(&format!("/api/v1/cameras/1/preview.png{query}"));
        assert_eq!(r.status, 200, "{}", r.text());
        assert_eq!(r.header("content-type"), Some("image/png"));
        let (w, h, pixels) = decode_png(&r.body);
        assert_eq!((w, h), size, "{query}");
        assert!(
            pixels.chunks(3).all(|p| p == expected),
            "{query}: colours changed"
        );
    }
    api_error(
        &server.get(&format!("/api/v1/cameras/{CAMERAS}/preview.png")),
        404,
        "not_found",
    );
    let error = api_error(
        &server.get(&format!("/api/v1/cameras/{SILENT_CAMERA}/preview.png")),
        503,
        "device",
    );
    assert_eq!(error["field"], format!("camera {SILENT_CAMERA}"));
}

/// The text format's grammar, strictly enough for what we emit: every
/// sample preceded by its HELP and TYPE, names valid, values floats.
fn parse_prometheus(text: &str) -> Vec<(String, String, f64)> {
    let valid = |name: &str| {
        let mut bytes = name.bytes();
        bytes
            .next()
            .is_some_and(|b| b.is_ascii_alphabetic() || b == b'_' || b == b':')
            && bytes.all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b':')
    };
    let mut help = BTreeSet::new();
    let mut types = std::collections::BTreeMap::new();
    let mut samples = Vec::new();
    assert!(text.ends_with('\n'));
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# HELP ") {
            let name = rest.split(' ').next().unwrap();
            assert!(valid(name) && help.insert(name.to_owned()), "{line}");
        } else if let Some(rest) = line.strip_prefix("# TYPE ") {
            let (name, kind) = rest.split_once(' ').unwrap();
            assert!(["counter", "gauge"].contains(&kind), "{line}");
            assert!(
                types.insert(name.to_owned(), kind.to_owned()).is_none(),
                "{line}"
            );
        } else {
            let (name, value) = line.split_once(' ').unwrap();
            assert!(valid(name) && name.starts_with("lightstage_"), "{line}");
            assert!(help.contains(name), "no HELP before {line}");
            let value: f64 = match value {
                "+Inf" => f64::INFINITY,
                "-Inf" => f64::NEG_INFINITY,
                v => v.parse().unwrap_or_else(|_| panic!("{line}")),
            };
            samples.push((name.to_owned(), types[name].clone(), value));
        }
    }
    samples
}

#[test]
fn metrics_are_prometheus_text() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let take = create(&server, 9);
    assert_eq!(
        server
            .post(&format!("/api/v1/takes/{take}/start"), "")
            .status,
        200
    );
    assert!(service.advance(9));
    for path in ["/metrics", "/api/v1/metrics"] {
        let r = server.get(path);
        assert_eq!(r.status, 200);
        assert_eq!(
            r.header("content-type"),
            Some("text/plain; version=0.0.4; charset=utf-8")
        );
        let samples = parse_prometheus(&r.text());
        let find = |name: &str| samples.iter().find(|s| s.0 == name).cloned().unwrap();
        assert_eq!(
            find("lightstage_frames_captured_total"),
            (
                "lightstage_frames_captured_total".into(),
                "counter".into(),
                18.0
            )
        );
        assert_eq!(find("lightstage_fps_achieved").2, 89.75);
        assert_eq!(find("lightstage_takes_total").2, 1.0);
    }
}

fn resolve<'a>(doc: &'a Value, reference: &str) -> &'a Value {
    let pointer = reference.strip_prefix('#').unwrap();
    doc.pointer(pointer)
        .unwrap_or_else(|| panic!("{reference} does not resolve"))
}

fn each_ref(value: &Value, f: &mut impl FnMut(&str)) {
    match value {
        Value::Object(map) => {
            if let Some(Value::String(r)) = map.get("$ref") {
                f(r);
            }
            map.values().for_each(|v| each_ref(v, f));
        }
        Value::Array(items) => items.iter().for_each(|v| each_ref(v, f)),
        _ => {}
    }
}

#[test]
fn openapi_is_3_1_and_documents_every_served_route() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let r = server.get("/api/v1/openapi.json");
    assert_eq!(r.header("content-type"), Some("application/json"));
    let doc = r.json();
    assert!(
        doc["openapi"].as_str().unwrap().starts_with("3.1."),
        "{}",
        doc["openapi"]
    );
    let paths = doc["paths"].as_object().unwrap();
    let mut documented = 0;
    for (path, item) in paths {
        for (method, op) in item.as_object().unwrap() {
            documented += 1;
            let route = ROUTES
                .iter()
                .find(|r| r.path == path && r.method.eq_ignore_ascii_case(method))
                .unwrap_or_else(|| panic!("{method} {path} is documented but not in ROUTES"));
            let responses = op["responses"].as_object().unwrap();
            assert!(
                responses.contains_key(&route.status.to_string()),
                "{method} {path}"
            );
            for status in route.errors {
                let schema =
                    &responses[&status.to_string()]["content"]["application/json"]["schema"];
                assert_eq!(
                    schema["$ref"], "#/components/schemas/ApiError",
                    "{method} {path} {status}"
                );
            }
            assert_eq!(
                op.get("security").is_some(),
                route.needs_token(),
                "{method} {path}"
            );
            for status in route.auth_errors() {
                assert!(
                    responses.contains_key(&status.to_string()),
                    "{method} {path} {status}"
                );
            }
            if let Some(name) = route.request {
                let schema = &op["requestBody"]["content"]["application/json"]["schema"];
                assert_eq!(schema["$ref"], format!("#/components/schemas/{name}"));
                assert!(
                    responses.contains_key("413") && responses.contains_key("422"),
                    "{method} {path}"
                );
            }
            for param in path
                .split('/')
                .filter_map(|s| s.strip_prefix('{')?.strip_suffix('}'))
            {
                let params = op["parameters"].as_array().unwrap();
                assert!(
                    params
                        .iter()
                        .any(|p| p["name"] == param && p["in"] == "path"),
                    "{path}: {param}"
                );
            }
        }
    }
    assert_eq!(documented, ROUTES.len());
    let mut refs = 0;
    each_ref(&doc, &mut |r| {
        refs += 1;
        resolve(&doc, r);
    });
    assert!(refs > 20, "{refs}");
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    // The component schemas are JSON Schema 2020-12: SessionConfig refuses
    // unknown fields, as the server does.
    assert_eq!(
        doc["components"]["schemas"]["SessionConfig"]["additionalProperties"],
        false
    );

    // Every documented route is served (the fallback says "no route").
    let take = create(&server, 30);
    for route in ROUTES {
        if route.path == "/api/v1/events" {
            continue; // a stream; served in the SSE tests
        }
        let path = concrete(route.path, &take);
        let r = match route.method {
            "POST" => server.post(&path, r#"{"name": "x", "edge": "start"}"#),
            _ => server.get(&path),
        };
        assert!(
            !(r.status == 404 && r.text().contains("no route")),
            "{} {path} is documented but not served",
            route.method
        );
        assert_ne!(r.status, 405, "{} {path}", route.method);
    }
}

#[test]
fn shutdown_ends_open_event_streams() {
    let server = Server::start(FakeService::new(Pace::Manual));
    let _events = EventStream::open(server.addr);
    // Dropping the server joins its thread, which returns only once
    // serve() has returned despite the open stream.
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        drop(server);
        let _ = done_tx.send(());
    });
    done_rx
        .recv_timeout(Duration::from_secs(60))
        .expect("serve() did not return while an event stream was open");
}

fn run_session_script(server: &Server, token: &str) -> (Option<i32>, String, String) {
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/session_script.py");
    let output = std::process::Command::new("python3")
        .arg(script)
        .env("LIGHTSTAGE_URL", server.url())
        .env("LIGHTSTAGE_TOKEN", token)
        .env("LIGHTSTAGE_SECONDS", "2")
        .env("LIGHTSTAGE_CAMERAS", "0,1,2")
        .output()
        .expect("python3 runs");
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// Frames at 90 fps are paced 5 ms apart: fast, but slow enough that each
/// mark lands while the take runs.
const SCRIPT_PACE: Pace = Pace::RealTime {
    frame_interval: Duration::from_millis(5),
};

#[test]
fn session_script_completes_a_take_and_marks_its_segments() {
    let service = FakeService::new(SCRIPT_PACE);
    let server = Server::start(service.clone());
    let (code, stdout, stderr) = run_session_script(&server, TOKEN);
    assert_eq!(code, Some(0), "stdout:\n{stdout}\nstderr:\n{stderr}");
    let summary: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(summary["state"], "complete");
    assert_eq!(summary["frames_planned"], 180);
    assert_eq!(summary["frames_triggered"], 180);
    assert_eq!(summary["cameras"], json!([0, 1, 2]));
    let marks: Vec<String> = service
        .marks()
        .iter()
        .map(|(take, m)| {
            assert_eq!(*take, summary["take_id"]);
            format!("{}:{:?}", m.name, m.edge)
        })
        .collect();
    let expected: Vec<String> = [
        "expressions",
        "sentence-12",
        "range-of-motion",
        "conversation",
    ]
    .iter()
    .flat_map(|n| [format!("{n}:Start"), format!("{n}:End")])
    .collect();
    assert_eq!(marks, expected, "stderr:\n{stderr}");
}

#[test]
fn session_script_fails_unless_the_take_completes() {
    let service = FakeService::new(SCRIPT_PACE);
    service.fail_takes();
    let server = Server::start(service.clone());
    let (code, stdout, stderr) = run_session_script(&server, TOKEN);
    assert_eq!(code, Some(1), "stdout:\n{stdout}\nstderr:\n{stderr}");
    let summary: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(summary["state"], "failed");
    assert!(stderr.contains("led_bus 2: silent"), "{stderr}");

    // A wrong token fails at the first POST, before any take exists.
    let (code, _, stderr) = run_session_script(&server, "wrong-token-0123456789");
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("401"), "{stderr}");
    assert_eq!(service.take_count(), 1);
    // No token at all: refused before any request.
    let (code, _, stderr) = run_session_script(&server, "");
    assert_eq!(code, Some(2), "{stderr}");
}

#[test]
fn a_take_longer_than_the_maximum_is_refused_at_once_naming_duration_and_the_limit() {
    // The service plans with the real planner; before the length check it
    // walked every frame of these takes (days of work) before answering.
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    for duration in [
        json!({"seconds": 1e10}),
        json!({"frames": 1_000_000_000_000u64}),
    ] {
        let body = json!({
            "pattern": {"kind": "group", "k": 5},
            "duration": duration,
            "photosensitivity_acknowledged": true,
        })
        .to_string();
        // A hang guard, not a performance bound.
        let (tx, rx) = std::sync::mpsc::channel();
        let addr = server.addr;
        std::thread::spawn(move || {
            let auth = format!("Bearer {TOKEN}");
            let headers = [
                ("Authorization", auth.as_str()),
                ("Content-Type", "application/json"),
            ];
            let _ = tx.send(request(
                addr,
                "POST",
                "/api/v1/sessions",
                &headers,
                Some(body.as_bytes()),
            ));
        });
        let r = rx
            .recv_timeout(Duration::from_secs(5))
            .expect("an answer within the hang guard");
        let error = api_error(&r, 422, "invalid");
        assert_eq!(error["field"], "duration", "{error}");
        let limit = error["limit"].as_str().unwrap();
        assert!(
            limit.contains("max_take_ns = 86400000000000 ns (24 h)"),
            "{error}"
        );
    }
    let takes = server.get("/api/v1/takes").json();
    assert!(takes.as_array().unwrap().is_empty(), "{takes}");
}

fn set_cookie(r: &support::Response) -> String {
    r.header("set-cookie").expect("a Set-Cookie").to_owned()
}

/// `name=value` of a `Set-Cookie`, as a browser sends it back.
fn cookie_pair(set_cookie: &str) -> String {
    set_cookie.split(';').next().unwrap().to_owned()
}

/// `POST /api/v1/auth` names the token and sets a session cookie that a
/// browser's `EventSource` sends: it authorizes reads and the event
/// stream, and never a mutating call.
#[test]
fn the_login_cookie_authorizes_reads_and_events_and_never_a_post() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    api_error(
        &request(server.addr, "POST", "/api/v1/auth", &[], None),
        401,
        "unauthorized",
    );
    let wrong = [("Authorization", "Bearer wrong-token-0123456789abc")];
    api_error(
        &request(server.addr, "POST", "/api/v1/auth", &wrong, None),
        401,
        "unauthorized",
    );

    // An operator's login: its cookie still cannot start anything.
    let bearer = format!("Bearer {}", OPERATOR.1);
    let r = request(
        server.addr,
        "POST",
        "/api/v1/auth",
        &[("Authorization", &bearer)],
        None,
    );
    assert_eq!(r.status, 200, "{}", r.text());
    let body = r.json();
    assert_eq!(
        (body["token"].as_str(), body["scope"].as_str()),
        (Some(OPERATOR.0), Some("operator"))
    );
    assert!(body["expires_unix_ns"].as_u64().unwrap() > 0);
    let set = set_cookie(&r);
    for attribute in ["HttpOnly", "SameSite=Strict", "Path=/", "Max-Age=43200"] {
        assert!(set.contains(attribute), "{set}");
    }
    assert!(!set.contains("Secure"), "not over TLS: {set}");
    assert!(!set.contains(OPERATOR.1), "{set}");
    let cookie = cookie_pair(&set);
    let with_cookie = [("Cookie", cookie.as_str())];

    let r = request(server.addr, "GET", "/api/v1/takes", &with_cookie, None);
    assert_eq!(r.status, 200, "{}", r.text());
    let mut events = EventStream::open_with(server.addr, &with_cookie);
    let take = create(&server, 3);
    for path in [
        "/api/v1/sessions".to_owned(),
        format!("/api/v1/takes/{take}/start"),
        format!("/api/v1/takes/{take}/abort"),
        "/api/v1/auth".to_owned(),
    ] {
        let r = request(
            server.addr,
            "POST",
            &path,
            &with_cookie,
            Some(session(3).as_bytes()),
        );
        let error = api_error(&r, 401, "unauthorized");
        assert!(
            error["message"].as_str().unwrap().contains("cookie"),
            "{path}: {error}"
        );
    }
    assert_eq!(service.take_count(), 1, "a cookie created a session");
    // The stream it opened carries the take's events.
    assert_eq!(
        server
            .post(&format!("/api/v1/takes/{take}/start"), "")
            .status,
        200
    );
    assert_eq!(events.next_event().field("event"), Some("state"));

    // A viewer's cookie reads, and logging out ends it.
    let bearer = format!("Bearer {}", VIEWER.1);
    let r = request(
        server.addr,
        "POST",
        "/api/v1/auth",
        &[("Authorization", &bearer)],
        None,
    );
    let viewer_cookie = cookie_pair(&set_cookie(&r));
    let viewer = [("Cookie", viewer_cookie.as_str())];
    assert_eq!(
        request(server.addr, "GET", "/api/v1/health", &viewer, None).status,
        200
    );
    let r = request(
        server.addr,
        "POST",
        "/api/v1/logout",
        &[("Authorization", &bearer), ("Cookie", &viewer_cookie)],
        None,
    );
    assert_eq!(r.status, 204, "{}", r.text());
    assert!(set_cookie(&r).contains("Max-Age=0"));
    let r = request(server.addr, "GET", "/api/v1/health", &viewer, None);
    let error = api_error(&r, 401, "unauthorized");
    assert!(
        error["message"].as_str().unwrap().contains("log in again"),
        "{error}"
    );
    // A made-up cookie is no session either.
    let forged = [("Cookie", "lightstage_session=00ff")];
    api_error(
        &request(server.addr, "GET", "/api/v1/takes", &forged, None),
        401,
        "unauthorized",
    );
}

#[test]
fn over_tls_the_cookie_is_secure() {
    let server = Server::start_with(FakeService::new(Pace::Manual), |c| c.secure_cookies = true);
    let r = server.post("/api/v1/auth", "");
    assert_eq!(r.status, 200, "{}", r.text());
    assert!(set_cookie(&r).ends_with("; Secure"), "{}", set_cookie(&r));
}

/// 25 wrong tokens from one address: 401 for the first 20, then 429 with
/// `Retry-After`, even for the right token; another address still gets in.
#[test]
fn the_21st_wrong_token_from_an_address_is_429_and_another_address_is_not_blocked() {
    let server = Server::start(FakeService::new(Pace::Manual));
    let (one, two) = ("127.0.0.1".parse().unwrap(), "127.0.0.2".parse().unwrap());
    let wrong = [("Authorization", "Bearer wrong-token-0123456789abc")];
    for attempt in 1..=25 {
        let r = request_from(one, server.addr, "GET", "/api/v1/takes", &wrong);
        if attempt <= 20 {
            api_error(&r, 401, "unauthorized");
        } else {
            let error = api_error(&r, 429, "too_many_requests");
            assert_eq!(error["field"], "Authorization", "{error}");
            let retry: u64 = r.header("retry-after").unwrap().parse().unwrap();
            assert!(
                (1..=60).contains(&retry),
                "attempt {attempt}: Retry-After {retry}"
            );
        }
    }
    let right = format!("Bearer {}", VIEWER.1);
    let right = [("Authorization", right.as_str())];
    assert_eq!(
        request_from(one, server.addr, "GET", "/api/v1/takes", &right).status,
        429
    );
    let r = request_from(two, server.addr, "GET", "/api/v1/takes", &right);
    assert_eq!(r.status, 200, "{}", r.text());
    // Open routes are not behind it.
    assert_eq!(
        request_from(one, server.addr, "GET", "/api/v1/live", &[]).status,
        200
    );
}

fn audit_server(service: std::sync::Arc<FakeService>, dir: &std::path::Path) -> Server {
    let log = lightstage_api::audit::AuditLog::open(
        dir,
        lightstage_api::audit::ROTATE_BYTES,
        lightstage_api::audit::KEEP_ROTATED,
        std::sync::Arc::new(|m| panic!("the audit log failed: {m}")),
    )
    .unwrap();
    Server::start_with(service, |c| c.audit = Some(log))
}

/// Every record of the log, oldest first, through `GET /api/v1/audit`.
fn audit_records(server: &Server) -> Vec<Value> {
    let mut records = Vec::new();
    let mut cursor = String::new();
    loop {
        let page = server.get_as(&format!("/api/v1/audit?limit=3{cursor}"), ADMIN.1);
        assert_eq!(page.status, 200, "{}", page.text());
        let page = page.json();
        assert_eq!(page["skipped_lines"], 0, "{page}");
        records.extend(page["records"].as_array().unwrap().iter().cloned());
        match page["next_cursor"].as_str() {
            Some(next) => cursor = format!("&cursor={next}"),
            None => break,
        }
    }
    records.reverse();
    records
}

/// A session script's run (create, start, eight marks) leaves exactly its
/// requests in the audit log, each with the token's name; reads leave none.
#[test]
fn a_session_script_leaves_exactly_its_requests_in_the_audit_log() {
    let dir = tempfile::tempdir().unwrap();
    let service = FakeService::new(SCRIPT_PACE);
    let server = audit_server(service.clone(), dir.path());
    let (code, stdout, stderr) = run_session_script(&server, OPERATOR.1);
    assert_eq!(code, Some(0), "stdout:\n{stdout}\nstderr:\n{stderr}");
    let take: Value = serde_json::from_str(&stdout).unwrap();
    let take = take["take_id"].as_str().unwrap();
    let got: Vec<(String, String, Option<String>, u64)> = audit_records(&server)
        .iter()
        .map(|r| {
            assert_eq!(r["token"], OPERATOR.0, "{r}");
            assert_eq!(r["scope"], "operator", "{r}");
            assert_eq!(r["peer"], "127.0.0.1", "{r}");
            assert!(r["ts_unix_ns"].as_u64().unwrap() > 0);
            (
                r["method"].as_str().unwrap().to_owned(),
                r["route"].as_str().unwrap().to_owned(),
                r["take_id"].as_str().map(str::to_owned),
                r["status"].as_u64().unwrap(),
            )
        })
        .collect();
    let mut expected = vec![
        (
            "POST".to_owned(),
            "/api/v1/sessions".to_owned(),
            Some(take.to_owned()),
            201,
        ),
        (
            "POST".into(),
            "/api/v1/takes/{take_id}/start".into(),
            Some(take.into()),
            200,
        ),
    ];
    for _ in 0..8 {
        expected.push((
            "POST".into(),
            "/api/v1/takes/{take_id}/segments".into(),
            Some(take.into()),
            204,
        ));
    }
    assert_eq!(got, expected, "stderr:\n{stderr}");
    // A viewer's script is refused at its first POST, and that refusal is
    // recorded too.
    let (code, _, stderr) = run_session_script(&server, VIEWER.1);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("403"), "{stderr}");
    let last = audit_records(&server).pop().unwrap();
    assert_eq!(
        (
            last["token"].as_str(),
            last["status"].as_u64(),
            last["route"].as_str()
        ),
        (Some(VIEWER.0), Some(403), Some("/api/v1/sessions"))
    );
}

/// Refusals are recorded, and no secret is in the log, the answers or the
/// errors, whatever was presented.
#[test]
fn refusals_are_recorded_and_no_secret_is_in_the_log_or_an_answer() {
    let dir = tempfile::tempdir().unwrap();
    let server = audit_server(FakeService::new(Pace::Manual), dir.path());
    let take = create(&server, 3);
    let guess = "Bearer guessed-token-0123456789abcdef";
    let mut answers = String::new();
    for headers in [
        vec![("Authorization", guess)],
        vec![("Authorization", "Basic dXNlcjpwYXNz")],
        vec![],
    ] {
        let r = request(
            server.addr,
            "POST",
            &format!("/api/v1/takes/{take}/start"),
            &headers,
            None,
        );
        assert_eq!(r.status, 401);
        answers.push_str(&format!("{:?}{}", r.headers, r.text()));
    }
    let viewer = format!("Bearer {}", VIEWER.1);
    let r = request(
        server.addr,
        "POST",
        &format!("/api/v1/takes/{take}/start"),
        &[("Authorization", &viewer)],
        None,
    );
    assert_eq!(r.status, 403);
    answers.push_str(&format!("{:?}{}", r.headers, r.text()));
    let r = server.get_as("/api/v1/audit", ADMIN.1);
    answers.push_str(&r.text());
    let records = audit_records(&server);
    let statuses: Vec<(Option<&str>, u64)> = records
        .iter()
        .map(|r| (r["token"].as_str(), r["status"].as_u64().unwrap()))
        .collect();
    assert_eq!(
        statuses,
        [
            (Some("default"), 201),
            (None, 401),
            (None, 401),
            (None, 401),
            (Some(VIEWER.0), 403)
        ]
    );
    assert_eq!(records[4]["take_id"], take.as_str());
    let log = std::fs::read_to_string(dir.path().join("audit.jsonl")).unwrap();
    for secret in [
        TOKEN,
        VIEWER.1,
        OPERATOR.1,
        ADMIN.1,
        "guessed-token-0123456789abcdef",
        "dXNlcjpwYXNz",
    ] {
        assert!(!log.contains(secret), "the log holds {secret}");
        assert!(!answers.contains(secret), "an answer holds {secret}");
    }
    // Only an admin reads it.
    assert_eq!(server.get_as("/api/v1/audit", OPERATOR.1).status, 403);
    let error = api_error(&server.get("/api/v1/audit?cursor=9"), 400, "invalid");
    assert_eq!(error["field"], "cursor");
}
