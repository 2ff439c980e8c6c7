//! The simulated dome, emulated at the device level.
//!
//! Device models speak the same bytes as hardware: LED controller boards on
//! pseudo-terminals, the sync generator behind the HID transport trait, and
//! cameras behind the USB transport trait (GigE Vision on loopback later).
//! The [`trigger::TriggerLine`] ties them together as the trigger wire does on
//! a rig. [`render`] forms the images the cameras would see. The default simulated
//! calibration is [`lightstage_schemas::DomeCalibration::simulated`].

/// What every LED controller latched at each trigger edge.
pub mod latched;
/// LED controller boards on ptys, with wire time and fault injection.
pub mod led_board;
/// Image formation: the subject, the cameras and the sensor.
pub mod render;
pub mod sync_gen;
pub mod trigger;
pub mod u3v_camera;
