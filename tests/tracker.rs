//! The streaming tracker window: slot order as frames age out, dropped
//! agents, per-frame capacity, rejected frames, pose features, short
//! histories, `clear`, and equality with the batch `WindowBuilder`.

mod common;

use std::f32::consts::{FRAC_PI_2, FRAC_PI_4};

use streetcross::Error;
use streetcross::scene::tracker::{PushReport, TrackerWindow};
use streetcross::scene::window::{Window, WindowBuilder};
use streetcross::scene::{AgentClass, Detection, Profile, TimedDetection};

use AgentClass::{Car, Cyclist, Other, Pedestrian};
use common::SplitMix64;

/// A detection of class `code` ([`AgentClass::code`]).
fn fd(track_id: u64, code: u32, x: f32, y: f32) -> Detection {
    Detection {
        track_id,
        class: AgentClass::from_code(code).unwrap(),
        x,
        y,
        v: None,
        yaw: None,
    }
}

fn posed(track_id: u64, x: f32, y: f32, v: Option<f32>, yaw: Option<f32>) -> Detection {
    Detection {
        track_id,
        class: AgentClass::Pedestrian,
        x,
        y,
        v,
        yaw,
    }
}

fn report(accepted: usize, over_capacity: usize) -> PushReport {
    PushReport {
        accepted,
        over_capacity,
    }
}

fn mask_row(w: &Window, slot: usize) -> Vec<f32> {
    w.mask[slot * w.t_obs..(slot + 1) * w.t_obs].to_vec()
}

fn problems(e: Error) -> Vec<String> {
    match e {
        Error::Invalid { what, problems } => {
            assert_eq!(what, "tracker");
            problems
        }
        other => panic!("expected Error::Invalid, got {other:?}"),
    }
}

/// The detections of `frames` as the batch builder takes them.
fn flatten(frames: &[(f64, Vec<Detection>)]) -> Vec<TimedDetection> {
    frames
        .iter()
        .flat_map(|(t, dets)| {
            dets.iter()
                .map(|&detection| TimedDetection { t: *t, detection })
        })
        .collect()
}

/// The window's frame times by the rule of `SPEC`/`build_latest`: the
/// stored times, the missing first ones extrapolated at the mean period.
fn expected_times(stored: &[f64], t_obs: usize) -> Vec<f64> {
    let n = stored.len();
    if n == 0 {
        return (0..t_obs).map(|i| i as f64 - (t_obs - 1) as f64).collect();
    }
    let period = if n == 1 {
        1.0
    } else {
        (stored[n - 1] - stored[0]) / (n - 1) as f64
    };
    let missing = t_obs - n;
    (0..missing)
        .map(|i| stored[0] - period * (missing - i) as f64)
        .chain(stored.iter().copied())
        .collect()
}

