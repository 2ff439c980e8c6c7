//! `serve`'s own part of the API: the token file it generates and serves
//! with, over the API crate's in-test service.

mod api_support;

use api_support::{FakeService, Pace, api_error, request};

#[test]
fn serve_cmd_generates_the_token_file_and_serves_with_it() {
    use std::os::unix::fs::PermissionsExt;
    let data = tempfile::tempdir().unwrap();
    let data_dir = data.path().join("data");
    let service = FakeService::new(Pace::Manual);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let dir = data_dir.clone();
    let served = runtime.spawn(async move {
        lightstage_daemon::serve_cmd::run(service, listener, &dir, None, async {
            let _ = stop_rx.await;
        })
        .await
    });
    // The first answer proves the token is in place (it is loaded before
    // the server accepts).
    let r = request(addr, "POST", "/api/v1/takes/take-0001/stop", &[], None);
    api_error(&r, 401, "unauthorized");
    let path = data_dir.join("token");
    assert_eq!(
        std::fs::metadata(&path).unwrap().permissions().mode() & 0o777,
        0o600
    );
    let token = std::fs::read_to_string(&path).unwrap();
    let auth = format!("Bearer {}", token.trim());
    let r = request(
        addr,
        "POST",
        "/api/v1/takes/take-0001/stop",
        &[("Authorization", &auth)],
        None,
    );
    api_error(&r, 404, "not_found");
    stop_tx.send(()).unwrap();
    runtime.block_on(served).unwrap().unwrap();
}
