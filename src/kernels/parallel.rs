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

use std::marker::PhantomData;
use std::ops::Range;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::kernels::layout::{ImageLayout, SeqLayout};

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

/// A raw pointer that may cross threads: the base of a buffer that the
/// items of one call write in disjoint parts ([`ThreadPool::run_split`],
/// [`OutputGrid`], [`TileGrid`]). Never public: every dereference is in
/// this file.
#[derive(Clone, Copy, Debug)]
struct SendPtr(*mut f32);

// SAFETY: a `SendPtr` is dereferenced only through `run_split` and
// `OutputGrid`, which hand each item a disjoint region of the buffer; the
// pointer itself is plain data.
unsafe impl Send for SendPtr {}
// SAFETY: as above; shared access never reaches one element from two items.
unsafe impl Sync for SendPtr {}

/// How the items of one parallel call cut an output buffer into disjoint
/// blocks.
///
/// The buffer is seen as rows of `row_len` values. Row block `j` is
/// `block_rows` rows from `first_row + (j / per_group) * group_stride +
/// (j % per_group) * block_stride` (cut where the buffer ends), so a block
/// can be a run of sequences, one step of a sequence, or the interior
/// pixels of one image row. Columns are cut in blocks of `block_cols` (the
/// last one where the row ends). Item `i` owns row block `i / col_blocks`
/// by column block `i % col_blocks`. The fields are private and every
/// constructor keeps the blocks disjoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Blocks {
    row_len: usize,
    row_blocks: usize,
    first_row: usize,
    block_rows: usize,
    per_group: usize,
    block_stride: usize,
    group_stride: usize,
    block_cols: usize,
}

impl Blocks {
    /// `row_blocks` consecutive blocks of `block_rows` whole rows of
    /// `row_len` values each.
    pub(crate) fn rows(row_len: usize, row_blocks: usize, block_rows: usize) -> Blocks {
        Blocks {
            row_len,
            row_blocks,
            first_row: 0,
            block_rows,
            per_group: 1,
            block_stride: block_rows,
            group_stride: block_rows,
            block_cols: row_len.max(1),
        }
    }

    /// One block per step `0..steps` (at most `layout.len`) of every
    /// sequence of `layout`, in that order: the step's `channels` values.
    pub(crate) fn seq_rows(layout: SeqLayout, steps: usize) -> Blocks {
        let steps = steps.min(layout.len);
        Blocks {
            row_len: layout.channels,
            row_blocks: layout.batch * steps,
            first_row: layout.pad,
            block_rows: 1,
            per_group: steps.max(1),
            block_stride: 1,
            group_stride: layout.pad + layout.len,
            block_cols: layout.channels.max(1),
        }
    }

    /// One block per pixel row of every image of `layout`, in that order:
    /// the row's `w` interior pixels of `c` values (a pixel is a row here).
    pub(crate) fn image_rows(layout: ImageLayout) -> Blocks {
        let side = layout.w + 2 * layout.border;
        Blocks {
            row_len: layout.c,
            row_blocks: layout.batch * layout.h,
            first_row: layout.border * side + layout.border,
            block_rows: layout.w,
            per_group: layout.h.max(1),
            block_stride: side,
            group_stride: (layout.h + 2 * layout.border) * side,
            block_cols: layout.c.max(1),
        }
    }

    /// The same rows, each cut into column blocks of `block_cols` values.
    pub(crate) fn with_col_blocks(self, block_cols: usize) -> Blocks {
        Blocks {
            block_cols: block_cols.max(1),
            ..self
        }
    }

    /// Column blocks per row block.
    #[inline(always)]
    pub(crate) fn col_blocks(&self) -> usize {
        self.row_len.div_ceil(self.block_cols).max(1)
    }

    /// Items: row blocks times column blocks.
    pub(crate) fn items(&self) -> usize {
        self.row_blocks * self.col_blocks()
    }

