//! Safetensors files of named tensors: the one parser behind both the weight
//! store and `streetcross run`, and an f32 writer.
//!
//! The parser checks everything itself with checked arithmetic (header
//! length, JSON shape, dtypes, element counts, data offsets, overlaps and
//! gaps, non-finite values) and collects every problem of every tensor
//! before failing, so a hostile or broken file yields one
//! [`Error::Invalid`] and never a panic.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::Path;

use serde_json::Value;

use super::dtype::{bf16_to_f32, f16_to_f32};
use super::tensor::{IntTensor, Tensor, TensorInfo};
use crate::error::{Error, Problems, Result};

/// Largest header accepted, as in the reference safetensors reader.
const MAX_HEADER_BYTES: u64 = 100_000_000;

/// Suffix of the batch-norm counters PyTorch stores; any integer dtype is
/// accepted for them and they are dropped at load.
pub(crate) const NUM_BATCHES_TRACKED: &str = ".num_batches_tracked";

/// A parsed file: the valid float tensors, the `I32` tensors (index
/// arrays, e.g. a random forest's nodes), the header listing and the
/// `__metadata__` strings. Problems that do not stop parsing are returned
/// next to it.
pub(crate) struct Parsed {
    pub tensors: BTreeMap<String, Tensor>,
    pub int_tensors: BTreeMap<String, IntTensor>,
    pub infos: Vec<TensorInfo>,
    pub metadata: Metadata,
}

/// The `__metadata__` header entry.
pub(crate) enum Metadata {
    /// Not in the header.
    Absent,
    /// Not an object; already recorded as a problem.
    Malformed,
    /// The object. Entries that are not strings were recorded as problems.
    Present(serde_json::Map<String, Value>),
}

/// How the elements of a dtype are read.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    F32,
    F16,
    Bf16,
    I32,
    Int,
    Other,
}

/// Element size in bits and kind of a safetensors dtype name.
fn dtype_layout(name: &str) -> Option<(usize, Kind)> {
    Some(match name {
        "F32" => (32, Kind::F32),
        "F16" => (16, Kind::F16),
        "BF16" => (16, Kind::Bf16),
        "I8" | "U8" => (8, Kind::Int),
        "I16" | "U16" => (16, Kind::Int),
        "I32" => (32, Kind::I32),
        "U32" => (32, Kind::Int),
        "I64" | "U64" => (64, Kind::Int),
        "BOOL" | "F8_E5M2" | "F8_E4M3" | "F8_E8M0" | "F8_E4M3FNUZ" | "F8_E5M2FNUZ" => {
            (8, Kind::Other)
        }
        "F4" => (4, Kind::Other),
        "F6_E2M3" | "F6_E3M2" => (6, Kind::Other),
        "F64" | "C64" => (64, Kind::Other),
        _ => return None,
    })
}

/// One header entry whose fields have the right JSON types.
struct Entry<'h> {
    name: &'h str,
    dtype: &'h str,
    shape: Vec<usize>,
    begin: usize,
    end: usize,
}

/// How a JSON value is named in messages: "an object", "a number", ...
pub(crate) fn json_kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn usize_of(v: &Value) -> Option<usize> {
    v.as_u64().and_then(|n| usize::try_from(n).ok())
}

/// Reads the JSON fields of one tensor entry, recording what is wrong.
fn entry<'h>(name: &'h str, value: &'h Value, problems: &mut Problems) -> Option<Entry<'h>> {
    let Value::Object(fields) = value else {
        problems.push(format!(
            "tensor {name}: header entry is {}, expected an object",
            json_kind(value)
        ));
        return None;
    };
    let mut ok = true;
    let dtype = match fields.get("dtype") {
        Some(Value::String(s)) => s.as_str(),
        Some(other) => {
            problems.push(format!(
                "tensor {name}: dtype is {}, expected a string",
                json_kind(other)
            ));
            ok = false;
            ""
        }
        None => {
            problems.push(format!("tensor {name}: no dtype in the header"));
            ok = false;
            ""
        }
    };
    let shape = match fields.get("shape") {
        Some(Value::Array(dims)) => {
            let dims: Option<Vec<usize>> = dims.iter().map(usize_of).collect();
            if dims.is_none() {
                problems.push(format!(
                    "tensor {name}: shape must be a list of non-negative integers"
                ));
                ok = false;
            }
            dims.unwrap_or_default()
        }
        Some(other) => {
            problems.push(format!(
                "tensor {name}: shape is {}, expected a list of integers",
                json_kind(other)
            ));
            ok = false;
            Vec::new()
        }
        None => {
            problems.push(format!("tensor {name}: no shape in the header"));
            ok = false;
            Vec::new()
        }
    };
    let offsets = match fields.get("data_offsets") {
        Some(Value::Array(pair)) => match pair.as_slice() {
            [b, e] => usize_of(b).zip(usize_of(e)),
            _ => None,
        },
        _ => None,
    };
    let (begin, end) = offsets.unwrap_or_else(|| {
        problems.push(format!(
            "tensor {name}: data_offsets must be two non-negative integers [begin, end]"
        ));
        ok = false;
        (0, 0)
    });
    ok.then_some(Entry {
        name,
        dtype,
        shape,
        begin,
        end,
    })
}

