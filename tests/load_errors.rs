//! Hostile and broken safetensors files: every one must give an
//! `Error::Invalid` whose problems say what is wrong (naming the tensor or
//! field), never a panic; valid half-precision files convert exactly.

mod common;

use std::collections::HashMap;
use std::panic::{AssertUnwindSafe, catch_unwind};

use serde_json::{Map, Value, json};
use streetcross::Error;
use streetcross::error::Problems;
use streetcross::io::dtype::{f16_to_f32, f32_to_bf16, f32_to_f16};
use streetcross::io::tensor_file::{
    read_tensors, read_tensors_from_bytes, tensors_to_bytes, write_tensors,
};
use streetcross::io::weights::WeightFile;
use streetcross::nets::config::NetworkConfig;

use common::SplitMix64;

// ---------------------------------------------------------------- builders

/// One tensor entry for [`build`]: its header fields and raw bytes.
struct Entry {
    name: String,
    dtype: String,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

fn entry(name: &str, dtype: &str, shape: &[usize], bytes: Vec<u8>) -> Entry {
    Entry {
        name: name.to_string(),
        dtype: dtype.to_string(),
        shape: shape.to_vec(),
        bytes,
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn u16_bytes(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A file from a header text and the data section.
fn raw(header: &str, data: &[u8]) -> Vec<u8> {
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// A well-formed file: the entries laid out one after the other, with
/// `metadata` as `__metadata__` when given.
fn build(entries: &[Entry], metadata: Option<Value>) -> Vec<u8> {
    let mut header = Map::new();
    let mut data = Vec::new();
    for e in entries {
        let begin = data.len();
        data.extend_from_slice(&e.bytes);
        header.insert(
            e.name.clone(),
            json!({"dtype": e.dtype, "shape": e.shape, "data_offsets": [begin, data.len()]}),
        );
    }
    if let Some(m) = metadata {
        header.insert("__metadata__".into(), m);
    }
    raw(&Value::Object(header).to_string(), &data)
}

/// A valid IA-TCNN config object.
fn config_json() -> Value {
    json!({"format_version": 1, "network": "ia_tcnn", "profile": "xy",
           "n_max": 2, "t_obs": 3, "t_pred": 4, "kernel": 2, "filters": 4})
}

/// `__metadata__` holding `config` as its JSON text.
fn meta(config: &Value) -> Option<Value> {
    Some(json!({ "config": config.to_string() }))
}

/// A small valid weight file: one F32, one F16 and one BF16 tensor.
fn small_file() -> Vec<u8> {
    build(
        &[
            entry("a", "F32", &[2, 2], f32_bytes(&[1.0, -2.0, 0.5, 3.0])),
            entry("b", "F16", &[3], u16_bytes(&[0x3c00, 0xc000, 0x3800])),
            entry("c", "BF16", &[1], u16_bytes(&[0x3f80])),
        ],
        meta(&config_json()),
    )
}

// ---------------------------------------------------------------- checks

/// The error of loading `bytes` as weights; it must be `Invalid` for
/// `"<bytes>"` with at least one problem.
fn weights_err(bytes: &[u8]) -> Vec<String> {
    match WeightFile::from_bytes(bytes, "<bytes>") {
        Ok(_) => panic!("accepted a bad file"),
        Err(Error::Invalid { what, problems }) => {
            assert_eq!(what, "<bytes>");
            assert!(!problems.is_empty());
            problems
        }
        Err(other) => panic!("wrong error kind: {other}"),
    }
}

/// The error of reading `bytes` as named tensors (same rules).
fn tensors_err(bytes: &[u8]) -> Vec<String> {
    match read_tensors_from_bytes(bytes, "<bytes>") {
        Ok(_) => panic!("accepted a bad file"),
        Err(Error::Invalid { problems, .. }) => {
            assert!(!problems.is_empty());
            problems
        }
        Err(other) => panic!("wrong error kind: {other}"),
    }
}

/// Asserts some problem contains every one of `needles`.
#[track_caller]
fn assert_has(problems: &[String], needles: &[&str]) {
    assert!(
        problems
            .iter()
            .any(|p| needles.iter().all(|n| p.contains(n))),
        "no problem contains all of {needles:?} in {problems:#?}"
    );
}

/// Both readers reject `bytes` with a problem containing all `needles`.
#[track_caller]
fn assert_both(bytes: &[u8], needles: &[&str]) {
    assert_has(&weights_err(bytes), needles);
    assert_has(&tensors_err(bytes), needles);
}

// ---------------------------------------------------------------- tests

#[test]
fn small_file_is_valid() {
    let w = WeightFile::from_bytes(&small_file(), "<bytes>").unwrap();
    assert_eq!(w.parameter_count(), 8);
    assert_eq!(w.config()["n_max"], 2);
    let dtypes: Vec<&str> = w.infos().iter().map(|i| i.dtype.as_str()).collect();
    assert_eq!(dtypes, ["F32", "F16", "BF16"]);
    let mut t = w.taker();
    assert_eq!(t.get("a", &[2, 2]).unwrap(), [1.0, -2.0, 0.5, 3.0]);
    assert_eq!(t.get("b", &[3]).unwrap(), [1.0, -2.0, 0.5]);
    assert_eq!(t.get("c", &[1]).unwrap(), [1.0]);
    t.finish().unwrap();
}

#[test]
fn truncated_at_every_length() {
    let full = small_file();
    let header_len = u64::from_le_bytes(full[..8].try_into().unwrap()) as usize;
    for len in 0..full.len() {
        let cut = &full[..len];
        let needle = if len < 8 {
            "too short for a safetensors header"
        } else if len < 8 + header_len {
            "runs past the end of the file"
        } else {
            // The data section is short: the last tensor's range leaves it.
            "tensor c: data offsets"
        };
        let p = weights_err(cut);
        assert_has(&p, &[needle]);
        assert_has(&tensors_err(cut), &[needle]);
    }
    assert!(WeightFile::from_bytes(&full, "<bytes>").is_ok());
}

#[test]
fn header_length_beyond_the_file() {
    let mut bytes = small_file();
    let real = u64::from_le_bytes(bytes[..8].try_into().unwrap());
    bytes[..8].copy_from_slice(&(real + 1000).to_le_bytes());
    assert_both(&bytes, &["header length", "runs past the end"]);
    bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    assert_both(
        &bytes,
        &["header length 18446744073709551615", "over the limit"],
    );
    bytes[..8].copy_from_slice(&(1u64 << 40).to_le_bytes());
    assert_both(&bytes, &["over the limit"]);
}

#[test]
fn header_not_json() {
    assert_both(&raw("{not json", &[]), &["header is not valid JSON"]);
    assert_both(&raw("", &[]), &["header is not valid JSON"]);
    let mut bad_utf8 = 4u64.to_le_bytes().to_vec();
    bad_utf8.extend_from_slice(&[b'{', 0xff, 0xfe, b'}']);
    assert_both(&bad_utf8, &["header is not valid JSON"]);
    // Trailing garbage after the object.
    assert_both(&raw("{} x", &[]), &["header is not valid JSON"]);
}

#[test]
fn header_not_an_object() {
    assert_both(
        &raw("[1, 2]", &[]),
        &["header is an array, expected a JSON object"],
    );
    assert_both(&raw("42", &[]), &["header is a number"]);
    assert_both(&raw("\"text\"", &[]), &["header is a string"]);
    assert_both(&raw("null", &[]), &["header is null"]);
    // A tensor entry that is not an object, or lacks fields.
    let h = r#"{"w": 5, "v": {"dtype": "F32", "shape": [1]}, "u": {"shape": [1], "data_offsets": [0, 4]},
               "s": {"dtype": 7, "shape": "1", "data_offsets": [0]}}"#;
    let p = tensors_err(&raw(h, &[0; 4]));
    assert_has(
        &p,
        &["tensor w: header entry is a number, expected an object"],
    );
    assert_has(&p, &["tensor v: data_offsets must be two"]);
    assert_has(&p, &["tensor u: no dtype"]);
    assert_has(&p, &["tensor s: dtype is a number"]);
    assert_has(&p, &["tensor s: shape is a string"]);
    assert_has(&p, &["tensor s: data_offsets must be two"]);
}

#[test]
fn data_offsets_out_of_range() {
    let data = f32_bytes(&[1.0, 2.0]);
    let h = r#"{"w": {"dtype": "F32", "shape": [25], "data_offsets": [0, 100]}}"#;
    assert_both(
        &raw(h, &data),
        &["tensor w: data offsets [0, 100] are not a range inside the 8 data bytes"],
    );
    let h = r#"{"w": {"dtype": "F32", "shape": [1], "data_offsets": [8, 4]}}"#;
    assert_both(&raw(h, &data), &["tensor w: data offsets [8, 4]"]);
    let h = r#"{"w": {"dtype": "F32", "shape": [1], "data_offsets": [-4, 4]}}"#;
    assert_both(
        &raw(h, &data),
        &["tensor w: data_offsets must be two non-negative"],
    );
    let h = r#"{"w": {"dtype": "F32", "shape": [1], "data_offsets": [0, 18446744073709551616]}}"#;
    assert_both(
        &raw(h, &data),
        &["tensor w: data_offsets must be two non-negative"],
    );
}

#[test]
fn overlapping_and_gapped_data() {
    let data = f32_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0]);
    let h = r#"{"a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]},
               "b": {"dtype": "F32", "shape": [2], "data_offsets": [4, 12]},
               "c": {"dtype": "F32", "shape": [2], "data_offsets": [12, 20]}}"#;
    assert_both(&raw(h, &data), &["tensors a and b overlap"]);
    // The same range twice.
    let h = r#"{"a": {"dtype": "F32", "shape": [5], "data_offsets": [0, 20]},
               "b": {"dtype": "F32", "shape": [5], "data_offsets": [0, 20]}}"#;
    assert_both(&raw(h, &data), &["tensors a and b overlap"]);
    // A gap, and bytes after the last tensor.
    let h = r#"{"a": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]},
               "b": {"dtype": "F32", "shape": [2], "data_offsets": [8, 16]}}"#;
    let p = tensors_err(&raw(h, &data));
    assert_has(&p, &["data bytes 4..8 belong to no tensor"]);
    assert_has(&p, &["data bytes 16..20 belong to no tensor"]);
}

