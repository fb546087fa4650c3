//! Injected faults. Each one gives a typed load error or a Don't cross
//! with the reason that names it, and the next good input gives a normal
//! decision again: nothing stays poisoned. The model is `arcp_avg` with
//! threshold 0 (it says Cross whenever it runs), so every Don't cross here
//! is the fault's.

use std::collections::HashMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use streetcross::Error;
use streetcross::Isa;
use streetcross::crossing::{CrossingPredictor, Decision, Reason, Safety, Verdict};
use streetcross::io::image::{Rgb, decode_bytes};
use streetcross::io::tensor_file::{read_tensors, tensors_to_bytes};
use streetcross::io::weights::WeightFile;
use streetcross::kernels::ThreadPool;
use streetcross::nets::ia_tcnn::IaTcnn;
use streetcross::scene::tracker::TrackerWindow;
use streetcross::scene::{AgentClass, Detection};

const FRAME: f64 = 0.4;

fn golden(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(name)
}

/// `arcp_avg`'s bytes with threshold 0 and a frame interval, its tensors
/// changed by `edit`.
fn model_bytes(edit: impl Fn(&str, &mut Vec<f32>)) -> Vec<u8> {
    let path = golden("arcp_avg.safetensors");
    let mut config = Value::Object(WeightFile::open(&path).unwrap().config().clone());
    config["threshold"] = json!(0.0);
    config["tcnn"]["frame_interval"] = json!(FRAME);
    let mut tensors = read_tensors(&path).unwrap();
    for (name, t) in tensors.iter_mut() {
        edit(name, &mut t.data);
    }
    let list: Vec<(&str, &[usize], &[f32])> = tensors
        .iter()
        .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice()))
        .collect();
    let meta = HashMap::from([("config".to_string(), config.to_string())]);
    tensors_to_bytes(&list, Some(&meta)).unwrap()
}

fn robot_from(bytes: &[u8], threads: usize) -> CrossingPredictor {
    CrossingPredictor::from_bytes(bytes, threads)
        .unwrap()
        .with_safety(Safety {
            allow_untrained: true,
            ..Safety::default()
        })
}

fn robot(threads: usize) -> CrossingPredictor {
    robot_from(&model_bytes(|_, _| {}), threads)
}

fn camera() -> Rgb {
    let (w, h) = (64, 48);
    Rgb {
        width: w,
        height: h,
        data: (0..w * h * 3).map(|i| (i * 37 % 256) as f32).collect(),
    }
}

/// Pushes frames at `times` with two walkers; the last time.
fn push(tracks: &mut TrackerWindow, times: impl IntoIterator<Item = f64>) -> f64 {
    let mut last = f64::NAN;
    for t in times {
        let seen = [0u64, 1].map(|id| Detection {
            track_id: id,
            class: AgentClass::Pedestrian,
            x: 5.0 + id as f32 - 0.5 * t as f32,
            y: 2.0,
            v: None,
            yaw: None,
        });
        let report = tracks.push_frame(t, &seen).unwrap();
        assert_eq!(report.over_capacity, 0);
        last = t;
    }
    last
}

fn ticks(from: usize, count: usize) -> impl Iterator<Item = f64> {
    (from..from + count).map(|k| k as f64 * FRAME)
}

fn reason(d: &Decision) -> &Reason {
    match &d.verdict {
        Verdict::DontCross { reason } => reason,
        Verdict::Cross { .. } => panic!("expected Don't cross, got {}", d.verdict),
    }
}

fn assert_crosses(d: &Decision) {
    assert!(d.cross(), "expected a normal decision, got {}", d.verdict);
}

// ------------------------------------------------------------ weight files

#[test]
fn missing_weights_are_an_io_error_naming_the_file() {
    let err = CrossingPredictor::load("tests/golden/no_such_model.safetensors", 1).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err:?}");
    assert!(
        err.to_string().contains("no_such_model.safetensors"),
        "{err}"
    );
    // The good file still loads and decides.
    let mut robot = robot(1);
    let mut tracks = robot.tracker(16).unwrap();
    let now = push(&mut tracks, ticks(0, 8));
    assert_crosses(&robot.decide(Some(&camera()), None, tracks.window().unwrap(), now));
}

