//! The lightstage daemon's library: what the `lightstage` binary and the
//! hardware-in-the-loop tests share.
//!
//! Today it holds the take on disk ([`take`]), the software-timed frame
//! clock ([`frame_clock`]), the capture pipeline ([`capture`], whose
//! `DomeService` implements `lightstage_api::service::CaptureService`) and
//! the serve command's runner ([`serve_cmd`]). Only
//! the daemon decides when a take is finished. [`doctor`] checks a host
//! against what a dome and a planned take need.

pub mod doctor;
pub mod frame_clock;
pub mod log;
pub mod node;
pub mod serve_cmd;
pub mod settings;
/// The take on disk lives in its own crate so the dataset tools read it too.
pub use lightstage_take as take;
pub mod capture;
