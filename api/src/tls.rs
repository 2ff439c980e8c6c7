//! TLS for the API and a node's API (`docs/security.md`): the server's
//! certificate and key from PEM files, and a listener whose handshakes run
//! in tasks of their own, so one slow or silent client never holds up
//! `accept` for the others.
//!
//! rustls on aws-lc-rs (no OpenSSL): TLS 1.3 and 1.2 with the provider's
//! default suites (AEAD only, forward secret).

use std::io;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use rustls::ServerConfig;
use rustls::crypto::CryptoProvider;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use rustls::sign::CertifiedKey;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, mpsc};
use tokio_rustls::TlsAcceptor;
use tokio_rustls::server::TlsStream;

/// How long a client has for its whole handshake.
pub const HANDSHAKE_TIMEOUT_MS: u64 = 10_000;
/// Handshakes in flight at once; further connections wait in the kernel's
/// backlog until one finishes or times out.
pub const MAX_HANDSHAKES: usize = 256;
/// Finished handshakes waiting for the server to take them.
const READY_QUEUE: usize = 64;

/// Why the certificate and key cannot serve.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("--tls-cert {}: {message}", path.display())]
    Cert { path: PathBuf, message: String },
    #[error("--tls-key {}: {message}", path.display())]
    Key { path: PathBuf, message: String },
    /// The key is not the certificate's.
    #[error(
        "--tls-key {} is not the key of --tls-cert {} (their public keys differ); \
         give the key the certificate was made with",
        key.display(),
        cert.display()
    )]
    Mismatch { cert: PathBuf, key: PathBuf },
    #[error("TLS with --tls-cert {} and --tls-key {}: {message}", cert.display(), key.display())]
    Config {
        cert: PathBuf,
        key: PathBuf,
        message: String,
    },
}

/// A loaded certificate and key, ready to accept.
#[derive(Clone)]
pub struct ServerTls {
    config: Arc<ServerConfig>,
    /// The leaf certificate's DER (its SHA-256 is what nodes are pinned by).
    pub leaf_der: Arc<Vec<u8>>,
}

impl std::fmt::Debug for ServerTls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServerTls").finish_non_exhaustive()
    }
}

fn provider() -> Arc<CryptoProvider> {
    Arc::new(rustls::crypto::aws_lc_rs::default_provider())
}

/// Reads the PEM certificate chain at `cert` (leaf first) and the PEM
/// private key at `key` (PKCS#8, SEC1 or PKCS#1), and checks that the key
/// is the certificate's.
pub fn load(cert: &Path, key: &Path) -> Result<ServerTls, TlsError> {
    let cert_err = |message: String| TlsError::Cert {
        path: cert.to_owned(),
        message,
    };
    let chain: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(cert)
        .map_err(|e| cert_err(pem_message(&e)))?
        .collect::<Result<_, _>>()
        .map_err(|e| cert_err(pem_message(&e)))?;
    if chain.is_empty() {
        return Err(cert_err("no CERTIFICATE block (expected PEM)".into()));
    }
    let key_der = PrivateKeyDer::from_pem_file(key).map_err(|e| TlsError::Key {
        path: key.to_owned(),
        message: pem_message(&e),
    })?;
    let provider = provider();
    let signing = provider
        .key_provider
        .load_private_key(key_der.clone_key())
        .map_err(|e| TlsError::Key {
            path: key.to_owned(),
            message: format!("not a usable private key: {e}"),
        })?;
    let certified = CertifiedKey::new(chain.clone(), signing);
    certified.keys_match().map_err(|e| match e {
        rustls::Error::InconsistentKeys(_) => TlsError::Mismatch {
            cert: cert.to_owned(),
            key: key.to_owned(),
        },
        other => cert_err(format!("not a usable certificate: {other}")),
    })?;
    let config_err = |e: rustls::Error| TlsError::Config {
        cert: cert.to_owned(),
        key: key.to_owned(),
        message: e.to_string(),
    };
    let mut config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(config_err)?
        .with_no_client_auth()
        .with_single_cert(chain.clone(), key_der)
        .map_err(config_err)?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    // Our order of suites, not the client's: the strongest a client
    // offers wins, whatever order it lists them in.
    config.ignore_client_order = true;
    Ok(ServerTls {
        config: Arc::new(config),
        leaf_der: Arc::new(chain[0].to_vec()),
    })
}

/// A PEM reading error in words (the file is named by the caller).
fn pem_message(e: &rustls::pki_types::pem::Error) -> String {
    use rustls::pki_types::pem::Error;
    match e {
        Error::Io(io) => io.to_string(),
        Error::NoItemsFound => "no PEM block of the expected kind".into(),
        other => format!("not valid PEM: {other:?}"),
    }
}

/// The API's listener: plain TCP, or TLS with handshakes off the accept
/// path. Implements axum's `Listener`, so `axum::serve` takes it.
#[derive(Debug)]
pub struct ApiListener {
    local: SocketAddr,
    kind: Kind,
}

#[derive(Debug)]
enum Kind {
    Plain(TcpListener),
    Tls(mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)>),
}

impl From<TcpListener> for ApiListener {
    fn from(listener: TcpListener) -> Self {
        Self::plain(listener)
    }
}

