//! The simulated dome, emulated at the device level.
//!
//! Device models speak the same bytes as hardware: LED controller boards on
//! pseudo-terminals, the sync generator behind the HID transport trait, and
//! cameras behind the USB transport trait (GigE Vision on loopback later).
//! The [`trigger::TriggerLine`] ties them together as the trigger wire does on
//! a rig. Image formation (issue 5) is not built yet. The default simulated
//! calibration is [`lightstage_schemas::DomeCalibration::simulated`].

pub mod gige_camera;
pub mod sync_gen;
pub mod trigger;
pub mod u3v_camera;
