//! The random forest: scikit-learn's predict_proba on the golden (including
//! features exactly at and just above split thresholds), the load checks
//! (indices, cycles, depth, feature count, missing and misshapen tensors,
//! dtypes) and the feature vector of a hand-built window.

mod common;

use serde_json::{Value, json};
use streetcross::Error;
use streetcross::io::weights::WeightFile;
use streetcross::nets::Network;
use streetcross::nets::config::FeatureConfig;
use streetcross::nets::forest::{
    DISTANCE_CAP, Forest, feature_count, feature_names, tick_features, tick_features_into,
};
use streetcross::scene::AgentClass;
use streetcross::scene::window::Window;

#[test]
fn golden_equals_sklearn_predict_proba() {
    let io = common::read_io("forest_small.io.safetensors");
    let (features, want) = (&io["features"], &io["p_cross"].data);
    for isa in common::isas_to_test() {
        let Network::Forest(forest) =
            Network::load(common::golden("forest_small.safetensors"), isa).unwrap()
        else {
            panic!("not a forest")
        };
        assert_eq!(forest.trees(), 7);
        assert_eq!(forest.feature_count(), 33);
        assert_eq!(features.shape[1], 33);
        assert!(
            forest.depth() >= 1 && forest.depth() <= 6,
            "{}",
            forest.depth()
        );
        assert_eq!(forest.leaves() * 2 - forest.trees(), forest.nodes());
        let mut got = vec![0.0; want.len()];
        forest.predict_batch(&features.data, &mut got).unwrap();
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((g - w).abs() <= 1e-6, "{isa} row {i}: {g} vs sklearn {w}");
        }
        assert!(forest.decide(0.5));
        assert!(!forest.decide(0.49));
    }
}

/// A safetensors file of named (dtype, shape, little-endian bytes)
/// tensors with `config` in its metadata.
fn file(tensors: &[(&str, &str, Vec<usize>, Vec<u8>)], config: &Value) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    header.insert(
        "__metadata__".into(),
        json!({ "config": config.to_string() }),
    );
    let mut data = Vec::new();
    for (name, dtype, shape, bytes) in tensors {
        header.insert(
            name.to_string(),
            json!({"dtype": dtype, "shape": shape, "data_offsets": [data.len(), data.len() + bytes.len()]}),
        );
        data.extend_from_slice(bytes);
    }
    let text = Value::Object(header).to_string();
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&data);
    out
}

