//! Bring-up: what a dome needs of its machines, worked out before a take.
//!
//! [`nodes_plan`] plans capture across machines on paper: which node
//! ingests which camera and how many cameras a node of a given shape can
//! take. Pure: no I/O, no clock.

pub mod nodes_plan;