#[test]
fn tracks_appear_vanish_reappear_and_move_up_as_frames_age_out() {
    let mut tr = TrackerWindow::new(3, 3, Profile::Xy, 8).unwrap();
    // Classes: track 2 pedestrian (code 0), 5 cyclist (1), 9 car (2).
    let code = |id: u64| match id {
        2 => 0,
        5 => 1,
        _ => 2,
    };
    let d = |id: u64, f: usize| fd(id, code(id), id as f32 + 0.1 * f as f32, -(f as f32));
    let frames: [&[u64]; 6] = [&[5], &[5, 2], &[9, 2], &[5, 9], &[9], &[9]];
    let mut windows = Vec::new();
    for (f, ids) in frames.iter().enumerate() {
        let dets: Vec<_> = ids.iter().map(|&id| d(id, f)).collect();
        let r = tr.push_frame(f as f64 * 0.5, &dets).unwrap();
        assert_eq!(r, report(ids.len(), 0));
        let w = tr.window().unwrap().clone();
        windows.push((w, tr.slot_classes().to_vec()));
    }

    // After frame 2 (frames 0, 1, 2): 5 first, then 2, then 9.
    let (w, classes) = &windows[2];
    assert_eq!(w.slots, [Some(5), Some(2), Some(9)]);
    assert_eq!(w.frame_times, [0.0, 0.5, 1.0]);
    assert_eq!(mask_row(w, 0), [1.0, 1.0, 0.0]);
    assert_eq!(mask_row(w, 1), [0.0, 1.0, 1.0]);
    assert_eq!(mask_row(w, 2), [0.0, 0.0, 1.0]);
    assert_eq!(w.feature(1, 2), &[2.2, -2.0]);
    assert_eq!(w.feature(1, 0), &[0.0, 0.0]);
    assert_eq!(classes, &[Some(Cyclist), Some(Pedestrian), Some(Car)]);

    // After frame 3 (frames 1, 2, 3): 5 reappears; 2 and 5 tie on frame 1,
    // the smaller id first.
    let (w, _) = &windows[3];
    assert_eq!(w.slots, [Some(2), Some(5), Some(9)]);
    assert_eq!(w.frame_times, [0.5, 1.0, 1.5]);
    assert_eq!(mask_row(w, 0), [1.0, 1.0, 0.0]);
    assert_eq!(mask_row(w, 1), [1.0, 0.0, 1.0]);
    assert_eq!(mask_row(w, 2), [0.0, 1.0, 1.0]);
    assert_eq!(w.feature(1, 2), &[5.3, -3.0]);

    // After frame 4 (frames 2, 3, 4): 5's frame 1 left, so 9 moves up.
    let (w, classes) = &windows[4];
    assert_eq!(w.slots, [Some(2), Some(9), Some(5)]);
    assert_eq!(mask_row(w, 0), [1.0, 0.0, 0.0]);
    assert_eq!(mask_row(w, 1), [1.0, 1.0, 1.0]);
    assert_eq!(mask_row(w, 2), [0.0, 1.0, 0.0]);
    assert_eq!(classes, &[Some(Pedestrian), Some(Car), Some(Cyclist)]);

    // After frame 5 (frames 3, 4, 5): 2 is gone, the last slot is empty.
    let (w, classes) = &windows[5];
    assert_eq!(w.slots, [Some(5), Some(9), None]);
    assert_eq!(w.frame_times, [1.5, 2.0, 2.5]);
    assert_eq!(mask_row(w, 0), [1.0, 0.0, 0.0]);
    assert_eq!(mask_row(w, 1), [1.0, 1.0, 1.0]);
    assert_eq!(mask_row(w, 2), [0.0, 0.0, 0.0]);
    assert!(w.data[2 * 3 * 2..].iter().all(|&v| v == 0.0));
    assert_eq!(w.feature(1, 2), &[9.5, -5.0]);
    assert_eq!(classes, &[Some(Cyclist), Some(Car), None]);
    assert!(w.dropped.is_empty());
    assert_eq!(tr.frames(), 3);
    assert_eq!(tr.latest_time(), Some(2.5));
}

#[test]
fn slot_class_is_the_newest_detections_class() {
    let mut tr = TrackerWindow::new(2, 3, Profile::Xy, 4).unwrap();
    let _ = tr.push_frame(0.0, &[fd(1, 1, 0.0, 0.0)]).unwrap();
    let _ = tr.push_frame(1.0, &[fd(1, 2, 1.0, 0.0)]).unwrap();
    let _ = tr.push_frame(2.0, &[fd(2, 3, 1.0, 0.0)]).unwrap();
    tr.window().unwrap();
    assert_eq!(tr.slot_classes(), &[Some(Car), Some(Other)]);
}

