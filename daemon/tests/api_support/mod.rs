//! The API crate's test support (`api/tests/support`: the in-test
//! service, the API on a socket, the HTTP client), and `lightstage serve
//! --sim` started as a process for the tests of the binary.

#![allow(dead_code)]

#[path = "../../../api/tests/support/mod.rs"]
mod shared;

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;

pub use shared::*;

/// Starts `lightstage serve --sim --bind 127.0.0.1:0 --data DATA EXTRA...`
/// with `token`, and returns it with the address it listens on. Its log is
/// drained on a thread (echoed to stderr with `echo`, where a failed
/// take's reason is), so it never blocks on a full pipe.
pub fn spawn_serve_sim(
    data: &std::path::Path,
    token: &str,
    extra: &[&str],
    echo: bool,
) -> (std::process::Child, SocketAddr) {
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_lightstage"))
        .args(["serve", "--sim", "--bind", "127.0.0.1:0", "--data"])
        .arg(data)
        .args(extra)
        .env("LIGHTSTAGE_TOKEN", token)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the daemon starts");
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let addr = loop {
        let line = lines
            .next()
            .expect("the daemon logs where it listens")
            .unwrap();
        if let Some(rest) = line.strip_prefix("lightstage: listening on ") {
            break rest.split_whitespace().next().unwrap().parse().unwrap();
        }
    };
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            if echo {
                eprintln!("daemon: {line}");
            }
        }
    });
    (child, addr)
}
