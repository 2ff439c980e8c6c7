//! The lightstage daemon's library: the composition root the `lightstage`
//! binary and the hardware-in-the-loop tests share.
//!
//! It wires the capture engine (`lightstage_capture`) to the HTTP API
//! (`lightstage_api`): [`service::DomeService`] implements the API's
//! `CaptureService` over a rig. It also holds the capture node's server
//! ([`node`]), the serve command's runner ([`serve_cmd`]), the daemons'
//! settings ([`settings`]), log lines ([`log`]) and disk retention's
//! passes ([`retention`]). Only the daemon decides when a take is finished.

pub mod log;
pub mod node;
pub mod notify;
pub mod retention;
pub mod serve_cmd;
pub mod service;
pub mod settings;