/// Decodes little-endian elements of a float dtype to f32.
fn decode(kind: Kind, bytes: &[u8]) -> Vec<f32> {
    match kind {
        Kind::F32 => bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Kind::F16 => bytes
            .chunks_exact(2)
            .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        Kind::Bf16 => bytes
            .chunks_exact(2)
            .map(|c| bf16_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        Kind::I32 | Kind::Int | Kind::Other => Vec::new(),
    }
}

/// Parses a whole safetensors file held in `bytes`.
///
/// Returns `Err` at once when the file cannot be read as a safetensors
/// header at all (too short, header beyond the file, not JSON, not an
/// object). Otherwise returns every tensor that is valid and the problems
/// found in the others (offsets, dtypes, shapes, non-finite values, a
/// malformed `__metadata__`), for the caller to extend and report.
pub(crate) fn parse(bytes: &[u8], source: &str) -> Result<(Parsed, Problems)> {
    let Some((len_field, rest)) = bytes.split_first_chunk::<8>() else {
        return Err(Error::invalid(
            source,
            format!(
                "file is {} bytes, too short for a safetensors header (8-byte length first)",
                bytes.len()
            ),
        ));
    };
    let header_len = u64::from_le_bytes(*len_field);
    if header_len > MAX_HEADER_BYTES {
        return Err(Error::invalid(
            source,
            format!(
                "header length {header_len} is over the limit of {MAX_HEADER_BYTES} bytes \
                 (truncated, corrupt or not a safetensors file)"
            ),
        ));
    }
    let header_len = usize::try_from(header_len).unwrap_or(usize::MAX);
    let Some((header, data)) = rest.split_at_checked(header_len) else {
        return Err(Error::invalid(
            source,
            format!(
                "header length {header_len} runs past the end of the file \
                 ({} bytes after the length field): truncated or not a safetensors file",
                rest.len()
            ),
        ));
    };
    let root: Value = serde_json::from_slice(header).map_err(|e| {
        Error::invalid(source, format!("safetensors header is not valid JSON: {e}"))
    })?;
    let Value::Object(root) = root else {
        return Err(Error::invalid(
            source,
            format!(
                "safetensors header is {}, expected a JSON object",
                json_kind(&root)
            ),
        ));
    };

    let mut problems = Problems::new();
    let mut metadata = Metadata::Absent;
    let mut entries = Vec::with_capacity(root.len());
    for (name, value) in &root {
        if name == "__metadata__" {
            metadata = parse_metadata(value, &mut problems);
        } else if let Some(e) = entry(name, value, &mut problems) {
            entries.push(e);
        }
    }

    let mut parsed = Parsed {
        tensors: BTreeMap::new(),
        int_tensors: BTreeMap::new(),
        infos: Vec::with_capacity(entries.len()),
        metadata,
    };
    // Byte ranges that lie inside the data, for the overlap and gap checks.
    let mut ranges: Vec<(usize, usize, &str)> = Vec::with_capacity(entries.len());
    let mut all_in_range = true;
    for e in &entries {
        parsed.infos.push(TensorInfo {
            name: e.name.to_string(),
            dtype: e.dtype.to_string(),
            shape: e.shape.clone(),
        });
        let in_range = e.begin <= e.end && e.end <= data.len();
        if in_range {
            ranges.push((e.begin, e.end, e.name));
        } else {
            all_in_range = false;
            problems.push(format!(
                "tensor {}: data offsets [{}, {}] are not a range inside the {} data bytes",
                e.name,
                e.begin,
                e.end,
                data.len()
            ));
        }
        let Some((bits, kind)) = dtype_layout(e.dtype) else {
            problems.push(format!(
                "tensor {}: unknown dtype {:?} (supported: F32, F16, BF16)",
                e.name, e.dtype
            ));
            continue;
        };
        let Some(count) = e.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)) else {
            problems.push(format!(
                "tensor {}: the element count of shape {:?} overflows",
                e.name, e.shape
            ));
            continue;
        };
        let need = count
            .checked_mul(bits)
            .map(|b| (b / 8, b % 8 == 0))
            .filter(|&(_, whole)| whole)
            .map(|(b, _)| b);
        let have = e.end.wrapping_sub(e.begin);
        match need {
            Some(need) if !in_range || need == have => {}
            Some(need) => {
                problems.push(format!(
                    "tensor {}: shape {:?} of dtype {} needs {need} bytes, its data offsets give {have}",
                    e.name, e.shape, e.dtype
                ));
                continue;
            }
            None => {
                problems.push(format!(
                    "tensor {}: shape {:?} of dtype {} is not a whole number of bytes or overflows",
                    e.name, e.shape, e.dtype
                ));
                continue;
            }
        }
        let is_counter = e.name.ends_with(NUM_BATCHES_TRACKED);
        match kind {
            Kind::Int | Kind::I32 if is_counter => continue,
            Kind::Int | Kind::Other => {
                problems.push(format!(
                    "tensor {}: unsupported dtype {} (supported: F32, F16, BF16, and I32 \
                     for index arrays)",
                    e.name, e.dtype
                ));
                continue;
            }
            Kind::I32 => {
                if in_range {
                    let data = data[e.begin..e.end]
                        .chunks_exact(4)
                        .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect();
                    parsed.int_tensors.insert(
                        e.name.to_string(),
                        IntTensor {
                            shape: e.shape.clone(),
                            data,
                        },
                    );
                }
                continue;
            }
            Kind::F32 | Kind::F16 | Kind::Bf16 => {}
        }
        if !in_range {
            continue;
        }
        let values = decode(kind, &data[e.begin..e.end]);
        let mut bad = values.iter().enumerate().filter(|(_, v)| !v.is_finite());
        if let Some((first, _)) = bad.next() {
            let n = 1 + bad.count();
            problems.push(format!(
                "tensor {}: {n} non-finite value{} (NaN or infinity), the first at flat index {first}",
                e.name,
                if n == 1 { "" } else { "s" }
            ));
            continue;
        }
        parsed.tensors.insert(
            e.name.to_string(),
            Tensor {
                shape: e.shape.clone(),
                data: values,
            },
        );
    }
    check_layout(&mut ranges, data.len(), all_in_range, &mut problems);
    Ok((parsed, problems))
}

