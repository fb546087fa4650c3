//! Property tests: random detection streams into the streaming tracker and
//! the crossing decision. NaN, infinite, huge, negative and repeated times,
//! long gaps, duplicate ids, up to ten times N_max agents a frame, empty
//! frames, ids that come back after a long gap, non-finite or absurd
//! positions, speeds and headings. Every push and window gives `Ok` or a
//! typed error, never a panic; every decision is Don't cross unless its
//! window is one the network can be trusted on; and the heap the tracker
//! and the predictor hold does not grow with the stream.
//!
//! Case counts: `CASES` streams of up to 40 frames each.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::HashMap;
use std::path::PathBuf;

use proptest::prelude::*;
use serde_json::{Value, json};
use streetcross::crossing::{CrossingPredictor, Decision, Reason, Safety, Verdict};
use streetcross::io::image::Rgb;
use streetcross::io::tensor_file::{read_tensors, tensors_to_bytes};
use streetcross::io::weights::WeightFile;
use streetcross::scene::{AgentClass, Detection};

const CASES: u32 = 192;

/// Detections a frame may hold before the rest are over capacity; streams
/// push up to ten times N_max (4) agents a frame.
const CAPACITY: usize = 16;

/// Heap growth allowed over a whole stream: the error and the dropped
/// agents the last decision keeps, nothing proportional to the stream.
const GROWTH_BOUND: isize = 16 * 1024;

// ------------------------------------------------- live heap, per thread

/// The system allocator, counting the bytes live per thread (frees count
/// against the freeing thread, which for this test is the one that
/// allocated: the predictor runs on one thread).
struct LiveBytes;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
}

fn add(n: isize) {
    let _ = LIVE.try_with(|l| l.set(l.get() + n));
}

// SAFETY: defers to the system allocator unchanged; only counts bytes.
unsafe impl GlobalAlloc for LiveBytes {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        add(layout.size() as isize);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        add(layout.size() as isize);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        add(-(layout.size() as isize));
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        add(new_size as isize - layout.size() as isize);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: LiveBytes = LiveBytes;

fn live() -> isize {
    LIVE.with(Cell::get)
}

// ---------------------------------------------------------------- inputs

/// How the next frame's time follows the last one.
#[derive(Clone, Copy, Debug)]
enum Step {
    /// The model's frame interval (the normal tick).
    Tick,
    /// A jittered tick.
    Jitter(f64),
    /// A long silence, seconds.
    Gap(f64),
    /// The same time again.
    Repeat,
    /// Back in time, seconds.
    Back(f64),
    /// An absolute time, possibly absurd.
    At(f64),
}

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        8 => Just(Step::Tick),
        2 => (0.0f64..1.0).prop_map(Step::Jitter),
        1 => prop_oneof![Just(5.0), Just(3600.0), Just(1e9), Just(1e300)].prop_map(Step::Gap),
        1 => Just(Step::Repeat),
        1 => prop_oneof![Just(0.001), Just(1.0), Just(1e6)].prop_map(Step::Back),
        1 => prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(-1e300),
            Just(-5.0),
            Just(0.0),
            Just(f64::MAX),
            Just(f64::MIN_POSITIVE),
        ]
        .prop_map(Step::At),
    ]
}

fn coordinate() -> impl Strategy<Value = f32> {
    prop_oneof![
        8 => -30.0f32..30.0,
        1 => prop_oneof![
            Just(f32::NAN),
            Just(f32::INFINITY),
            Just(f32::NEG_INFINITY),
            Just(1e30),
            Just(-1e30),
            Just(f32::MAX),
            Just(1e-40),
            Just(5000.0),
        ],
    ]
}

fn detection() -> impl Strategy<Value = Detection> {
    (
        prop_oneof![8 => 0u64..12, 1 => Just(u64::MAX), 1 => any::<u64>()],
        prop::sample::select(AgentClass::ALL.to_vec()),
        coordinate(),
        coordinate(),
        prop::option::of(coordinate()),
        prop::option::of(coordinate()),
    )
        .prop_map(|(track_id, class, x, y, v, yaw)| Detection {
            track_id,
            class,
            x,
            y,
            v,
            yaw,
        })
}

