//! The simulated dome. **Not built yet** (issues 3 and 5).
//!
//! This crate will emulate the dome at the device level (LED controller
//! boards on pseudo-terminals, the sync generator and cameras behind the
//! drivers' transport traits, GigE Vision cameras on loopback) and form the
//! images the cameras would see under what the controllers latched. The
//! default simulated calibration already exists, as
//! [`lightstage_schemas::DomeCalibration::simulated`].
