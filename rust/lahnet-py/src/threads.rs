//! The library's own rayon pool: sized by `set_num_threads` (0 = `RAYON_NUM_THREADS`, else
//! one thread per CPU) and rebuilt in a forked child.
//!
//! rayon's worker threads do not survive `fork()`; a child (a PyTorch DataLoader worker)
//! that used the parent's pool would wait forever. The pool is therefore keyed by the
//! process id: a child sees a foreign pid and builds a fresh pool, leaking the parent's
//! (its threads do not exist in the child, so it must not be dropped).

use rayon::{ThreadPool, ThreadPoolBuildError, ThreadPoolBuilder};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

struct Pool {
    pid: u32,
    requested: usize,
    pool: Arc<ThreadPool>,
}

static POOL: Mutex<Option<Pool>> = Mutex::new(None);
static REQUESTED: AtomicUsize = AtomicUsize::new(0);

/// Threads for later calls; 0 restores the default.
pub fn set_num_threads(n: usize) {
    REQUESTED.store(n, Ordering::SeqCst);
}

pub fn pool() -> Result<Arc<ThreadPool>, ThreadPoolBuildError> {
    let pid = std::process::id();
    let requested = REQUESTED.load(Ordering::SeqCst);
    let mut slot = POOL.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(p) = slot.as_ref() {
        if p.pid == pid && p.requested == requested {
            return Ok(p.pool.clone());
        }
    }
    if let Some(old) = slot.take() {
        if old.pid != pid {
            std::mem::forget(old.pool);
        }
    }
    let pool = Arc::new(
        ThreadPoolBuilder::new()
            .num_threads(requested)
            .thread_name(|i| format!("lahnet-{i}"))
            .build()?,
    );
    *slot = Some(Pool {
        pid,
        requested,
        pool: pool.clone(),
    });
    Ok(pool)
}
