//! The controller's client of a capture node's API: ureq, synchronous;
//! plain HTTP, or HTTPS accepting only the node's pinned certificate
//! (`lightstage_take::tls`, the same client the take reader uses for node
//! parts).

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
    /// TLS refused: no pin for an `https://` node, or a certificate other
    /// than the pinned one. Nothing was sent.
    #[error("{message}")]
    Tls { node: String, message: String },
}

impl NodeError {
    pub fn node(&self) -> &str {
        match self {
            Self::Unreachable { node, .. }
            | Self::Refused { node, .. }
            | Self::Protocol { node, .. }
            | Self::Tls { node, .. } => node,
        }
    }
}

/// One node's API, with the token every node call carries.
#[derive(Debug, Clone)]
pub struct NodeClient {
    pub name: String,
    base: String,
    auth: String,
    /// The agent, or why none could be made (a TLS setting); every call
    /// then fails with it before connecting.
    agent: Result<ureq::Agent, String>,
}

/// The most bytes of a node's JSON answer read.
const MAX_ANSWER_BYTES: u64 = 1 << 20;
/// Connecting to a node on the rig's network takes no longer than this.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(1);

impl NodeClient {
    /// The client of node `name` at `url`; `tls_sha256` is the pin of its
    /// certificate, which an `https://` URL needs (`devices.nodes`).
    pub fn new(name: &str, url: &str, tls_sha256: Option<&str>, token: &str) -> Self {
        let config = ureq::Agent::config_builder()
            // Statuses are answers to read, not transport errors.
            .http_status_as_error(false)
            .timeout_connect(Some(CONNECT_TIMEOUT))
            .build();
        let agent = match (url.starts_with("https://"), tls_sha256) {
            (false, None) => Ok(config.new_agent()),
            (true, Some(pin)) => lightstage_schemas::nodes::parse_tls_sha256(pin)
                .map_err(|e| format!("node {name}: tls_sha256 {e}"))
                .and_then(|pin| lightstage_take::tls::pinned_agent(name, pin, config)),
            (true, None) => Err(format!(
                "node {name}: {url} is https:// but devices.nodes.{name} has no tls_sha256 \
                 (the SHA-256 `lightstage certs make` printed for the node's certificate); \
                 nothing was sent"
            )),
            (false, Some(_)) => Err(format!(
                "node {name}: tls_sha256 is set but {url} is plain http://; use https://"
            )),
        };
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
        let agent = self.agent.as_ref().map_err(|message| NodeError::Tls {
            node: self.name.clone(),
            message: message.clone(),
        })?;
        let unreachable = |e: ureq::Error| match lightstage_take::tls::pin_mismatch(&e) {
            Some(mismatch) => NodeError::Tls {
                node: self.name.clone(),
                message: mismatch.to_string(),
            },
            None => NodeError::Unreachable {
                node: self.name.clone(),
                url: url.clone(),
                message: e.to_string(),
            },
        };
        let answer = match body {
            None => agent
                .get(&url)
                .config()
                .timeout_global(Some(timeout))
                .build()
                .header("Authorization", &self.auth)
                .call(),
            Some(body) => agent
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