#[test]
fn agents_beyond_n_max_are_listed_in_dropped() {
    let mut tr = TrackerWindow::new(2, 2, Profile::Xy, 8).unwrap();
    let _ = tr
        .push_frame(
            0.0,
            &[fd(4, 0, 4.0, 0.0), fd(3, 0, 3.0, 0.0), fd(8, 0, 8.0, 0.0)],
        )
        .unwrap();
    let _ = tr
        .push_frame(1.0, &[fd(1, 0, 1.0, 0.0), fd(3, 0, 3.5, 0.0)])
        .unwrap();
    let w = tr.window().unwrap();
    assert_eq!(w.slots, [Some(3), Some(4)]);
    assert_eq!(w.dropped, [8, 1]);
    assert_eq!(w.feature(0, 1), &[3.5, 0.0]);
    assert_eq!(w.feature(1, 0), &[4.0, 0.0]);

    // Once frame 0 ages out, 1 and 3 tie on the first frame.
    let _ = tr.push_frame(2.0, &[fd(1, 0, 1.5, 0.0)]).unwrap();
    let w = tr.window().unwrap();
    assert_eq!(w.slots, [Some(1), Some(3)]);
    assert!(w.dropped.is_empty());
    assert_eq!(mask_row(w, 0), [1.0, 1.0]);
    assert_eq!(mask_row(w, 1), [1.0, 0.0]);
}

#[test]
fn over_capacity_detections_are_reported_and_the_first_kept() {
    let mut tr = TrackerWindow::new(8, 2, Profile::Xy, 3).unwrap();
    let dets: Vec<_> = [11, 12, 13, 14, 15]
        .iter()
        .map(|&id| fd(id, 1, id as f32, 0.0))
        .collect();
    assert_eq!(tr.push_frame(0.0, &dets).unwrap(), report(3, 2));
    let w = tr.window().unwrap();
    assert_eq!(
        w.slots,
        [Some(11), Some(12), Some(13), None, None, None, None, None]
    );
    assert_eq!(w.feature(2, 1), &[13.0, 0.0]);
    assert!(w.dropped.is_empty());
    assert_eq!(tr.push_frame(1.0, &dets[..3]).unwrap(), report(3, 0));
    assert_eq!(tr.push_frame(2.0, &[]).unwrap(), report(0, 0));
    let w = tr.window().unwrap();
    assert_eq!(mask_row(w, 0), [1.0, 0.0]);

    // Over-capacity detections are still checked.
    let mut bad = dets.clone();
    bad[4].y = f32::NAN;
    let p = problems(tr.push_frame(3.0, &bad).unwrap_err());
    assert_eq!(p, ["detection 4 (track 15): non-finite y = NaN"]);
    let mut bad = dets.clone();
    bad[3].track_id = 12;
    let p = problems(tr.push_frame(3.0, &bad).unwrap_err());
    assert_eq!(
        p,
        ["detection 3 (track 12): duplicate track, already detection 1 of this frame"]
    );
    assert_eq!(tr.latest_time(), Some(2.0));
}

/// `tr` after a rejected push behaves exactly as `twin`, which never saw it.
fn assert_unchanged(tr: &mut TrackerWindow, twin: &mut TrackerWindow, before: &Window) {
    assert_eq!(tr.frames(), twin.frames());
    assert_eq!(tr.latest_time(), twin.latest_time());
    assert_eq!(tr.window().unwrap(), before);
    let next = tr.latest_time().unwrap() + 0.5;
    let frame = [fd(7, 0, 9.0, 9.0), fd(8, 0, 1.0, 2.0)];
    let _ = tr.push_frame(next, &frame).unwrap();
    let _ = twin.push_frame(next, &frame).unwrap();
    assert_eq!(tr.window().unwrap(), twin.window().unwrap());
    assert_eq!(tr.slot_classes(), twin.slot_classes());
}

fn started() -> TrackerWindow {
    let mut tr = TrackerWindow::new(4, 3, Profile::Pose, 4).unwrap();
    let _ = tr.push_frame(0.0, &[fd(7, 1, 0.0, 0.0)]).unwrap();
    let _ = tr
        .push_frame(1.0, &[fd(7, 1, 1.0, 0.0), fd(3, 2, 5.0, 5.0)])
        .unwrap();
    tr
}