/// `__metadata__` must map strings to strings.
fn parse_metadata(value: &Value, problems: &mut Problems) -> Metadata {
    let Value::Object(map) = value else {
        problems.push(format!(
            "__metadata__ is {}, expected an object of strings",
            json_kind(value)
        ));
        return Metadata::Malformed;
    };
    for (k, v) in map {
        if !v.is_string() {
            problems.push(format!(
                "__metadata__ entry {k:?} is {}, expected a string",
                json_kind(v)
            ));
        }
    }
    Metadata::Present(map.clone())
}

/// The data ranges must not overlap and, as the format requires, must
/// cover the data section without gaps.
fn check_layout(
    ranges: &mut [(usize, usize, &str)],
    data_len: usize,
    all_in_range: bool,
    problems: &mut Problems,
) {
    ranges.sort_unstable();
    let mut cursor = 0usize;
    let mut owner = "";
    for &(begin, end, name) in ranges.iter() {
        if begin == end {
            continue;
        }
        if begin < cursor {
            problems.push(format!(
                "tensors {owner} and {name} overlap in the data (bytes {begin}..{})",
                end.min(cursor)
            ));
        } else if begin > cursor && all_in_range {
            problems.push(format!("data bytes {cursor}..{begin} belong to no tensor"));
        }
        if end > cursor {
            cursor = end;
            owner = name;
        }
    }
    if all_in_range && cursor < data_len {
        problems.push(format!(
            "data bytes {cursor}..{data_len} belong to no tensor (trailing bytes)"
        ));
    }
}