#[test]
fn shape_and_bytes_disagree() {
    let data = f32_bytes(&[1.0, 2.0]);
    let h = r#"{"w": {"dtype": "F32", "shape": [3], "data_offsets": [0, 8]}}"#;
    assert_both(
        &raw(h, &data),
        &["tensor w: shape [3] of dtype F32 needs 12 bytes, its data offsets give 8"],
    );
    let h = r#"{"w": {"dtype": "F16", "shape": [2, 1], "data_offsets": [0, 8]}}"#;
    assert_both(
        &raw(h, &data),
        &["tensor w: shape [2, 1] of dtype F16 needs 4 bytes"],
    );
    let h = r#"{"w": {"dtype": "F32", "shape": [2.5], "data_offsets": [0, 8]}}"#;
    assert_both(
        &raw(h, &data),
        &["tensor w: shape must be a list of non-negative integers"],
    );
    let h = r#"{"w": {"dtype": "F32", "shape": [-2], "data_offsets": [0, 8]}}"#;
    assert_both(
        &raw(h, &data),
        &["tensor w: shape must be a list of non-negative integers"],
    );
}

#[test]
fn element_count_overflow() {
    let data = f32_bytes(&[1.0, 2.0]);
    let big = 1u64 << 32;
    let h = format!(
        r#"{{"w": {{"dtype": "F32", "shape": [{big}, {big}, 2], "data_offsets": [0, 8]}}}}"#
    );
    assert_both(
        &raw(&h, &data),
        &["tensor w: the element count of shape", "overflows"],
    );
    // The count fits but its size in bits does not.
    let h = format!(
        r#"{{"w": {{"dtype": "F32", "shape": [{}], "data_offsets": [0, 8]}}}}"#,
        1u64 << 62
    );
    assert_both(&raw(&h, &data), &["tensor w: shape", "overflows"]);
    // A zero dimension makes a huge product harmless: zero elements.
    let h = format!(
        r#"{{"w": {{"dtype": "F32", "shape": [{}, 0], "data_offsets": [0, 0]}}, "v": {{"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}}}}"#,
        u64::MAX
    );
    let t = read_tensors_from_bytes(&raw(&h, &data), "<bytes>").unwrap();
    assert!(t["w"].data.is_empty());
    assert_eq!(t["v"].data, [1.0, 2.0]);
}

