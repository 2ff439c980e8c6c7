//! The operator console (`docs/console.md`): static files embedded in the
//! binary and served at `/` and `/console/<file>`.
//!
//! There is no build step and no CDN: the files under `api/console/` are
//! plain ES modules and CSS, read in by `include_bytes!` at compile time, so
//! the daemon serves the console with no file on disk and no network fetch.
//! Anything not in [`ASSETS`] falls through to the API's 404 `ApiError`.

use axum::Router;
use axum::extract::Path;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

use super::error::Failure;

/// The console may only load what the daemon serves, and never be framed.
/// `img-src blob:` is for thumbnails (object URLs), `data:` for the empty
/// favicon.
pub const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; img-src 'self' blob: data:; \
     style-src 'self'; script-src 'self'; connect-src 'self'; frame-ancestors 'none'";

const HTML: &str = "text/html; charset=utf-8";
const CSS: &str = "text/css; charset=utf-8";
const JS: &str = "text/javascript; charset=utf-8";

/// One embedded file: its name under `/console/`, type and bytes.
#[derive(Debug, Clone, Copy)]
pub struct Asset {
    pub name: &'static str,
    pub content_type: &'static str,
    pub bytes: &'static [u8],
}

macro_rules! asset {
    ($name:literal, $type:expr) => {
        Asset {
            name: $name,
            content_type: $type,
            bytes: include_bytes!(concat!("../console/", $name)),
        }
    };
}

/// Every file of the console; `index.html` is also served at `/`.
pub const ASSETS: &[Asset] = &[
    asset!("index.html", HTML),
    asset!("style.css", CSS),
    asset!("app.js", JS),
    asset!("api.js", JS),
    asset!("login.js", JS),
    asset!("session.js", JS),
    asset!("progress.js", JS),
    asset!("dome.js", JS),
    asset!("cameras.js", JS),
    asset!("status.js", JS),
    asset!("format.js", JS),
    asset!("state.js", JS),
];

/// The console's paths: open to anyone, as the page must load before its
/// login (`openapi::access_of` reads this list). What they serve is the
/// embedded files only, never data.
pub const PATHS: &[&str] = &["/", "/console/{file}"];

/// The console's routes; merged into the API's.
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route(PATHS[0], get(index))
        .route(PATHS[1], get(file))
}

/// The asset called `name`, if the console has one.
pub fn find(name: &str) -> Option<&'static Asset> {
    ASSETS.iter().find(|asset| asset.name == name)
}

async fn index() -> Response {
    match find("index.html") {
        Some(asset) => serve(asset),
        None => not_found("/"),
    }
}

async fn file(Path(name): Path<String>) -> Response {
    match find(&name) {
        Some(asset) => serve(asset),
        None => not_found(&format!("/console/{name}")),
    }
}

fn serve(asset: &Asset) -> Response {
    (
        [
            (header::CONTENT_TYPE, asset.content_type),
            // The files change only with the binary; no-cache makes the
            // browser revalidate, so an upgraded daemon is never mixed
            // with an old console.
            (header::CACHE_CONTROL, "no-cache"),
            (header::CONTENT_SECURITY_POLICY, CONTENT_SECURITY_POLICY),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        ],
        asset.bytes,
    )
        .into_response()
}

fn not_found(path: &str) -> Response {
    Failure::new(
        StatusCode::NOT_FOUND,
        "not_found",
        format!("the console has no file {path}; see /api/v1/openapi.json for the API"),
    )
    .into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    // The handlers are called directly; `daemon/tests/console_browser.rs`
    // goes through the daemon's router and socket.
    async fn get_file(name: &str) -> Response {
        file(Path(name.to_owned())).await
    }

    fn header_of(response: &Response, name: header::HeaderName) -> &str {
        response.headers()[name].to_str().unwrap()
    }

    async fn body_of(response: Response) -> Vec<u8> {
        axum::body::to_bytes(response.into_body(), 1 << 20)
            .await
            .unwrap()
            .to_vec()
    }

    #[tokio::test]
    async fn every_asset_is_served_with_its_type_and_headers() {
        for asset in ASSETS {
            let response = get_file(asset.name).await;
            assert_eq!(response.status(), StatusCode::OK, "{}", asset.name);
            let expected = match asset.name.rsplit_once('.').map(|(_, ext)| ext) {
                Some("js") => "text/javascript; charset=utf-8",
                Some("css") => "text/css; charset=utf-8",
                Some("html") => "text/html; charset=utf-8",
                other => panic!("{}: no type for {other:?}", asset.name),
            };
            assert_eq!(header_of(&response, header::CONTENT_TYPE), expected);
            assert_eq!(header_of(&response, header::CACHE_CONTROL), "no-cache");
            assert_eq!(
                header_of(&response, header::CONTENT_SECURITY_POLICY),
                CONTENT_SECURITY_POLICY
            );
            assert_eq!(
                header_of(&response, header::X_CONTENT_TYPE_OPTIONS),
                "nosniff"
            );
            assert!(!asset.bytes.is_empty(), "{} is empty", asset.name);
            assert_eq!(body_of(response).await, asset.bytes, "{}", asset.name);
        }
    }

    #[tokio::test]
    async fn root_is_the_index_page() {
        let response = index().await;
        assert_eq!(response.status(), StatusCode::OK);
        assert_eq!(
            header_of(&response, header::CONTENT_TYPE),
            "text/html; charset=utf-8"
        );
        let body = String::from_utf8(body_of(response).await).unwrap();
        assert!(body.starts_with("<!doctype html>"), "{body:.80}");
        assert!(body.contains(r#"src="/console/app.js""#));
    }

    #[test]
    fn every_module_a_module_imports_is_embedded() {
        // A module missing from ASSETS would be a 404 only a browser sees.
        let mut imports = 0;
        for asset in ASSETS {
            let text = std::str::from_utf8(asset.bytes).unwrap();
            for (i, _) in text.match_indices("from \"./") {
                let rest = &text[i + "from \"./".len()..];
                let name = &rest[..rest.find('"').unwrap()];
                assert!(find(name).is_some(), "{} imports {name}", asset.name);
                imports += 1;
            }
        }
        assert!(imports >= ASSETS.len() - 3, "only {imports} imports found");
    }

    #[tokio::test]
    async fn an_unknown_file_is_a_404_api_error() {
        for name in ["nope.js", "..", "index.htm"] {
            let response = get_file(name).await;
            assert_eq!(response.status(), StatusCode::NOT_FOUND);
            assert_eq!(
                header_of(&response, header::CONTENT_TYPE),
                "application/json"
            );
            let body: lightstage_schemas::ApiError =
                serde_json::from_slice(&body_of(response).await).unwrap();
            assert_eq!(body.error, "not_found");
            assert!(body.message.contains(name), "{}", body.message);
        }
    }
}