    /// What the constructors keep, and what makes the blocks disjoint: rows
    /// of one block do not reach the next block of its group, blocks of one
    /// group do not reach the next group, and columns are cut in blocks of
    /// at least one value.
    fn disjoint(&self) -> bool {
        let group_rows = self.per_group.checked_mul(self.block_stride);
        self.per_group > 0
            && self.block_cols > 0
            && self.block_rows <= self.block_stride
            && group_rows.is_some_and(|rows| rows <= self.group_stride)
    }

    /// Rows of row block `j` that lie inside a buffer of `buffer_rows` rows.
    #[inline(always)]
    fn rows_of(&self, j: usize, buffer_rows: usize) -> Range<usize> {
        let (group, in_group) = self.group_of(j);
        let start = group
            .checked_mul(self.group_stride)
            .and_then(|g| g.checked_add(in_group * self.block_stride))
            .and_then(|r| r.checked_add(self.first_row))
            .unwrap_or(usize::MAX)
            .min(buffer_rows);
        start..start.saturating_add(self.block_rows).min(buffer_rows)
    }

    /// Rows of row block `j` of a grid whose last block lies inside its
    /// buffer, so that every block does (a block starts after the one
    /// before it): [`Blocks::rows_of`] without its overflow checks and cuts.
    #[inline(always)]
    fn rows_inside(&self, j: usize) -> Range<usize> {
        let (group, in_group) = self.group_of(j);
        let start = group * self.group_stride + in_group * self.block_stride + self.first_row;
        start..start + self.block_rows
    }

    /// Group of row block `j`, and its place in the group.
    #[inline(always)]
    fn group_of(&self, j: usize) -> (usize, usize) {
        // Many cuts have groups of one block: no division per item then.
        if self.per_group == 1 {
            (j, 0)
        } else {
            (j / self.per_group, j % self.per_group)
        }
    }

    /// Columns of column block `k`.
    #[inline(always)]
    fn cols_of(&self, k: usize) -> Range<usize> {
        let start = k.saturating_mul(self.block_cols).min(self.row_len);
        start..start.saturating_add(self.block_cols).min(self.row_len)
    }
}

/// An output buffer lent to the items of one parallel call, each of which
/// gets its own [`BlockMut`] of it (see [`Blocks`]). Made by
/// [`OutputGrid::new`], used by [`ThreadPool::run_grid`] and
/// [`ThreadPool::run_grids`], which hand out each item's block once per call
/// and take the grid by `&mut`, so no two calls run on it at once.
pub(crate) struct OutputGrid<'a> {
    base: SendPtr,
    /// Whole rows in the buffer.
    buffer_rows: usize,
    blocks: Blocks,
    /// `blocks.col_blocks()`, kept: it takes a division.
    col_blocks: usize,
    /// Whether the last row block, and so every one, lies inside the buffer
    /// uncut ([`Blocks::rows_inside`]).
    all_inside: bool,
    _buffer: PhantomData<&'a mut [f32]>,
}

impl<'a> OutputGrid<'a> {
    /// `buffer`, cut into `blocks`.
    pub(crate) fn new(buffer: &'a mut [f32], blocks: Blocks) -> Self {
        // Holds for every `Blocks` its constructors make.
        let buffer_rows = if blocks.disjoint() {
            buffer.len().checked_div(blocks.row_len).unwrap_or(0)
        } else {
            0
        };
        let all_inside = blocks.row_blocks == 0 || {
            let last = blocks.rows_of(blocks.row_blocks - 1, buffer_rows);
            last.len() == blocks.block_rows && last.end <= buffer_rows
        };
        OutputGrid {
            base: SendPtr(buffer.as_mut_ptr()),
            buffer_rows,
            blocks,
            col_blocks: blocks.col_blocks(),
            all_inside,
            _buffer: PhantomData,
        }
    }

    /// Items of the grid.
    pub(crate) fn items(&self) -> usize {
        self.blocks.items()
    }