#[test]
fn offsets_summing_past_usize_do_not_panic() {
    // Nine tensors of legal size whose offsets chain up to nearly
    // usize::MAX: a reader adding header and data lengths without checks
    // overflows here.
    let step = (u64::MAX / 8) as u128;
    let mut start: u128 = 0;
    let mut h = String::from("{");
    for i in 0..9 {
        let size = if i == 8 {
            u64::MAX as u128 - 3 - start
        } else {
            step
        };
        let end = start + size;
        h.push_str(&format!(
            r#""t{i}": {{"dtype": "U8", "shape": [{size}], "data_offsets": [{start}, {end}]}},"#
        ));
        start = end;
    }
    h.pop();
    h.push('}');
    let p = tensors_err(&raw(&h, &[]));
    for i in 0..9 {
        assert_has(&p, &[&format!("tensor t{i}: data offsets")]);
    }
}

#[test]
fn unsupported_dtypes() {
    let p = weights_err(&build(
        &[
            entry("i", "U32", &[2], vec![0; 8]),
            entry("d", "F64", &[1], f64::to_le_bytes(1.0).to_vec()),
            entry("q", "Q4", &[2], vec![0; 1]),
            entry("ok", "F32", &[1], f32_bytes(&[1.0])),
        ],
        meta(&config_json()),
    ));
    assert_has(&p, &["tensor i: unsupported dtype U32"]);
    assert_has(&p, &["tensor d: unsupported dtype F64"]);
    assert_has(&p, &["tensor q: unknown dtype \"Q4\""]);
    assert_eq!(p.len(), 3, "{p:#?}");
}

