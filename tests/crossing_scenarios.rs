//! The simulated crossing data sets (`streetcross::eval::scenarios`): the
//! engine's labels equal the simulator's on the hand-written fixture and on
//! the committed simulated test split, typed errors for broken folders, and
//! `eval-crossing --data`, `export-crossing`, `export-windows --dataset
//! scenarios` on the fixture.

mod common;

use std::fs;
use std::path::{Path, PathBuf};

use common::{assert_close, golden, streetcross, text};
use streetcross::Isa;
use streetcross::eval::crossing::{Benchmark, Label, Truth, evaluate};
use streetcross::eval::datasets::Split;
use streetcross::eval::scenarios::{
    Kind, LightProbs, ScenarioSet, SimLabel, SimLight, scenario_windows,
};
use streetcross::io::tensor_file::read_tensors;
use streetcross::nets::attenet::Attenet;
use streetcross::nets::config::FeatureConfig;
use streetcross::nets::forest::{self, Forest};
use streetcross::scene::window::WindowBuilder;
use streetcross::scene::{AgentClass, Corridor, Profile};

const FIXTURE: &str = "tests/data/scenarios_fixture";

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(FIXTURE)
}

/// A copy of the fixture in a fresh temporary folder, to break.
fn fixture_copy(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "streetcross-scenarios-{name}-{}",
        std::process::id()
    ));
    let _ = fs::remove_dir_all(&dir);
    copy_dir(&fixture(), &dir);
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for entry in fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// Every tick's engine label equals `ticks.csv`'s; mismatches listed.
fn assert_labels_agree(dir: &Path, split: Split) -> usize {
    let set = ScenarioSet::open(dir, split).unwrap();
    let bench = set.benchmark(set.info.t_obs).unwrap();
    let mismatches = set.label_mismatches(&bench);
    let listed: Vec<String> = mismatches.iter().map(ToString::to_string).collect();
    assert!(
        mismatches.is_empty(),
        "{} of {} ticks differ (engine vs simulator):\n{}",
        mismatches.len(),
        bench.ticks.len(),
        listed.join("\n")
    );
    bench.ticks.len()
}

#[test]
fn the_engine_labels_the_fixture_as_its_ticks_csv_does() {
    assert_eq!(assert_labels_agree(&fixture(), Split::Test), 21);
    let set = ScenarioSet::open(fixture(), Split::Test).unwrap();
    let bench = set.benchmark(8).unwrap();
    let b = bench.balance();
    assert_eq!((b.safe, b.unsafe_, b.unlabelled), (5, 16, 0));
    // The reasons are the simulator's too: the light first, then agents.
    let first = |key: &str| {
        bench
            .ticks
            .iter()
            .find(|t| t.key == key)
            .and_then(|t| t.label)
            .unwrap()
    };
    assert!(
        matches!(first("test-000 t 2.800"), Label::Unsafe(c) if c.to_string() == "the light is red")
    );
    assert!(first("test-000 t 4.000").is_safe());
    assert!(matches!(first("test-000 t 4.800"), Label::Unsafe(c) if c.track_id() == Some(12)));
    assert!(matches!(first("test-001 t 2.800"), Label::Unsafe(c) if c.track_id() == Some(21)));
    assert!(matches!(first("test-001 t 5.200"), Label::Unsafe(c) if c.track_id() == Some(22)));
}

#[test]
fn the_engine_labels_the_committed_simulated_test_split_as_the_simulator() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/scenarios");
    if !dir.join("dataset.json").is_file() {
        println!(
            "skipping: no simulated data set committed at {}",
            dir.display()
        );
        return;
    }
    let n = assert_labels_agree(&dir, Split::Test);
    assert!(n > 0);
}

