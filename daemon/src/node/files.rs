//! Placeholder until the camera-file routes land from feat/parts.
use std::path::PathBuf;
pub fn files_router(_takes_root: PathBuf) -> axum::Router {
    axum::Router::new()
}