#[test]
fn metadata_and_config_problems() {
    let t = || vec![entry("w", "F32", &[1], f32_bytes(&[1.0]))];
    assert_has(&weights_err(&build(&t(), None)), &["no __metadata__"]);
    assert_has(
        &weights_err(&build(&t(), Some(json!({"format": "pt"})))),
        &["__metadata__ has no \"config\" entry"],
    );
    assert_has(
        &weights_err(&build(&t(), Some(json!({"config": "{\"n_max\": "})))),
        &["__metadata__[\"config\"] is not valid JSON"],
    );
    assert_has(
        &weights_err(&build(&t(), Some(json!({"config": "[1, 2]"})))),
        &["__metadata__[\"config\"] is an array, expected a JSON object"],
    );
    let p = weights_err(&build(&t(), Some(json!({"config": {"n_max": 2}}))));
    assert_eq!(
        p,
        ["__metadata__ entry \"config\" is an object, expected a string"]
    );
    let p = weights_err(&build(&t(), Some(json!(["config"]))));
    assert_eq!(
        p,
        ["__metadata__ is an array, expected an object of strings"]
    );
    // Named tensors need no config, but a malformed __metadata__ is still wrong.
    assert!(read_tensors_from_bytes(&build(&t(), None), "<bytes>").is_ok());
    assert_has(
        &tensors_err(&build(&t(), Some(json!(3)))),
        &["__metadata__ is a number"],
    );
}

/// Loads a file with `config` and checks the config as a network loader does.
fn config_problems(config: Value) -> Vec<String> {
    let bytes = build(&[entry("w", "F32", &[1], f32_bytes(&[1.0]))], meta(&config));
    let w = WeightFile::from_bytes(&bytes, "<bytes>").unwrap();
    let mut problems = Problems::new();
    assert!(NetworkConfig::from_json(w.config(), &mut problems).is_none());
    w.taker_with(problems).abandon().problems().to_vec()
}

