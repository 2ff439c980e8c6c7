//! `lightstage node serve`: a capture node, a daemon that owns a subset of
//! a dome's cameras for a controller (`docs/protocols/node-api.md`).

pub mod server;
