//! What the capture threads hand each other: a frame on its way to a
//! writer, what the journal hears once it is written, the cameras armed for
//! a take. A leaf: the camera loop, the writers, the journal and the run
//! all use these types, and this module uses none of theirs.

use lightstage_drivers::camera::Frame;
use lightstage_schemas::CameraFrameStatus;
use lightstage_take::FrameIndex;

use super::cameras::CameraRunner;

/// What the journal hears about one camera's frame of one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameReport {
    pub camera: u32,
    pub frame: u64,
    pub status: CameraFrameStatus,
}

/// A frame on its way to a writer.
#[derive(Debug)]
pub struct WriteJob {
    /// Index of the camera in the take's camera list (and in `files`).
    pub camera_index: usize,
    pub camera: u32,
    /// What the journal hears once the frame is on disk.
    pub status: CameraFrameStatus,
    pub slot: u64,
    pub index: FrameIndex,
    pub frame: Frame,
}

/// Cameras armed for a take, by id.
pub(crate) type Runners = Vec<(u32, Box<dyn CameraRunner>)>;

/// CPU time the calling thread has used, ns (0 if the clock is missing).
pub(crate) fn thread_cpu_ns() -> u64 {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID)
        .map(|t| t.tv_sec() as u64 * 1_000_000_000 + t.tv_nsec() as u64)
        .unwrap_or(0)
}