#[test]
fn unknown_config_field() {
    let mut c = config_json();
    c["dropout"] = json!(0.1);
    c["Kernel"] = json!(3);
    let p = config_problems(c);
    assert_has(&p, &["unknown config field dropout"]);
    assert_has(&p, &["unknown config field Kernel"]);
    assert_eq!(p.len(), 2, "{p:#?}");
}

#[test]
fn unknown_format_version() {
    for (v, shown) in [(json!(2), "2"), (json!(0), "0"), (json!(1.5), "1.5")] {
        let mut c = config_json();
        c["format_version"] = v;
        let p = config_problems(c);
        assert_eq!(p.len(), 1, "{p:#?}");
        assert_has(
            &p,
            &[&format!(
                "config field format_version: unknown format_version {shown}"
            )],
        );
    }
    let mut c = config_json();
    c["format_version"] = json!("1");
    assert_has(
        &config_problems(c),
        &["format_version: expected an integer"],
    );
    let mut c = config_json();
    c.as_object_mut().unwrap().remove("format_version");
    assert_has(
        &config_problems(c),
        &["missing config field format_version"],
    );
}

#[test]
fn non_finite_values() {
    let p = weights_err(&build(
        &[
            entry("f32_nan", "F32", &[3], f32_bytes(&[1.0, f32::NAN, 2.0])),
            entry(
                "f32_inf",
                "F32",
                &[2, 2],
                f32_bytes(&[1.0, 2.0, f32::INFINITY, -f32::INFINITY]),
            ),
            entry("f16_nan", "F16", &[2], u16_bytes(&[0x7e00, 0x3c00])),
            entry("f16_inf", "F16", &[3], u16_bytes(&[0x3c00, 0xfc00, 0x7c00])),
            entry("bf16_nan", "BF16", &[1], u16_bytes(&[0x7fc1])),
            entry("fine", "F16", &[1], u16_bytes(&[0x7bff])),
        ],
        meta(&config_json()),
    ));
    assert_eq!(p.len(), 5, "{p:#?}");
    assert_has(&p, &["tensor f32_nan: 1 non-finite value ", "index 1"]);
    assert_has(&p, &["tensor f32_inf: 2 non-finite values", "index 2"]);
    assert_has(&p, &["tensor f16_nan: 1 non-finite value ", "index 0"]);
    assert_has(&p, &["tensor f16_inf: 2 non-finite values", "index 1"]);
    assert_has(&p, &["tensor bf16_nan: 1 non-finite value"]);
    // Named tensors for `run` are held to the same rule.
    let bytes = build(
        &[entry("window", "F32", &[2], f32_bytes(&[f32::NAN, 0.0]))],
        None,
    );
    assert_has(&tensors_err(&bytes), &["tensor window: 1 non-finite value"]);
}

#[test]
fn missing_unexpected_and_misshapen_reported_together() {
    let bytes = build(
        &[
            entry("head.weight", "F32", &[2, 3], f32_bytes(&[0.0; 6])),
            entry("head.bias", "F32", &[2], f32_bytes(&[0.0; 2])),
            entry("extra.weight", "F16", &[1], u16_bytes(&[0])),
            entry("stray", "F32", &[1], f32_bytes(&[0.0])),
        ],
        meta(&config_json()),
    );
    let w = WeightFile::from_bytes(&bytes, "<bytes>").unwrap();
    let mut first = Problems::new();
    first.push("config field kernel: a problem found earlier");
    let mut t = w.taker_with(first);
    assert!(t.get("head.weight", &[3, 2]).is_none());
    assert_eq!(t.get("head.bias", &[2]).unwrap(), [0.0, 0.0]);
    assert!(t.get("blocks.0.convs.0.weight", &[4, 6, 2]).is_none());
    assert!(t.get("blocks.0.convs.0.bias", &[4]).is_none());
    t.problem("head: packing failed");
    let err = t.finish().unwrap_err();
    let Error::Invalid { what, problems } = &err else {
        panic!("wrong kind: {err}")
    };
    assert_eq!(what, "<bytes>");
    assert_eq!(
        problems,
        &[
            "config field kernel: a problem found earlier",
            "tensor head.weight: shape [2, 3], expected [3, 2]",
            "missing tensor blocks.0.convs.0.weight",
            "missing tensor blocks.0.convs.0.bias",
            "head: packing failed",
            "unexpected tensor extra.weight",
            "unexpected tensor stray",
        ]
    );
    let text = err.to_string();
    assert!(text.starts_with("<bytes>: 7 problems"), "{text}");
}