fn i32s(v: &[i32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f32s(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn config(trees: usize) -> Value {
    // 4 light classes, 1 object: 4 + 3 + 13 = 20 features.
    json!({"format_version": 1, "network": "forest", "trees": trees,
           "features": {"version": 1, "objects": 1, "light_classes": 4}})
}

/// One tree: node 0 splits feature `f` at 0.5 into leaves 1 (p 0.9) and 2 (p 0.2).
struct Arrays {
    feature: Vec<i32>,
    threshold: Vec<f32>,
    left: Vec<i32>,
    right: Vec<i32>,
    p_cross: Vec<f32>,
    roots: Vec<i32>,
}

fn stump(f: i32) -> Arrays {
    Arrays {
        feature: vec![f, -1, -1],
        threshold: vec![0.5, 0.0, 0.0],
        left: vec![1, -1, -1],
        right: vec![2, -1, -1],
        p_cross: vec![0.0, 0.9, 0.2],
        roots: vec![0],
    }
}

impl Arrays {
    fn bytes(&self, config: &Value) -> Vec<u8> {
        let n = self.feature.len();
        file(
            &[
                ("forest.feature", "I32", vec![n], i32s(&self.feature)),
                ("forest.threshold", "F32", vec![n], f32s(&self.threshold)),
                ("forest.left", "I32", vec![n], i32s(&self.left)),
                ("forest.right", "I32", vec![n], i32s(&self.right)),
                ("forest.p_cross", "F32", vec![n], f32s(&self.p_cross)),
                (
                    "forest.roots",
                    "I32",
                    vec![self.roots.len()],
                    i32s(&self.roots),
                ),
            ],
            config,
        )
    }
}

fn load(bytes: &[u8]) -> Result<Forest, Error> {
    Forest::from_weights(&WeightFile::from_bytes(bytes, "<forest>")?)
}

fn problems(bytes: &[u8]) -> Vec<String> {
    match load(bytes) {
        Err(Error::Invalid { problems, .. }) => problems,
        Err(other) => panic!("expected Invalid, got {other}"),
        Ok(_) => panic!("accepted a bad forest"),
    }
}

#[track_caller]
fn assert_has(p: &[String], needle: &str) {
    assert!(p.iter().any(|x| x.contains(needle)), "{needle}: {p:#?}");
}

#[test]
fn a_stump_goes_left_at_its_threshold() {
    let forest = load(&stump(3).bytes(&config(1))).unwrap();
    assert_eq!((forest.trees(), forest.nodes(), forest.depth()), (1, 3, 1));
    let mut x = vec![0.0f32; 20];
    x[3] = 0.5;
    assert_eq!(forest.predict(&x).unwrap(), 0.9);
    x[3] = f32::from_bits(0.5f32.to_bits() + 1);
    assert_eq!(forest.predict(&x).unwrap(), 0.2);
    // Wrong feature count, non-finite features: errors.
    assert_has(
        forest.predict(&x[..19]).unwrap_err().problems(),
        "19 features, the forest reads 20",
    );
    x[0] = f32::NAN;
    assert!(matches!(forest.predict(&x), Err(Error::Invalid { .. })));
}

#[test]
fn bad_indices_are_refused() {
    let mut a = stump(3);
    a.left[0] = 7;
    assert_has(
        &problems(&a.bytes(&config(1))),
        "node 0 has children 7 and 2",
    );
    let mut a = stump(3);
    a.roots[0] = -2;
    assert_has(&problems(&a.bytes(&config(1))), "tree 0 has root -2");
    let mut a = stump(3);
    a.left[1] = 0;
    assert_has(
        &problems(&a.bytes(&config(1))),
        "leaf 1 has children 0 and -1",
    );
    let mut a = stump(3);
    a.p_cross[2] = 1.5;
    assert_has(&problems(&a.bytes(&config(1))), "leaf 2 has p_cross 1.5");
}

#[test]
fn feature_count_must_match_the_config() {
    // Feature 20 does not exist in 4 + 3 + 13 = 20 features.
    assert_has(
        &problems(&stump(20).bytes(&config(1))),
        "node 0 tests feature 20, but the features are 0..20",
    );
    assert_has(&problems(&stump(-3).bytes(&config(1))), "tests feature -3");
}

#[test]
fn cycles_are_refused() {
    // 0 -> (1, 2); 1 -> (0, 2): back to the root.
    let a = Arrays {
        feature: vec![0, 1, -1],
        threshold: vec![0.0; 3],
        left: vec![1, 0, -1],
        right: vec![2, 2, -1],
        p_cross: vec![0.0, 0.0, 0.5],
        roots: vec![0],
    };
    assert_has(&problems(&a.bytes(&config(1))), "cycle");
    // A node that is its own child.
    let a = Arrays {
        feature: vec![0, -1],
        threshold: vec![0.0; 2],
        left: vec![0, -1],
        right: vec![1, -1],
        p_cross: vec![0.0, 0.5],
        roots: vec![0],
    };
    assert_has(&problems(&a.bytes(&config(1))), "cycle");
}

#[test]
fn a_chain_deeper_than_the_bound_is_refused() {
    let n = 5000;
    let mut a = Arrays {
        feature: vec![0; n],
        threshold: vec![0.0; n],
        left: (1..=n as i32).collect(),
        right: vec![n as i32 - 1; n],
        p_cross: vec![0.0; n],
        roots: vec![0],
    };
    a.feature[n - 1] = -1;
    a.left[n - 1] = -1;
    a.right[n - 1] = -1;
    a.p_cross[n - 1] = 1.0;
    assert_has(&problems(&a.bytes(&config(1))), "deeper than 4096");
}

#[test]
fn missing_misshapen_and_mistyped_tensors() {
    let a = stump(3);
    let mut bytes_config = config(2);
    // Two trees in the config, one root in the file.
    assert_has(
        &problems(&a.bytes(&bytes_config)),
        "tensor forest.roots: shape [1], expected [2]",
    );
    bytes_config = config(1);
    let n = 3;
    let p = problems(&file(
        &[
            ("forest.feature", "F32", vec![n], f32s(&[3.0, -1.0, -1.0])),
            ("forest.threshold", "F32", vec![2], f32s(&[0.5, 0.0])),
            ("forest.left", "I32", vec![n], i32s(&a.left)),
            ("forest.p_cross", "F32", vec![n], f32s(&a.p_cross)),
            ("forest.roots", "I32", vec![1], i32s(&a.roots)),
            ("forest.extra", "I32", vec![1], i32s(&[0])),
        ],
        &bytes_config,
    ));
    assert_has(&p, "tensor forest.feature: a float dtype, expected I32");
    assert_has(&p, "tensor forest.threshold: shape [2], expected [3]");
    assert_has(&p, "missing tensor forest.right");
    assert_has(&p, "unexpected tensor forest.extra");
    // An I32 tensor where a float one is needed.
    let p = problems(&file(
        &[
            ("forest.feature", "I32", vec![n], i32s(&a.feature)),
            ("forest.threshold", "I32", vec![n], i32s(&[0, 0, 0])),
            ("forest.left", "I32", vec![n], i32s(&a.left)),
            ("forest.right", "I32", vec![n], i32s(&a.right)),
            ("forest.p_cross", "F32", vec![n], f32s(&a.p_cross)),
            ("forest.roots", "I32", vec![1], i32s(&a.roots)),
        ],
        &bytes_config,
    ));
    assert_has(
        &p,
        "tensor forest.threshold: dtype I32, expected a float dtype",
    );
    // `run`'s tensor reader takes floats only.
    let err = streetcross::io::tensor_file::read_tensors_from_bytes(&a.bytes(&bytes_config), "x")
        .unwrap_err();
    assert_has(err.problems(), "tensor forest.feature: dtype I32");
}

#[test]
fn feature_config_problems_name_the_field() {
    let bad = json!({"format_version": 1, "network": "forest", "trees": 1,
                     "features": {"version": 2, "objects": -1, "horizon": 0,
                                  "corridor": {"x_min": 3, "x_max": 1, "y_min": 0, "y_max": 1},
                                  "colour": 1}});
    let p = problems(&stump(3).bytes(&bad));
    for needle in [
        "features: config field version: unknown feature version 2",
        "features: config field objects",
        "features: config field horizon",
        "features: config field corridor: needs x_min < x_max",
        "features: unknown config field colour",
    ] {
        assert_has(&p, needle);
    }
    let no_trees = json!({"format_version": 1, "network": "forest",
                          "features": {"version": 1}});
    assert_has(
        &problems(&stump(3).bytes(&no_trees)),
        "missing config field trees",
    );
}

/// Four agents over three frames 0.5 s apart, in the robot frame.
fn hand_window() -> (Window, Vec<AgentClass>) {
    let (n, t) = (5, 3);
    let mut w = Window {
        n_max: n,
        t_obs: t,
        features: 2,
        data: vec![0.0; n * t * 2],
        mask: vec![0.0; n * t],
        slots: vec![None; n],
        frame_times: vec![10.0, 10.5, 11.0],
        ..Window::default()
    };
    let mut put = |slot: usize, frame: usize, x: f32, y: f32| {
        w.mask[slot * t + frame] = 1.0;
        w.data[(slot * t + frame) * 2] = x;
        w.data[(slot * t + frame) * 2 + 1] = y;
    };
    // Slot 0, a car driving along +y at 2 m/s towards the corridor.
    put(0, 0, 5.0, -12.0);
    put(0, 1, 5.0, -11.0);
    put(0, 2, 5.0, -10.0);
    // Slot 1, a pedestrian walking along +x at 1 m/s, inside the corridor.
    put(1, 1, 0.5, 0.5);
    put(1, 2, 1.0, 0.5);
    // Slot 2, a cyclist seen once, at the oldest frame, standing inside.
    put(2, 0, 3.0, 0.0);
    // Slot 3, a car standing inside the corridor now.
    put(3, 1, 6.0, 0.5);
    put(3, 2, 6.0, 0.5);
    // Slot 4 is empty.
    let classes = vec![
        AgentClass::Car,
        AgentClass::Pedestrian,
        AgentClass::Cyclist,
        AgentClass::Car,
        AgentClass::Other,
    ];
    (w, classes)
}

#[test]
fn features_of_a_hand_built_window() {
    let (window, classes) = hand_window();
    // Default corridor x 0..12, y -1..1; margin 1.5; horizon 10 s.
    let config = FeatureConfig {
        objects: 5,
        ..FeatureConfig::default()
    };
    assert_eq!(feature_count(&config), 4 + 3 + 13 * 5);
    let light = [0.1, 0.2, 0.6, 0.1];
    let got = tick_features(&window, &classes, Some(&light), &config).unwrap();
    let h = 10.0;
    #[rustfmt::skip]
    let want: Vec<f32> = [
        // light, has_image, 3 agents in the newest frame, 1 car inside now.
        vec![0.1, 0.2, 0.6, 0.1, 1.0, 3.0, 1.0],
        // Entry 0 (inside), nearest first: the pedestrian (leaves x 13.5 after 12.5 s: capped),
        vec![1.0, 1.0, 0.5, 1.0, 0.0, 1.0, 1.25f32.sqrt(), 0.0, h, 1.0, 0.0, 0.0, 0.0],
        // the cyclist (one frame: no velocity; never leaves),
        vec![1.0, 3.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, h, 0.0, 1.0, 0.0, 0.0],
        // the standing car,
        vec![1.0, 6.0, 0.5, 0.0, 0.0, 0.0, 36.25f32.sqrt(), 0.0, h, 0.0, 0.0, 1.0, 0.0],
        // then the moving car: y -10 -> -2.5 takes 3.75 s, -> 2.5 another 2.5 s.
        vec![1.0, 5.0, -10.0, 0.0, 2.0, 2.0, 125f32.sqrt(), 3.75, 6.25, 0.0, 0.0, 1.0, 0.0],
        // and one absent object.
        vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, DISTANCE_CAP, h, h, 0.0, 0.0, 0.0, 0.0],
    ]
    .concat();
    assert_eq!(got.len(), want.len());
    let names = feature_names(&config);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!((g - w).abs() <= 1e-5, "{} ({i}): {g} vs {w}", names[i]);
    }

    // Without an image: zero light and has_image, the rest unchanged.
    let mut out = vec![f32::NAN; got.len()];
    tick_features_into(&window, &classes, None, &config, &mut out).unwrap();
    assert_eq!(&out[..5], &[0.0; 5]);
    assert_eq!(&out[5..], &got[5..]);

    // Two objects: the first two of the same order.
    let two = FeatureConfig {
        objects: 2,
        ..config
    };
    let got2 = tick_features(&window, &classes, Some(&light), &two).unwrap();
    assert_eq!(&got2[..], &got[..7 + 26]);
}

#[test]
fn a_track_lost_before_the_newest_frame_is_held_at_constant_velocity() {
    let (mut window, classes) = hand_window();
    // Slot 1's pedestrian seen at the two older frames only: (0, 0.5) then
    // (0.5, 0.5), last 0.5 s ago.
    window.mask[3] = 1.0;
    window.data[6..8].copy_from_slice(&[0.0, 0.5]);
    window.data[8..10].copy_from_slice(&[0.5, 0.5]);
    window.mask[5] = 0.0;
    window.data[10..12].fill(0.0);
    let config = FeatureConfig {
        objects: 1,
        ..FeatureConfig::default()
    };
    let got = tick_features(&window, &classes, None, &config).unwrap();
    // Two agents in the newest frame now; the pedestrian at 1 m/s moved
    // from (0.5, 0.5) to (1.0, 0.5) by the newest frame.
    assert_eq!(got[5], 2.0);
    assert_eq!(&got[7..12], &[1.0, 1.0, 0.5, 1.0, 0.0]);
}

#[test]
fn feature_input_errors() {
    let (window, classes) = hand_window();
    let config = FeatureConfig::default();
    let err = tick_features(&window, &classes[..2], Some(&[0.5; 3]), &config).unwrap_err();
    assert_has(err.problems(), "classes: 2 given, the window has 5 slots");
    assert_has(err.problems(), "light_probs: 3 values, the features hold 4");
    let mut out = vec![0.0; 3];
    let err = tick_features_into(&window, &classes, None, &config, &mut out).unwrap_err();
    assert_has(err.problems(), "output: 3 values");
    let mut broken = window.clone();
    broken.frame_times.pop();
    assert!(tick_features(&broken, &classes, None, &config).is_err());
}

#[test]
fn inspect_summarises_the_forest() {
    let o = common::streetcross(&["inspect", "tests/golden/forest_small.safetensors"]);
    let text = common::text(&o);
    assert!(o.status.success(), "{text}");
    assert!(
        text.contains("random forest: 7 trees, 365 nodes (186 leaves), depth 6"),
        "{text}"
    );
    assert!(
        text.contains("features: 33 (4 light probabilities"),
        "{text}"
    );
    let o = common::streetcross(&["inspect", "--json", "tests/golden/forest_small.safetensors"]);
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["network"], "forest");
    assert_eq!(
        (v["trees"].as_u64(), v["depth"].as_u64()),
        (Some(7), Some(6))
    );
    assert_eq!(v["feature_names"][7], "object_0.present");
    assert_eq!(v["feature_names"].as_array().map(Vec::len), Some(33));
}