#[test]
fn bad_timestamps_are_rejected_and_leave_the_window_unchanged() {
    let cases: [(f64, &str); 6] = [
        (
            1.0,
            "duplicate timestamp t=1: the last accepted frame has the same time",
        ),
        (0.5, "out of order: t=0.5 after 1"),
        (-3.0, "out of order: t=-3 after 1"),
        (f64::NAN, "non-finite timestamp t=NaN"),
        (f64::INFINITY, "non-finite timestamp t=inf"),
        (f64::NEG_INFINITY, "non-finite timestamp t=-inf"),
    ];
    for (t, want) in cases {
        let mut tr = started();
        let before = tr.window().unwrap().clone();
        let mut twin = tr.clone();
        let e = tr.push_frame(t, &[fd(7, 1, 2.0, 0.0)]).unwrap_err();
        assert_eq!(problems(e), [want], "t = {t}");
        assert_unchanged(&mut tr, &mut twin, &before);
    }
    // A first frame may have any finite time, also a negative one.
    let mut tr = TrackerWindow::new(1, 2, Profile::Xy, 1).unwrap();
    assert!(tr.push_frame(-5.0, &[]).is_ok());
    assert!(tr.push_frame(f64::NAN, &[]).is_err());
    assert_eq!(tr.latest_time(), Some(-5.0));
}

#[test]
fn non_finite_values_in_each_field_are_rejected() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        for field in ["x", "y", "v", "yaw"] {
            let mut d = posed(9, 1.0, 2.0, Some(1.0), Some(0.5));
            match field {
                "x" => d.x = bad,
                "y" => d.y = bad,
                "v" => d.v = Some(bad),
                _ => d.yaw = Some(bad),
            }
            let mut tr = started();
            let before = tr.window().unwrap().clone();
            let mut twin = tr.clone();
            let e = tr.push_frame(2.0, &[fd(7, 1, 2.0, 0.0), d]).unwrap_err();
            assert_eq!(
                problems(e),
                [format!("detection 1 (track 9): non-finite {field} = {bad}")]
            );
            assert_unchanged(&mut tr, &mut twin, &before);
        }
    }
}

#[test]
fn every_problem_of_a_frame_is_listed() {
    let mut tr = started();
    let before = tr.window().unwrap().clone();
    let mut twin = tr.clone();
    let dets = [
        posed(4, f32::NAN, 0.0, None, Some(f32::INFINITY)),
        fd(5, 0, 0.0, 0.0),
        fd(5, 0, 1.0, 0.0),
    ];
    let p = problems(tr.push_frame(0.5, &dets).unwrap_err());
    assert_eq!(
        p,
        [
            "out of order: t=0.5 after 1",
            "detection 0 (track 4): non-finite x = NaN, yaw = inf",
            "detection 2 (track 5): duplicate track, already detection 1 of this frame",
        ]
    );
    assert_unchanged(&mut tr, &mut twin, &before);
}

#[test]
fn the_same_track_twice_in_a_frame_is_rejected() {
    let mut tr = started();
    let before = tr.window().unwrap().clone();
    let mut twin = tr.clone();
    let dets = [
        fd(3, 0, 0.0, 0.0),
        fd(4, 0, 1.0, 0.0),
        fd(3, 0, 0.0, 0.1),
        fd(3, 1, 0.0, 0.2),
    ];
    let p = problems(tr.push_frame(2.0, &dets).unwrap_err());
    assert_eq!(
        p,
        [
            "detection 2 (track 3): duplicate track, already detection 0 of this frame",
            "detection 3 (track 3): duplicate track, already detection 0 of this frame",
        ]
    );
    assert_unchanged(&mut tr, &mut twin, &before);
}

#[test]
fn pose_features_from_given_speed_and_yaw() {
    let mut tr = TrackerWindow::new(2, 2, Profile::Pose, 4).unwrap();
    let _ = tr
        .push_frame(0.0, &[posed(1, 1.0, 2.0, Some(2.0), Some(FRAC_PI_2))])
        .unwrap();
    let _ = tr
        .push_frame(0.5, &[posed(1, 3.0, 2.0, Some(2.5), Some(0.0))])
        .unwrap();
    let w = tr.window().unwrap();
    assert_eq!(w.features, 5);
    let (c, s) = (FRAC_PI_4.cos(), FRAC_PI_4.sin());
    let got = w.feature(0, 0);
    let want = [1.0, 2.0, 2.0, c, s];
    assert!(
        got.iter().zip(want).all(|(g, e)| (g - e).abs() < 1e-6),
        "{got:?}"
    );
    assert_eq!(w.feature(0, 1), &[3.0, 2.0, 2.5, 1.0, 0.0]);
}

