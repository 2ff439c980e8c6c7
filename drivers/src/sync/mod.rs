//! The sync / trigger generator over USB HID. **Not built yet** (issue 3).
