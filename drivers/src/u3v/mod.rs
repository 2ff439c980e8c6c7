//! USB3 Vision cameras. **Not built yet** (issue 3).