/// Reads every tensor of a safetensors file as f32 (from F32, F16 or BF16).
///
/// Validation is the weight loader's: any malformed header, bad offsets,
/// other dtypes or non-finite values give one [`Error::Invalid`] listing
/// every problem. Integer `*.num_batches_tracked` tensors are dropped.
/// `__metadata__` is checked for form and otherwise ignored.
pub fn read_tensors(path: &Path) -> Result<BTreeMap<String, Tensor>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    read_tensors_from_bytes(&bytes, &path.display().to_string())
}

/// [`read_tensors`] on a file already in memory; `source` names it in errors.
pub fn read_tensors_from_bytes(bytes: &[u8], source: &str) -> Result<BTreeMap<String, Tensor>> {
    let (parsed, mut problems) = parse(bytes, source)?;
    for name in parsed.int_tensors.keys() {
        problems.push(format!(
            "tensor {name}: dtype I32, expected F32, F16 or BF16"
        ));
    }
    problems.into_result(source)?;
    Ok(parsed.tensors)
}

/// Writes named f32 tensors (name, shape, row-major data) to a safetensors
/// file, with optional `__metadata__` strings.
///
/// A shape whose element count differs from its data, a repeated name or
/// the reserved name `__metadata__` is an [`Error::Invalid`] listing every
/// such problem; nothing is written then.
pub fn write_tensors(
    path: &Path,
    tensors: &[(&str, &[usize], &[f32])],
    metadata: Option<&HashMap<String, String>>,
) -> Result<()> {
    let bytes = tensors_to_bytes_as(tensors, metadata, &path.display().to_string())?;
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// [`write_tensors`] into memory: the bytes of the safetensors file.
pub fn tensors_to_bytes(
    tensors: &[(&str, &[usize], &[f32])],
    metadata: Option<&HashMap<String, String>>,
) -> Result<Vec<u8>> {
    tensors_to_bytes_as(tensors, metadata, "<bytes>")
}

fn tensors_to_bytes_as(
    tensors: &[(&str, &[usize], &[f32])],
    metadata: Option<&HashMap<String, String>>,
    what: &str,
) -> Result<Vec<u8>> {
    let mut problems = Problems::new();
    let mut seen = std::collections::BTreeSet::new();
    for &(name, shape, data) in tensors {
        if name == "__metadata__" {
            problems.push("tensor name __metadata__ is reserved by the format");
        } else if !seen.insert(name) {
            problems.push(format!("tensor {name} is given more than once"));
        }
        match shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)) {
            Some(n) if n == data.len() => {}
            n => {
                let mut msg = format!("tensor {name}: shape {shape:?} holds ");
                match n {
                    Some(n) => {
                        let _ = write!(msg, "{n} values");
                    }
                    None => msg.push_str("more values than fit in memory"),
                }
                let _ = write!(msg, ", the data has {}", data.len());
                problems.push(msg);
            }
        }
    }
    problems.into_result(what)?;
    Ok(serialize(tensors, metadata))
}

