//! A synchronous facade over one bucket: a private tokio runtime and an
//! `Arc<dyn ObjectStore>`, with the handful of calls the rest needs.

use std::fmt;
use std::future::Future;
use std::ops::Range;
use std::sync::Arc;
use std::time::Duration;

use bytes::Bytes;
use futures_util::StreamExt;
use object_store::aws::AmazonS3Builder;
use object_store::path::Path as ObjectPath;
use object_store::{
    Attribute, AttributeValue, Attributes, BackoffConfig, ClientOptions, GetOptions, ObjectStore,
    ObjectStoreExt, PutOptions, PutPayload, RetryConfig,
};

use crate::StoreError;

/// User metadata key of an object's SHA-256 (`x-amz-meta-sha256`).
pub const SHA256_METADATA: &str = "sha256";
/// How long a connection may take to open.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);
/// How long one request may take, a part's upload included.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(60);
/// Retries of a failed request, and how long they may go on: an
/// unreachable endpoint fails in seconds, not minutes.
pub const MAX_RETRIES: usize = 3;
pub const RETRY_TIMEOUT: Duration = Duration::from_secs(10);
/// Worker threads of the private runtime (requests are I/O bound; reading
/// and hashing files runs on its blocking pool).
const RUNTIME_WORKERS: usize = 2;

/// The S3 client's settings, read from the environment with the
/// ecosystem's names.
#[derive(Clone, PartialEq, Eq)]
pub struct ClientConfig {
    pub access_key_id: String,
    pub secret_access_key: String,
    pub session_token: Option<String>,
    /// `AWS_REGION` (default `us-east-1`).
    pub region: String,
    /// `AWS_ENDPOINT_URL`; `None` is AWS itself.
    pub endpoint: Option<String>,
    /// `AWS_ALLOW_HTTP=true`: plain http is refused otherwise.
    pub allow_http: bool,
}

impl fmt::Debug for ClientConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Never the secret in a log.
        f.debug_struct("ClientConfig")
            .field("access_key_id", &self.access_key_id)
            .field("region", &self.region)
            .field("endpoint", &self.endpoint)
            .field("allow_http", &self.allow_http)
            .finish_non_exhaustive()
    }
}

impl ClientConfig {
    /// From `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`,
    /// `AWS_SESSION_TOKEN`, `AWS_REGION`, `AWS_ENDPOINT_URL` and
    /// `AWS_ALLOW_HTTP`.
    pub fn from_env() -> Result<Self, StoreError> {
        Self::from_lookup(|name| std::env::var(name).ok())
    }

    /// As [`ClientConfig::from_env`], from any lookup (tests).
    pub fn from_lookup(get: impl Fn(&str) -> Option<String>) -> Result<Self, StoreError> {
        let get = |name: &str| get(name).filter(|v| !v.is_empty());
        let required = |name: &str| {
            get(name).ok_or_else(|| StoreError::Config {
                var: name.into(),
                message: "not set; object storage takes its credentials from AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY".into(),
            })
        };
        let allow_http = match get("AWS_ALLOW_HTTP").as_deref() {
            None | Some("false") => false,
            Some("true") => true,
            Some(other) => {
                return Err(StoreError::Config {
                    var: "AWS_ALLOW_HTTP".into(),
                    message: format!("{other:?}: expected `true` or `false`"),
                });
            }
        };
        let endpoint = get("AWS_ENDPOINT_URL");
        if let Some(e) = &endpoint {
            if e.starts_with("http://") && !allow_http {
                return Err(StoreError::Config {
                    var: "AWS_ENDPOINT_URL".into(),
                    message: format!("{e} is plain http; set AWS_ALLOW_HTTP=true to allow it"),
                });
            }
            if !(e.starts_with("http://") || e.starts_with("https://")) {
                return Err(StoreError::Config {
                    var: "AWS_ENDPOINT_URL".into(),
                    message: format!("{e:?}: expected http://HOST:PORT or https://HOST"),
                });
            }
        }
        Ok(Self {
            access_key_id: required("AWS_ACCESS_KEY_ID")?,
            secret_access_key: required("AWS_SECRET_ACCESS_KEY")?,
            session_token: get("AWS_SESSION_TOKEN"),
            region: get("AWS_REGION").unwrap_or_else(|| "us-east-1".into()),
            endpoint,
            allow_http,
        })
    }

    /// The endpoint as messages name it.
    pub fn endpoint_name(&self) -> String {
        self.endpoint
            .clone()
            .unwrap_or_else(|| format!("https://s3.{}.amazonaws.com", self.region))
    }
}

/// What a HEAD of an object says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjectInfo {
    pub size_bytes: u64,
    /// The `sha256` user metadata, when the object has it.
    pub sha256: Option<String>,
}

/// One bucket, used from plain threads.
pub struct Bucket {
    runtime: Arc<tokio::runtime::Runtime>,
    store: Arc<dyn ObjectStore>,
    name: String,
    endpoint: String,
}

