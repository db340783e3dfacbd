//! The one worker pool: named OS threads taking work from a FIFO queue. Training units, batch
//! runs and dynamics trainings run here, never on the async runtime; each thread flushes
//! denormals first (hrl-agent's threading rule) and stops at [`WorkQueue::stop`].

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;

use crate::error::ServerError;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Work waiting for a thread, and the flag that tells the threads to stop.
#[derive(Debug)]
pub struct WorkQueue<T> {
    items: Mutex<VecDeque<T>>,
    wake: Condvar,
    stopping: AtomicBool,
}

impl<T> WorkQueue<T> {
    /// A queue holding `items`, in order.
    pub fn new(items: impl IntoIterator<Item = T>) -> Self {
        Self {
            items: Mutex::new(items.into_iter().collect()),
            wake: Condvar::new(),
            stopping: AtomicBool::new(false),
        }
    }

    /// Appends `items` and wakes the threads.
    pub fn extend(&self, items: impl IntoIterator<Item = T>) {
        lock(&self.items).extend(items);
        self.wake.notify_all();
    }

    /// How many items wait.
    pub fn len(&self) -> usize {
        lock(&self.items).len()
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether [`stop`](Self::stop) was called: long work checks it between slices.
    pub fn is_stopping(&self) -> bool {
        self.stopping.load(Ordering::Acquire)
    }

    /// Tells every thread to stop after its current item; waiting items stay unrun.
    pub fn stop(&self) {
        self.stopping.store(true, Ordering::Release);
        // Taking the lock orders the flag before any thread's next wait.
        drop(lock(&self.items));
        self.wake.notify_all();
    }

    /// The next item, waiting for one; `None` once stopping.
    fn next(&self) -> Option<T> {
        let mut q = lock(&self.items);
        loop {
            if self.is_stopping() {
                return None;
            }
            if let Some(item) = q.pop_front() {
                return Some(item);
            }
            q = self.wake.wait(q).unwrap_or_else(PoisonError::into_inner);
        }
    }
}

/// Spawns a named worker thread that flushes denormals, then runs `f`.
pub fn spawn_worker(
    name: String,
    f: impl FnOnce() + Send + 'static,
) -> Result<JoinHandle<()>, ServerError> {
    std::thread::Builder::new()
        .name(name.clone())
        .spawn(move || {
            // MXCSR is per thread (hrl-agent's threading rules).
            hrl_agent::enable_flush_denormals();
            f();
        })
        .map_err(|e| ServerError::io(format!("spawning worker thread {name}"), e))
}

/// A fixed number of threads, each taking items from one queue until it stops.
#[derive(Debug)]
pub struct WorkerPool {
    kind: &'static str,
    threads: Mutex<Vec<JoinHandle<()>>>,
}

impl WorkerPool {
    /// A pool with no threads yet (for managers that queue work before starting them).
    pub fn empty(kind: &'static str) -> Self {
        Self {
            kind,
            threads: Mutex::new(Vec::new()),
        }
    }

    /// Starts `n` threads named `hrl-<kind>-<i>`. Each takes the next item of `queue(&shared)`
    /// and runs `run(&shared, item)`, until the queue stops.
    pub fn start<S, T>(
        kind: &'static str,
        n: usize,
        shared: &Arc<S>,
        queue: fn(&S) -> &WorkQueue<T>,
        run: fn(&S, T),
    ) -> Result<Self, ServerError>
    where
        S: Send + Sync + 'static,
        T: Send + 'static,
    {
        let pool = Self {
            kind,
            threads: Mutex::new(Vec::with_capacity(n)),
        };
        for i in 0..n {
            let shared = Arc::clone(shared);
            let handle = spawn_worker(format!("hrl-{kind}-{i}"), move || {
                while let Some(item) = queue(&shared).next() {
                    run(&shared, item);
                }
            })?;
            lock(&pool.threads).push(handle);
        }
        tracing::info!(workers = n, "{kind} workers started");
        Ok(pool)
    }

    /// Waits for every thread to end (call [`WorkQueue::stop`] first). Blocking.
    pub fn join(&self) {
        let handles: Vec<_> = lock(&self.threads).drain(..).collect();
        let n = handles.len();
        for h in handles {
            if h.join().is_err() {
                tracing::error!("a {} worker thread had panicked", self.kind);
            }
        }
        if n > 0 {
            tracing::info!(stopped = n, "{} workers stopped", self.kind);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicU64;

    use super::*;

    struct Sum {
        queue: WorkQueue<u64>,
        total: AtomicU64,
    }

    #[test]
    fn threads_take_every_item_then_stop() -> Result<(), ServerError> {
        let shared = Arc::new(Sum {
            queue: WorkQueue::new([1, 2, 3]),
            total: AtomicU64::new(0),
        });
        let pool = WorkerPool::start(
            "test",
            2,
            &shared,
            |s| &s.queue,
            |s, n| {
                s.total.fetch_add(n, Ordering::Relaxed);
            },
        )?;
        shared.queue.extend([4]);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while shared.total.load(Ordering::Relaxed) < 10 && std::time::Instant::now() < deadline {
            std::thread::yield_now();
        }
        shared.queue.stop();
        pool.join();
        assert_eq!(shared.total.load(Ordering::Relaxed), 10);
        assert!(shared.queue.is_stopping());
        Ok(())
    }
}
