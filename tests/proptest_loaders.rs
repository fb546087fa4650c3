//! Property tests: random and mutated bytes into every loader. Each gives
//! `Ok` or a typed error, never a panic (proptest reports a panic as a
//! failure, with the shrunk input). Mutations start from real files (the
//! shipped weights, tensor files, example tracks and camera image) so that
//! they reach past the first format check.
//!
//! Case counts: `CASES` per property (256 random inputs; the mutations of
//! weight files, which build a network each time, 96).

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::OnceLock;

use proptest::prelude::*;
use serde_json::{Value, json};
use streetcross::Isa;
use streetcross::io::image::decode_bytes;
use streetcross::io::tensor_file::{read_tensors, read_tensors_from_bytes, tensors_to_bytes};
use streetcross::io::tracks::{parse_csv, parse_dut, parse_social_gan, parse_trajnet};
use streetcross::io::weights::WeightFile;
use streetcross::nets::Network;
use streetcross::nets::attenet::Attenet;

const CASES: u32 = 256;
const NETWORK_CASES: u32 = 96;

fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn bytes_of(path: &str) -> &'static [u8] {
    static FILES: OnceLock<std::sync::Mutex<HashMap<String, &'static [u8]>>> = OnceLock::new();
    let mut files = FILES.get_or_init(Default::default).lock().unwrap();
    files.entry(path.to_string()).or_insert_with(|| {
        Box::leak(
            std::fs::read(repo(path))
                .unwrap_or_else(|e| panic!("{path}: {e}"))
                .into_boxed_slice(),
        )
    })
}

/// Small weight files of every network kind (IA-TCNN, AtteNet, ARCP).
const WEIGHT_FILES: [&str; 4] = [
    "tests/golden/ia_tcnn_xy.safetensors",
    "tests/golden/attenet_small.safetensors",
    "tests/golden/arcp_motion_only.safetensors",
    "tests/golden/arcp_avg.safetensors",
];

/// A change to a byte string: the edits a broken disk, a truncated
/// download or a hostile file make.
#[derive(Clone, Debug)]
enum Edit {
    /// Set the byte at (position modulo length).
    Set(usize, u8),
    /// Flip one bit.
    Flip(usize, u8),
    /// Cut the rest off.
    Truncate(usize),
    /// Insert bytes.
    Insert(usize, Vec<u8>),
    /// Remove a run of bytes.
    Remove(usize, usize),
    /// Overwrite with a 64-bit little-endian value (lengths, offsets).
    Word(usize, u64),
}

fn edit() -> impl Strategy<Value = Edit> {
    let word = prop_oneof![
        Just(0u64),
        Just(u64::MAX),
        Just(u32::MAX as u64),
        Just(1u64 << 31),
        any::<u64>(),
        0u64..4096,
    ];
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Set(p, b)),
        (any::<usize>(), 0u8..8).prop_map(|(p, b)| Edit::Flip(p, b)),
        any::<usize>().prop_map(Edit::Truncate),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(p, b)| Edit::Insert(p, b)),
        (any::<usize>(), 1usize..64).prop_map(|(p, n)| Edit::Remove(p, n)),
        (any::<usize>(), word).prop_map(|(p, w)| Edit::Word(p, w)),
    ]
}

/// Positions are biased to the first `focus` bytes (a header) half the time.
fn apply(mut bytes: Vec<u8>, edits: &[Edit], focus: usize) -> Vec<u8> {
    for (k, e) in edits.iter().enumerate() {
        let len = bytes.len().max(1);
        let at = |p: usize| {
            if k % 2 == 0 {
                p % focus.clamp(1, len)
            } else {
                p % len
            }
        };
        match e {
            Edit::Set(p, b) if !bytes.is_empty() => {
                let i = at(*p);
                bytes[i] = *b;
            }
            Edit::Flip(p, bit) if !bytes.is_empty() => {
                let i = at(*p);
                bytes[i] ^= 1 << bit;
            }
            Edit::Truncate(p) => bytes.truncate(p % (bytes.len() + 1)),
            Edit::Insert(p, b) => {
                let i = at(*p).min(bytes.len());
                bytes.splice(i..i, b.iter().copied());
            }
            Edit::Remove(p, n) if !bytes.is_empty() => {
                let i = at(*p);
                let end = (i + n).min(bytes.len());
                bytes.drain(i..end);
            }
            Edit::Word(p, w) if bytes.len() >= 8 => {
                let i = at(*p).min(bytes.len() - 8);
                bytes[i..i + 8].copy_from_slice(&w.to_le_bytes());
            }
            _ => {}
        }
    }
    bytes
}