impl ApiListener {
    /// Plain HTTP on `listener`.
    pub fn plain(listener: TcpListener) -> Self {
        let local = listener
            .local_addr()
            .unwrap_or_else(|_| SocketAddr::from(([0, 0, 0, 0], 0)));
        Self {
            local,
            kind: Kind::Plain(listener),
        }
    }

    /// TLS on `listener`: a task accepts connections and runs each
    /// handshake in a task of its own, bounded by [`HANDSHAKE_TIMEOUT_MS`]
    /// and [`MAX_HANDSHAKES`]. A failed handshake (plain HTTP on this
    /// port, a client that offers nothing we speak, a timeout) closes that
    /// connection and nothing else. Must be called inside a tokio runtime.
    pub fn tls(listener: TcpListener, tls: &ServerTls) -> Self {
        let local = listener
            .local_addr()
            .unwrap_or_else(|_| SocketAddr::from(([0, 0, 0, 0], 0)));
        let (ready_tx, ready_rx) = mpsc::channel(READY_QUEUE);
        let acceptor = TlsAcceptor::from(Arc::clone(&tls.config));
        tokio::spawn(accept_loop(listener, acceptor, ready_tx));
        Self {
            local,
            kind: Kind::Tls(ready_rx),
        }
    }

    /// Whether connections are TLS.
    pub fn is_tls(&self) -> bool {
        matches!(self.kind, Kind::Tls(_))
    }
}

/// Accepts until the server drops its end of `ready`.
async fn accept_loop(
    listener: TcpListener,
    acceptor: TlsAcceptor,
    ready: mpsc::Sender<(TlsStream<TcpStream>, SocketAddr)>,
) {
    let slots = Arc::new(Semaphore::new(MAX_HANDSHAKES));
    loop {
        let permit = tokio::select! {
            () = ready.closed() => return,
            p = Arc::clone(&slots).acquire_owned() => match p {
                Ok(p) => p,
                Err(_) => return,
            },
        };
        let accepted = tokio::select! {
            () = ready.closed() => return,
            a = listener.accept() => a,
        };
        let (tcp, peer) = match accepted {
            Ok(a) => a,
            // Out of descriptors and the like: back off as axum's own
            // TcpListener does, rather than spin.
            Err(_) => {
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        let _ = tcp.set_nodelay(true);
        let acceptor = acceptor.clone();
        let ready = ready.clone();
        tokio::spawn(async move {
            let timeout = Duration::from_millis(HANDSHAKE_TIMEOUT_MS);
            if let Ok(Ok(stream)) = tokio::time::timeout(timeout, acceptor.accept(tcp)).await {
                let _ = ready.send((stream, peer)).await;
            }
            drop(permit);
        });
    }
}

/// One accepted connection of an [`ApiListener`].
#[derive(Debug)]
pub enum ApiStream {
    Plain(TcpStream),
    Tls(Box<TlsStream<TcpStream>>),
}

impl axum::serve::Listener for ApiListener {
    type Io = ApiStream;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match &mut self.kind {
            Kind::Plain(listener) => {
                let (stream, addr) = axum::serve::Listener::accept(listener).await;
                (ApiStream::Plain(stream), addr)
            }
            Kind::Tls(ready) => match ready.recv().await {
                Some((stream, addr)) => (ApiStream::Tls(Box::new(stream)), addr),
                // The accept task is gone (it only ends when this
                // receiver is dropped): nothing more will come.
                None => std::future::pending().await,
            },
        }
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        Ok(self.local)
    }
}

impl AsyncRead for ApiStream {
    fn poll_read(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> std::task::Poll<io::Result<()>> {
        match self.get_mut() {
            Self::Plain(s) => std::pin::Pin::new(s).poll_read(cx, buf),
            Self::Tls(s) => std::pin::Pin::new(s.as_mut()).poll_read(cx, buf),
        }
    }
}

impl AsyncWrite for ApiStream {
    fn poll_write(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<io::Result<usize>> {
        match self.get_mut() {
            Self::Plain(s) => std::pin::Pin::new(s).poll_write(cx, buf),
            Self::Tls(s) => std::pin::Pin::new(s.as_mut()).poll_write(cx, buf),
        }
    }

    fn poll_flush(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<io::Result<()>> {
        match self.get_mut() {
            Self::Plain(s) => std::pin::Pin::new(s).poll_flush(cx),
            Self::Tls(s) => std::pin::Pin::new(s.as_mut()).poll_flush(cx),
        }
    }

    fn poll_shutdown(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<io::Result<()>> {
        match self.get_mut() {
            Self::Plain(s) => std::pin::Pin::new(s).poll_shutdown(cx),
            Self::Tls(s) => std::pin::Pin::new(s.as_mut()).poll_shutdown(cx),
        }
    }

    fn poll_write_vectored(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> std::task::Poll<io::Result<usize>> {
        match self.get_mut() {
            Self::Plain(s) => std::pin::Pin::new(s).poll_write_vectored(cx, bufs),
            Self::Tls(s) => std::pin::Pin::new(s.as_mut()).poll_write_vectored(cx, bufs),
        }
    }

    fn is_write_vectored(&self) -> bool {
        match self {
            Self::Plain(s) => s.is_write_vectored(),
            Self::Tls(s) => s.is_write_vectored(),
        }
    }
}