#[test]
fn num_batches_tracked_is_ignored() {
    let bytes = build(
        &[
            entry("bn.weight", "F32", &[1], f32_bytes(&[1.0])),
            entry(
                "bn.num_batches_tracked",
                "I64",
                &[],
                7i64.to_le_bytes().to_vec(),
            ),
            entry("bn2.num_batches_tracked", "U8", &[], vec![3]),
        ],
        meta(&config_json()),
    );
    let w = WeightFile::from_bytes(&bytes, "<bytes>").unwrap();
    assert_eq!(w.parameter_count(), 1);
    assert!(
        w.infos()
            .iter()
            .any(|i| i.name == "bn.num_batches_tracked" && i.dtype == "I64")
    );
    let mut t = w.taker();
    t.get("bn.weight", &[1]).unwrap();
    t.finish().unwrap();
    // Any other name with an integer dtype is refused; so is a counter of
    // a non-integer, non-float dtype.
    let p = weights_err(&build(
        &[
            entry("bn.running_count", "I64", &[], 7i64.to_le_bytes().to_vec()),
            entry("bn.num_batches_tracked", "BOOL", &[], vec![1]),
        ],
        meta(&config_json()),
    ));
    assert_has(&p, &["tensor bn.running_count: unsupported dtype I64"]);
    assert_has(
        &p,
        &["tensor bn.num_batches_tracked: unsupported dtype BOOL"],
    );
    assert_eq!(p.len(), 2, "{p:#?}");
}

/// f16 value computed in f64 from its fields, independent of the library.
fn f16_reference(bits: u16) -> f64 {
    let sign = if bits & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = i32::from((bits >> 10) & 0x1f);
    let man = f64::from(bits & 0x3ff);
    sign * if exp == 0 {
        man * 2f64.powi(-24)
    } else {
        (1.0 + man / 1024.0) * 2f64.powi(exp - 15)
    }
}

#[test]
fn f16_and_bf16_convert_exactly() {
    // Every finite f16 pattern, subnormals and signed zeros included.
    let f16_bits: Vec<u16> = (0..=u16::MAX).filter(|b| b & 0x7c00 != 0x7c00).collect();
    let bf16_bits: Vec<u16> = (0..=u16::MAX).filter(|b| b & 0x7f80 != 0x7f80).collect();
    let bytes = build(
        &[
            entry("h", "F16", &[f16_bits.len()], u16_bytes(&f16_bits)),
            entry("b", "BF16", &[bf16_bits.len()], u16_bytes(&bf16_bits)),
        ],
        meta(&config_json()),
    );
    let w = WeightFile::from_bytes(&bytes, "<bytes>").unwrap();
    let mut t = w.taker();
    let h = t.get("h", &[f16_bits.len()]).unwrap();
    for (&bits, &got) in f16_bits.iter().zip(h) {
        let want = f16_reference(bits) as f32;
        assert_eq!(got.to_bits(), want.to_bits(), "f16 {bits:#06x}");
        assert_eq!(f32_to_f16(got), bits);
    }
    let b = t.get("b", &[bf16_bits.len()]).unwrap();
    for (&bits, &got) in bf16_bits.iter().zip(b) {
        assert_eq!(got.to_bits(), u32::from(bits) << 16, "bf16 {bits:#06x}");
        assert_eq!(f32_to_bf16(got), bits);
    }
    t.finish().unwrap();
    // A few values by name.
    assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
    assert_eq!(f16_to_f32(0x7bff), 65504.0);
    assert_eq!(f16_to_f32(0x8000).to_bits(), (-0.0f32).to_bits());
}

