//! ARCP(MP) and the forest on the DUT crossing benchmark: the robot-frame
//! transformation (`Benchmark::in_robot_frames`) on a hand-made scene and
//! on DUT (labels unchanged), `export-crossing --dataset dut` and
//! `eval-crossing --dataset dut --model arcp|forest` with the shipped
//! weights. The DUT parts need `../shared/data/dut` beside the repository
//! (as CI has it) and skip without it.

mod common;

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use common::{streetcross, text};
use streetcross::Isa;
use streetcross::eval::crossing::{
    CrossingMethod, CrossingRule, Label, dut_benchmark, dut_corridors, evaluate, track_benchmark,
};
use streetcross::eval::datasets::{DUT_DIR, Split};
use streetcross::eval::scenarios::{ForestDecision, check_motion_model, window_builder};
use streetcross::io::tensor_file::read_tensors;
use streetcross::io::tracks::TrackTable;
use streetcross::nets::Network;
use streetcross::nets::config::IaTcnnConfig;
use streetcross::nets::forest::Forest;
use streetcross::scene::window::Window;
use streetcross::scene::{AgentClass, Detection, TimedDetection};

const ARCP_WEIGHTS: &str = "weights/dut/arcp_mp.safetensors";
const FOREST_WEIGHTS: &str = "weights/dut/forest.safetensors";
const DUT_TCNN: &str = "weights/dut/ia_tcnn.safetensors";

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// `../shared/data` beside the repository, if it holds DUT.
fn shared() -> Option<PathBuf> {
    let dir = repo("../shared/data");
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

fn row(t: f64, id: u64, class: AgentClass, x: f32, y: f32, v: f32, yaw: f32) -> TimedDetection {
    TimedDetection {
        t,
        detection: Detection {
            track_id: id,
            class,
            x,
            y,
            v: Some(v),
            yaw: Some(yaw),
        },
    }
}

fn tcnn_config(path: &str) -> IaTcnnConfig {
    match Network::load(repo(path), Isa::detect()).unwrap() {
        Network::IaTcnn(n) => n.config().clone(),
        other => panic!("{path} is a {} model", other.name()),
    }
}

/// The labels' kind and conflicting agent (the conflict time is left out:
/// the same instant computed in another frame may differ in the last bit).
fn label_key(l: Option<Label>) -> Option<(bool, Option<u64>)> {
    l.map(|l| match l {
        Label::Safe => (true, None),
        Label::Unsafe(c) => (false, c.track_id()),
    })
}

#[test]
fn a_detection_ahead_of_the_east_robot_lands_on_its_x_axis() {
    let [_, (_, east)] = dut_corridors(2.0).unwrap();
    assert_eq!(east.heading, PI);
    // Pedestrian 1 stands 3 m ahead of the east robot (to its west),
    // walking west, the robot's own direction; pedestrian 2 stands 1 m to
    // its left (south, for a robot facing west), walking north. Car 3
    // drives along the road through the corridor.
    let (ex, ey) = (east.x as f32, east.y as f32);
    let mut rows = Vec::new();
    for k in 0..40 {
        let t = k as f64 * 0.5;
        rows.push(row(
            t,
            1,
            AgentClass::Pedestrian,
            ex - 3.0,
            ey,
            1.2,
            PI as f32,
        ));
        rows.push(row(
            t,
            2,
            AgentClass::Pedestrian,
            ex,
            ey - 1.0,
            0.0,
            PI as f32 / 2.0,
        ));
        rows.push(row(
            t,
            3,
            AgentClass::Car,
            ex - 4.0,
            ey - 20.0 + 2.0 * t as f32,
            2.0,
            PI as f32 / 2.0,
        ));
    }
    let table = TrackTable {
        source: "east_robot.csv".into(),
        rows,
    };
    let rule = CrossingRule::with_pedestrian_margin(1.25, 1.5, None).unwrap();
    let world = track_benchmark(&table, east, None, rule, 10).unwrap();
    let robot = world.in_robot_frames();

    let tick = &robot.ticks[0];
    let c = tick.corridor;
    assert_eq!((c.x, c.y, c.heading), (0.0, 0.0, 0.0));
    assert_eq!((c.length, c.width), (east.length, east.width));
    let find = |id: u64| {
        let seen = tick.observed.iter().find(|d| d.detection.track_id == id);
        seen.unwrap().detection
    };
    let ahead = find(1);
    assert!(
        (ahead.x - 3.0).abs() < 1e-4 && ahead.y.abs() < 1e-4,
        "{ahead:?}"
    );
    assert!(
        ahead.yaw.unwrap().abs() < 1e-5,
        "walking the robot's way: heading 0"
    );
    assert_eq!(ahead.v, Some(1.2), "speeds do not turn");
    let left = find(2);
    assert!(
        left.x.abs() < 1e-4 && (left.y - 1.0).abs() < 1e-4,
        "{left:?}"
    );
    let turned = left.yaw.unwrap();
    assert!(
        (turned + PI as f32 / 2.0).abs() < 1e-5,
        "north is the robot's right: {turned}"
    );
    let [bx, by] = east.local(f64::from(ex) - 4.0, f64::from(ey) - 20.0);
    assert!(
        (bx - 4.0).abs() < 1e-5 && (by - 20.0).abs() < 1e-5,
        "{bx} {by}"
    );

    // The truth moved with the detections, one scene per robot: the rule
    // gives the same labels in the robot's frame as in the world's.
    assert_eq!(robot.scenes.len(), 1);
    let car = robot.scenes[0]
        .paths
        .iter()
        .find(|p| p.track_id == 3)
        .unwrap();
    assert!((car.points[0].x - 4.0).abs() < 1e-5 && (car.points[0].y - 20.0).abs() < 1e-5);
    let world_labels: Vec<_> = world.ticks.iter().map(|t| label_key(t.label)).collect();
    let kept: Vec<_> = robot.ticks.iter().map(|t| label_key(t.label)).collect();
    let relabelled: Vec<_> = robot.rule_labels().into_iter().map(label_key).collect();
    assert_eq!(kept, world_labels);
    assert_eq!(relabelled, world_labels);
    assert!(
        world_labels.contains(&Some((false, Some(3)))),
        "the car conflicts"
    );
    assert!(world_labels.contains(&Some((true, None))), "and drives on");
}

#[test]
fn robot_frame_labels_equal_the_world_frame_labels_on_dut() {
    let Some(data) = shared() else { return };
    for pedestrian_margin in [None, Some(1.5)] {
        let rule = CrossingRule::with_pedestrian_margin(1.25, 1.5, pedestrian_margin).unwrap();
        for split in Split::ALL {
            let world = dut_benchmark(&data, split, rule, 2.0).unwrap();
            let robot = world.in_robot_frames();
            assert_eq!(robot.ticks.len(), world.ticks.len());
            assert_eq!(
                robot.scenes.len(),
                2 * world.scenes.len(),
                "two robots a clip"
            );
            assert_eq!(robot.balance(), world.balance());
            let want: Vec<_> = world.ticks.iter().map(|t| label_key(t.label)).collect();
            let got: Vec<_> = robot.rule_labels().into_iter().map(label_key).collect();
            assert_eq!(
                got, want,
                "dut {split}, pedestrian margin {pedestrian_margin:?}"
            );
            assert!(robot.ticks.iter().all(|t| t.corridor.heading == 0.0));
        }
    }
}

#[test]
fn the_forest_refuses_world_frame_ticks_and_models_of_another_rate() {
    let Some(data) = shared() else { return };
    let rule = CrossingRule::with_pedestrian_margin(1.25, 1.5, None).unwrap();
    let world = dut_benchmark(&data, Split::Val, rule, 2.0).unwrap();
    let forest = Forest::load(repo(FOREST_WEIGHTS)).unwrap();
    let layout = tcnn_config(DUT_TCNN);
    // The east robot's corridor heads west: the forest's features read a
    // corridor along +x, so world-frame ticks are an error, not a guess.
    let mut method = ForestDecision::new(&forest, layout.clone(), None);
    let err = evaluate(&world, &mut method, &mut |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("+x"), "{err}");
    let robot = world.in_robot_frames();
    let mut method = ForestDecision::new(&forest, layout, None);
    let result = evaluate(&robot, &mut method, &mut |_, _| {}).unwrap();
    assert_eq!(result.confusion.total(), 12);
    assert_eq!(method.name(), "forest");

    // The simulated-intersection layout (xy, T_obs 8, no measured speed)
    // does not read DUT's ticks: every difference is named.
    let zara = tcnn_config("weights/eth_ucy/zara1/ia_tcnn.safetensors");
    let err = check_motion_model("arcp", &zara, &robot)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("observes 8 frames") && err.contains("10"),
        "{err}"
    );
    assert!(err.contains("xy profile"), "{err}");
    let mut slow = tcnn_config(DUT_TCNN);
    slow.frame_interval = Some(0.4);
    let err = check_motion_model("arcp", &slow, &robot)
        .unwrap_err()
        .to_string();
    assert!(err.contains("0.4000 s apart"), "{err}");
    check_motion_model("arcp", &tcnn_config(DUT_TCNN), &robot).unwrap();
}

