//! The simulated dome, emulated at the device level.
//!
//! Device models speak the same bytes as hardware: LED controller boards on
//! pseudo-terminals ([`led_board`]), the sync generator behind the HID
//! transport trait ([`sync_gen`]), and USB3 Vision cameras behind the USB
//! transport trait ([`u3v_camera`]). The [`trigger::TriggerLine`] ties them
//! together as the trigger wire does on a rig, [`latched::LatchedLog`] records
//! what every controller actually latched at each edge (the ground truth
//! tests compare with the plan), and [`dome::SimDome`] assembles the whole
//! dome. [`render`] forms the images the cameras would see under what was
//! latched (`docs/simulator.md`). The default simulated calibration is
//! [`lightstage_schemas::DomeCalibration::simulated`].

pub mod dmx_fixture;
pub mod dome;
pub mod faults;
pub mod gige_camera;
pub mod latched;
pub mod led_board;
pub mod render;
pub mod sync_gen;
pub mod trigger;
pub mod u3v_camera;
