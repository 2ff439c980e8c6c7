//! The push's memory bound: every buffer that holds file bytes is granted
//! from one budget of `max_memory_bytes`, so whatever the take's size the
//! bytes held at once never exceed it.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use crate::StoreError;

/// S3's smallest part (every part but the last must be at least this).
pub const MIN_PART_BYTES: u64 = 5 << 20;
/// Largest part the push uses (larger ones gain nothing on a LAN and hold
/// more memory per request).
pub const MAX_PART_BYTES: u64 = 32 << 20;
/// Unit of the budget's permits.
const UNIT_BYTES: u64 = 1 << 10;
/// Largest memory bound accepted (1 TiB: far beyond any sane setting, and
/// its permits fit a semaphore).
pub const MAX_MEMORY_BYTES: u64 = 1 << 40;
/// Largest number of parallel requests.
pub const MAX_CONCURRENCY: usize = 256;

/// How a push spends its memory bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryPlan {
    pub max_memory_bytes: u64,
    /// Bytes of one multipart part (and the largest object sent in one PUT).
    pub part_bytes: u64,
    /// Requests in flight at most.
    pub concurrency: usize,
}

impl MemoryPlan {
    /// Parts of `max_memory_bytes / concurrency` within S3's 5 MiB minimum
    /// and our 32 MiB maximum; refused when not even one 5 MiB part fits.
    pub fn new(max_memory_bytes: u64, concurrency: usize) -> Result<Self, StoreError> {
        if !(MIN_PART_BYTES..=MAX_MEMORY_BYTES).contains(&max_memory_bytes) {
            return Err(StoreError::Option {
                option: "max_memory_bytes",
                found: max_memory_bytes.to_string(),
                limit: format!(
                    "{MIN_PART_BYTES}..={MAX_MEMORY_BYTES} (one S3 part of 5 MiB must fit)"
                ),
            });
        }
        if !(1..=MAX_CONCURRENCY).contains(&concurrency) {
            return Err(StoreError::Option {
                option: "concurrency",
                found: concurrency.to_string(),
                limit: format!("1..={MAX_CONCURRENCY}"),
            });
        }
        let part_bytes = (max_memory_bytes / concurrency as u64)
            .clamp(MIN_PART_BYTES, MAX_PART_BYTES)
            .min(max_memory_bytes);
        Ok(Self {
            max_memory_bytes,
            part_bytes,
            concurrency,
        })
    }
}

/// Grants buffers from the bound, waiting while it is spent; records the
/// most it ever granted at once.
#[derive(Debug)]
pub struct Budget {
    permits: Arc<Semaphore>,
    total_bytes: u64,
    in_use_bytes: Arc<AtomicU64>,
    peak_bytes: Arc<AtomicU64>,
}

/// A granted buffer's share of the bound, returned on drop.
#[derive(Debug)]
pub struct Grant {
    _permit: OwnedSemaphorePermit,
    bytes: u64,
    in_use_bytes: Arc<AtomicU64>,
}

impl Drop for Grant {
    fn drop(&mut self) {
        self.in_use_bytes.fetch_sub(self.bytes, Ordering::SeqCst);
    }
}

