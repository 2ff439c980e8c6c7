//! The controller's client of a capture node's API: ureq, synchronous,
//! without TLS (the same client the take reader uses for node parts).

use std::io::Read;
use std::time::Duration;

use lightstage_schemas::{
    ApiError, NodeArmRequest, NodeArmed, NodeHeartbeat, NodeInfo, NodeProbeReply, NodeProbeRequest,
    NodeProgress, NodeStop,
};

/// Why a node call failed, naming the node.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NodeError {
    #[error("node {node}: not reachable at {url}: {message}")]
    Unreachable {
        node: String,
        url: String,
        message: String,
    },
    #[error("node {node}: refused ({status}): {message}")]
    Refused {
        node: String,
        status: u16,
        message: String,
    },
    #[error("node {node}: {message}")]
    Protocol { node: String, message: String },
}

impl NodeError {
    pub fn node(&self) -> &str {
        match self {
            Self::Unreachable { node, .. }
            | Self::Refused { node, .. }
            | Self::Protocol { node, .. } => node,
        }
    }
}

/// One node's API, with the token every node call carries.
#[derive(Debug, Clone)]
pub struct NodeClient {
    pub name: String,
    base: String,
    auth: String,
    agent: ureq::Agent,
}

/// The most bytes of a node's JSON answer read.
const MAX_ANSWER_BYTES: u64 = 1 << 20;
/// Connecting to a node on the rig's network takes no longer than this.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(1);

impl NodeClient {
    pub fn new(name: &str, url: &str, token: &str) -> Self {
        let agent = ureq::Agent::config_builder()
            // Statuses are answers to read, not transport errors.
            .http_status_as_error(false)
            .timeout_connect(Some(CONNECT_TIMEOUT))
            .build()
            .new_agent();
        Self {
            name: name.into(),
            base: url.trim_end_matches('/').into(),
            auth: format!("Bearer {token}"),
            agent,
        }
    }

    pub fn url(&self) -> &str {
        &self.base
    }

    fn call<T: serde::de::DeserializeOwned>(
        &self,
        path: &str,
        body: Option<Vec<u8>>,
        timeout: Duration,
    ) -> Result<T, NodeError> {
        let url = format!("{}{path}", self.base);
        let unreachable = |e: ureq::Error| NodeError::Unreachable {
            node: self.name.clone(),
            url: url.clone(),
            message: e.to_string(),
        };
        let answer = match body {
            None => self
                .agent
                .get(&url)
                .config()
                .timeout_global(Some(timeout))
                .build()
                .header("Authorization", &self.auth)
                .call(),
            Some(body) => self
                .agent
                .post(&url)
                .config()
                .timeout_global(Some(timeout))
                .build()
                .header("Authorization", &self.auth)
                .header("Content-Type", "application/json")
                .send(&body[..]),
        };
        let mut response = answer.map_err(unreachable)?;
        let status = response.status().as_u16();
        let mut bytes = Vec::new();
        response
            .body_mut()
            .as_reader()
            .take(MAX_ANSWER_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| NodeError::Unreachable {
                node: self.name.clone(),
                url: url.clone(),
                message: format!("reading the answer: {e}"),
            })?;
        if bytes.len() as u64 > MAX_ANSWER_BYTES {
            return Err(NodeError::Protocol {
                node: self.name.clone(),
                message: format!("{path}: an answer longer than {MAX_ANSWER_BYTES} bytes"),
            });
        }
        if !(200..300).contains(&status) {
            let message = serde_json::from_slice::<ApiError>(&bytes)
                .map(|e| e.message)
                .unwrap_or_else(|_| String::from_utf8_lossy(&bytes).into_owned());
            return Err(NodeError::Refused {
                node: self.name.clone(),
                status,
                message,
            });
        }
        serde_json::from_slice(&bytes).map_err(|e| NodeError::Protocol {
            node: self.name.clone(),
            message: format!("{path}: {e}"),
        })
    }

    fn json<T: serde::Serialize>(value: &T) -> Option<Vec<u8>> {
        serde_json::to_vec(value).ok()
    }

    pub fn info(&self, timeout: Duration) -> Result<NodeInfo, NodeError> {
        self.call("/api/v1/node", None, timeout)
    }

    /// Asks the node to probe `cameras` (their Width, Height and
    /// PixelFormat, compared with the entries given).
    pub fn probe_cameras(
        &self,
        request: &NodeProbeRequest,
        timeout: Duration,
    ) -> Result<NodeProbeReply, NodeError> {
        self.call("/api/v1/node/cameras/probe", Self::json(request), timeout)
    }

    pub fn arm(&self, request: &NodeArmRequest, timeout: Duration) -> Result<NodeArmed, NodeError> {
        self.call("/api/v1/takes", Self::json(request), timeout)
    }

    pub fn heartbeat(
        &self,
        take_id: &str,
        frames_triggered: u64,
        trigger_times: Vec<lightstage_schemas::TriggerTime>,
        timeout: Duration,
    ) -> Result<NodeProgress, NodeError> {
        let path = format!("/api/v1/takes/{take_id}/heartbeat");
        self.call(
            &path,
            Self::json(&NodeHeartbeat {
                frames_triggered,
                trigger_times,
            }),
            timeout,
        )
    }

    pub fn finalize(
        &self,
        take_id: &str,
        stop: NodeStop,
        timeout: Duration,
    ) -> Result<NodeProgress, NodeError> {
        let path = format!("/api/v1/takes/{take_id}/finalize");
        self.call(&path, Self::json(&stop), timeout)
    }
}
