//! The engine's own thread pool.
//!
//! Inference at batch 1 is a few hundred microseconds split into a handful
//! of kernel calls, so the pool is built for that: `threads - 1` workers that
//! spin briefly and then sleep on a condition variable, the calling thread
//! taking part, and no heap allocation per call (a general-purpose pool's
//! injector queue allocates).
//!
//! Items are handed out by atomic counters, one per thread: thread `t` first
//! takes items from its own share, the `t`-th of `threads` equal ranges, in
//! order, then helps the others with what they have left. So when one call
//! writes an image row by row and the next reads it, each thread mostly
//! reads the rows it wrote itself, from its own cache, while a thread slowed
//! down by the machine still gets its share done for it.
//!
//! A call waits for its *items*, never for its workers: each counter carries
//! the call's tag beside the index, so a worker that wakes after the call
//! has ended (the OS ran another process on its core) claims nothing and
//! cannot touch the finished call's closure. On a loaded machine the caller
//! then simply does the whole job itself, at single-thread speed, instead of
//! waiting a scheduler time slice for a worker that only had to say "done".
//! Spinning workers yield the core between short spins, so they take little
//! from a caller or another process that shares it.
//! Each item writes its own part of the output, so results are identical for
//! any thread count.

use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};

/// How long an idle worker waits for the next call before it sleeps: long
/// enough to cover the gap between two kernel calls of one forward pass,
/// short enough that an idle engine uses no CPU.
const SPIN: Duration = Duration::from_micros(200);

/// How long the caller spins for the last items before it sleeps.
const CALLER_SPIN: Duration = Duration::from_micros(50);

/// Busy-wait rounds between two `yield_now` while waiting: about a
/// microsecond of spinning, then the core goes to anyone else who wants it.
const SPINS_PER_YIELD: u32 = 64;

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
    /// The job's tag in the share counters.
    tag: u64,
}

// SAFETY: the closure behind `func` is `Sync`, and it is dereferenced only
// for an item claimed under the job's tag, which `ThreadPool::run` waits for
// before it returns.
unsafe impl Send for Job {}

struct Shared {
    /// Bumped for every job (and at shutdown); workers wait for it to change.
    generation: AtomicU64,
    /// Per thread (the caller is 0): the job's tag in the high 32 bits and
    /// the next item of this thread's share in the low 32.
    next: Box<[ShareCounter]>,
    /// Items of the current job finished (or panicked).
    completed: AtomicUsize,
    state: Mutex<State>,
    wake: Condvar,
    done: Condvar,
}

struct State {
    /// The current job (or the last one, whose tag no counter carries any
    /// more).
    job: Option<Job>,
    /// Workers asleep on `wake` that no call has woken yet.
    sleeping: usize,
    panicked: Option<Box<dyn std::any::Any + Send>>,
    shutdown: bool,
    /// Workers whose thread has started.
    started: usize,
}

