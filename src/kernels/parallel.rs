//! The engine's own thread pool.
//!
//! Inference at batch 1 is a few hundred microseconds split into a handful
//! of kernel calls, so the pool is built for that: `threads - 1` workers that
//! spin briefly and then sleep on a condition variable, the calling thread
//! taking part, items handed out by one atomic counter, and no heap
//! allocation per call (a general-purpose pool's injector queue allocates).
//! Each item writes its own part of the output, so results are identical for
//! any thread count.

use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};

/// How long an idle worker spins before it sleeps: long enough to cover the
/// gap between two kernel calls of one forward pass, short enough that an
/// idle engine uses no CPU.
const SPIN: Duration = Duration::from_micros(200);

/// A fixed set of worker threads owned by one engine.
pub struct ThreadPool {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
    threads: usize,
    /// Serialises callers: one job runs at a time.
    call: Mutex<()>,
}

/// A job as the workers see it: the closure with its lifetime erased.
#[derive(Clone, Copy)]
struct Job {
    func: *const (dyn Fn(usize) + Sync),
    items: usize,
}

// SAFETY: the closure behind `func` is `Sync`, and `ThreadPool::run` keeps it
// alive until every worker has finished with it.
unsafe impl Send for Job {}

struct Shared {
    /// Bumped for every job; workers wait for it to change.
    generation: AtomicU64,
    /// Next item to hand out.
    next: AtomicUsize,
    state: Mutex<State>,
    wake: Condvar,
    done: Condvar,
}

struct State {
    job: Option<Job>,
    /// Workers still working on the current job.
    busy: usize,
    panicked: Option<Box<dyn std::any::Any + Send>>,
    shutdown: bool,
    /// Workers whose thread has started.
    started: usize,
}

impl ThreadPool {
    /// A pool that runs jobs on `threads` threads in all (the caller's plus
    /// `threads - 1` workers).
    pub fn new(threads: usize) -> Result<ThreadPool> {
        if threads == 0 {
            return Err(Error::invalid(
                "thread pool",
                "thread count must be at least 1",
            ));
        }
        let shared = Arc::new(Shared {
            generation: AtomicU64::new(0),
            next: AtomicUsize::new(0),
            state: Mutex::new(State {
                job: None,
                busy: 0,
                panicked: None,
                shutdown: false,
                started: 0,
            }),
            wake: Condvar::new(),
            done: Condvar::new(),
        });
        let mut workers = Vec::with_capacity(threads - 1);
        for index in 1..threads {
            let shared = Arc::clone(&shared);
            let handle = std::thread::Builder::new()
                .name(format!("streetcross-{index}"))
                .spawn(move || worker_loop(&shared))
                .map_err(|e| {
                    Error::invalid("thread pool", format!("cannot start a worker: {e}"))
                })?;
            workers.push(handle);
        }
        // Return only once every worker runs: std allocates while starting a
        // thread, and that must not land inside the caller's first calls.
        let mut state = lock(&shared.state);
        while state.started < threads - 1 {
            state = shared.done.wait(state).unwrap_or_else(|e| e.into_inner());
        }
        drop(state);
        Ok(ThreadPool {
            shared,
            workers,
            threads,
            call: Mutex::new(()),
        })
    }

    /// Threads that run a job, the caller's included.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Runs `func(i)` for every `i` in `0..items`, spread over the pool, and
    /// returns when all are done. Panics in `func` are re-raised here.
    pub fn run(&self, items: usize, func: &(dyn Fn(usize) + Sync)) {
        if items == 0 {
            return;
        }
        if self.workers.is_empty() || items == 1 {
            (0..items).for_each(func);
            return;
        }
        let _one_at_a_time = self.call.lock().unwrap_or_else(|e| e.into_inner());
        let shared = &*self.shared;
        // SAFETY: only the lifetime is erased. The workers dereference `func`
        // only while `busy > 0`, and this function does not return before
        // `busy` is back to zero, so `func` outlives every use.
        let func_static: *const (dyn Fn(usize) + Sync) = unsafe {
            std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), *const (dyn Fn(usize) + Sync)>(
                func,
            )
        };
        {
            let mut state = lock(&shared.state);
            state.job = Some(Job {
                func: func_static,
                items,
            });
            state.busy = self.workers.len();
            shared.next.store(0, Ordering::Relaxed);
            shared.generation.fetch_add(1, Ordering::Release);
        }
        shared.wake.notify_all();

        let mine = catch_unwind(AssertUnwindSafe(|| drain(shared, items, func)));

        let mut state = lock(&shared.state);
        while state.busy > 0 {
            state = shared.done.wait(state).unwrap_or_else(|e| e.into_inner());
        }
        state.job = None;
        let theirs = state.panicked.take();
        drop(state);
        if let Err(payload) = mine {
            resume_unwind(payload);
        }
        if let Some(payload) = theirs {
            resume_unwind(payload);
        }
    }
}

