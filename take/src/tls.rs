//! HTTPS to a capture node whose certificate is pinned (cargo feature
//! `tls`): the controller's node client and the take readers' node parts
//! both build their ureq agent here (`docs/security.md`, "Node links").
//!
//! The node's certificate is accepted when the SHA-256 of its DER is the
//! operator's `tls_sha256`, and only then: no CA, host name or expiry
//! decides, since a dome's nodes have self-signed certificates
//! (`lightstage certs make`). The handshake's signatures are still
//! checked with the crypto provider's algorithms, so a peer must hold the
//! key of the pinned certificate. The handshake completes before ureq
//! writes the request, so a wrong certificate is refused before any
//! header, the token among them, is sent.
//!
//! rustls on aws-lc-rs, the provider already in the tree through the
//! object store's client; ureq keeps its TLS features off and gets its TLS
//! from the connector below (ureq's own `TlsConfig` takes no custom
//! verifier).

use std::fmt;
use std::io::{Read, Write};
use std::sync::Arc;

use lightstage_schemas::nodes::{TLS_SHA256_BYTES, format_tls_sha256};
use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
use rustls::crypto::{CryptoProvider, WebPkiSupportedAlgorithms};
use rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use rustls::{
    CertificateError, ClientConfig, ClientConnection, DigitallySignedStruct, SignatureScheme,
    StreamOwned,
};
use ureq::unversioned::resolver::DefaultResolver;
use ureq::unversioned::transport::{
    Buffers, ConnectionDetails, Connector, Either, LazyBuffers, NextTimeout, TcpConnector,
    Transport, TransportAdapter,
};

/// The SHA-256 of a DER certificate.
pub fn cert_sha256(der: &[u8]) -> [u8; TLS_SHA256_BYTES] {
    let digest = aws_lc_rs::digest::digest(&aws_lc_rs::digest::SHA256, der);
    let mut out = [0u8; TLS_SHA256_BYTES];
    out.copy_from_slice(digest.as_ref());
    out
}

/// A node presented another certificate than its pin.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "node {node}: its TLS certificate has SHA-256 {found}, but the operator pinned {expected} \
     (tls_sha256); refused before anything was sent"
)]
pub struct PinMismatch {
    pub node: String,
    pub expected: String,
    pub found: String,
}

/// The pinned-certificate error inside a ureq error, if that is what it is.
pub fn pin_mismatch(err: &ureq::Error) -> Option<&PinMismatch> {
    match err {
        ureq::Error::Io(e) => e.get_ref()?.downcast_ref::<PinMismatch>(),
        _ => None,
    }
}

/// Accepts exactly the certificate whose SHA-256 is `pin`.
struct PinnedVerifier {
    node: String,
    pin: [u8; TLS_SHA256_BYTES],
    algorithms: WebPkiSupportedAlgorithms,
}

impl fmt::Debug for PinnedVerifier {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PinnedVerifier")
            .field("node", &self.node)
            .field("pin", &format_tls_sha256(&self.pin))
            .finish()
    }
}

impl ServerCertVerifier for PinnedVerifier {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        _intermediates: &[CertificateDer<'_>],
        _server_name: &ServerName<'_>,
        _ocsp_response: &[u8],
        _now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        let found = cert_sha256(end_entity);
        if found == self.pin {
            return Ok(ServerCertVerified::assertion());
        }
        let mismatch = PinMismatch {
            node: self.node.clone(),
            expected: format_tls_sha256(&self.pin),
            found: format_tls_sha256(&found),
        };
        Err(rustls::Error::InvalidCertificate(CertificateError::Other(
            rustls::OtherError(Arc::new(mismatch)),
        )))
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(message, cert, dss, &self.algorithms)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(message, cert, dss, &self.algorithms)
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.algorithms.supported_schemes()
    }
}

/// The rustls client configuration for node `node` pinned to `pin`.
fn client_config(node: &str, pin: [u8; TLS_SHA256_BYTES]) -> Result<ClientConfig, rustls::Error> {
    let provider: Arc<CryptoProvider> = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    let verifier = PinnedVerifier {
        node: node.to_owned(),
        pin,
        algorithms: provider.signature_verification_algorithms,
    };
    Ok(ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()?
        .dangerous()
        .with_custom_certificate_verifier(Arc::new(verifier))
        .with_no_client_auth())
}