#[test]
fn write_and_read_files() {
    let dir = std::env::temp_dir().join(format!("streetcross-load-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("t.safetensors");
    let mut m = HashMap::new();
    m.insert("config".to_string(), config_json().to_string());
    write_tensors(
        &path,
        &[("x", &[2], &[1.5, -1.5]), ("y", &[1, 1], &[9.0])],
        Some(&m),
    )
    .unwrap();
    let t = read_tensors(&path).unwrap();
    assert_eq!(t["x"].data, [1.5, -1.5]);
    assert_eq!(t["y"].shape, [1, 1]);
    let w = WeightFile::open(&path).unwrap();
    assert_eq!(w.source(), path.display().to_string());
    let err = write_tensors(&path, &[("x", &[3], &[1.0])], None).unwrap_err();
    assert_has(
        err.problems(),
        &["tensor x: shape [3] holds 3 values, the data has 1"],
    );
    // The failed write left the old file alone.
    assert_eq!(read_tensors(&path).unwrap().len(), 2);
    let missing = dir.join("absent.safetensors");
    match WeightFile::open(&missing) {
        Err(Error::Io { path, .. }) => assert_eq!(path, missing),
        other => panic!("expected an Io error, got {other:?}"),
    }
    assert!(matches!(read_tensors(&missing), Err(Error::Io { .. })));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn exported_golden_files_load() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let mut seen = 0;
    for item in std::fs::read_dir(&dir).unwrap() {
        let path = item.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if !name.ends_with(".safetensors") {
            continue;
        }
        seen += 1;
        // IO and preprocessing files hold tensors only; weight files
        // also a config naming their network.
        if name.ends_with(".io.safetensors") || name.starts_with("preprocess_") {
            read_tensors(&path).unwrap_or_else(|e| panic!("{e}"));
        } else {
            let w = WeightFile::open(&path).unwrap_or_else(|e| panic!("{e}"));
            let mut problems = Problems::new();
            let c = NetworkConfig::from_json(w.config(), &mut problems);
            problems.into_result(&name).unwrap();
            let network = c.unwrap().network_name();
            assert!(
                name.starts_with(network.split('_').next().unwrap()),
                "{name} holds {network}"
            );
        }
    }
    assert!(seen > 0, "no golden safetensors files in {}", dir.display());
}

// ---------------------------------------------------------------- fuzzing

/// Numbers that stress size arithmetic.
const NASTY: [&str; 10] = [
    "0",
    "1",
    "-1",
    "4294967296",
    "18446744073709551615",
    "18446744073709551616",
    "9223372036854775807",
    "1e308",
    "2.5",
    "null",
];

/// One mutation of a valid file.
fn mutate(base: &[u8], rng: &mut SplitMix64) -> Vec<u8> {
    let mut b = base.to_vec();
    let header_end = 8 + u64::from_le_bytes(base[..8].try_into().unwrap()) as usize;
    let rounds = 1 + rng.below(3);
    for _ in 0..rounds {
        if b.is_empty() {
            b.push(0);
        }
        match rng.below(8) {
            0 => {
                let i = rng.below(b.len());
                b[i] ^= 1 << rng.below(8);
            }
            1 => {
                let i = rng.below(b.len());
                b[i] = rng.next_u64() as u8;
            }
            2 => b.truncate(rng.below(b.len())),
            3 => {
                let i = rng.below(b.len());
                let n = 1 + rng.below(16);
                for _ in 0..n {
                    b.insert(i, rng.next_u64() as u8);
                }
            }
            4 => {
                // A random header length, often near the real one.
                let n = match rng.below(3) {
                    0 => rng.next_u64(),
                    1 => rng.below(b.len() + 16) as u64,
                    _ => (header_end - 8) as u64 ^ (1 << rng.below(8)),
                };
                let k = 8.min(b.len());
                b[..k].copy_from_slice(&n.to_le_bytes()[..k]);
            }
            5 | 6 => {
                // Replace a number in the header text by another, keeping
                // the header length field in step, so the JSON still parses.
                let end = header_end.min(b.len());
                let digits: Vec<usize> = (8..end).filter(|&i| b[i].is_ascii_digit()).collect();
                if digits.is_empty() {
                    continue;
                }
                let mut i = digits[rng.below(digits.len())];
                while i > 8 && b[i - 1].is_ascii_digit() {
                    i -= 1;
                }
                let mut j = i;
                while j < end && b[j].is_ascii_digit() {
                    j += 1;
                }
                let new = if rng.below(2) == 0 {
                    NASTY[rng.below(NASTY.len())].to_string()
                } else {
                    rng.below(64).to_string()
                };
                b.splice(i..j, new.bytes());
                let grown = (header_end - 8 + new.len()).saturating_sub(j - i);
                if b.len() >= 8 {
                    b[..8].copy_from_slice(&(grown as u64).to_le_bytes());
                }
                return b;
            }
            _ => {
                // Swap two header bytes.
                let end = header_end.min(b.len());
                if end > 9 {
                    let i = 8 + rng.below(end - 8);
                    let j = 8 + rng.below(end - 8);
                    b.swap(i, j);
                }
            }
        }
    }
    b
}

/// Runs both readers; they may accept or refuse, never panic, and what
/// they accept is consistent.
fn check_any(bytes: &[u8]) {
    match WeightFile::from_bytes(bytes, "<bytes>") {
        Ok(w) => {
            let mut t = w.taker();
            for info in w.infos() {
                if let Some(d) = t.get(&info.name, &info.shape) {
                    assert_eq!(d.len(), info.shape.iter().product::<usize>());
                    assert!(d.iter().all(|v| v.is_finite()));
                }
            }
            let mut p = Problems::new();
            let _ = NetworkConfig::from_json(w.config(), &mut p);
        }
        Err(Error::Invalid { problems, .. }) => assert!(!problems.is_empty()),
        Err(other) => panic!("wrong error kind: {other}"),
    }
    match read_tensors_from_bytes(bytes, "<bytes>") {
        Ok(map) => {
            for t in map.values() {
                assert_eq!(t.data.len(), t.shape.iter().product::<usize>());
            }
        }
        Err(Error::Invalid { problems, .. }) => assert!(!problems.is_empty()),
        Err(other) => panic!("wrong error kind: {other}"),
    }
}

#[test]
fn random_bytes_and_mutations_never_panic() {
    const CASES: usize = 10_000;
    let bases = [
        small_file(),
        tensors_to_bytes(&[("x", &[2, 3], &[0.5; 6]), ("y", &[0], &[])], None).unwrap(),
        build(
            &[
                entry("bn.num_batches_tracked", "I64", &[], vec![0; 8]),
                entry("w", "F16", &[2, 2], u16_bytes(&[0x3c00; 4])),
            ],
            meta(&config_json()),
        ),
    ];
    let mut rng = SplitMix64::new(0x005E_ED0F_10AD);
    let mut accepted = 0;
    // Refusals that got past the header to a tensor's own checks.
    let mut deep = 0;
    for case in 0..CASES {
        let bytes = match case % 4 {
            0 => {
                let n = rng.below(64);
                let mut b: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                // Often a plausible header length, so the JSON parser runs.
                if b.len() >= 8 && rng.below(2) == 0 {
                    let len = rng.below(b.len() - 7) as u64;
                    b[..8].copy_from_slice(&len.to_le_bytes());
                    if len > 0 {
                        b[8] = b'{';
                    }
                }
                b
            }
            _ => mutate(&bases[rng.below(bases.len())], &mut rng),
        };
        let result = catch_unwind(AssertUnwindSafe(|| check_any(&bytes)));
        if result.is_err() {
            panic!(
                "case {case} panicked on {} bytes: {:?}",
                bytes.len(),
                String::from_utf8_lossy(&bytes)
            );
        }
        match WeightFile::from_bytes(&bytes, "<bytes>") {
            Ok(_) => accepted += 1,
            Err(e) if e.problems().iter().any(|p| p.starts_with("tensor")) => deep += 1,
            Err(_) => {}
        }
    }
    // Some mutations keep a file valid, and many reach the per-tensor checks.
    assert!(
        accepted > 0 && accepted < CASES / 2,
        "{accepted} of {CASES} accepted"
    );
    assert!(
        deep > CASES / 20,
        "only {deep} of {CASES} reached a tensor's checks"
    );
}
