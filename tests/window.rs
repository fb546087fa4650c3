//! The observation window: slot order, masks, dropped agents, pose features
//! and input errors.

mod common;

use std::f32::consts::{FRAC_PI_2, PI};

use streetcross::Error;
use streetcross::scene::window::{Window, WindowBuilder};
use streetcross::scene::{AgentClass, Detection, Profile, TimedDetection};

use common::SplitMix64;

const EPS: f32 = 1e-6;

fn det(t: f64, track_id: u64, x: f32, y: f32) -> TimedDetection {
    posed(t, track_id, x, y, None, None)
}

fn posed(
    t: f64,
    track_id: u64,
    x: f32,
    y: f32,
    v: Option<f32>,
    yaw: Option<f32>,
) -> TimedDetection {
    let class = AgentClass::Pedestrian;
    let detection = Detection {
        track_id,
        class,
        x,
        y,
        v,
        yaw,
    };
    TimedDetection { t, detection }
}

/// Frame times 0, 0.5, 1.0, ...
fn frames(n: usize) -> Vec<f64> {
    (0..n).map(|i| i as f64 * 0.5).collect()
}

fn mask_row(w: &Window, slot: usize) -> Vec<f32> {
    w.mask[slot * w.t_obs..(slot + 1) * w.t_obs].to_vec()
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() <= EPS * b.abs().max(1.0)
}

fn assert_features(w: &Window, slot: usize, frame: usize, want: &[f32]) {
    let got = w.feature(slot, frame);
    assert!(
        got.len() == want.len() && got.iter().zip(want).all(|(&g, &e)| close(g, e)),
        "slot {slot} frame {frame}: got {got:?}, want {want:?}"
    );
}

fn problems(e: Error) -> Vec<String> {
    match e {
        Error::Invalid { what, problems } => {
            assert_eq!(what, "window");
            problems
        }
        other => panic!("expected Error::Invalid, got {other:?}"),
    }
}

