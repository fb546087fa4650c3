//! The crossing decision's fail-safe checks. Each case runs a model that
//! would answer Cross to anything (`arcp_avg` with threshold 0), so every
//! Don't cross below is the check's, with its exact reason; the next good
//! input then gives a normal decision again.

mod common;

use std::collections::HashMap;
use std::process::Command;
use std::time::Duration;

use common::golden;
use serde_json::{Value, json};
use streetcross::crossing::{CrossingPredictor, Decision, Mode, Reason, Safety, untrained};
use streetcross::io::image::{Rgb, Roi};
use streetcross::io::tensor_file::{read_tensors, tensors_to_bytes};
use streetcross::io::weights::WeightFile;
use streetcross::scene::tracker::TrackerWindow;
use streetcross::scene::{AgentClass, Detection};

const SEEDED: &str = "random init, seed 601";

/// `arcp_avg` (pose, N_max 4, T_obs 8) with its config edited by `edit`.
fn model_bytes(edit: impl Fn(&mut Value)) -> Vec<u8> {
    let path = golden("arcp_avg.safetensors");
    let mut config = Value::Object(WeightFile::open(&path).unwrap().config().clone());
    edit(&mut config);
    let tensors = read_tensors(&path).unwrap();
    let list: Vec<(&str, &[usize], &[f32])> = tensors
        .iter()
        .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice()))
        .collect();
    let meta = HashMap::from([("config".to_string(), config.to_string())]);
    tensors_to_bytes(&list, Some(&meta)).unwrap()
}

/// A model that crosses whenever it runs (threshold 0), allowed to decide
/// although untrained, with a frame interval when `frame_interval` is set.
fn always_crosses(frame_interval: Option<f64>, safety: Safety) -> CrossingPredictor {
    let bytes = model_bytes(|c| {
        c["threshold"] = json!(0.0);
        if let Some(dt) = frame_interval {
            c["tcnn"]["frame_interval"] = json!(dt);
        }
    });
    CrossingPredictor::from_bytes(&bytes, 1)
        .unwrap()
        .with_safety(Safety {
            allow_untrained: true,
            ..safety
        })
}

fn camera(w: usize, h: usize) -> Rgb {
    Rgb {
        width: w,
        height: h,
        data: (0..w * h * 3).map(|i| (i * 37 % 256) as f32).collect(),
    }
}

fn walker(id: u64, t: f64) -> Detection {
    Detection {
        track_id: id,
        class: AgentClass::Pedestrian,
        x: 4.0 + id as f32 - 0.5 * t as f32,
        y: 2.0,
        v: None,
        yaw: None,
    }
}

/// Pushes one frame per time of `times` with `agents` walkers; the newest time.
fn push(tracks: &mut TrackerWindow, times: &[f64], agents: u64) -> f64 {
    for &t in times {
        let frame: Vec<Detection> = (0..agents).map(|id| walker(id, t)).collect();
        let _ = tracks.push_frame(t, &frame).unwrap();
    }
    *times.last().unwrap()
}

fn ticks(start: f64, step: f64, n: usize) -> Vec<f64> {
    (0..n).map(|k| start + step * k as f64).collect()
}

/// A normal decision: the model ran, and (threshold 0) crossed.
fn assert_normal(d: &Decision) {
    assert_eq!(d.mode, Mode::Full, "{}", d.verdict);
    assert!(d.cross(), "{}", d.verdict);
}

