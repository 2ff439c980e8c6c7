//! The capture nodes the operator trusts with the nodes' token.
//!
//! A take's `parts.json` (and its calibration snapshot) is a file anyone
//! who can write the take can edit, so a URL it names is never reason
//! enough to send the token there. [`TrustedNodes`] is the operator's own
//! list, by node name: built by the reader's caller from the config
//! file's `[nodes]` table, the dome file given on the command line and
//! `--node NAME=URL` (`docs/take-format.md`, "Which nodes get the token").
//! A part is read over its node's API only when its name and URL match an
//! entry ([`TrustedNodes::check`]); the requests then go to the entry's
//! origin. An `https://` node carries its certificate's pin
//! (`tls_sha256`), and its parts are read over TLS that accepts only that
//! certificate (`crate::tls`).

use std::collections::BTreeMap;
use std::fmt;

/// A node URL reduced to what decides where its bytes go: scheme, host
/// and port (the scheme's default when absent). A trailing `/` is ignored;
/// a path, query, fragment or user name is refused, since a node's URL is
/// only `scheme://host[:port]`.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeOrigin {
    /// `http` or `https`, lower case.
    pub scheme: String,
    /// The host as written, lower case; an IPv6 address in brackets.
    pub host: String,
    pub port: u16,
}

impl NodeOrigin {
    /// Parses `http://host[:port][/]` or `https://...`.
    pub fn parse(url: &str) -> Result<Self, String> {
        let bad = |why: &str| format!("url {url:?}: {why}");
        let (scheme, rest) = url
            .split_once("://")
            .ok_or_else(|| bad("expected scheme://host:port"))?;
        let scheme = scheme.to_ascii_lowercase();
        let default_port = match scheme.as_str() {
            "http" => 80,
            "https" => 443,
            _ => return Err(bad("the scheme is neither http nor https")),
        };
        let authority = rest.strip_suffix('/').unwrap_or(rest);
        if authority.is_empty() {
            return Err(bad("no host"));
        }
        if let Some(c) = authority
            .chars()
            .find(|c| matches!(c, '/' | '?' | '#' | '@' | '\\') || !c.is_ascii_graphic())
        {
            return Err(bad(&format!(
                "{c:?}: a node URL is scheme://host:port, without a path, query, fragment or user"
            )));
        }
        let (host, port) = if let Some(v6) = authority.strip_prefix('[') {
            let (addr, after) = v6
                .split_once(']')
                .ok_or_else(|| bad("an IPv6 address without its `]`"))?;
            if addr.is_empty() || !addr.chars().all(|c| c.is_ascii_hexdigit() || c == ':') {
                return Err(bad("not an IPv6 address in brackets"));
            }
            let port = match after {
                "" => None,
                p => Some(p.strip_prefix(':').ok_or_else(|| bad("junk after `]`"))?),
            };
            (format!("[{}]", addr.to_ascii_lowercase()), port)
        } else {
            let (host, port) = match authority.split_once(':') {
                Some((h, p)) => (h, Some(p)),
                None => (authority, None),
            };
            if host.is_empty()
                || !host
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-'))
            {
                return Err(bad("not a host name or IP address"));
            }
            (host.to_ascii_lowercase(), port)
        };
        let port = match port {
            None => default_port,
            Some(p) => p
                .parse::<u16>()
                .ok()
                .filter(|p| *p != 0)
                .ok_or_else(|| bad("the port is not 1 to 65535"))?,
        };
        Ok(Self { scheme, host, port })
    }
}

impl fmt::Display for NodeOrigin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}://{}:{}", self.scheme, self.host, self.port)
    }
}

/// One node of the list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrustedNode {
    /// The URL as the operator gave it (without a trailing `/`).
    pub url: String,
    /// Where requests go: `scheme://host:port`.
    pub origin: NodeOrigin,
    /// Where it was given (`--node`, `the config file ... line 4`, `--dome
    /// F`), for messages.
    pub source: String,
    /// The SHA-256 of its TLS certificate: always for `https://`, never
    /// for `http://`.
    pub tls_sha256: Option<[u8; lightstage_schemas::nodes::TLS_SHA256_BYTES]>,
}

/// The operator's nodes by name (see the module's documentation).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TrustedNodes {
    nodes: BTreeMap<String, TrustedNode>,
}

/// A `--node`, `[nodes]` or dome entry that cannot be a trusted node.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{given_at}: node `{name}`: {message}")]
pub struct BadTrustedNode {
    pub name: String,
    /// Where it was given.
    pub given_at: String,
    pub message: String,
}

