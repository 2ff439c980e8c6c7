//! The controller's client of a capture node's API.

use std::time::Duration;

use lightstage_schemas::{
    ApiError, NodeArmRequest, NodeArmed, NodeHeartbeat, NodeInfo, NodeProgress, NodeStop,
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
    token: String,
    http: reqwest::Client,
}

/// The most bytes of a node's JSON answer read.
const MAX_ANSWER_BYTES: usize = 1 << 20;

impl NodeClient {
    pub fn new(name: &str, url: &str, token: &str) -> Result<Self, NodeError> {
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(1))
            .build()
            .map_err(|e| NodeError::Protocol {
                node: name.into(),
                message: format!("HTTP client: {e}"),
            })?;
        Ok(Self {
            name: name.into(),
            base: url.trim_end_matches('/').into(),
            token: token.into(),
            http,
        })
    }

    pub fn url(&self) -> &str {
        &self.base
    }

    async fn call<T: serde::de::DeserializeOwned>(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<Vec<u8>>,
        timeout: Duration,
    ) -> Result<T, NodeError> {
        let url = format!("{}{path}", self.base);
        let mut request = self
            .http
            .request(method, &url)
            .bearer_auth(&self.token)
            .timeout(timeout);
        if let Some(body) = body {
            request = request
                .header(reqwest::header::CONTENT_TYPE, "application/json")
                .body(body);
        }
        let unreachable = |e: reqwest::Error| NodeError::Unreachable {
            node: self.name.clone(),
            url: url.clone(),
            message: e.to_string(),
        };
        let response = request.send().await.map_err(unreachable)?;
        let status = response.status();
        let bytes = response.bytes().await.map_err(unreachable)?;
        if bytes.len() > MAX_ANSWER_BYTES {
            return Err(NodeError::Protocol {
                node: self.name.clone(),
                message: format!(
                    "an answer of {} bytes (at most {MAX_ANSWER_BYTES})",
                    bytes.len()
                ),
            });
        }
        if !status.is_success() {
            let message = serde_json::from_slice::<ApiError>(&bytes)
                .map(|e| e.message)
                .unwrap_or_else(|_| String::from_utf8_lossy(&bytes).into_owned());
            return Err(NodeError::Refused {
                node: self.name.clone(),
                status: status.as_u16(),
                message,
            });
        }
        serde_json::from_slice(&bytes).map_err(|e| NodeError::Protocol {
            node: self.name.clone(),
            message: format!("{path}: {e}"),
        })
    }

    fn body<T: serde::Serialize>(value: &T) -> Option<Vec<u8>> {
        serde_json::to_vec(value).ok()
    }

    pub async fn info(&self, timeout: Duration) -> Result<NodeInfo, NodeError> {
        self.call(reqwest::Method::GET, "/api/v1/node", None, timeout)
            .await
    }

    pub async fn arm(
        &self,
        request: &NodeArmRequest,
        timeout: Duration,
    ) -> Result<NodeArmed, NodeError> {
        self.call(
            reqwest::Method::POST,
            "/api/v1/takes",
            Self::body(request),
            timeout,
        )
        .await
    }

    pub async fn heartbeat(
        &self,
        take_id: &str,
        frames_triggered: u64,
        timeout: Duration,
    ) -> Result<NodeProgress, NodeError> {
        let path = format!("/api/v1/takes/{take_id}/heartbeat");
        let beat = NodeHeartbeat { frames_triggered };
        self.call(reqwest::Method::POST, &path, Self::body(&beat), timeout)
            .await
    }

    pub async fn stop(
        &self,
        take_id: &str,
        stop: NodeStop,
        timeout: Duration,
    ) -> Result<NodeProgress, NodeError> {
        let path = format!("/api/v1/takes/{take_id}/stop");
        self.call(reqwest::Method::POST, &path, Self::body(&stop), timeout)
            .await
    }

    pub async fn finalize(
        &self,
        take_id: &str,
        stop: NodeStop,
        timeout: Duration,
    ) -> Result<NodeProgress, NodeError> {
        let path = format!("/api/v1/takes/{take_id}/finalize");
        self.call(reqwest::Method::POST, &path, Self::body(&stop), timeout)
            .await
    }
}