impl fmt::Debug for Bucket {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Bucket")
            .field("name", &self.name)
            .field("endpoint", &self.endpoint)
            .finish_non_exhaustive()
    }
}

impl Bucket {
    /// `bucket` with the client settings of the environment.
    pub fn from_env(bucket: &str) -> Result<Self, StoreError> {
        Self::connect(bucket, &ClientConfig::from_env()?)
    }

    /// `bucket` through an S3 client with bounded timeouts and retries.
    pub fn connect(bucket: &str, config: &ClientConfig) -> Result<Self, StoreError> {
        let options = ClientOptions::new()
            .with_allow_http(config.allow_http)
            .with_connect_timeout(CONNECT_TIMEOUT)
            .with_timeout(REQUEST_TIMEOUT);
        let retry = RetryConfig {
            backoff: BackoffConfig {
                init_backoff: Duration::from_millis(100),
                max_backoff: Duration::from_secs(2),
                base: 2.0,
            },
            max_retries: MAX_RETRIES,
            retry_timeout: RETRY_TIMEOUT,
        };
        let mut builder = AmazonS3Builder::new()
            .with_bucket_name(bucket)
            .with_region(&config.region)
            .with_access_key_id(&config.access_key_id)
            .with_secret_access_key(&config.secret_access_key)
            .with_allow_http(config.allow_http)
            .with_client_options(options)
            .with_retry(retry);
        if let Some(token) = &config.session_token {
            builder = builder.with_token(token);
        }
        if let Some(endpoint) = &config.endpoint {
            builder = builder.with_endpoint(endpoint);
        }
        let store = builder.build().map_err(|e| StoreError::Config {
            var: "AWS_*".into(),
            message: e.to_string(),
        })?;
        Self::from_store(Arc::new(store), bucket, &config.endpoint_name())
    }

