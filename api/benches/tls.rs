//! HTTPS against plain HTTP on loopback, same run (docs/security.md,
//! "What TLS costs"): requests per second of `GET /api/v1/takes/{id}`
//! from 8 concurrent clients with keep-alive, and the time to the first
//! byte of a preview on a new connection (TCP and TLS handshakes
//! included) and on a kept-alive one.
//!
//! One process serves the API over the in-test service on two listeners
//! (plain and TLS, the same router); the clients are ureq, the TLS ones
//! through the node links' pinned agent (`lightstage_take::tls`), so both
//! ends' TLS costs fall on this machine's cores. Rounds alternate plain
//! and TLS; the figures are medians over the rounds with min and max.
//! Every request carries the bearer token (reads need one once scoped
//! tokens land; today's token is admin).
//!
//! `cargo bench -p lightstage-api --bench tls` (`-- --quick`: one short
//! round). The last line, `BENCH_JSON {...}`, is for `docs/regen-figures.sh`.

#[path = "../tests/support/mod.rs"]
mod support;

use std::net::SocketAddr;
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use lightstage_api::{ApiConfig, Token};

const CLIENTS: usize = 8;

struct Setup {
    rounds: usize,
    requests_per_client: usize,
    preview_samples: usize,
}

/// Both listeners on one runtime, until the process ends.
fn start(config: ApiConfig, tls: lightstage_api::tls::ServerTls) -> (SocketAddr, SocketAddr) {
    let service = support::FakeService::new(support::Pace::Manual);
    let router = lightstage_api::router(service, config);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .expect("a runtime");
        runtime.block_on(async move {
            let plain = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            let secure = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            tx.send((plain.local_addr().unwrap(), secure.local_addr().unwrap()))
                .unwrap();
            let secure = lightstage_api::tls::ApiListener::tls(secure, &tls);
            let never = std::future::pending::<()>;
            let a = lightstage_api::serve(plain, router.clone(), never());
            let b = lightstage_api::serve(secure, router, never());
            let _ = tokio::join!(a, b);
        });
    });
    rx.recv().expect("the server starts")
}

/// A self-signed certificate for 127.0.0.1, as PEM files in `dir`, and
/// the SHA-256 its clients pin.
fn certificate(dir: &std::path::Path) -> (lightstage_api::tls::ServerTls, [u8; 32]) {
    use base64::Engine;
    let mut params = rcgen::CertificateParams::new(vec!["localhost".to_owned()]).unwrap();
    params
        .subject_alt_names
        .push(rcgen::SanType::IpAddress([127, 0, 0, 1].into()));
    let key = rcgen::KeyPair::generate_for(&rcgen::PKCS_ECDSA_P256_SHA256).unwrap();
    let cert = params.self_signed(&key).unwrap();
    let pem = |label: &str, der: &[u8]| {
        let b64 = base64::engine::general_purpose::STANDARD.encode(der);
        let lines: Vec<&str> = b64
            .as_bytes()
            .chunks(64)
            .map(|c| std::str::from_utf8(c).unwrap())
            .collect();
        format!(
            "-----BEGIN {label}-----\n{}\n-----END {label}-----\n",
            lines.join("\n")
        )
    };
    std::fs::write(dir.join("cert.pem"), pem("CERTIFICATE", cert.der())).unwrap();
    std::fs::write(
        dir.join("key.pem"),
        pem("PRIVATE KEY", &key.serialize_der()),
    )
    .unwrap();
    let tls = lightstage_api::tls::load(&dir.join("cert.pem"), &dir.join("key.pem")).unwrap();
    (tls, lightstage_take::tls::cert_sha256(cert.der()))
}

/// A client: plain, or TLS accepting only `pin`. One connection, kept.
fn agent(pin: Option<[u8; 32]>) -> ureq::Agent {
    let config = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build();
    match pin {
        Some(pin) => lightstage_take::tls::pinned_agent("bench", pin, config).unwrap(),
        None => config.new_agent(),
    }
}

fn get(agent: &ureq::Agent, url: &str) -> usize {
    use std::io::Read;
    let auth = format!("Bearer {}", support::TOKEN);
    let mut r = agent
        .get(url)
        .header("Authorization", &auth)
        .call()
        .expect("an answer");
    assert_eq!(r.status(), 200, "{url}");
    let mut body = Vec::new();
    r.body_mut().as_reader().read_to_end(&mut body).unwrap();
    body.len()
}

/// Requests per second of `url` from [`CLIENTS`] threads, each on its own
/// kept-alive connection (connected and warmed before the clock starts).
fn requests_per_s(url: &str, pin: Option<[u8; 32]>, per_client: usize) -> f64 {
    let start = Arc::new(Barrier::new(CLIENTS + 1));
    let threads: Vec<_> = (0..CLIENTS)
        .map(|_| {
            let (url, start) = (url.to_owned(), Arc::clone(&start));
            std::thread::spawn(move || {
                let agent = agent(pin);
                for _ in 0..10 {
                    get(&agent, &url);
                }
                start.wait();
                for _ in 0..per_client {
                    std::hint::black_box(get(&agent, &url));
                }
            })
        })
        .collect();
    start.wait();
    let t = Instant::now();
    for t in threads {
        t.join().expect("a client thread");
    }
    (CLIENTS * per_client) as f64 / t.elapsed().as_secs_f64()
}

