//! The sync / trigger generator over USB HID.
//!
//! - [`protocol`]: the report layouts of `docs/protocols/sync-hid.md`;
//! - [`transport`]: [`HidTransport`], whole reports with a timeout;
//! - [`driver`]: [`SyncGenerator`], commands with acks and retries, trigger
//!   gap counting, the stall watchdog and statistics;
//! - [`clock`]: the device-to-host clock model;
//! - `backend` (feature `hid`): the adapter over `hidapi`.

pub mod clock;
pub mod driver;
pub mod protocol;
pub mod transport;

#[cfg(feature = "hid")]
pub mod backend;

pub use clock::{
    ClockModel, ClockModelOptions, ClockSample, HostClock, ManualClock, MonotonicClock,
};
pub use driver::{DriverOptions, SyncError, SyncGenerator, SyncStats, TriggerEvent};
pub use protocol::{DeviceStatus, InputReport, OutputReport, SyncConfig};
pub use transport::{HidTransport, TransportError};
