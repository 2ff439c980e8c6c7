//! The LED controller bus over RS-485 (protocol: `docs/protocols/led-bus.md`).
//!
//! Layers: [`protocol`] (pure), [`transport`] (the byte-pipe trait),
//! [`driver`] ([`driver::LedBus`], all the logic), [`rig`] (plan steps to
//! per-bus sparse steps, several buses in parallel) and, behind the `serial`
//! feature, [`serial`] (the `serialport` backend).

pub mod driver;
pub mod protocol;
pub mod rig;
#[cfg(feature = "serial")]
pub mod serial;
pub mod transport;

pub use driver::{BusConfig, BusStats, LedBus, LedError};
pub use rig::{
    BusJob, BusPlan, BusSplitter, RigUpload, SourceJob, StepSource, StreamConfig, VecSteps,
    plan_buses, stream_source, stream_steps,
};
pub use transport::{Transport, TransportError};
