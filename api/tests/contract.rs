//! The HTTP API's own contract, over a real socket, against the in-test
//! service of `support` (the pipeline's HIL tests are elsewhere).

mod support;

use std::collections::BTreeSet;
use std::time::Duration;

use lightstage_api::openapi::ROUTES;
use lightstage_schemas::ProgressEvent;
use serde_json::{Value, json};
use support::{
    CAMERAS, EventStream, FakeService, PREVIEW_RGB, Pace, SILENT_CAMERA, Server, TOKEN, api_error,
    request,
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
    assert_eq!(posts.len(), 6);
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

#[test]
fn gets_are_open() {
    let server = Server::start(FakeService::new(Pace::Manual));
    for path in [
        "/api/v1/health",
        "/api/v1/takes",
        "/api/v1/openapi.json",
        "/metrics",
    ] {
        assert_eq!(server.get(path).status, 200, "{path}");
    }
    let health = server.get("/api/v1/health").json();
    assert_eq!(health["cameras"], CAMERAS);
    assert_eq!(health["active_take"], Value::Null);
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
            if route.needs_token() {
                assert!(responses.contains_key("401"), "{method} {path}");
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

/// `POST /api/v1/auth` answers whether the token is right and does
/// nothing else: the console's login.
#[test]
fn the_auth_check_says_whether_the_token_is_right_and_nothing_else() {
    let service = FakeService::new(Pace::Manual);
    let server = Server::start(service.clone());
    let missing = request(server.addr, "POST", "/api/v1/auth", &[], None);
    api_error(&missing, 401, "unauthorized");
    let wrong = request(
        server.addr,
        "POST",
        "/api/v1/auth",
        &[("Authorization", "Bearer wrong-token-0123456789abc")],
        None,
    );
    api_error(&wrong, 401, "unauthorized");
    let right = server.post("/api/v1/auth", "");
    assert_eq!(right.status, 204, "{}", right.text());
    assert!(right.body.is_empty());
    assert_eq!(service.take_count(), 0, "the check created nothing");
}
