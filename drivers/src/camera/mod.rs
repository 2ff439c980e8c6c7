//! The camera abstraction shared by every camera backend. **Not built yet** (issue 3).