#[test]
fn configs_round_trip_through_json() {
    use streetcross::error::Problems;
    use streetcross::nets::config::{ForestConfig, NcpConfig, NetworkConfig};
    let file = WeightFile::open(&common::golden("forest_small.safetensors")).unwrap();
    let mut p = Problems::new();
    let c = ForestConfig::from_json(file.config(), &mut p).expect("forest config");
    assert_eq!(
        ForestConfig::from_json(&c.to_json(), &mut p),
        Some(c.clone())
    );
    assert_eq!(
        (c.trees, c.features.objects, c.features.light_classes),
        (7, 2, 4)
    );
    let file = WeightFile::open(&common::golden("ncp_xy.safetensors")).unwrap();
    let Some(NetworkConfig::Ncp(c)) = NetworkConfig::from_json(file.config(), &mut p) else {
        panic!("{p:?}")
    };
    assert_eq!(NcpConfig::from_json(&c.to_json(), &mut p), Some(c));
    assert!(p.is_empty());
}

#[test]
fn run_evaluates_the_forest_on_named_features() {
    let out = std::env::temp_dir().join(format!("forest_run_{}.safetensors", std::process::id()));
    let o = common::streetcross(&[
        "run",
        "--weights",
        "tests/golden/forest_small.safetensors",
        "--input",
        "tests/golden/forest_small.io.safetensors",
        "--output",
        out.to_str().unwrap(),
        "--check",
        "tests/golden/forest_small.io.safetensors",
        "--tol",
        "1e-6",
    ]);
    assert!(o.status.success(), "{}", common::text(&o));
    assert!(
        common::text(&o).contains("forest: batch 54"),
        "{}",
        common::text(&o)
    );
    std::fs::remove_file(&out).unwrap();
}