#[test]
fn a_tick_sees_the_trackers_last_frames_and_its_photo() {
    let set = ScenarioSet::open(fixture(), Split::Test).unwrap();
    assert_eq!(set.episodes[0].kind, Kind::Signalised);
    assert_eq!(set.episodes[1].kind, Kind::Unmarked);
    let bench = set.benchmark(8).unwrap();
    assert_eq!(
        (bench.dt, bench.t_obs, bench.profile),
        (0.4, 8, Profile::Xy)
    );
    let tick = &bench.ticks[0];
    assert_eq!(tick.key, "test-000 t 2.800");
    let want: Vec<f64> = (0..8).map(|k| f64::from(k) * 0.4).collect();
    assert_eq!(tick.frame_times, want);
    // The tracker's ids (true id + 40), never the truth's.
    assert!(tick.observed.iter().all(|d| d.detection.track_id > 40));
    assert!(tick.observed.iter().any(|d| d.detection.track_id == 53));
    assert!(tick.image.as_ref().is_some_and(|p| p.is_file()));
    assert_eq!(tick.kind.as_deref(), Some("signalised"));
    let unmarked = bench
        .ticks
        .iter()
        .find(|t| t.key.starts_with("test-001"))
        .unwrap();
    assert!(unmarked.image.is_none() && unmarked.light.is_none());
    let sim: Vec<SimLight> = set.sim_ticks().map(|(_, t)| t.light).collect();
    assert_eq!(sim[3], SimLight::Green);
    assert_eq!(sim[7], SimLight::Yellow);
    assert!(
        set.sim_ticks()
            .all(|(_, t)| t.label != SimLabel::Unlabelled)
    );
    // A model that watches longer sees empty frames before the start.
    let longer = set.benchmark(10).unwrap();
    assert!(longer.ticks[0].frame_times[0] < 0.0);
    let r = evaluate(&bench, &mut Truth, &mut |_, _| {}).unwrap();
    assert_eq!(r.confusion.accuracy(), Some(1.0));
}

/// `open` of a broken copy: the error names `file` and contains `words`.
fn assert_broken(name: &str, file: &str, break_it: impl FnOnce(&Path), words: &[&str]) {
    let dir = fixture_copy(name);
    break_it(&dir);
    let e = ScenarioSet::open(&dir, Split::Test)
        .unwrap_err()
        .to_string();
    assert!(e.contains(file), "{name}: {e}");
    for w in words {
        assert!(e.contains(w), "{name}: {w:?} not in {e}");
    }
    let _ = fs::remove_dir_all(&dir);
}

fn edit(path: &Path, from: &str, to: &str) {
    let text = fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{} lacks {from:?}", path.display());
    fs::write(path, text.replacen(from, to, 1)).unwrap();
}

#[test]
fn broken_data_sets_are_clear_errors() {
    let ticks = |d: &Path| d.join("test/test-000/ticks.csv");
    assert_broken(
        "format",
        "dataset.json",
        |d| edit(&d.join("dataset.json"), "streetcross-scenarios", "other"),
        &["format"],
    );
    assert_broken(
        "version",
        "dataset.json",
        |d| edit(&d.join("dataset.json"), "\"version\": 1", "\"version\": 2"),
        &["version 2"],
    );
    assert_broken(
        "missing",
        "truth.csv",
        |d| fs::remove_file(d.join("test/test-001/truth.csv")).unwrap(),
        &["missing"],
    );
    assert_broken(
        "grid",
        "ticks.csv",
        |d| edit(&ticks(d), "3.200,red", "3.300,red"),
        &["line 3", "off the tracker grid"],
    );
    assert_broken(
        "image",
        "ticks.csv",
        |d| edit(&ticks(d), "photos/red/", "photos/blue/"),
        &["line 2", "does not exist"],
    );
    assert_broken(
        "light",
        "ticks.csv",
        |d| edit(&ticks(d), "3.600,red", "3.600,purple"),
        &["line 4", "purple"],
    );
    assert_broken(
        "label",
        "ticks.csv",
        |d| edit(&ticks(d), ",safe,", ",maybe,"),
        &["line 5", "maybe"],
    );
    assert_broken(
        "corridor",
        "episode.json",
        |d| {
            edit(
                &d.join("test/test-001/episode.json"),
                "\"length\": 6.0",
                "\"length\": -6.0",
            )
        },
        &["corridor", "length"],
    );
    assert_broken(
        "corridor-text",
        "episode.json",
        |d| {
            edit(
                &d.join("test/test-001/episode.json"),
                "\"width\": 2.0",
                "\"width\": \"wide\"",
            )
        },
        &["corridor.width"],
    );
    assert_broken(
        "tracks-grid",
        "tracks.csv",
        |d| edit(&d.join("test/test-000/tracks.csv"), "0.400,", "0.410,"),
        &["off the tracker grid"],
    );
    let e = ScenarioSet::open(fixture(), Split::Train)
        .unwrap_err()
        .to_string();
    assert!(e.contains("train split lists no episode"), "{e}");
}

