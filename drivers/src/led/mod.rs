//! The LED controller bus over RS-485. **Not built yet** (issue 3).
