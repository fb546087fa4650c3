//! Soak: a long run of crossing decisions on varied inputs, checking that
//! memory stays flat and that nothing allocates after warm-up.
//!
//! ```text
//! cargo run --release --example soak -- [--decisions N] [--threads T] [--weights ARCP]
//! ```
//! Defaults: one million decisions, 1 thread, `tests/golden/arcp_avg.safetensors`
//! (random weights, allowed to decide so that the whole path runs). The
//! inputs: the shipped example street (`examples/data/street_scene.csv`)
//! replayed over and over on a clock that keeps running, every position
//! jittered by up to 5 cm; the test camera image with its brightness and a
//! few pixels changed every tick; the camera down one tick in 16 (Don't
//! cross: missing image) and a tracker dropout now and then (a stale
//! window). Prints peak and current RSS at start and end (from
//! `/proc/self/status`), latency p50 / p99 / max per decision, the verdicts
//! by kind, and the heap allocations after warm-up, counted by this
//! example's global allocator. Exits 1 if any allocation happened after
//! warm-up.

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::BTreeMap;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

use streetcross::crossing::{CrossingPredictor, Decision, Safety, Verdict};
use streetcross::io::image::decode_file;
use streetcross::io::tracks::read_csv;
use streetcross::random::SplitMix64;
use streetcross::scene::Detection;

/// The system allocator, counting allocations while `COUNTING` is set.
struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static ALLOCATED_BYTES: AtomicU64 = AtomicU64::new(0);

fn count(bytes: usize) {
    if COUNTING.load(Ordering::Relaxed) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        ALLOCATED_BYTES.fetch_add(bytes as u64, Ordering::Relaxed);
    }
}

// SAFETY: defers to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count(layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count(new_size);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Decisions before counting starts: every path (Cross, missing image,
/// stale window) has sized its buffers by then.
const WARM_UP: usize = 2000;

fn main() -> ExitCode {
    match run() {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `VmHWM` (peak RSS) and `VmRSS`, kB.
fn rss() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    };
    (field("VmHWM:"), field("VmRSS:"))
}