#[test]
fn agents_beyond_n_max_or_the_tracker_capacity_are_dont_cross() {
    let mut robot = always_crosses(None, Safety::default());
    let image = camera(64, 64);
    let mut tracks = robot.tracker(64).unwrap();
    let now = push(&mut tracks, &ticks(0.0, 0.4, 8), 100);
    let window = tracks.window().unwrap();
    assert_eq!((window.dropped.len(), window.over_capacity), (60, 36));
    let d = robot.decide(Some(&image), None, window, now);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::TooManyAgents {
            seen: 100,
            slots: 4,
            not_stored: 36
        }),
        "{}",
        d.verdict
    );
    assert_eq!(d.mode, Mode::NotRun);
    // Who was left out for want of a slot.
    assert_eq!(d.dropped_agents, (4..64).collect::<Vec<u64>>());
    assert!(
        d.verdict
            .to_string()
            .contains("100 agents seen, the model holds 4")
    );

    // Five agents: one without a slot, none lost by the tracker.
    let now = push(&mut tracks, &ticks(now + 0.4, 0.4, 8), 5);
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), now);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::TooManyAgents {
            seen: 5,
            slots: 4,
            not_stored: 0
        })
    );
    assert_eq!(d.dropped_agents, [4]);

    // A tracker smaller than the slots loses agents too.
    let mut small = robot.tracker(2).unwrap();
    let t = push(&mut small, &ticks(0.0, 0.4, 8), 3);
    let d = robot.decide(Some(&image), None, small.window().unwrap(), t);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::TooManyAgents {
            seen: 3,
            slots: 4,
            not_stored: 1
        })
    );

    // Once the crowded frames have left the window: a normal decision.
    let now = push(&mut tracks, &ticks(now + 0.4, 0.4, 8), 3);
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), now);
    assert_normal(&d);
    assert!(d.dropped_agents.is_empty());
}

#[test]
fn frames_not_spaced_at_the_model_interval_are_dont_cross() {
    let mut robot = always_crosses(Some(0.4), Safety::default());
    let expected = f64::from(0.4f32);
    let image = camera(64, 64);
    let mut tracks = robot.tracker(8).unwrap();

    // Milliseconds for seconds: frames 400 "s" apart.
    let now = push(&mut tracks, &ticks(0.0, 400.0, 8), 2);
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), now);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::FrameSpacing {
            measured: 400.0,
            expected
        }),
        "{}",
        d.verdict
    );

    // A 4.8 s gap inside the window.
    tracks.clear();
    let mut times = ticks(0.0, 0.4, 4);
    times.extend(ticks(6.0, 0.4, 4));
    let now = push(&mut tracks, &times, 2);
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), now);
    match d.verdict.reason() {
        Some(&Reason::FrameSpacing {
            measured,
            expected: e,
        }) => {
            assert!((measured - 4.8).abs() < 1e-9 && e == expected, "{measured}")
        }
        other => panic!("expected FrameSpacing, got {other:?}"),
    }
    assert!(
        d.verdict.to_string().contains("4.800 s apart"),
        "{}",
        d.verdict
    );

    // Another data set's rate: DUT's 12 frames at 23.976 fps.
    tracks.clear();
    let now = push(&mut tracks, &ticks(0.0, 12.0 / 23.976, 8), 2);
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), now);
    assert!(
        matches!(d.verdict.reason(), Some(Reason::FrameSpacing { .. })),
        "{}",
        d.verdict
    );

    // Jitter within the tolerance, and a window still filling up (its
    // leading frame times are extrapolated, not measured): normal.
    tracks.clear();
    let jittered = [0.0, 0.42, 0.8, 1.18, 1.6, 2.0, 2.41, 2.8];
    let now = push(&mut tracks, &jittered[..1], 2);
    assert_normal(&robot.decide(Some(&image), None, tracks.window().unwrap(), now));
    let now = push(&mut tracks, &jittered[1..], 2);
    assert_normal(&robot.decide(Some(&image), None, tracks.window().unwrap(), now));

    // A model that states no interval checks none: 4 s apart is accepted.
    let mut unchecked = always_crosses(None, Safety::default());
    let mut tracks = unchecked.tracker(8).unwrap();
    let now = push(&mut tracks, &ticks(0.0, 4.0, 8), 2);
    assert_normal(&unchecked.decide(Some(&image), None, tracks.window().unwrap(), now));
}

