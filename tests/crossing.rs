//! The robot-facing decision: every fail-safe path gives Don't cross with
//! its reason, the motion-only fallback declares itself, and a normal
//! decision reports p_cross, the light, the trajectories and dropped agents.

mod common;

use std::collections::HashMap;

use common::{SplitMix64, golden};
use streetcross::crossing::{
    CrossingPredictor, Decision, LightState, Mode, Reason, Safety, Verdict,
};
use streetcross::io::image::Rgb;
use streetcross::io::tensor_file::{read_tensors, tensors_to_bytes};
use streetcross::io::weights::WeightFile;
use streetcross::scene::tracker::TrackerWindow;
use streetcross::scene::window::Window;
use streetcross::scene::{AgentClass, Detection, Profile};

/// A camera frame: a smooth random picture.
fn camera(w: usize, h: usize) -> Rgb {
    let mut rng = SplitMix64::new(3);
    let data = (0..w * h * 3)
        .map(|_| 127.0 + 100.0 * rng.signed_unit())
        .collect();
    Rgb {
        width: w,
        height: h,
        data,
    }
}

/// Ten agents walking for 8 frames at 2.5 fps (t = 0 .. 2.8 s).
fn walking(tracks: &mut TrackerWindow, agents: u64) -> f64 {
    let mut t = 0.0;
    for tick in 0..8 {
        t = tick as f64 * 0.4;
        let frame: Vec<Detection> = (0..agents)
            .map(|id| Detection {
                track_id: id,
                class: AgentClass::Pedestrian,
                x: id as f32 - 0.4 * t as f32,
                y: 3.0 - 0.1 * id as f32,
                v: None,
                yaw: None,
            })
            .collect();
        let report = tracks.push_frame(t, &frame).unwrap();
        assert_eq!(report.over_capacity, 0);
    }
    t
}

/// The goldens are seeded random models: allowed to decide here, where the
/// paths and not the decisions are under test (`tests/fail_safe.rs` checks
/// that they are refused by default).
fn untrained_allowed() -> Safety {
    Safety {
        allow_untrained: true,
        ..Safety::default()
    }
}

fn predictor() -> CrossingPredictor {
    CrossingPredictor::load(golden("arcp_avg.safetensors"), 2)
        .unwrap()
        .with_safety(untrained_allowed())
}

#[test]
fn a_normal_decision_reports_everything() {
    let mut robot = predictor();
    let mut tracks = robot.tracker(32).unwrap();
    let now = walking(&mut tracks, 3);
    let image = camera(80, 60);
    let d = robot.decide(Some(&image), None, tracks.window().unwrap(), now);
    assert_eq!(d.mode, Mode::Full);
    let p = d.p_cross().expect("the model ran");
    assert!(p.is_finite() && (0.0..=1.0).contains(&p));
    let threshold = robot.model().config().threshold;
    assert_eq!(d.cross(), p >= threshold);
    match d.verdict {
        Verdict::Cross {
            p_cross,
            threshold: t,
        } => assert!(p_cross >= t && t == threshold),
        Verdict::DontCross {
            reason:
                Reason::BelowThreshold {
                    p_cross,
                    threshold: t,
                },
        } => assert!(p_cross < t && t == threshold),
        ref other => panic!("unexpected verdict {other}"),
    }
    let light = d.light.expect("the image stream ran");
    assert_eq!(light.probs.len(), 4);
    // The golden's classes are off, red, green, yellow: a named state.
    let named = [
        LightState::Off,
        LightState::Red,
        LightState::Green,
        LightState::Yellow,
    ];
    assert_eq!(light.state, named[light.class]);
    let best = light.probs[light.class];
    assert!(light.probs.iter().all(|&q| q <= best));
    let traj = d.trajectories.expect("the motion stream ran");
    assert_eq!(traj.mean.len(), 4 * 6 * 3);
    // Three agents in N_max 4 slots: none dropped.
    assert!(d.dropped_agents.is_empty());
    assert!(d.timings.total >= d.timings.motion + d.timings.image);
}

#[test]
fn missing_image_is_dont_cross() {
    let mut robot = predictor();
    let mut tracks = robot.tracker(32).unwrap();
    let now = walking(&mut tracks, 3);
    let d = robot.decide(None, None, tracks.window().unwrap(), now);
    assert!(!d.cross());
    assert_eq!(d.verdict.reason(), Some(&Reason::MissingImage));
    assert_eq!(d.p_cross(), None);
    assert_eq!(d.mode, Mode::NotRun);
}

