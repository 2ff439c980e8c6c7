//! Temporary: replaced by feat/capacity at merge.
pub mod assign;