/// The 8-byte length and the JSON header of a safetensors file.
fn header_len(bytes: &[u8]) -> usize {
    bytes.get(..8).map_or(0, |b| {
        u64::from_le_bytes(b.try_into().unwrap()) as usize + 8
    })
}

/// Loads whatever network the bytes hold, on the fastest path: the whole
/// path a robot's start-up takes.
fn load_network(bytes: &[u8]) {
    if let Ok(file) = WeightFile::from_bytes(bytes, "<mutated>") {
        let _ = Network::from_weights(&file, Isa::detect());
    }
}

/// A JSON value of the kinds a broken config holds.
fn json_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(|v| json!(v)),
        prop_oneof![
            Just(0.0f64),
            Just(-1.0),
            Just(1e300),
            Just(-1e300),
            Just(0.5),
            Just(1e-300),
            any::<f64>().prop_filter("finite", |v| v.is_finite()),
        ]
        .prop_map(|v| json!(v)),
        prop_oneof![
            Just(0u64),
            Just(1),
            Just(2),
            Just(3),
            Just(7),
            Just(1 << 40)
        ]
        .prop_map(|v| json!(v)),
        "[a-z_]{0,12}".prop_map(Value::String),
        prop::collection::vec(0i64..5, 0..5).prop_map(|v| json!(v)),
        Just(json!({})),
    ]
}

/// Every path to a leaf or object of `v`, as JSON pointers.
fn pointers(v: &Value, at: String, out: &mut Vec<String>) {
    out.push(at.clone());
    match v {
        Value::Object(m) => m
            .iter()
            .for_each(|(k, v)| pointers(v, format!("{at}/{k}"), out)),
        Value::Array(a) => a
            .iter()
            .enumerate()
            .for_each(|(i, v)| pointers(v, format!("{at}/{i}"), out)),
        _ => {}
    }
}

/// A weight file rewritten with `config` as its config.
fn with_config(path: &str, config: &Value) -> Vec<u8> {
    let tensors = read_tensors(&repo(path)).unwrap();
    let list: Vec<(&str, &[usize], &[f32])> = tensors
        .iter()
        .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice()))
        .collect();
    let meta = HashMap::from([("config".to_string(), config.to_string())]);
    tensors_to_bytes(&list, Some(&meta)).unwrap()
}