impl TrustedNodes {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds node `name` at `url`, given at `source`; a later entry of the
    /// same name replaces an earlier one (the caller adds the config file
    /// first and `--node` last, so the flag wins).
    pub fn insert(&mut self, name: &str, url: &str, source: &str) -> Result<(), BadTrustedNode> {
        self.insert_pinned(name, url, None, source)
    }

    /// [`insert`](Self::insert) with the node's certificate pin, which an
    /// `https://` URL needs and an `http://` one refuses.
    pub fn insert_pinned(
        &mut self,
        name: &str,
        url: &str,
        tls_sha256: Option<&str>,
        source: &str,
    ) -> Result<(), BadTrustedNode> {
        let bad = |message: String| BadTrustedNode {
            name: name.to_owned(),
            given_at: source.to_owned(),
            message,
        };
        if !lightstage_schemas::nodes::valid_node_name(name) {
            return Err(bad(
                "not a node name (1 to 64 of [A-Za-z0-9_-], starting alphanumeric)".into(),
            ));
        }
        let origin = NodeOrigin::parse(url).map_err(bad)?;
        let tls_sha256 = check_pin(&origin, tls_sha256).map_err(bad)?;
        self.nodes.insert(
            name.to_owned(),
            TrustedNode {
                url: url.trim_end_matches('/').to_owned(),
                origin,
                source: source.to_owned(),
                tls_sha256,
            },
        );
        Ok(())
    }

    pub fn get(&self, name: &str) -> Option<&TrustedNode> {
        self.nodes.get(name)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&str, &TrustedNode)> {
        self.nodes.iter().map(|(n, t)| (n.as_str(), t))
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// The entry a part named `part` at `url` (from `parts.json`) may be
    /// read through: same name, same scheme, host and port. `None` when the
    /// operator gave no such node.
    pub fn check(&self, part: &str, url: &str) -> Option<&TrustedNode> {
        let origin = NodeOrigin::parse(url).ok()?;
        self.nodes.get(part).filter(|t| t.origin == origin)
    }
}

/// The pin a node at `origin` may have: one for `https`, none for `http`.
fn check_pin(
    origin: &NodeOrigin,
    tls_sha256: Option<&str>,
) -> Result<Option<[u8; lightstage_schemas::nodes::TLS_SHA256_BYTES]>, String> {
    match (origin.scheme.as_str(), tls_sha256) {
        ("https", None) => Err(format!(
            "{origin}: an https:// node needs its certificate's SHA-256 (tls_sha256; \
             `lightstage certs make` prints it): its certificate is pinned, never looked up"
        )),
        ("https", Some(pin)) => lightstage_schemas::nodes::parse_tls_sha256(pin)
            .map(Some)
            .map_err(|e| format!("tls_sha256 {e}")),
        (_, Some(_)) => Err(format!(
            "{origin}: tls_sha256 is only for an https:// node (plain HTTP has no certificate)"
        )),
        (_, None) => Ok(None),
    }
}

/// A `--node` argument: `NAME=URL`, or `NAME=https://...,tls_sha256=FP`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeArg {
    pub name: String,
    pub url: String,
    pub tls_sha256: Option<String>,
}

impl fmt::Display for NodeArg {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}={}", self.name, self.url)?;
        match &self.tls_sha256 {
            Some(pin) => write!(f, ",tls_sha256={pin}"),
            None => Ok(()),
        }
    }
}

