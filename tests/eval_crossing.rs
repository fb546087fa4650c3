//! The crossing labels, the benchmark and `streetcross eval-crossing`
//! (`docs/crossing_benchmark.md`): the rule on hand-made scenes, `truth`
//! scoring 100 %, constant velocity exact on straight motion, the CLI on a
//! track file written here, and the DUT figures (skipped with a message
//! when `../shared/data` is absent).

use std::path::{Path, PathBuf};

use streetcross::eval::crossing::{
    AgentPath, Benchmark, Conflict, Corridor, CrossingRule, DUT_CROSSWALK_Y, DUT_KERBS_X, Label,
    PathPoint, PredictThenRule, Truth, dut_benchmark, evaluate, survey_dut_crosswalk,
    track_benchmark,
};
use streetcross::eval::datasets::{DUT_DIR, Split, dut_clip_windows, dut_clips, dut_observed};
use streetcross::eval::trajectory::Model;
use streetcross::io::tracks::{DUT_FPS, TrackTable, read_dut};
use streetcross::nets::baselines::ConstantVelocity;
use streetcross::scene::{AgentClass, Detection, TimedDetection};

/// A row at `t` of track `track_id` at `(x, y)`, speed and heading unknown.
fn row(t: f64, track_id: u64, class: AgentClass, x: f32, y: f32) -> TimedDetection {
    let (v, yaw) = (None, None);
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

/// A 4 m road crossed along +x from the origin at 1 m/s (4 s), corridor
/// 2 m wide, margin 1 m: the grown corridor for vehicles is
/// x in [-1, 5], y in [-2, 2].
fn setup() -> (CrossingRule, Corridor) {
    (
        CrossingRule::new(1.0, 1.0).unwrap(),
        Corridor::new(0.0, 0.0, 0.0, 4.0, 2.0).unwrap(),
    )
}

/// A straight path from `(x0, y0)` at `t0` with velocity `(vx, vy)`,
/// sampled every `dt` until `t1`.
#[allow(clippy::too_many_arguments)]
fn walk(
    id: u64,
    class: AgentClass,
    (t0, t1, dt): (f64, f64, f64),
    (x0, y0): (f64, f64),
    (vx, vy): (f64, f64),
) -> AgentPath {
    let n = ((t1 - t0) / dt).round() as usize;
    AgentPath {
        track_id: id,
        class,
        points: (0..=n)
            .map(|i| {
                let t = t0 + i as f64 * dt;
                PathPoint {
                    t,
                    x: x0 + vx * (t - t0),
                    y: y0 + vy * (t - t0),
                    grow: 0.0,
                }
            })
            .collect(),
    }
}

/// A car driving +y along x = 2 at 10 m/s, at y = 0 at time `at`.
fn car_passing_at(at: f64) -> AgentPath {
    walk(
        1,
        AgentClass::Car,
        (0.0, 30.0, 0.5),
        (2.0, -10.0 * at),
        (0.0, 10.0),
    )
}

#[test]
fn a_car_before_during_or_after_the_crossing() {
    let (rule, c) = setup();
    let t0 = 10.0;
    // Clear of the grown corridor (|y| <= 2) 0.3 s before t0.
    assert_eq!(
        rule.label(&c, None, t0, &[car_passing_at(9.5)]),
        Label::Safe
    );
    match rule.label(&c, None, t0, &[car_passing_at(12.0)]) {
        Label::Unsafe(Conflict::Corridor { track_id, t, .. }) => {
            assert_eq!(track_id, 1);
            assert!((t - 11.8).abs() < 1e-9, "enters at y = -2: {t}");
        }
        other => panic!("during: {other:?}"),
    }
    // The crossing ends at 14.0; the car reaches y = -2 at 14.3.
    assert_eq!(
        rule.label(&c, None, t0, &[car_passing_at(14.5)]),
        Label::Safe
    );
    // Reaching the grown corridor exactly as the crossing ends: a conflict.
    assert!(!rule.label(&c, None, t0, &[car_passing_at(14.2)]).is_safe());
}

#[test]
fn a_car_exactly_at_the_margin_is_a_conflict() {
    let (rule, c) = setup();
    // Parked beside the corridor: half width 1 + margin 1 = 2 m from the
    // centre line, over the whole crossing.
    let at = |y: f64| walk(3, AgentClass::Car, (0.0, 20.0, 1.0), (2.0, y), (0.0, 0.0));
    assert!(matches!(
        rule.label(&c, None, 5.0, &[at(-2.0)]),
        Label::Unsafe(Conflict::Corridor { track_id: 3, .. })
    ));
    assert!(!rule.label(&c, None, 5.0, &[at(2.0)]).is_safe());
    assert_eq!(rule.label(&c, None, 5.0, &[at(-2.01)]), Label::Safe);
    // Behind the kerb: x = -1 is the grown corridor's end.
    let behind = |x: f64| walk(4, AgentClass::Car, (0.0, 20.0, 1.0), (x, 0.0), (0.0, 0.0));
    assert!(!rule.label(&c, None, 5.0, &[behind(-1.0)]).is_safe());
    // 1.01 m behind the robot: outside the corridor and beyond the margin.
    assert_eq!(rule.label(&c, None, 5.0, &[behind(-1.01)]), Label::Safe);
    // A cyclist counts as a vehicle; a pedestrian there does not.
    let mut cyclist = at(-1.5);
    cyclist.class = AgentClass::Cyclist;
    assert!(!rule.label(&c, None, 5.0, &[cyclist]).is_safe());
    let mut pedestrian = at(-1.5);
    pedestrian.class = AgentClass::Pedestrian;
    assert_eq!(rule.label(&c, None, 5.0, &[pedestrian]), Label::Safe);
}

#[test]
fn pedestrians_beside_the_robot_or_walking_into_it() {
    let (rule, c) = setup();
    let t0 = 2.0;
    // Beside the robot, 1.2 m to its left, walking with it at its speed.
    let beside = walk(
        7,
        AgentClass::Pedestrian,
        (0.0, 8.0, 0.4),
        (-2.0, 1.2),
        (1.0, 0.0),
    );
    assert_eq!(rule.label(&c, None, t0, &[beside]), Label::Safe);
    // 0.9 m to its left: within the margin.
    let close = walk(
        7,
        AgentClass::Pedestrian,
        (0.0, 8.0, 0.4),
        (-2.0, 0.9),
        (1.0, 0.0),
    );
    assert!(matches!(
        rule.label(&c, None, t0, &[close]),
        Label::Unsafe(Conflict::NearRobot { track_id: 7, .. })
    ));
    // With pedestrians out of the robot check, the close walker is no
    // conflict; with a 0.5 m pedestrian margin neither.
    let close_again = || {
        walk(
            7,
            AgentClass::Pedestrian,
            (0.0, 8.0, 0.4),
            (-2.0, 0.9),
            (1.0, 0.0),
        )
    };
    let crowd = CrossingRule::with_pedestrian_margin(1.0, 1.0, None).unwrap();
    assert_eq!(crowd.label(&c, None, t0, &[close_again()]), Label::Safe);
    let half = CrossingRule::with_pedestrian_margin(1.0, 1.0, Some(0.5)).unwrap();
    assert_eq!(half.label(&c, None, t0, &[close_again()]), Label::Safe);
    // Walking towards the robot down the corridor's centre line from
    // x = 5 at 1 m/s: 1 m apart at t0 + 2 s, they would meet at t0 + 2.5 s.
    let oncoming = walk(
        8,
        AgentClass::Pedestrian,
        (t0, t0 + 6.0, 0.4),
        (5.0, 0.0),
        (-1.0, 0.0),
    );
    match rule.label(&c, None, t0, &[oncoming]) {
        Label::Unsafe(Conflict::NearRobot {
            track_id, distance, ..
        }) => {
            assert_eq!(track_id, 8);
            assert!(distance <= 1.0, "{distance}");
        }
        other => panic!("oncoming: {other:?}"),
    }
    // The same walker gone before the tick: no conflict.
    let gone = walk(
        8,
        AgentClass::Pedestrian,
        (0.0, 1.9, 0.1),
        (1.0, 0.0),
        (-1.0, 0.0),
    );
    assert_eq!(rule.label(&c, None, t0, &[gone]), Label::Safe);
}

/// Rows of `paths` as a track table (times rounded to the microsecond).
fn table(paths: &[AgentPath]) -> TrackTable {
    let mut rows = Vec::new();
    for p in paths {
        for q in &p.points {
            let t = (q.t * 1e6).round() / 1e6;
            rows.push(row(t, p.track_id, p.class, q.x as f32, q.y as f32));
        }
    }
    TrackTable {
        source: "scene.csv".into(),
        rows,
    }
}

/// Two cars passing the corridor, one at 6 s and one at 16 s, sampled at
/// 2 fps from 0 to 24 s, and a pedestrian standing far away (so every
/// sample has a detection).
fn two_cars() -> TrackTable {
    let car = |id: u64, at: f64| {
        walk(
            id,
            AgentClass::Car,
            (0.0, 24.0, 0.5),
            (2.0, -5.0 * at),
            (0.0, 5.0),
        )
    };
    let person = walk(
        9,
        AgentClass::Pedestrian,
        (0.0, 24.0, 0.5),
        (30.0, 30.0),
        (0.0, 0.0),
    );
    table(&[car(1, 6.0), car(2, 16.0), person])
}

#[test]
fn ticks_near_the_end_are_unlabelled_and_counted() {
    let (rule, c) = setup();
    let bench = track_benchmark(&two_cars(), c, None, rule, 10).unwrap();
    // 49 samples; ticks from the 10th (4.5 s) to the last (24 s): 40.
    assert_eq!(bench.ticks.len(), 40);
    assert!((bench.dt - 0.5).abs() < 1e-9, "{}", bench.dt);
    let b = bench.balance();
    // A crossing lasts 4 s: ticks after 20 s have no label (8 of them).
    assert_eq!(b.unlabelled, 8, "{b:?}");
    assert!(
        bench
            .ticks
            .iter()
            .all(|t| t.label.is_none() == (t.t > 20.0))
    );
    assert!(b.safe > 0 && b.unsafe_ > 0, "{b:?}");
    assert_eq!(b.safe + b.unsafe_ + b.unlabelled, 40);
}

#[test]
fn truth_scores_everything_right() {
    let (rule, c) = setup();
    let bench = track_benchmark(&two_cars(), c, None, rule, 10).unwrap();
    let r = evaluate(&bench, &mut Truth, &mut |_, _| {}).unwrap();
    assert_eq!(r.confusion.accuracy(), Some(1.0));
    assert_eq!(r.confusion.false_safe, 0);
    assert_eq!(r.confusion.false_unsafe, 0);
    assert_eq!(r.confusion.total(), 32);
}

#[test]
fn constant_velocity_is_exact_on_straight_cars() {
    let (rule, c) = setup();
    let bench = track_benchmark(&two_cars(), c, None, rule, 10).unwrap();
    let cv = ConstantVelocity::new(4, bench.dt as f32).unwrap();
    // A 2 s horizon: the 4 s crossing needs the extrapolation beyond it.
    let mut method = PredictThenRule {
        model: Model::Cv(cv),
        sigma_k: 0.0,
        threads: 1,
    };
    let r = evaluate(&bench, &mut method, &mut |_, _| {}).unwrap();
    let truth = evaluate(&bench, &mut Truth, &mut |_, _| {}).unwrap();
    assert_eq!(
        r.confusion, truth.confusion,
        "cv on straight cars is the truth"
    );
    // A car that brakes to a stop before the corridor fools CV: unsafe by
    // the prediction, safe by the truth.
    let mut rows = two_cars().rows;
    rows.retain(|r| r.detection.track_id != 2);
    for i in 0..=48 {
        let t = i as f64 * 0.5;
        // Approaches at 5 m/s, brakes at 1 m/s^2 from 7 s (at y = -15.5)
        // and stops at y = -3 at 12 s, outside the grown corridor.
        let y = if t < 7.0 {
            -50.5 + 5.0 * t
        } else {
            let s = (t - 7.0).min(5.0);
            -3.0 - 0.5 * (5.0 - s) * (5.0 - s)
        };
        rows.push(row(t, 2, AgentClass::Car, 2.0, y as f32));
    }
    let braking = TrackTable {
        source: "braking.csv".into(),
        rows,
    };
    let bench = track_benchmark(&braking, c, None, rule, 10).unwrap();
    let r = evaluate(&bench, &mut method, &mut |_, _| {}).unwrap();
    assert!(r.confusion.false_unsafe > 0, "{:?}", r.confusion);
}

#[test]
fn a_red_light_makes_every_tick_unsafe() {
    let (rule, c) = setup();
    let bench = track_benchmark(
        &two_cars(),
        c,
        Some(streetcross::crossing::LightState::Red),
        rule,
        10,
    )
    .unwrap();
    let b = bench.balance();
    assert_eq!(b.safe, 0);
    assert_eq!(b.unsafe_, 32);
    assert!(bench.ticks.iter().flat_map(|t| t.label).all(|l| matches!(
        l,
        Label::Unsafe(Conflict::Light(streetcross::crossing::LightState::Red))
    )));
}

/// `../shared/data` beside the repository, if it holds DUT.
fn shared() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if dir.join(DUT_DIR).exists() {
        Some(dir)
    } else {
        println!(
            "skipping: {DUT_DIR} not found under {} (DUT is not shipped)",
            dir.display()
        );
        None
    }
}

