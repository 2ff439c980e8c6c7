//! `--offload s3://BUCKET/PREFIX`: the flags of `capture`, `serve` and
//! `node serve` that push finished takes to object storage
//! (`docs/storage.md`, "Offload").

use std::ffi::OsString;
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use lightstage_store::offload::{Offloader, S3Uploader};

#[derive(Debug, Clone, Default, Args)]
pub(crate) struct OffloadArgs {
    /// Push every finished take to object storage: each lands at
    /// `s3://BUCKET/PREFIX/<take-id>/` (a node's part under the same
    /// prefix), in the background while the next take captures. Credentials
    /// and endpoint from AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY,
    /// AWS_REGION, AWS_ENDPOINT_URL (plain http only with AWS_ALLOW_HTTP=true).
    #[arg(long, value_name = "s3://BUCKET/PREFIX")]
    pub(crate) offload: Option<String>,
    /// The offload's bandwidth cap per host, in MB/s (10^6 bytes a second).
    #[arg(long, requires = "offload", value_parser = crate::commands::take::parse_rate_mb_s)]
    pub(crate) offload_rate_mb_s: Option<f64>,
}

impl OffloadArgs {
    pub(crate) fn rate_bytes_per_s(&self) -> Option<u64> {
        self.offload_rate_mb_s
            .map(crate::commands::take::bytes_per_s)
    }

    /// The same flags for a node process this one starts.
    pub(crate) fn node_args(&self) -> Vec<OsString> {
        let mut args = Vec::new();
        if let Some(target) = &self.offload {
            args.push("--offload".into());
            args.push(target.into());
            if let Some(rate) = self.offload_rate_mb_s {
                args.push("--offload-rate-mb-s".into());
                args.push(rate.to_string().into());
            }
        }
        args
    }

    /// The uploader these flags ask for, checked against the bucket now
    /// (credentials, bucket, endpoint) so a wrong target fails at start,
    /// not after the first take.
    pub(crate) fn uploader(&self) -> anyhow::Result<Option<Arc<S3Uploader>>> {
        let Some(target) = &self.offload else {
            return Ok(None);
        };
        let uploader = S3Uploader::connect(target, self.rate_bytes_per_s())
            .with_context(|| format!("--offload {target}"))?;
        Ok(Some(Arc::new(uploader)))
    }

    /// A background offloader, when asked for.
    pub(crate) fn start(&self) -> anyhow::Result<Option<Arc<Offloader>>> {
        let Some(uploader) = self.uploader()? else {
            return Ok(None);
        };
        let offloader = Offloader::start(uploader).context("starting the offload thread")?;
        Ok(Some(Arc::new(offloader)))
    }
}

/// How long a node may go without answering while its offload is awaited.
const NODE_SILENCE: std::time::Duration = std::time::Duration::from_secs(10);
/// How often the nodes are asked how far their offload got.
const NODE_POLL: std::time::Duration = std::time::Duration::from_millis(200);

/// After a take that `capture --offload` ran: waits until every node that
/// holds a part of `take_id` has pushed it, then pushes this host's own
/// files, which writes `objects.json` once every part is in the bucket.
/// Returns the summary's `offload` object.
pub(crate) fn finish_capture_offload(
    uploader: &S3Uploader,
    rig: &lightstage_capture::rig::Rig,
    take_dir: &std::path::Path,
    take_id: &str,
) -> anyhow::Result<serde_json::Value> {
    use lightstage_store::offload::{OffloadJob, Uploader};
    let mut nodes = serde_json::Map::new();
    if let (Some(link), Some(devices)) = (&rig.nodes, &rig.calibration.devices) {
        for (name, node) in &devices.nodes {
            let client = lightstage_capture::node_client::NodeClient::new(
                name,
                &node.url,
                node.tls_sha256.as_deref(),
                &link.token,
            );
            let outcome = wait_node_offload(&client, take_id)?;
            nodes.insert(name.clone(), serde_json::to_value(&outcome)?);
            if !outcome.ok {
                anyhow::bail!(
                    "offload: node {name} could not push its part of take {take_id}: {}",
                    outcome.error.unwrap_or_default()
                );
            }
        }
    }
    let job = OffloadJob {
        take_id: take_id.into(),
        dir: take_dir.into(),
        part: None,
    };
    eprintln!("offload: pushing take {take_id} to {}", uploader.target());
    let report = uploader
        .upload(&job, std::sync::Arc::new(|_, _| {}))
        .map_err(|e| anyhow::anyhow!("offload: take {take_id}: {e}"))?;
    Ok(serde_json::json!({
        "target": uploader.target(),
        "address": format!("{}/{take_id}", uploader.target().trim_end_matches('/')),
        "bytes_sent": report.bytes_sent,
        "objects": report.objects,
        "finalized": report.finalized,
        "nodes": nodes,
    }))
}

/// Polls a node until its offload of `take_id` has an outcome. A node that
/// is not offloading, or has never heard of the take, is an error, as is
/// one silent for [`NODE_SILENCE`].
fn wait_node_offload(
    client: &lightstage_capture::node_client::NodeClient,
    take_id: &str,
) -> anyhow::Result<lightstage_schemas::OffloadOutcome> {
    let mut last_answer = std::time::Instant::now();
    let mut told = false;
    loop {
        match client.info(NODE_POLL * 5) {
            Ok(info) => {
                last_answer = std::time::Instant::now();
                let Some(off) = info.offload else {
                    anyhow::bail!(
                        "offload: node {} was not started with --offload",
                        client.name
                    );
                };
                let pending = off.queued.iter().any(|t| t == take_id)
                    || off.active.as_ref().is_some_and(|a| a.take_id == take_id);
                if !pending {
                    if let Some(o) = off.finished.iter().rev().find(|o| o.take_id == take_id) {
                        return Ok(o.clone());
                    }
                    // The part may not have ended yet on the node (it is
                    // queued when its final state is on disk).
                    if info.active_take.as_deref() != Some(take_id) {
                        anyhow::bail!(
                            "offload: node {} has no offload of take {take_id} queued",
                            client.name
                        );
                    }
                }
                if !told {
                    eprintln!("offload: waiting for node {} to push its part", client.name);
                    told = true;
                }
            }
            Err(e) if last_answer.elapsed() >= NODE_SILENCE => {
                anyhow::bail!("offload: node {} stopped answering: {e}", client.name);
            }
            Err(_) => {}
        }
        std::thread::sleep(NODE_POLL);
    }
}