    /// Item `item`'s block.
    ///
    /// # Safety
    /// No other live `BlockMut` of this grid may belong to `item`.
    #[inline(always)]
    unsafe fn block(&self, item: usize) -> BlockMut<'_> {
        let col_blocks = self.col_blocks;
        // Most grids have one column block: no division per item then.
        let (row_block, col_block) = if col_blocks == 1 {
            (item, 0)
        } else {
            (item / col_blocks, item % col_blocks)
        };
        let rows = if self.all_inside && row_block < self.blocks.row_blocks {
            self.blocks.rows_inside(row_block)
        } else {
            self.blocks.rows_of(row_block, self.buffer_rows)
        };
        let cols = self.blocks.cols_of(col_block);
        BlockMut {
            // Stays inside the buffer or one past its end: `rows` is cut at
            // the buffer's rows and `cols.start <= row_len`.
            base: self
                .base
                .0
                .wrapping_add(rows.start * self.blocks.row_len + cols.start),
            rows: rows.len(),
            cols: cols.len(),
            row_len: self.blocks.row_len,
            _buffer: PhantomData,
        }
    }
}

/// One item's block of an [`OutputGrid`]: `rows` rows of `cols` values.
/// No other item reaches any of them.
pub(crate) struct BlockMut<'a> {
    base: *mut f32,
    rows: usize,
    cols: usize,
    row_len: usize,
    _buffer: PhantomData<&'a mut [f32]>,
}

impl BlockMut<'_> {
    /// Row `r`'s `cols` values.
    ///
    /// # Panics
    /// If `r` is not a row of the block (a kernel bug).
    #[inline(always)]
    pub(crate) fn row_mut(&mut self, r: usize) -> &mut [f32] {
        assert!(r < self.rows, "row {r} of a block of {}", self.rows);
        // SAFETY: the block's rows lie inside the grid's buffer (borrowed
        // mutably for `'a`), `cols` values from each row's start; no other
        // item's block shares them, and `&mut self` makes this the only
        // live slice of the row.
        unsafe { std::slice::from_raw_parts_mut(self.base.add(r * self.row_len), self.cols) }
    }
}

/// A batch of images of `layout` cut into square tiles of `tile` pixels
/// (row-major in each image, images in order; the last row and column of
/// tiles clipped at the image's edge), the tiles split into `blocks` even
/// ranges (block `b` is tiles `b * tiles / blocks ..`) and each pixel's
/// channels into blocks of `block_cols`. Item `i` owns tile range
/// `i / col_blocks` by channel block `i % col_blocks`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ImageTiles {
    layout: ImageLayout,
    tile: usize,
    tiles_x: usize,
    tiles_y: usize,
    blocks: usize,
    block_cols: usize,
}

impl ImageTiles {
    pub(crate) fn new(layout: ImageLayout, tile: usize, blocks: usize, block_cols: usize) -> Self {
        let tile = tile.max(1);
        ImageTiles {
            layout,
            tile,
            tiles_x: layout.w.div_ceil(tile),
            tiles_y: layout.h.div_ceil(tile),
            blocks,
            block_cols: block_cols.max(1),
        }
    }

    fn tiles(&self) -> usize {
        self.layout.batch * self.tiles_x * self.tiles_y
    }

    fn col_blocks(&self) -> usize {
        self.layout.c.div_ceil(self.block_cols).max(1)
    }

    /// Items: tile ranges times channel blocks.
    pub(crate) fn items(&self) -> usize {
        self.blocks * self.col_blocks()
    }
}

/// An image buffer lent to the items of one parallel call, each of which
/// gets its own [`TileBlockMut`] of it (see [`ImageTiles`]), through
/// [`ThreadPool::run_tiles`].
pub(crate) struct TileGrid<'a> {
    base: SendPtr,
    tiles: ImageTiles,
    _buffer: PhantomData<&'a mut [f32]>,
}

impl<'a> TileGrid<'a> {
    /// `buffer`, cut into `tiles`; an error when it does not cover the
    /// tiles' layout.
    pub(crate) fn new(buffer: &'a mut [f32], tiles: ImageTiles) -> Result<Self> {
        if buffer.len() < tiles.layout.buffer_len() {
            return Err(Error::invalid(
                "parallel output",
                "image buffer shorter than its layout",
            ));
        }
        Ok(TileGrid {
            base: SendPtr(buffer.as_mut_ptr()),
            tiles,
            _buffer: PhantomData,
        })
    }