/// Milliseconds until a preview's answer head arrives: on a new agent
/// (new connection, handshakes included) or on `warm`.
fn preview_ttfb_ms(url: &str, pin: Option<[u8; 32]>, warm: Option<&ureq::Agent>) -> f64 {
    let fresh;
    let agent = match warm {
        Some(a) => a,
        None => {
            fresh = agent(pin);
            &fresh
        }
    };
    let auth = format!("Bearer {}", support::TOKEN);
    let t = Instant::now();
    let mut r = agent
        .get(url)
        .header("Authorization", &auth)
        .call()
        .expect("a preview");
    let ms = t.elapsed().as_secs_f64() * 1e3;
    assert_eq!(r.status(), 200, "{url}");
    let _ = r.body_mut().read_to_vec();
    ms
}

/// Median, min and max.
fn stats(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[0], v[v.len() - 1])
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let setup = if quick {
        Setup {
            rounds: 1,
            requests_per_client: 200,
            preview_samples: 3,
        }
    } else {
        Setup {
            rounds: 5,
            requests_per_client: 2_000,
            preview_samples: 15,
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let (tls, pin) = certificate(dir.path());
    let mut config = ApiConfig::new(Token::new(support::TOKEN).unwrap());
    // Previews are rate-limited to 20 a second by default; the bench asks
    // for fewer than this a second, so none is refused.
    config.previews_per_s = 1000;
    let (plain, secure) = start(config, tls);

    let body = r#"{"pattern":{"kind":"group","k":5},"duration":{"frames":30},"cameras":[0,1],"photosensitivity_acknowledged":true}"#;
    let auth = format!("Bearer {}", support::TOKEN);
    let r = support::request(
        plain,
        "POST",
        "/api/v1/sessions",
        &[
            ("Authorization", &auth),
            ("Content-Type", "application/json"),
        ],
        Some(body.as_bytes()),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    let take_id = r.json()["take_id"].as_str().unwrap().to_owned();
    let take = |addr: SocketAddr, scheme: &str| format!("{scheme}://{addr}/api/v1/takes/{take_id}");
    let preview = |addr: SocketAddr, scheme: &str| {
        format!("{scheme}://{addr}/api/v1/cameras/0/preview.png?max_width=64")
    };

    let (mut plain_rps, mut tls_rps, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..setup.rounds {
        let p = requests_per_s(&take(plain, "http"), None, setup.requests_per_client);
        let s = requests_per_s(&take(secure, "https"), Some(pin), setup.requests_per_client);
        plain_rps.push(p);
        tls_rps.push(s);
        ratios.push(s / p);
    }
    let (mut cold_plain, mut cold_tls, mut warm_plain, mut warm_tls) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (kept_plain, kept_tls) = (agent(None), agent(Some(pin)));
    let (pp, ps) = (preview(plain, "http"), preview(secure, "https"));
    preview_ttfb_ms(&pp, None, Some(&kept_plain));
    preview_ttfb_ms(&ps, Some(pin), Some(&kept_tls));
    for _ in 0..setup.preview_samples {
        cold_plain.push(preview_ttfb_ms(&pp, None, None));
        cold_tls.push(preview_ttfb_ms(&ps, Some(pin), None));
        warm_plain.push(preview_ttfb_ms(&pp, None, Some(&kept_plain)));
        warm_tls.push(preview_ttfb_ms(&ps, Some(pin), Some(&kept_tls)));
        // The previews' own rate limit counts a second at a time.
        std::thread::sleep(Duration::from_millis(20));
    }

    let (p, p_lo, p_hi) = stats(plain_rps);
    let (s, s_lo, s_hi) = stats(tls_rps);
    let (r, r_lo, r_hi) = stats(ratios);
    let (cp, cp_lo, cp_hi) = stats(cold_plain);
    let (ct, ct_lo, ct_hi) = stats(cold_tls);
    let (wp, wp_lo, wp_hi) = stats(warm_plain);
    let (wt, wt_lo, wt_hi) = stats(warm_tls);
    let n = CLIENTS * setup.requests_per_client;
    println!(
        "GET /api/v1/takes/{{id}}, {CLIENTS} clients, keep-alive, {n} requests a round, {} rounds:",
        setup.rounds
    );
    println!("  plain HTTP  median {p:.0} req/s (min {p_lo:.0}, max {p_hi:.0})");
    println!("  HTTPS       median {s:.0} req/s (min {s_lo:.0}, max {s_hi:.0})");
    println!(
        "  HTTPS / HTTP median {r:.2}x (rounds {r_lo:.2}x to {r_hi:.2}x; goal at least 0.80x)"
    );
    println!(
        "preview time to first byte, {} samples each:",
        setup.preview_samples
    );
    println!(
        "  new connection: HTTP median {cp:.2} ms ({cp_lo:.2} to {cp_hi:.2}), HTTPS median {ct:.2} ms ({ct_lo:.2} to {ct_hi:.2})"
    );
    println!(
        "  kept-alive:     HTTP median {wp:.2} ms ({wp_lo:.2} to {wp_hi:.2}), HTTPS median {wt:.2} ms ({wt_lo:.2} to {wt_hi:.2})"
    );
    println!(
        "{}",
        lightstage_plot::bench::summary_line(
            "tls",
            &format!(
                "GET /api/v1/takes/{{id}} from {CLIENTS} keep-alive clients on loopback, {n} requests a round, medians of {} rounds; preview TTFB medians of {} samples",
                setup.rounds, setup.preview_samples
            ),
            &[
                ("plain HTTP", p, "req/s"),
                ("HTTPS", s, "req/s"),
                ("HTTPS / HTTP", r, "x"),
                ("preview TTFB, new connection, HTTP", cp, "ms"),
                ("preview TTFB, new connection, HTTPS", ct, "ms"),
                ("preview TTFB, kept-alive, HTTP", wp, "ms"),
                ("preview TTFB, kept-alive, HTTPS", wt, "ms"),
            ],
        )
    );
}