fn config_of(path: &str) -> Value {
    Value::Object(WeightFile::open(&repo(path)).unwrap().config().clone())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: CASES, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_are_refused_by_every_binary_loader(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        let _ = read_tensors_from_bytes(&bytes, "<random>");
        load_network(&bytes);
        let _ = decode_bytes(&bytes, "<random>");
    }

    #[test]
    fn random_text_is_refused_by_every_track_parser(text in "(?s).{0,400}", fps in prop_oneof![Just(2.5), Just(0.0), Just(-1.0), Just(f64::NAN), Just(f64::INFINITY), any::<f64>()]) {
        let _ = parse_csv(&text, "<random>");
        let _ = parse_social_gan(&text, "<random>", fps);
        let _ = parse_trajnet(&text, "<random>");
        let _ = parse_dut(&text, "<ped>", &text, "<veh>");
    }

    #[test]
    fn mutated_tensor_files_give_tensors_or_an_error(
        which in 0usize..3,
        edits in prop::collection::vec(edit(), 1..6),
    ) {
        let path = ["tests/golden/ia_tcnn_xy.io.safetensors", "weights/example/eth_scenes.io.safetensors", "tests/golden/arcp_motion_only.io.safetensors"][which];
        let original = bytes_of(path);
        let bytes = apply(original.to_vec(), &edits, header_len(original));
        if let Ok(tensors) = read_tensors_from_bytes(&bytes, "<mutated>") {
            // Whatever loads is what the header says: finite f32 values.
            for t in tensors.values() {
                prop_assert_eq!(t.shape.iter().product::<usize>(), t.data.len());
                prop_assert!(t.data.iter().all(|v| v.is_finite()));
            }
        }
    }

    #[test]
    fn mutated_track_csv_gives_a_table_or_an_error(
        edits in prop::collection::vec(edit(), 1..8),
    ) {
        let original = bytes_of("examples/data/street_scene.csv");
        let bytes = apply(original.to_vec(), &edits, 64);
        let text = String::from_utf8_lossy(&bytes);
        if let Ok(table) = parse_csv(&text, "<mutated>") {
            prop_assert!(table.rows.iter().all(|r| r.t.is_finite() && r.detection.x.is_finite() && r.detection.y.is_finite()));
        }
    }

    #[test]
    fn generated_eth_ucy_and_trajnet_text_parses_or_errs(
        rows in prop::collection::vec((
            prop_oneof![Just("780".to_string()), Just("780.0".to_string()), Just("-1".to_string()), Just("1e400".to_string()), Just("nan".to_string()), "[0-9]{1,17}(\\.[0-9]{0,3})?".prop_map(|s| s)],
            prop_oneof![Just("1.0".to_string()), Just("9007199254740993".to_string()), Just("0.5".to_string()), "[0-9]{1,4}".prop_map(|s| s)],
            prop_oneof![Just("inf".to_string()), Just("-3.25".to_string()), Just("".to_string()), "-?[0-9]{1,3}\\.[0-9]{1,4}".prop_map(|s| s)],
        ), 0..20),
        edits in prop::collection::vec(edit(), 0..4),
    ) {
        let eth: String = rows.iter().map(|(f, p, x)| format!("{f}\t{p}\t{x}\t{x}\n")).collect();
        let eth = String::from_utf8_lossy(&apply(eth.into_bytes(), &edits, 32)).into_owned();
        let _ = parse_social_gan(&eth, "<eth>", 2.5);
        let trajnet: String = rows
            .iter()
            .enumerate()
            .map(|(i, (f, p, x))| {
                if i % 5 == 0 {
                    format!("{{\"scene\": {{\"id\": {i}, \"p\": {p}, \"s\": {f}, \"e\": {x}, \"fps\": {x}}}}}\n")
                } else {
                    format!("{{\"track\": {{\"f\": {f}, \"p\": {p}, \"x\": {x}, \"y\": {x}}}}}\n")
                }
            })
            .collect();
        let trajnet = String::from_utf8_lossy(&apply(trajnet.into_bytes(), &edits, 32)).into_owned();
        let _ = parse_trajnet(&trajnet, "<trajnet>");
    }

    #[test]
    fn mutated_images_decode_and_preprocess_or_err(
        which in 0usize..3,
        edits in prop::collection::vec(edit(), 1..5),
    ) {
        static PRE: OnceLock<streetcross::io::image::Preprocess> = OnceLock::new();
        let pre = PRE.get_or_init(|| {
            Attenet::load(repo("weights/attenet/lights.safetensors"), Isa::detect())
                .unwrap()
                .config()
                .preprocess()
        });
        let path = ["tests/golden/images/scene_rgb.png", "tests/golden/images/scene_gray.png", "tests/golden/images/scene_rgba.png"][which];
        let original = bytes_of(path);
        let bytes = apply(original.to_vec(), &edits, 64);
        if let Ok(img) = decode_bytes(&bytes, "<mutated>") {
            prop_assert_eq!(img.data.len(), img.width * img.height * 3);
            let mut out = vec![0.0f32; pre.size * pre.size * 3];
            let mut scratch = Vec::new();
            if pre.apply(&img, &mut out, &mut scratch).is_ok() {
                prop_assert!(out.iter().all(|v| v.is_finite()));
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: NETWORK_CASES, ..ProptestConfig::default() })]

    #[test]
    fn mutated_weight_files_load_or_give_an_error(
        which in 0usize..WEIGHT_FILES.len(),
        edits in prop::collection::vec(edit(), 1..6),
    ) {
        let original = bytes_of(WEIGHT_FILES[which]);
        load_network(&apply(original.to_vec(), &edits, header_len(original)));
    }

    #[test]
    fn mutated_configs_load_or_give_an_error(
        which in 0usize..WEIGHT_FILES.len(),
        changes in prop::collection::vec((any::<prop::sample::Index>(), json_value(), any::<bool>()), 1..4),
    ) {
        let path = WEIGHT_FILES[which];
        let mut config = config_of(path);
        for (index, value, remove) in &changes {
            let mut all = Vec::new();
            pointers(&config, String::new(), &mut all);
            let at = index.get(&all).clone();
            let (parent, key) = at.rsplit_once('/').unwrap_or(("", ""));
            match config.pointer_mut(parent) {
                Some(Value::Object(m)) if *remove && !key.is_empty() => {
                    m.remove(key);
                }
                _ => {
                    if let Some(slot) = config.pointer_mut(&at) {
                        *slot = value.clone();
                    }
                }
            }
        }
        load_network(&with_config(path, &config));
    }
}