    /// Item `item`'s tiles and channels.
    ///
    /// # Safety
    /// No other live `TileBlockMut` of this grid may belong to `item`.
    unsafe fn block(&self, item: usize) -> TileBlockMut<'_> {
        let t = self.tiles;
        let (range, chunk) = (item / t.col_blocks(), item % t.col_blocks());
        let total = t.tiles();
        let blocks = t.blocks.max(1);
        let start = (chunk * t.block_cols).min(t.layout.c);
        TileBlockMut {
            base: self.base.0,
            tiles: (range * total / blocks)..((range + 1) * total / blocks).min(total),
            cols: start..(start + t.block_cols).min(t.layout.c),
            grid: t,
            _buffer: PhantomData,
        }
    }
}

/// One item's tiles and channels of a [`TileGrid`]. No other item reaches
/// any of them.
pub(crate) struct TileBlockMut<'a> {
    base: *mut f32,
    tiles: Range<usize>,
    cols: Range<usize>,
    grid: ImageTiles,
    _buffer: PhantomData<&'a mut [f32]>,
}

impl TileBlockMut<'_> {
    /// The block's channels.
    pub(crate) fn cols(&self) -> Range<usize> {
        self.cols.clone()
    }

    /// Tile `tile` (one of the block's), whose pixels [`TileMut::pixel_mut`]
    /// then reaches without locating the tile again.
    ///
    /// # Panics
    /// If `tile` is not the block's (a kernel bug).
    #[inline(always)]
    pub(crate) fn tile_mut(&mut self, tile: usize) -> TileMut<'_> {
        let g = self.grid;
        assert!(self.tiles.contains(&tile), "tile {tile} is not the block's");
        let per_image = g.tiles_x * g.tiles_y;
        let (b, rem) = (tile / per_image, tile % per_image);
        TileMut {
            base: self.base,
            cols: self.cols.clone(),
            grid: g,
            b,
            y0: (rem / g.tiles_x) * g.tile,
            x0: (rem % g.tiles_x) * g.tile,
            _block: PhantomData,
        }
    }
}

/// One tile of a [`TileBlockMut`], borrowed from it: the tile's pixels in
/// image `b` from row `y0`, column `x0`.
pub(crate) struct TileMut<'b> {
    base: *mut f32,
    cols: Range<usize>,
    grid: ImageTiles,
    b: usize,
    y0: usize,
    x0: usize,
    _block: PhantomData<&'b mut [f32]>,
}

impl TileMut<'_> {
    /// The block's channels of the tile's pixel `(dy, dx)`, or `None`
    /// where the tile is clipped at the image's edge.
    ///
    /// # Panics
    /// If `(dy, dx)` is not inside a tile (a kernel bug).
    #[inline(always)]
    pub(crate) fn pixel_mut(&mut self, dy: usize, dx: usize) -> Option<&mut [f32]> {
        let g = self.grid;
        assert!(
            dy < g.tile && dx < g.tile,
            "pixel ({dy}, {dx}) is not in a tile"
        );
        let (y, x) = (self.y0 + dy, self.x0 + dx);
        if y >= g.layout.h || x >= g.layout.w {
            return None;
        }
        let at = g.layout.index(self.b, y, x, self.cols.start);
        // SAFETY: (b, y, x) is a pixel of the layout, which the buffer
        // (borrowed mutably for `'a`) covers (`TileGrid::new`), and `cols`
        // lies inside its `c` channels. The pixel belongs to this tile
        // alone (`tile_mut` checked that the tile is its block's), the tile
        // to its block alone, and `&mut self` (borrowing the block) makes
        // this the only live slice of it.
        Some(unsafe { std::slice::from_raw_parts_mut(self.base.add(at), self.cols.len()) })
    }
}

