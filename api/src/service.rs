//! What the HTTP API asks of the capture pipeline.
//!
//! The API layer (`api`) speaks HTTP and knows nothing of devices; the
//! pipeline (`capture`) implements [`CaptureService`] and knows nothing of
//! HTTP. Every method is cheap and non-blocking: long work (arming, the run)
//! happens on the pipeline's own threads, and its progress arrives through
//! [`CaptureService::subscribe`].

use lightstage_schemas::{
    DomeHealth, DomeLayout, DomeStep, MetricsSnapshot, ProgressEvent, SegmentMark, SessionConfig,
    SessionCreated, StorageStatus, TakeCameras, TakeStatus,
};

/// Why a call was refused. The API maps each to its status code.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServiceError {
    /// 400/422: a field is out of range or inconsistent.
    #[error("{}", lightstage_schemas::name_once(field, message))]
    Invalid {
        field: String,
        limit: Option<String>,
        message: String,
    },
    /// 404.
    #[error("no such {what}: {id}")]
    NotFound { what: &'static str, id: String },
    /// 409: another capture is armed or running, or the take is not in a
    /// state that allows the call.
    #[error("{0}")]
    Conflict(String),
    /// 507: not enough disk for the whole take.
    #[error("{0}")]
    InsufficientStorage(String),
    /// 503: a device is missing or not answering.
    #[error("{}", lightstage_schemas::name_once(device, message))]
    Device { device: String, message: String },
    /// 500.
    #[error("{0}")]
    Internal(String),
}

/// The latest frame of one camera, as the camera sent it.
#[derive(Debug, Clone, PartialEq)]
pub struct PreviewFrame {
    pub camera: u32,
    pub frame: u64,
    pub width: u32,
    pub height: u32,
    /// PFNC name, e.g. `BayerRG8`.
    pub pixel_format: String,
    pub pixels: Vec<u8>,
}

/// The capture pipeline as the API sees it.
pub trait CaptureService: Send + Sync + 'static {
    fn health(&self) -> DomeHealth;
    /// Every device of the calibration and its state, as health keeps it.
    fn devices(&self) -> lightstage_schemas::DeviceList {
        lightstage_schemas::DeviceList::of(self.health().devices)
    }
    /// Plans and validates a take (limits, disk space, devices) and writes
    /// it in state `planned`. Nothing reaches a device.
    fn create_session(&self, config: SessionConfig) -> Result<SessionCreated, ServiceError>;
    /// Arms and starts a planned take; returns once it is armed.
    fn start(&self, take_id: &str) -> Result<TakeStatus, ServiceError>;
    /// Ends the take after the current frame; it ends `aborted` with reason
    /// `stopped on request`.
    fn stop(&self, take_id: &str) -> Result<TakeStatus, ServiceError>;
    /// Lights off now, then ends the take `aborted`.
    fn abort(&self, take_id: &str) -> Result<TakeStatus, ServiceError>;
    fn mark_segment(&self, take_id: &str, mark: SegmentMark) -> Result<(), ServiceError>;
    fn status(&self, take_id: &str) -> Result<TakeStatus, ServiceError>;
    /// Every take the daemon knows, newest first.
    fn takes(&self) -> Vec<TakeStatus>;
    fn subscribe(&self) -> tokio::sync::broadcast::Receiver<ProgressEvent>;
    fn preview(&self, camera: u32) -> Result<PreviewFrame, ServiceError>;
    fn metrics(&self) -> MetricsSnapshot;
    /// Where the lights and cameras are on the dome map.
    fn layout(&self) -> DomeLayout;
    /// The step the dome shows now: planned, and latched where the dome
    /// reports it.
    fn dome_step(&self) -> DomeStep;
    /// Every camera's counters in the running take, or the last one run.
    fn take_cameras(&self, take_id: &str) -> Result<TakeCameras, ServiceError>;
    /// The takes' disk and the current write rate.
    fn storage(&self) -> Result<StorageStatus, ServiceError>;
}