#[test]
fn pose_features_from_finite_differences_match_the_builder() {
    let mut tr = TrackerWindow::new(3, 4, Profile::Pose, 4).unwrap();
    // Track 1 walks +y at 1 m/s; track 2 stands still; track 3 has a given
    // speed but no heading, walking -x at 2 m/s.
    let mut frames = Vec::new();
    for f in 0..4 {
        let t = f as f64 * 0.5;
        let y = 0.5 * f as f32;
        let dets = vec![
            posed(1, 0.0, y, None, None),
            posed(2, 4.0, 4.0, None, None),
            posed(3, -(f as f32), 1.0, Some(7.0), None),
        ];
        let _ = tr.push_frame(t, &dets).unwrap();
        frames.push((t, dets));
    }
    let w = tr.window().unwrap().clone();
    let close = |got: &[f32], want: [f32; 5]| {
        assert!(
            got.iter().zip(want).all(|(g, e)| (g - e).abs() < 1e-6),
            "got {got:?}, want {want:?}"
        );
    };
    let (c, s) = (FRAC_PI_4.cos(), FRAC_PI_4.sin());
    for f in 0..4 {
        close(w.feature(0, f), [0.0, 0.5 * f as f32, 1.0, c, s]);
        close(w.feature(1, f), [4.0, 4.0, 0.0, 1.0, 0.0]);
        // Heading pi: (cos pi/2, sin pi/2).
        close(w.feature(2, f), [-(f as f32), 1.0, 7.0, 0.0, 1.0]);
    }
    let b = WindowBuilder::new(3, 4, Profile::Pose).unwrap();
    let times: Vec<f64> = frames.iter().map(|f| f.0).collect();
    assert_eq!(w, b.build(&flatten(&frames), &times).unwrap());
}

#[test]
fn fewer_than_t_obs_frames_fill_the_last_frames() {
    let mut tr = TrackerWindow::new(2, 5, Profile::Pose, 4).unwrap();
    let b = WindowBuilder::new(2, 5, Profile::Pose).unwrap();

    // No frame: empty window ending at time 0.
    let w = tr.window().unwrap();
    assert_eq!(w.frame_times, [-4.0, -3.0, -2.0, -1.0, 0.0]);
    assert_eq!(w.slots, [None, None]);
    assert!(w.mask.iter().chain(&w.data).all(|&v| v == 0.0));
    assert_eq!(w.data.len(), 2 * 5 * 5);
    assert_eq!(w, &b.build_latest(&[]).unwrap());
    assert_eq!(tr.slot_classes(), &[None, None]);

    // One frame: 1 s period.
    let mut frames = vec![(3.0, vec![fd(6, 2, 1.0, 1.0)])];
    let _ = tr.push_frame(3.0, &frames[0].1).unwrap();
    let w = tr.window().unwrap();
    assert_eq!(w.frame_times, [-1.0, 0.0, 1.0, 2.0, 3.0]);
    assert_eq!(mask_row(w, 0), [0.0, 0.0, 0.0, 0.0, 1.0]);
    assert_eq!(w, &b.build_latest(&flatten(&frames)).unwrap());

    // Three frames: mean period 0.5 s.
    for (t, x) in [(3.25, 2.0), (4.0, 3.0)] {
        let dets = vec![fd(6, 2, x, 1.0), fd(1, 2, -x, 0.0)];
        let _ = tr.push_frame(t, &dets).unwrap();
        frames.push((t, dets));
    }
    let w = tr.window().unwrap();
    assert_eq!(w.frame_times, [2.0, 2.5, 3.0, 3.25, 4.0]);
    assert_eq!(w.slots, [Some(6), Some(1)]);
    assert_eq!(mask_row(w, 0), [0.0, 0.0, 1.0, 1.0, 1.0]);
    assert_eq!(mask_row(w, 1), [0.0, 0.0, 0.0, 1.0, 1.0]);
    assert_eq!(w, &b.build_latest(&flatten(&frames)).unwrap());
    assert_eq!(tr.frames(), 3);
}

