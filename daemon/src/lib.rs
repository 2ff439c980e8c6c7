//! The lightstage daemon's library: what the `lightstage` binary and the
//! hardware-in-the-loop tests share.
//!
//! Today it holds the take on disk ([`take`]), the software-timed frame
//! clock ([`frame_clock`]), the boundary between the HTTP API and the
//! capture pipeline ([`service`]), the HTTP API ([`api`]), the serve
//! command's runner ([`serve_cmd`]). Only
//! the daemon decides when a take is finished. [`doctor`] checks a host
//! against what a dome and a planned take need.

pub mod api;
pub mod doctor;
pub mod frame_clock;
pub mod log;
pub mod node;
pub mod serve_cmd;
pub mod service;
pub mod settings;
/// The take on disk lives in its own crate so the dataset tools read it too.
pub use lightstage_take as take;
pub mod capture;