#[test]
fn slots_ordered_by_first_detection_then_track_id() {
    let b = WindowBuilder::new(5, 4, Profile::Xy).unwrap();
    let dets = [
        det(0.5, 7, 7.1, 0.0),
        det(0.0, 9, 9.0, 0.0),
        det(0.5, 3, 3.1, 0.0),
        det(0.0, 5, 5.0, 0.0),
        det(0.5, 9, 9.1, 0.0),
        det(1.0, 3, 3.2, 0.0),
        // Before the window: neither an agent nor an earlier first sighting.
        det(-0.5, 3, 3.9, 0.0),
        det(-0.5, 1, 1.9, 0.0),
    ];
    let w = b.build(&dets, &frames(4)).unwrap();
    assert_eq!(w.slots, [Some(5), Some(9), Some(3), Some(7), None]);
    assert!(w.dropped.is_empty());
    assert_eq!((w.n_max, w.t_obs, w.features), (5, 4, 2));
    assert_eq!(w.data.len(), 5 * 4 * 2);
    assert_eq!(w.mask.len(), 5 * 4);
    assert_eq!(w.frame_times, frames(4));
    assert_eq!(mask_row(&w, 0), [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(mask_row(&w, 1), [1.0, 1.0, 0.0, 0.0]);
    assert_eq!(mask_row(&w, 2), [0.0, 1.0, 1.0, 0.0]);
    assert_eq!(mask_row(&w, 3), [0.0, 1.0, 0.0, 0.0]);
    assert_eq!(mask_row(&w, 4), [0.0; 4]);
    assert_features(&w, 1, 0, &[9.0, 0.0]);
    assert_features(&w, 1, 1, &[9.1, 0.0]);
    assert_features(&w, 2, 1, &[3.1, 0.0]);
    assert_features(&w, 2, 2, &[3.2, 0.0]);
    assert_features(&w, 2, 0, &[0.0, 0.0]);
    assert!(w.data[4 * 4 * 2..].iter().all(|&v| v == 0.0));
}

#[test]
fn appearance_vanishing_and_gaps() {
    let b = WindowBuilder::new(3, 4, Profile::Xy).unwrap();
    let dets = [
        // Track 1 vanishes after frame 1.
        det(0.0, 1, 1.0, -1.0),
        det(0.5, 1, 1.5, -1.5),
        // Track 2 appears at frame 2.
        det(1.0, 2, 2.0, -2.0),
        det(1.5, 2, 2.5, -2.5),
        // Track 3 is missed at frame 1.
        det(0.0, 3, 3.0, -3.0),
        det(1.0, 3, 3.5, -3.5),
        det(1.5, 3, 3.75, -3.75),
    ];
    let w = b.build(&dets, &frames(4)).unwrap();
    assert_eq!(w.slots, [Some(1), Some(3), Some(2)]);
    assert_eq!(mask_row(&w, 0), [1.0, 1.0, 0.0, 0.0]);
    assert_eq!(mask_row(&w, 1), [1.0, 0.0, 1.0, 1.0]);
    assert_eq!(mask_row(&w, 2), [0.0, 0.0, 1.0, 1.0]);
    assert_features(&w, 0, 1, &[1.5, -1.5]);
    assert_features(&w, 0, 2, &[0.0, 0.0]);
    assert_features(&w, 0, 3, &[0.0, 0.0]);
    assert_features(&w, 1, 0, &[3.0, -3.0]);
    assert_features(&w, 1, 1, &[0.0, 0.0]);
    assert_features(&w, 1, 2, &[3.5, -3.5]);
    assert_features(&w, 1, 3, &[3.75, -3.75]);
    assert_features(&w, 2, 0, &[0.0, 0.0]);
    assert_features(&w, 2, 2, &[2.0, -2.0]);
    assert_features(&w, 2, 3, &[2.5, -2.5]);
}

#[test]
fn time_tolerance_and_detections_between_frames() {
    let b = WindowBuilder::new(2, 3, Profile::Xy).unwrap();
    let dets = [
        det(0.5 + 5e-7, 1, 1.0, 0.0), // within 1e-6 of frame 1
        det(1.0 - 9e-7, 1, 2.0, 0.0), // within 1e-6 of frame 2
        det(0.25, 2, 9.0, 0.0),       // between frames: ignored
        det(1.0 + 2e-6, 2, 9.0, 0.0), // just outside the tolerance: ignored
        det(2.0, 2, 9.0, 0.0),        // after the window: ignored
    ];
    let w = b.build(&dets, &frames(3)).unwrap();
    assert_eq!(w.slots, [Some(1), None]);
    assert_eq!(mask_row(&w, 0), [0.0, 1.0, 1.0]);
    assert_eq!(mask_row(&w, 1), [0.0, 0.0, 0.0]);
    assert_features(&w, 0, 1, &[1.0, 0.0]);
    assert_features(&w, 0, 2, &[2.0, 0.0]);

    let mut wide = b;
    wide.time_tolerance = 0.3;
    let w = wide.build(&dets, &frames(3)).unwrap();
    // 0.25 is equally far from frames 0 and 1: the earlier frame wins.
    assert_eq!(w.slots, [Some(2), Some(1)]);
    assert_eq!(mask_row(&w, 0), [1.0, 0.0, 1.0]);
}

#[test]
fn agents_beyond_n_max_are_dropped_in_slot_order() {
    let b = WindowBuilder::new(2, 3, Profile::Xy).unwrap();
    let dets = [
        det(0.0, 4, 4.0, 0.0),
        det(0.5, 2, 2.0, 0.0),
        det(0.0, 8, 8.0, 0.0),
        det(1.0, 6, 6.0, 0.0),
        det(0.5, 1, 1.0, 0.0),
        det(1.0, 4, 4.5, 0.0),
    ];
    let w = b.build(&dets, &frames(3)).unwrap();
    assert_eq!(w.slots, [Some(4), Some(8)]);
    assert_eq!(w.dropped, [1, 2, 6]);
    assert_eq!(mask_row(&w, 0), [1.0, 0.0, 1.0]);
    assert_eq!(mask_row(&w, 1), [1.0, 0.0, 0.0]);
    assert_features(&w, 0, 2, &[4.5, 0.0]);
    // Nothing of a dropped agent leaks into the tensor.
    assert!(w.data.iter().all(|&v| [0.0, 4.0, 4.5, 8.0].contains(&v)));
}

#[test]
fn build_latest_uses_the_last_distinct_times() {
    let b = WindowBuilder::new(2, 3, Profile::Xy).unwrap();
    let dets: Vec<TimedDetection> = (0..6)
        .map(|i| det(10.0 + i as f64 * 0.5, 1, i as f32, 0.0))
        .collect();
    let w = b.build_latest(&dets).unwrap();
    assert_eq!(w.frame_times, [11.5, 12.0, 12.5]);
    assert_eq!(w.slots, [Some(1), None]);
    assert_eq!(mask_row(&w, 0), [1.0, 1.0, 1.0]);
    assert_features(&w, 0, 0, &[3.0, 0.0]);
    assert_features(&w, 0, 2, &[5.0, 0.0]);
}

#[test]
fn build_latest_with_fewer_frames_fills_the_last_ones() {
    let b = WindowBuilder::new(3, 4, Profile::Xy).unwrap();
    let dets = [
        det(10.5, 2, 2.5, 0.0),
        det(10.0, 1, 1.0, 0.0),
        // Jitter below the tolerance: the same frame as 10.5.
        det(10.5 - 5e-7, 1, 1.5, 0.0),
    ];
    let w = b.build_latest(&dets).unwrap();
    // Two frames are available; the two before are extrapolated at 0.5 s.
    assert_eq!(w.frame_times, [9.0, 9.5, 10.0, 10.5]);
    assert_eq!(w.slots, [Some(1), Some(2), None]);
    assert_eq!(mask_row(&w, 0), [0.0, 0.0, 1.0, 1.0]);
    assert_eq!(mask_row(&w, 1), [0.0, 0.0, 0.0, 1.0]);
    assert_features(&w, 0, 2, &[1.0, 0.0]);
    assert_features(&w, 0, 3, &[1.5, 0.0]);
    assert_features(&w, 1, 3, &[2.5, 0.0]);

    // One frame: period 1 s.
    let w = b.build_latest(&[det(3.0, 5, 1.0, 2.0)]).unwrap();
    assert_eq!(w.frame_times, [0.0, 1.0, 2.0, 3.0]);
    assert_eq!(mask_row(&w, 0), [0.0, 0.0, 0.0, 1.0]);
    assert_features(&w, 0, 3, &[1.0, 2.0]);

    // No detections: an empty window ending at 0.
    let w = b.build_latest(&[]).unwrap();
    assert_eq!(w.frame_times, [-3.0, -2.0, -1.0, 0.0]);
    assert_eq!(w.slots, [None, None, None]);
    assert!(w.mask.iter().chain(&w.data).all(|&v| v == 0.0));
}

#[test]
fn pose_features_from_given_speed_and_yaw() {
    let b = WindowBuilder::new(3, 2, Profile::Pose).unwrap();
    let h = 0.5f32.sqrt();
    let dets = [
        posed(0.0, 1, 1.0, 2.0, Some(1.25), Some(0.0)),
        posed(0.5, 1, 9.0, 9.0, Some(0.5), Some(PI)),
        posed(0.0, 2, -1.0, 0.0, Some(3.0), Some(-FRAC_PI_2)),
        // Given values win over what the positions would give.
        posed(0.5, 2, -1.0, 0.0, Some(7.0), Some(FRAC_PI_2)),
    ];
    let w = b.build(&dets, &frames(2)).unwrap();
    assert_eq!(w.features, 5);
    assert_eq!(w.data.len(), 3 * 2 * 5);
    assert_features(&w, 0, 0, &[1.0, 2.0, 1.25, 1.0, 0.0]);
    // yaw = pi: (cos(pi/2), sin(pi/2)) = (0, 1).
    assert_features(&w, 0, 1, &[9.0, 9.0, 0.5, 0.0, 1.0]);
    assert_features(&w, 1, 0, &[-1.0, 0.0, 3.0, h, -h]);
    assert_features(&w, 1, 1, &[-1.0, 0.0, 7.0, h, h]);
    assert!(w.data[2 * 2 * 5..].iter().all(|&v| v == 0.0));
}

#[test]
fn quaternion_of_yaw_half_pi() {
    let b = WindowBuilder::new(1, 1, Profile::Pose).unwrap();
    let w = b
        .build(&[posed(0.0, 1, 0.0, 0.0, None, Some(FRAC_PI_2))], &[0.0])
        .unwrap();
    let [_, _, v, qw, qz] = w.feature(0, 0) else {
        panic!("five features expected")
    };
    assert_eq!(*v, 0.0);
    assert!(
        (qw - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-7,
        "qw = {qw}"
    );
    assert!(
        (qz - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-7,
        "qz = {qz}"
    );
    assert!((qw * qw + qz * qz - 1.0).abs() < 1e-6);
}

#[test]
fn pose_features_from_finite_differences() {
    let b = WindowBuilder::new(6, 4, Profile::Pose).unwrap();
    let dets = [
        // Track 1: moves by (3, 4) in 0.5 s, missed at frame 2, stands
        // still at frame 3 (backward difference over 1.0 s is zero).
        det(0.0, 1, 0.0, 0.0),
        det(0.5, 1, 3.0, 4.0),
        det(1.5, 1, 3.0, 4.0),
        // Track 2: moves west by 1 in 0.5 s.
        det(0.0, 2, 2.0, 0.0),
        det(0.5, 2, 1.0, 0.0),
        // Track 3: seen once.
        det(0.0, 3, 5.0, 5.0),
        // Track 4: stands still, then moves north by 1 in 0.5 s.
        det(0.0, 4, 1.0, 1.0),
        det(0.5, 4, 1.0, 1.0),
        det(1.0, 4, 1.0, 2.0),
        // Track 5: never moves.
        det(0.0, 5, -2.0, 3.0),
        det(1.5, 5, -2.0, 3.0),
        // Track 6: speed given, heading derived (south-east, 1 s gap).
        posed(0.5, 6, 0.0, 0.0, Some(0.25), None),
        posed(1.5, 6, 1.0, -1.0, None, None),
    ];
    let w = b.build(&dets, &frames(4)).unwrap();
    assert_eq!(
        w.slots,
        [Some(1), Some(2), Some(3), Some(4), Some(5), Some(6)]
    );
    // atan2(4, 3) = 2 * atan(1/2): half-angle (cos, sin) = (2, 1) / sqrt 5.
    let (c, s) = (2.0 / 5f32.sqrt(), 1.0 / 5f32.sqrt());
    assert_features(&w, 0, 0, &[0.0, 0.0, 10.0, c, s]); // forward difference
    assert_features(&w, 0, 1, &[3.0, 4.0, 10.0, c, s]); // backward difference
    assert_features(&w, 0, 2, &[0.0; 5]); // masked out
    assert_features(&w, 0, 3, &[3.0, 4.0, 0.0, c, s]); // stopped: keeps heading
    // Heading pi: (cos, sin)(pi / 2) = (0, 1).
    assert_features(&w, 1, 0, &[2.0, 0.0, 2.0, 0.0, 1.0]);
    assert_features(&w, 1, 1, &[1.0, 0.0, 2.0, 0.0, 1.0]);
    assert_features(&w, 2, 0, &[5.0, 5.0, 0.0, 1.0, 0.0]);
    // Standing still before moving north: heading pi/2 from the later move.
    let h = 0.5f32.sqrt();
    assert_features(&w, 3, 0, &[1.0, 1.0, 0.0, h, h]);
    assert_features(&w, 3, 1, &[1.0, 1.0, 0.0, h, h]);
    assert_features(&w, 3, 2, &[1.0, 2.0, 2.0, h, h]);
    assert_features(&w, 4, 0, &[-2.0, 3.0, 0.0, 1.0, 0.0]);
    assert_features(&w, 4, 3, &[-2.0, 3.0, 0.0, 1.0, 0.0]);
    // Heading -pi/4: half-angle (cos, sin)(-pi/8); speed sqrt 2 over 1 s.
    let (c8, s8) = ((PI / 8.0).cos(), -(PI / 8.0).sin());
    assert_features(&w, 5, 1, &[0.0, 0.0, 0.25, c8, s8]);
    assert_features(&w, 5, 3, &[1.0, -1.0, 2f32.sqrt(), c8, s8]);
}

#[test]
fn non_finite_values_are_listed_per_detection() {
    let b = WindowBuilder::new(4, 2, Profile::Pose).unwrap();
    let dets = [
        det(0.0, 10, 0.0, 0.0),
        det(f64::NAN, 11, 0.0, 0.0),
        det(0.0, 12, f32::INFINITY, 0.0),
        det(0.5, 13, 0.0, f32::NAN),
        posed(0.5, 14, 0.0, 0.0, Some(f32::NEG_INFINITY), None),
        posed(0.0, 15, 0.0, 0.0, None, Some(f32::NAN)),
        // Outside the window, still checked.
        det(7.0, 16, f32::NAN, f32::NAN),
    ];
    let p = problems(b.build(&dets, &frames(2)).unwrap_err());
    assert_eq!(
        p,
        [
            "detection 1 (track 11): non-finite t = NaN",
            "detection 2 (track 12): non-finite x = inf",
            "detection 3 (track 13): non-finite y = NaN",
            "detection 4 (track 14): non-finite v = -inf",
            "detection 5 (track 15): non-finite yaw = NaN",
            "detection 6 (track 16): non-finite x = NaN, y = NaN",
        ]
    );
    // The xy profile checks v and yaw too.
    let xy = WindowBuilder::new(4, 2, Profile::Xy).unwrap();
    let p = problems(xy.build(&dets[4..6], &frames(2)).unwrap_err());
    assert_eq!(p.len(), 2);
    assert!(p[0].starts_with("detection 0 (track 14)"), "{p:?}");
    assert!(p[1].starts_with("detection 1 (track 15)"), "{p:?}");
}

#[test]
fn duplicates_in_one_frame_are_errors() {
    let b = WindowBuilder::new(1, 3, Profile::Xy).unwrap();
    let dets = [
        det(0.5, 7, 0.0, 0.0),
        det(0.0, 2, 0.0, 0.0),
        det(0.5 + 1e-7, 7, 1.0, 0.0), // same frame as detection 0
        det(1.0, 7, 0.0, 0.0),
        det(0.5, 7, 2.0, 0.0), // a third one
        // Track 3 is dropped (n_max = 1) but still checked.
        det(1.0, 3, 0.0, 0.0),
        det(1.0, 3, 0.0, 0.0),
        // The same track at the same time outside the window is ignored.
        det(5.0, 2, 0.0, 0.0),
        det(5.0, 2, 0.0, 0.0),
    ];
    let p = problems(b.build(&dets, &frames(3)).unwrap_err());
    assert_eq!(
        p,
        [
            "detection 6 (track 3): duplicate of detection 5 in frame 2 (t = 1)",
            "detection 2 (track 7): duplicate of detection 0 in frame 1 (t = 0.5)",
            "detection 4 (track 7): duplicate of detection 0 in frame 1 (t = 0.5)",
        ]
    );
    // Without the duplicates the same scene is fine.
    let w = b
        .build(&[dets[0], dets[1], dets[3], dets[5]], &frames(3))
        .unwrap();
    assert_eq!(w.slots, [Some(2)]);
    assert_eq!(w.dropped, [7, 3]);
}

#[test]
fn bad_frame_times_are_errors() {
    let b = WindowBuilder::new(2, 3, Profile::Xy).unwrap();
    let d = [det(0.0, 1, 0.0, 0.0)];
    let p = problems(b.build(&d, &[0.0, 0.5]).unwrap_err());
    assert_eq!(p, ["frame_times has 2 values, t_obs is 3"]);
    let p = problems(b.build(&d, &[0.0, 0.5, 0.5]).unwrap_err());
    assert_eq!(
        p,
        ["frame_times[2] = 0.5 is not after frame_times[1] = 0.5"]
    );
    let p = problems(b.build(&d, &[1.0, 0.5, 2.0]).unwrap_err());
    assert_eq!(p, ["frame_times[1] = 0.5 is not after frame_times[0] = 1"]);
    let p = problems(b.build(&d, &[0.0, f64::NAN, f64::INFINITY]).unwrap_err());
    assert_eq!(
        p,
        [
            "frame_times[1] = NaN is not finite",
            "frame_times[2] = inf is not finite"
        ]
    );
    // Everything at once, detections included.
    let p = problems(
        b.build(&[det(0.0, 4, f32::NAN, 0.0)], &[0.0, 0.0])
            .unwrap_err(),
    );
    assert_eq!(
        p,
        [
            "frame_times has 2 values, t_obs is 3",
            "frame_times[1] = 0 is not after frame_times[0] = 0",
            "detection 0 (track 4): non-finite x = NaN",
        ]
    );
}

#[test]
fn bad_builder_settings_are_errors() {
    let p = problems(WindowBuilder::new(0, 0, Profile::Xy).unwrap_err());
    assert_eq!(
        p,
        [
            "n_max must be at least 1, got 0",
            "t_obs must be at least 1, got 0"
        ]
    );
    let mut b = WindowBuilder::new(1, 1, Profile::Xy).unwrap();
    assert_eq!(b.time_tolerance, 1e-6);
    b.time_tolerance = -1.0;
    let p = problems(b.build(&[], &[0.0]).unwrap_err());
    assert_eq!(
        p,
        ["time_tolerance must be finite and non-negative, got -1"]
    );
    b.time_tolerance = 0.0;
    b.n_max = 0;
    let p = problems(b.build_latest(&[]).unwrap_err());
    assert_eq!(p, ["n_max must be at least 1, got 0"]);
}

#[test]
fn build_into_reuses_vectors_and_matches_build() {
    let b = WindowBuilder::new(3, 4, Profile::Pose).unwrap();
    let scene_a = [
        det(0.0, 1, 0.0, 0.0),
        det(0.5, 1, 1.0, 0.0),
        det(0.5, 2, 5.0, 5.0),
        det(1.0, 3, 2.0, 2.0),
        det(1.5, 4, 3.0, 3.0),
        posed(1.5, 1, 2.0, 0.0, Some(2.0), Some(0.1)),
    ];
    let scene_b = [det(0.0, 9, 1.0, 1.0), det(1.5, 9, 1.0, 2.0)];
    let mut out = Window::default();
    for _ in 0..2 {
        b.build_into(&scene_a, &frames(4), &mut out).unwrap();
        assert_eq!(out, b.build(&scene_a, &frames(4)).unwrap());
        b.build_into(&scene_b, &frames(4), &mut out).unwrap();
        assert_eq!(out, b.build(&scene_b, &frames(4)).unwrap());
    }
    assert_eq!(out.slots, [Some(9), None, None]);
    assert!(out.dropped.is_empty());

    // Once sized, no vector is reallocated.
    b.build_into(&scene_a, &frames(4), &mut out).unwrap();
    let ptrs = |w: &Window| {
        (
            w.data.as_ptr() as usize,
            w.mask.as_ptr() as usize,
            w.slots.as_ptr() as usize,
            w.dropped.as_ptr() as usize,
            w.frame_times.as_ptr() as usize,
        )
    };
    let before = ptrs(&out);
    for _ in 0..3 {
        b.build_into(&scene_b, &frames(4), &mut out).unwrap();
        b.build_into(&scene_a, &frames(4), &mut out).unwrap();
        assert_eq!(ptrs(&out), before);
    }
    assert_eq!(out.dropped, [4]);

    // A failed build leaves no stale window behind.
    assert!(b.build_into(&scene_a, &frames(3), &mut out).is_err());
    assert!(out.data.is_empty() && out.mask.is_empty() && out.slots.is_empty());
    assert!(out.dropped.is_empty() && out.frame_times.is_empty());
    b.build_into(&scene_a, &frames(4), &mut out).unwrap();
    assert_eq!(out, b.build(&scene_a, &frames(4)).unwrap());
}

#[test]
fn input_order_does_not_change_the_window() {
    let mut rng = SplitMix64::new(0x5eed_2024);
    for scene in 0..40 {
        let t_obs = 1 + rng.below(8);
        let n_max = 1 + rng.below(6);
        let profile = if scene % 2 == 0 {
            Profile::Pose
        } else {
            Profile::Xy
        };
        let b = WindowBuilder::new(n_max, t_obs, profile).unwrap();
        let times: Vec<f64> = (0..t_obs).map(|i| 100.0 + i as f64 * 0.4).collect();
        let n_tracks = rng.below(12) as u64;
        let mut dets = Vec::new();
        let mut present = Vec::new();
        for k in 0..n_tracks {
            let id = rng.below(1000) as u64 * 1000 + k; // distinct, random order
            let mut seen = false;
            for (f, &t) in times.iter().enumerate() {
                if rng.below(3) > 0 {
                    let v = (rng.below(3) == 0).then(|| rng.unit_f32() * 2.0);
                    let yaw = (rng.below(3) == 0).then(|| rng.unit_f32() * 6.0 - 3.0);
                    let jitter = (rng.unit_f32() as f64 - 0.5) * 1e-6;
                    let (x, y) = (rng.unit_f32() * 10.0 - 5.0, rng.unit_f32() * 10.0 - 5.0);
                    dets.push(posed(t + jitter, id, x, y, v, yaw));
                    if !seen {
                        present.push((f, id));
                        seen = true;
                    }
                }
            }
            // Detections outside the window.
            dets.push(det(99.0, id, 0.0, 0.0));
            dets.push(det(100.2, id, 0.0, 0.0));
        }
        let reference = b.build(&dets, &times).unwrap();
        present.sort();
        let order: Vec<u64> = present.iter().map(|&(_, id)| id).collect();
        let kept: Vec<u64> = reference.slots.iter().flatten().copied().collect();
        assert_eq!([kept, reference.dropped.clone()].concat(), order);
        assert!(reference.data.iter().all(|v| v.is_finite()));
        for slot in 0..n_max {
            for f in 0..t_obs {
                if !reference.valid(slot, f) {
                    assert!(reference.feature(slot, f).iter().all(|&v| v == 0.0));
                }
            }
        }

        let mut out = Window::default();
        for _ in 0..5 {
            for i in (1..dets.len()).rev() {
                dets.swap(i, rng.below(i + 1));
            }
            assert_eq!(b.build(&dets, &times).unwrap(), reference, "scene {scene}");
            b.build_into(&dets, &times, &mut out).unwrap();
            assert_eq!(out, reference, "scene {scene}");
        }
    }
}
