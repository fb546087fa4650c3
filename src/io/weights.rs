//! The weight store: a safetensors file read once into f32 tensors plus its
//! config, and a [`TensorTaker`] through which a network claims each tensor
//! by name and shape so that missing, misshapen and unused tensors are
//! reported together.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use serde_json::Value;

use super::tensor::{IntTensor, Tensor, TensorInfo};
use super::tensor_file::{self, Metadata, NUM_BATCHES_TRACKED, json_kind};
use crate::error::{Error, Problems, Result};

/// A validated weight file: every float tensor converted to f32 and finite,
/// and the config object from `__metadata__["config"]`.
#[derive(Debug)]
pub struct WeightFile {
    source: String,
    config: serde_json::Map<String, Value>,
    tensors: BTreeMap<String, Tensor>,
    int_tensors: BTreeMap<String, IntTensor>,
    infos: Vec<TensorInfo>,
    file_bytes: usize,
}

impl WeightFile {
    /// Reads and validates the weight file at `path`.
    ///
    /// [`Error::Io`] if it cannot be read; [`Error::Invalid`] listing every
    /// problem if it is malformed, holds a dtype other than F32, F16, BF16 or
    /// I32 (integer `*.num_batches_tracked` tensors excepted and dropped), holds
    /// non-finite values, or lacks a JSON object in `__metadata__["config"]`.
    pub fn open(path: &Path) -> Result<WeightFile> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// [`WeightFile::open`] on bytes in memory; `source` names them in errors.
    pub fn from_bytes(bytes: &[u8], source: &str) -> Result<WeightFile> {
        let (parsed, mut problems) = tensor_file::parse(bytes, source)?;
        let config = match &parsed.metadata {
            Metadata::Absent => {
                problems.push(
                    "no __metadata__ in the header: the network config must be a JSON \
                     object in __metadata__[\"config\"]",
                );
                None
            }
            Metadata::Malformed => None,
            Metadata::Present(meta) => match meta.get("config") {
                None => {
                    problems.push("__metadata__ has no \"config\" entry");
                    None
                }
                Some(Value::String(text)) => match serde_json::from_str::<Value>(text) {
                    Ok(Value::Object(obj)) => Some(obj),
                    Ok(other) => {
                        problems.push(format!(
                            "__metadata__[\"config\"] is {}, expected a JSON object",
                            json_kind(&other)
                        ));
                        None
                    }
                    Err(e) => {
                        problems.push(format!("__metadata__[\"config\"] is not valid JSON: {e}"));
                        None
                    }
                },
                // Not a string: already recorded by the parser.
                Some(_) => None,
            },
        };
        problems.into_result(source)?;
        Ok(WeightFile {
            source: source.to_string(),
            config: config.unwrap_or_default(),
            tensors: parsed.tensors,
            int_tensors: parsed.int_tensors,
            infos: parsed.infos,
            file_bytes: bytes.len(),
        })
    }

    /// The tensors, taken out of the store.
    pub fn into_tensors(self) -> BTreeMap<String, Tensor> {
        self.tensors
    }

    /// A weight store built in memory (e.g. random weights for a benchmark),
    /// with the same guarantees as a loaded one: finite f32 tensors whose
    /// data matches their shape. Problems are reported, all together.
    pub fn from_tensors(
        source: &str,
        config: serde_json::Map<String, Value>,
        tensors: BTreeMap<String, Tensor>,
    ) -> Result<WeightFile> {
        let mut problems = Problems::new();
        for (name, t) in &tensors {
            if t.shape.iter().product::<usize>() != t.data.len() {
                problems.push(format!(
                    "tensor {name}: shape {:?} but {} values",
                    t.shape,
                    t.data.len()
                ));
            }
            if t.data.iter().any(|v| !v.is_finite()) {
                problems.push(format!("tensor {name}: non-finite values"));
            }
        }
        problems.into_result(source)?;
        let infos = tensors
            .iter()
            .map(|(name, t)| TensorInfo {
                name: name.clone(),
                dtype: "F32".into(),
                shape: t.shape.clone(),
            })
            .collect();
        let file_bytes = tensors.values().map(|t| t.data.len() * 4).sum();
        Ok(WeightFile {
            source: source.to_string(),
            config,
            tensors,
            int_tensors: BTreeMap::new(),
            infos,
            file_bytes,
        })
    }