fn frame() -> impl Strategy<Value = (Step, Vec<Detection>, bool, f64)> {
    (
        step(),
        prop_oneof![
            1 => Just(Vec::new()),
            6 => prop::collection::vec(detection(), 1..6),
            2 => prop::collection::vec(detection(), 6..=40),
        ],
        prop::bool::weighted(0.8),
        // `now` after the frame's time: usually at it, sometimes late.
        prop_oneof![8 => Just(0.0), 1 => Just(2.0), 1 => Just(-1.0), 1 => Just(f64::NAN)],
    )
}

// ----------------------------------------------------------------- model

/// `arcp_avg` (pose, N_max 4, T_obs 8) with threshold 0, so that it says
/// Cross whenever it runs and every Don't cross is a check's.
fn always_crosses() -> CrossingPredictor {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden/arcp_avg.safetensors");
    let mut config = Value::Object(WeightFile::open(&path).unwrap().config().clone());
    config["threshold"] = json!(0.0);
    config["tcnn"]["frame_interval"] = json!(0.4);
    let tensors = read_tensors(&path).unwrap();
    let list: Vec<(&str, &[usize], &[f32])> = tensors
        .iter()
        .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice()))
        .collect();
    let meta = HashMap::from([("config".to_string(), config.to_string())]);
    let bytes = tensors_to_bytes(&list, Some(&meta)).unwrap();
    CrossingPredictor::from_bytes(&bytes, 1)
        .unwrap()
        .with_safety(Safety {
            allow_untrained: true,
            ..Safety::default()
        })
}

fn camera() -> Rgb {
    let (w, h) = (64, 48);
    Rgb {
        width: w,
        height: h,
        data: (0..w * h * 3).map(|i| (i * 37 % 256) as f32).collect(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: CASES, ..ProptestConfig::default() })]

    #[test]
    fn any_detection_stream_gives_a_safe_decision_in_bounded_memory(
        frames in prop::collection::vec(frame(), 1..40),
    ) {
        let mut robot = always_crosses();
        let image = camera();
        let mut tracks = robot.tracker(CAPACITY).unwrap();
        let mut decision = Decision::default();
        // Warm-up: the first window and decision size their buffers.
        let _ = tracks.push_frame(0.0, &[]);
        robot.decide_into(Some(&image), None, tracks.window().unwrap(), 0.0, &mut decision);
        tracks.clear();
        let before = live();

        let mut t = -0.4f64;
        for (step, detections, camera_up, late) in &frames {
            t = match *step {
                Step::Tick => t + 0.4,
                Step::Jitter(j) => t + 0.4 * (0.5 + j),
                Step::Gap(g) => t + g,
                Step::Repeat => t,
                Step::Back(b) => t - b,
                Step::At(a) => a,
            };
            match tracks.push_frame(t, detections) {
                Ok(report) => {
                    prop_assert!(report.accepted <= CAPACITY);
                    prop_assert_eq!(report.accepted + report.over_capacity, detections.len());
                }
                // A refused frame leaves the stream usable; a non-finite
                // time has nothing to continue from.
                Err(_) if !t.is_finite() => t = tracks.latest_time().unwrap_or(-0.4),
                Err(_) => {}
            }
            prop_assert!(tracks.frames() <= tracks.t_obs());
            let now = t + late;
            let Ok(window) = tracks.window() else { continue };
            prop_assert_eq!(window.data.len(), window.n_max * window.t_obs * window.features);
            robot.decide_into(camera_up.then_some(&image), None, window, now, &mut decision);
            prop_assert!(
                !matches!(decision.verdict, Verdict::DontCross { reason: Reason::Panicked }),
                "the engine panicked"
            );
            if decision.cross() {
                // Cross only on a window the network can be trusted on.
                prop_assert!(window.dropped.is_empty() && window.over_capacity == 0);
                for slot in 0..window.n_max {
                    for f in 0..window.t_obs {
                        if window.mask[slot * window.t_obs + f] == 1.0 {
                            let p = window.feature(slot, f);
                            prop_assert!(p.iter().all(|v| v.is_finite()));
                            prop_assert!(p[0].abs() <= 1000.0 && p[1].abs() <= 1000.0);
                        }
                    }
                }
                prop_assert!(now.is_finite() && now - window.frame_times[window.t_obs - 1] <= 1.0);
            }
        }
        let growth = live() - before;
        prop_assert!(growth <= GROWTH_BOUND, "heap grew by {} bytes over {} frames", growth, frames.len());
    }
}