fn run() -> Result<bool, String> {
    let mut decisions = 1_000_000usize;
    let mut threads = 1usize;
    let mut weights = "tests/golden/arcp_avg.safetensors".to_string();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--decisions" => {
                decisions = value()?.parse().map_err(|e| format!("--decisions: {e}"))?
            }
            "--threads" => threads = value()?.parse().map_err(|e| format!("--threads: {e}"))?,
            "--weights" => weights = value()?,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    let (peak_start, rss_start) = rss();

    let mut robot = CrossingPredictor::load(&weights, threads)
        .map_err(|e| e.to_string())?
        .with_safety(Safety {
            allow_untrained: true,
            ..Safety::default()
        });
    let table = read_csv("examples/data/street_scene.csv".as_ref()).map_err(|e| e.to_string())?;
    let mut frames: BTreeMap<u64, Vec<Detection>> = BTreeMap::new();
    for r in &table.rows {
        frames
            .entry((r.t * 1e3).round() as u64)
            .or_default()
            .push(r.detection);
    }
    let frames: Vec<(f64, Vec<Detection>)> = frames
        .into_iter()
        .map(|(ms, d)| (ms as f64 / 1e3, d))
        .collect();
    let period = frames.last().map_or(0.0, |f| f.0) + 0.4;
    let original = decode_file("tests/golden/images/scene_rgb.png").map_err(|e| e.to_string())?;
    let mut image = original.clone();
    let most = frames.iter().map(|f| f.1.len()).max().unwrap_or(0);
    let mut tracks = robot.tracker(most.max(1)).map_err(|e| e.to_string())?;
    let mut seen: Vec<Detection> = Vec::with_capacity(most);
    let mut decision = Decision::default();
    let mut latencies: Vec<u32> = Vec::with_capacity(decisions);
    let mut kinds: [(&str, u64); 4] = [
        ("cross", 0),
        ("below threshold", 0),
        ("missing image", 0),
        ("other don't cross", 0),
    ];
    let mut noise = SplitMix64::new(2024);
    let mut refused = 0u64;

    println!(
        "soak: {decisions} decisions, {threads} thread(s), model {weights}; street of {} frames, {} agents at most",
        frames.len(),
        most
    );
    println!("start: peak RSS {peak_start} kB, RSS {rss_start} kB");
    let started = Instant::now();
    let mut after_warm_up = (0, 0);
    for k in 0..WARM_UP + decisions {
        if k == WARM_UP {
            after_warm_up = rss();
            ALLOCATIONS.store(0, Ordering::Relaxed);
            ALLOCATED_BYTES.store(0, Ordering::Relaxed);
            COUNTING.store(true, Ordering::Relaxed);
        }
        let lap = k / frames.len();
        let (t0, detections) = &frames[k % frames.len()];
        let t = lap as f64 * period + t0;
        if k % frames.len() == 0 {
            // A new lap starts a new street: the old tracks are gone.
            tracks.clear();
        }
        seen.clear();
        seen.extend(detections.iter().map(|d| Detection {
            x: d.x + 0.05 * noise.signed_unit(),
            y: d.y + 0.05 * noise.signed_unit(),
            ..*d
        }));
        // The tracker drops out for a second now and then: the decision
        // then sees a stale window.
        let now = if k % 997 == 500 { t + 1.5 } else { t };
        if tracks.push_frame(t, &seen).is_err() {
            refused += 1;
        }
        // The camera: brightness drifts, a few pixels change.
        let gain = 1.0 + 0.1 * ((k as f32) * 0.01).sin();
        for _ in 0..16 {
            let i = (noise.next_u64() % image.data.len() as u64) as usize;
            image.data[i] = (original.data[i] * gain + 8.0 * noise.signed_unit()).clamp(0.0, 255.0);
        }
        let camera_up = k % 16 != 15;
        let call = Instant::now();
        match tracks.window() {
            Ok(window) => robot.decide_into(
                camera_up.then_some(&image),
                None,
                window,
                now,
                &mut decision,
            ),
            Err(e) => return Err(format!("window at decision {k}: {e}")),
        }
        let took = call.elapsed();
        if k >= WARM_UP {
            latencies.push(took.as_nanos().min(u32::MAX as u128) as u32);
            let kind = match &decision.verdict {
                Verdict::Cross { .. } => 0,
                Verdict::DontCross { reason } => match reason {
                    streetcross::crossing::Reason::BelowThreshold { .. } => 1,
                    streetcross::crossing::Reason::MissingImage => 2,
                    _ => 3,
                },
            };
            kinds[kind].1 += 1;
        }
    }
    COUNTING.store(false, Ordering::Relaxed);
    let allocations = ALLOCATIONS.load(Ordering::Relaxed);
    let bytes = ALLOCATED_BYTES.load(Ordering::Relaxed);
    let wall = started.elapsed();
    let (peak_end, rss_end) = rss();

    latencies.sort_unstable();
    let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize] as f64 / 1e6;
    println!(
        "after warm-up ({WARM_UP} decisions): peak RSS {} kB, RSS {} kB",
        after_warm_up.0, after_warm_up.1
    );
    println!("end:   peak RSS {peak_end} kB, RSS {rss_end} kB");
    println!(
        "latency per decision: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms; {:.1} s in all",
        at(0.5),
        at(0.99),
        at(1.0),
        wall.as_secs_f64()
    );
    let kinds: Vec<String> = kinds.iter().map(|(k, n)| format!("{k} {n}")).collect();
    println!(
        "verdicts: {}; frames refused by the tracker: {refused}",
        kinds.join(", ")
    );
    println!("heap allocations after warm-up: {allocations} ({bytes} bytes)");
    Ok(allocations == 0)
}