    /// The path the file was read from, or the `source` given to
    /// [`WeightFile::from_bytes`].
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The config object from `__metadata__["config"]`.
    pub fn config(&self) -> &serde_json::Map<String, Value> {
        &self.config
    }

    /// Every tensor the header lists, by name, with its stored dtype and
    /// shape (including dropped `num_batches_tracked` counters).
    pub fn infos(&self) -> &[TensorInfo] {
        &self.infos
    }

    /// Number of elements over all float tensors.
    pub fn parameter_count(&self) -> usize {
        self.tensors.values().map(|t| t.data.len()).sum()
    }

    /// Size of the file in bytes.
    pub fn file_bytes(&self) -> usize {
        self.file_bytes
    }

    /// A taker with no problems recorded yet.
    pub fn taker(&self) -> TensorTaker<'_> {
        self.taker_with(Problems::new())
    }

    /// A taker that continues `problems` (e.g. those of the config), so
    /// that [`TensorTaker::finish`] reports them together with its own.
    pub fn taker_with(&self, problems: Problems) -> TensorTaker<'_> {
        TensorTaker {
            file: self,
            requested: BTreeSet::new(),
            problems,
            prefix: String::new(),
            requests: Vec::new(),
        }
    }
}

/// Hands out the tensors of a [`WeightFile`] by name and expected shape,
/// recording every problem, then reports them all at [`TensorTaker::finish`].
#[derive(Debug)]
pub struct TensorTaker<'a> {
    file: &'a WeightFile,
    requested: BTreeSet<String>,
    problems: Problems,
    /// Prepended to every requested name (a sub-network's scope).
    prefix: String,
    /// Every request's full name and shape, in order.
    requests: Vec<(String, Vec<usize>)>,
}

impl<'a> TensorTaker<'a> {
    /// Sets the scope for the following requests: `get("head.weight")`
    /// then asks for `{prefix}head.weight` (ARCP keeps its sub-networks
    /// under `tcnn.` and `attenet.`). Returns the previous prefix.
    pub fn set_prefix(&mut self, prefix: &str) -> String {
        std::mem::replace(&mut self.prefix, prefix.to_string())
    }