#[test]
fn empty_and_stale_windows_are_dont_cross() {
    let mut robot = predictor();
    let image = camera(64, 64);
    let d = robot.decide(Some(&image), None, &Window::default(), 0.0);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::EmptyWindow),
        "{}",
        d.verdict
    );

    let mut tracks = robot.tracker(32).unwrap();
    let now = walking(&mut tracks, 3);
    let window = tracks.window().unwrap().clone();
    let d = robot.decide(Some(&image), None, &window, now + 5.0);
    assert!(
        matches!(d.verdict.reason(), Some(Reason::StaleWindow { age }) if (age - 5.0).abs() < 1e-9)
    );
    // A frame from the future means the clocks disagree.
    let d = robot.decide(Some(&image), None, &window, now - 1.0);
    assert!(matches!(
        d.verdict.reason(),
        Some(Reason::StaleWindow { .. })
    ));
    let d = robot.decide(Some(&image), None, &window, f64::NAN);
    assert!(matches!(
        d.verdict.reason(),
        Some(Reason::StaleWindow { .. })
    ));
    // A longer allowance accepts the same window.
    let mut lenient = predictor().with_safety(Safety {
        max_window_age: 10.0,
        ..untrained_allowed()
    });
    assert!(matches!(
        lenient.decide(Some(&image), None, &window, now + 5.0).mode,
        Mode::Full
    ));
}

#[test]
fn malformed_inputs_are_dont_cross_with_the_reason() {
    let mut robot = predictor();
    let image = camera(64, 64);
    // A window shaped for another model.
    let mut other = TrackerWindow::new(9, 8, Profile::Pose, 16).unwrap();
    let now = walking(&mut other, 2);
    let d = robot.decide(Some(&image), None, other.window().unwrap(), now);
    assert!(!d.cross());
    // The engine's typed error, not only its text.
    assert!(
        matches!(d.verdict.reason(), Some(Reason::Error(e))
            if matches!(**e, streetcross::Error::Invalid { .. }) && e.to_string().contains("window has")),
        "{}",
        d.verdict
    );
    // A non-finite observation where the mask says the agent is there.
    let mut tracks = robot.tracker(32).unwrap();
    let now = walking(&mut tracks, 2);
    let mut window = tracks.window().unwrap().clone();
    window.data[0] = f32::NAN;
    let d = robot.decide(Some(&image), None, &window, now);
    assert!(!d.cross());
    assert!(
        matches!(d.verdict.reason(), Some(Reason::Error(e)) if e.to_string().contains("non-finite")),
        "{}",
        d.verdict
    );
    // An image with no pixels.
    let empty = Rgb {
        width: 0,
        height: 0,
        data: Vec::new(),
    };
    let mut d = Decision::default();
    robot.decide_into(Some(&empty), None, tracks.window().unwrap(), now, &mut d);
    assert_eq!(
        d.verdict.reason(),
        Some(&Reason::ImageTooSmall {
            width: 0,
            height: 0,
            min_side: 8
        }),
        "{}",
        d.verdict
    );
    // Pixels that do not match the size the image claims.
    let short = Rgb {
        width: 64,
        height: 64,
        data: vec![0.0; 10],
    };
    robot.decide_into(Some(&short), None, tracks.window().unwrap(), now, &mut d);
    assert!(
        matches!(d.verdict.reason(), Some(Reason::Error(_))),
        "{}",
        d.verdict
    );
    assert_eq!(
        (d.mode, d.light.is_none(), d.trajectories.is_none()),
        (Mode::NotRun, true, true)
    );
    // And the predictor still works afterwards, into the same decision.
    robot.decide_into(Some(&image), None, tracks.window().unwrap(), now, &mut d);
    assert_eq!(d.mode, Mode::Full);
    assert!(d.light.is_some() && d.p_cross().is_some());
}