#[test]
fn implausible_positions_speeds_and_images_are_dont_cross() {
    let mut robot = always_crosses(None, Safety::default());
    let image = camera(64, 64);
    let mut tracks = robot.tracker(8).unwrap();
    let times = ticks(0.0, 0.4, 8);
    push(&mut tracks, &times[..7], 1);
    let far = Detection {
        x: 1e30,
        ..walker(7, 2.8)
    };
    let _ = tracks.push_frame(2.8, &[walker(0, 2.8), far]).unwrap();
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), 2.8);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::ImplausiblePosition {
            track_id: Some(7),
            x: 1e30,
            y: 2.0,
            limit: 1000.0
        }),
        "{}",
        d.verdict
    );

    // A measured speed of 100 m/s.
    tracks.clear();
    push(&mut tracks, &times[..7], 1);
    let fast = Detection {
        v: Some(100.0),
        ..walker(0, 2.8)
    };
    let _ = tracks.push_frame(2.8, &[fast]).unwrap();
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), 2.8);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::ImplausibleSpeed {
            track_id: Some(0),
            speed: 100.0,
            limit: 60.0
        }),
        "{}",
        d.verdict
    );

    // A 50 m jump in 0.4 s: 125 m/s between two frames.
    tracks.clear();
    push(&mut tracks, &times[..7], 1);
    let jump = Detection {
        x: walker(0, 2.4).x + 50.0,
        ..walker(0, 2.8)
    };
    let _ = tracks.push_frame(2.8, &[jump]).unwrap();
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), 2.8);
    match d.verdict.reason() {
        Some(&Reason::ImplausibleSpeed {
            track_id: Some(0),
            speed,
            limit: 60.0,
        }) => assert!((speed - 125.0).abs() < 1e-3, "{speed}"),
        other => panic!("expected ImplausibleSpeed, got {other:?}"),
    }

    // A 1 x 1 camera image, and a 4 x 4 light region of a good one.
    tracks.clear();
    let now = push(&mut tracks, &times, 2);
    let d = robot.decide(Some(&camera(1, 1)), None, tracks.window().unwrap(), now);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::ImageTooSmall {
            width: 1,
            height: 1,
            min_side: 8
        })
    );
    let region = Roi {
        x: 10,
        y: 10,
        width: 4,
        height: 4,
    };
    let d = robot.decide(Some(&image), Some(region), tracks.window().unwrap(), now);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::ImageTooSmall {
            width: 4,
            height: 4,
            min_side: 8
        })
    );

    // The bounds are the caller's: a 2 km bound accepts 1.5 km.
    let mut wide = always_crosses(
        None,
        Safety {
            max_distance: 2000.0,
            ..Safety::default()
        },
    );
    let mut far_tracks = wide.tracker(8).unwrap();
    for &t in &times {
        let d = Detection {
            x: 1500.0,
            ..walker(0, t)
        };
        let _ = far_tracks.push_frame(t, &[d]).unwrap();
    }
    assert_normal(&wide.decide(Some(&image), None, far_tracks.window().unwrap(), 2.8));

    // And the next good input decides normally.
    assert_normal(&robot.decide(Some(&image), None, tracks.window().unwrap(), now));
}

