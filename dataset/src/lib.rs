//! Takes to training data. **Not built yet** (issue 7).
//!
//! This crate will turn takes into a Goliath-style export, and provide env
//! maps, relighting, colour alignment and image metrics. It depends only on
//! `lightstage-schemas`. Nothing in it works yet.