fn json_of(out: &std::process::Output) -> serde_json::Value {
    assert!(out.status.success(), "{}", text(out));
    serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap()
}

#[test]
fn eval_crossing_runs_arcp_and_the_forest_on_dut() {
    let Some(_) = shared() else { return };
    for (model, weights, name) in [
        ("arcp", ARCP_WEIGHTS, "arcp(mp)"),
        ("forest", FOREST_WEIGHTS, "forest"),
    ] {
        let out = streetcross(&[
            "eval-crossing",
            "--dataset",
            "dut",
            "--split",
            "test",
            "--pedestrian-margin",
            "none",
            "--model",
            model,
            "--weights",
            weights,
            "--json",
        ]);
        let doc = json_of(&out);
        println!("{doc}");
        let n = |k: &str| doc[k].as_u64().unwrap_or_else(|| panic!("{k} in {doc}"));
        assert_eq!(doc["method"], name);
        assert_eq!(doc["frame"], "robot");
        assert_eq!(
            (n("safe"), n("unsafe")),
            (8, 38),
            "the balance of docs/crossing_benchmark.md"
        );
        let calls = n("true_safe") + n("false_safe") + n("true_unsafe") + n("false_unsafe");
        assert_eq!(calls, n("labelled"));
        assert_eq!(n("labelled"), n("safe") + n("unsafe"));
        assert_eq!(n("ticks"), n("labelled") + n("unlabelled"));
        assert_eq!(
            n("false_safe"),
            doc["false_safe_ticks"].as_array().unwrap().len() as u64
        );
        let refused: u64 = doc["refusals"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["ticks"].as_u64().unwrap())
            .sum();
        assert_eq!(refused, n("refused"));
        assert!(
            n("refused") <= n("true_unsafe") + n("false_unsafe"),
            "a refusal is Don't cross"
        );
        assert_eq!(n("dropped_agents"), 0);
    }
}

