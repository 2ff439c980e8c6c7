//! DMX512 over Ethernet for commercial LED drivers: ANSI E1.31 (sACN) and
//! Art-Net 4, layered like every bus here: pure protocols ([`e131`],
//! [`artnet`]), the patch of lights onto slots ([`patch`]), a datagram
//! [`transport`], the [`driver`] (changed universes, keep-alive, sequence
//! numbers, sync), and the UDP [`backend`]. The bytes and timing are in
//! `docs/protocols/dmx.md`.

pub mod artnet;
pub mod backend;
pub mod driver;
pub mod e131;
pub mod patch;
pub mod transport;

pub use driver::{DmxSender, FrameSent, OutputStats, SentData};
pub use patch::{Bits, Frame, Patch, PatchEntry, PatchError};

/// Why received bytes are not a packet of the protocol.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("{len} bytes; at least {need} needed")]
    Short { len: usize, need: usize },
    #[error("not an {0} packet")]
    NotThisProtocol(&'static str),
    #[error("{field}: {message}")]
    Field {
        field: &'static str,
        message: String,
    },
}

/// Why an output could not send.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DmxError {
    #[error("sACN: {0}")]
    E131(#[from] e131::EncodeError),
    #[error("Art-Net: {0}")]
    ArtNet(#[from] artnet::EncodeError),
    #[error("{peer}: {message}")]
    Io { peer: String, message: String },
}

/// How an output speaks, with what it needs to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Protocol {
    Sacn {
        /// This source's CID, constant for the output's life.
        cid: [u8; 16],
        source_name: String,
        priority: u8,
        /// The universe whose sync packets release the data (0: none).
        sync_universe: u16,
    },
    ArtNet,
}

/// `sacn://HOST[:PORT]` or `artnet://HOST[:PORT]`, parsed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputUrl {
    pub artnet: bool,
    pub host: String,
    pub port: u16,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{url:?}: {message}")]
pub struct OutputUrlError {
    pub url: String,
    pub message: String,
}

impl OutputUrl {
    pub fn parse(url: &str) -> Result<Self, OutputUrlError> {
        let fail = |message: &str| OutputUrlError {
            url: url.into(),
            message: message.into(),
        };
        let (artnet, rest) = if let Some(r) = url.strip_prefix("sacn://") {
            (false, r)
        } else if let Some(r) = url.strip_prefix("artnet://") {
            (true, r)
        } else {
            return Err(fail("expected sacn://HOST[:PORT] or artnet://HOST[:PORT]"));
        };
        let default_port = if artnet { artnet::PORT } else { e131::PORT };
        let (host, port) = match rest.rsplit_once(':') {
            Some((h, p)) if !h.contains(':') || h.ends_with(']') => {
                let port = p
                    .parse::<u16>()
                    .ok()
                    .filter(|p| *p != 0)
                    .ok_or_else(|| fail("the port must be 1 to 65535"))?;
                (h, port)
            }
            _ => (rest, default_port),
        };
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() || host.contains('/') {
            return Err(fail("expected a host name or address"));
        }
        Ok(Self {
            artnet,
            host: host.to_owned(),
            port,
        })
    }
}