/// A ureq agent whose `https://` connections accept only the certificate
/// pinned for node `node`. It speaks plain HTTP to `http://` URLs as ureq
/// does; callers give it only the node's `https://` origin.
pub fn pinned_agent(
    node: &str,
    pin: [u8; TLS_SHA256_BYTES],
    config: ureq::config::Config,
) -> Result<ureq::Agent, String> {
    let tls = client_config(node, pin).map_err(|e| format!("node {node}: TLS setup: {e}"))?;
    let connector = ().chain(TcpConnector::default()).chain(PinnedConnector {
        config: Arc::new(tls),
    });
    Ok(ureq::Agent::with_parts(
        config,
        connector,
        DefaultResolver::default(),
    ))
}

/// Wraps the TCP transport in TLS for `https://`.
struct PinnedConnector {
    config: Arc<ClientConfig>,
}

impl fmt::Debug for PinnedConnector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PinnedConnector").finish_non_exhaustive()
    }
}

impl<In: Transport> Connector<In> for PinnedConnector {
    type Out = Either<In, PinnedTransport>;

    fn connect(
        &self,
        details: &ConnectionDetails<'_>,
        chained: Option<In>,
    ) -> Result<Option<Self::Out>, ureq::Error> {
        let Some(transport) = chained else {
            return Ok(None);
        };
        if !details.needs_tls() || transport.is_tls() {
            return Ok(Some(Either::A(transport)));
        }
        let host = details
            .uri
            .host()
            .ok_or(ureq::Error::Tls("a node URL without a host"))?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        let name = ServerName::try_from(host.to_owned())
            .map_err(|_| ureq::Error::Tls("the node's host is not a DNS name or IP address"))?;
        let mut conn = ClientConnection::new(Arc::clone(&self.config), name)
            .map_err(|e| ureq::Error::Io(std::io::Error::other(e)))?;
        let mut sock = TransportAdapter::new(transport.boxed(), details.current_time.clone());
        sock.set_timeout(details.timeout);
        // The whole handshake, certificate check included, before ureq
        // writes a byte of the request.
        while conn.is_handshaking() {
            conn.complete_io(&mut sock).map_err(handshake_error)?;
        }
        let buffers = LazyBuffers::new(
            details.config.input_buffer_size(),
            details.config.output_buffer_size(),
        );
        Ok(Some(Either::B(PinnedTransport {
            buffers,
            stream: StreamOwned { conn, sock },
        })))
    }
}

/// A handshake failure; a pin mismatch keeps its own message.
fn handshake_error(e: std::io::Error) -> ureq::Error {
    let mismatch = e
        .get_ref()
        .and_then(|inner| inner.downcast_ref::<rustls::Error>())
        .and_then(|r| match r {
            rustls::Error::InvalidCertificate(CertificateError::Other(other)) => {
                other.0.downcast_ref::<PinMismatch>().cloned()
            }
            _ => None,
        });
    match mismatch {
        Some(m) => ureq::Error::Io(std::io::Error::new(std::io::ErrorKind::PermissionDenied, m)),
        None => ureq::Error::Io(e),
    }
}

/// HTTP/1.1 over the pinned TLS connection.
pub struct PinnedTransport {
    buffers: LazyBuffers,
    stream: StreamOwned<ClientConnection, TransportAdapter>,
}

impl fmt::Debug for PinnedTransport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PinnedTransport").finish_non_exhaustive()
    }
}

impl Transport for PinnedTransport {
    fn buffers(&mut self) -> &mut dyn Buffers {
        &mut self.buffers
    }

    fn transmit_output(&mut self, amount: usize, timeout: NextTimeout) -> Result<(), ureq::Error> {
        self.stream.get_mut().set_timeout(timeout);
        let output = &self.buffers.output()[..amount];
        self.stream.write_all(output)?;
        Ok(())
    }

    fn await_input(&mut self, timeout: NextTimeout) -> Result<bool, ureq::Error> {
        self.stream.get_mut().set_timeout(timeout);
        let input = self.buffers.input_append_buf();
        let amount = self.stream.read(input)?;
        self.buffers.input_appended(amount);
        Ok(amount > 0)
    }

    fn is_open(&mut self) -> bool {
        self.stream.get_mut().get_mut().is_open()
    }

    fn is_tls(&self) -> bool {
        true
    }
}