#[test]
fn an_untrained_model_is_dont_cross_unless_allowed() {
    assert!(untrained("") && untrained(SEEDED) && untrained("UNTRAINED demo"));
    assert!(untrained("seeded example"));
    assert!(!untrained("fsc training split, epoch 40"));

    let bytes = model_bytes(|c| c["threshold"] = json!(0.0));
    let mut robot = CrossingPredictor::from_bytes(&bytes, 1).unwrap();
    assert_eq!(robot.untrained(), Some(SEEDED));
    let image = camera(64, 64);
    let mut tracks = robot.tracker(8).unwrap();
    let now = push(&mut tracks, &ticks(0.0, 0.4, 8), 2);
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), now);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::UntrainedModel {
            trained_on: SEEDED.into()
        }),
        "{}",
        d.verdict
    );
    assert!(d.verdict.to_string().contains("UNTRAINED"));

    // Allowed explicitly: it decides.
    robot.set_safety(Safety {
        allow_untrained: true,
        ..Safety::default()
    });
    assert_normal(&robot.decide(Some(&image), None, tracks.window().unwrap(), now));

    // A model whose every part says it is trained decides by default.
    let trained = model_bytes(|c| {
        c["threshold"] = json!(0.0);
        c["tcnn"]["trained_on"] = json!("street scenes, epoch 12");
        c["attenet"]["trained_on"] = json!("street scenes, epoch 12");
        c["trained_on"] = json!("street scenes, epoch 12");
    });
    let mut robot = CrossingPredictor::from_bytes(&trained, 1).unwrap();
    assert_eq!(robot.untrained(), None);
    assert_normal(&robot.decide(Some(&image), None, tracks.window().unwrap(), now));
    // One untrained part is enough to refuse.
    let half = model_bytes(|c| c["trained_on"] = json!("street scenes, epoch 12"));
    let robot = CrossingPredictor::from_bytes(&half, 1).unwrap();
    assert_eq!(robot.untrained(), Some(SEEDED));
}

#[test]
fn the_cli_says_untrained_loudly_and_refuses_to_cross() {
    let run = |extra: &[&str]| {
        let mut args = vec![
            "decide",
            "--weights",
            "tests/golden/arcp_avg.safetensors",
            "--tracks",
            "examples/data/street_scene.csv",
            "--image",
            "tests/golden/images/scene_rgb.png",
            "--threads",
            "1",
        ];
        args.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_streetcross"))
            .args(&args)
            .output()
            .unwrap()
    };
    let o = run(&[]);
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{err}");
    assert!(err.contains("UNTRAINED"), "{err}");
    assert!(
        out.lines()
            .all(|l| l.contains("DON'T CROSS") && l.contains("UNTRAINED")),
        "{out}"
    );
    let o = run(&["--allow-untrained"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("UNTRAINED"));
    assert!(
        !String::from_utf8_lossy(&o.stdout).contains("UNTRAINED model"),
        "allowed: the model decides"
    );
    for (cmd, weights, extra) in [
        (
            "classify",
            "tests/golden/attenet_small.safetensors",
            "tests/golden/images/scene_rgb.png",
        ),
        ("predict", "weights/example/ia_tcnn_xy_eth.safetensors", ""),
    ] {
        let mut args = vec![cmd, "--weights", weights];
        if cmd == "predict" {
            args.extend(["--tracks", "examples/data/street_scene.csv"]);
        } else {
            args.push(extra);
        }
        let o = Command::new(env!("CARGO_BIN_EXE_streetcross"))
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.success() && err.contains("UNTRAINED"),
            "{cmd}: {err}"
        );
    }
}

#[test]
fn a_late_decision_is_dont_cross_with_the_time_taken() {
    let deadline = Duration::from_nanos(1);
    let mut robot = always_crosses(
        None,
        Safety {
            deadline: Some(deadline),
            ..Safety::default()
        },
    );
    let image = camera(64, 64);
    let mut tracks = robot.tracker(8).unwrap();
    let now = push(&mut tracks, &ticks(0.0, 0.4, 8), 2);
    let mut d = Decision::default();
    robot.decide_into(Some(&image), None, tracks.window().unwrap(), now, &mut d);
    match d.verdict.reason() {
        Some(&Reason::DeadlineMissed { took, deadline: dl }) => {
            assert!(took > dl && dl == deadline && took == d.timings.total)
        }
        other => panic!("expected DeadlineMissed, got {other:?}"),
    }
    assert_eq!((d.mode, d.light.is_none()), (Mode::NotRun, true));
    assert!(d.verdict.to_string().contains("past the deadline"));

    // A deadline it meets, into the same decision: normal again.
    robot.set_safety(Safety {
        deadline: Some(Duration::from_secs(60)),
        ..robot.safety()
    });
    robot.decide_into(Some(&image), None, tracks.window().unwrap(), now, &mut d);
    assert_normal(&d);
    assert!(d.light.is_some());
}