    /// Any object store as a bucket (object_store's `InMemory` in tests).
    pub fn from_store(
        store: Arc<dyn ObjectStore>,
        name: &str,
        endpoint: &str,
    ) -> Result<Self, StoreError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(RUNTIME_WORKERS)
            .thread_name("lightstage-store")
            .enable_all()
            .build()
            .map_err(StoreError::Runtime)?;
        Ok(Self {
            runtime: Arc::new(runtime),
            store,
            name: name.to_owned(),
            endpoint: endpoint.to_owned(),
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    pub fn store(&self) -> &Arc<dyn ObjectStore> {
        &self.store
    }

    pub(crate) fn handle(&self) -> tokio::runtime::Handle {
        self.runtime.handle().clone()
    }

    /// `s3://BUCKET/KEY`, for messages.
    pub fn url(&self, key: &str) -> String {
        format!("s3://{}/{key}", self.name)
    }

    /// Runs `f` on the private runtime and waits for it. Called where a
    /// tokio runtime is entered (an async task, `spawn_blocking`), where
    /// blocking on another runtime would panic, it waits from a scoped
    /// thread of its own instead.
    pub fn block_on<F>(&self, f: F) -> Result<F::Output, StoreError>
    where
        F: Future + Send,
        F::Output: Send,
    {
        if tokio::runtime::Handle::try_current().is_err() {
            return Ok(self.runtime.block_on(f));
        }
        std::thread::scope(|scope| {
            scope
                .spawn(|| self.runtime.block_on(f))
                .join()
                .map_err(|_| StoreError::Runtime(std::io::Error::other("a store request panicked")))
        })
    }

    pub(crate) fn object_err(&self, key: &str, e: &object_store::Error) -> StoreError {
        StoreError::Object {
            url: self.url(key),
            message: describe(&self.endpoint, e),
        }
    }

    /// A read that needs the bucket and the credentials but writes nothing:
    /// one listing of `prefix`. An unreachable endpoint, wrong credentials
    /// or a missing bucket fail here, named.
    pub fn preflight(&self, prefix: &str) -> Result<(), StoreError> {
        let path = ObjectPath::from(prefix);
        let listing = self.block_on(async { self.store.list_with_delimiter(Some(&path)).await })?;
        listing.map(|_| ()).map_err(|e| StoreError::Preflight {
            endpoint: self.endpoint.clone(),
            bucket: self.name.clone(),
            message: describe(&self.endpoint, &e),
        })
    }

    /// Size and `sha256` metadata of `key`; `None` when there is no such object.
    pub fn head(&self, key: &str) -> Result<Option<ObjectInfo>, StoreError> {
        self.block_on(head(self.store.as_ref(), key))?
            .map_err(|e| self.object_err(key, &e))
    }

    /// Bytes `range` of `key`.
    pub fn get_range(&self, key: &str, range: Range<u64>) -> Result<Bytes, StoreError> {
        let path = ObjectPath::from(key);
        self.block_on(async { self.store.get_range(&path, range).await })?
            .map_err(|e| self.object_err(key, &e))
    }

    /// The whole object, refused when longer than `limit_bytes`; `None`
    /// when there is no such object.
    pub fn get_small(&self, key: &str, limit_bytes: u64) -> Result<Option<Bytes>, StoreError> {
        self.block_on(get_small(self.store.as_ref(), key, limit_bytes))?
            .map_err(|e| match e {
                SmallGetError::Store(e) => self.object_err(key, &e),
                SmallGetError::TooLong(n) => StoreError::Object {
                    url: self.url(key),
                    message: format!("{n} bytes, more than the {limit_bytes} a manifest may have"),
                },
            })
    }

    /// Writes a small object in one request, its SHA-256 as metadata.
    pub fn put_small(&self, key: &str, bytes: Bytes) -> Result<(), StoreError> {
        self.block_on(put_small(self.store.as_ref(), key, bytes))?
            .map_err(|e| self.object_err(key, &e))
    }

    /// Every key under `prefix` with its size, sorted.
    pub fn list(&self, prefix: &str) -> Result<Vec<(String, u64)>, StoreError> {
        let path = ObjectPath::from(prefix);
        let listed = self.block_on(async {
            let mut out = Vec::new();
            let mut stream = self.store.list(Some(&path));
            while let Some(meta) = stream.next().await {
                let meta = meta?;
                out.push((meta.location.to_string(), meta.size));
            }
            Ok::<_, object_store::Error>(out)
        })?;
        let mut listed = listed.map_err(|e| self.object_err(prefix, &e))?;
        listed.sort();
        Ok(listed)
    }
}

pub(crate) async fn head(
    store: &dyn ObjectStore,
    key: &str,
) -> Result<Option<ObjectInfo>, object_store::Error> {
    let path = ObjectPath::from(key);
    let options = GetOptions {
        head: true,
        ..GetOptions::default()
    };
    match store.get_opts(&path, options).await {
        Ok(r) => Ok(Some(ObjectInfo {
            size_bytes: r.meta.size,
            sha256: r
                .attributes
                .get(&Attribute::Metadata(SHA256_METADATA.into()))
                .map(|v| v.as_ref().to_owned()),
        })),
        Err(object_store::Error::NotFound { .. }) => Ok(None),
        Err(e) => Err(e),
    }
}

pub(crate) enum SmallGetError {
    Store(object_store::Error),
    TooLong(u64),
}

pub(crate) async fn get_small(
    store: &dyn ObjectStore,
    key: &str,
    limit_bytes: u64,
) -> Result<Option<Bytes>, SmallGetError> {
    let path = ObjectPath::from(key);
    let r = match store.get(&path).await {
        Ok(r) => r,
        Err(object_store::Error::NotFound { .. }) => return Ok(None),
        Err(e) => return Err(SmallGetError::Store(e)),
    };
    if r.meta.size > limit_bytes {
        return Err(SmallGetError::TooLong(r.meta.size));
    }
    r.bytes().await.map(Some).map_err(SmallGetError::Store)
}

/// The attributes every pushed object carries.
pub(crate) fn sha256_attributes(sha256: &str) -> Attributes {
    let mut attributes = Attributes::new();
    attributes.insert(
        Attribute::Metadata(SHA256_METADATA.into()),
        AttributeValue::from(sha256.to_owned()),
    );
    attributes
}

pub(crate) async fn put_small(
    store: &dyn ObjectStore,
    key: &str,
    bytes: Bytes,
) -> Result<(), object_store::Error> {
    let sha = crate::digest::sha256_hex(&bytes);
    let options = PutOptions {
        attributes: sha256_attributes(&sha),
        ..PutOptions::default()
    };
    store
        .put_opts(&ObjectPath::from(key), PutPayload::from(bytes), options)
        .await
        .map(|_| ())
}

/// An object store error in words, with what it most likely means: the
/// S3 error codes of a missing bucket and of wrong credentials, and a
/// connection that could not be made.
pub(crate) fn describe(endpoint: &str, e: &object_store::Error) -> String {
    let mut text = e.to_string();
    let mut source = std::error::Error::source(e);
    while let Some(s) = source {
        let s_text = s.to_string();
        if !text.contains(&s_text) {
            text.push_str(": ");
            text.push_str(&s_text);
        }
        source = s.source();
    }
    let hint = if text.contains("NoSuchBucket") {
        "no such bucket"
    } else if text.contains("InvalidAccessKeyId")
        || text.contains("SignatureDoesNotMatch")
        || text.contains("AccessDenied")
        || text.contains("Forbidden")
        || matches!(
            e,
            object_store::Error::PermissionDenied { .. }
                | object_store::Error::Unauthenticated { .. }
        )
    {
        "access denied: check AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY and the key's rights on the bucket"
    } else if text.contains("error sending request")
        || text.contains("onnection refused")
        || text.contains("timed out")
        || text.contains("connect")
    {
        return format!("endpoint {endpoint} is unreachable: {text}");
    } else {
        return text;
    };
    format!("{hint} ({text})")
}