/// Checks a `--node NAME=URL[,tls_sha256=FP]` argument and splits it.
pub fn parse_node_arg(text: &str) -> Result<NodeArg, String> {
    let (name, rest) = text
        .split_once('=')
        .ok_or_else(|| format!("--node {text:?}: expected NAME=URL"))?;
    if !lightstage_schemas::nodes::valid_node_name(name) {
        return Err(format!(
            "--node {text:?}: {name:?} is not a node name (1 to 64 of [A-Za-z0-9_-], starting alphanumeric)"
        ));
    }
    let (url, pin) = match rest.split_once(',') {
        None => (rest, None),
        Some((url, extra)) => match extra.strip_prefix("tls_sha256=") {
            Some(pin) => (url, Some(pin)),
            None => {
                return Err(format!(
                    "--node {text:?}: after the URL only `,tls_sha256=FINGERPRINT` may follow"
                ));
            }
        },
    };
    let origin = NodeOrigin::parse(url).map_err(|e| format!("--node {text:?}: {e}"))?;
    check_pin(&origin, pin).map_err(|e| format!("--node {text:?}: {e}"))?;
    Ok(NodeArg {
        name: name.to_owned(),
        url: url.to_owned(),
        tls_sha256: pin.map(str::to_owned),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn origin(url: &str) -> String {
        NodeOrigin::parse(url).unwrap().to_string()
    }

    #[test]
    fn node_urls_compare_by_scheme_host_and_port() {
        assert_eq!(origin("http://10.0.0.2:8081"), "http://10.0.0.2:8081");
        assert_eq!(origin("http://10.0.0.2:8081/"), "http://10.0.0.2:8081");
        assert_eq!(origin("HTTP://Node-A.Lan"), "http://node-a.lan:80");
        assert_eq!(origin("https://node-a"), "https://node-a:443");
        assert_eq!(origin("http://[::1]:8470/"), "http://[::1]:8470");
        for bad in [
            "10.0.0.2:8081",
            "ftp://10.0.0.2",
            "http://",
            "http:///",
            "http://10.0.0.2:8081/api",
            "http://10.0.0.2:8081//",
            "http://10.0.0.2:8081?x",
            "http://10.0.0.2:8081#x",
            "http://10.0.0.2:8081@evil:80",
            "http://user@10.0.0.2",
            "http://10.0.0.2:0",
            "http://10.0.0.2:65536",
            "http://10.0.0.2:",
            "http://[::1",
            "http://[::1]x",
            "http://a b",
            "http://a\\b",
            "http://a[b:80",
        ] {
            assert!(NodeOrigin::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_part_is_trusted_only_by_its_own_name_and_url() {
        let mut nodes = TrustedNodes::new();
        nodes
            .insert("node-a", "http://10.0.0.2:8081/", "--node")
            .unwrap();
        let a = nodes.check("node-a", "HTTP://10.0.0.2:8081").unwrap();
        assert_eq!(a.url, "http://10.0.0.2:8081");
        assert!(nodes.check("node-a", "http://10.0.0.2:8082").is_none());
        assert!(nodes.check("node-a", "https://10.0.0.2:8081").is_none());
        assert!(nodes.check("node-a", "http://10.0.0.3:8081").is_none());
        assert!(nodes.check("node-a", "http://10.0.0.2:8081/x").is_none());
        assert!(nodes.check("node-b", "http://10.0.0.2:8081").is_none());
        // A later entry replaces the earlier one of its name.
        nodes.insert("node-a", "http://10.0.0.9", "--node").unwrap();
        assert!(nodes.check("node-a", "http://10.0.0.2:8081").is_none());
        assert!(nodes.check("node-a", "http://10.0.0.9:80/").is_some());
        assert_eq!(nodes.len(), 1);
        let err = nodes
            .insert("controller", "http://x", "--node")
            .unwrap_err();
        assert!(err.to_string().contains("not a node name"), "{err}");
        assert!(nodes.insert("n", "http://x/y", "c.toml line 3").is_err());
    }

    #[test]
    fn node_arguments_are_a_node_name_and_a_url() {
        let arg = parse_node_arg("n-1=http://10.0.0.2:8081").unwrap();
        assert_eq!(
            (arg.name.as_str(), arg.url.as_str(), arg.tls_sha256),
            ("n-1", "http://10.0.0.2:8081", None)
        );
        for bad in ["n1", "=http://x", "n1=", "controller=http://x", "n1=x:80"] {
            assert!(parse_node_arg(bad).is_err(), "{bad}");
        }
    }

    const PIN: &str = "0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef";

    #[test]
    fn an_https_node_is_trusted_only_with_its_pin() {
        let text = format!("n-1=https://10.0.0.2:8470,tls_sha256={PIN}");
        let arg = parse_node_arg(&text).unwrap();
        assert_eq!(arg.tls_sha256.as_deref(), Some(PIN));
        assert_eq!(arg.to_string(), text);
        for bad in [
            "n-1=https://10.0.0.2:8470".to_owned(),
            format!("n-1=http://10.0.0.2:8470,tls_sha256={PIN}"),
            format!("n-1=https://10.0.0.2:8470,sha={PIN}"),
            "n-1=https://10.0.0.2:8470,tls_sha256=abc".to_owned(),
        ] {
            assert!(parse_node_arg(&bad).is_err(), "{bad}");
        }
        let mut nodes = TrustedNodes::new();
        let err = nodes
            .insert("n-1", "https://10.0.0.2:8470", "--dome d.json")
            .unwrap_err();
        assert!(err.to_string().contains("tls_sha256"), "{err}");
        assert!(err.to_string().contains("certs make"), "{err}");
        nodes
            .insert_pinned("n-1", "https://10.0.0.2:8470", Some(PIN), "--node")
            .unwrap();
        let node = nodes.check("n-1", "https://10.0.0.2:8470/").unwrap();
        assert_eq!(node.tls_sha256.map(|p| p[0]), Some(0x01));
        assert!(nodes.check("n-1", "http://10.0.0.2:8470").is_none());
    }
}