    /// The tensor `name` (in the current scope) with exactly `shape`;
    /// records "missing tensor X" or "tensor X: shape [..], expected [..]"
    /// and returns None on a problem.
    pub fn get(&mut self, name: &str, shape: &[usize]) -> Option<&'a [f32]> {
        let scoped;
        let name = if self.prefix.is_empty() {
            name
        } else {
            scoped = format!("{}{name}", self.prefix);
            scoped.as_str()
        };
        self.requested.insert(name.to_string());
        self.requests.push((name.to_string(), shape.to_vec()));
        let file: &'a WeightFile = self.file;
        match file.tensors.get(name) {
            None if file.int_tensors.contains_key(name) => {
                self.problems
                    .push(format!("tensor {name}: dtype I32, expected a float dtype"));
                None
            }
            None => {
                self.problems.push(format!("missing tensor {name}"));
                None
            }
            Some(t) if t.shape != shape => {
                self.problems.push(format!(
                    "tensor {name}: shape {:?}, expected {shape:?}",
                    t.shape
                ));
                None
            }
            Some(t) => Some(&t.data),
        }
    }

    /// The `I32` tensor `name` (in the current scope) with exactly `shape`;
    /// records "missing tensor X" (naming a float tensor of that name as the
    /// wrong dtype) or a shape problem and returns None on a problem.
    pub fn get_i32(&mut self, name: &str, shape: &[usize]) -> Option<&'a [i32]> {
        let name = format!("{}{name}", self.prefix);
        self.requested.insert(name.clone());
        self.requests.push((name.clone(), shape.to_vec()));
        let file: &'a WeightFile = self.file;
        match file.int_tensors.get(&name) {
            None if file.tensors.contains_key(&name) => {
                self.problems
                    .push(format!("tensor {name}: a float dtype, expected I32"));
                None
            }
            None => {
                self.problems.push(format!("missing tensor {name}"));
                None
            }
            Some(t) if t.shape != shape => {
                self.problems.push(format!(
                    "tensor {name}: shape {:?}, expected {shape:?}",
                    t.shape
                ));
                None
            }
            Some(t) => Some(&t.data),
        }
    }

    /// The shape of tensor `name` (in the current scope), float or `I32`,
    /// if the file holds it: for tensors whose size the config does not fix
    /// (a forest's node count).
    pub fn shape_of(&self, name: &str) -> Option<&'a [usize]> {
        let name = format!("{}{name}", self.prefix);
        let file: &'a WeightFile = self.file;
        file.tensors
            .get(&name)
            .map(|t| t.shape.as_slice())
            .or_else(|| file.int_tensors.get(&name).map(|t| t.shape.as_slice()))
    }

    /// Every tensor requested so far, with the shape asked for: what a
    /// network needs, whether or not the file had it.
    pub fn requests(&self) -> &[(String, Vec<usize>)] {
        &self.requests
    }

    /// Records any other problem (a shape relation, a config field, ...).
    pub fn problem(&mut self, p: impl Into<String>) {
        self.problems.push(p);
    }

    /// `Ok` if no problem was recorded; else one [`Error::Invalid`] naming
    /// the file that lists every problem and also every tensor never
    /// requested ("unexpected tensor X"), ignoring `*.num_batches_tracked`.
    pub fn finish(mut self) -> Result<()> {
        let names = self.file.tensors.keys().chain(self.file.int_tensors.keys());
        for name in names {
            if !self.requested.contains(name) && !name.ends_with(NUM_BATCHES_TRACKED) {
                self.problems.push(format!("unexpected tensor {name}"));
            }
        }
        self.problems.into_result(self.file.source.as_str())
    }

    /// Gives up before every tensor was requested (e.g. the config was
    /// unusable, so the expected tensors are unknown): one
    /// [`Error::Invalid`] with the problems so far, without listing the
    /// tensors never requested.
    pub fn abandon(mut self) -> Error {
        if self.problems.is_empty() {
            self.problems
                .push("loading stopped before every tensor was checked");
        }
        match self.problems.into_result(self.file.source.as_str()) {
            Err(e) => e,
            Ok(()) => Error::invalid(self.file.source.as_str(), "loading stopped"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::tensor_file::tensors_to_bytes;
    use std::collections::HashMap;

    fn file(tensors: &[(&str, &[usize], &[f32])], config: &str) -> Vec<u8> {
        let mut meta = HashMap::new();
        meta.insert("config".to_string(), config.to_string());
        tensors_to_bytes(tensors, Some(&meta)).unwrap()
    }

    #[test]
    fn take_everything() {
        let bytes = file(
            &[("a", &[2], &[1.0, 2.0]), ("b", &[1, 1], &[3.0])],
            r#"{"k": 1}"#,
        );
        let w = WeightFile::from_bytes(&bytes, "mem").unwrap();
        assert_eq!(w.source(), "mem");
        assert_eq!(w.config()["k"], 1);
        assert_eq!(w.parameter_count(), 3);
        assert_eq!(w.file_bytes(), bytes.len());
        assert_eq!(w.infos().len(), 2);
        assert_eq!(w.infos()[0].dtype, "F32");
        let mut t = w.taker();
        assert_eq!(t.get("a", &[2]), Some(&[1.0, 2.0][..]));
        assert_eq!(t.get("b", &[1, 1]), Some(&[3.0][..]));
        t.finish().unwrap();
    }

    #[test]
    fn problems_are_collected() {
        let bytes = file(&[("a", &[2], &[1.0, 2.0]), ("b", &[1], &[3.0])], "{}");
        let w = WeightFile::from_bytes(&bytes, "mem").unwrap();
        let mut pre = Problems::new();
        pre.push("config field x: bad");
        let mut t = w.taker_with(pre);
        assert_eq!(t.get("a", &[1, 2]), None);
        assert_eq!(t.get("c", &[1]), None);
        t.problem("extra");
        let err = t.finish().unwrap_err();
        assert_eq!(
            err.problems(),
            [
                "config field x: bad",
                "tensor a: shape [2], expected [1, 2]",
                "missing tensor c",
                "extra",
                "unexpected tensor b",
            ]
        );
        let Error::Invalid { what, .. } = err else {
            panic!("not Invalid")
        };
        assert_eq!(what, "mem");
    }

    #[test]
    fn abandon_skips_unrequested() {
        let bytes = file(&[("a", &[1], &[1.0])], "{}");
        let w = WeightFile::from_bytes(&bytes, "mem").unwrap();
        let mut t = w.taker();
        t.problem("config unusable");
        assert_eq!(t.abandon().problems(), ["config unusable"]);
        assert_eq!(w.taker().abandon().problems().len(), 1);
    }
}