/// The weights of `arcp_avg` with one tensor scaled: a model whose output
/// overflows.
fn overflowing_model() -> Vec<u8> {
    let path = golden("arcp_avg.safetensors");
    let config = serde_json::to_string(WeightFile::open(&path).unwrap().config()).unwrap();
    let mut tensors = read_tensors(&path).unwrap();
    let fc2 = tensors.get_mut("fusion.fc2.weight").unwrap();
    fc2.data
        .iter_mut()
        .enumerate()
        .for_each(|(i, w)| *w = if i % 2 == 0 { 3e38 } else { -3e38 });
    let list: Vec<(&str, &[usize], &[f32])> = tensors
        .iter()
        .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice()))
        .collect();
    tensors_to_bytes(
        &list,
        Some(&HashMap::from([("config".to_string(), config)])),
    )
    .unwrap()
}

#[test]
fn non_finite_output_is_dont_cross() {
    let mut robot = CrossingPredictor::from_bytes(&overflowing_model(), 1)
        .unwrap()
        .with_safety(untrained_allowed());
    let mut tracks = robot.tracker(32).unwrap();
    let now = walking(&mut tracks, 3);
    let d = robot.decide(Some(&camera(64, 64)), None, tracks.window().unwrap(), now);
    assert_eq!(d.verdict.reason(), Some(&Reason::NonFiniteOutput));
    assert_eq!(d.p_cross(), None);
}

#[test]
fn motion_only_fallback_must_match_the_window() {
    // arcp_motion_only predicts xy windows of 3 slots; the main model wants
    // pose windows of 4: refused with the reason.
    let err = predictor()
        .with_motion_only(golden("arcp_motion_only.safetensors"))
        .unwrap_err();
    assert!(
        err.to_string().contains("differs from the main model"),
        "{err}"
    );
}

#[test]
fn the_motion_only_fallback_decides_while_the_camera_is_down() {
    // arcp_motion_fallback reads the same pose windows as arcp_avg.
    let mut robot = predictor()
        .with_motion_only(golden("arcp_motion_fallback.safetensors"))
        .unwrap();
    let mut tracks = robot.tracker(32).unwrap();
    let now = walking(&mut tracks, 3);
    let d = robot.decide(None, None, tracks.window().unwrap(), now);
    assert_eq!(d.mode, Mode::MotionOnly, "{}", d.verdict);
    assert!(d.light.is_none() && d.trajectories.is_some());
    assert!(d.p_cross().is_some());
    // With the camera back, the full model decides again.
    let d = robot.decide(Some(&camera(64, 64)), None, tracks.window().unwrap(), now);
    assert_eq!(d.mode, Mode::Full);
    assert!(d.light.is_some());
}

#[test]
fn a_motion_only_model_decides_without_a_camera() {
    let mut robot = CrossingPredictor::load(golden("arcp_motion_only.safetensors"), 1)
        .unwrap()
        .with_safety(untrained_allowed());
    let mut tracks = robot.tracker(8).unwrap();
    let now = walking(&mut tracks, 2);
    let d = robot.decide(None, None, tracks.window().unwrap(), now);
    assert_eq!(d.mode, Mode::Full, "{}", d.verdict);
    assert!(d.light.is_none() && d.trajectories.is_some());
    assert!(d.p_cross().is_some());
}

#[test]
fn a_decision_is_owned_and_light_states_are_typed() {
    let mut robot = predictor();
    let mut tracks = robot.tracker(32).unwrap();
    let now = walking(&mut tracks, 3);
    let image = camera(64, 64);
    // Two decisions held at once: neither borrows the predictor.
    let first = robot.decide(Some(&image), None, tracks.window().unwrap(), now);
    let second = robot.decide(None, None, tracks.window().unwrap(), now);
    assert_eq!(first.mode, Mode::Full);
    assert_eq!(second.mode, Mode::NotRun);
    assert!(!second.cross() && first.cross() == first.verdict.is_cross());
    assert_eq!(LightState::from_class(1, "Red"), LightState::Red);
    assert_eq!(LightState::from_class(4, "flashing"), LightState::Other(4));
    assert_eq!(LightState::Green.to_string(), "green");
}

#[test]
fn models_can_move_between_threads_and_be_shared() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<CrossingPredictor>();
    send_sync::<streetcross::nets::arcp::Arcp>();
    send_sync::<streetcross::nets::attenet::Attenet>();
    send_sync::<streetcross::nets::ia_tcnn::IaTcnn>();
    send_sync::<streetcross::kernels::ThreadPool>();
    send_sync::<TrackerWindow>();
    send_sync::<Decision>();
}