/// The safetensors bytes, laid out as the `safetensors` crate lays them
/// (tensors sorted by name, header padded with spaces to 8 bytes), but with
/// the `__metadata__` keys sorted too: the crate writes them in `HashMap`
/// order, which changes from run to run, and a command's output must be
/// byte-identical for the same inputs.
fn serialize(
    tensors: &[(&str, &[usize], &[f32])],
    metadata: Option<&HashMap<String, String>>,
) -> Vec<u8> {
    let json = |s: &str| Value::String(s.to_string()).to_string();
    let mut order: Vec<usize> = (0..tensors.len()).collect();
    order.sort_by_key(|&k| tensors[k].0);
    let mut header = String::from("{");
    if let Some(meta) = metadata {
        let sorted: BTreeMap<&String, &String> = meta.iter().collect();
        header.push_str("\"__metadata__\":{");
        for (k, (key, value)) in sorted.into_iter().enumerate() {
            let comma = if k > 0 { "," } else { "" };
            let _ = write!(header, "{comma}{}:{}", json(key), json(value));
        }
        header.push('}');
    }
    let mut offset = 0usize;
    for (k, &t) in order.iter().enumerate() {
        let (name, shape, data) = tensors[t];
        let end = offset + 4 * data.len();
        let comma = if k > 0 || metadata.is_some() { "," } else { "" };
        let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
        let _ = write!(
            header,
            "{comma}{}:{{\"dtype\":\"F32\",\"shape\":[{}],\"data_offsets\":[{offset},{end}]}}",
            json(name),
            dims.join(",")
        );
        offset = end;
    }
    header.push('}');
    let mut header = header.into_bytes();
    header.resize(header.len().next_multiple_of(8), b' ');
    let mut bytes = Vec::with_capacity(8 + header.len() + offset);
    bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&header);
    for &t in &order {
        bytes.extend(tensors[t].2.iter().flat_map(|v| v.to_le_bytes()));
    }
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let a = [1.0f32, -2.5, 3.25, 0.0, 1e-30, 7.0];
        let b = [42.0f32];
        let mut meta = HashMap::new();
        meta.insert("note".to_string(), "hi".to_string());
        let bytes = tensors_to_bytes(&[("a", &[2, 3], &a), ("b", &[], &b)], Some(&meta)).unwrap();
        let t = read_tensors_from_bytes(&bytes, "<bytes>").unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t["a"].shape, vec![2, 3]);
        assert_eq!(t["a"].data, a);
        assert_eq!(t["b"].shape, Vec::<usize>::new());
        assert_eq!(t["b"].data, b);
    }

    #[test]
    fn write_rejects_bad_shapes() {
        let err = tensors_to_bytes(
            &[
                ("x", &[2, 2], &[1.0; 3]),
                ("x", &[1], &[1.0]),
                ("y", &[usize::MAX, 2], &[]),
            ],
            None,
        )
        .unwrap_err();
        let p = err.problems();
        assert_eq!(p.len(), 3, "{p:?}");
        assert!(p[0].contains("tensor x: shape [2, 2] holds 4 values, the data has 3"));
        assert!(p[1].contains("tensor x is given more than once"));
        assert!(p[2].contains("tensor y") && p[2].contains("more values than fit"));
    }

    #[test]
    fn metadata_keys_are_written_in_one_order() {
        let keys: Vec<String> = (0..40).map(|k| format!("key{k}")).collect();
        let forward: HashMap<String, String> =
            keys.iter().map(|k| (k.clone(), format!("v{k}"))).collect();
        let backward: HashMap<String, String> = keys
            .iter()
            .rev()
            .map(|k| (k.clone(), format!("v{k}")))
            .collect();
        let data = [1.0f32, 2.0];
        let list: [(&str, &[usize], &[f32]); 2] = [("b", &[2], &data), ("a", &[1, 2], &data)];
        let one = tensors_to_bytes(&list, Some(&forward)).unwrap();
        let two = tensors_to_bytes(&list, Some(&backward)).unwrap();
        assert_eq!(one, two);
        let header_len = u64::from_le_bytes(one[..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&one[8..8 + header_len]).unwrap();
        assert!(header.contains("\"key0\":\"vkey0\",\"key1\":\"vkey1\",\"key10\""));
    }

    #[test]
    fn the_safetensors_crate_reads_what_is_written() {
        let a = [1.5f32, -2.0, 3.0];
        let meta = HashMap::from([("note \"quoted\"\n".to_string(), "é".to_string())]);
        let list: [(&str, &[usize], &[f32]); 2] = [("z", &[3], &a), ("a.b", &[], &a[..1])];
        let bytes = tensors_to_bytes(&list, Some(&meta)).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(header.metadata().as_ref(), Some(&meta));
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let z = st.tensor("z").unwrap();
        assert_eq!(z.shape(), &[3]);
        assert_eq!(z.data(), bytemuck::cast_slice::<f32, u8>(&a));
        assert_eq!(st.tensor("a.b").unwrap().shape(), &[] as &[usize]);
        // Without metadata the bytes are exactly the crate's own.
        let views = list.iter().map(|&(name, shape, data)| {
            let view = safetensors::tensor::TensorView::new(
                safetensors::Dtype::F32,
                shape.to_vec(),
                bytemuck::cast_slice(data),
            )
            .unwrap();
            (name, view)
        });
        let theirs = safetensors::serialize(views, None).unwrap();
        assert_eq!(tensors_to_bytes(&list, None).unwrap(), theirs);
    }

    #[test]
    fn empty_file_of_tensors() {
        let bytes = tensors_to_bytes(&[], None).unwrap();
        assert!(
            read_tensors_from_bytes(&bytes, "<bytes>")
                .unwrap()
                .is_empty()
        );
    }
}
