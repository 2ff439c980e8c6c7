//! Planning capture across machines (issue 12), on paper: which node
//! ingests which camera ([`assign`]) and how many cameras a node of a given
//! shape can take ([`capacity`]). Pure: no I/O, no clock. `lightstage nodes
//! plan` prints both; the controller of `capture --sim --nodes N` calls
//! [`assign_cameras`] for its own assignment.

pub mod assign;
pub mod capacity;

pub use assign::{AssignError, assign_cameras};