#[test]
fn truncated_weights_are_refused_at_every_length() {
    let good = model_bytes(|_, _| {});
    let header = 8 + u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    // Inside the length, inside the header, at its end, inside the data,
    // one byte short.
    for len in [
        0,
        5,
        8,
        100,
        header - 1,
        header,
        header + 3,
        good.len() / 2,
        good.len() - 1,
    ] {
        let err = CrossingPredictor::from_bytes(&good[..len], 1).unwrap_err();
        assert!(
            matches!(err, Error::Invalid { .. }),
            "length {len}: {err:?}"
        );
    }
    assert!(CrossingPredictor::from_bytes(&good, 1).is_ok());
}

#[test]
fn corrupted_weights_are_refused_with_the_problem_named() {
    let good = model_bytes(|_, _| {});
    let header = 8 + u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    // A NaN where a weight was: the loader refuses non-finite values.
    let mut nan = good.clone();
    nan[header..header + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let err = CrossingPredictor::from_bytes(&nan, 1).unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
    // A broken header: a byte of the JSON replaced.
    let mut json = good.clone();
    json[9] = b'#';
    assert!(matches!(
        CrossingPredictor::from_bytes(&json, 1).unwrap_err(),
        Error::Invalid { .. }
    ));
    // A data offset moved past the end: every byte of the header kept
    // valid JSON, so only the offsets check can catch it.
    let text = std::str::from_utf8(&good[8..header]).unwrap();
    let at = text.find("\"data_offsets\":[0,").unwrap() + "\"data_offsets\":[".len();
    let mut offsets = good.clone();
    offsets[8 + at] = b'9';
    let err = CrossingPredictor::from_bytes(&offsets, 1).unwrap_err();
    assert!(matches!(err, Error::Invalid { .. }), "{err:?}");
    assert!(CrossingPredictor::from_bytes(&good, 1).is_ok());
}

// ------------------------------------------------------------ camera frames

#[test]
fn a_missing_camera_frame_gives_dont_cross_then_the_next_one_decides() {
    let mut robot = robot(2);
    let mut tracks = robot.tracker(16).unwrap();
    let now = push(&mut tracks, ticks(0, 8));
    let mut d = Decision::default();
    robot.decide_into(None, None, tracks.window().unwrap(), now, &mut d);
    assert_eq!(reason(&d), &Reason::MissingImage);
    robot.decide_into(Some(&camera()), None, tracks.window().unwrap(), now, &mut d);
    assert_crosses(&d);
}

#[test]
fn a_corrupt_camera_frame_gives_dont_cross_then_the_next_one_decides() {
    let mut robot = robot(2);
    let mut tracks = robot.tracker(16).unwrap();
    let now = push(&mut tracks, ticks(0, 8));
    let window = tracks.window().unwrap().clone();
    let good = camera();
    let mut d = Decision::default();

    // Bytes the decoder refuses: the robot has no frame this tick.
    let png = std::fs::read(golden("images/scene_rgb.png")).unwrap();
    let frame = decode_bytes(&png[..png.len() / 2], "camera");
    assert!(matches!(frame, Err(Error::Invalid { .. })));
    robot.decide_into(frame.as_ref().ok(), None, &window, now, &mut d);
    assert_eq!(reason(&d), &Reason::MissingImage);

    // A frame whose buffer does not match its size.
    let mut short = good.clone();
    short.data.truncate(100);
    robot.decide_into(Some(&short), None, &window, now, &mut d);
    assert!(matches!(reason(&d), Reason::Error(_)), "{}", d.verdict);

    // Pixels that are not numbers, or so large the network overflows.
    for bad in [f32::NAN, f32::INFINITY, 3e38] {
        let mut poisoned = good.clone();
        poisoned.data.iter_mut().step_by(7).for_each(|v| *v = bad);
        robot.decide_into(Some(&poisoned), None, &window, now, &mut d);
        assert!(
            matches!(reason(&d), Reason::Error(_) | Reason::NonFiniteOutput),
            "pixels {bad}: {}",
            d.verdict
        );
    }

    // A frame of the wrong size and a region outside the frame.
    let tiny = Rgb {
        width: 1,
        height: 1,
        data: vec![0.0; 3],
    };
    robot.decide_into(Some(&tiny), None, &window, now, &mut d);
    assert!(
        matches!(reason(&d), Reason::ImageTooSmall { .. }),
        "{}",
        d.verdict
    );

    robot.decide_into(Some(&good), None, &window, now, &mut d);
    assert_crosses(&d);
}

// ------------------------------------------------------------ the tracker

#[test]
fn a_tracker_silent_longer_than_the_window_gives_dont_cross_until_it_is_back() {
    let mut robot = robot(2);
    let image = camera();
    let mut tracks = robot.tracker(16).unwrap();
    let last = push(&mut tracks, ticks(0, 8));
    let mut d = Decision::default();
    robot.decide_into(Some(&image), None, tracks.window().unwrap(), last, &mut d);
    assert_crosses(&d);
    // Silent for 5 s: the newest frame is too old.
    let now = last + 5.0;
    robot.decide_into(Some(&image), None, tracks.window().unwrap(), now, &mut d);
    assert!(
        matches!(reason(&d), Reason::StaleWindow { age } if (*age - 5.0).abs() < 1e-9),
        "{}",
        d.verdict
    );
    // Back: while the 5 s hole is inside the window, its spacing is wrong.
    let back = push(&mut tracks, ticks(21, 1));
    robot.decide_into(Some(&image), None, tracks.window().unwrap(), back, &mut d);
    assert!(
        matches!(reason(&d), Reason::FrameSpacing { .. }),
        "{}",
        d.verdict
    );
    // Once a whole window of frames has come after the hole: normal again.
    let back = push(&mut tracks, ticks(22, 7));
    robot.decide_into(Some(&image), None, tracks.window().unwrap(), back, &mut d);
    assert_crosses(&d);
}

// ------------------------------------------------------------ the network

#[test]
fn a_non_finite_network_output_gives_dont_cross() {
    // Fusion weights at the edge of f32: finite, so the loader takes them,
    // but their products overflow and +inf meets -inf.
    let bytes = model_bytes(|name, data| {
        if name.starts_with("fusion.") && name.ends_with("weight") {
            for (k, v) in data.iter_mut().enumerate() {
                *v = if k % 2 == 0 { 3e38 } else { -3e38 };
            }
        }
    });
    let mut broken = robot_from(&bytes, 2);
    let mut tracks = broken.tracker(16).unwrap();
    let now = push(&mut tracks, ticks(0, 8));
    let d = broken.decide(Some(&camera()), None, tracks.window().unwrap(), now);
    assert_eq!(reason(&d), &Reason::NonFiniteOutput);
    assert_eq!(d.p_cross(), None);
    // A good model beside it is unaffected.
    let mut good = robot(2);
    assert_crosses(&good.decide(Some(&camera()), None, tracks.window().unwrap(), now));
}

#[test]
fn a_worker_thread_that_panics_leaves_the_pool_giving_the_same_results() {
    let net = IaTcnn::load(golden("ia_tcnn_xy.safetensors"), Isa::detect()).unwrap();
    let cfg = net.config().clone();
    let pool = ThreadPool::new(2).unwrap();
    let mut ws = net.workspace(1);
    let data: Vec<f32> = (0..cfg.n_max * cfg.t_obs * 2)
        .map(|i| (i % 17) as f32 * 0.3)
        .collect();
    let mask = vec![1.0f32; cfg.n_max * cfg.t_obs];
    let before = net
        .forward(&pool, &data, &mask, &mut ws)
        .unwrap()
        .mean
        .to_vec();

    // A job whose items panic on the worker thread; the caller holds its
    // first item until the worker has taken one, so the worker does run.
    let worker_ran = AtomicBool::new(false);
    let worker_panicked = catch_unwind(AssertUnwindSafe(|| {
        pool.run(64, &|_| {
            if std::thread::current().name() == Some("streetcross-1") {
                worker_ran.store(true, Ordering::Release);
                panic!("injected worker fault");
            }
            let give_up = Instant::now() + Duration::from_secs(20);
            while !worker_ran.load(Ordering::Acquire) && Instant::now() < give_up {
                std::thread::yield_now();
            }
        })
    }));
    assert!(worker_ran.load(Ordering::Relaxed));
    let payload = worker_panicked.expect_err("the worker's panic reaches the caller");
    assert_eq!(
        payload.downcast_ref::<&str>(),
        Some(&"injected worker fault")
    );

    let after = net
        .forward(&pool, &data, &mask, &mut ws)
        .unwrap()
        .mean
        .to_vec();
    assert_eq!(
        before.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        after.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
}