#[test]
fn clear_forgets_every_frame() {
    let mut tr = started();
    tr.window().unwrap();
    tr.clear();
    assert_eq!(tr.frames(), 0);
    assert_eq!(tr.latest_time(), None);
    let mut fresh = TrackerWindow::new(4, 3, Profile::Pose, 4).unwrap();
    assert_eq!(tr.window().unwrap(), fresh.window().unwrap());
    assert_eq!(tr.slot_classes(), &[None; 4]);
    // Any time is accepted again, also one before the cleared frames.
    assert_eq!(
        tr.push_frame(-10.0, &[fd(2, 0, 1.0, 1.0)]).unwrap(),
        report(1, 0)
    );
    let w = tr.window().unwrap();
    assert_eq!(w.slots, [Some(2), None, None, None]);
    assert_eq!(w.frame_times, [-12.0, -11.0, -10.0]);
    assert_eq!(tr.frames(), 1);
}

#[test]
fn accessors_and_construction_errors() {
    let tr = TrackerWindow::new(5, 7, Profile::Pose, 9).unwrap();
    assert_eq!(
        (tr.n_max(), tr.t_obs(), tr.profile(), tr.max_detections()),
        (5, 7, Profile::Pose, 9)
    );
    assert_eq!(tr.frames(), 0);
    assert!(tr.slot_classes().is_empty());
    let p = problems(TrackerWindow::new(0, 0, Profile::Xy, 0).unwrap_err());
    assert_eq!(
        p,
        [
            "n_max must be at least 1, got 0",
            "t_obs must be at least 1, got 0",
            "max_detections must be at least 1, got 0",
        ]
    );
    assert!(TrackerWindow::new(1, usize::MAX, Profile::Xy, 2).is_err());
}

#[test]
fn window_is_rebuilt_only_when_frames_change() {
    let mut tr = started();
    let a = tr.window().unwrap().clone();
    assert_eq!(tr.window().unwrap(), &a);
    let _ = tr.push_frame(2.0, &[]).unwrap();
    let b = tr.window().unwrap();
    assert_ne!(b, &a);
    assert_eq!(b.frame_times, [0.0, 1.0, 2.0]);
}