impl ThreadPool {
    /// Runs `func(i, blocks)` for every item `i` of `grids` (which must all
    /// have the same items), `blocks[k]` being item `i`'s block of
    /// `grids[k]`: each item writes only its own blocks.
    /// Taking the grids by `&mut` keeps two calls from handing out the
    /// same blocks at once.
    pub(crate) fn run_grid<const K: usize>(
        &self,
        grids: [&mut OutputGrid<'_>; K],
        func: &(dyn Fn(usize, [BlockMut<'_>; K]) + Sync),
    ) -> Result<()> {
        let grids = grids.map(|g| &*g);
        let items = grids.first().map_or(0, |g| g.items());
        if grids.iter().any(|g| g.items() != items) {
            return Err(Error::invalid(
                "parallel output",
                "the grids of one call cut different items",
            ));
        }
        self.run(items, &|i| {
            // SAFETY: `run` calls each item once, and only this call
            // takes item `i`'s blocks.
            func(i, grids.map(|g| unsafe { g.block(i) }))
        });
        Ok(())
    }

    /// Runs `func(i, block)` for every item `i` of `grid`, `block` being
    /// item `i`'s tiles and channels.
    pub(crate) fn run_tiles(
        &self,
        grid: &mut TileGrid<'_>,
        func: &(dyn Fn(usize, TileBlockMut<'_>) + Sync),
    ) {
        let grid = &*grid;
        self.run(grid.tiles.items(), &|i| {
            // SAFETY: `run` calls each item once, and only this call takes
            // item `i`'s block.
            func(i, unsafe { grid.block(i) })
        });
    }

    /// Runs the items of `N` calls as one parallel call, so that short
    /// independent calls share one fork and join: `func(job, i, block)` for
    /// every item `i` of every `(job, grid)` of `calls`.
    pub(crate) fn run_grids<T: Sync, const N: usize>(
        &self,
        calls: [(&T, &mut OutputGrid<'_>); N],
        func: &(dyn Fn(&T, usize, BlockMut<'_>) + Sync),
    ) {
        let calls = calls.map(|(job, grid)| (job, &*grid));
        let items = calls.map(|(_, grid)| grid.items());
        self.run(items.iter().sum(), &|mut item| {
            for (&(job, grid), &n) in calls.iter().zip(&items) {
                if item < n {
                    // SAFETY: `run` calls each overall item once, and overall
                    // items map one to one to (call, item) pairs.
                    return func(job, item, unsafe { grid.block(item) });
                }
                item -= n;
            }
        });
    }
}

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

    /// Every item writes 1 into each value of its blocks: no value may be
    /// reached twice, and exactly the values of the layout's rows are.
    #[test]
    fn output_blocks_are_disjoint_and_cover_the_layout() {
        let pool = ThreadPool::new(2).unwrap();
        let image = ImageLayout::bordered(2, 3, 5, 7, 1);
        let seq = SeqLayout {
            batch: 3,
            len: 4,
            channels: 5,
            pad: 2,
        };
        // (blocks, buffer length, values the blocks hold)
        let cases = [
            (Blocks::rows(6, 4, 3).with_col_blocks(4), 6 * 13, 6 * 12),
            (
                Blocks::seq_rows(seq, 3),
                seq.buffer_len() + 3,
                seq.batch * 3 * seq.channels,
            ),
            (
                Blocks::image_rows(image).with_col_blocks(3),
                image.buffer_len(),
                image.batch * image.h * image.w * image.c,
            ),
        ];
        for (blocks, len, want) in cases {
            let hits: Vec<AtomicUsize> = (0..len).map(|_| AtomicUsize::new(0)).collect();
            let mut buffer = vec![0.0f32; len];
            let base = buffer.as_ptr() as usize;
            let mut grid = OutputGrid::new(&mut buffer, blocks);
            pool.run_grid([&mut grid], &|_, [mut block]| {
                for r in 0..block.rows {
                    for v in block.row_mut(r) {
                        *v += 1.0;
                        let at = (v as *mut f32 as usize - base) / 4;
                        hits[at].fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .unwrap();
            assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) <= 1));
            let written = buffer.iter().filter(|&&v| v == 1.0).count();
            assert_eq!(written, want, "{blocks:?}");
        }
    }

    #[test]
    fn zero_threads_is_an_error() {
        assert!(ThreadPool::new(0).is_err());
    }
}