/// Index bits of a share counter; the tag takes the rest.
const INDEX_BITS: u32 = 32;
const INDEX_MASK: u64 = (1 << INDEX_BITS) - 1;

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
            next: (0..threads).map(|_| ShareCounter::default()).collect(),
            completed: AtomicUsize::new(0),
            state: Mutex::new(State {
                job: None,
                sleeping: 0,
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
                .spawn(move || worker_loop(&shared, index))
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
    /// returns when all are done. Panics in `func` are re-raised here (after
    /// every other item has run).
    pub fn run(&self, items: usize, func: &(dyn Fn(usize) + Sync)) {
        if items == 0 {
            return;
        }
        if self.workers.is_empty() || items == 1 || items as u64 > INDEX_MASK {
            (0..items).for_each(func);
            return;
        }
        let _one_at_a_time = self.call.lock().unwrap_or_else(|e| e.into_inner());
        let shared = &*self.shared;
        // SAFETY: only the lifetime is erased. `func` is dereferenced only
        // for items claimed under this job's tag, and this function returns
        // only once all `items` of them are finished; after that no counter
        // carries the tag, so no later claim can reach `func`.
        let func_static: *const (dyn Fn(usize) + Sync) = unsafe {
            std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), *const (dyn Fn(usize) + Sync)>(
                func,
            )
        };
        let wake = {
            let mut state = lock(&shared.state);
            let generation = shared.generation.load(Ordering::Relaxed) + 1;
            let tag = generation & INDEX_MASK;
            state.job = Some(Job {
                func: func_static,
                items,
                tag,
            });
            shared.completed.store(0, Ordering::Relaxed);
            for (t, next) in shared.next.iter().enumerate() {
                let start = share(t, self.threads, items).start as u64;
                next.0.store((tag << INDEX_BITS) | start, Ordering::Relaxed);
            }
            shared.generation.store(generation, Ordering::Release);
            // Each sleeper is woken once; a worker the OS has not run yet
            // since is not woken again by every following call.
            std::mem::take(&mut state.sleeping) > 0
        };
        if wake {
            shared.wake.notify_all();
        }

        let job = Job {
            func: func_static,
            items,
            tag: shared.generation.load(Ordering::Relaxed) & INDEX_MASK,
        };
        let mine = drain(shared, 0, job, func);

        let mut spins = 0u32;
        let spin_until = Instant::now() + CALLER_SPIN;
        while shared.completed.load(Ordering::Acquire) < items && Instant::now() < spin_until {
            pause(&mut spins);
        }
        let mut state = lock(&shared.state);
        // The thread finishing the last item takes this lock before it
        // notifies, so it cannot notify between this check and the wait.
        while shared.completed.load(Ordering::Acquire) < items {
            state = shared.done.wait(state).unwrap_or_else(|e| e.into_inner());
        }
        let theirs = state.panicked.take();
        drop(state);
        if let Some(payload) = mine.or(theirs) {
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

/// One step of a wait: a busy-wait hint, and every `SPINS_PER_YIELD` steps
/// the core to whoever else is runnable on it.
#[inline]
fn pause(spins: &mut u32) {
    *spins += 1;
    if spins.is_multiple_of(SPINS_PER_YIELD) {
        std::thread::yield_now();
    } else {
        std::hint::spin_loop();
    }
}

/// A thread's next item, alone on its cache line so that claiming from
/// one's own share does not contend with the other threads.
#[derive(Default)]
#[repr(align(64))]
struct ShareCounter(AtomicU64);

/// Thread `t`'s share of `items`: the `t`-th of `threads` equal ranges.
fn share(t: usize, threads: usize, items: usize) -> std::ops::Range<usize> {
    (t * items / threads)..((t + 1) * items / threads)
}

/// Claims the next item of share `t` for the job tagged `tag`: `None` once
/// the share is exhausted or the counter belongs to another job.
fn claim(counter: &AtomicU64, tag: u64, end: usize) -> Option<usize> {
    let mut current = counter.load(Ordering::Relaxed);
    loop {
        let index = (current & INDEX_MASK) as usize;
        if current >> INDEX_BITS != tag || index >= end {
            return None;
        }
        // Acquire: the job's data, published before the counter was tagged,
        // is visible to whoever claims under the tag.
        match counter.compare_exchange_weak(
            current,
            current + 1,
            Ordering::Acquire,
            Ordering::Relaxed,
        ) {
            Ok(_) => return Some(index),
            Err(seen) => current = seen,
        }
    }
}

/// Runs the items of thread `me`'s share, then those left in the others'
/// (each claim moves a counter forward, so every item is claimed once).
/// Every claimed item counts as completed, panicked or not; the caller
/// gets its first panic's payload back, a worker's goes to the shared state.
fn drain(
    shared: &Shared,
    me: usize,
    job: Job,
    func: &(dyn Fn(usize) + Sync),
) -> Option<Box<dyn std::any::Any + Send>> {
    let threads = shared.next.len();
    let mut panicked = None;
    for t in (me..threads).chain(0..me) {
        let end = share(t, threads, job.items).end;
        while let Some(i) = claim(&shared.next[t].0, job.tag, end) {
            if let Err(payload) = catch_unwind(AssertUnwindSafe(|| func(i))) {
                if me == 0 {
                    panicked.get_or_insert(payload);
                } else {
                    // Before the item counts as completed, so that the
                    // caller finds it when it wakes.
                    lock(&shared.state).panicked.get_or_insert(payload);
                }
            }
            // Release: this item's writes happen before the caller, which
            // acquires `completed`, returns.
            if shared.completed.fetch_add(1, Ordering::AcqRel) + 1 == job.items && me != 0 {
                // Under the lock, so the caller is either before its check
                // of `completed` (and sees it) or waiting (and is woken).
                let _state = lock(&shared.state);
                shared.done.notify_one();
            }
        }
    }
    panicked
}

fn worker_loop(shared: &Shared, me: usize) {
    // Generation 0 is "no job yet"; reading the counter here instead could
    // miss a job submitted before this thread got to run.
    let mut seen = 0;
    lock(&shared.state).started += 1;
    shared.done.notify_all();
    loop {
        // Wait a little: the next kernel call of a forward pass comes soon.
        let mut spins = 0u32;
        let spin_until = Instant::now() + SPIN;
        while shared.generation.load(Ordering::Acquire) == seen && Instant::now() < spin_until {
            pause(&mut spins);
        }
        let job = {
            let mut state = lock(&shared.state);
            while shared.generation.load(Ordering::Acquire) == seen && !state.shutdown {
                state.sleeping += 1;
                state = shared.wake.wait(state).unwrap_or_else(|e| e.into_inner());
            }
            if state.shutdown {
                return;
            }
            seen = shared.generation.load(Ordering::Acquire);
            state.job
        };
        let Some(job) = job else { continue };
        if job.tag != seen & INDEX_MASK {
            continue;
        }
        // SAFETY: the closure is only called for items claimed under the
        // job's tag, and `run` does not return before those are finished.
        let func = unsafe { &*job.func };
        drain(shared, me, job, func);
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
    fn a_stalled_threads_share_is_done_by_the_others() {
        let pool = ThreadPool::new(2).unwrap();
        let done = AtomicUsize::new(0);
        pool.run(8, &|i| {
            if i == 0 {
                // Item 0 opens the caller's share (0..4): it waits until the
                // other thread has run all seven other items, its own 4..8
                // and the rest of the stalled share.
                let give_up = Instant::now() + Duration::from_secs(10);
                while done.load(Ordering::Acquire) < 7 {
                    assert!(
                        Instant::now() < give_up,
                        "the stalled share was not taken over"
                    );
                    std::thread::yield_now();
                }
            } else {
                done.fetch_add(1, Ordering::Release);
            }
        });
        assert_eq!(done.load(Ordering::Relaxed), 7);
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
    fn back_to_back_calls_never_mix_their_items() {
        // A worker still in one call when the next starts must claim nothing
        // of it under the old call's closure: each call counts into its own
        // stack array, and every count must come out 1.
        for threads in 2..=3 {
            let pool = ThreadPool::new(threads).unwrap();
            for round in 0..5000usize {
                let items = 2 + round % 7;
                let hits: [AtomicUsize; 8] = Default::default();
                pool.run(items, &|i| {
                    hits[i].fetch_add(1, Ordering::Relaxed);
                });
                for (i, h) in hits.iter().enumerate() {
                    assert_eq!(h.load(Ordering::Relaxed), usize::from(i < items));
                }
            }
        }
    }

    #[test]
    fn zero_threads_is_an_error() {
        assert!(ThreadPool::new(0).is_err());
    }
}