/// Several hundred ticks of a random scene (tracks appearing, vanishing and
/// reappearing, classes changing, over-capacity frames, bad frames, clears)
/// against `WindowBuilder::build` over the same detections and times.
fn random_scene(seed: u64, n_max: usize, t_obs: usize, profile: Profile, cap: usize) {
    const TRACKS: usize = 24;
    let mut rng = SplitMix64::new(seed);
    let mut tr = TrackerWindow::new(n_max, t_obs, profile, cap).unwrap();
    let builder = WindowBuilder::new(n_max, t_obs, profile).unwrap();
    let mut history: Vec<(f64, Vec<Detection>)> = Vec::new();
    // Detections over capacity per pushed frame.
    let mut overs: Vec<usize> = Vec::new();
    let mut present = [false; TRACKS];
    let mut pos = [(0.0f32, 0.0f32); TRACKS];
    let mut t = rng.unit_f64() * 100.0 - 50.0;
    let (mut over, mut dropped, mut rejected, mut short) = (0, 0, 0, 0);

    for tick in 0..600 {
        if tick % 211 == 210 {
            tr.clear();
            history.clear();
            overs.clear();
            t -= 1000.0;
        }
        t += 0.05 + rng.unit_f64() * 0.5;
        let mut dets = Vec::new();
        for id in 0..TRACKS {
            present[id] = if present[id] {
                !rng.chance(0.15)
            } else {
                rng.chance(0.1)
            };
            if rng.chance(0.05) {
                pos[id] = (0.0, 0.0);
            }
            pos[id].0 += (rng.unit_f64() as f32 - 0.5) * 0.8;
            pos[id].1 += (rng.unit_f64() as f32 - 0.5) * 0.8;
            if present[id] {
                dets.push(Detection {
                    track_id: id as u64 * 7 + 3,
                    class: AgentClass::ALL[(id + tick / 40) % 4],
                    x: pos[id].0,
                    y: pos[id].1,
                    v: rng.chance(0.3).then(|| rng.unit_f64() as f32 * 3.0),
                    yaw: rng.chance(0.3).then(|| (rng.unit_f64() as f32 - 0.5) * 7.0),
                });
            }
        }
        for i in (1..dets.len()).rev() {
            let j = rng.below(i + 1);
            dets.swap(i, j);
        }

        // Now and then a bad frame: rejected, nothing changes.
        if !history.is_empty() && rng.chance(0.08) {
            let before = tr.window().unwrap().clone();
            let frames = tr.frames();
            let mut bad = dets.clone();
            let bad_t = match rng.below(4) {
                0 => history.last().unwrap().0 - rng.unit_f64(),
                1 => history.last().unwrap().0,
                2 if !bad.is_empty() => {
                    let k = rng.below(bad.len());
                    bad[k].v = Some(f32::NAN);
                    t
                }
                _ => {
                    bad.push(bad.first().copied().unwrap_or(fd(1, 0, 0.0, 0.0)));
                    bad.push(fd(1, 0, 0.0, 0.0));
                    t
                }
            };
            assert!(tr.push_frame(bad_t, &bad).is_err(), "tick {tick}");
            assert_eq!(tr.frames(), frames);
            assert_eq!(tr.latest_time(), Some(history.last().unwrap().0));
            assert_eq!(tr.window().unwrap(), &before);
            rejected += 1;
        }

        let r = tr.push_frame(t, &dets).unwrap();
        let kept = dets.len().min(cap);
        assert_eq!(r, report(kept, dets.len() - kept));
        over += usize::from(r.over_capacity > 0);
        overs.push(dets.len() - kept);
        dets.truncate(kept);
        history.push((t, dets));

        let stored = &history[history.len().saturating_sub(t_obs)..];
        assert_eq!(tr.frames(), stored.len());
        short += usize::from(stored.len() < t_obs);
        let times: Vec<f64> = stored.iter().map(|f| f.0).collect();
        let mut want = builder
            .build(&flatten(stored), &expected_times(&times, t_obs))
            .unwrap();
        // What only the streaming window knows: its unfilled leading frames
        // and the detections it did not store.
        want.extrapolated_frames = t_obs - stored.len();
        want.over_capacity = overs[overs.len() - stored.len()..]
            .iter()
            .copied()
            .max()
            .unwrap_or(0);
        let got = tr.window().unwrap();
        assert_eq!(got, &want, "seed {seed} tick {tick}");
        dropped += usize::from(!got.dropped.is_empty());

        // Each slot's class: that of the track's newest detection.
        let want_classes: Vec<Option<AgentClass>> = want
            .slots
            .iter()
            .map(|s| {
                let id = (*s)?;
                stored
                    .iter()
                    .rev()
                    .find_map(|(_, d)| d.iter().find(|d| d.track_id == id))
                    .map(|d| d.class)
            })
            .collect();
        assert_eq!(tr.slot_classes(), want_classes, "seed {seed} tick {tick}");
    }
    // The scene did exercise what it is meant to.
    assert!(
        over > 0 && dropped > 0 && rejected > 20 && (short > 3 || t_obs == 1),
        "seed {seed}: {over} over capacity, {dropped} dropped, {rejected} rejected, {short} short"
    );
}

#[test]
fn random_scenes_equal_the_batch_builder() {
    random_scene(1, 6, 8, Profile::Pose, 5);
    random_scene(2, 4, 3, Profile::Xy, 4);
    random_scene(3, 8, 12, Profile::Pose, 6);
    random_scene(4, 2, 1, Profile::Pose, 3);
}
