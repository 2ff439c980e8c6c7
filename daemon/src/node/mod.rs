//! The capture node (`lightstage node serve`): a daemon that owns a subset
//! of the dome's cameras (`docs/protocols/node-api.md`).

pub mod files;
