//! Temporary: replaced by feat/capacity at merge.
use lightstage_schemas::DomeCalibration;
#[derive(Debug, thiserror::Error)]
pub enum AssignError {
    #[error("nodes: 0")]
    NoNodes,
}
pub fn assign_cameras(
    _dome: &DomeCalibration,
    cameras: &[u32],
    nodes: usize,
) -> Result<Vec<(String, Vec<u32>)>, AssignError> {
    if nodes == 0 {
        return Err(AssignError::NoNodes);
    }
    let mut out: Vec<(String, Vec<u32>)> = (1..=nodes)
        .map(|k| (format!("node-{k}"), Vec::new()))
        .collect();
    for (i, c) in cameras.iter().enumerate() {
        out[i % nodes].1.push(*c);
    }
    Ok(out)
}
