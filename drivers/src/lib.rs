//! Device drivers for the dome. **Not built yet** (issue 3).
//!
//! This crate will hold, for each bus, a pure protocol layer, a tiny
//! transport trait, a driver generic over the transport, and thin backends
//! over `serialport` (LED controller bus), `hidapi` (sync generator), `rusb`
//! (USB3 Vision) and UDP (GigE Vision), each behind a cargo feature. It
//! never depends on axum or on a tokio runtime. Nothing in it works yet.