#[test]
fn the_dut_crosswalk_survey_finds_the_shipped_geometry() {
    let Some(data) = shared() else { return };
    let tables: Vec<TrackTable> = dut_clips(&data.join(DUT_DIR))
        .unwrap()
        .iter()
        .map(|(_, ped, veh)| read_dut(ped, veh).unwrap())
        .collect();
    assert_eq!(tables.len(), 17);
    let s = survey_dut_crosswalk(&tables).expect("crossers and cars");
    println!("{s:?}");
    assert!((s.crosswalk_y - DUT_CROSSWALK_Y).abs() < 0.01, "{s:?}");
    assert!((s.kerbs_x[0] - DUT_KERBS_X[0]).abs() < 0.01, "{s:?}");
    assert!((s.kerbs_x[1] - DUT_KERBS_X[1]).abs() < 0.01, "{s:?}");
    assert!((s.crossing_speed - 1.26).abs() < 0.01, "{s:?}");
    assert!(s.crossers > 400, "{s:?}");
}

fn dut(split: Split) -> Option<Benchmark> {
    let data = shared()?;
    Some(dut_benchmark(&data, split, CrossingRule::default(), 2.0).unwrap())
}

#[test]
fn dut_labels_have_both_classes_and_truth_scores_100() {
    for split in Split::ALL {
        let Some(bench) = dut(split) else { return };
        let b = bench.balance();
        println!("dut {split}: {b:?} over {} scenes", bench.scenes.len());
        assert!(b.safe + b.unsafe_ > 0, "{split}: {b:?}");
        let r = evaluate(&bench, &mut Truth, &mut |_, _| {}).unwrap();
        assert_eq!(r.confusion.accuracy(), Some(1.0), "{split}");
        if split == Split::Train {
            assert!(b.safe > 0 && b.unsafe_ > 0, "{b:?}");
        }
        // Two robots per sample; every tick observes the 10 samples up to it.
        assert_eq!(bench.ticks.len() % 2, 0);
        assert!(
            bench
                .ticks
                .iter()
                .all(|t| t.frame_times.len() == 10 && (t.frame_times[9] - t.t).abs() < 1e-12)
        );
    }
}

