//! A sequence of tracker pushes, each followed by a crossing decision, on a
//! small ARCP (pose, N_max 4, T_obs 8) with threshold 0: it says Cross
//! whenever it runs, so every Don't cross is a check's. The bytes are
//! records: a time (f64), `now - time` (f32), a flags byte (camera up,
//! clear the tracker) and a detection count, then per detection an id
//! byte, x, y (f32) and optional v, yaw (f32, present by a flags byte).
//! A decision must never report a panic, and a Cross must come from a
//! window the network can be trusted on.
#![no_main]

use std::cell::RefCell;
use std::collections::HashMap;

use libfuzzer_sys::fuzz_target;
use serde_json::{Value, json};
use streetcross::crossing::{CrossingPredictor, Decision, Reason, Safety, Verdict};
use streetcross::io::image::Rgb;
use streetcross::io::tensor_file::{read_tensors_from_bytes, tensors_to_bytes};
use streetcross::io::weights::WeightFile;
use streetcross::scene::tracker::TrackerWindow;
use streetcross::scene::{AgentClass, Detection};

static MODEL: &[u8] = include_bytes!("../../tests/golden/arcp_avg.safetensors");

/// Detections a frame keeps; a record may carry up to 255.
const CAPACITY: usize = 16;

struct Robot {
    robot: CrossingPredictor,
    tracks: TrackerWindow,
    decision: Decision,
    image: Rgb,
}

fn robot() -> Robot {
    let file = WeightFile::from_bytes(MODEL, "arcp_avg").expect("the test model");
    let mut config = Value::Object(file.config().clone());
    config["threshold"] = json!(0.0);
    config["tcnn"]["frame_interval"] = json!(0.4);
    let tensors = read_tensors_from_bytes(MODEL, "arcp_avg").expect("its tensors");
    let list: Vec<(&str, &[usize], &[f32])> = tensors
        .iter()
        .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice()))
        .collect();
    let meta = HashMap::from([("config".to_string(), config.to_string())]);
    let bytes = tensors_to_bytes(&list, Some(&meta)).expect("the edited model");
    let robot = CrossingPredictor::from_bytes(&bytes, 2)
        .expect("it loads")
        .with_safety(Safety {
            allow_untrained: true,
            ..Safety::default()
        });
    let tracks = robot.tracker(CAPACITY).expect("a tracker");
    let (w, h) = (32, 24);
    let image = Rgb {
        width: w,
        height: h,
        data: (0..w * h * 3).map(|i| (i * 37 % 256) as f32).collect(),
    };
    Robot {
        robot,
        tracks,
        decision: Decision::default(),
        image,
    }
}

thread_local! {
    static ROBOT: RefCell<Robot> = RefCell::new(robot());
}

struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.0.split_first_chunk::<N>()?;
        self.0 = rest;
        Some(*head)
    }
    fn f32(&mut self) -> Option<f32> {
        self.take().map(f32::from_le_bytes)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take::<1>().map(|b| b[0])
    }
}

fuzz_target!(|data: &[u8]| {
    ROBOT.with(|cell| {
        let r = &mut *cell.borrow_mut();
        // Every input starts from an empty tracker: one run, one street.
        r.tracks.clear();
        let mut input = Reader(data);
        let mut frame = Vec::new();
        while let Some(t) = input.take().map(f64::from_le_bytes) {
            let (Some(late), Some(flags), Some(count)) = (input.f32(), input.u8(), input.u8())
            else {
                break;
            };
            if flags & 2 != 0 {
                r.tracks.clear();
            }
            frame.clear();
            for _ in 0..count {
                let (Some(id), Some(x), Some(y), Some(opt)) =
                    (input.u8(), input.f32(), input.f32(), input.u8())
                else {
                    break;
                };
                let v = if opt & 1 != 0 { input.f32() } else { None };
                let yaw = if opt & 2 != 0 { input.f32() } else { None };
                frame.push(Detection {
                    track_id: u64::from(id),
                    class: AgentClass::ALL[usize::from(opt >> 2) % 4],
                    x,
                    y,
                    v,
                    yaw,
                });
            }
            if let Ok(report) = r.tracks.push_frame(t, &frame) {
                assert!(report.accepted <= CAPACITY);
                assert_eq!(report.accepted + report.over_capacity, frame.len());
            }
            let now = t + f64::from(late);
            let Ok(window) = r.tracks.window() else {
                continue;
            };
            let camera = (flags & 1 != 0).then_some(&r.image);
            r.robot
                .decide_into(camera, None, window, now, &mut r.decision);
            let d = &r.decision;
            assert!(
                !matches!(
                    d.verdict,
                    Verdict::DontCross {
                        reason: Reason::Panicked
                    }
                ),
                "the engine panicked"
            );
            if d.cross() {
                assert!(window.dropped.is_empty() && window.over_capacity == 0);
                for slot in 0..window.n_max {
                    for f in 0..window.t_obs {
                        if window.mask[slot * window.t_obs + f] == 1.0 {
                            let p = window.feature(slot, f);
                            assert!(p.iter().all(|v| v.is_finite()));
                            assert!(p[0].abs() <= 1000.0 && p[1].abs() <= 1000.0, "{p:?}");
                        }
                    }
                }
                let age = now - window.frame_times[window.t_obs - 1];
                assert!(
                    age.is_finite() && age <= 1.0,
                    "Cross on a window {age} s old"
                );
            }
        }
    });
});