impl ThreadPool {
    /// Runs `func(i, chunks)` for every `i` in `0..items`, where `chunks[k]`
    /// is the `i`-th of `items` equal parts of `parts[k]` (part `i` of a
    /// slice of length `n` is `i*n/items .. (i+1)*n/items`). The safe way for
    /// code outside the kernels to fill per-scene parts of several buffers
    /// in parallel: the parts of different items never overlap.
    pub fn run_split<const K: usize>(
        &self,
        items: usize,
        parts: [&mut [f32]; K],
        func: &(dyn Fn(usize, [&mut [f32]; K]) + Sync),
    ) {
        let bases: [(SendPtr, usize); K] = parts.map(|p| (SendPtr(p.as_mut_ptr()), p.len()));
        self.run(items, &|i| {
            let chunks = std::array::from_fn(|k| {
                let (base, len) = bases[k];
                let (start, end) = (i * len / items, (i + 1) * len / items);
                // SAFETY: `parts[k]` is borrowed mutably for this whole call,
                // `start <= end <= len`, and the ranges of distinct items are
                // disjoint, so no element is reachable from two chunks.
                unsafe { std::slice::from_raw_parts_mut(base.0.add(start), end - start) }
            });
            func(i, chunks)
        });
    }
}

impl Drop for ThreadPool {
    fn drop(&mut self) {
        lock(&self.shared.state).shutdown = true;
        self.shared.generation.fetch_add(1, Ordering::Release);
        self.shared.wake.notify_all();
        for worker in self.workers.drain(..) {
            let _ = worker.join();
        }
    }
}

impl std::fmt::Debug for ThreadPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ThreadPool")
            .field("threads", &self.threads)
            .finish()
    }
}

fn lock(m: &Mutex<State>) -> std::sync::MutexGuard<'_, State> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Takes items from the shared counter until none are left.
fn drain(shared: &Shared, items: usize, func: &(dyn Fn(usize) + Sync)) {
    loop {
        let i = shared.next.fetch_add(1, Ordering::Relaxed);
        if i >= items {
            break;
        }
        func(i);
    }
}

fn worker_loop(shared: &Shared) {
    // Generation 0 is "no job yet"; reading the counter here instead could
    // miss a job submitted before this thread got to run.
    let mut seen = 0;
    lock(&shared.state).started += 1;
    shared.done.notify_all();
    loop {
        // Spin a little: the next kernel call of a forward pass comes soon.
        let spin_until = Instant::now() + SPIN;
        while shared.generation.load(Ordering::Acquire) == seen && Instant::now() < spin_until {
            std::hint::spin_loop();
        }
        let job = {
            let mut state = lock(&shared.state);
            while shared.generation.load(Ordering::Acquire) == seen && !state.shutdown {
                state = shared.wake.wait(state).unwrap_or_else(|e| e.into_inner());
            }
            if state.shutdown {
                return;
            }
            seen = shared.generation.load(Ordering::Acquire);
            state.job
        };
        let Some(job) = job else { continue };
        // SAFETY: `run` keeps the closure alive until `busy` drops to zero,
        // which happens only after this worker reports below.
        let func = unsafe { &*job.func };
        let result = catch_unwind(AssertUnwindSafe(|| drain(shared, job.items, func)));
        let mut state = lock(&shared.state);
        if let Err(payload) = result {
            state.panicked.get_or_insert(payload);
        }
        state.busy -= 1;
        if state.busy == 0 {
            shared.done.notify_one();
        }
    }
}

/// A raw pointer that may cross threads, for kernels whose parallel items
/// write disjoint parts of one output buffer.
#[derive(Clone, Copy, Debug)]
pub struct SendPtr(pub *mut f32);

// SAFETY: a `SendPtr` is only dereferenced by kernels that hand each item a
// disjoint region of the buffer; the pointer itself is plain data.
unsafe impl Send for SendPtr {}
// SAFETY: as above; shared access never writes the same element twice.
unsafe impl Sync for SendPtr {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_every_item_once_for_any_thread_count() {
        for threads in 1..=4 {
            let pool = ThreadPool::new(threads).unwrap();
            for items in [0usize, 1, 2, 3, 17, 1000] {
                let hits: Vec<AtomicUsize> = (0..items).map(|_| AtomicUsize::new(0)).collect();
                pool.run(items, &|i| {
                    hits[i].fetch_add(1, Ordering::Relaxed);
                });
                assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
            }
        }
    }

    #[test]
    fn worker_panic_reaches_the_caller_and_the_pool_survives() {
        let pool = ThreadPool::new(2).unwrap();
        let r = catch_unwind(AssertUnwindSafe(|| {
            pool.run(64, &|i| {
                if i == 40 {
                    panic!("boom");
                }
            })
        }));
        assert!(r.is_err());
        let count = AtomicUsize::new(0);
        pool.run(10, &|_| {
            count.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(count.load(Ordering::Relaxed), 10);
    }

    #[test]
    fn run_split_hands_each_item_its_own_parts() {
        for threads in 1..=3 {
            let pool = ThreadPool::new(threads).unwrap();
            for items in [1usize, 2, 3, 7] {
                let mut a = vec![0.0f32; 3 * items];
                let mut b = vec![0.0f32; 10];
                let mut empty: Vec<f32> = Vec::new();
                pool.run_split(items, [&mut a, &mut b, &mut empty], &|i, [a, b, e]| {
                    assert_eq!(a.len(), 3);
                    assert!(e.is_empty());
                    a.iter_mut()
                        .chain(b.iter_mut())
                        .for_each(|v| *v += i as f32 + 1.0);
                });
                for (j, v) in a.iter().enumerate() {
                    assert_eq!(*v, (j / 3) as f32 + 1.0);
                }
                // Every element of the uneven slice was written exactly once.
                for (j, v) in b.iter().enumerate() {
                    let owner = (0..items).find(|&i| (i + 1) * 10 / items > j).unwrap();
                    assert_eq!(*v, owner as f32 + 1.0);
                }
            }
        }
    }

    #[test]
    fn zero_threads_is_an_error() {
        assert!(ThreadPool::new(0).is_err());
    }
}