#[cfg(feature = "cli")]
mod cli {
    use super::*;
    use std::process::Command;

    fn streetcross(args: &[&str]) -> std::process::Output {
        Command::new(env!("CARGO_BIN_EXE_streetcross"))
            .args(args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .expect("the binary runs")
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("eval_crossing");
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    fn json_of(out: &std::process::Output) -> serde_json::Value {
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_str(text.trim()).unwrap()
    }

    #[test]
    fn eval_crossing_on_a_track_file() {
        let csv = scratch("two_cars.csv");
        std::fs::write(&csv, two_cars().to_csv()).unwrap();
        let csv = csv.to_str().unwrap();
        let base = [
            "eval-crossing",
            "--tracks",
            csv,
            "--corridor",
            "0,0,0,4,2",
            "--speed",
            "1",
            "--margin",
            "1",
            "--json",
        ];
        let doc = json_of(&streetcross(&[&base[..], &["--model", "truth"]].concat()));
        assert_eq!(doc["accuracy"], 1.0);
        assert_eq!(doc["ticks"], 40);
        assert_eq!(doc["unlabelled"], 8);
        assert_eq!(doc["labelled"], 32);
        let png = scratch("confusion.png");
        let doc = json_of(&streetcross(
            &[
                &base[..],
                &["--model", "cv-rule", "--confusion", png.to_str().unwrap()],
            ]
            .concat(),
        ));
        assert_eq!(doc["accuracy"], 1.0, "{doc}");
        assert_eq!(doc["false_safe_per_1000"], 0.0);
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // The same scene with the corridor turned 90 degrees: the cars now
        // drive along it, so no tick is safe while one is on the road.
        let turned = streetcross(&[
            "eval-crossing",
            "--tracks",
            csv,
            "--corridor",
            "2,-30,90,60,2",
            "--speed",
            "10",
            "--model",
            "truth",
            "--json",
        ]);
        let doc = json_of(&turned);
        assert_eq!(doc["safe"], 0, "{doc}");
    }

    #[test]
    fn eval_crossing_refuses_bad_options() {
        let code = |args: &[&str]| streetcross(args).status.code();
        assert_eq!(
            code(&["eval-crossing", "--model", "truth"]),
            Some(2),
            "no source"
        );
        assert_eq!(
            code(&[
                "eval-crossing",
                "--tracks",
                "x.csv",
                "--corridor",
                "1,2,3",
                "--model",
                "truth"
            ]),
            Some(2)
        );
        assert_eq!(
            code(&["eval-crossing", "--dataset", "dut", "--model", "guess"]),
            Some(2)
        );
        assert_eq!(
            code(&[
                "eval-crossing",
                "--dataset",
                "dut",
                "--model",
                "truth",
                "--sigma-k",
                "1"
            ]),
            Some(2)
        );
        let out = streetcross(&[
            "eval-crossing",
            "--tracks",
            "x.csv",
            "--corridor",
            "0,0,0,4,2",
            "--model",
            "truth",
            "--speed",
            "0",
        ]);
        assert_eq!(out.status.code(), Some(1));
        assert!(String::from_utf8_lossy(&out.stderr).contains("speed"));
    }

    #[test]
    fn eval_crossing_on_dut() {
        let Some(_) = shared() else { return };
        for model in ["truth", "cv-rule", "ia_tcnn"] {
            let out = streetcross(&[
                "eval-crossing",
                "--dataset",
                "dut",
                "--split",
                "val",
                "--model",
                model,
                "--json",
            ]);
            let doc = json_of(&out);
            println!("{doc}");
            if model == "truth" {
                assert_eq!(doc["accuracy"], 1.0);
            }
            assert_eq!(doc["dropped_agents"], 0);
            assert!(doc["labelled"].as_u64().unwrap() > 0);
        }
    }
}

#[test]
fn dut_observed_matches_the_trajectory_windows() {
    let Some(data) = shared() else { return };
    let (n, ped, veh) = dut_clips(&data.join(DUT_DIR)).unwrap().remove(3);
    let table = read_dut(&ped, &veh).unwrap();
    let windows = dut_clip_windows(&table, &format!("intersection_{n:02}"), Split::Train).unwrap();
    let w = &windows[5];
    let frames: Vec<u64> = w
        .observed_times()
        .iter()
        .map(|t| (t * DUT_FPS).round() as u64)
        .collect();
    let seen = dut_observed(&table, &[frames]).unwrap();
    assert_eq!(seen[0], w.observed, "{}", w.key);
    assert!(
        w.observed
            .iter()
            .all(|d| d.detection.v.is_some() && d.detection.yaw.is_some())
    );
}

#[test]
fn a_car_that_pulls_away_is_a_false_safe_for_constant_velocity() {
    let (rule, c) = setup();
    // Waits at y = -8 until 12 s, then drives through at 5 m/s: inside the
    // grown corridor (y >= -2) from 13.2 s.
    let rows: Vec<TimedDetection> = (0..=48)
        .map(|i| {
            let t = i as f64 * 0.5;
            row(
                t,
                5,
                AgentClass::Car,
                2.0,
                (-8.0 + 5.0 * (t - 12.0).max(0.0)) as f32,
            )
        })
        .collect();
    let waiting = TrackTable {
        source: "waiting.csv".into(),
        rows,
    };
    let bench = track_benchmark(&waiting, c, None, rule, 10).unwrap();
    let mut cv = PredictThenRule {
        model: Model::Cv(ConstantVelocity::new(10, 0.5).unwrap()),
        sigma_k: 0.0,
        threads: 1,
    };
    let r = evaluate(&bench, &mut cv, &mut |_, _| {}).unwrap();
    // Ticks 9.5 ..= 12 s see a parked car (at 12 s it has not moved yet)
    // whose future enters the corridor before their crossing ends.
    let keys: Vec<&str> = r.false_safes.iter().map(|f| f.key.as_str()).collect();
    assert_eq!(
        keys,
        [
            "waiting.csv t 9.5",
            "waiting.csv t 10",
            "waiting.csv t 10.5",
            "waiting.csv t 11",
            "waiting.csv t 11.5",
            "waiting.csv t 12"
        ]
    );
    assert!(
        r.false_safes
            .iter()
            .all(|f| f.observed && matches!(f.conflict, Conflict::Corridor { track_id: 5, .. }))
    );
    assert_eq!(r.confusion.false_safe, 6);
}