impl Budget {
    pub fn new(total_bytes: u64) -> Self {
        let units = (total_bytes / UNIT_BYTES) as usize;
        Self {
            permits: Arc::new(Semaphore::new(units)),
            total_bytes: units as u64 * UNIT_BYTES,
            in_use_bytes: Arc::new(AtomicU64::new(0)),
            peak_bytes: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Waits until `bytes` (rounded up to 1 KiB) fit, then grants them.
    /// More than the whole bound is granted as the whole bound, so a
    /// caller never waits forever (callers never ask for more).
    pub async fn grant(&self, bytes: u64) -> Grant {
        let rounded = bytes.div_ceil(UNIT_BYTES).max(1) * UNIT_BYTES;
        let rounded = rounded.min(self.total_bytes);
        let units = (rounded / UNIT_BYTES) as u32;
        let permit = self
            .permits
            .clone()
            .acquire_many_owned(units)
            .await
            .expect("the budget's semaphore is never closed");
        let now = self.in_use_bytes.fetch_add(rounded, Ordering::SeqCst) + rounded;
        self.peak_bytes.fetch_max(now, Ordering::SeqCst);
        Grant {
            _permit: permit,
            bytes: rounded,
            in_use_bytes: self.in_use_bytes.clone(),
        }
    }

    /// The most bytes granted at once so far.
    pub fn peak_bytes(&self) -> u64 {
        self.peak_bytes.load(Ordering::SeqCst)
    }
}

/// Buffers below this size are allocated for the occasion; larger ones
/// come from the [`BufferPool`].
pub const POOLED_MIN_BYTES: u64 = 1 << 20;

/// Buffers of one size (a part's), reused rather than freed: the
/// allocator keeps freed multi-megabyte blocks in per-thread arenas, so
/// fresh buffers for every part made the RSS creep up over a long push.
/// A buffer is granted its full size from the [`Budget`] for as long as it
/// is read into or sent (the request's payload is dropped when the request
/// ends), so the pool never holds more buffers than the bound granted at
/// once.
#[derive(Debug)]
pub struct BufferPool {
    buffer_bytes: usize,
    free: std::sync::Mutex<Vec<Vec<u8>>>,
}

impl BufferPool {
    pub fn new(buffer_bytes: u64) -> Arc<Self> {
        Arc::new(Self {
            buffer_bytes: buffer_bytes as usize,
            free: std::sync::Mutex::new(Vec::new()),
        })
    }

    pub fn buffer_bytes(&self) -> u64 {
        self.buffer_bytes as u64
    }

    /// A buffer of `len` bytes (at most the pool's size).
    pub fn take(self: &Arc<Self>, len: usize) -> Buffer {
        let len = len.min(self.buffer_bytes);
        let mut vec = self
            .free
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pop()
            .unwrap_or_else(|| Vec::with_capacity(self.buffer_bytes));
        vec.resize(len, 0);
        Buffer {
            vec,
            pool: Some(self.clone()),
        }
    }

    /// Buffers waiting for reuse.
    pub fn idle(&self) -> usize {
        self.free.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

/// File bytes in memory: from a pool, or allocated for a small object.
/// `Bytes::from_owner` sends it without a copy.
#[derive(Debug)]
pub struct Buffer {
    vec: Vec<u8>,
    pool: Option<Arc<BufferPool>>,
}

impl Buffer {
    /// A buffer of its own for `len` bytes (small objects).
    pub fn unpooled(len: usize) -> Self {
        Self {
            vec: vec![0u8; len],
            pool: None,
        }
    }

    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut self.vec
    }
}

impl AsRef<[u8]> for Buffer {
    fn as_ref(&self) -> &[u8] {
        &self.vec
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        if let Some(pool) = &self.pool {
            let mut vec = std::mem::take(&mut self.vec);
            vec.clear();
            pool.free
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(vec);
        }
    }
}

/// A buffer for `len` bytes and its grant: pooled (granted the pool's
/// whole buffer size) when large, its own (granted `len`) when small. The
/// caller holds the grant until the buffer's request has ended.
pub async fn buffer(budget: &Budget, pool: &Arc<BufferPool>, len: u64) -> (Buffer, Grant) {
    if len < POOLED_MIN_BYTES || len > pool.buffer_bytes() {
        let grant = budget.grant(len).await;
        (Buffer::unpooled(len as usize), grant)
    } else {
        let grant = budget.grant(pool.buffer_bytes()).await;
        (pool.take(len as usize), grant)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_split_the_bound_between_the_requests_within_s3_limits() {
        let mib = 1u64 << 20;
        let plan = MemoryPlan::new(256 * mib, 8).unwrap();
        assert_eq!(plan.part_bytes, 32 * mib);
        let plan = MemoryPlan::new(32 * mib, 8).unwrap();
        assert_eq!(plan.part_bytes, 5 * mib, "S3's minimum part wins");
        let plan = MemoryPlan::new(1 << 34, 4).unwrap();
        assert_eq!(plan.part_bytes, 32 * mib, "our maximum part wins");
        let err = MemoryPlan::new(4 * mib, 8).unwrap_err().to_string();
        assert!(
            err.contains("max_memory_bytes") && err.contains("5242880"),
            "{err}"
        );
        let err = MemoryPlan::new(64 * mib, 0).unwrap_err().to_string();
        assert!(err.contains("concurrency"), "{err}");
    }

    #[test]
    fn grants_wait_for_the_bound_and_return_on_drop() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let budget = Budget::new(10 << 10);
            let a = budget.grant(6 << 10).await;
            let b = budget.grant(3 << 10).await;
            // 1 KiB is left: a 2 KiB grant must wait until one is dropped.
            let waiting = budget.grant(2 << 10);
            tokio::pin!(waiting);
            assert!(
                futures_util::poll!(&mut waiting).is_pending(),
                "granted beyond the bound"
            );
            drop(a);
            let c = waiting.await;
            assert_eq!(budget.peak_bytes(), 9 << 10);
            drop((b, c));
            // One byte is a whole unit; more than the bound is the bound.
            let d = budget.grant(1).await;
            assert_eq!(budget.peak_bytes(), 9 << 10);
            drop(d);
            let e = budget.grant(1 << 30).await;
            assert_eq!(budget.peak_bytes(), 10 << 10);
            drop(e);
        });
    }

    #[test]
    fn pooled_buffers_are_reused_and_never_outnumber_the_grants() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let part = 2u64 << 20;
            let budget = Budget::new(3 * part);
            let pool = BufferPool::new(part);
            let mut held = Vec::new();
            for _ in 0..3 {
                held.push(buffer(&budget, &pool, part).await);
            }
            // The last part of a file is shorter but holds a whole buffer.
            let short = buffer(&budget, &pool, part / 2);
            tokio::pin!(short);
            assert!(futures_util::poll!(&mut short).is_pending());
            held.pop();
            assert_eq!(pool.idle(), 1);
            let short = short.await;
            assert_eq!(short.0.as_ref().len(), (part / 2) as usize);
            assert_eq!(pool.idle(), 0, "the freed buffer was reused");
            drop((held, short));
            assert_eq!(pool.idle(), 3);
            assert_eq!(budget.peak_bytes(), 3 * part);
            // Small objects get buffers of their own, granted their size.
            let small = buffer(&budget, &pool, 4096).await;
            assert_eq!(small.0.as_ref().len(), 4096);
            drop(small);
            assert_eq!(pool.idle(), 3);
        });
    }
}