fn json_of(args: &[&str]) -> serde_json::Value {
    let o = streetcross(args);
    assert!(o.status.success(), "{}", text(&o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&o)))
}

#[test]
fn eval_crossing_data_scores_truth_and_the_rules() {
    let truth = json_of(&[
        "eval-crossing",
        "--data",
        FIXTURE,
        "--model",
        "truth",
        "--json",
        "--by-kind",
    ]);
    assert_eq!(truth["accuracy"], 1.0);
    assert_eq!(truth["labelled"], 21);
    let kinds: Vec<&str> = truth["by_kind"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k["kind"].as_str().unwrap())
        .collect();
    assert_eq!(kinds, ["signalised", "unmarked"]);
    // The shipped light model reads the three fixture photos right, so
    // CV+TLR calls as CV with the true light does.
    let mut tlr = json_of(&[
        "eval-crossing",
        "--data",
        FIXTURE,
        "--model",
        "cv-rule",
        "--json",
    ]);
    let mut true_light = json_of(&[
        "eval-crossing",
        "--data",
        FIXTURE,
        "--model",
        "cv-rule",
        "--light",
        "truth",
        "--json",
    ]);
    assert_eq!(tlr["method"], "cv-rule+tlr");
    assert_eq!(tlr["light"], "attenet");
    assert_eq!(true_light["light"], "truth");
    for doc in [&mut tlr, &mut true_light] {
        for key in ["method", "light"] {
            doc.as_object_mut().unwrap().remove(key);
        }
    }
    assert_eq!(tlr, true_light);
    // Pedestrians are not vehicles to the rule: the tracker's class is
    // used, not a lookup of tracker ids among the true ones.
    assert_eq!(true_light["true_safe"], 2);
    let o = streetcross(&[
        "eval-crossing",
        "--data",
        FIXTURE,
        "--model",
        "ia_tcnn",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn eval_crossing_data_runs_arcp_through_decide_and_counts_refusals() {
    let w = golden("arcp_avg.safetensors");
    let w = w.to_str().unwrap();
    let refused = json_of(&[
        "eval-crossing",
        "--data",
        FIXTURE,
        "--model",
        "arcp",
        "--weights",
        w,
        "--json",
    ]);
    assert_eq!(refused["refused"], 21);
    assert_eq!(refused["true_safe"], 0);
    let reasons: Vec<(&str, u64)> = refused["refusals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["reason"].as_str().unwrap(), r["ticks"].as_u64().unwrap()))
        .collect();
    assert_eq!(reasons, [("untrained model", 14), ("missing image", 7)]);
    let run = json_of(&[
        "eval-crossing",
        "--data",
        FIXTURE,
        "--model",
        "arcp",
        "--weights",
        w,
        "--allow-untrained",
        "--json",
    ]);
    assert_eq!(run["refused"], 7, "only the ticks without a photo");
    assert_eq!(run["method"], "arcp(tlr+mp)");
    for bad in [
        &["eval-crossing", "--dataset", "dut", "--model", "arcp"][..],
        &["eval-crossing", "--data", FIXTURE, "--model", "arcp"],
        &[
            "eval-crossing",
            "--data",
            FIXTURE,
            "--model",
            "truth",
            "--margin",
            "2",
        ],
        &[
            "eval-crossing",
            "--data",
            FIXTURE,
            "--model",
            "truth",
            "--light",
            "truth",
        ],
    ] {
        let o = streetcross(bad);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", text(&o));
    }
}

#[test]
fn export_crossing_is_reproducible_and_holds_every_labelled_tick() {
    let out = std::env::temp_dir().join(format!(
        "streetcross-export-crossing-{}.safetensors",
        std::process::id()
    ));
    let out_s = out.to_str().unwrap();
    let args = [
        "export-crossing",
        "--data",
        FIXTURE,
        "--split",
        "test",
        "--out",
        out_s,
    ];
    let o = streetcross(&args);
    assert!(o.status.success(), "{}", text(&o));
    let first = fs::read(&out).unwrap();
    let o = streetcross(&args);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        fs::read(&out).unwrap(),
        first,
        "the same command writes the same bytes"
    );
    let t = read_tensors(&out).unwrap();
    assert_eq!(t["window"].shape, [21, 80, 8, 2]);
    assert_eq!(t["mask"].shape, [21, 80, 8]);
    assert_eq!(t["image"].shape, [21, 64, 64, 3]);
    let set = ScenarioSet::open(fixture(), Split::Test).unwrap();
    let bench = set.benchmark(8).unwrap();
    let labels: Vec<f32> = bench
        .ticks
        .iter()
        .map(|t| if t.label.unwrap().is_safe() { 1.0 } else { 0.0 })
        .collect();
    assert_eq!(t["label"].data, labels);
    let lights: Vec<f32> = set
        .sim_ticks()
        .map(|(_, s)| f32::from(s.light.code()))
        .collect();
    assert_eq!(t["light"].data, lights);
    let has: Vec<f32> = bench
        .ticks
        .iter()
        .map(|t| if t.image.is_some() { 1.0 } else { 0.0 })
        .collect();
    assert_eq!(t["has_image"].data, has);
    let pixels = 64 * 64 * 3;
    let image = &t["image"].data;
    for (i, h) in has.iter().enumerate() {
        let any = image[i * pixels..(i + 1) * pixels]
            .iter()
            .any(|&v| v != 0.0);
        assert_eq!(any, *h == 1.0, "tick {i}");
    }
    assert_eq!(t["episode"].data[20], 1.0);
    assert_eq!(t["kind"].data[20], 2.0, "unmarked is kinds[2]");
    assert!(t["slots_dropped"].data.iter().all(|&d| d == 0.0));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&first).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(
        meta["kinds"],
        r#"["signalised","zebra","unmarked","island"]"#
    );
    assert_eq!(meta["episodes"], r#"["test-000","test-001"]"#);
    assert!(meta["command"].starts_with("streetcross export-crossing --data"));
    assert_features_are_the_engines(&t, &meta, &bench);
    let _ = fs::remove_file(&out);
}

/// The export's `light_probs` are the shipped AtteNet's of each photo and
/// its `features` are `tick_features` of the tick's window, the tracker's
/// classes, those probabilities and the tick's own corridor.
fn assert_features_are_the_engines(
    t: &std::collections::BTreeMap<String, streetcross::io::tensor::Tensor>,
    meta: &std::collections::HashMap<String, String>,
    bench: &Benchmark,
) {
    let lights = Attenet::load(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/attenet/lights.safetensors"),
        Isa::detect(),
    )
    .unwrap();
    let l = lights.config().classes.len();
    let config = FeatureConfig {
        objects: 8,
        horizon: 10.0,
        margin: bench.rule.margin as f32,
        light_classes: l,
        ..FeatureConfig::default()
    };
    let f = forest::feature_count(&config);
    assert_eq!(t["light_probs"].shape, [21, l]);
    assert_eq!(t["features"].shape, [21, f]);
    let mut written: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&meta["features_config"]).unwrap();
    assert!(
        !written.contains_key("corridor"),
        "the corridor is per tick"
    );
    let mut want = config.to_json();
    want.remove("corridor");
    written.remove("version");
    want.remove("version");
    assert_eq!(written, want);
    let names: Vec<String> = serde_json::from_str(&meta["feature_names"]).unwrap();
    assert_eq!(names, forest::feature_names(&config));
    let mut probs = LightProbs::new(&lights, 1).unwrap();
    let builder = WindowBuilder::new(80, 8, Profile::Xy).unwrap();
    let mut checked_vehicle = false;
    for (i, tick) in bench.ticks.iter().enumerate() {
        let p = &t["light_probs"].data[i * l..(i + 1) * l];
        let read = match &tick.image {
            Some(path) => probs.probs(path).unwrap().to_vec(),
            None => vec![0.0; l],
        };
        assert_close(&format!("light_probs of tick {i}"), p, &read, 1e-5);
        let window = builder.build(&tick.observed, &tick.frame_times).unwrap();
        let scene = &bench.scenes[tick.scene];
        let classes: Vec<AgentClass> = window
            .slots
            .iter()
            .map(|s| s.map_or(AgentClass::Other, |id| tick.class_of(scene, id)))
            .collect();
        let c = tick.corridor;
        let corridor = Corridor {
            x_min: 0.0,
            x_max: c.length as f32,
            y_min: -(c.width as f32) / 2.0,
            y_max: c.width as f32 / 2.0,
        };
        let want = forest::tick_features(
            &window,
            &classes,
            tick.image.as_ref().map(|_| p),
            &config.with_corridor(corridor),
        )
        .unwrap();
        assert_eq!(t["features"].data[i * f..(i + 1) * f], want[..], "tick {i}");
        // A present object with a finite entry time below the horizon:
        // the corridor's length mattered.
        checked_vehicle |= (0..8).any(|k| {
            let base = l + 3 + 13 * k;
            want[base] == 1.0 && want[base + 7] < 10.0
        });
    }
    assert!(
        checked_vehicle,
        "some tick has an object entering the corridor"
    );
}

#[test]
fn export_windows_scenarios_cuts_the_trackers_frames() {
    let set = ScenarioSet::open(fixture(), Split::Test).unwrap();
    let windows = scenario_windows(&set).unwrap();
    // Only the 8 s episode has 20 tracker frames: 21 frames, 2 windows.
    let keys: Vec<&str> = windows.iter().map(|w| w.key.as_str()).collect();
    assert_eq!(keys, ["test-000 frame 0", "test-000 frame 1"]);
    assert!(
        windows[0]
            .agents
            .iter()
            .any(|a| a.track_id == 53 && a.scored)
    );
    let out = std::env::temp_dir().join(format!(
        "streetcross-export-windows-sc-{}.safetensors",
        std::process::id()
    ));
    let o = streetcross(&[
        "export-windows",
        "--dataset",
        "scenarios",
        "--data",
        FIXTURE,
        "--split",
        "test",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let t = read_tensors(&out).unwrap();
    assert_eq!(t["window"].shape, [2, 80, 8, 2]);
    assert_eq!(t["future"].shape, [2, 80, 12, 2]);
    let bytes = fs::read(&out).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(
        (meta["dataset"].as_str(), meta["profile"].as_str()),
        ("scenarios", "xy")
    );
    assert_eq!(meta["min_scored"], "1");
    let _ = fs::remove_file(&out);
}

#[test]
fn a_simulator_label_the_rule_disagrees_with_is_listed_with_both_conflicts() {
    let dir = fixture_copy("mismatch");
    edit(
        &dir.join("test/test-001/ticks.csv"),
        "4.800,none,,unsafe,cyclist 22 at 9.50 s",
        "4.800,none,,safe,",
    );
    let set = ScenarioSet::open(&dir, Split::Test).unwrap();
    let bench = set.benchmark(8).unwrap();
    let m = set.label_mismatches(&bench);
    assert_eq!(m.len(), 1, "{m:?}");
    assert_eq!(
        m[0].to_string(),
        "test-001 t 4.800: engine unsafe (cyclist 22 in the corridor at 9.50 s), simulator safe (-)"
    );
    let o = streetcross(&[
        "eval-crossing",
        "--data",
        dir.to_str().unwrap(),
        "--model",
        "truth",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("differs from the simulator's on 1 of 21 ticks"),
        "{}",
        text(&o)
    );
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn eval_crossing_data_runs_ncp_and_the_forest_one_call_per_labelled_tick() {
    let ncp = golden("ncp_xy.safetensors");
    let ncp = ncp.to_str().unwrap();
    let run = |model: &str, weights: &str, extra: &[&str]| {
        let mut args = vec![
            "eval-crossing",
            "--data",
            FIXTURE,
            "--model",
            model,
            "--weights",
            weights,
            "--json",
            "--by-kind",
        ];
        args.extend_from_slice(extra);
        json_of(&args)
    };
    let calls = |doc: &serde_json::Value| {
        ["true_safe", "false_safe", "true_unsafe", "false_unsafe"]
            .iter()
            .map(|k| doc[k].as_u64().unwrap())
            .sum::<u64>()
    };
    let reasons = |doc: &serde_json::Value| -> Vec<(String, u64)> {
        doc["refusals"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r["reason"].as_str().unwrap().to_owned(),
                    r["ticks"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    // Random weights are refused as ARCP's are.
    let refused = run("ncp", ncp, &[]);
    assert_eq!(calls(&refused), 21);
    assert_eq!(reasons(&refused), [("untrained model".to_owned(), 21)]);
    let n = run("ncp", ncp, &["--allow-untrained"]);
    assert_eq!(n["method"], "ncp(tlr+mp)");
    assert_eq!(n["light"], "photo");
    assert_eq!(calls(&n), 21, "one call per labelled tick");
    assert_eq!(n["by_kind"].as_array().unwrap().len(), 2);
    // The file's 6 slots: a window with more agents is refused, not cut.
    let set = ScenarioSet::open(fixture(), Split::Test).unwrap();
    let bench = set.benchmark(8).unwrap();
    let six = WindowBuilder::new(6, 8, Profile::Xy).unwrap();
    let crowded = bench
        .ticks
        .iter()
        .filter(|t| {
            !six.build(&t.observed, &t.frame_times)
                .unwrap()
                .dropped
                .is_empty()
        })
        .count() as u64;
    let too_many: u64 = reasons(&n)
        .iter()
        .filter(|r| r.0 == "too many agents")
        .map(|r| r.1)
        .sum();
    assert_eq!(too_many, crowded);
    assert_eq!(n["refused"].as_u64().unwrap(), crowded);

    // The forest reads four light classes: the small AtteNet's.
    let forest_path = golden("forest_small.safetensors");
    let attenet_path = golden("attenet_small.safetensors");
    let (fp, ap) = (
        forest_path.to_str().unwrap(),
        attenet_path.to_str().unwrap(),
    );
    let f = run("forest", fp, &["--attenet", ap, "--allow-untrained"]);
    assert_eq!(f["method"], "forest");
    assert_eq!(calls(&f), 21);
    assert_eq!(f["refused"], 0);
    // Its calls are the forest's on the features recomputed here, with
    // each tick's corridor.
    let forest = Forest::load(&forest_path).unwrap();
    let lights = Attenet::load(&attenet_path, Isa::detect()).unwrap();
    let mut probs = LightProbs::new(&lights, 1).unwrap();
    let builder = WindowBuilder::new(80, 8, Profile::Xy).unwrap();
    let mut safe_calls = 0;
    for tick in &bench.ticks {
        let window = builder.build(&tick.observed, &tick.frame_times).unwrap();
        let scene = &bench.scenes[tick.scene];
        let classes: Vec<AgentClass> = window
            .slots
            .iter()
            .map(|s| s.map_or(AgentClass::Other, |id| tick.class_of(scene, id)))
            .collect();
        let p = tick
            .image
            .as_ref()
            .map(|path| probs.probs(path).unwrap().to_vec());
        let c = tick.corridor;
        let corridor = Corridor {
            x_min: 0.0,
            x_max: c.length as f32,
            y_min: -(c.width as f32) / 2.0,
            y_max: c.width as f32 / 2.0,
        };
        let x = forest::tick_features(
            &window,
            &classes,
            p.as_deref(),
            &forest.features().with_corridor(corridor),
        )
        .unwrap();
        if forest.decide(forest.predict(&x).unwrap()) {
            safe_calls += 1;
        }
    }
    let called_safe = f["true_safe"].as_u64().unwrap() + f["false_safe"].as_u64().unwrap();
    assert_eq!(called_safe, safe_calls);
    // The shipped light model has three classes: a clear error.
    let o = streetcross(&[
        "eval-crossing",
        "--data",
        FIXTURE,
        "--model",
        "forest",
        "--weights",
        fp,
        "--allow-untrained",
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("light probabilities"), "{}", text(&o));
    for bad in [
        &["eval-crossing", "--data", FIXTURE, "--model", "ncp"][..],
        &["eval-crossing", "--data", FIXTURE, "--model", "forest"],
        &[
            "eval-crossing",
            "--data",
            FIXTURE,
            "--model",
            "ncp",
            "--weights",
            fp,
        ],
        &[
            "eval-crossing",
            "--dataset",
            "dut",
            "--model",
            "forest",
            "--weights",
            fp,
        ],
        &[
            "eval-crossing",
            "--data",
            FIXTURE,
            "--model",
            "ncp",
            "--weights",
            ncp,
            "--light",
            "truth",
        ],
    ] {
        let o = streetcross(bad);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", text(&o));
    }
}
