//! The lightstage daemon's library: what the `lightstage` binary and the
//! hardware-in-the-loop tests share.
//!
//! Today it holds the take on disk ([`take`]) and the software-timed frame
//! clock ([`frame_clock`]); the capture pipeline and the
//! HTTP API (issue 6) are not built yet. Only the daemon decides when a take
//! is finished.

pub mod api;
pub mod frame_clock;
pub mod service;
/// The take on disk lives in its own crate so the dataset tools read it too.
pub use lightstage_take as take;