#[test]
fn eval_crossing_refuses_what_dut_cannot_run() {
    let code = |args: &[&str]| streetcross(args).status.code();
    let dut = ["eval-crossing", "--dataset", "dut", "--model"];
    assert_eq!(
        code(&[&dut[..], &["ncp"]].concat()),
        Some(2),
        "NCP needs a photo"
    );
    let out = streetcross(&[&dut[..], &["arcp"]].concat());
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).contains("--weights"), "{}", text(&out));
    assert_eq!(
        code(
            &[
                &dut[..],
                &["forest", "--weights", FOREST_WEIGHTS, "--sigma-k", "1"]
            ]
            .concat()
        ),
        Some(2)
    );
    assert_eq!(
        code(
            &[
                &dut[..],
                &["arcp", "--weights", ARCP_WEIGHTS, "--attenet", "x"]
            ]
            .concat()
        ),
        Some(2)
    );
    assert_eq!(
        code(&[
            "export-crossing",
            "--dataset",
            "dut",
            "--split",
            "val",
            "--out",
            "x.safetensors",
            "--attenet",
            "x"
        ]),
        Some(2),
        "DUT has no photo"
    );
}

#[test]
fn export_crossing_writes_dut_in_the_robot_frame() {
    let Some(_) = shared() else { return };
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("crossing_dut");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("dut_val.safetensors");
    let run = streetcross(&[
        "export-crossing",
        "--dataset",
        "dut",
        "--split",
        "val",
        "--pedestrian-margin",
        "none",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", text(&run));
    let t = read_tensors(&out).unwrap();
    assert_eq!(t["window"].shape, [12, 96, 10, 5]);
    assert_eq!(t["mask"].shape, [12, 96, 10]);
    assert_eq!(t["image"].shape, [12, 0, 0, 3]);
    assert_eq!(t["light_probs"].shape, [12, 0]);
    assert_eq!(t["features"].shape, [12, 1 + 2 + 8 * 13]);
    assert!(
        t["label"].data.iter().all(|&l| l == 0.0),
        "val: 12 unsafe ticks"
    );
    assert!(t["has_image"].data.iter().all(|&h| h == 0.0));
    assert!(
        t["kind"].data.iter().all(|&k| k == -1.0),
        "no simulated kind"
    );
    assert!(t["light"].data.iter().all(|&l| l == 3.0), "no light");
    // The window is the robot-frame tick's, as ARCP receives it.
    let data = shared().unwrap();
    let rule = CrossingRule::with_pedestrian_margin(1.25, 1.5, None).unwrap();
    let robot = dut_benchmark(&data, Split::Val, rule, 2.0)
        .unwrap()
        .in_robot_frames();
    let first = robot.labelled()[0];
    let mut window = Window::default();
    window_builder(&tcnn_config(DUT_TCNN))
        .unwrap()
        .build_into(&first.observed, &first.frame_times, &mut window)
        .unwrap();
    assert_eq!(&t["window"].data[..window.data.len()], &window.data[..]);
    let world = dut_benchmark(&data, Split::Val, rule, 2.0).unwrap();
    assert_ne!(world.labelled()[0].observed, first.observed);
    let bytes = std::fs::read(&out).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(meta["dataset"], "dut");
    assert!(meta["frame"].starts_with("robot"), "{}", meta["frame"]);
    let rule: serde_json::Value = serde_json::from_str(&meta["rule"]).unwrap();
    assert_eq!(rule["pedestrian_margin"], serde_json::Value::Null);
    assert_eq!(rule["margin"], 1.5);
    let features: serde_json::Value = serde_json::from_str(&meta["features_config"]).unwrap();
    assert_eq!(features["light_classes"], 0);
    let episodes: Vec<String> = serde_json::from_str(&meta["episodes"]).unwrap();
    assert_eq!(episodes.len(), 8, "4 val clips, 2 robots each");
}
